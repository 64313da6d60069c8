//! The packaging cell's simulated devices against the drives crate's master on a virtual
//! clock: the heater's time scale, model, faults (2007h) and TPDO every Nth SYNC; the arm's
//! holding brakes, disturbance and initial state.

mod common;

use common::{ms, node, Pair};
use control::arm::plant::{ArmParams, ArmPlant, ArmState};
use control::arm::scenarios::disturbance_nm;
use control::process::heater::{HeaterParams, HeaterPlant};
use drives::master::MasterEvent;
use drives::nmt::NmtCommand;
use drives::sdo::SdoClientEvent;
use drives::Instant;
use nalgebra::Vector2;
use vcan_sim::objects::DriveUnits;
use vcan_sim::{SimConfig, Simulator};

const HEATER: u8 = 10;
const EMCY_HEATER: u16 = 0x080 + HEATER as u16;
const TPDO1_HEATER: u16 = 0x180 + HEATER as u16;

/// One heater node 10 with the extra node keys `keys` (TOML lines).
fn heater_cfg(keys: &str) -> SimConfig {
    SimConfig::from_toml(&format!(
        "[[node]]\nnode_id = {HEATER}\nkind = \"heater\"\nname = \"jaw\"\n{keys}\n"
    ))
    .unwrap()
}

/// The heater's true temperature (degC).
fn jaw_c(p: &Pair) -> f64 {
    p.sim.heater(node(HEATER)).unwrap().temp_c
}

/// 6401h sub 1 by SDO.
fn reading(p: &mut Pair) -> i16 {
    i16::from_le_bytes(p.read(HEATER, 0x6401, 1).try_into().unwrap())
}

/// Commands `pct` % into 6411h sub 1 by SDO.
fn power(p: &mut Pair, pct: i16) {
    p.write(HEATER, 0x6411, 1, &(pct * 100).to_le_bytes());
}

/// The EMCY codes node 10 sent since `from`.
fn emcys(p: &Pair, from: Instant) -> Vec<u16> {
    p.sent(EMCY_HEATER, from)
        .iter()
        .map(|(_, f)| u16::from_le_bytes([f.data()[0], f.data()[1]]))
        .collect()
}

/// The nominal jaw from 25 degC at rest, stepped directly `steps` times at `dt_s` with `pct`.
fn direct(params: HeaterParams, pct: f64, dt_s: f64, steps: u64) -> f64 {
    let mut h = HeaterPlant::new(params, 25.0, params.steady_power_pct(25.0), dt_s);
    for _ in 0..steps {
        h.step(pct, 0.0);
    }
    h.temp_c
}

/// Runs a heater of `keys` at `pct` % for `run_ms` of 1 ms SYNCs; returns the SYNCs seen and
/// the true temperature.
fn heat(keys: &str, pct: i16, run_ms: u64) -> (u64, f64, Pair) {
    let mut p = Pair::new(&heater_cfg(keys));
    power(&mut p, pct);
    p.start_sync(1000);
    p.advance(ms(run_ms));
    (p.sim.syncs(), jaw_c(&p), p)
}

#[test]
fn time_scale_advances_the_heater_by_the_scaled_period() {
    let nominal = HeaterParams::nominal();
    let (k1, t1, _) = heat("", 100, 1000);
    let (k10, t10, mut p) = heat("time_scale = 10.0", 100, 1000);
    assert!(k1 >= 1000 && k10 >= 1000, "{k1} {k10} SYNCs");
    // time_scale 1: 1 ms of plant time per SYNC, still inside the 2 s dead time.
    assert!((t1 - direct(nominal, 100.0, 1e-3, k1)).abs() < 1e-9, "{t1}");
    assert_eq!(t1, 25.0, "dead time: nothing yet after 1 s");
    // time_scale 10: 10 ms per SYNC, the same as ten times as many 1 ms steps.
    assert!(
        (t10 - direct(nominal, 100.0, 1e-2, k10)).abs() < 1e-9,
        "{t10}"
    );
    assert!(
        (t10 - direct(nominal, 100.0, 1e-3, 10 * k10)).abs() < 1e-6,
        "{t10}"
    );
    assert!(t10 > 40.0, "10 s of plant time at full power: {t10}");
    // 2008h: the time scale, readable, not writable.
    assert_eq!(p.read(HEATER, 0x2008, 0), 10f32.to_le_bytes());
    p.events.clear();
    p.master
        .download(p.now, node(HEATER), 0x2008, 0, 1f32.to_le_bytes().to_vec())
        .unwrap();
    p.settle();
    assert!(
        p.events.iter().any(|e| matches!(
            e,
            MasterEvent::Sdo {
                event: SdoClientEvent::Aborted { .. },
                ..
            }
        )),
        "2008h is read-only: {:?}",
        p.events
    );
    let p1 = Pair::new(&heater_cfg(""));
    let mut p1 = p1;
    assert_eq!(
        p1.read(HEATER, 0x2008, 0),
        1f32.to_le_bytes(),
        "default 1.0"
    );
}

