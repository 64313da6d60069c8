//! Issue 18: the shipped flow wrapper (`config/flow-wrapper.toml`) on its simulated drives,
//! through the whole gateway stack: the PLC's commands gear the film in, cam the jaw in and
//! start the virtual master; the jaw "cuts where it is", and the cut's place on the film is the
//! measured outcome: where the film (its actual position) is when the jaw's actual angle passes
//! 180 deg, against 125 mm after each product's print mark on the film. Cycles back to back once
//! the drives are enabled: simulated time, exact and fast.
//!
//! The film's drive has a photo eye on its print marks (the `sim` bus gives an axis with
//! `registration` one, a mark every 250 mm of film from 0); a test prints them stretched.
use common::sim::{boot, exchange, now};
use linegate::engine::{BusCommands, BusEngine};
use linegate::image::{
    command_bits as cb, master_command_bits as mb, status_bits as sb, AxisCommand, MasterCommand,
};
use linegate::registration::bits as rb;
use linegate::settings::Settings;
use linegate::sim_bus::{sim_config, SimTransport};

mod common;

const PPM: f64 = 120.0;

fn commands(film: u16, jaw: u16, master: u16) -> BusCommands {
    let axis = |command: u16| AxisCommand {
        command,
        gear_numerator: 1,
        gear_denominator: 1,
        gear_in_edges: u32::from(command & cb::GEAR_IN != 0),
        cam_table: 0,
        cam_slave_scale: 1.0,
        cam_in_edges: u32::from(command & cb::CAM_IN != 0),
        plc: true,
        ..Default::default()
    };
    BusCommands {
        axes: vec![Some(axis(film)), Some(axis(jaw))],
        groups: vec![],
        heaters: vec![],
        masters: vec![Some(MasterCommand {
            command: master,
            ppm: PPM,
            start_edges: u32::from(master & mb::START != 0),
            stop_edges: 0,
            plc: true,
        })],
    }
}

fn cycle(engine: &mut BusEngine, t: &mut SimTransport, c: &BusCommands) {
    engine.begin_cycle(now());
    exchange(engine, t);
    engine.compute_all(now(), c);
    exchange(engine, t);
}

/// What a run of the line gave: each cut's error against its mark [mm], when both axes were
/// in sync, and the film's registration figures at the end.
struct Run {
    cuts: Vec<f64>,
    synced_at: usize,
    film: linegate::image::AxisStatus,
}

