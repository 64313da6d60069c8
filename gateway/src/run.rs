//! `linegate run --config PATH`: the service.
//!
//! Threads: one per bus runs the cycle ([`crate::runner`]); the tokio runtime serves Modbus/TCP,
//! writes the status log lines and waits for SIGINT/SIGTERM. On a signal every bus makes a
//! controlled stop (quick stop, then disable) and the process exits 0.
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;

use crate::bus_link::{BusLink, LinkEvent, Opener};
use crate::engine::{BusEngine, EngineEvent};
use crate::image::bus_error;
use crate::image::{status_bits as sb, ProcessImage};
use crate::modbus::server::{serve, serve_tls, Handler, ListenerConfig, TlsListener};
use crate::modbus::RegisterMap;
use crate::runner::{run_bus, BusEvent, RunnerConfig, RunnerExit};
use crate::settings::{BusKind, LayoutChoice, Settings};
use crate::transport::socketcan::{interface_ready, SocketCanTransport};
use crate::transport::{CanTransport, TransportError};
use crate::watchdog::{ExpiryCause, WatchdogEvent};

/// Nice value of the tokio runtime's threads (the Modbus/TCP server, the status log, the
/// signals). The bus threads keep nice 0 (or SCHED_FIFO, see `gateway.realtime_priority`), so
/// under CFS a waking bus thread preempts a busy Modbus thread at once. Measured with
/// `scripts/modbus-isolation` (README, "Does the Modbus side disturb the cycle?"): with the
/// server at nice 0, eight clients polling back to back tripled the p99 of the cycle's lateness;
/// at 19 the server still answered about 120 000 requests/s.
pub const MODBUS_THREAD_NICE: i32 = 19;

/// Sets the nice value of the calling thread (on Linux `setpriority` with who = 0 acts on the
/// calling thread only). Raising it needs no privilege; a failure leaves the thread as it was.
#[allow(unsafe_code)]
fn set_thread_nice(nice: i32) {
    // SAFETY: plain integers, no pointers.
    unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
}

/// Options of `linegate run` besides the configuration.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Stop after this long (for tests and demos); run until a signal otherwise.
    pub duration: Option<Duration>,
    /// Write a per-cycle CSV trace of the axis of this name to this file.
    pub trace: Option<(String, std::path::PathBuf)>,
    /// `--demo`: run the built-in pattern on the axes of every bus, SocketCAN ones too, until
    /// a PLC writes (a commissioning aid); without it only simulated buses run it.
    pub demo: bool,
}

/// The log of one bus' events: what the lines name, made once at start (an event formats only
/// its own line).
#[derive(Debug, Clone)]
pub struct BusLog {
    name: String,
    /// What a PLC watchdog expiry quick-stops ("axes a, b; groups g"), and what it leaves.
    stopped: String,
    heaters: String,
    image: Arc<ProcessImage>,
}

impl BusLog {
    pub fn new(bus: &crate::settings::BusSettings, image: Arc<ProcessImage>) -> Self {
        let list = |what: &str, names: Vec<&str>| {
            (!names.is_empty()).then(|| format!("{what} {}", names.join(", ")))
        };
        let stopped: Vec<String> = [
            list("axes", bus.axes.iter().map(|a| a.name.as_str()).collect()),
            list(
                "groups",
                bus.groups.iter().map(|g| g.name.as_str()).collect(),
            ),
        ]
        .into_iter()
        .flatten()
        .collect();
        let heaters = bus
            .heaters
            .iter()
            .map(|h| h.name.as_str())
            .collect::<Vec<_>>();
        Self {
            name: bus.name.clone(),
            stopped: if stopped.is_empty() {
                "nothing (no axis or group on this bus)".into()
            } else {
                stopped.join("; ")
            },
            heaters: if heaters.is_empty() {
                String::new()
            } else {
                format!("; heaters {} left as they are", heaters.join(", "))
            },
            image,
        }
    }

    /// Logs one event of the bus' runner.
    pub fn event(&self, ev: BusEvent) {
        log_event(self, ev)
    }

    fn watchdog(&self, ev: WatchdogEvent) {
        let bus = self.name.as_str();
        let peers = self.image.plc_peers();
        let shown =
            |p: Option<std::net::SocketAddr>| p.map_or_else(|| "?".into(), |p| p.to_string());
        match ev {
            WatchdogEvent::Expired {
                cause,
                timeout,
                unchanged_for,
                echo,
            } => {
                let timeout_ms = timeout.as_millis() as u64;
                let (cause_name, peer, why) = match cause {
                    ExpiryCause::Timeout => (
                        "timeout",
                        shown(peers.controller),
                        format!(
                            "gateway.watchdog unchanged ({echo}) for {:.1} ms, longer than modbus.watchdog_timeout_ms = {timeout_ms}",
                            unchanged_for.as_secs_f64() * 1000.0
                        ),
                    ),
                    ExpiryCause::ConnectionClosed => {
                        let peer = shown(peers.lost);
                        let why = format!("the connection holding control ({peer}) closed");
                        ("connection_closed", peer, why)
                    }
                };
                tracing::warn!(
                    bus,
                    cause = cause_name,
                    peer = %peer,
                    timeout_ms,
                    "PLC watchdog expired: {why}; quick-stopped: {}{}; no motion resumes until the PLC feeds it again and sets a motion bit anew",
                    self.stopped,
                    self.heaters
                )
            }
            WatchdogEvent::Recovered { expired_for, echo } => tracing::info!(
                bus,
                peer = %shown(peers.controller),
                expired_ms = expired_for.as_millis() as u64,
                "PLC watchdog fed again (gateway.watchdog = {echo}) after {} ms expired; motion bits still set from before the expiry stay inhibited until set anew",
                expired_for.as_millis()
            ),
        }
    }
}

