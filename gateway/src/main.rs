use clap::Parser;
use linegate::cli::{Cli, Command};
use std::process::ExitCode;

fn main() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Info => {
            println!("linegate {}", env!("CARGO_PKG_VERSION"));
            Ok(ExitCode::SUCCESS)
        }
        Command::Eds { path } => {
            let bytes = std::fs::read(&path)
                .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
            match drives::eds::read_eds(&String::from_utf8_lossy(&bytes)) {
                Ok(eds) => {
                    print!("{}", linegate::eds_cmd::format_summary(&eds));
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => {
                    eprintln!("{}: {e}", path.display());
                    Ok(ExitCode::from(2))
                }
            }
        }
    }
}
