use std::process::ExitCode;

use clap::Parser;
use linegate::cli::{Cli, Command, LogFormat, RegmapFormat};
use linegate::modbus::RegisterMap;
use linegate::settings::Settings;

/// Exit status for bad input (a configuration or file that cannot be used); clap uses 2 for
/// command-line usage errors.
const EXIT_BAD_INPUT: u8 = 1;

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Run {
            config,
            duration_s,
            log_format,
            trace_axis,
            trace_file,
            demo,
        } => {
            let filter = tracing_subscriber::EnvFilter::try_from_env("LINEGATE_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
            // Colour only on a terminal: a file, a pipe or journald gets plain text.
            let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
            let builder = tracing_subscriber::fmt()
                .with_env_filter(filter)
                .with_ansi(ansi)
                .with_writer(std::io::stderr);
            match log_format {
                LogFormat::Human => builder.init(),
                LogFormat::Json => builder.json().init(),
            }
            let opts = linegate::run::RunOptions {
                duration: duration_s.map(std::time::Duration::from_secs_f64),
                trace: trace_axis.zip(trace_file),
                demo,
            };
            match linegate::run::run(&config, opts) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(EXIT_BAD_INPUT)
                }
            }
        }
        Command::Check { config } => match linegate::check::run(&config) {
            Ok(code) => ExitCode::from(code as u8),
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(EXIT_BAD_INPUT)
            }
        },
        Command::Eds { path } => {
            let bytes = match std::fs::read(&path) {
                Ok(b) => b,
                Err(e) => {
                    eprintln!("error: cannot read {}: {e}", path.display());
                    return ExitCode::from(EXIT_BAD_INPUT);
                }
            };
            match drives::eds::read_eds(&String::from_utf8_lossy(&bytes)) {
                Ok(eds) => {
                    print!("{}", linegate::eds_cmd::format_summary(&eds));
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {}: {e}", path.display());
                    ExitCode::from(EXIT_BAD_INPUT)
                }
            }
        }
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
                ExitCode::from(EXIT_BAD_INPUT)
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