fn log_homing(
    bus: &str,
    axis: &str,
    node: u8,
    event: crate::axis::HomingEvent,
    user_per_rad: f64,
    unit: &str,
) {
    use crate::axis::{HomingEvent, HomingFailure};
    match event {
        HomingEvent::Started { method } => {
            tracing::info!(bus, axis, node, "homing started (method {method})")
        }
        HomingEvent::Homed { position_rad } => tracing::info!(
            bus,
            axis,
            node,
            "homed: at {:.3} {unit}, back in the cyclic mode",
            position_rad * user_per_rad
        ),
        HomingEvent::Interrupted => tracing::warn!(
            bus,
            axis,
            node,
            "homing interrupted (halt, quick stop, disable or fault): the axis is not homed"
        ),
        HomingEvent::Failed(why) => {
            let why = match why {
                HomingFailure::DriveError => {
                    "the drive reports a homing error (statusword bit 13)".to_string()
                }
                HomingFailure::Timeout => "no homing attained within homing.timeout_s".to_string(),
                HomingFailure::ModeRefused(code) => format!(
                    "the drive refused the mode switch (6060h): SDO abort {code:#010x} ({})",
                    drives::sdo::SdoAbortCode::from_code(code)
                        .map_or("unknown abort code", |c| c.description())
                ),
            };
            tracing::error!(bus, axis, node, "homing failed (fault 0xFF0B): {why}")
        }
    }
}

fn log_event(log: &BusLog, ev: BusEvent) {
    let bus = log.name.as_str();
    let ev = match ev {
        BusEvent::Engine(ev) => ev,
        BusEvent::Link(ev) => return log_link_event(bus, ev),
        BusEvent::Watchdog(ev) => return log.watchdog(ev),
    };
    match ev {
        EngineEvent::Booted { axis, node } => {
            tracing::info!(bus, axis, node, "drive booted, configured and started")
        }
        EngineEvent::Homing {
            axis,
            node,
            event,
            user_per_rad,
            unit,
        } => log_homing(bus, &axis, node, event, user_per_rad, &unit),
        EngineEvent::BootFailed { axis, error } => {
            tracing::error!(bus, axis, "boot failed: {error}")
        }
        EngineEvent::HeartbeatLost { axis, node } => tracing::error!(
            bus,
            axis,
            node,
            "heartbeat lost: axis stopped (fault 0xFF01)"
        ),
        EngineEvent::Rebooted { axis, node } => {
            tracing::warn!(
                bus,
                axis,
                node,
                "drive rebooted: reconfiguring; the axis waits for a fault reset"
            )
        }
        EngineEvent::Emcy {
            axis,
            node,
            code,
            name,
        } => {
            tracing::warn!(
                bus,
                axis,
                node,
                "EMCY {code:#06x} ({})",
                name.unwrap_or("manufacturer-specific")
            )
        }
        EngineEvent::DriveErrorHistory {
            axis,
            node,
            reported,
            entries,
            aborted,
            ..
        } => {
            // Each entry: the error code (low word) and the manufacturer's information.
            let list: Vec<String> = entries
                .iter()
                .map(|e| {
                    let code = (*e & 0xFFFF) as u16;
                    let name = crate::engine::fault_name(code).unwrap_or("manufacturer-specific");
                    format!("{e:#010x} ({name})")
                })
                .collect();
            match aborted {
                None => tracing::warn!(
                    bus,
                    axis,
                    node,
                    reported,
                    "drive error history (1003h), newest first: {}",
                    if list.is_empty() { "empty".to_string() } else { list.join(", ") }
                ),
                Some(code) => tracing::warn!(
                    bus,
                    axis,
                    node,
                    reported,
                    "drive error history (1003h) read stopped by SDO abort {code:#010x} ({}); read so far: {}",
                    drives::sdo::SdoAbortCode::from_code(code).map_or("unknown abort code", |c| c.description()),
                    list.join(", ")
                ),
            }
        }
        EngineEvent::Supervision {
            axis,
            node,
            missing,
            supervised,
            allowed,
        } => {
            let missing = if missing.is_empty() {
                "nothing that watches the gateway (supervision is off in [bus.master])".to_string()
            } else {
                missing.join(", ")
            };
            if supervised {
                tracing::warn!(
                    bus,
                    axis,
                    node,
                    "the node lacks {missing}; it still stops by itself when the gateway stops"
                )
            } else if allowed {
                tracing::warn!(
                    bus,
                    axis,
                    node,
                    "UNSUPERVISED: the node lacks {missing}, so it keeps its last torque or power if the gateway stops; running it because allow_unsupervised = true"
                )
            } else {
                tracing::error!(
                    bus,
                    axis,
                    node,
                    "refused: the node lacks {missing}, so it would keep its last torque or power if the gateway stops (fault 0xFF08); set allow_unsupervised = true for it to accept that"
                )
            }
        }
        EngineEvent::AxisFault {
            axis,
            node,
            code,
            name,
            error_rad,
        } => tracing::error!(
            bus,
            axis,
            node,
            fault_code = code,
            error_rad,
            "AXIS FAULT {code:#06x} ({}): the axis is stopped until the PLC's fault reset",
            name.unwrap_or("manufacturer-specific")
        ),
        EngineEvent::PlcTakeover { kind, name, demo } => tracing::warn!(
            bus,
            unit = kind,
            name,
            "PLC takeover: the PLC commands {kind} {name:?} from now on{}; the blocks it has not written run on as they were",
            if demo { " (its demo pattern stops)" } else { "" }
        ),
        EngineEvent::AxisFaultCleared { axis, node, code } => {
            tracing::info!(bus, axis, node, "fault {code:#06x} reset by the PLC")
        }
        EngineEvent::FrictionCondition(change) => log_friction(bus, &change),
        EngineEvent::RegistrationAlarm {
            axis,
            node,
            raised: true,
            missed_in_row,
        } => tracing::warn!(
            bus,
            axis,
            node,
            missed_in_row,
            "REGISTRATION ALARM: {missed_in_row} print marks missed in a row (the eye, the print or the film); the film runs on uncorrected"
        ),
        EngineEvent::RegistrationAlarm { axis, node, .. } => {
            tracing::info!(bus, axis, node, "registration alarm cleared by the PLC")
        }
        EngineEvent::HeartbeatResumed { axis, node } => tracing::warn!(
            bus,
            axis,
            node,
            "heartbeat back without a boot-up: booting the node again; it waits for a fault reset"
        ),
    }
}

