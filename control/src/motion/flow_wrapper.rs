//! The flow-wrapper scenario (issue 18): a horizontal flow wrapper's film feed and rotary
//! cross-seal jaw, each a simulated servo with LuGre friction, driven from a virtual master in
//! products, and the cut it makes on the film as the measured outcome.
//!
//! # The machine
//!
//! Choices a flow-wrapper builder's motion engineer would make, each a constant or a field here:
//!
//! - **Master** ([`VirtualMaster`](crate::motion::master::VirtualMaster)): in mm of film, the product pitch [`Geometry::pitch_mm`]
//!   250 mm per product, so a line rate in products per minute (ppm) is `ppm * 250 / 60` mm/s.
//!   Ramps at [`MASTER_ACCEL_MM_PER_S2`] 500 mm/s² with a jerk limit of [`MASTER_JERK_MM_PER_S3`]
//!   5000 mm/s³ (0.1 s to full acceleration): 60 → 120 ppm takes 0.6 s, a stop from 120 ppm
//!   1.1 s, gentle enough not to slip the film in its pull rollers.
//! - **Film feed**: geared 1:1 to the master ([`Gear`](crate::motion::gear::Gear), engaged while the master stands still, so
//!   film mm = master mm with no offset); the servo drives a pull roller of radius
//!   [`Geometry::roller_radius_mm`] 40 mm (80 mm diameter, a common pull-roller size), so the
//!   axis angle is film mm / 40 (rad).
//! - **Cross-seal jaw**: one jaw (one seal and cut per turn) of radius
//!   [`Geometry::jaw_radius_mm`] 50 mm on a cam over the product cycle ([`CamTable`](crate::motion::cam::CamTable), slave in
//!   rad, master in mm of film), 2π per product. In the seal zone, [`Geometry::seal_zone_mm`]
//!   50 mm of film centred on the cut, the jaw's surface moves with the film: a straight line at
//!   `1/r` rad per mm of film. Outside it the jaw catches up along two quintics with boundary
//!   slopes (VDI 2143's poly5 with boundary values): from the seal slope at the zone's edges to
//!   the mean catch-up slope at the cam's wrap, so position, velocity and acceleration are
//!   continuous everywhere. The jaw's circumference (314 mm) is longer than the pitch, so it turns
//!   faster between seals than in them.
//! - **The cut** is at the middle of the seal zone, [`Geometry::cut_offset_mm`] 125 mm after each
//!   product's mark (the distance from the print-mark sensor to the jaw folded in), half a pitch,
//!   so that the seal zone (100..150 mm) lies away from the cam's wrap at 0. The jaw's angle there
//!   is the cut angle ([`Geometry::cut_angle_rad`], π for these numbers).
//! - **Plants** ([`jaw_plant`], [`film_plant`]): the default packaging-axis preset of design note
//!   section 1 (B 0.005 N m s/rad, 6 N m, 2^17 counts/rev, LuGre Fc 0.30 / Fs 0.45 N m), with the
//!   inertia changed: the jaw, a shaft with two heated seal bars referred through its gearbox,
//!   [`JAW_INERTIA_KGM2`] 0.015 kg m² (1.5x the preset); the film roller, a hollow aluminium
//!   pull-roller pair with the film on it, [`FILM_INERTIA_KGM2`] 0.005 kg m² (half the preset).
//!   At 200 ppm (833 mm/s of film) the jaw's cam asks for up to 24.8 rad/s and 176 rad/s²
//!   ([`CamTable::peaks`](crate::motion::cam::CamTable::peaks)): 2.6 N m of inertia torque plus about 0.9 N m of friction and
//!   damping, 3.6 N m in all, so the 6 N m drive keeps 40 % in reserve at the top speed.
//! - **Control**: each axis with each of the controllers `ii` (the I&I adaptive law,
//!   [`IiConfig::new`](crate::ii::IiConfig::new) defaults of the axis benchmark but for the adaptation rate,
//!   [`II_ADAPTATION_RATE_PER_S`] 5/s against 50/s: a one-way axis needs no faster estimate and a
//!   faster one ripples the seal), `pid_ff` and `pid` (the baselines of
//!   design note section 4, each with its integral rate picked from [`KI_GRID`](crate::axis_scenarios::KI_GRID) for the lowest
//!   RMS tracking error of that axis on that run; `pid_ff`'s and `ii`'s nominal friction is the
//!   true one, as in the benchmark), all at the benchmark's bandwidth [`WN`](crate::axis_scenarios::WN) 30 rad/s, 1 kHz,
//!   with the one-SYNC bus delay, encoder quantization and the drive's velocity filter of
//!   [`crate::axis_scenarios::simulate`], plant at 20 kHz ([`track_axis`]). Each cycle the master
//!   is stepped and the film's reference (gear) and the jaw's (cam) are taken from its state:
//!   position, velocity and acceleration by the chain rule ([`FlowWrapper::references`]).
//!
//! The files: [`machine`] (geometry, cam, plants, master, references), [`tracking`] (the axes
//! under control), [`metrics`] (the cut and the other measurements), this one (the scenario's
//! rows for `linegate simulate`).
//!
//! # The runs
//!
//! [`Profile::Steady`] at 60, 120 and 200 ppm: start from standstill, ramp to the line rate,
//! settle for [`Timing::settle_s`], measure for [`Timing::measure_s`]. [`Profile::SpeedChange`]
//! 60 → 120 ppm: the same at 60 ppm, then the speed change on the master's ramp, settle and
//! measure at 120 ppm, then a stop. Its cut and seal metrics cover all of that from the first
//! measured product at 60 ppm to the stop command, the ramp and the products cut during it
//! included; the start-up and the stop are never measured. Only the speed-change rows record a
//! trace (for the plot): the steady rows would overlay a dozen lines of different lengths.
//!
//! # Metrics (the table's columns)
//!
//! - `cut_p50_mm`, `cut_p99_mm`, `cut_max_mm`: |cut position error| over the measured products.
//!   The jaw "cuts where it is": when the jaw's *actual* angle crosses the cut angle (linearly
//!   interpolated between the 1 kHz samples) the *actual* film position (the roller's angle x
//!   its radius, interpolated the same way) is where the film is cut; the error is that less the
//!   ideal `k * pitch + cut_offset` of product `k`. Percentiles by nearest rank, so with fewer
//!   than 100 products p99 is the largest. `cut_bias_mm` is the signed mean (a constant bias is
//!   what an operator trims away with the cut offset; the spread is not). `cuts`: how many.
//! - `seal_pct`: the largest |jaw surface velocity − film velocity| / film speed (%) while the
//!   master is in the seal zone, over the measured part; actual velocities, the master's as film
//!   speed. This is what scuffs or stretches the seal.
//! - `ramp_jaw_mm`, `ramp_film_mm` (speed change only): the largest phase error while the master
//!   ramps, in mm of film: the jaw's angle error (actual − reference) divided by the cam's slope
//!   at the master's position (how far the film runs while the jaw makes the error up; in the seal
//!   zone the error times the jaw radius), and the film roller's angle error times its radius.
//! - `jaw_peak_nm`: the largest jaw torque command; `ki_jaw`, `ki_film`: the integral rates
//!   (1/s) the grid picked for `pid` and `pid_ff`, the I&I's fixed one for `ii`; `ppm` the line
//!   rate (the first one for the speed change, `ppm_to` the second).
//!
//! # Left out
//!
//! Web tension (the film is rigid, film mm = roller angle x radius) is not modelled: the cut
//! error of the standard rows is the servo loops' share of it alone. Film stretch and the
//! print-mark registration that corrects it are in the registration rows ([`print_marks`],
//! [`registration_runs`]). The jaw's sealing pressure (the
//! torque when the jaws meet) and the product's mass on the film are not either.
//!
//! Deterministic: no randomness, time enters only as the fixed 1 ms period.

