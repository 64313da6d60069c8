//! Explores one axis scenario with changed settings, printing every controller's metrics:
//! `axis_tune SCENARIO VELOCITY_FILTER_S [GAMMA K1 [II_KI]]`; `AXIS_NO_DELAY=1` applies each
//! command at once instead of at the next SYNC.
use control::axis_scenarios::{run_all, spec};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 3 {
        eprintln!("usage: axis_tune SCENARIO VELOCITY_FILTER_S [GAMMA K1 [II_KI]]");
        std::process::exit(2);
    }
    let mut s = spec(&a[1]).expect("known axis scenario");
    s.plant.velocity_filter_s = a[2].parse().expect("filter time constant [s]");
    if a.len() > 4 {
        s.ii_gamma = a[3].parse().expect("gamma");
        s.ii_k1 = a[4].parse().expect("k1");
    }
    if a.len() > 5 {
        s.ii_ki = a[5].parse().expect("integral rate");
    }
    if std::env::var_os("AXIS_NO_DELAY").is_some() {
        s.bus_delay = false;
    }
    for (c, ki, r) in run_all(&s, 0) {
        let m = r.metrics;
        println!(
            "{c:7} rms {:.3e} max {:.3e} peak {:.3e} tail {:.3e} du {:.1} ki {:?}",
            m.rms,
            m.max,
            m.reversal_peak.unwrap_or(0.0),
            m.rms_tail,
            m.du,
            ki
        );
    }
}
