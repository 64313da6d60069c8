use std::process::ExitCode;

use clap::Parser;
use linegate::cli::{Cli, Command, RegmapFormat};
use linegate::modbus::RegisterMap;
use linegate::settings::Settings;

/// Exit status for bad input (a configuration or file that cannot be used); clap uses 2 for
/// command-line usage errors.
const EXIT_BAD_INPUT: u8 = 1;

/// Largest EDS or DCF file `linegate eds` reads (the largest device descriptions are a few
/// hundred kilobytes).
const MAX_EDS_BYTES: u64 = 16 << 20;

fn main() -> ExitCode {
    let cli = Cli::parse();
    if !matches!(cli.command, Command::Run { .. }) {
        // The commands that print (regmap, check, eds, simulate) end quietly when the reader
        // of their output goes (`linegate regmap ... | head`), as Unix tools do, instead of
        // panicking on the write. The service keeps Rust's default (SIGPIPE ignored), so that a
        // PLC's closed socket is an EPIPE to handle, never a signal that kills it.
        // SAFETY: called before any other thread exists; SIG_DFL is a valid disposition.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    match cli.command {
        Command::Run {
            config,
            duration_s,
            log_format,
            trace_axis,
            trace_file,
            demo,
        } => {
            // Non-blocking: no thread waits for stderr (see `linegate::logging`). The guard
            // writes out the queued lines at exit, then the error of a failed run.
            // The gateway's name for every JSON log line; a config that does not load is
            // reported by `run` itself, through the log.
            let gateway = linegate::settings::Settings::load(&config)
                .map(|s| s.gateway_name)
                .unwrap_or_default();
            let log = linegate::logging::init(log_format, &gateway);
            let opts = linegate::run::RunOptions {
                duration: duration_s,
                trace: trace_axis.zip(trace_file),
                demo,
            };
            match linegate::run::run(&config, opts) {
                Ok(()) => {
                    log.finish(None);
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    log.finish(Some(format!("error: {e:#}\n")));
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
            let bytes = match linegate::settings::read_bounded(&path, MAX_EDS_BYTES) {
                Ok(b) => b,
                Err(e) => {
                    eprintln!("error: {}: {e}", path.display());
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
                    RegmapFormat::Csv => {
                        print!("{}", linegate::modbus::export::to_csv(&map, &settings))
                    }
                    RegmapFormat::Md => print!("{}", map.to_markdown()),
                    RegmapFormat::Codesys => {
                        let now = std::time::SystemTime::now()
                            .duration_since(std::time::UNIX_EPOCH)
                            .map_or(0, |d| d.as_secs());
                        print!(
                            "{}",
                            linegate::modbus::plcopen::to_plcopen(&map, &settings, now)
                        )
                    }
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
