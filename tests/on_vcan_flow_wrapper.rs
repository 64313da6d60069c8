//! The shipped flow wrapper on vcan0 (issue 18): `config/flow-wrapper.toml` with its bus on
//! vcan0 instead of in process, and vcan-sim as a real process with the film's drive seeing
//! print marks printed 1 % long (a mark every 252.5 mm of film) and a jaw that cuts
//! (`[[cutter]]`: the film is cut where it is when the jaw's true angle passes 180 deg, and
//! vcan-sim prints each cut against the mark before it). The PLC, over Modbus/TCP, enables both
//! axes, gears the film in with registration (command bit 13), cams the jaw in and starts the
//! master at 120 products/min. Each cut should land 125 mm after its print mark; without the
//! drive's touch probe and the gateway's correction it would walk 2.5 mm a product. Then the
//! report: for each controller (ii, pid_ff, pid; the axes disabled to change it, coupled
//! again, registration searching afresh) and each line rate (60, 120, 200 products/min, the
//! master ramping between them while the line runs), the cuts against their marks.
use std::time::{Duration, Instant};

use system_tests::line::*;
use system_tests::{require_can_interface, root, Proc};

const REGISTRATION: u16 = 1 << 13;
/// Input offsets of an axis block (README, "Modbus/TCP register map").
const REG_BITS: u16 = 41;
const MARKS_ACCEPTED: u16 = 46;
const MARKS_MISSED: u16 = 48;
const REG_ALARM: u16 = 1 << 1;

const PPM: f32 = 120.0;
/// 1 % stretch on a 40 mm pull roller: 250 mm is 6.25 rad of the film axis. The eye sees
/// each mark's edge with 0.1 mm of noise (0.0025 rad) and misses marks 15 and 16 (a smudged
/// print): two in a row, one short of the alarm.
const SIM: &str = r#"
iface = "vcan0"
cycle_us = 1000

[[node]]
node_id = 1
kind = "axis"
name = "film"
photo_eye = { first_mark_rad = 0.0, pitch_rad = 6.25, mark_width_rad = 0.125, drift_rad_per_mark = 0.0625, noise_rad = 0.0025, seed = 18, missing = [15, 16] }

[[node]]
node_id = 2
kind = "axis"
name = "jaw"

[[cutter]]
jaw_node = 2
film_node = 1
cut_angle_rad = 3.141592653589793
film_units_per_rad = 40.0
jaw_units_per_rad = 50.0
seal_zone = 50.0
"#;

/// The shipped flow wrapper on vcan0 with the tolerances the other vcan tests have under UML
/// (see `gateway_config`): 50 late TPDOs, a 200 ms RPDO deadline, 1 rad of following error,
/// and the PLC watchdog off.
fn config() -> String {
    let text = std::fs::read_to_string(root().join("config/flow-wrapper.toml")).unwrap();
    let mut text = text;
    for (from, to) in [
        (
            "kind = \"sim\"\n",
            "interface = \"vcan0\"\nmax_missing_tpdos = 50\nmaster = { rpdo_deadline_ms = 200 }\n",
        ),
        ("watchdog_timeout_ms = 500", TEST_WATCHDOG_OFF),
        (
            "endless = true\n",
            "endless = true\nfollowing_error_rad = 1.0\n",
        ),
        (
            "modulo = 360.0\n",
            "modulo = 360.0\nfollowing_error_rad = 1.0\n",
        ),
    ] {
        assert!(
            text.contains(from),
            "config/flow-wrapper.toml has no {from:?}"
        );
        text = text.replace(from, to);
    }
    text
}

/// A cut vcan-sim printed: `vcan-sim: cut T by node 2: film node 1 at X rad, Y after the
/// start of mark M, seal speed error E %`; its film from the mark [mm] and its seal zone's
/// largest surface speed error [%].
fn cut_after_mark(line: &str) -> Option<(f64, Option<f64>)> {
    let rest = line.split("vcan-sim: cut ").nth(1)?;
    let y = rest.split(" rad, ").nth(1)?.split(' ').next()?;
    let seal = rest
        .split("seal speed error ")
        .nth(1)
        .and_then(|e| e.split(' ').next()?.parse().ok());
    Some((y.parse().ok()?, seal))
}