#[test]
fn time_scale_out_of_range_is_refused_with_its_key() {
    for bad in ["0.5", "1000.5", "nan", "-3.0", "inf"] {
        let e = Simulator::from_config(&heater_cfg(&format!("time_scale = {bad}"))).unwrap_err();
        assert!(e.to_string().contains("node[0].time_scale"), "{bad}: {e}");
    }
    for good in ["1.0", "1000.0", "37.5"] {
        Simulator::from_config(&heater_cfg(&format!("time_scale = {good}"))).unwrap();
    }
}

#[test]
fn heater_model_mismatched_is_the_mismatched_plant() {
    let p = Pair::new(&heater_cfg(""));
    assert_eq!(
        p.sim.heater(node(HEATER)).unwrap().params,
        HeaterParams::nominal()
    );
    let (k, t, p) = heat("time_scale = 100.0\nheater_model = \"mismatched\"", 50, 100);
    let m = HeaterParams::mismatched();
    assert_eq!(p.sim.heater(node(HEATER)).unwrap().params, m);
    assert!((t - direct(m, 50.0, 0.1, k)).abs() < 1e-9, "{t}");
    let nominal = direct(HeaterParams::nominal(), 50.0, 0.1, k);
    assert!((t - nominal).abs() > 1.0, "{t} vs nominal {nominal}");
    let e =
        SimConfig::from_toml("[[node]]\nnode_id = 1\nkind = \"heater\"\nheater_model = \"x\"\n")
            .unwrap_err();
    assert!(e.to_string().contains("nominal"), "{e}");
}

#[test]
fn sensor_fault_reads_over_range_and_sends_emcy_7300_until_cleared() {
    let mut p = Pair::new(&heater_cfg("time_scale = 100.0"));
    power(&mut p, 50);
    p.master.nmt(NmtCommand::Start, Some(node(HEATER)));
    p.settle();
    p.start_sync(1000);
    p.advance(ms(100));
    let before = reading(&mut p);
    assert_eq!(before, (jaw_c(&p) * 10.0).round() as i16);
    assert!(before > 300, "heating: {before}");
    let t0 = p.now;
    p.write(HEATER, 0x2007, 1, &[1]);
    assert_eq!(emcys(&p, t0), [0x7300], "EMCY on the fault's appearance");
    let emcy = p.sent(EMCY_HEATER, t0)[0].1;
    assert_ne!(emcy.data()[2], 0, "error register set: {:?}", emcy.data());
    assert_eq!(reading(&mut p), 32767);
    assert_eq!(p.read(HEATER, 0x2007, 1), [1]);
    let hot = jaw_c(&p);
    p.advance(ms(100));
    // The TPDOs after the fault carry the over-range value too; the jaw keeps heating.
    let tpdos: Vec<_> = p
        .sent(TPDO1_HEATER, t0)
        .into_iter()
        .filter(|(t, _)| *t > t0)
        .collect();
    assert!(tpdos.len() >= 99, "{}", tpdos.len());
    assert!(tpdos
        .iter()
        .all(|(_, f)| f.data() == 32767i16.to_le_bytes()));
    assert!(jaw_c(&p) > hot + 1.0, "{hot} -> {}", jaw_c(&p));
    assert_eq!(emcys(&p, t0), [0x7300], "once");
    let t1 = p.now;
    p.write(HEATER, 0x2007, 1, &[0]);
    assert_eq!(emcys(&p, t1), [0x0000], "error reset");
    let back = reading(&mut p);
    assert_eq!(back, (jaw_c(&p) * 10.0).round() as i16);
    assert!(back > before + 10);
    assert_eq!(p.read(HEATER, 0x1001, 0), [0], "no error left");
}