pub mod machine;
pub mod metrics;
pub mod print_marks;
pub mod tracking;

pub use machine::{
    film_plant, jaw_plant, packaging_axis_with_inertia, FlowWrapper, FlowWrapperError, Geometry,
    MasterRun, Profile, References, Timing, FILM_INERTIA_KGM2, JAW_INERTIA_KGM2,
    MASTER_ACCEL_MM_PER_S2, MASTER_JERK_MM_PER_S3, MAX_PPM,
};
pub use metrics::{jaw_phase_error_mm, measure, Cut, CutDetector, FlowMetrics};
pub use print_marks::{run_registered, PrintedFilm, RegisteredRun, REGISTRATION};
pub use tracking::{
    best_ki_per_s, best_ki_per_s_with_nominal, track_axis, track_axis_with_nominal, AxisServo,
    AxisTrack, ServoSample, Tracking, II_ADAPTATION_RATE_PER_S,
};

use super::master::ppm_from_velocity;
use crate::axis::{AxisParams, AxisReference};
use crate::axis_scenarios::DT_S;
use crate::scenario::{Panel, ScenarioDef, ScenarioRun, Trace};

/// Trace decimation of the recorded runs (periods): every 5 ms.
const RECORD_EVERY: usize = 5;

/// One row of the scenario: a controller on a profile.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowRun {
    /// The controller's name: `ii`, `pid_ff` or `pid`.
    pub controller: &'static str,
    /// The profile.
    pub profile: Profile,
    /// How the jaw was controlled.
    pub jaw: Tracking,
    /// How the film roller was controlled.
    pub film: Tracking,
    /// The metrics.
    pub metrics: FlowMetrics,
    /// The recorded time series (speed change runs only, see [`run_profile`]).
    pub trace: Trace,
}

