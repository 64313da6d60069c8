//! A flow wrapper's line through the public motion API: the virtual master, a sealing jaw geared
//! to it, the jaw as an endless 360 deg axis and its drive's 32-bit position unwrapped.

use control::motion::gear::{Gear, GearOutMode, GearRatio};
use control::motion::master::{MasterConfig, MasterStatus, Ramp, VirtualMaster};
use control::motion::modulo::{Modulo, Unwrapper};
use control::motion::SlaveSetpoint;
use control::trajectory::MotionLimits;

const DT: f64 = 1e-3;
/// 2^17 encoder counts per jaw turn.
const COUNTS_PER_DEG: f64 = 131_072.0 / 360.0;

fn line() -> VirtualMaster {
    VirtualMaster::new(MasterConfig {
        pitch_mu: 250.0,
        velocity_max_mu_per_s: 1000.0,
        ramp: Ramp {
            accel_mu_per_s2: 250.0,
            jerk_mu_per_s3: Some(2000.0),
        },
        quick_stop: Ramp {
            accel_mu_per_s2: 2000.0,
            jerk_mu_per_s3: None,
        },
    })
    .unwrap()
}

const JAW: MotionLimits = MotionLimits {
    velocity_radps: 3000.0,
    accel_radps2: 5000.0,
    jerk_radps3: 1e6,
};

/// One jaw turn (360 deg) per 250 mm product: 36/25 deg per mm.
fn jaw_ratio() -> GearRatio {
    GearRatio::new(36, 25).unwrap()
}

/// Geared at standstill, the jaw keeps its phase to the product through a start, a 60 -> 200 ppm
/// change and a quick stop: one jaw turn per product, the jaw angle 1.44 x the position within
/// the pitch, and the drive's wrapping INTEGER32 count (started near i32::MAX so it wraps)
/// unwrapped to the jaw's exact count.
#[test]
fn jaw_stays_in_phase_with_the_product() {
    let mut master = line();
    let mut jaw = Gear::new(JAW, SlaveSetpoint::default()).unwrap();
    let jaw_axis = Modulo::new(360.0).unwrap();
    jaw.gear_in(jaw_ratio());
    let offset = i64::from(i32::MAX) - 1_000_000;
    let mut encoder = Unwrapper::new(offset as i32);
    let mut wraps = 0;
    let mut last_raw = offset as i32;

    master.set_ppm(60.0).unwrap();
    master.start().unwrap();
    for k in 0..300_000 {
        if k == 3_000 {
            master.set_ppm(200.0).unwrap();
        }
        if k == 290_000 {
            master.quick_stop();
        }
        let m = master.step(DT);
        let out = jaw.step(&m, DT).unwrap();
        assert!(out.status.in_sync && !out.status.beyond_limits, "cycle {k}");
        let s = out.setpoint;

        let products = master.product_position();
        let phase = jaw_axis.wrap(s.position).unwrap();
        let d =
            (phase.turns - products.turns) as f64 * 360.0 + phase.wrapped - 1.44 * products.wrapped;
        assert!(d.abs() < 1e-6, "cycle {k}: {phase:?} vs {products:?}");

        let counts = (s.position * COUNTS_PER_DEG).round() as i64;
        let raw = (counts + offset) as i32;
        if raw < last_raw && s.velocity > 0.0 {
            wraps += 1;
        }
        last_raw = raw;
        assert_eq!(encoder.update(raw) - offset, counts, "cycle {k}");
    }
    assert_eq!(master.status(), MasterStatus::Standstill);
    assert_eq!(jaw.setpoint().velocity, 0.0);
    assert_eq!(wraps, 1);
    // Start to 250 mm/s (S-curve of 1.125 s, mean 125 mm/s) and on to t = 3 s; the S-curve to
    // 833.3 mm/s (583.3 / 250 + 250 / 2000 s at a mean of 541.7 mm/s); 833.3 mm/s until
    // t = 290 s; the quick stop's v^2 / (2 x 2000 mm/s^2).
    let v1 = 2500.0 / 3.0;
    let ramp2_s = (v1 - 250.0) / 250.0 + 0.125;
    let expected = 125.0 * 1.125
        + 250.0 * 1.875
        + (250.0 + v1) / 2.0 * ramp2_s
        + v1 * (287.0 - ramp2_s)
        + v1 * v1 / 4000.0;
    assert!((master.state().position - expected).abs() < 1e-6);
    // 239 232.64 mm: 956 products and 232.64 mm into the next.
    assert_eq!(master.product_position().turns, 956);
}

/// The jaw engaged while the line runs at 200 ppm syncs within its limits, then gears out and
/// stops; the line carries on.
#[test]
fn jaw_engaged_on_the_running_line() {
    let mut master = line();
    master.set_ppm(200.0).unwrap();
    master.start().unwrap();
    for _ in 0..5_000 {
        master.step(DT);
    }
    assert_eq!(master.status(), MasterStatus::AtVelocity);
    let mut jaw = Gear::new(JAW, SlaveSetpoint::default()).unwrap();
    jaw.gear_in(jaw_ratio());
    // 200 ppm: 833.3 mm/s, 1200 deg/s of jaw, 0.24 s at 5000 deg/s^2: 240 cycles of 5 deg/s.
    let mut synced_at = None;
    for k in 1..=1_000 {
        let before = jaw.setpoint();
        let out = jaw.step(&master.step(DT), DT).unwrap();
        assert!((out.setpoint.velocity - before.velocity).abs() <= 5000.0 * DT * (1.0 + 1e-9));
        if out.status.in_sync && synced_at.is_none() {
            synced_at = Some(k);
        }
    }
    assert_eq!(synced_at, Some(240));
    jaw.gear_out(GearOutMode::Stop).unwrap();
    for _ in 0..1_000 {
        jaw.step(&master.step(DT), DT).unwrap();
    }
    assert_eq!(jaw.setpoint().velocity, 0.0);
    assert_eq!(master.status(), MasterStatus::AtVelocity);
}
