//! Cost of one I&I controller step (observer, estimator, law) and of one plant period
//! (1 ms at 20 kHz substeps). `cargo bench -p control --bench axis`.
use control::axis::controller::AxisModel;
use control::axis::{AxisController, AxisMeasurement, AxisParams, AxisPlant};
use control::ii::{IiConfig, IiController};
use control::trajectory::reversal;
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

fn ii_step(c: &mut Criterion) {
    let p = AxisParams::packaging_axis();
    let mut ctrl = IiController::new(IiConfig::new(AxisModel::from(&p), p.friction, 30.0));
    let mut k = 0u64;
    c.bench_function("ii_step", |b| {
        b.iter(|| {
            k += 1;
            let t = (k % 10_000) as f64 * 1e-3;
            let r = reversal(t);
            let meas = AxisMeasurement {
                position_rad: r.position_rad + 1e-4,
                velocity_radps: r.velocity_radps + 1e-3 * ((k % 7) as f64 - 3.0),
                command_applied: 0.3,
                true_friction_nm: None,
            };
            black_box(ctrl.step(black_box(&meas), black_box(&r), 1e-3))
        })
    });
}

fn plant_period(c: &mut Criterion) {
    let mut plant = AxisPlant::new(AxisParams::packaging_axis());
    let mut k = 0u64;
    c.bench_function("plant_period_1ms_20khz", |b| {
        b.iter(|| {
            k += 1;
            let u = if (k / 500).is_multiple_of(2) {
                0.8
            } else {
                -0.8
            };
            plant.step(black_box(u), 1e-3);
            black_box(plant.velocity_estimate_radps())
        })
    });
}

criterion_group!(benches, ii_step, plant_period);
criterion_main!(benches);
