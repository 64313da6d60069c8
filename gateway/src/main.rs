use clap::Parser;
use linegate::cli::{Cli, Command};

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Info => {
            println!("linegate {}", env!("CARGO_PKG_VERSION"));
            Ok(())
        }
        Command::Simulate(args) => linegate::simulate::run(&args),
    }
}