/// A change of an axis' friction condition: a warning is a WARN event, an alarm an ERROR
/// (maintenance's, not the PLC's: the axis runs on), the rest INFO.
fn log_friction(bus: &str, change: &crate::engine::FrictionChange) {
    use control::condition::Condition::*;
    let (axis, node) = (change.axis.as_str(), change.node);
    let (sliding_nm, drift_pct, baseline_nm) = (
        round3(change.sliding_nm),
        round1(change.drift_pct),
        round3(change.baseline_nm),
    );
    match (change.from, change.to) {
        (_, Alarm) => tracing::error!(
            bus, axis, node, sliding_nm, drift_pct, baseline_nm,
            "FRICTION ALARM: the torque to slide is {drift_pct:+} % off its baseline (wear, lubrication, a tight roll or a jam; less: a broken belt); the axis runs on"
        ),
        (_, Warning) => tracing::warn!(
            bus, axis, node, sliding_nm, drift_pct, baseline_nm,
            "friction warning: the torque to slide is {drift_pct:+} % off its baseline"
        ),
        (Learning, Normal) => tracing::info!(
            bus, axis, node, baseline_nm,
            "friction baseline learnt: {baseline_nm} N m to slide"
        ),
        (_, Normal) => tracing::info!(
            bus, axis, node, sliding_nm, drift_pct, baseline_nm,
            "friction back within its warning threshold ({drift_pct:+} %)"
        ),
        (_, Learning) => tracing::info!(
            bus, axis, node,
            "friction baseline forgotten (a relearn command, the PLC's or maintenance's): learning a new one"
        ),
    }
}

fn log_link_event(bus: &str, ev: LinkEvent) {
    match ev {
        LinkEvent::Faulted { code, error } => tracing::error!(
            bus,
            code,
            cause = bus_error::name(code),
            "BUS FAULT: {error}; every node on the bus is offline with fault 0xFF09 (the drives stop by themselves); reopening the interface"
        ),
        LinkEvent::StillDown { attempts, error } => tracing::warn!(
            bus,
            attempts,
            "the interface is still unusable: {error}; trying again"
        ),
        LinkEvent::Reopened { attempts } => tracing::warn!(
            bus,
            attempts,
            "interface open again: booting every drive again; the axes wait for a fault reset"
        ),
        LinkEvent::Recovered => {
            tracing::info!(bus, "bus recovered: every drive has been through its boot")
        }
        LinkEvent::TxTrouble { retried, dropped } => tracing::warn!(
            bus,
            retried,
            dropped,
            "transmit queue full: sends retried, and dropped after the cycle's budget"
        ),
        LinkEvent::NoKernelSync { error } => tracing::warn!(
            bus,
            "the kernel cannot send this bus' SYNC ({error}): the bus thread sends it, timed by its own clock"
        ),
        LinkEvent::SyncSilent { cycles } => tracing::warn!(
            bus,
            cycles,
            "no SYNC seen on the bus though the kernel sends it: the cycles run on the thread's clock; setting the kernel's SYNC up again"
        ),
    }
}

