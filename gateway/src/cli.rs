//! The `linegate` command line.
use std::path::PathBuf;
use std::time::Duration;

use clap::{Parser, Subcommand};

/// linegate: CANopen master and Modbus/TCP gateway for packaging-line servo drives.
#[derive(Parser, Debug)]
#[command(name = "linegate", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the service: CANopen master of the configured buses, Modbus/TCP server for the PLC.
    Run {
        /// The configuration file (TOML).
        #[arg(long, short)]
        config: PathBuf,
        /// Stop (controlled) after this many seconds instead of waiting for SIGINT/SIGTERM
        /// (a finite number above 0, at most ten years).
        #[arg(long, value_parser = parse_duration_s)]
        duration_s: Option<Duration>,
        /// Log format.
        #[arg(long, value_enum, default_value_t = LogFormat::Human)]
        log_format: LogFormat,
        /// Write a per-cycle CSV trace of this axis (needs --trace-file).
        #[arg(long, requires = "trace_file")]
        trace_axis: Option<String>,
        /// The CSV file of --trace-axis.
        #[arg(long, requires = "trace_axis")]
        trace_file: Option<PathBuf>,
        /// Commissioning aid: run the built-in motion pattern on every axis, also on SocketCAN
        /// buses, until a PLC writes (simulated buses always do).
        #[arg(long)]
        demo: bool,
    },
    /// Validate a configuration and print each bus' frames per cycle and bus load.
    Check {
        /// The configuration file (TOML).
        #[arg(long, short)]
        config: PathBuf,
    },
    /// Run the offline control scenarios (no bus): print a table, optionally write JSON and plots.
    Simulate(crate::simulate::SimulateArgs),
    /// Print a summary of an EDS or DCF file: device info, every object, the PDO mappings.
    /// Exits with status 1, naming the line, on a file that does not parse.
    Eds {
        /// The EDS or DCF file.
        path: PathBuf,
    },
    /// Print the Modbus register map of a configuration.
    Regmap {
        /// The configuration file (TOML).
        #[arg(long, short)]
        config: PathBuf,
        /// Output format.
        #[arg(long, value_enum, default_value_t = RegmapFormat::Md)]
        format: RegmapFormat,
    },
}

/// Log output formats.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFormat {
    /// One readable line per event
    Human,
    /// One JSON object per line
    Json,
}

/// Formats of `linegate regmap`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum RegmapFormat {
    /// Comma-separated, for PLC tools: name,table,address,count,type,scale,unit,access,
    /// description,iec_type,reference,alias,bit (one row per register, and one per named bit)
    Csv,
    /// A Markdown table
    Md,
    /// PLCopen XML for CODESYS (Project > Import PLCopenXML): a global variable list
    /// LINEGATE_MAP with each register's address and each named bit's mask
    Codesys,
}

/// Longest `run --duration-s`: ten years [s].
pub const MAX_DURATION_S: f64 = 10.0 * 365.25 * 86_400.0;

/// `--duration-s`: a finite number of seconds above 0 and at most [`MAX_DURATION_S`] (so
/// that it is a `Duration`: NaN, infinity, a negative number or 1e20 are usage errors).
pub fn parse_duration_s(text: &str) -> Result<Duration, String> {
    let s: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    if !s.is_finite() || s <= 0.0 || s > MAX_DURATION_S {
        return Err(format!(
            "is {s}, must be a number of seconds above 0 and at most {MAX_DURATION_S} (ten years)"
        ));
    }
    Ok(Duration::from_secs_f64(s))
}
