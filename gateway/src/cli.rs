//! The `linegate` command line.
use clap::{Parser, Subcommand};

/// linegate: CANopen master and Modbus/TCP gateway for packaging-line servo drives.
#[derive(Parser, Debug)]
#[command(name = "linegate", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands. More arrive with later issues (`run`, `check`, `regmap`, `eds`).
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Print version and build information.
    Info,
    /// Run the offline control scenarios (no bus): print a table, optionally write JSON and plots.
    Simulate(crate::simulate::SimulateArgs),
}