/// The link of a bus: its transport and, on SocketCAN, how to open it again after a fault.
fn open_link(bus: &crate::settings::BusSettings) -> anyhow::Result<BusLink> {
    match &bus.kind {
        BusKind::SocketCan { interface } => {
            let name = interface.clone();
            let opener: Opener = Box::new(move || reopen_socketcan(&name));
            let link = match SocketCanTransport::open(interface) {
                Ok(t) => BusLink::new(Box::new(t), Some(opener)),
                Err(e) => {
                    // This bus' nodes stay offline (bus ok clear, bus state "not opened");
                    // the interface is tried again with a backoff, the other buses run.
                    tracing::error!(
                        bus = bus.name,
                        "cannot open the bus: {e}; its nodes stay offline until it can be opened"
                    );
                    BusLink::not_opened(opener, &e)
                }
            }
            .with_bitrate(bus.bitrate);
            Ok(if bus.sync_by_kernel {
                link.with_kernel_sync(crate::engine::sync_frames(bus.sync_counter), bus.cycle)
            } else {
                link
            })
        }
        BusKind::Sim => Ok(
            BusLink::new(Box::new(crate::sim_bus::SimTransport::new(bus)?), None)
                .with_bitrate(bus.bitrate),
        ),
    }
}

/// Opens a SocketCAN interface again after a fault, once it is up, has its carrier and its
/// controller (where it reports one) is no longer bus-off or error passive.
fn reopen_socketcan(interface: &str) -> Result<Box<dyn CanTransport>, TransportError> {
    let refuse = |errno| TransportError::Io {
        interface: interface.to_string(),
        source: std::io::Error::from_raw_os_error(errno),
    };
    if !std::path::Path::new("/sys/class/net")
        .join(interface)
        .exists()
    {
        return Err(TransportError::NoSuchInterface {
            interface: interface.to_string(),
        });
    }
    if !interface_ready(interface) {
        return Err(refuse(libc::ENETDOWN));
    }
    if let Ok(iface) = ::socketcan::CanInterface::open(interface) {
        use ::socketcan::nl::CanState;
        if matches!(
            iface.state(),
            Ok(Some(CanState::BusOff | CanState::ErrorPassive))
        ) {
            return Err(refuse(libc::ENETDOWN));
        }
    }
    Ok(Box::new(SocketCanTransport::open(interface)?))
}

/// The Modbus listeners, bound before any bus starts.
struct Listeners {
    read_write: tokio::net::TcpListener,
    read_only: Option<tokio::net::TcpListener>,
    /// The Modbus/TCP Security listener and its TLS configuration.
    tls: Option<(tokio::net::TcpListener, TlsListener)>,
}

async fn bind_listeners(
    m: &crate::settings::validated::ModbusSettings,
) -> anyhow::Result<Listeners> {
    let read_write = tokio::net::TcpListener::bind(m.listen)
        .await
        .with_context(|| format!("modbus.listen {}", m.listen))?;
    let read_only = match m.read_only_listen {
        Some(ro) => Some(
            tokio::net::TcpListener::bind(ro)
                .await
                .with_context(|| format!("modbus.read_only_listen {ro}"))?,
        ),
        None => None,
    };
    let tls = match &m.tls {
        Some(t) => {
            // Built before binding: a configuration `check` accepted builds here too.
            let tls = TlsListener::from_settings(t)
                .map_err(|(key, reason)| anyhow::anyhow!("{key}: {reason}"))?;
            warn_if_key_readable(&t.key_path);
            let l = tokio::net::TcpListener::bind(t.listen)
                .await
                .with_context(|| format!("modbus.tls.listen {}", t.listen))?;
            Some((l, tls))
        }
        None => None,
    };
    Ok(Listeners {
        read_write,
        read_only,
        tls,
    })
}

