//! Issue 13, fail-safe on master loss, against the drives crate's master on a virtual clock:
//! plants on the simulator's own clock (real time), the drive's abort connection option code
//! (6007h) on a heartbeat loss or an RPDO deadline miss, a load that moves the axis once the
//! drive lets go (and a brake that holds it), the heater's safe output (6443h/6444h).

mod common;

use common::{ms, node, Pair};
use drives::cia402::DriveState;
use drives::master::MasterEvent;
use drives::nmt::NmtCommand;
use drives::{CanFrame, Instant};
use std::time::Duration;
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
}

/// How the drive watches its master.
#[derive(Clone, Copy, PartialEq)]
enum Watch {
    /// 1016h sub 1: the heartbeat of node 127 within 300 ms.
    Heartbeat,
    /// 1400h sub 5: RPDO1 within 50 ms.
    RpdoDeadline,
}

/// The master's side of one run: configures the supervision and 6007h = `option`, sends its
/// heartbeat (node 127, every 100 ms), SYNC and RPDO1 (enable, then CST `torque` per mille)
/// for `alive`; then it dies (no frame at all) for `dead`.
struct Run {
    p: Pair,
    /// When the master died.
    died: Instant,
    /// The axis (position, velocity) when the master died.
    at_death: (f64, f64),
}

/// Sends RPDO1 (controlword, target torque) at each TPDO1 and the heartbeat of node 127
/// every 100 ms, over `d`; `cw(k)` is the controlword of the k-th RPDO1.
fn master_alive(p: &mut Pair, d: Duration, torque: i16, cw: impl Fn(u32) -> u16) {
    let mut next_hb = p.now;
    let mut k = 0u32;
    p.advance_with(d, |p| {
        if p.now >= next_hb {
            p.master.send(CanFrame::new(0x77F, &[0x05]).unwrap());
            next_hb = p.now + ms(100);
        }
        for e in std::mem::take(&mut p.events) {
            if let MasterEvent::Frame(f) = e {
                if f.std_id() == Some(0x181) {
                    let mut data = cw(k).to_le_bytes().to_vec();
                    data.extend(torque.to_le_bytes());
                    p.master.send(CanFrame::new(0x201, &data).unwrap());
                    k += 1;
                }
            }
        }
    });
}

fn run(keys: &str, watch: Watch, option: i16, torque: i16, alive: Duration, dead: Duration) -> Run {
    let mut p = Pair::new(&axis_cfg(ClockMode::RealTime, keys));
    // 1029h sub 1 = 1 (no state change, as the gateway sets it): TPDOs go on, so the
    // statusword shows what the drive did.
    p.write(1, 0x1029, 1, &[1]);
    p.write(1, 0x6007, 0, &option.to_le_bytes());
    match watch {
        Watch::Heartbeat => p.write(1, 0x1016, 1, &((127u32 << 16) | 300).to_le_bytes()),
        Watch::RpdoDeadline => p.write(1, 0x1400, 5, &50u16.to_le_bytes()),
    }
    p.master.nmt(NmtCommand::Start, Some(node(1)));
    p.settle();
    p.start_sync(1000);
    master_alive(&mut p, alive, torque, |k| if k < 5 { 0x06 } else { 0x0F });
    assert_eq!(
        p.sim.node(node(1)).unwrap().drive_state(),
        Some(DriveState::OperationEnabled)
    );
    // The master dies: no SYNC, no RPDO, no heartbeat.
    p.master.stop_sync();
    let died = p.now;
    let at_death = axis(&p);
    p.advance(dead);
    Run { p, died, at_death }
}

impl Run {
    fn state(&self) -> Option<DriveState> {
        self.p.sim.node(node(1)).unwrap().drive_state()
    }

    /// EMCY codes node 1 sent after the master died.
    fn emcys(&self) -> Vec<u16> {
        self.p
            .sent(0x081, self.died)
            .iter()
            .map(|(_, f)| u16::from_le_bytes([f.data()[0], f.data()[1]]))
            .collect()
    }

    /// The statusword's state in the last TPDO2.
    fn tpdo2_state(&self) -> Option<DriveState> {
        let (_, f) = *self.p.sent(0x281, self.died).last()?;
        drives::cia402::Statusword(u16::from_le_bytes([f.data()[0], f.data()[1]])).state()
    }
}

const SPIN: i16 = 400; // 0.8 N m: about 50 rad/s^2 once past friction

