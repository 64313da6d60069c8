//! `linegate status`: a live view of a running gateway, read as any Modbus client reads it
//! (the read-only listener by default), decoded with the register map of the configuration the
//! gateway runs.
//!
//! The parts: [`snapshot`] (what to read, and the words decoded into a [`Snapshot`] by the
//! map's rows; no I/O), [`screen`] (the snapshot as text; no I/O) and this file, the I/O: a
//! tokio-modbus client, one read per [`snapshot::Span`], the timing of the refresh, the
//! terminal. It writes nothing to the gateway: function 4 only.
//!
//! Output: on a terminal the screen is redrawn in place every `--interval-ms` (cursor home,
//! each line cleared to its end, the rest of the screen cleared: no flicker, no TUI library);
//! on a pipe or file one screen after the other, a blank line between, no escape codes;
//! `--json` one JSON object a line instead of the screen; `--once` one reading, then exit.
//! A reading that fails ends the command with its error when it is the first (or `--once`);
//! later, the view says so and connects again at the next interval.
pub mod screen;
pub mod snapshot;

#[cfg(test)]
mod tests;

use std::io::Write as _;
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::PathBuf;
use std::time::Duration;

use tokio_modbus::client::{Context, Reader};

use crate::modbus::RegisterMap;
use crate::settings::{Settings, SettingsError};
use snapshot::{Snapshot, Span, Values};

/// `linegate status`.
#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    /// The configuration file the gateway runs (TOML): the register map and the names.
    #[arg(long, short)]
    pub config: PathBuf,
    /// The gateway's Modbus/TCP address; by default the configuration's
    /// `modbus.read_only_listen`, else `modbus.listen` (0.0.0.0 read as 127.0.0.1).
    #[arg(long, value_name = "HOST:PORT")]
    pub connect: Option<String>,
    /// Time between readings [ms].
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(50..=3_600_000))]
    pub interval_ms: u64,
    /// How long the connection and each read may take [ms].
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(10..=600_000))]
    pub timeout_ms: u64,
    /// One reading, then exit.
    #[arg(long)]
    pub once: bool,
    /// One JSON object (a line) per reading instead of the screen.
    #[arg(long)]
    pub json: bool,
}

/// Why `linegate status` could not show the gateway.
#[derive(Debug, thiserror::Error)]
pub enum StatusError {
    #[error("{0}")]
    Config(#[from] SettingsError),
    #[error("{config}: no Modbus/TCP listener is configured (modbus.enabled = false): give the gateway's address with --connect HOST:PORT")]
    NoListener { config: String },
    #[error("--connect {given:?}: {reason}")]
    Address { given: String, reason: String },
    #[error("cannot reach the gateway at {addr}: {source}")]
    Connect {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot reach the gateway at {addr}: no connection within {ms} ms")]
    ConnectTimeout { addr: SocketAddr, ms: u64 },
    #[error("the gateway at {addr} answered exception {code:02X} ({text}) to the read of {registers} (input registers {start} to {end})")]
    Exception {
        addr: SocketAddr,
        registers: String,
        start: u16,
        end: u16,
        code: u8,
        text: String,
    },
    #[error("the gateway at {addr} {short}")]
    Short {
        addr: SocketAddr,
        short: snapshot::ShortRead,
    },
    #[error("the read of {registers} from the gateway at {addr} failed: {reason}")]
    Read {
        addr: SocketAddr,
        registers: String,
        reason: String,
    },
    #[error("the gateway at {addr} did not answer the read of {registers} within {ms} ms")]
    ReadTimeout {
        addr: SocketAddr,
        registers: String,
        ms: u64,
    },
    #[error("the gateway at {addr} has {axes} axes and {buses} buses, the configuration {config} {config_axes} and {config_buses}: give the configuration that gateway runs")]
    OtherConfiguration {
        addr: SocketAddr,
        axes: u16,
        buses: u16,
        config: String,
        config_axes: usize,
        config_buses: usize,
    },
}

/// The address to read: `--connect`, else the read-only listener, else the listener (an
/// unspecified address, `0.0.0.0` or `::`, is this machine: the loopback).
pub fn connect_address(
    settings: &Settings,
    config: &str,
    given: Option<&str>,
) -> Result<SocketAddr, StatusError> {
    if let Some(given) = given {
        let bad = |reason: String| StatusError::Address {
            given: given.to_string(),
            reason,
        };
        return given
            .to_socket_addrs()
            .map_err(|e| bad(e.to_string()))?
            .next()
            .ok_or_else(|| bad("the name has no address".into()));
    }
    let m = settings
        .modbus
        .as_ref()
        .ok_or_else(|| StatusError::NoListener {
            config: config.to_string(),
        })?;
    let mut addr = m.read_only_listen.unwrap_or(m.listen);
    if addr.ip().is_unspecified() {
        addr.set_ip(match addr {
            SocketAddr::V4(_) => std::net::Ipv4Addr::LOCALHOST.into(),
            SocketAddr::V6(_) => std::net::Ipv6Addr::LOCALHOST.into(),
        });
    }
    Ok(addr)
}

/// A connection to the gateway and what to read on it.
struct Reading<'a> {
    settings: &'a Settings,
    config: String,
    map: &'a RegisterMap,
    spans: Vec<Span>,
    addr: SocketAddr,
    timeout: Duration,
    ctx: Option<Context>,
}

impl Reading<'_> {
    async fn connect(&self) -> Result<Context, StatusError> {
        let addr = self.addr;
        match tokio::time::timeout(self.timeout, tokio_modbus::client::tcp::connect(addr)).await {
            Ok(Ok(ctx)) => Ok(ctx),
            Ok(Err(source)) => Err(StatusError::Connect { addr, source }),
            Err(_) => Err(StatusError::ConnectTimeout {
                addr,
                ms: self.timeout.as_millis() as u64,
            }),
        }
    }

