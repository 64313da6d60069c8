//! `vcan-sim`: simulated CANopen drives on a CAN bus. The node runtime arrives with the vcan-sim issue.
use clap::Parser;

/// Simulated CANopen CiA 402 servo drives with real physics, on a CAN bus such as vcan0.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {}

fn main() -> anyhow::Result<()> {
    let _cli = Cli::parse();
    anyhow::bail!("the drive runtime is not built yet (see the vcan-sim issue); only --help and --version work")
}