#[test]
fn sensor_fault_from_the_config_is_there_from_boot() {
    let p = Pair::new(&heater_cfg("[node.faults]\nheater_sensor_fault = true"));
    let codes = emcys(&p, Instant::ZERO);
    assert_eq!(codes, [0x7300]);
    let boot = p.sent(0x700 + u16::from(HEATER), Instant::ZERO);
    assert_eq!(boot.len(), 1);
    let mut p = p;
    assert_eq!(reading(&mut p), 32767);
    assert_eq!(p.read(HEATER, 0x2007, 1), [1]);
    assert_eq!(p.read(HEATER, 0x2007, 2), [0]);
    // Heater faults on a drive are refused, naming the key.
    let c = SimConfig::from_toml("[[node]]\nnode_id = 1\n[node.faults]\nheater_stuck_on = true\n")
        .unwrap();
    let e = Simulator::from_config(&c).unwrap_err();
    assert!(e.to_string().contains("node[0].faults.heater_"), "{e}");
}

#[test]
fn open_circuit_cuts_the_power_and_sends_emcy_2300_once() {
    let mut p = Pair::new(&heater_cfg("time_scale = 100.0"));
    p.start_sync(1000);
    let t0 = p.now;
    // Open with no power commanded: nothing to notice yet.
    p.write(HEATER, 0x2007, 2, &[1]);
    p.advance(ms(10));
    assert!(emcys(&p, t0).is_empty());
    power(&mut p, 100);
    assert_eq!(
        emcys(&p, t0),
        [0x2300],
        "power commanded into an open circuit"
    );
    p.advance(ms(200)); // 20 s of plant time at "100 %"
    assert_eq!(jaw_c(&p), 25.0, "no heat reaches the jaw");
    // Power off and on again while still open: no second EMCY.
    power(&mut p, 0);
    p.advance(ms(5));
    power(&mut p, 100);
    p.advance(ms(5));
    assert_eq!(emcys(&p, t0), [0x2300]);
    // Closed again: error reset, and the jaw heats.
    let t1 = p.now;
    p.write(HEATER, 0x2007, 2, &[0]);
    assert_eq!(emcys(&p, t1), [0x0000]);
    p.advance(ms(200));
    assert!(jaw_c(&p) > 100.0, "heats once closed: {}", jaw_c(&p));
    // Open again with power on: signalled again.
    let t2 = p.now;
    p.write(HEATER, 0x2007, 2, &[1]);
    assert_eq!(emcys(&p, t2), [0x2300]);
}

#[test]
fn stuck_on_output_heats_at_full_power_without_an_emcy() {
    let (k, t, p) = heat(
        "time_scale = 100.0\n[node.faults]\nheater_stuck_on = true",
        0,
        100,
    );
    assert!((t - direct(HeaterParams::nominal(), 100.0, 0.1, k)).abs() < 1e-9);
    assert!(t > 60.0, "0 % commanded, full power applied: {t}");
    assert!(emcys(&p, Instant::ZERO).is_empty());
    let (_, cold, _) = heat("time_scale = 100.0", 0, 100);
    assert_eq!(cold, 25.0, "without the fault 0 % stays at ambient");
}