#[test]
fn heartbeat_loss_with_6007h_quick_stop_brings_the_axis_to_rest() {
    let r = run("", Watch::Heartbeat, 3, SPIN, ms(400), ms(1000));
    assert!(
        r.at_death.1 > 5.0,
        "spinning when the master died: {:?}",
        r.at_death
    );
    assert_eq!(r.emcys().first(), Some(&0x8130), "{:04X?}", r.emcys());
    assert_eq!(
        r.state(),
        Some(DriveState::SwitchOnDisabled),
        "quick stop, then 605Ah = 2"
    );
    assert_eq!(r.tpdo2_state(), Some(DriveState::SwitchOnDisabled));
    let (x, v) = axis(&r.p);
    assert!(v.abs() < 0.1, "at rest: {v} rad/s");
    // It stopped on the quick-stop ramp, well before the free run's distance.
    assert!(
        x - r.at_death.0 < 0.5 * r.at_death.1,
        "{x} {:?}",
        r.at_death
    );
}

#[test]
fn heartbeat_loss_with_6007h_no_action_keeps_the_last_torque() {
    let r = run("", Watch::Heartbeat, 0, SPIN, ms(400), ms(1000));
    assert_eq!(
        r.emcys().first(),
        Some(&0x8130),
        "the EMCY is sent all the same"
    );
    assert_eq!(r.state(), Some(DriveState::OperationEnabled));
    let (x, v) = axis(&r.p);
    // Driven by its last torque up to the speed where viscous friction takes it all (20 rad/s).
    assert!(
        v > r.at_death.1 && v > 15.0,
        "still driven: {v} after {:?}",
        r.at_death
    );
    assert!(x - r.at_death.0 > 15.0, "{x} rad after {:?}", r.at_death);
}

#[test]
fn heartbeat_loss_with_6007h_fault_stops_in_fault_and_a_fault_reset_clears_it() {
    let mut r = run("", Watch::Heartbeat, 1, SPIN, ms(400), ms(1000));
    assert_eq!(r.emcys().first(), Some(&0x8130));
    assert_eq!(
        r.state(),
        Some(DriveState::Fault),
        "fault reaction ramp, then Fault"
    );
    assert_eq!(r.tpdo2_state(), Some(DriveState::Fault));
    assert!(axis(&r.p).1.abs() < 0.1, "at rest: {:?}", axis(&r.p));
    assert_eq!(r.p.read(1, 0x603F, 0), 0x8130u16.to_le_bytes(), "603Fh");
    // The master comes back: heartbeat, SYNC, a fault reset, then enable again.
    r.p.start_sync(1000);
    let reset = |k: u32| match k {
        0..=4 => 0x00,
        5..=9 => 0x80,
        10..=14 => 0x06,
        _ => 0x0F,
    };
    master_alive(&mut r.p, ms(100), 0, reset);
    assert_eq!(r.state(), Some(DriveState::OperationEnabled));
    assert!(
        r.emcys().contains(&0x0000),
        "error reset EMCY: {:04X?}",
        r.emcys()
    );
}

#[test]
fn heartbeat_loss_with_6007h_disable_voltage_lets_the_axis_coast() {
    let r = run("", Watch::Heartbeat, 2, SPIN, ms(400), ms(350));
    assert_eq!(r.emcys().first(), Some(&0x8130));
    assert_eq!(r.state(), Some(DriveState::SwitchOnDisabled));
    let (x, v) = axis(&r.p);
    // The trip is 200 to 300 ms after the last heartbeat; then free: friction slows it, no
    // ramp.
    assert!(v > 1.0 && x > r.at_death.0, "coasting: {x} {v}");
}

#[test]
fn rpdo_deadline_miss_with_6007h_quick_stop_brings_the_axis_to_rest() {
    let r = run("", Watch::RpdoDeadline, 3, SPIN, ms(400), ms(1000));
    assert_eq!(r.emcys().first(), Some(&0x8250), "{:04X?}", r.emcys());
    assert_eq!(r.state(), Some(DriveState::SwitchOnDisabled));
    assert!(axis(&r.p).1.abs() < 0.1, "at rest: {:?}", axis(&r.p));
    let r = run("", Watch::RpdoDeadline, 0, SPIN, ms(400), ms(1000));
    assert_eq!(r.emcys().first(), Some(&0x8250));
    assert_eq!(r.state(), Some(DriveState::OperationEnabled));
    assert!(axis(&r.p).1 > 15.0, "no action: {:?}", axis(&r.p));
}

