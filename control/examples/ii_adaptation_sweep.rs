//! The flow wrapper's `ii` at several adaptation rates (`gamma * n0`), the evidence behind
//! `II_ADAPTATION_RATE_PER_S` (issue 18: the seal-zone ripple `ii` paid at the axis
//! benchmark's 50/s):
//!
//!     cargo run --release -p control --example ii_adaptation_sweep
//!
//! Per row: the adaptation rate, the plants' Coulomb and static friction scaled by `plant_x`
//! while `ii`'s nominal stays at the preset (as in `flow_wrapper_mismatch`), the line rate, and
//! the cut error on the film and the seal-zone surface speed error of a steady run. Offline and
//! deterministic: the same numbers on every machine.
use control::axis::AxisParams;
use control::motion::flow_wrapper::{
    measure, track_axis_with_nominal, FlowWrapper, Profile, Timing, Tracking,
    II_ADAPTATION_RATE_PER_S,
};

const RATES_PER_S: [f64; 5] = [50.0, 20.0, 10.0, 5.0, 2.0];

fn main() {
    let machine = FlowWrapper::standard().expect("the standard machine");
    println!(
        "{:>8} {:>7} {:>5} {:>12} {:>12} {:>10}",
        "rate_1_s", "plant_x", "ppm", "cut_p50_mm", "cut_p99_mm", "seal_pct"
    );
    for rate in RATES_PER_S {
        for plant_x in [1.0, 1.6, 0.6] {
            for ppm in [60.0, 120.0, 200.0] {
                let run = machine
                    .master_run(Profile::Steady { ppm }, Timing::STANDARD)
                    .expect("master run");
                let refs = machine.references(&run).expect("references");
                let scaled = |p: &AxisParams| AxisParams {
                    friction: p.friction.with_levels_scaled(plant_x),
                    ..*p
                };
                let ii = Tracking::Ii {
                    adaptation_rate_per_s: rate,
                };
                let jaw_nominal = machine.jaw_plant().friction;
                let film_nominal = machine.film_plant().friction;
                let jaw = track_axis_with_nominal(
                    &scaled(machine.jaw_plant()),
                    jaw_nominal,
                    &refs.jaw,
                    ii,
                );
                let film = track_axis_with_nominal(
                    &scaled(machine.film_plant()),
                    film_nominal,
                    &refs.film,
                    ii,
                );
                let m = measure(&machine, &run, &refs, &jaw, &film);
                let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.4}"));
                let mark = if rate == II_ADAPTATION_RATE_PER_S {
                    " <"
                } else {
                    ""
                };
                println!(
                    "{rate:>8} {plant_x:>7} {ppm:>5} {:>12} {:>12} {:>10}{mark}",
                    f(m.cut_p50_mm),
                    f(m.cut_p99_mm),
                    f(m.seal_velocity_error_max_pct),
                );
            }
        }
    }
}
