//! linegate and vcan-sim as real processes on a real vcan bus, a PLC's view over Modbus/TCP on
//! loopback. Each test takes its own interface (vcan0..vcan3), so they run side by side; the two
//! PLC watchdog tests share vcan2, one at a time.
use std::time::{Duration, Instant};

use system_tests::line::*;

#[test]
fn drives_boot_a_plc_enables_and_moves_an_axis_and_sigterm_stops_cleanly() {
    let mut line = Line::start("vcan0", &[]);
    line.booted();
    line.wait_status(AXIS0, "bus ok", Duration::from_secs(5), |s| {
        s & ST_BUS_OK != 0
    });
    line.plc.command(AXIS0, ENABLE);
    line.wait_status(AXIS0, "enabled", Duration::from_secs(5), |s| {
        s & ST_ENABLED != 0
    });
    // Target 90 deg at 180 deg/s, then a rising edge of start move.
    let mut words = i32_words(90_000).to_vec();
    words.extend_from_slice(&f32_words(180.0));
    line.plc.write(AXIS0 + 2, &words).unwrap();
    line.plc.command(AXIS0, ENABLE | START_MOVE);
    line.plc.command(AXIS0, ENABLE);
    line.wait_status(AXIS0, "moving", Duration::from_secs(2), |s| {
        s & ST_MOVING != 0
    });
    // The PLC contract: "in position" means settled within the axis' position window of the
    // target, so the position read with the bit, in the same request, is within it. The axis
    // may take seconds to settle there: the default `ii` tuning hunts around its target
    // against static friction (about 0.09 deg, see the in-process axis tests).
    let pos = wait_in_position(&mut line.plc, &line.gateway, AXIS0, Duration::from_secs(20));
    println!("in position at {pos} deg");
    assert!(
        (pos - 90.0).abs() <= POSITION_WINDOW_DEG,
        "in position at {pos} deg"
    );
    assert!(
        line.plc.position(AXIS1).abs() < 0.05,
        "the other axis did not move"
    );
    // SIGTERM: controlled stop, drives disabled, exit 0.
    line.gateway.signal("TERM");
    let status = line.gateway.wait_exit(Duration::from_secs(10));
    assert!(status.success(), "exit status {status:?}");
    line.gateway
        .wait_for("SIGTERM: controlled stop", Duration::from_secs(1));
    line.gateway
        .wait_for("bus stopped, drives disabled", Duration::from_secs(1));
}

#[test]
fn a_lost_heartbeat_faults_the_axis_and_a_rebooted_drive_waits_for_a_reset() {
    let mut line = Line::start("vcan1", &[]);
    line.booted();
    line.plc.command(AXIS0, ENABLE);
    line.wait_status(AXIS0, "enabled", Duration::from_secs(5), |s| {
        s & ST_ENABLED != 0
    });
    // The drives crash.
    line.sim.take().unwrap().signal("KILL");
    line.wait_status(AXIS0, "fault, bus not ok", Duration::from_secs(3), |s| {
        s & ST_FAULT != 0 && s & ST_BUS_OK == 0
    });
    assert_eq!(line.plc.fault(AXIS0), 0xFF01, "heartbeat lost");
    line.gateway
        .wait_for("heartbeat lost", Duration::from_secs(1));
    // They come back (power cycle): boot-up messages, reconfigured, waiting for a reset.
    line.sim = Some(start_sim(&line.iface));
    line.wait_status(AXIS0, "bus ok again", Duration::from_secs(10), |s| {
        s & ST_BUS_OK != 0
    });
    line.gateway
        .wait_for("drive rebooted", Duration::from_secs(1));
    assert_eq!(
        line.plc.fault(AXIS0),
        0xFF07,
        "rebooted: waits for a fault reset"
    );
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        line.plc.status(AXIS0) & ST_ENABLED,
        0,
        "not enabled before the reset, although enable is set"
    );
    line.plc.command(AXIS0, FAULT_RESET);
    line.plc.command(AXIS0, ENABLE);
    line.wait_status(
        AXIS0,
        "enabled after the reset",
        Duration::from_secs(5),
        |s| s & ST_ENABLED != 0,
    );
    assert_eq!(line.plc.fault(AXIS0), 0);
}