#[test]
fn without_supervision_nothing_reacts() {
    // Today's gateway configures neither 1016h nor 1400h sub 5: no EMCY, no state change.
    let mut p = Pair::new(&axis_cfg(ClockMode::RealTime, ""));
    p.master.nmt(NmtCommand::Start, Some(node(1)));
    p.settle();
    p.start_sync(1000);
    master_alive(&mut p, ms(200), SPIN, |k| if k < 5 { 0x06 } else { 0x0F });
    p.master.stop_sync();
    let t = p.now;
    p.advance(ms(1000));
    assert!(p.sent(0x081, t).is_empty());
    assert_eq!(
        p.sim.node(node(1)).unwrap().drive_state(),
        Some(DriveState::OperationEnabled)
    );
}

#[test]
fn the_supervision_objects_are_in_the_drive_eds() {
    let eds = vcan_sim::objects::drive_eds(None);
    for section in ["[1016sub1]", "[1029sub1]", "[1400sub5]", "[6007]"] {
        assert!(eds.contains(section), "{section} missing");
    }
    let parsed = drives::eds::read_eds(&eds).unwrap();
    assert_eq!(parsed.od.int(0x6007, 0), Some(1), "6007h default 1: fault");
    assert_eq!(parsed.od.int(0x1029, 1), Some(0));
    // The shared PDO layout's dummy entries: the simulated drive accepts them all.
    assert!(eds.contains("[DummyUsage]\nDummy0001=1\n"));
    assert_eq!(parsed.dummy_usage, [1, 2, 3, 4, 5, 6, 7]);
}

/// A vertical axis: 1 N m of load (past the 0.45 N m of static friction), held by 500 per
/// mille (1 N m) while the master is there; 6007h = 2 (disable voltage) on a heartbeat loss.
fn vertical_axis(brake: bool) -> Run {
    let keys = format!("load_torque_nm = 1.0\nbrake = {brake}");
    run(&keys, Watch::Heartbeat, 2, 500, ms(400), ms(1000))
}

#[test]
fn a_load_moves_the_axis_once_the_drive_lets_go_and_a_brake_holds_it() {
    let free = vertical_axis(false);
    assert_eq!(free.state(), Some(DriveState::SwitchOnDisabled));
    let (x, v) = axis(&free.p);
    assert!(
        v < -5.0 && x < free.at_death.0 - 1.0,
        "falls: {x} {v} after {:?}",
        free.at_death
    );

    let held = vertical_axis(true);
    assert_eq!(held.state(), Some(DriveState::SwitchOnDisabled));
    let (x, v) = axis(&held.p);
    assert_eq!(v, 0.0, "braked");
    assert!(
        (x - held.at_death.0).abs() < 0.05,
        "held: {x} after {:?}",
        held.at_death
    );
}

/// A heater (node 10, time scale 100) whose master watches it with 1016h (node 127, 300 ms),
/// 1029h = 1 and 6443h sub 1 = `error_mode`, commands 100 % by RPDO1 with its heartbeat for
/// 1 s, then dies for 1 s. Returns the pair, the temperature when it died and the peak after.
fn heater_master_loss(error_mode: u8) -> (Pair, f64, f64) {
    let mut c =
        SimConfig::from_toml("[[node]]\nnode_id = 10\nkind = \"heater\"\ntime_scale = 100.0\n")
            .unwrap();
    c.clock = Some(ClockMode::RealTime);
    let mut p = Pair::new(&c);
    p.write(10, 0x1029, 1, &[1]);
    p.write(10, 0x6443, 1, &[error_mode]);
    p.write(10, 0x1016, 1, &((127u32 << 16) | 300).to_le_bytes());
    p.master.nmt(NmtCommand::Start, Some(node(10)));
    p.settle();
    p.start_sync(1000);
    let mut next_hb = p.now;
    p.advance_with(ms(1000), |p| {
        if p.now >= next_hb {
            p.master.send(CanFrame::new(0x77F, &[0x05]).unwrap());
            next_hb = p.now + ms(100);
        }
        for e in std::mem::take(&mut p.events) {
            if let MasterEvent::Frame(f) = e {
                if f.std_id() == Some(0x18A) {
                    p.master
                        .send(CanFrame::new(0x20A, &10_000i16.to_le_bytes()).unwrap());
                }
            }
        }
    });
    let jaw = |p: &Pair| p.sim.heater(node(10)).unwrap().temp_c;
    assert_eq!(
        p.sim.node(node(10)).unwrap().heater_applied_power_pct(),
        100.0
    );
    p.master.stop_sync();
    let at_death = jaw(&p);
    let mut peak = at_death;
    p.advance_with(ms(1000), |p| peak = peak.max(jaw(p)));
    (p, at_death, peak)
}