/// Runs the service until a signal (or `opts.duration`).
pub fn run(path: &Path, opts: RunOptions) -> anyhow::Result<()> {
    let settings = Settings::load(path)?;
    // The check of `linegate check`, before any bus is opened: a drive whose EDS says it cannot
    // take the boot stops the whole start (its boot would fail, or leave it unsupervised).
    let (eds, eds_ok) = crate::eds_check::check_settings(&settings, &path.display().to_string())?;
    for line in eds.lines() {
        tracing::info!("{line}");
    }
    for bus in settings.buses.iter().filter(|b| !b.axes.is_empty()) {
        let why = match &bus.layout_choice {
            LayoutChoice::Auto(why) => format!("pdo_layout = \"auto\": {why}"),
            _ => "configured".to_string(),
        };
        tracing::info!(
            bus = bus.name,
            "PDO layout {} ({why})",
            bus.pdo_layout.as_str()
        );
    }
    if !eds_ok {
        anyhow::bail!(
            "{}: a drive's EDS says it cannot take the boot; not starting (run `linegate check --config {}` for the list)",
            path.display(),
            path.display()
        );
    }
    let total = |f: fn(&crate::settings::BusSettings) -> usize| -> usize {
        settings.buses.iter().map(f).sum()
    };
    let image = ProcessImage::with_masters(
        total(|b| b.axes.len()),
        total(|b| b.groups.len()),
        total(|b| b.heaters.len()),
        total(|b| b.masters.len()),
        settings.buses.len(),
    );
    image.update_status(|s| {
        for (i, b) in settings.buses.iter().enumerate() {
            s.gateway.bus_load[i] = b.plan().load().load;
        }
    });
    let map = Arc::new(RegisterMap::new(&settings));
    let stop = Arc::new(AtomicBool::new(false));
    // The demo pattern runs on simulated buses only, unless asked for with --demo: a real
    // axis never moves without a PLC or an explicit request.
    let demo_on = |b: &crate::settings::BusSettings| opts.demo || b.kind == BusKind::Sim;
    let demo = settings.buses.iter().any(demo_on);

    // Everything that can fail at startup fails before any drive is touched: a busy Modbus
    // port must not reset the line's drives for nothing.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .on_thread_start(|| set_thread_nice(MODBUS_THREAD_NICE))
        .enable_all()
        .build()?;
    let listeners = match &settings.modbus {
        Some(m) => Some(rt.block_on(bind_listeners(m))?),
        None => None,
    };
    let metrics_listener = match settings.metrics_listen {
        Some(a) => Some(
            rt.block_on(tokio::net::TcpListener::bind(a))
                .with_context(|| format!("metrics.listen {a}"))?,
        ),
        None => None,
    };

    let sparkplug_tls = match &settings.sparkplug {
        Some(sp) => crate::sparkplug::client_tls(sp)
            .map_err(|(key, reason)| anyhow::anyhow!("`{key}` {reason}"))?,
        None => None,
    };

    let mut runners = Vec::new();
    let mut trace_writer = None;
    let mut trace_target = None;
    if let Some((axis, file)) = &opts.trace {
        let found = settings.buses.iter().enumerate().find_map(|(b, bus)| {
            bus.axes
                .iter()
                .position(|a| &a.name == axis)
                .map(|i| (b, i))
        });
        let Some((b, i)) = found else {
            anyhow::bail!(
                "--trace-axis {axis:?}: no axis of that name in {}",
                path.display()
            );
        };
        let out = std::fs::File::create(file)
            .with_context(|| format!("--trace-file {}", file.display()))?;
        let (tx, handle) = crate::trace::start(out, 100_000);
        trace_writer = Some(handle);
        trace_target = Some((b, i, tx));
        tracing::info!(axis, file = %file.display(), "writing a per-cycle trace");
    }
    let (mut offset, mut group_offset, mut heater_offset) = (0, 0, 0);
    let mut master_offset = 0;
    // The buses whose thread runs (a sim bus that could not be built has none).
    let mut running = Vec::new();
    // The PLC's SDO requests (CiA 309-2), one queue per bus thread.
    let (sdo_gate, sdo_queues) = crate::sdo_gate::SdoGate::new(settings.buses.len());
    for ((i, bus), queue) in settings.buses.iter().enumerate().zip(sdo_queues) {
        let mut engine = BusEngine::new(bus, demo_on(bus));
        engine.attach_access(queue);
        let cfg = RunnerConfig {
            bus_index: i,
            axis_offset: offset,
            group_offset,
            heater_offset,
            master_offset,
            watchdog_timeout: settings.modbus.as_ref().and_then(|m| m.watchdog_timeout),
            spin: Duration::from_micros(50),
            realtime: settings.realtime,
        };
        offset += bus.axes.len();
        group_offset += bus.groups.len();
        heater_offset += bus.heaters.len();
        master_offset += bus.masters.len();
        let link = match open_link(bus) {
            Ok(l) => l,
            Err(e) => {
                // The in-process simulator could not be built: nothing will retry that.
                tracing::error!(
                    bus = bus.name,
                    "cannot start the bus: {e:#}; its nodes stay offline"
                );
                continue;
            }
        };
        let (image, stop) = (image.clone(), stop.clone());
        let log = BusLog::new(bus, image.clone());
        let trace = match trace_target.take() {
            Some((b, axis, tx)) if b == i => Some((axis, tx)),
            other => {
                trace_target = other;
                None
            }
        };
        tracing::info!(
            bus = bus.name,
            axes = bus.axes.len(),
            cycle_us = bus.cycle.as_micros() as u64,
            load_pct = round1(bus.plan().load().load * 100.0),
            "bus started"
        );
        running.push((i, bus.name.clone()));
        runners.push((
            bus.name.clone(),
            std::thread::Builder::new()
                .name(format!("bus-{}", bus.name))
                .spawn(move || {
                    run_bus(engine, link, image, cfg, stop, trace, move |ev| {
                        log.event(ev)
                    })
                })?,
        ));
    }
    if opts.demo {
        tracing::warn!("demo (--demo): every axis, on every bus, runs a built-in motion pattern until a PLC writes to the Modbus registers");
    } else if demo {
        tracing::info!("demo: the simulated axes run a built-in motion pattern until a PLC writes to the Modbus registers");
    }
    if settings
        .modbus
        .as_ref()
        .is_some_and(|m| m.watchdog_timeout.is_none())
    {
        tracing::warn!("PLC watchdog off (modbus.watchdog_timeout_ms = 0): motion a PLC commanded goes on if the PLC hangs or its connection closes");
    }

    rt.block_on(async {
        if let (Some(m), Some(bound)) = (&settings.modbus, listeners) {
            // serve() retries accept() errors and never returns; its task can end only by a
            // panic, which is logged here rather than lost with the join handle.
            let spawn_serve = |what: &'static str, l: tokio::net::TcpListener, ro: bool| {
                let addr = l.local_addr().map(|a| a.to_string()).unwrap_or_default();
                let handler = Handler::new(image.clone(), map.clone(), ro)
                    .with_sdo(sdo_gate.clone(), m.sdo.clone());
                let task = tokio::spawn(serve(l, handler, ListenerConfig::from_settings(m, ro)));
                tokio::spawn(async move {
                    let Err(e) = task.await;
                    tracing::error!(
                        listener = addr,
                        "modbus: the {what} listener ended: {e}; no new Modbus connection is accepted on it"
                    );
                });
            };
            let Listeners {
                read_write: listener,
                read_only,
                tls,
            } = bound;
            tracing::info!("modbus: listening on {}", listener.local_addr()?);
            if !m.reserved_for.is_empty() {
                let list: Vec<String> =
                    m.reserved_for.iter().map(|a| format!("{}/{}", a.addr, a.prefix)).collect();
                tracing::info!(
                    "modbus: {} of the {} slots kept for modbus.reserved_for {}",
                    m.reserved_connections,
                    m.max_connections,
                    list.join(", ")
                );
            }
            spawn_serve("read-write", listener, false);
            if let Some(l) = read_only {
                tracing::info!("modbus: read-only listener on {}", l.local_addr()?);
                spawn_serve("read-only", l, true);
            }
            if let (Some(t), Some((l, tls))) = (&m.tls, tls) {
                let addr = l.local_addr()?;
                let roles: Vec<String> =
                    t.roles.iter().map(|(r, g)| format!("{r} = {}", g.name())).collect();
                tracing::info!(
                    "modbus: Modbus/TCP Security (TLS 1.2/1.3, client certificates) on {addr}; roles: {}",
                    roles.join(", ")
                );
                // The PLC may command over TLS: the read-write listener's slots and reservation.
                let cfg = ListenerConfig::from_settings(m, false);
                let handler = Handler::new(image.clone(), map.clone(), false)
                    .with_sdo(sdo_gate.clone(), m.sdo.clone());
                let task = tokio::spawn(serve_tls(l, handler, cfg, tls));
                tokio::spawn(async move {
                    let Err(e) = task.await;
                    tracing::error!(
                        listener = addr.to_string(),
                        "modbus: the TLS listener ended: {e}; no new Modbus/TCP Security connection is accepted on it"
                    );
                });
            }
        }
        let command_service = crate::command_socket::CommandService {
            gate: sdo_gate.clone(),
            nodes: settings
                .buses
                .iter()
                .map(|b| {
                    b.axes
                        .iter()
                        .map(|a| a.node_id)
                        .chain(b.heaters.iter().map(|h| h.node_id))
                        .collect()
                })
                .collect(),
            timeout: settings.modbus.as_ref().map_or_else(
                || crate::settings::validated::PlcSdo::default().timeout,
                |m| m.sdo.timeout,
            ),
        };
        // The line matters more than the command socket: one that cannot be made is an error
        // in the log, and the gateway runs on without it.
        if let Some(path) = &settings.command_socket {
            match crate::command_socket::bind(path) {
                Ok(l) => {
                    tracing::info!(
                        socket = %path.display(),
                        "command socket: CiA 309-3 command lines on {} (linegate sdo --socket)",
                        path.display()
                    );
                    tokio::spawn(crate::command_socket::serve(l, command_service.clone()));
                }
                Err(e) => tracing::error!(
                    socket = %path.display(),
                    "command socket: cannot listen on {}: {e} (gateway.command_socket); the gateway runs without it",
                    path.display()
                ),
            }
        }
        if let Some(addr) = settings.command_tcp {
            match tokio::net::TcpListener::bind(addr).await {
                Ok(l) => {
                    let at = l.local_addr().map_or(addr, |a| a);
                    tracing::info!(
                        "command socket: CiA 309-3 command lines on tcp {at} (linegate sdo --socket {at})"
                    );
                    tokio::spawn(crate::command_socket::serve_tcp(l, command_service));
                }
                Err(e) => tracing::error!(
                    "command socket: cannot listen on tcp {addr}: {e} (gateway.command_tcp); the gateway runs without it"
                ),
            }
        }
        if let Some(l) = metrics_listener {
            let addr = l.local_addr()?;
            tracing::info!("metrics: Prometheus endpoint on http://{addr}/metrics");
            let exporter = Arc::new(crate::metrics::Exporter {
                layout: crate::metrics::Layout::new(&settings),
                image: image.clone(),
                map: map.clone(),
            });
            let task = tokio::spawn(crate::metrics::serve(l, exporter));
            tokio::spawn(async move {
                if let Err(e) = task.await {
                    tracing::error!("metrics: the endpoint ended: {e}; no scrape is answered");
                }
            });
        }
        let edge_node = settings.sparkplug.clone().map(|sp| {
            crate::sparkplug::EdgeNode::start(
                sp,
                sparkplug_tls.clone(),
                &crate::metrics::Layout::new(&settings),
                crate::sparkplug::Sources {
                    image: image.clone(),
                    map: map.clone(),
                },
            )
        });
        if let Some(every) = settings.status_interval {
            let (image, settings) = (image.clone(), settings.clone());
            tokio::spawn(async move {
                let mut iv = tokio::time::interval(every);
                iv.tick().await;
                loop {
                    iv.tick().await;
                    log_status(&settings, &image);
                }
            });
        }
        if let Some(file) = settings.friction_baseline_file.clone() {
            tokio::spawn(keep_baselines(file, settings.clone(), image.clone()));
        }
        let notifier = crate::sd_notify::Notifier::from_env().map(std::sync::Arc::new);
        if let Some(n) = &notifier {
            tokio::spawn(notify_systemd(n.clone(), image.clone(), running.clone()));
        }
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
        let sleep = async {
            match opts.duration {
                Some(d) => tokio::time::sleep(d).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => tracing::info!("SIGINT: controlled stop"),
            _ = term.recv() => tracing::info!("SIGTERM: controlled stop"),
            _ = sleep => tracing::info!("run time over: controlled stop"),
        }
        if let Some(n) = &notifier {
            if let Err(e) = n.send("STOPPING=1") {
                tracing::warn!("systemd notification STOPPING=1 not sent: {e}");
            }
        }
        // The plant's systems learn of the stop first: NDEATH while the drives still run.
        if let Some(node) = edge_node {
            node.stop().await;
        }
        anyhow::Ok(())
    })?;
    stop.store(true, Ordering::Relaxed);
    for (name, h) in runners {
        match h.join() {
            Ok(RunnerExit::Stopped) => tracing::info!(bus = name, "bus stopped, drives disabled"),
            Err(_) => tracing::error!(bus = name, "bus thread panicked"),
        }
    }
    drop(trace_target);
    if let Some(h) = trace_writer {
        match h.join() {
            Ok(Ok(rows)) => tracing::info!(rows, "trace written"),
            Ok(Err(e)) => tracing::error!("trace file: {e}"),
            Err(_) => tracing::error!("trace writer panicked"),
        }
    }
    Ok(())
}

