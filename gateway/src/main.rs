use std::process::ExitCode;

use clap::Parser;
use linegate::cli::{Cli, Command, RegmapFormat};
use linegate::modbus::RegisterMap;
use linegate::settings::Settings;

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Check { config } => match linegate::check::run(&config) {
            Ok(code) => ExitCode::from(code as u8),
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(1)
            }
        },
        Command::Regmap { config, format } => match Settings::load(&config) {
            Ok(settings) => {
                let map = RegisterMap::new(&settings);
                match format {
                    RegmapFormat::Csv => print!("{}", map.to_csv()),
                    RegmapFormat::Md => print!("{}", map.to_markdown()),
                }
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(1)
            }
        },
        Command::Simulate(args) => match linegate::simulate::run(&args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(1)
            }
        },
    }
}