#[test]
fn heater_output_goes_to_its_error_value_on_a_heartbeat_loss() {
    let (p, at_death, peak) = heater_master_loss(1);
    let h = p.sim.node(node(10)).unwrap();
    assert!(h.heater_output_held());
    assert_eq!(h.heater_applied_power_pct(), 0.0, "6444h sub 1 default 0");
    assert_eq!(h.heater_power_pct(), 100.0, "the command itself stays");
    let emcy: Vec<_> = p.sent(0x08A, Instant::ZERO);
    assert_eq!(
        emcy.first().map(|(_, f)| f.data()[..2].to_vec()),
        Some(vec![0x30, 0x81])
    );
    let now = p.sim.heater(node(10)).unwrap().temp_c;
    assert!(at_death > 60.0, "heated: {at_death}");
    assert!(
        now < peak - 20.0,
        "cooling: {at_death} -> peak {peak} -> {now} degC"
    );

    let (p, at_death, peak) = heater_master_loss(0);
    let h = p.sim.node(node(10)).unwrap();
    assert!(!h.heater_output_held());
    assert_eq!(
        h.heater_applied_power_pct(),
        100.0,
        "6443h sub 1 = 0: the last value"
    );
    let now = p.sim.heater(node(10)).unwrap().temp_c;
    assert!(
        now > at_death + 20.0 && now >= peak,
        "still heating: {at_death} -> {now}"
    );
}

#[test]
fn heater_output_comes_back_with_the_master() {
    let (mut p, _, _) = heater_master_loss(1);
    // An error value within 0..100 %: 6444h in 0.01 %.
    p.write(10, 0x6444, 1, &2500i32.to_le_bytes());
    assert_eq!(
        p.sim.node(node(10)).unwrap().heater_applied_power_pct(),
        25.0
    );
    // A power written before the heartbeat is back is no recovery.
    p.write(10, 0x6411, 1, &5000i16.to_le_bytes());
    assert!(p.sim.node(node(10)).unwrap().heater_output_held());
    p.master.send(CanFrame::new(0x77F, &[0x05]).unwrap());
    p.settle();
    p.write(10, 0x6411, 1, &5000i16.to_le_bytes());
    let h = p.sim.node(node(10)).unwrap();
    assert!(!h.heater_output_held());
    assert_eq!(h.heater_applied_power_pct(), 50.0);
}

/// Sends SYNC every 1 ms for `d`, then nothing for `gap`; returns the axis' plant time.
fn sync_then_gap(p: &mut Pair, d: Duration, gap: Duration) -> f64 {
    let end = p.now + d;
    while p.now < end {
        p.master.send(CanFrame::new(0x080, &[]).unwrap());
        p.advance(ms(1));
    }
    p.advance(gap);
    p.sim.axis(node(1)).unwrap().time_s()
}

#[test]
fn sync_locked_plants_follow_sync_through_a_stall_and_run_on_once_sync_stops() {
    let mut p = Pair::new(&axis_cfg(ClockMode::SyncLocked, ""));
    enable_with_torque_by_sdo(&mut p, 500);
    let t_enabled = p.sim.axis(node(1)).unwrap().time_s();
    // 100 SYNCs: one period each, whatever the clock says.
    let t = sync_then_gap(&mut p, ms(100), Duration::ZERO);
    assert!(
        (t - t_enabled - 0.1).abs() < 1.5e-3,
        "one period per SYNC: {t} s after {t_enabled} s"
    );
    // A 50 ms stall of the master (shorter than FREE_RUN_AFTER): the plant waits for SYNC.
    let stalled = sync_then_gap(&mut p, Duration::ZERO, ms(50));
    assert_eq!(stalled, t, "no SYNC for 50 ms: the plant waits");
    let (x_before, _) = axis(&p);
    // The master is gone: 100 ms after its last SYNC the plant runs on, the gap caught up.
    p.advance(ms(150));
    let t_free = p.sim.axis(node(1)).unwrap().time_s();
    assert!(
        t_free - t > 0.19,
        "runs on in real time, gap included: {t_free} s after {t} s"
    );
    let (x_after, v) = axis(&p);
    assert!(
        x_after > x_before && v > 0.0,
        "it moves: {x_before} -> {x_after} rad, {v} rad/s"
    );
}