/// The `Type=notify` protocol (see `sd_notify`): READY=1 once every running bus thread has
/// cycled (the listeners are bound before this task starts), then, if systemd asked for a
/// watchdog, WATCHDOG=1 at half its period while every bus thread still cycles. A bus that
/// stops cycling gets an ERROR and no ping: systemd restarts the service after `WatchdogSec`.
async fn notify_systemd(
    n: std::sync::Arc<crate::sd_notify::Notifier>,
    image: Arc<ProcessImage>,
    running: Vec<(usize, String)>,
) {
    let counts = |image: &ProcessImage| -> Vec<u64> {
        let s = image.status();
        running
            .iter()
            .map(|(b, _)| s.gateway.bus_cycles.get(*b).copied().unwrap_or(0))
            .collect()
    };
    let mut check = crate::sd_notify::CyclingCheck::default();
    while check.check(&counts(&image)).is_err() {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let ready = format!(
        "READY=1\nSTATUS=running, {} bus threads cycling",
        running.len()
    );
    match n.send(&ready) {
        Ok(()) => tracing::info!("systemd: ready"),
        Err(e) => tracing::warn!("systemd notification READY=1 not sent: {e}"),
    }
    let Some(period) = n.watchdog() else {
        return;
    };
    let mut every = tokio::time::interval(period / 2);
    every.tick().await;
    let mut stalled_before = false;
    loop {
        every.tick().await;
        match check.check(&counts(&image)) {
            Ok(()) => {
                stalled_before = false;
                if let Err(e) = n.send("WATCHDOG=1") {
                    tracing::warn!("systemd watchdog ping not sent: {e}");
                }
            }
            Err(stalled) => {
                if !stalled_before {
                    let names: Vec<&str> = stalled
                        .iter()
                        .filter_map(|&k| running.get(k))
                        .map(|(_, name)| name.as_str())
                        .collect();
                    tracing::error!(
                        buses = ?names,
                        "a bus thread stopped cycling: no systemd watchdog ping (systemd restarts the service after WatchdogSec)"
                    );
                }
                stalled_before = true;
            }
        }
    }
}

/// A WARN if the TLS key's file may be read by its group or by others.
fn warn_if_key_readable(path: &Path) {
    use std::os::unix::fs::PermissionsExt as _;
    if let Ok(meta) = std::fs::metadata(path) {
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            tracing::warn!(
                "modbus.tls.key {} is readable by its group or others (mode {mode:04o}): anyone who can read it can impersonate the gateway; chmod 600 it",
                path.display()
            );
        }
    }
}