    /// One reading: every span, then the snapshot. A failure drops the connection (the next
    /// reading connects again).
    async fn snapshot(&mut self) -> Result<Snapshot, StatusError> {
        let result = self.read_all().await;
        if result.is_err() {
            self.ctx = None;
        }
        let reads = result?;
        let addr = self.addr;
        let values =
            Values::decode(self.map, &reads).map_err(|short| StatusError::Short { addr, short })?;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let snap = Snapshot::new(self.settings, self.map, &values, &addr.to_string(), now);
        let config_axes = snap.axes.len();
        let config_buses = snap.buses.len();
        if usize::from(snap.gateway.axis_count) != config_axes
            || usize::from(snap.gateway.bus_count) != config_buses
        {
            return Err(StatusError::OtherConfiguration {
                addr,
                axes: snap.gateway.axis_count,
                buses: snap.gateway.bus_count,
                config: self.config.clone(),
                config_axes,
                config_buses,
            });
        }
        Ok(snap)
    }

    async fn read_all(&mut self) -> Result<Vec<(Span, Vec<u16>)>, StatusError> {
        let mut ctx = match self.ctx.take() {
            Some(c) => c,
            None => self.connect().await?,
        };
        let (addr, ms) = (self.addr, self.timeout.as_millis() as u64);
        let mut reads = Vec::with_capacity(self.spans.len());
        for span in &self.spans {
            let registers = span.names(self.map);
            let read = ctx.read_input_registers(span.start, span.count);
            let words = match tokio::time::timeout(self.timeout, read).await {
                Err(_) => {
                    return Err(StatusError::ReadTimeout {
                        addr,
                        registers,
                        ms,
                    })
                }
                Ok(Err(e)) => {
                    return Err(StatusError::Read {
                        addr,
                        registers,
                        reason: e.to_string(),
                    })
                }
                Ok(Ok(Err(code))) => {
                    return Err(StatusError::Exception {
                        addr,
                        registers,
                        start: span.start,
                        end: span.start + span.count - 1,
                        code: u8::from(code),
                        text: code.to_string(),
                    })
                }
                Ok(Ok(Ok(words))) => words,
            };
            reads.push((span.clone(), words));
        }
        self.ctx = Some(ctx);
        Ok(reads)
    }
}

/// How the readings are shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Output {
    /// Redrawn in place (stdout is a terminal).
    Terminal,
    /// One screen after the other (a pipe, a file, or `--once`).
    Plain,
    Json,
}

/// Cursor home; each line then clears to its end, and the rest of the screen is cleared.
const HOME: &str = "\x1b[H";
const CLEAR_LINE: &str = "\x1b[K";
const CLEAR_BELOW: &str = "\x1b[J";
const CLEAR_SCREEN: &str = "\x1b[2J";

/// A reading as `output` shows it.
fn show(output: Output, snap: &Snapshot) -> String {
    match output {
        Output::Json => {
            let mut s = serde_json::to_string(snap).unwrap_or_else(|e| {
                serde_json::json!({ "error": format!("cannot encode the snapshot: {e}") })
                    .to_string()
            });
            s.push('\n');
            s
        }
        Output::Plain => format!("{}\n", screen::render(snap)),
        Output::Terminal => redraw(&screen::render(snap)),
    }
}

/// `text` drawn over the terminal's screen from its top left.
fn redraw(text: &str) -> String {
    let mut out = String::from(HOME);
    for line in text.lines() {
        out.push_str(line);
        out.push_str(CLEAR_LINE);
        out.push('\n');
    }
    out.push_str(CLEAR_BELOW);
    out
}

/// Runs `linegate status`; an error is the command's failure (exit status 1).
pub fn run(args: &StatusArgs) -> Result<(), StatusError> {
    let settings = Settings::load(&args.config)?;
    let config = args.config.display().to_string();
    let addr = connect_address(&settings, &config, args.connect.as_deref())?;
    let map = RegisterMap::new(&settings);
    let output = if args.json {
        Output::Json
    } else if !args.once && std::io::IsTerminal::is_terminal(&std::io::stdout()) {
        Output::Terminal
    } else {
        Output::Plain
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| StatusError::Read {
            addr,
            registers: "anything".into(),
            reason: format!("no async runtime: {e}"),
        })?;
    let mut reading = Reading {
        settings: &settings,
        config,
        spans: snapshot::plan(&map),
        map: &map,
        addr,
        timeout: Duration::from_millis(args.timeout_ms),
        ctx: None,
    };
    let interval = Duration::from_millis(args.interval_ms);
    rt.block_on(async {
        let mut first = true;
        let mut ticks = tokio::time::interval(interval);
        ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            ticks.tick().await;
            let text = match reading.snapshot().await {
                Ok(snap) => {
                    let mut text = show(output, &snap);
                    if first && output == Output::Terminal {
                        text.insert_str(0, CLEAR_SCREEN);
                    }
                    text
                }
                Err(e) if first || args.once => return Err(e),
                Err(e) => {
                    let line = format!(
                        "linegate status: {e}; trying again every {} ms",
                        args.interval_ms
                    );
                    match output {
                        Output::Terminal => redraw(&line),
                        _ => {
                            eprintln!("{line}");
                            continue;
                        }
                    }
                }
            };
            first = false;
            let mut stdout = std::io::stdout().lock();
            // A reader that went away ends the process by SIGPIPE (see main); another
            // failure to write ends the view.
            if stdout
                .write_all(text.as_bytes())
                .and_then(|()| stdout.flush())
                .is_err()
            {
                return Ok(());
            }
            if args.once {
                return Ok(());
            }
        }
    })
}
