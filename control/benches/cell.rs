//! Cost of one step of the paper's other two controllers as the gateway runs them: the arm
//! group's computed torque + RBF network (both joints), and the heater's fuzzy-neural PID.
//! `cargo bench -p control --bench cell`.
use control::arm::computed_torque::CtRbf;
use control::arm::plant::ArmState;
use control::arm::scenarios::{nominal_model, reference};
use control::process::fuzzy_nn_pid::FuzzyNnPid;
use control::process::heater::HeaterParams;
use control::process::scenarios::fuzzy_config;
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector2;
use std::hint::black_box;

fn ct_rbf_step(c: &mut Criterion) {
    let mut ctrl = CtRbf::paper(nominal_model());
    let mut k = 0u64;
    c.bench_function("ct_rbf_step", |b| {
        b.iter(|| {
            k += 1;
            let r = reference((k % 10_000) as f64 * 1e-3);
            let s = ArmState {
                q_rad: r.q_rad + Vector2::new(1e-3, -2e-3),
                qdot_rad_s: r.qdot_rad_s,
            };
            black_box(ctrl.step(black_box(&s), black_box(&r), 1e-3))
        })
    });
}

fn fuzzy_nn_pid_step(c: &mut Criterion) {
    let mut ctrl = FuzzyNnPid::new(fuzzy_config(&HeaterParams::nominal()), 0.0);
    let mut k = 0u64;
    c.bench_function("fuzzy_nn_pid_step", |b| {
        b.iter(|| {
            k += 1;
            let t = 25.0 + (k % 1350) as f64 * 0.1;
            black_box(ctrl.step(160.0, black_box(t), 0.1))
        })
    });
}

criterion_group!(benches, ct_rbf_step, fuzzy_nn_pid_step);
criterion_main!(benches);