/// `x` to one decimal, for a log field that is a number.
/// Writes each monitored axis' friction baseline to `file` when it is learnt (or relearnt),
/// from the published image, once a second: off the bus threads, whose cycle never waits on
/// a disk.
async fn keep_baselines(
    file: std::path::PathBuf,
    settings: Settings,
    image: std::sync::Arc<ProcessImage>,
) {
    let axes: Vec<(usize, String, Option<f64>)> = settings
        .buses
        .iter()
        .flat_map(|b| b.axes.iter())
        .enumerate()
        .filter(|(_, a)| a.condition.is_some())
        .map(|(i, a)| (i, a.name.clone(), a.friction_baseline.map(|b| b.sliding_nm)))
        .collect();
    let mut kept: Vec<Option<f64>> = axes.iter().map(|(_, _, b)| *b).collect();
    let mut iv = tokio::time::interval(Duration::from_secs(1));
    loop {
        iv.tick().await;
        let s = image.status();
        let mut learnt = std::collections::BTreeMap::new();
        for ((i, name, _), kept) in axes.iter().zip(&mut kept) {
            let Some(st) = s.axes.get(*i) else { continue };
            let now = (st.friction_baseline_nm != 0.0).then_some(st.friction_baseline_nm);
            if now.is_some() && now != *kept {
                learnt.insert(
                    name.clone(),
                    crate::baseline::Recorded {
                        sliding_nm: st.friction_baseline_nm,
                        viscous_nm_s_rad: st.friction_baseline_viscous,
                        recorded_unix_s: u64::from(crate::history::unix_now()),
                    },
                );
            }
            *kept = now.or(*kept);
        }
        if learnt.is_empty() {
            continue;
        }
        let names: Vec<String> = learnt.keys().cloned().collect();
        let path = file.clone();
        let written = tokio::task::spawn_blocking(move || crate::baseline::write(&path, &learnt))
            .await
            .unwrap_or_else(|e| Err(e.to_string()));
        match written {
            Ok(()) => tracing::info!(
                axes = names.join(", "),
                file = %file.display(),
                "friction baseline written: the next start judges against it"
            ),
            Err(e) => tracing::warn!(
                axes = names.join(", "),
                file = %file.display(),
                "friction baseline not written ({e}): the next start learns it again"
            ),
        }
    }
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

fn round1(x: f64) -> f64 {
    (x * 10.0).round() / 10.0
}

/// One INFO line per bus, axis, group and heater; numbers are numbers (JSON), with the unit in
/// the field's name where it is fixed (`load_pct`, `friction_nm`, `temperature_c`).
fn log_status(settings: &Settings, image: &ProcessImage) {
    let s = image.status();
    let (mut i, mut g, mut h) = (0, 0, 0);
    for (b, bus) in settings.buses.iter().enumerate() {
        let t = s.gateway.bus_timing.get(b).copied().unwrap_or_default();
        tracing::info!(
            bus = bus.name,
            jitter_p99_us = t.lateness.p99_us,
            compute_us = t.compute.p50_us,
            load_pct = round1(s.gateway.bus_load.get(b).copied().unwrap_or(0.0) * 100.0),
            "bus status"
        );
        for a in &bus.axes {
            let st = s.axes[i];
            i += 1;
            tracing::info!(
                axis = a.name,
                // In the axis' user unit, named by `unit` (it differs from axis to axis).
                position = st.actual_position,
                following_error = st.following_error,
                unit = a.user_unit,
                friction_nm = st.torque_friction,
                sigma0 = st.sigma0_estimate,
                enabled = st.status & sb::ENABLED != 0,
                fault_code = st.fault_code,
                "axis status"
            );
        }
        for group in &bus.groups {
            let st = s.groups.get(g).copied().unwrap_or_default();
            g += 1;
            let unit = &bus.axes[group.joints[0]].user_unit;
            tracing::info!(
                group = group.name,
                error_joint1 = st.tracking_error[0],
                error_joint2 = st.tracking_error[1],
                rms_joint1 = st.tracking_rms[0],
                rms_joint2 = st.tracking_rms[1],
                unit = unit.as_str(),
                weight_norm = st.weight_norm,
                enabled = st.status & crate::image::group_status_bits::ENABLED != 0,
                fault_code = st.fault_code,
                "group status"
            );
        }
        for heater in &bus.heaters {
            let st = s.heaters.get(h).copied().unwrap_or_default();
            h += 1;
            tracing::info!(
                heater = heater.name,
                temperature_c = st.temperature_c,
                setpoint_c = st.setpoint_c,
                power_pct = st.power_pct,
                kp = st.kp,
                ki = st.ki,
                kd = st.kd,
                alarms = st.alarms,
                "heater status"
            );
        }
    }
}