fn u32_at(plc: &mut Plc, addr: u16) -> u32 {
    let w = plc.input(addr, 2);
    (u32::from(w[0]) << 16) | u32::from(w[1])
}

/// Couples the line: the film geared 1/1 with registration, the jaw on table 0 (absolute,
/// scale 1, ramped in over a product), both in sync; `Err` with the fault code of an axis
/// that faulted on the way.
fn couple(line: &mut Line) -> Result<(), u16> {
    line.plc.write(AXIS1 + 18, &[0, 0]).unwrap();
    line.plc.write_f32(AXIS1 + 24, 1.0).unwrap();
    line.plc.command(AXIS0, ENABLE | GEAR_IN | REGISTRATION);
    line.plc.command(AXIS0, ENABLE | REGISTRATION);
    line.plc.command(AXIS1, ENABLE | CAM_IN);
    line.plc.command(AXIS1, ENABLE);
    for axis in [AXIS0, AXIS1] {
        let s = line.wait_status(axis, "in sync", Duration::from_secs(15), |s| {
            s & ST_IN_SYNC != 0 || s & ST_FAULT != 0
        });
        if s & ST_FAULT != 0 {
            return Err(line.plc.fault(axis));
        }
    }
    Ok(())
}

/// The cuts made over `products` products once registration has taken 3 more marks; `Err`
/// with the fault code if an axis faulted meanwhile (a stall of the guest).
fn measure(line: &mut Line, sim: &Proc, products: usize) -> Result<Vec<(f64, Option<f64>)>, u16> {
    let t0 = Instant::now();
    let marks = u32_at(&mut line.plc, AXIS0 + MARKS_ACCEPTED);
    while u32_at(&mut line.plc, AXIS0 + MARKS_ACCEPTED) < marks + 3 {
        for axis in [AXIS0, AXIS1] {
            if line.plc.status(axis) & ST_FAULT != 0 {
                return Err(line.plc.fault(axis));
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "registration took no marks: {:#06x}\n{}",
            line.plc.input_u16(AXIS0 + REG_BITS),
            line.gateway.output().join("\n")
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let from = sim.output().len();
    let t0 = Instant::now();
    loop {
        for axis in [AXIS0, AXIS1] {
            if line.plc.status(axis) & ST_FAULT != 0 {
                return Err(line.plc.fault(axis));
            }
        }
        let cuts: Vec<(f64, Option<f64>)> = sim.output()[from..]
            .iter()
            .filter_map(|l| cut_after_mark(l))
            .collect();
        if cuts.len() >= products {
            return Ok(cuts);
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "{} cuts in 120 s",
            cuts.len()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Couples the line and measures `products` cuts, coupled again after a stall of the guest
/// (UML on a loaded host can fault an axis: its drive's own reaction to a late RPDO or
/// heartbeat, or a following error): reset, couple and measure again, as the line's PLC
/// would, at most three times.
fn despite_stalls(line: &mut Line, sim: &Proc, products: usize) -> Vec<(f64, Option<f64>)> {
    let online = Duration::from_secs(15);
    for attempt in 1..=3 {
        match couple(line).and_then(|()| measure(line, sim, products)) {
            Ok(c) => return c,
            Err(code) if attempt < 3 && is_stall_fault(code) => {
                eprintln!("attempt {attempt}: stall fault {code:#06x}; reset and again");
                for axis in [AXIS0, AXIS1] {
                    let reset = [ENABLE | FAULT_RESET];
                    write_when_online(&mut line.plc, &line.gateway, axis, &reset, online);
                    write_when_online(&mut line.plc, &line.gateway, axis, &[ENABLE], online);
                }
            }
            Err(code) => panic!(
                "attempt {attempt}: fault {code:#06x}\n{}",
                line.gateway.output().join("\n")
            ),
        }
    }
    unreachable!("the third attempt returns or panics")
}

/// |error| at quantile `p` of `errors`, and the mean error.
fn stats(errors: &[f64]) -> (f64, f64, f64, f64) {
    let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    abs.sort_by(f64::total_cmp);
    let q = |p: f64| abs[((p * abs.len() as f64).ceil() as usize).clamp(1, abs.len()) - 1];
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    (q(0.5), q(0.99), q(1.0), mean)
}

/// The master at `ppm`, at velocity (state 2).
/// Sets the master's rate and waits until it runs at it; the largest |following error| of the
/// film [mm] and the jaw [deg] the PLC read meanwhile (every few ms: the phase error of the
/// speed change as the PLC sees it).
fn master_at(line: &mut Line, ppm: f32) -> (f64, f64) {
    line.plc.write_f32(MASTER + 1, ppm).unwrap();
    worst_until(line, &format!("{ppm} ppm"), |plc| {
        plc.input_u16(MASTER) == 2 && (plc.input_f32(MASTER + 1) - f64::from(ppm)).abs() < 1e-3
    })
}

/// Stops the master (command bit 1) and waits for its standstill; the largest |following
/// error| of the film [mm] and the jaw [deg] meanwhile, as in [`master_at`].
fn master_stop(line: &mut Line) -> (f64, f64) {
    line.plc.command(MASTER, 2);
    line.plc.command(MASTER, 0);
    worst_until(line, "standstill", |plc| plc.input_u16(MASTER) == 0)
}

/// The largest |following error| of the film [mm] and the jaw [deg], read every few ms until
/// `done` (within 20 s).
fn worst_until(line: &mut Line, what: &str, done: impl Fn(&mut Plc) -> bool) -> (f64, f64) {
    let t0 = Instant::now();
    let mut worst = (0.0f64, 0.0f64);
    while !done(&mut line.plc) {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "master not at {what}\n{}",
            line.gateway.output().join("\n")
        );
        let fe = |plc: &mut Plc, axis: u16| plc.input_f32(axis + FOLLOWING_ERROR).abs();
        worst.0 = worst.0.max(fe(&mut line.plc, AXIS0));
        worst.1 = worst.1.max(fe(&mut line.plc, AXIS1));
        std::thread::sleep(Duration::from_millis(2));
    }
    worst
}

/// `axisN.following_error` (float32, user units), from the axis' base.
const FOLLOWING_ERROR: u16 = 8;

/// The largest seal zone surface speed error of `cuts` [%]; every cut must have one.
fn seal_max(cuts: &[(f64, Option<f64>)]) -> f64 {
    cuts.iter()
        .map(|c| c.1.expect("vcan-sim measures each cut's seal zone"))
        .fold(0.0, f64::max)
}

#[test]
fn the_flow_wrapper_on_vcan0_cuts_on_the_print_of_stretched_film() {
    require_can_interface("vcan0");
    let sim = start_vcan_sim(SIM, "vcan0", "flow-wrapper");
    let gw = Gateway::start("flow-wrapper", &config(), &[]);
    gw.booted(&["film", "jaw"]);
    let mut line = Line {
        sim: None,
        plc: Plc::connect(gw.addr),
        gateway: gw.proc,
        iface: "vcan0".into(),
        addr: gw.addr,
    };
    let online = Duration::from_secs(15);
    for axis in [AXIS0, AXIS1] {
        write_when_online(&mut line.plc, &line.gateway, axis, &[ENABLE], online);
        line.wait_status(axis, "enabled", Duration::from_secs(5), |s| {
            s & ST_ENABLED != 0
        });
    }
    line.plc.write_f32(MASTER + 1, PPM).unwrap();
    line.plc.command(MASTER, MASTER_START);
    line.plc.command(MASTER, 0);
    let cuts = despite_stalls(&mut line, &sim, 20);
    // Each cut 125 mm after its mark.
    let errors: Vec<f64> = cuts.iter().map(|c| c.0 - 125.0).collect();
    let (p50, p99, max, mean) = stats(&errors);
    let seal = seal_max(&cuts);
    let missed = u32_at(&mut line.plc, AXIS0 + MARKS_MISSED);
    let bits = line.plc.input_u16(AXIS0 + REG_BITS);
    println!(
        "flow wrapper on vcan0 at {PPM} ppm, film 1 % long, registration: {} cuts, |cut error| p50 {p50:.3} mm, p99 {p99:.3} mm, max {max:.3} mm, mean {mean:+.3} mm; seal zone surface speed error at most {seal:.3} %; marks accepted {}, missed {missed}, registration bits {bits:#06x}",
        errors.len(),
        u32_at(&mut line.plc, AXIS0 + MARKS_ACCEPTED),
    );
    // Without registration 20 products walk 50 mm off the print; with it every cut stays
    // within a few tenths (in process: p99 0.018 mm). UML's coarse timing (the guest stalls,
    // the plants run on) widens it: bounded at 2 mm.
    assert!(p99 < 2.0, "cut errors {errors:.3?}");
    // Marks 15 and 16 are not printed: counted as missed, one short of the alarm (3).
    assert!(missed >= 2, "the two unprinted marks: missed {missed}");
    assert_eq!(bits & REG_ALARM, 0, "no registration alarm");

    // The report: each controller at each rate, 10 cuts a row.
    let mut rows = Vec::new();
    let mut from = PPM;
    for (code, name) in [(0u16, "ii"), (1, "pid_ff"), (2, "pid")] {
        // The controller is taken while the axis is disabled: disable, choose, enable; the
        // master runs on, the axes couple to it again (registration searches afresh).
        for axis in [AXIS0, AXIS1] {
            line.plc.command(axis, 0);
            line.wait_status(axis, "disabled", Duration::from_secs(10), |s| {
                s & ST_ENABLED == 0
            });
            line.plc.write(axis + 1, &[code]).unwrap();
            write_when_online(&mut line.plc, &line.gateway, axis, &[ENABLE], online);
            line.wait_status(axis, "enabled", Duration::from_secs(10), |s| {
                s & ST_ENABLED != 0
            });
        }
        for ppm in [60.0f32, 120.0, 200.0] {
            // The phase error of the speed change, where the axes ride it coupled (not the
            // first rate of a controller: they couple after it).
            let coupled = [AXIS0, AXIS1]
                .iter()
                .all(|&a| line.plc.status(a) & ST_IN_SYNC != 0);
            let ramp = master_at(&mut line, ppm);
            let ramp = coupled.then_some(ramp);
            let cuts = despite_stalls(&mut line, &sim, 10);
            let errors: Vec<f64> = cuts.iter().map(|c| c.0 - 125.0).collect();
            rows.push((name, from, ppm, ramp, stats(&errors), seal_max(&cuts)));
            from = ppm;
        }
    }
    println!("flow wrapper on vcan0, film 1 % long, registration on, 10 cuts a row:");
    println!("| controller | ppm | cut p50 [mm] | cut p99 [mm] | cut max [mm] | cut bias [mm] | seal max [%] | ramp from | ramp film [mm] | ramp jaw [deg] |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for (name, from, ppm, ramp, (p50, p99, max, mean), seal) in &rows {
        let ramp = ramp.map_or("- | - | -".to_string(), |(f, j)| {
            format!("{from} | {f:.3} | {j:.3}")
        });
        println!(
            "| `{name}` | {ppm} | {p50:.3} | {p99:.3} | {max:.3} | {mean:+.3} | {seal:.3} | {ramp} |"
        );
    }
    for (name, _, ppm, _, (_, p99, _, _), seal) in &rows {
        assert!(
            *p99 < 2.0,
            "{name} at {ppm} ppm: cut p99 {p99} mm: {rows:?}"
        );
        // The jaw's surface matches the film in the seal zone (offline: 0.3 to 1.7 %); a jaw
        // off its cam, or a cam that lost the film's speed, is tens of %.
        assert!(
            *seal < 5.0,
            "{name} at {ppm} ppm: seal zone speed error {seal} %: {rows:?}"
        );
    }

    // The line stops from 200 ppm: the master ramps down and both axes come to rest with it,
    // still coupled, nothing faulted.
    let stop = master_stop(&mut line);
    for axis in [AXIS0, AXIS1] {
        let s = line.plc.status(axis);
        assert!(
            s & ST_FAULT == 0 && s & ST_IN_SYNC != 0,
            "axis {axis} after the stop: {s:#06x}"
        );
    }
    println!(
        "stop from 200 ppm (pid): largest following error film {:.3} mm, jaw {:.3} deg",
        stop.0, stop.1
    );
}
