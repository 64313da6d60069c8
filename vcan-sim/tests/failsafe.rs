//! Issue 13, fail-safe on master loss, against the drives crate's master on a virtual clock:
//! plants on the simulator's own clock (real time), the drive's abort connection option code
//! (6007h) on a heartbeat loss or an RPDO deadline miss, a load that moves the axis once the
//! drive lets go (and a brake that holds it), the heater's safe output (6443h/6444h).

mod common;

use common::{ms, node, Pair};
use drives::Instant;
use vcan_sim::{ClockMode, SimConfig};

/// One axis (node 1) with the extra node keys `keys` (TOML lines) and the clock `clock`.
fn axis_cfg(clock: ClockMode, keys: &str) -> SimConfig {
    let mut c = SimConfig::from_toml(&format!("[[node]]\nnode_id = 1\n{keys}\n")).unwrap();
    c.clock = Some(clock);
    c
}

/// The axis' true position (rad) and velocity (rad/s).
fn axis(p: &Pair) -> (f64, f64) {
    let a = p.sim.axis(node(1)).unwrap();
    (a.position_rad(), a.velocity_radps())
}

/// Enables node 1 by SDO (CST) and writes 6071h = `per_mille` by SDO: a torque latched with
/// no PDO and no SYNC.
fn enable_with_torque_by_sdo(p: &mut Pair, per_mille: i16) {
    p.write(1, 0x6040, 0, &6u16.to_le_bytes());
    p.write(1, 0x6040, 0, &0x0Fu16.to_le_bytes());
    p.write(1, 0x6071, 0, &per_mille.to_le_bytes());
}

#[test]
fn real_time_plants_run_on_without_sync_and_lockstep_ones_do_not() {
    let mut rt = Pair::new(&axis_cfg(ClockMode::RealTime, ""));
    enable_with_torque_by_sdo(&mut rt, 500);
    let (x0, _) = axis(&rt);
    rt.advance(ms(100));
    let (x1, v1) = axis(&rt);
    rt.advance(ms(100));
    let (x2, v2) = axis(&rt);
    assert_eq!(rt.sim.syncs(), 0, "no SYNC at all");
    assert!(
        v2 > v1 && v1 > 0.0,
        "keeps accelerating: {v1} then {v2} rad/s"
    );
    assert!(x2 > x1 && x1 > x0, "moves: {x0} {x1} {x2} rad");
    // 1 N m less 0.3 N m of friction on 0.01 kg m^2 for 0.2 s: about 14 rad/s.
    assert!(v2 > 10.0, "{v2} rad/s");
    // The plant ticks at least every SYNC period (1006h, 1 ms) by itself, and the
    // measurement reaches the dictionary.
    let tick = rt.sim.axis(node(1)).unwrap().time_s();
    assert!(
        (tick - rt.now.as_micros() as f64 * 1e-6).abs() < 1.5e-3,
        "{tick} s"
    );
    let counts = i32::from_le_bytes(rt.read(1, 0x6064, 0).try_into().unwrap());
    assert!(counts > 1000, "6064h follows: {counts}");

    let mut ls = Pair::new(&axis_cfg(ClockMode::Lockstep, ""));
    enable_with_torque_by_sdo(&mut ls, 500);
    ls.advance(ms(200));
    assert_eq!(
        axis(&ls),
        (0.0, 0.0),
        "lockstep: nothing moves without SYNC"
    );
    let _ = Instant::ZERO;
}