impl Run {
    /// |cut error| at quantile `q`.
    fn abs_quantile(&self, q: f64) -> f64 {
        let mut sorted: Vec<f64> = self.cuts.iter().map(|e| e.abs()).collect();
        sorted.sort_by(f64::total_cmp);
        sorted[((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1]
    }

    fn report(&self, what: &str) {
        eprintln!(
            "flow wrapper at {PPM} ppm on the simulated bus, {what}: in sync after {} ms, {} cuts, |cut error| p50 {:.4} mm, p99 {:.4} mm, max {:.4} mm, mean {:+.4} mm; marks accepted {}, ignored {}, missed {}, last correction {:+.4} mm",
            self.synced_at,
            self.cuts.len(),
            self.abs_quantile(0.5),
            self.abs_quantile(0.99),
            self.abs_quantile(1.0),
            self.cuts.iter().sum::<f64>() / self.cuts.len() as f64,
            self.film.marks_accepted,
            self.film.marks_ignored,
            self.film.marks_missed,
            self.film.registration_correction,
        );
    }
}

/// The shipped line for `cycles` ms with the film printed `stretch` longer than the product
/// (0.01: 1 %), registration on or off.
fn run_line(stretch: f64, registration: bool, cycles: usize) -> Run {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/flow-wrapper.toml");
    let settings = Settings::load_with_env(std::path::Path::new(path), Some(Default::default()))
        .unwrap_or_else(|e| panic!("{e}"));
    let bus = &settings.buses[0];
    let mut sim = sim_config(bus);
    let eye = sim.nodes[0]
        .photo_eye
        .as_mut()
        .expect("the film has a photo eye");
    eye.drift_rad_per_mark = stretch * eye.pitch_rad;
    let print_pitch = 250.0 * (1.0 + stretch);
    let mut t = SimTransport::with_config(bus, &sim).unwrap();
    let mut engine = BusEngine::new(bus, false);
    boot(&mut engine, &mut t);
    // Enabling takes the drives' statuswords (their TPDO's inhibit time is real time): paced.
    let idle = commands(cb::ENABLE, cb::ENABLE, 0);
    let t0 = std::time::Instant::now();
    while !engine
        .statuses()
        .iter()
        .all(|s| s.status & sb::ENABLED != 0)
    {
        assert!(t0.elapsed().as_secs() < 10, "{:?}", engine.statuses());
        cycle(&mut engine, &mut t, &idle);
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    // The PLC's rising edges in one cycle, then held: film geared 1/1 (with registration if
    // asked), jaw on table 0 (absolute, ramped in over a product), the master started.
    let film_cmd = cb::ENABLE | cb::GEAR_IN | if registration { cb::REGISTRATION } else { 0 };
    let run = commands(film_cmd, cb::ENABLE | cb::CAM_IN, mb::START);
    let in_sync = sb::COUPLED | sb::IN_SYNC;
    let (mut cuts, mut prev) = (Vec::new(), None::<(f64, f64)>);
    let mut synced_at = None;
    for k in 0..cycles {
        cycle(&mut engine, &mut t, &run);
        let (film, jaw) = (engine.statuses()[0], engine.statuses()[1]);
        for s in [&film, &jaw] {
            assert_eq!(s.status & sb::FAULT, 0, "cycle {k}: {s:?}");
        }
        let synced = film.status & in_sync == in_sync && jaw.status & in_sync == in_sync;
        let master = engine.master_statuses()[0];
        if synced && synced_at.is_none() && (master.velocity_ppm - PPM).abs() < 1e-6 {
            synced_at = Some(k);
        }
        let (f, j) = (film.actual_position, jaw.actual_position);
        // A cut: the jaw's angle (continuous; the PLC sees it modulo 360) passes 180 deg plus
        // a whole turn going forwards; its place against the mark before it (printed every
        // `print_pitch` from 0) plus 125 mm.
        if let (Some((f0, j0)), Some(s)) = (prev, synced_at) {
            let cut = 180.0 + 360.0 * ((j - 180.0) / 360.0).floor();
            if k > s + 2000 && j0 < cut && j >= cut {
                let film_mm = f0 + (cut - j0) / (j - j0) * (f - f0);
                let product = ((film_mm - 125.0) / print_pitch).round();
                cuts.push(film_mm - (product * print_pitch + 125.0));
            }
        }
        prev = Some((f, j));
    }
    Run {
        cuts,
        synced_at: synced_at.expect("both axes in sync at the line rate"),
        film: engine.statuses()[0],
    }
}

#[test]
fn the_shipped_flow_wrapper_cuts_each_product_at_its_place_on_the_film() {
    let run = run_line(0.0, false, 14_000);
    run.report("film printed at the pitch, no registration");
    // 2 s a cut at 120 ppm, over the last 10 s or so.
    assert!(run.cuts.len() >= 15, "{} cuts", run.cuts.len());
    assert!(
        run.abs_quantile(1.0) < 0.5,
        "a cut more than 0.5 mm off its place: {:?}",
        run.cuts
    );
    // Issue 18's target for ii at 120 ppm, p99 at most 0.2 mm: the shipped adaptation rate
    // (gamma / J 5/s) gives 0.016 mm; the axis benchmark's 50/s gave 0.203 mm.
    assert!(
        run.abs_quantile(0.99) <= 0.2,
        "cut p99 {} mm at 120 ppm: {:?}",
        run.abs_quantile(0.99),
        run.cuts
    );
    assert_eq!((run.film.marks_accepted, run.film.registration), (0, 0));
}

/// Film printed 1 % long: without registration each cut lands 2.5 mm further from its print
/// than the last; with it, each product's mark is measured by the drive's touch probe and
/// corrected before the seal, and the cuts stay on the print.
#[test]
fn registration_holds_the_cut_on_stretched_film_which_drifts_without_it() {
    let off = run_line(0.01, false, 14_000);
    off.report("film 1 % long, no registration");
    let on = run_line(0.01, true, 14_000);
    on.report("film 1 % long, registration");
    assert!(off.cuts.len() >= 15 && on.cuts.len() >= 15);
    // 2.5 mm a product: 20 products and more from the start of the print.
    assert!(off.abs_quantile(1.0) > 30.0, "{:?}", off.cuts);
    assert!(
        on.abs_quantile(0.99) < 0.5,
        "cut p99 {} mm with registration: {:?}",
        on.abs_quantile(0.99),
        on.cuts
    );
    let f = on.film;
    assert_eq!(
        f.registration & (rb::ACTIVE | rb::ALARM),
        rb::ACTIVE,
        "{f:?}"
    );
    assert_eq!((f.marks_missed, f.marks_ignored), (0, 0), "{f:?}");
    assert!(f.marks_accepted >= 25, "{f:?}");
    // Each product's correction is its 2.5 mm of stretch.
    assert!((f.registration_correction - 2.5).abs() < 0.3, "{f:?}");
}

/// The embedded demo (`config/demo.toml`) runs the flow wrapper with no PLC: its master
/// starts at 60 % of its top rate, the film gears in with registration, the cross-seal jaw
/// cams in, and both run in sync with every mark taken.
#[test]
fn the_demo_runs_the_flow_wrapper_without_a_plc() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/demo.toml");
    let settings = Settings::load_with_env(std::path::Path::new(path), Some(Default::default()))
        .unwrap_or_else(|e| panic!("{e}"));
    let bus = settings
        .buses
        .iter()
        .find(|b| b.name == "wrapper")
        .expect("the demo's flow wrapper");
    let mut t = SimTransport::new(bus).unwrap();
    let mut engine = BusEngine::new(bus, true);
    boot(&mut engine, &mut t);
    let none = BusCommands {
        axes: vec![None, None],
        groups: vec![],
        heaters: vec![],
        masters: vec![None],
    };
    let in_sync = sb::COUPLED | sb::IN_SYNC;
    let t0 = std::time::Instant::now();
    let mut cycles = 0;
    loop {
        cycle(&mut engine, &mut t, &none);
        cycles += 1;
        // The statuswords' inhibit time is real time: paced until both are enabled.
        if engine
            .statuses()
            .iter()
            .any(|s| s.status & sb::ENABLED == 0)
        {
            assert!(t0.elapsed().as_secs() < 10, "{:?}", engine.statuses());
            std::thread::sleep(std::time::Duration::from_millis(1));
            continue;
        }
        let (film, jaw) = (engine.statuses()[0], engine.statuses()[1]);
        for s in [&film, &jaw] {
            assert_eq!(s.status & sb::FAULT, 0, "cycle {cycles}: {s:?}");
        }
        if film.status & in_sync == in_sync
            && jaw.status & in_sync == in_sync
            && film.marks_accepted >= 5
        {
            break;
        }
        assert!(cycles < 20_000, "not running: {film:?}\n{jaw:?}");
    }
    let master = engine.master_statuses()[0];
    assert!((master.velocity_ppm - 120.0).abs() < 1e-6, "{master:?}");
    let film = engine.statuses()[0];
    assert_eq!(film.registration & rb::ALARM, 0, "{film:?}");
    assert_eq!(film.registration & rb::ACTIVE, rb::ACTIVE, "{film:?}");
    assert_eq!(film.marks_missed, 0, "{film:?}");
    eprintln!("demo flow wrapper: running in sync after {cycles} cycles, {film:?}");
}