/// The PLC watchdog's tests share vcan2: one at a time.
static VCAN2: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// How long a stopped axis may take to show standstill (see the watchdog test for why it is
/// this long: a starved guest's stalls, not the hold loop).
const STANDSTILL_WAIT: Duration = Duration::from_secs(10);

#[test]
fn the_plc_watchdog_stops_the_axes_when_the_plc_stops_writing() {
    let _one = VCAN2.lock().unwrap_or_else(|e| e.into_inner());
    // A 3 s watchdog: under UML on a loaded host the guest stalls for 1.2 to 1.9 s at times
    // (measured by the pymodbus PLC), and a 300 ms watchdog expired while this test fed it.
    let mut line = Line::start(
        "vcan2",
        &[("watchdog_timeout_ms = 0", "watchdog_timeout_ms = 3000")],
    );
    line.booted();
    let mut wd = 0u16;
    line.plc.write(0, &[wd]).unwrap();
    line.plc.write(AXIS0 + 10, &f32_words(90.0)).unwrap(); // jog at 90 deg/s
    line.plc.command(AXIS0, ENABLE | JOG_POSITIVE);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(1500) {
        wd = wd.wrapping_add(1);
        line.plc.write(0, &[wd]).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        line.plc.velocity(AXIS0) > 45.0,
        "jogging: {} deg/s",
        line.plc.velocity(AXIS0)
    );
    assert_eq!(
        line.plc.input(5, 1)[0] & 1,
        0,
        "watchdog not expired while written"
    );
    // The PLC hangs: no more watchdog writes.
    line.wait_status(AXIS0, "quick stop", Duration::from_secs(8), |s| {
        s & ST_QUICK_STOP != 0
    });
    assert_eq!(
        line.plc.input(5, 1)[0] & 1,
        1,
        "gateway.status: watchdog expired"
    );
    // Stopped and holding: at standstill, and not "in position" (the stop cut the jog short).
    // The wait is long for a starved guest: under `stress-ng --cpu 4` the whole UML guest
    // stalls for 0.6 to 2 s at a time, the sim's plant catches up with the held torque when
    // it wakes, and the PLC's poll is served in the burst right after, while the hold loop
    // settles that step (traced: 15 to 57 polls in 3 s, each in such a burst).
    let s = line.wait_status(AXIS0, "standstill", STANDSTILL_WAIT, |s| {
        s & ST_STANDSTILL != 0
    });
    assert_eq!(
        s & ST_IN_POSITION,
        0,
        "in position after a watchdog stop: {s:#06x}"
    );
    // The position no longer moves (the velocity reading of a holding axis dithers around
    // zero by a few counts).
    let p1 = line.plc.position(AXIS0);
    std::thread::sleep(Duration::from_millis(300));
    let p2 = line.plc.position(AXIS0);
    assert!((p2 - p1).abs() < 0.5, "still moving: {p1} then {p2} deg");
}

