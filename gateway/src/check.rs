//! `linegate check --config PATH`: validates a configuration and prints each bus' cycle plan.
use std::fmt::Write as _;
use std::path::Path;

use crate::settings::{BusKind, Settings, SettingsError};

/// Bus load above which `check` warns (a plan still runs, but leaves little room for SDO
/// traffic, EMCY bursts and retransmissions).
pub const WARN_LOAD: f64 = 0.70;

/// The report `check` prints, and whether any bus is above [`WARN_LOAD`].
pub fn report(settings: &Settings) -> (String, bool) {
    let mut out = String::new();
    let mut warned = false;
    for bus in &settings.buses {
        let plan = bus.plan();
        let load = plan.load();
        let medium = match &bus.kind {
            BusKind::SocketCan { interface } => format!("SocketCAN {interface}"),
            BusKind::Sim => "simulated, in-process".to_string(),
        };
        let _ = writeln!(
            out,
            "bus {:?} ({medium}): {} axes, cycle {} us, {} kbit/s",
            bus.name,
            bus.axes.len(),
            bus.cycle.as_micros(),
            bus.bitrate / 1000
        );
        let _ = writeln!(
            out,
            "  per cycle: {} cyclic frames ({}), {} bits worst case with stuffing, event and heartbeat frames included",
            load.frames,
            plan.frames
                .iter()
                .filter(|f| f.per_cycle >= 1.0)
                .map(|f| format!("{} {}B", f.name, f.len))
                .collect::<Vec<_>>()
                .join(", "),
            load.bits,
        );
        let _ = writeln!(out, "  bus load: {:.1} % worst case", load.load * 100.0);
        if load.load > WARN_LOAD {
            warned = true;
            let _ = writeln!(
                out,
                "  warning: above {:.0} %: little room is left for SDO, EMCY and retransmissions",
                WARN_LOAD * 100.0
            );
        }
        for a in &bus.axes {
            let _ = writeln!(
                out,
                "  axis {:?}: node {}, controller {:?}, bandwidth {} rad/s, torque limit {} N m",
                a.name, a.node_id, a.controller, a.bandwidth_rad_s, a.torque_limit_nm
            );
        }
    }
    (out, warned)
}

/// Runs the command: prints the report, returns the process exit code.
pub fn run(path: &Path) -> Result<i32, SettingsError> {
    let settings = Settings::load(path)?;
    let (text, _warned) = report(&settings);
    print!("{text}");
    println!("configuration OK");
    Ok(0)
}
