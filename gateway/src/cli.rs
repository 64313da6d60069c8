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
    /// Validate a configuration and print each bus' frames per cycle and bus load.
    Check {
        /// The configuration file (TOML).
        #[arg(long, short)]
        config: PathBuf,
    },
}
