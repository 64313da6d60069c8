//! The `linegate` command line.
use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// linegate: CANopen master and Modbus/TCP gateway for packaging-line servo drives.
#[derive(Parser, Debug)]
#[command(name = "linegate", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands. More arrive with later issues (`run`, `check`, `regmap`, `simulate`).
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Print version and build information.
    Info,
    /// Print a summary of an EDS or DCF file: device info, every object, the PDO mappings.
    /// Exits non-zero, naming the line, on a file that does not parse.
    Eds {
        /// The EDS or DCF file.
        path: PathBuf,
    },
}
