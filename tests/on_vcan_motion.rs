//! Packaging motion on vcan1 (issue 18): linegate and vcan-sim as real processes, the line's
//! virtual master started by the PLC at 60 products/min of 250 mm, the knife of
//! config/gateway.toml geared to it 1:1 (1 deg a mm), in sync; then geared out to a stop while
//! the master runs on, and the master stopped. The in-process tests measure the tracking; this
//! one shows the register blocks, the bits and the coupling through the real bus and server.
use std::time::{Duration, Instant};

use system_tests::line::*;

const MASTER: u16 = 8000;
const START: u16 = 1;
const STOP: u16 = 2;
const GEAR_IN: u16 = 1 << 7;
const GEAR_OUT: u16 = 1 << 8;
const ST_COUPLED: u16 = 1 << 10;
const ST_IN_SYNC: u16 = 1 << 11;

/// The master's state (0 standstill, 2 at velocity) and rate [products/min].
fn master(plc: &mut Plc) -> (u16, f64) {
    (plc.input_u16(MASTER), plc.input_f32(MASTER + 1))
}

fn wait_master(line: &mut Line, what: &str, pred: impl Fn(u16, f64) -> bool) {
    let t0 = Instant::now();
    loop {
        let (s, ppm) = master(&mut line.plc);
        if pred(s, ppm) {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "master not {what}: state {s}, {ppm} ppm\n{}",
            line.gateway.output().join("\n")
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Gears the knife in and waits for "in sync"; then, over a second, the worst difference of
/// its velocity from ratio x the master's, 250 deg/s. `Err` with the fault code if the axis
/// faulted on the way.
fn gear_in_and_measure(line: &mut Line) -> Result<f64, u16> {
    line.plc.command(AXIS1, ENABLE | GEAR_IN);
    line.plc.command(AXIS1, ENABLE);
    let s = line.wait_status(AXIS1, "in sync", Duration::from_secs(10), |s| {
        s & ST_IN_SYNC != 0 || s & ST_FAULT != 0
    });
    if s & ST_FAULT != 0 {
        return Err(line.plc.fault(AXIS1));
    }
    assert_ne!(s & ST_COUPLED, 0, "{s:#06x}");
    assert_eq!(
        s & ST_IN_POSITION,
        0,
        "never in position while coupled: {s:#06x}"
    );
    let mut worst = 0.0f64;
    for _ in 0..10 {
        std::thread::sleep(Duration::from_millis(100));
        let (s, v) = (line.plc.status(AXIS1), line.plc.velocity(AXIS1));
        if s & ST_FAULT != 0 {
            return Err(line.plc.fault(AXIS1));
        }
        assert_ne!(s & ST_IN_SYNC, 0, "stays in sync: {s:#06x}");
        worst = worst.max((v - 250.0).abs());
    }
    Ok(worst)
}

#[test]
fn the_knife_geared_to_the_plcs_virtual_master_runs_in_sync_and_gears_out_to_a_stop() {
    let master_table = "\n[[bus.virtual_master]]\nname = \"wrapper\"\npitch = 250.0\nacceleration = 500.0\nmax_ppm = 200.0\n";
    let knife_from = "controller = \"ii\"\nlimits = { following_error_rad = 1.0 }\n";
    let knife_to = "controller = \"ii\"\nmaster = \"wrapper\"\nlimits = { following_error_rad = 1.0, endless = true }\n";
    // The master's table after the knife's (the file's last [[bus.axis]]).
    let mut line = Line::start(
        "vcan1",
        &[
            (knife_from, knife_to),
            (
                "# store_parameters = true\n",
                &format!("# store_parameters = true\n{master_table}"),
            ),
        ],
    );
    line.booted();
    write_when_online(
        &mut line.plc,
        &line.gateway,
        AXIS1,
        &[ENABLE],
        Duration::from_secs(15),
    );
    line.wait_status(AXIS1, "enabled", Duration::from_secs(5), |s| {
        s & ST_ENABLED != 0
    });
    // 60 products/min of 250 mm: 250 mm/s.
    line.plc.write_f32(MASTER + 1, 60.0).unwrap();
    line.plc.command(MASTER, START);
    line.plc.command(MASTER, 0);
    wait_master(&mut line, "at 60 ppm", |s, ppm| {
        s == 2 && (ppm - 60.0).abs() < 1e-3
    });
    // Gear in at 1:1 (numerator int32, denominator uint16), tried again after a stall of the
    // machine (UML: a guest descheduled long enough for a following error at 250 deg/s), as
    // the line's PLC would.
    line.plc.write(AXIS1 + 13, &[0, 1, 1]).unwrap();
    let mut attempt = 0;
    let worst = loop {
        attempt += 1;
        match gear_in_and_measure(&mut line) {
            Ok(worst) => break worst,
            Err(code) if attempt < 3 && is_stall_fault(code) => {
                eprintln!("gear in {attempt}: stall fault {code:#06x}; reset and tried again");
                let online = Duration::from_secs(15);
                write_when_online(
                    &mut line.plc,
                    &line.gateway,
                    AXIS1,
                    &[ENABLE | FAULT_RESET],
                    online,
                );
                write_when_online(&mut line.plc, &line.gateway, AXIS1, &[ENABLE], online);
                line.wait_status(AXIS1, "enabled after a stall", online, |s| {
                    s & ST_ENABLED != 0 && s & ST_FAULT == 0
                });
            }
            Err(code) => panic!(
                "gear in {attempt}: fault {code:#06x}\n{}",
                line.gateway.output().join("\n")
            ),
        }
    };
    println!("geared 1:1 at 250 mm/s: velocity off by at most {worst:.2} deg/s");
    assert!(worst < 25.0, "velocity off by {worst} deg/s");
    // Gear out: a stop, the master running on.
    line.plc.command(AXIS1, ENABLE | GEAR_OUT);
    line.plc.command(AXIS1, ENABLE);
    let s = line.wait_status(
        AXIS1,
        "uncoupled at standstill",
        Duration::from_secs(10),
        |s| s & ST_COUPLED == 0 && s & ST_STANDSTILL != 0,
    );
    assert_eq!(s & ST_FAULT, 0);
    assert_eq!(master(&mut line.plc).0, 2, "the master runs on");
    line.plc.command(MASTER, STOP);
    line.plc.command(MASTER, 0);
    wait_master(&mut line, "at standstill", |s, ppm| s == 0 && ppm == 0.0);
}