/// The PLC jogging an axis closes its connection (restarted, its process killed, the cable
/// pulled at its end): the axis quick-stops at once, long before the watchdog's timeout (60 s
/// here, so the close is the only cause within the test). Then another client writes a new
/// watchdog value: the watchdog recovers, but the jog bit the first PLC left set moves
/// nothing; only a fresh edge of it jogs again. (Before issue 16 the close went unnoticed and
/// a new watchdog value resumed the jog.)
#[test]
fn the_plc_closing_its_connection_stops_the_jog_and_a_new_watchdog_value_moves_nothing() {
    let _one = VCAN2.lock().unwrap_or_else(|e| e.into_inner());
    let mut line = Line::start(
        "vcan2",
        &[("watchdog_timeout_ms = 0", "watchdog_timeout_ms = 60000")],
    );
    line.booted();
    line.plc.write(0, &[1]).unwrap();
    line.plc.write(AXIS0 + 10, &f32_words(90.0)).unwrap(); // jog at 90 deg/s
    line.plc.command(AXIS0, ENABLE | JOG_POSITIVE);
    let jogging = |line: &mut Line, what: &str| {
        let t0 = Instant::now();
        while line.plc.velocity(AXIS0) < 45.0 {
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "{what}: not jogging: {} deg/s, status {:#06x}\n{}",
                line.plc.velocity(AXIS0),
                line.plc.status(AXIS0),
                line.gateway.output().join("\n")
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    jogging(&mut line, "the PLC's jog");
    assert_eq!(line.plc.input(5, 1)[0] & 1, 0, "watchdog not expired");
    // The PLC's connection closes; an HMI that only reads takes its place as the observer.
    let plc = std::mem::replace(&mut line.plc, Plc::connect(line.addr));
    let t0 = Instant::now();
    drop(plc);
    line.wait_status(
        AXIS0,
        "quick stop on the close",
        Duration::from_secs(5),
        |s| s & ST_QUICK_STOP != 0,
    );
    let took = t0.elapsed();
    eprintln!("quick stop seen {took:?} after the PLC's connection closed");
    assert_eq!(
        line.plc.input(5, 1)[0] & 1,
        1,
        "gateway.status: watchdog expired"
    );
    let s = line.wait_status(AXIS0, "standstill", STANDSTILL_WAIT, |s| {
        s & ST_STANDSTILL != 0
    });
    assert_ne!(s & ST_ENABLED, 0, "holds enabled: {s:#06x}");
    // A new watchdog value: recovered, and still nothing moves.
    let held = line.plc.position(AXIS0);
    line.plc.write(0, &[2]).unwrap();
    let t0 = Instant::now();
    while line.plc.input(5, 1)[0] & 1 != 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(3),
            "watchdog not recovered"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    for wd in 3..18u16 {
        line.plc.write(0, &[wd]).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let (s, p) = line.plc.status_and_position(AXIS0);
        assert!(
            s & ST_MOVING == 0 && (p - held).abs() < 0.5,
            "moved after a new watchdog value alone: {held} -> {p} deg, status {s:#06x}"
        );
    }
    // A fresh edge of the jog bit (released for a PLC scan, then set): it jogs.
    line.plc.command(AXIS0, ENABLE);
    std::thread::sleep(Duration::from_millis(50));
    line.plc.command(AXIS0, ENABLE | JOG_POSITIVE);
    jogging(&mut line, "a fresh jog edge");
    line.plc.command(AXIS0, ENABLE);
}

#[test]
fn an_emcy_from_a_drive_faults_its_axis_with_the_drive_code() {
    let mut line = Line::start("vcan3", &[]);
    line.booted();
    line.plc.command(AXIS1, ENABLE);
    line.wait_status(AXIS1, "enabled", Duration::from_secs(5), |s| {
        s & ST_ENABLED != 0
    });
    // A service tool on the same bus raises over-temperature (4310h) in drive 2 by writing
    // vcan-sim's fault object 2003h.
    sdo_download(&line.iface, 2, 0x2003, 0, &0x4310u16.to_le_bytes());
    line.wait_status(AXIS1, "fault", Duration::from_secs(3), |s| {
        s & ST_FAULT != 0
    });
    assert_eq!(line.plc.fault(AXIS1), 0x4310, "the drive's EMCY code");
    line.gateway.wait_for("EMCY 0x4310", Duration::from_secs(1));
    assert_eq!(
        line.plc.status(AXIS0) & ST_FAULT,
        0,
        "the other axis is fine"
    );
    // Fault reset: the drive clears its fault and the axis can be enabled again.
    line.plc.command(AXIS1, FAULT_RESET);
    line.plc.command(AXIS1, ENABLE);
    line.wait_status(
        AXIS1,
        "enabled after the reset",
        Duration::from_secs(5),
        |s| s & ST_ENABLED != 0,
    );
}
