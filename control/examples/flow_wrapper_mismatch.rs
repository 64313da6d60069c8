//! The flow wrapper's three controllers when the friction they were commissioned with is not
//! the machine's (issue 18: why `pid_ff` beats `ii` in the shipped benchmark, where both are
//! given the plant's true friction and `pid_ff`'s integral rate is tuned on each run):
//!
//!     cargo run --release -p control --example flow_wrapper_mismatch
//!
//! Per row: the plants' Coulomb and static friction scaled by `plant_x` (a worn machine, or
//! one whose preset was never measured) while `ii`'s nominal and `pid_ff`'s feedforward stay at
//! the preset; `pid_ff` and `pid` get their integral rates picked from the grid on the real
//! (scaled) plant with the feedforward they have, as a commissioning engineer would tune them
//! on the machine (the best case for them: tuned on this very run). `pid_ff@c` is `pid_ff` as
//! commissioned on the preset machine (its integral rate from the grid there) and left so while
//! the friction changed; `ii` keeps the flow wrapper's commissioned tuning throughout.
use control::motion::flow_wrapper::{
    best_ki_per_s_with_nominal, measure, track_axis_with_nominal, FlowWrapper, Profile, Timing,
    Tracking,
};

fn main() {
    let machine = FlowWrapper::standard().expect("the standard machine");
    println!(
        "{:>7} {:>5} {:>8} {:>12} {:>12} {:>10} {:>7} {:>7}",
        "plant_x", "ppm", "ctrl", "cut_p50_mm", "cut_p99_mm", "seal_pct", "ki_jaw", "ki_film"
    );
    for plant_x in [1.0, 1.6, 0.6] {
        for ppm in [60.0, 120.0, 200.0] {
            let run = machine
                .master_run(Profile::Steady { ppm }, Timing::STANDARD)
                .expect("master run");
            let refs = machine.references(&run).expect("references");
            let scaled = |p: &control::axis::AxisParams| control::axis::AxisParams {
                friction: p.friction.with_levels_scaled(plant_x),
                ..*p
            };
            let (jaw_true, film_true) = (scaled(machine.jaw_plant()), scaled(machine.film_plant()));
            let (jaw_nom, film_nom) = (machine.jaw_plant().friction, machine.film_plant().friction);
            let ki = |plant, nominal, refs: &[control::axis::AxisReference], ff| {
                best_ki_per_s_with_nominal(plant, nominal, refs, run.measured.clone(), ff)
            };
            // pid_ff as commissioned on the preset machine (where it knew the friction), then
            // left as it was while the machine's friction changed.
            let commissioned = (
                ki(machine.jaw_plant(), jaw_nom, &refs.jaw, true),
                ki(machine.film_plant(), film_nom, &refs.film, true),
            );
            let rows = [
                ("ii", Tracking::II, Tracking::II),
                (
                    "pid_ff@c",
                    Tracking::PidFf {
                        ki_per_s: commissioned.0,
                    },
                    Tracking::PidFf {
                        ki_per_s: commissioned.1,
                    },
                ),
                (
                    "pid_ff",
                    Tracking::PidFf {
                        ki_per_s: ki(&jaw_true, jaw_nom, &refs.jaw, true),
                    },
                    Tracking::PidFf {
                        ki_per_s: ki(&film_true, film_nom, &refs.film, true),
                    },
                ),
                (
                    "pid",
                    Tracking::Pid {
                        ki_per_s: ki(&jaw_true, jaw_nom, &refs.jaw, false),
                    },
                    Tracking::Pid {
                        ki_per_s: ki(&film_true, film_nom, &refs.film, false),
                    },
                ),
            ];
            for (name, jt, ft) in rows {
                let jaw = track_axis_with_nominal(&jaw_true, jaw_nom, &refs.jaw, jt);
                let film = track_axis_with_nominal(&film_true, film_nom, &refs.film, ft);
                let m = measure(&machine, &run, &refs, &jaw, &film);
                let ki_of = |t: Tracking| match t {
                    Tracking::PidFf { ki_per_s } | Tracking::Pid { ki_per_s } => {
                        format!("{ki_per_s}")
                    }
                    _ => "10".into(),
                };
                let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.4}"));
                println!(
                    "{plant_x:>7} {ppm:>5} {name:>8} {:>12} {:>12} {:>10} {:>7} {:>7}",
                    f(m.cut_p50_mm),
                    f(m.cut_p99_mm),
                    f(m.seal_velocity_error_max_pct),
                    ki_of(jt),
                    ki_of(ft)
                );
            }
        }
    }
}