/// Runs the three controllers on one profile: the master, the references, the PID grid
/// searches per axis, both axes under each controller, the metrics. With `record` a trace every
/// 5 ms: line rate, both phase errors (mm of film), the last cut's error, the jaw torque.
pub fn run_profile(
    machine: &FlowWrapper,
    profile: Profile,
    timing: Timing,
    record: bool,
) -> Result<Vec<FlowRun>, FlowWrapperError> {
    let run = machine.master_run(profile, timing)?;
    let refs = machine.references(&run)?;
    let (jp, fp) = (*machine.jaw_plant(), *machine.film_plant());
    let rows = controllers(machine, &run, &refs);
    Ok(rows
        .into_iter()
        .map(|(controller, jaw_t, film_t)| {
            let jaw = track_axis(&jp, &refs.jaw, jaw_t);
            let film = track_axis(&fp, &refs.film, film_t);
            let metrics = measure(machine, &run, &refs, &jaw, &film);
            let trace = if record {
                trace(machine, &run, &refs, &jaw, &film)
            } else {
                Trace::default()
            };
            FlowRun {
                controller,
                profile,
                jaw: jaw_t,
                film: film_t,
                metrics,
                trace,
            }
        })
        .collect())
}

/// The three controllers of every row, each with the jaw's and the film's [`Tracking`]: `ii`,
/// and `pid_ff` and `pid` with their integral rates from the grid on `run`.
fn controllers(
    machine: &FlowWrapper,
    run: &MasterRun,
    refs: &References,
) -> [(&'static str, Tracking, Tracking); 3] {
    let (jp, fp) = (machine.jaw_plant(), machine.film_plant());
    let ki = |plant: &AxisParams, refs: &[AxisReference], ff: bool| {
        best_ki_per_s(plant, refs, run.measured.clone(), ff)
    };
    [
        ("ii", Tracking::II, Tracking::II),
        (
            "pid_ff",
            Tracking::PidFf {
                ki_per_s: ki(jp, &refs.jaw, true),
            },
            Tracking::PidFf {
                ki_per_s: ki(fp, &refs.film, true),
            },
        ),
        (
            "pid",
            Tracking::Pid {
                ki_per_s: ki(jp, &refs.jaw, false),
            },
            Tracking::Pid {
                ki_per_s: ki(fp, &refs.film, false),
            },
        ),
    ]
}

fn trace(
    machine: &FlowWrapper,
    run: &MasterRun,
    refs: &References,
    jaw: &AxisTrack,
    film: &AxisTrack,
) -> Trace {
    let g = machine.geometry();
    let mut trace = Trace::default();
    let mut detector = CutDetector::new(g.cut_angle_rad());
    let mut last_cut = 0.0;
    let n = [
        jaw.position_rad.len(),
        jaw.command_nm.len(),
        film.position_rad.len(),
        refs.jaw.len(),
        refs.film.len(),
        run.states.len(),
    ]
    .into_iter()
    .min()
    .unwrap_or(0);
    for k in 0..n {
        let film_mm = film.position_rad[k] * g.roller_radius_mm;
        if let Some(c) = detector.sample(jaw.position_rad[k], film_mm) {
            last_cut = c.film_mm - g.ideal_cut_mm(c.product);
        }
        if k % RECORD_EVERY != 0 {
            continue;
        }
        let m = run.states[k];
        let jaw_e_rad = jaw.position_rad[k] - refs.jaw[k].position_rad;
        trace.push(
            k as f64 * DT_S,
            &[
                ("line_rate_ppm", ppm_from_velocity(m.velocity, g.pitch_mm)),
                (
                    "jaw_phase_mm",
                    jaw_phase_error_mm(machine.jaw_cam(), m.position, jaw_e_rad).unwrap_or(0.0),
                ),
                (
                    "film_phase_mm",
                    (film.position_rad[k] - refs.film[k].position_rad) * g.roller_radius_mm,
                ),
                ("cut_error_mm", last_cut),
                ("jaw_torque_nm", jaw.command_nm[k]),
            ],
        );
    }
    trace
}

/// All rows of the scenario for `timing`: each profile of [`Profile::STANDARD`] with the three
/// controllers, traces recorded for the speed change.
pub fn run_all(timing: Timing) -> Result<Vec<FlowRun>, FlowWrapperError> {
    let machine = FlowWrapper::standard()?;
    let mut out = Vec::new();
    for profile in Profile::STANDARD {
        let record = matches!(profile, Profile::SpeedChange { .. });
        out.extend(run_profile(&machine, profile, timing, record)?);
    }
    Ok(out)
}

/// A row as the scenario's JSON row / table row (module doc: metrics).
pub fn scenario_run(row: &FlowRun, machine: &FlowWrapper) -> ScenarioRun {
    let m = &row.metrics;
    let (ppm, ppm_to) = match row.profile {
        Profile::Steady { ppm } => (ppm, None),
        Profile::SpeedChange { from_ppm, to_ppm } => (from_ppm, Some(to_ppm)),
    };
    ScenarioRun {
        scenario: NAME.to_string(),
        controller: row.controller.to_string(),
        metrics: vec![
            ("ppm", Some(ppm)),
            ("ppm_to", ppm_to),
            ("stretch_pct", Some(0.0)),
            ("registration", None),
            ("cuts", Some(m.cut_errors_mm.len() as f64)),
            ("cut_p50_mm", m.cut_p50_mm),
            ("cut_p99_mm", m.cut_p99_mm),
            ("cut_max_mm", m.cut_max_mm),
            ("cut_bias_mm", m.cut_bias_mm),
            ("seal_pct", m.seal_velocity_error_max_pct),
            ("ramp_jaw_mm", m.ramp_phase_jaw_max_mm),
            ("ramp_film_mm", m.ramp_phase_film_max_mm),
            ("jaw_peak_nm", Some(m.jaw_peak_torque_nm)),
            ("ki_jaw", row.jaw.integral_rate_per_s(machine.jaw_plant())),
            (
                "ki_film",
                row.film.integral_rate_per_s(machine.film_plant()),
            ),
        ],
        trace: row.trace.clone(),
    }
}

/// The scenario's name in `linegate simulate`.
pub const NAME: &str = "flow-wrapper";

/// The registered scenario's rows at [`Timing::STANDARD`]; empty if the machine could not be
/// set up (it can: its geometry is constant and tested).
pub fn standard_runs() -> Vec<ScenarioRun> {
    runs_for(Timing::STANDARD)
}

/// The line rate and stretch of the registration rows.
pub const REGISTRATION_PPM: f64 = 120.0;
pub const REGISTRATION_STRETCH: f64 = 0.01;

/// The registration rows ([`print_marks`]): at [`REGISTRATION_PPM`] on film stretched by
/// [`REGISTRATION_STRETCH`], each controller (the PIDs' integral rates from the grid on the
/// unstretched run) without registration and with [`REGISTRATION`]. Only the cut is measured.
pub fn registration_runs(
    machine: &FlowWrapper,
    timing: Timing,
) -> Result<Vec<ScenarioRun>, FlowWrapperError> {
    let run = machine.master_run(
        Profile::Steady {
            ppm: REGISTRATION_PPM,
        },
        timing,
    )?;
    let refs = machine.references(&run)?;
    let (jp, fp) = (*machine.jaw_plant(), *machine.film_plant());
    let rows = controllers(machine, &run, &refs);
    let mut out = Vec::new();
    for (controller, jaw, film) in rows {
        for registration in [None, Some(REGISTRATION)] {
            let r = run_registered(
                machine,
                REGISTRATION_PPM,
                REGISTRATION_STRETCH,
                timing,
                registration,
                jaw,
                film,
            )?;
            let stats = metrics::cut_stats(&r.cut_errors_mm);
            out.push(ScenarioRun {
                scenario: NAME.to_string(),
                controller: controller.to_string(),
                metrics: vec![
                    ("ppm", Some(REGISTRATION_PPM)),
                    ("ppm_to", None),
                    ("stretch_pct", Some(REGISTRATION_STRETCH * 100.0)),
                    (
                        "registration",
                        Some(f64::from(u8::from(registration.is_some()))),
                    ),
                    ("cuts", Some(r.cut_errors_mm.len() as f64)),
                    ("cut_p50_mm", stats.p50_mm),
                    ("cut_p99_mm", stats.p99_mm),
                    ("cut_max_mm", stats.max_mm),
                    ("cut_bias_mm", stats.bias_mm),
                    ("seal_pct", None),
                    ("ramp_jaw_mm", None),
                    ("ramp_film_mm", None),
                    ("jaw_peak_nm", None),
                    ("ki_jaw", jaw.integral_rate_per_s(&jp)),
                    ("ki_film", film.integral_rate_per_s(&fp)),
                ],
                trace: Trace::default(),
            });
        }
    }
    Ok(out)
}

/// The scenario's rows at `timing` (a shorter timing for tests); empty if the machine could not
/// be set up.
pub fn runs_for(timing: Timing) -> Vec<ScenarioRun> {
    let Ok(machine) = FlowWrapper::standard() else {
        return Vec::new();
    };
    let (Ok(rows), Ok(registered)) = (run_all(timing), registration_runs(&machine, timing)) else {
        return Vec::new();
    };
    rows.iter()
        .map(|r| scenario_run(r, &machine))
        .chain(registered)
        .collect()
}

/// The flow-wrapper scenario for the registry ([`crate::scenarios`]).
pub fn scenarios() -> Vec<ScenarioDef> {
    vec![ScenarioDef {
        name: NAME,
        description: "flow wrapper, 250 mm pitch: film geared 1:1, cross-seal jaw on a cam; \
                      60/120/200 ppm and 60->120 ppm then stop; cut position and seal speed",
        run: standard_runs,
        panels: vec![
            Panel {
                title: "line rate (speed change run)",
                y_label: "ppm",
                channels: &["line_rate_ppm"],
                shared_channels: &[],
            },
            Panel {
                title: "jaw phase error (actual - reference), mm of film",
                y_label: "e [mm]",
                channels: &["jaw_phase_mm"],
                shared_channels: &[],
            },
            Panel {
                title: "film phase error (actual - reference)",
                y_label: "e [mm]",
                channels: &["film_phase_mm"],
                shared_channels: &[],
            },
            Panel {
                title: "cut position error of the last product cut",
                y_label: "e [mm]",
                channels: &["cut_error_mm"],
                shared_channels: &[],
            },
            Panel {
                title: "jaw torque command",
                y_label: "u [N m]",
                channels: &["jaw_torque_nm"],
                shared_channels: &[],
            },
        ],
    }]
}

#[cfg(test)]
mod tests {
    use super::*;

    const SHORT: Timing = Timing {
        settle_s: 1.0,
        measure_s: 3.0,
    };

    #[test]
    fn two_runs_are_identical() {
        let m = FlowWrapper::standard().unwrap();
        for profile in [
            Profile::Steady { ppm: 200.0 },
            Profile::SpeedChange {
                from_ppm: 60.0,
                to_ppm: 120.0,
            },
        ] {
            let a = run_profile(&m, profile, SHORT, true).unwrap();
            let b = run_profile(&m, profile, SHORT, true).unwrap();
            assert_eq!(a, b);
            assert!(a.iter().all(|r| !r.trace.t.is_empty()));
        }
    }

    #[test]
    fn the_rows_are_controller_by_line_rate() {
        let all = runs_for(SHORT);
        assert_eq!(all.len(), 18);
        let (runs, registered) = all.split_at(12);
        let names: Vec<&str> = runs.iter().map(|r| r.controller.as_str()).collect();
        assert_eq!(names, ["ii", "pid_ff", "pid"].repeat(4));
        let names: Vec<(&str, Option<f64>)> = registered
            .iter()
            .map(|r| (r.controller.as_str(), r.metric("registration")))
            .collect();
        for (i, c) in ["ii", "pid_ff", "pid"].into_iter().enumerate() {
            assert_eq!(names[2 * i..2 * i + 2], [(c, Some(0.0)), (c, Some(1.0))]);
        }
        for r in registered {
            assert_eq!(
                (r.metric("ppm"), r.metric("stretch_pct")),
                (Some(120.0), Some(1.0))
            );
        }
        let rates: Vec<(Option<f64>, Option<f64>)> = runs
            .iter()
            .map(|r| (r.metric("ppm"), r.metric("ppm_to")))
            .collect();
        for (i, rate) in rates.iter().enumerate() {
            let expected = match i / 3 {
                0 => (Some(60.0), None),
                1 => (Some(120.0), None),
                2 => (Some(200.0), None),
                _ => (Some(60.0), Some(120.0)),
            };
            assert_eq!(*rate, expected, "row {i}");
        }
        for r in runs {
            assert_eq!(r.scenario, NAME);
            for key in [
                "cut_p50_mm",
                "cut_p99_mm",
                "cut_max_mm",
                "seal_pct",
                "ki_jaw",
            ] {
                assert!(r.metric(key).is_some(), "{} {key}", r.controller);
            }
            let has_ramp = r.metric("ppm_to").is_some();
            assert_eq!(r.metric("ramp_jaw_mm").is_some(), has_ramp);
            assert_eq!(r.trace.t.is_empty(), !has_ramp);
        }
    }

    /// Every controller cuts each product inside its seal zone, where the jaw moves with the
    /// film: |error| below half the zone, at every line rate.
    #[test]
    fn every_cut_falls_in_the_seal_zone() {
        let m = FlowWrapper::standard().unwrap();
        let half = m.geometry().seal_zone_mm / 2.0;
        for profile in Profile::STANDARD {
            for row in run_profile(&m, profile, SHORT, false).unwrap() {
                let e = &row.metrics.cut_errors_mm;
                assert!(!e.is_empty() && !row.metrics.diverged);
                assert!(
                    e.iter().all(|e| e.abs() < half),
                    "{} {profile:?}: {e:?}",
                    row.controller
                );
            }
        }
    }

    /// A PID without integral action leaves the friction torque (Coulomb plus viscous, rising
    /// with speed) as a steady lag: the faster the line, the farther off the cut.
    #[test]
    fn without_integral_action_the_cut_error_rises_with_speed() {
        let m = FlowWrapper::standard().unwrap();
        let pid = Tracking::Pid { ki_per_s: 0.0 };
        let mut previous: Option<FlowMetrics> = None;
        for ppm in [60.0, 120.0, 200.0] {
            let run = m.master_run(Profile::Steady { ppm }, SHORT).unwrap();
            let refs = m.references(&run).unwrap();
            let jaw = track_axis(m.jaw_plant(), &refs.jaw, pid);
            let film = track_axis(m.film_plant(), &refs.film, pid);
            let now = measure(&m, &run, &refs, &jaw, &film);
            if let Some(p) = &previous {
                for (name, slower, faster) in [
                    ("p50", p.cut_p50_mm, now.cut_p50_mm),
                    ("p99", p.cut_p99_mm, now.cut_p99_mm),
                    ("max", p.cut_max_mm, now.cut_max_mm),
                ] {
                    let (slower, faster) = (slower.unwrap(), faster.unwrap());
                    assert!(faster > slower, "{ppm} ppm {name}: {faster} <= {slower}");
                }
            }
            previous = Some(now);
        }
    }
}
