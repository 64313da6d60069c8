//! The `linegate` command line.
use std::path::PathBuf;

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
        /// Stop (controlled) after this many seconds instead of waiting for SIGINT/SIGTERM.
        #[arg(long)]
        duration_s: Option<f64>,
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
    /// Comma-separated: name,table,address,count,type,scale,unit,access,description
    Csv,
    /// A Markdown table
    Md,
}