#[test]
fn heater_tpdo_every_tenth_sync_while_the_plant_advances_every_sync() {
    let mut p = Pair::new(&heater_cfg("time_scale = 1000.0"));
    power(&mut p, 100);
    p.write(HEATER, 0x1800, 2, &[10]);
    assert_eq!(p.read(HEATER, 0x1800, 2), [10]);
    p.master.nmt(NmtCommand::Start, Some(node(HEATER)));
    p.settle();
    let t0 = p.now;
    p.start_sync(1000);
    p.advance(ms(100));
    let syncs = p.sim.syncs();
    assert!(syncs >= 100, "{syncs}");
    let tpdos = p.sent(TPDO1_HEATER, t0);
    assert_eq!(tpdos.len() as u64, syncs / 10, "one TPDO1 per 10 SYNCs");
    // TPDO j (from 1) follows SYNC 10 j and carries the plant stepped once per SYNC: 1 s of
    // plant time each.
    let nominal = HeaterParams::nominal();
    for (j, (_, f)) in tpdos.iter().enumerate() {
        let expect = (direct(nominal, 100.0, 1.0, 10 * (j as u64 + 1)) * 10.0).round() as i16;
        assert_eq!(f.data(), expect.to_le_bytes(), "TPDO {}", j + 1);
    }
    let end = direct(nominal, 100.0, 1.0, syncs);
    assert!((jaw_c(&p) - end).abs() < 1e-9);
    assert!(end > 200.0, "{end}");
}

/// The cell's arm: shoulder 3 at 0.6 rad, elbow 4 at 0.3 rad, 300 N m drives; `arm_keys`
/// under `[[arm]]`.
fn arm_cfg(arm_keys: &str) -> SimConfig {
    SimConfig::from_toml(&format!(
        r#"
        [[node]]
        node_id = 3
        kind = "arm_joint"
        start_position_rad = 0.6
        rated_torque_nm = 300.0
        [[node]]
        node_id = 4
        kind = "arm_joint"
        start_position_rad = 0.3
        rated_torque_nm = 300.0
        [[arm]]
        joints = [3, 4]
        {arm_keys}
        "#
    ))
    .unwrap()
}

fn arm_state(p: &Pair) -> ArmState {
    p.sim.arm(node(3)).unwrap().state
}

fn enable(p: &mut Pair, n: u8) {
    p.write(n, 0x6040, 0, &6u16.to_le_bytes());
    p.write(n, 0x6040, 0, &0x0Fu16.to_le_bytes());
}

fn position_counts(p: &mut Pair, n: u8) -> i32 {
    i32::from_le_bytes(p.read(n, 0x6064, 0).try_into().unwrap())
}

#[test]
fn arm_joints_start_at_their_start_position_at_rest() {
    let mut p = Pair::new(&arm_cfg(""));
    let s = arm_state(&p);
    assert_eq!(s.q_rad, Vector2::new(0.6, 0.3));
    assert_eq!(s.qdot_rad_s, Vector2::zeros());
    let cpr = DriveUnits::default().counts_per_rad();
    assert_eq!(position_counts(&mut p, 3), (0.6 * cpr).round() as i32);
    assert_eq!(position_counts(&mut p, 4), (0.3 * cpr).round() as i32);
    assert_eq!(p.read(3, 0x606C, 0), 0i32.to_le_bytes());
    assert_eq!(p.read(3, 0x6076, 0), 300_000u32.to_le_bytes());
}

#[test]
fn brakes_hold_the_arm_until_both_drives_are_enabled_and_again_after() {
    let start = arm_state(&Pair::new(&arm_cfg("")));
    let mut p = Pair::new(&arm_cfg(""));
    p.master.nmt(NmtCommand::Start, None);
    p.settle();
    p.start_sync(1000);
    p.advance(ms(1000));
    assert!(p.sim.syncs() >= 1000);
    assert_eq!(
        arm_state(&p),
        start,
        "held for 1 s with the drives disabled"
    );
    assert_eq!(p.sim.arm_reference_clock_s(node(3)), None);
    // One joint enabled is not enough.
    enable(&mut p, 3);
    p.advance(ms(100));
    assert_eq!(arm_state(&p), start, "held while joint 2 is disabled");
    // Both: the brakes release, the arm falls from rest, the reference clock runs.
    enable(&mut p, 4);
    p.advance(ms(100));
    let s = arm_state(&p);
    assert!(s.q_rad[0] < start.q_rad[0] - 0.01, "falls: {:?}", s.q_rad);
    let clock = p.sim.arm_reference_clock_s(node(3)).unwrap();
    assert!((0.099..=0.102).contains(&clock), "clock {clock}");
    // Joint 2 disabled (shutdown): both held where they are, at once.
    p.write(4, 0x6040, 0, &6u16.to_le_bytes());
    let held = arm_state(&p);
    p.advance(ms(500));
    let s = arm_state(&p);
    assert_eq!(s.q_rad, held.q_rad, "frozen after the disable");
    assert_eq!(s.qdot_rad_s, Vector2::zeros());
    assert_eq!(p.sim.arm_reference_clock_s(node(3)), None, "clock reset");
    // Enabled again: released from rest, the clock restarts at 0.
    enable(&mut p, 4);
    p.advance(ms(20));
    let clock = p.sim.arm_reference_clock_s(node(3)).unwrap();
    assert!((0.019..=0.021).contains(&clock), "clock {clock}");
    assert_ne!(arm_state(&p).q_rad, held.q_rad);
    // Without brakes the disabled arm falls.
    let mut p = Pair::new(&arm_cfg("brakes = false"));
    p.start_sync(1000);
    p.advance(ms(1000));
    assert!(arm_state(&p).q_rad[0] < start.q_rad[0] - 0.1);
}

/// Both drives enabled in CST before the first SYNC, zero torque, `run_ms` of 1 ms SYNCs.
fn free_fall(arm_keys: &str, run_ms: u64) -> (u64, ArmState, Pair) {
    let mut p = Pair::new(&arm_cfg(arm_keys));
    enable(&mut p, 3);
    enable(&mut p, 4);
    p.master.nmt(NmtCommand::Start, None);
    p.settle();
    p.start_sync(1000);
    p.advance(ms(run_ms));
    (p.sim.syncs(), arm_state(&p), p)
}

/// The same fall offline: the simulator's integration (RK4 in 250 us steps, speed bounded)
/// from the start state, with `load(t, state)` on the reference clock that starts at 0.
fn offline_fall(syncs: u64, load: impl Fn(f64, &ArmState) -> Vector2<f64>) -> ArmState {
    let s0 = ArmState {
        q_rad: Vector2::new(0.6, 0.3),
        qdot_rad_s: Vector2::zeros(),
    };
    let mut arm = ArmPlant::new(ArmParams::default(), s0, 1);
    for _ in 0..syncs * 4 {
        arm.step(&Vector2::zeros(), 250e-6, &load);
        arm.state.qdot_rad_s = arm.state.qdot_rad_s.map(|v| v.clamp(-20.0, 20.0));
    }
    arm.state
}

#[test]
fn paper_disturbance_is_the_notes_load_on_the_reference_clock() {
    let (k0, none, _) = free_fall("", 300);
    let (k1, paper, p) = free_fall("disturbance = \"paper\"", 300);
    assert_eq!(k0, k1);
    let clock = p.sim.arm_reference_clock_s(node(3)).unwrap();
    assert!((clock - k1 as f64 * 1e-3).abs() < 1e-9, "clock {clock}");
    let close = |a: &ArmState, b: &ArmState| {
        (a.q_rad - b.q_rad).amax() < 1e-9 && (a.qdot_rad_s - b.qdot_rad_s).amax() < 1e-9
    };
    let expect_none = offline_fall(k0, |_, _| Vector2::zeros());
    let expect_paper = offline_fall(k1, disturbance_nm);
    assert!(close(&none, &expect_none), "{none:?} vs {expect_none:?}");
    assert!(
        close(&paper, &expect_paper),
        "{paper:?} vs {expect_paper:?}"
    );
    // The load is felt: d >= 2 N m opposes each joint, so both fall a measurable amount
    // differently (about 0.4 rad/s^2 on joint 2 at the start).
    let dq = paper.q_rad - none.q_rad;
    assert!(dq.amax() > 5e-3, "{dq:?}");
    // On a clock started 1 s late the load would differ: the clock matters.
    let late = offline_fall(k1, |t, s| disturbance_nm(t + 1.0, s));
    assert!(!close(&paper, &late));
}
