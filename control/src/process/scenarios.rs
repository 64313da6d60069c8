//! The heater scenarios `heater-step`, `heater-load` and `heater-mismatch` (note section 6).
//!
//! Common settings: controller period 100 ms, plant stepped exactly at 10 ms, setpoint 160 C,
//! ambient 25 C, both controllers tuned for the nominal jaw. Metrics:
//! - `overshoot_pct`: highest temperature above the setpoint, in % of the 135 K from ambient
//!   to the setpoint (for `heater-load`, the overshoot of the recovery).
//! - `settling_s`: time from the setpoint step (or the load's onset) until the temperature
//!   enters the 2 % band (2.7 K around the setpoint) for good; `None` if it is outside the band
//!   at the end of the run.
//! - `iae`: integral of `|setpoint - T|` over the run [K s].
//!
//! `heater-load`: the jaw starts at steady state at 160 C (controllers initialised to hold it);
//! at 20 s cold film starts running through the jaws and keeps running: a step load of 20 %
//! heater power (60 K of steady-state drop if uncompensated; it pulls the jaw about 5.5 K below
//! the setpoint, twice the 2 % band), entering with the heater power. With a 10 % load the
//! picture is the same (iae 48.0 fixed vs 46.7 fuzzy) but the drop just grazes the band.

use super::fuzzy_nn_pid::{FuzzyNnPid, FuzzyNnPidConfig, FuzzyNnPidOutput};
use super::heater::{HeaterParams, HeaterPlant};
use super::simc_pid::{PiTuning, SimcPi};
use crate::scenario::{Panel, ScenarioDef, ScenarioRun, Trace};

/// Controller period [s].
pub const CONTROL_DT_S: f64 = 0.1;
/// Plant steps per control period (plant at 10 ms).
pub const PLANT_SUBSTEPS: usize = 10;
/// Setpoint of every scenario [C].
pub const SETPOINT_C: f64 = 160.0;
/// Run length of every scenario [s].
pub const RUN_S: f64 = 200.0;
/// Settling band as a fraction of the 135 K span from ambient to the setpoint.
pub const SETTLING_BAND: f64 = 0.02;
/// `heater-load`: onset [s] and size [% of heater power] of the cold-film load.
pub const LOAD_ONSET_S: f64 = 20.0;
pub const LOAD_PCT: f64 = 20.0;
/// Trace decimation: one sample every this many control periods (0.5 s).
const TRACE_EVERY: usize = 5;

/// The self-tuning PID's settings for the plant it is tuned for (the nominal jaw); see the
/// process module doc for the reasoning behind each number.
pub fn fuzzy_config(plant: &HeaterParams) -> FuzzyNnPidConfig {
    let pi = PiTuning::simc_tight(plant);
    FuzzyNnPidConfig {
        kp0_pct_per_k: pi.kc_pct_per_k,
        ki0_pct_per_k_s: pi.ki_pct_per_k_s(),
        kd0_pct_s_per_k: 0.0,
        dkp_max_pct_per_k: 0.3 * pi.kc_pct_per_k,
        dki_max_pct_per_k_s: 0.3 * pi.ki_pct_per_k_s(),
        dkd_max_pct_s_per_k: 0.5 * pi.kc_pct_per_k * plant.dead_time_s,
        e_full_k: 20.0,
        ec_full_k_s: 2.0,
        eta: [0.15, 0.15, 0.15],
        rho_min: 0.2,
        rho_max: 1.25,
        horizon_s: 2.0 * plant.dead_time_s,
        model: *plant,
        tracking_time_s: pi.tracking_time_s,
        power_min_pct: plant.power_min_pct,
        power_max_pct: plant.power_max_pct,
    }
}

/// Which heater controller.
#[derive(Debug, Clone, PartialEq)]
pub enum HeaterController {
    /// SIMC-tuned PI with anti-windup (`pid_fixed`).
    PidFixed(SimcPi),
    /// Fuzzy-neural self-tuning PID (`fuzzy_nn_pid`).
    FuzzyNnPid(Box<FuzzyNnPid>),
}

impl HeaterController {
    pub fn name(&self) -> &'static str {
        match self {
            HeaterController::PidFixed(_) => "pid_fixed",
            HeaterController::FuzzyNnPid(_) => "fuzzy_nn_pid",
        }
    }

    /// Both controllers tuned for the nominal jaw, with integral state `initial_integral_pct`.
    pub fn both(initial_integral_pct: f64) -> [HeaterController; 2] {
        let nominal = HeaterParams::nominal();
        [
            HeaterController::PidFixed(SimcPi::new(
                PiTuning::simc_tight(&nominal),
                initial_integral_pct,
            )),
            HeaterController::FuzzyNnPid(Box::new(FuzzyNnPid::new(
                fuzzy_config(&nominal),
                initial_integral_pct,
            ))),
        ]
    }

    fn step(&mut self, setpoint_c: f64, measured_c: f64, dt_s: f64) -> FuzzyNnPidOutput {
        match self {
            HeaterController::PidFixed(pi) => {
                let o = pi.step(setpoint_c, measured_c, dt_s);
                FuzzyNnPidOutput {
                    power_pct: o.power_pct,
                    p_pct: o.p_pct,
                    i_pct: o.i_pct,
                    d_pct: 0.0,
                    kp_pct_per_k: pi.tuning.kc_pct_per_k,
                    ki_pct_per_k_s: pi.tuning.ki_pct_per_k_s(),
                    kd_pct_s_per_k: 0.0,
                    e_k: o.e_k,
                    ec_k_s: 0.0,
                    s_k: o.e_k,
                    rho: [1.0; 3],
                }
            }
            HeaterController::FuzzyNnPid(f) => f.step(setpoint_c, measured_c, dt_s),
        }
    }
}

/// One heater experiment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeaterCase {
    /// The true plant.
    pub plant: HeaterParams,
    /// Initial temperature; if it equals the setpoint the plant starts at steady state.
    pub start_c: f64,
    pub setpoint_c: f64,
    /// Load `(onset_s, size_pct)`, if any.
    pub load: Option<(f64, f64)>,
    pub run_s: f64,
}

impl HeaterCase {
    pub fn step(plant: HeaterParams) -> Self {
        Self {
            plant,
            start_c: plant.ambient_c,
            setpoint_c: SETPOINT_C,
            load: None,
            run_s: RUN_S,
        }
    }

    pub fn load() -> Self {
        let plant = HeaterParams::nominal();
        Self {
            plant,
            start_c: SETPOINT_C,
            setpoint_c: SETPOINT_C,
            load: Some((LOAD_ONSET_S, LOAD_PCT)),
            run_s: RUN_S,
        }
    }

    /// Time from which settling is measured: the load's onset, else 0.
    fn event_s(&self) -> f64 {
        self.load.map_or(0.0, |(t, _)| t)
    }
}

/// Result of one heater run.
#[derive(Debug, Clone)]
pub struct HeaterRun {
    pub overshoot_pct: f64,
    pub settling_s: Option<f64>,
    pub iae_k_s: f64,
    /// Largest drop below the setpoint after the event [K].
    pub max_drop_k: f64,
    pub trace: Trace,
}

/// Runs `controller` on `case`.
pub fn simulate(case: &HeaterCase, mut controller: HeaterController) -> HeaterRun {
    let p = case.plant;
    let plant_dt = CONTROL_DT_S / PLANT_SUBSTEPS as f64;
    let past = if case.start_c == case.setpoint_c {
        p.steady_power_pct(case.start_c)
    } else {
        0.0
    };
    let mut plant = HeaterPlant::new(p, case.start_c, past, plant_dt);
    let span_k = case.setpoint_c - p.ambient_c;
    let band_k = SETTLING_BAND * span_k;
    let steps = (case.run_s / CONTROL_DT_S).round() as usize;
    let (mut iae, mut max_above, mut max_drop) = (0.0_f64, 0.0_f64, 0.0_f64);
    let mut last_outside_s: Option<f64> = None;
    let mut outside_at_end = false;
    let mut trace = Trace::default();
    for k in 0..steps {
        let t = k as f64 * CONTROL_DT_S;
        let temp = plant.temp_c;
        let out = controller.step(case.setpoint_c, temp, CONTROL_DT_S);
        let load = match case.load {
            Some((onset, size)) if t >= onset => size,
            _ => 0.0,
        };
        if k % TRACE_EVERY == 0 {
            trace.push(
                t,
                &[
                    ("temp_c", temp),
                    ("setpoint_c", case.setpoint_c),
                    ("power_pct", out.power_pct),
                    ("load_pct", load),
                    ("kp_pct_per_k", out.kp_pct_per_k),
                    ("ki_pct_per_k_s", out.ki_pct_per_k_s),
                    ("kd_pct_s_per_k", out.kd_pct_s_per_k),
                    ("rho_p", out.rho[0]),
                    ("rho_i", out.rho[1]),
                    ("rho_d", out.rho[2]),
                ],
            );
        }
        for _ in 0..PLANT_SUBSTEPS {
            let before = plant.temp_c;
            let t_sub = plant_dt;
            plant.step(out.power_pct, load);
            let e_mid = case.setpoint_c - 0.5 * (before + plant.temp_c);
            iae += e_mid.abs() * t_sub;
        }
        let t_end = t + CONTROL_DT_S;
        let e = case.setpoint_c - plant.temp_c;
        max_above = max_above.max(-e);
        if t_end >= case.event_s() {
            max_drop = max_drop.max(e);
        }
        outside_at_end = e.abs() > band_k;
        if outside_at_end {
            last_outside_s = Some(t_end);
        }
    }
    let settling_s = if outside_at_end {
        None
    } else {
        Some(last_outside_s.map_or(0.0, |t| t - case.event_s()).max(0.0))
    };
    HeaterRun {
        overshoot_pct: 100.0 * max_above / span_k,
        settling_s,
        iae_k_s: iae,
        max_drop_k: max_drop,
        trace,
    }
}

fn to_scenario_run(scenario: &str, name: &str, case: &HeaterCase, run: HeaterRun) -> ScenarioRun {
    let mut metrics = vec![
        ("overshoot_pct", Some(run.overshoot_pct)),
        ("settling_s", run.settling_s),
        ("iae", Some(run.iae_k_s)),
    ];
    if case.load.is_some() {
        metrics.push(("max_drop_k", Some(run.max_drop_k)));
    }
    ScenarioRun {
        scenario: scenario.to_string(),
        controller: name.to_string(),
        metrics,
        trace: run.trace,
    }
}

/// Runs both controllers on `case`.
pub fn run_case(scenario: &str, case: &HeaterCase) -> Vec<ScenarioRun> {
    let i0 = if case.start_c == case.setpoint_c {
        case.plant.steady_power_pct(case.setpoint_c)
    } else {
        0.0
    };
    HeaterController::both(i0)
        .into_iter()
        .map(|c| {
            let name = c.name();
            to_scenario_run(scenario, name, case, simulate(case, c))
        })
        .collect()
}

fn run_step() -> Vec<ScenarioRun> {
    run_case("heater-step", &HeaterCase::step(HeaterParams::nominal()))
}

fn run_load() -> Vec<ScenarioRun> {
    run_case("heater-load", &HeaterCase::load())
}

fn run_mismatch() -> Vec<ScenarioRun> {
    run_case(
        "heater-mismatch",
        &HeaterCase::step(HeaterParams::mismatched()),
    )
}

fn panels() -> Vec<Panel> {
    vec![
        Panel {
            title: "jaw temperature",
            y_label: "T [C]",
            channels: &["temp_c"],
            shared_channels: &["setpoint_c"],
        },
        Panel {
            title: "heater power",
            y_label: "u [%]",
            channels: &["power_pct"],
            shared_channels: &["load_pct"],
        },
        Panel {
            title: "proportional gain",
            y_label: "Kp [%/K]",
            channels: &["kp_pct_per_k"],
            shared_channels: &[],
        },
        Panel {
            title: "integral gain",
            y_label: "Ki [%/(K s)]",
            channels: &["ki_pct_per_k_s"],
            shared_channels: &[],
        },
        Panel {
            title: "derivative gain",
            y_label: "Kd [% s/K]",
            channels: &["kd_pct_s_per_k"],
            shared_channels: &[],
        },
    ]
}

/// The heater scenarios, for [`crate::scenarios`].
pub fn scenarios() -> Vec<ScenarioDef> {
    vec![
        ScenarioDef {
            name: "heater-step",
            description: "sealing-jaw heater, 25 C to 160 C on the nominal plant (3 K/%, 40 s, \
                          2 s dead time), 200 s: SIMC PI vs fuzzy-neural self-tuning PID",
            run: run_step,
            panels: panels(),
        },
        ScenarioDef {
            name: "heater-load",
            description: "heater at 160 C steady state; from 20 s cold film draws 20 % of heater \
                          power, 200 s",
            run: run_load,
            panels: panels(),
        },
        ScenarioDef {
            name: "heater-mismatch",
            description: "25 C to 160 C on a plant with 1.5x gain, 0.6x time constant, 2x dead \
                          time; both controllers tuned for the nominal plant, 200 s",
            run: run_mismatch,
            panels: panels(),
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn both(case: &HeaterCase) -> (HeaterRun, HeaterRun) {
        let i0 = if case.start_c == case.setpoint_c {
            case.plant.steady_power_pct(case.setpoint_c)
        } else {
            0.0
        };
        let [fixed, fuzzy] = HeaterController::both(i0);
        (simulate(case, fixed), simulate(case, fuzzy))
    }

    /// Issue 4, `heater-step`: fuzzy_nn_pid overshoot <= 2 %, settling <= 1.25 x pid_fixed.
    #[test]
    fn heater_step_fuzzy_overshoot_and_settling() {
        let (fixed, fuzzy) = both(&HeaterCase::step(HeaterParams::nominal()));
        let ts_fixed = fixed
            .settling_s
            .expect("pid_fixed settles on its own plant");
        let ts_fuzzy = fuzzy.settling_s.expect("fuzzy_nn_pid settles");
        assert!(
            fuzzy.overshoot_pct <= 2.0,
            "overshoot {}",
            fuzzy.overshoot_pct
        );
        assert!(
            ts_fuzzy <= 1.25 * ts_fixed,
            "settling {ts_fuzzy} vs {ts_fixed}"
        );
        // full power alone needs about 26 s to get there; nobody can beat that
        assert!(ts_fuzzy > 25.0 && ts_fixed > 25.0);
    }

    /// Issue 4, `heater-load`: fuzzy_nn_pid iae <= 1.1 x pid_fixed.
    #[test]
    fn heater_load_fuzzy_iae() {
        let (fixed, fuzzy) = both(&HeaterCase::load());
        assert!(
            fuzzy.iae_k_s <= 1.1 * fixed.iae_k_s,
            "iae {} vs {}",
            fuzzy.iae_k_s,
            fixed.iae_k_s
        );
        // the load really disturbs the loop, and both reject it
        assert!(fixed.max_drop_k > 1.0 && fuzzy.max_drop_k > 1.0);
        assert!(fixed.settling_s.is_some() && fuzzy.settling_s.is_some());
    }

    /// Issue 4, `heater-mismatch`: fuzzy_nn_pid settles within the 200 s run, overshoots less
    /// than pid_fixed, and its iae is <= 0.8 x pid_fixed.
    #[test]
    fn heater_mismatch_fuzzy_settles_and_beats_fixed() {
        let (fixed, fuzzy) = both(&HeaterCase::step(HeaterParams::mismatched()));
        assert!(fuzzy.settling_s.is_some(), "fuzzy_nn_pid never settles");
        assert!(
            fuzzy.overshoot_pct < fixed.overshoot_pct,
            "overshoot {} vs {}",
            fuzzy.overshoot_pct,
            fixed.overshoot_pct
        );
        assert!(
            fuzzy.iae_k_s <= 0.8 * fixed.iae_k_s,
            "iae {} vs {}",
            fuzzy.iae_k_s,
            fixed.iae_k_s
        );
    }

    /// The learning is what earns it: with the learning rates at zero (fuzzy tables alone) the
    /// mismatch run does not settle and overshoots more.
    #[test]
    fn heater_mismatch_needs_the_learning() {
        let case = HeaterCase::step(HeaterParams::mismatched());
        let mut config = fuzzy_config(&HeaterParams::nominal());
        let learned = simulate(
            &case,
            HeaterController::FuzzyNnPid(Box::new(FuzzyNnPid::new(config, 0.0))),
        );
        config.eta = [0.0; 3];
        let frozen = simulate(
            &case,
            HeaterController::FuzzyNnPid(Box::new(FuzzyNnPid::new(config, 0.0))),
        );
        assert!(frozen.settling_s.is_none(), "{:?}", frozen.settling_s);
        assert!(learned.overshoot_pct < frozen.overshoot_pct - 3.0);
    }

    /// The baseline behaves as the issue describes: on the mismatched plant the fixed PI
    /// overshoots by more than 20 % and is still outside the band at 200 s (settling_s null).
    #[test]
    fn fixed_pi_fails_on_the_mismatched_plant() {
        let (fixed, _) = both(&HeaterCase::step(HeaterParams::mismatched()));
        assert!(fixed.overshoot_pct > 20.0, "{}", fixed.overshoot_pct);
        assert_eq!(fixed.settling_s, None);
    }

    /// The largest `|rho - 1|` over `heater-step` (nominal jaw) with prediction horizon
    /// `horizon_s`.
    fn nominal_step_rho_excursion(horizon_s: f64) -> f64 {
        let nominal = HeaterParams::nominal();
        let mut config = fuzzy_config(&nominal);
        config.horizon_s = horizon_s;
        let run = simulate(
            &HeaterCase::step(nominal),
            HeaterController::FuzzyNnPid(Box::new(FuzzyNnPid::new(config, 0.0))),
        );
        ["rho_p", "rho_i", "rho_d"]
            .iter()
            .flat_map(|ch| run.trace.channel(ch).unwrap().iter())
            .map(|r| (r - 1.0).abs())
            .fold(0.0, f64::max)
    }

    /// On the plant it was tuned for, one commissioning step does not retune the loop: the
    /// multipliers stay within 10 % of 1. This is what the prediction horizon buys: an approach
    /// on course to settle predicts no error 4 s ahead, so it teaches little. With `T_h` 1 s
    /// the plain error of the approach pushes `rho_p` to its upper bound.
    #[test]
    fn one_nominal_step_leaves_the_tuning_alone() {
        let config = fuzzy_config(&HeaterParams::nominal());
        let worst = nominal_step_rho_excursion(config.horizon_s);
        assert!(worst < 0.1, "rho moved by {worst}");
        let short = nominal_step_rho_excursion(1.0);
        assert!(short > 2.0 * worst, "T_h 1 s: {short}, T_h 4 s: {worst}");
    }

    /// A shift of setpoint changes on the nominal jaw: 25 -> 160 C, then 160 <-> 130 C every
    /// 150 s for 2400 s. Returns the controller afterwards and the worst distance from the
    /// setpoint at the end of each 150 s segment [K].
    pub(crate) fn nominal_shift() -> (FuzzyNnPid, f64) {
        let p = HeaterParams::nominal();
        let mut c = FuzzyNnPid::new(fuzzy_config(&p), 0.0);
        let dt = CONTROL_DT_S / PLANT_SUBSTEPS as f64;
        let mut plant = HeaterPlant::new(p, p.ambient_c, 0.0, dt);
        let mut worst_end_k: f64 = 0.0;
        let per_segment = (150.0 / CONTROL_DT_S).round() as usize;
        for k in 0..16 * per_segment {
            let segment = k / per_segment;
            let sp = if segment.is_multiple_of(2) {
                160.0
            } else {
                130.0
            };
            let o = c.step(sp, plant.temp_c, CONTROL_DT_S);
            for _ in 0..PLANT_SUBSTEPS {
                plant.step(o.power_pct, 0.0);
            }
            if k % per_segment == per_segment - 1 {
                worst_end_k = worst_end_k.max((sp - plant.temp_c).abs());
            }
        }
        (c, worst_end_k)
    }

    /// Over a shift of setpoint changes the learning keeps the loop well behaved: every step
    /// settles to within 0.1 K by the end of its 150 s, and a controller that has learned
    /// through the shift still settles the mismatched jaw with less overshoot than the fixed
    /// PI. (It does not keep the load rejection: see `shifted_tuning_numbers`.)
    #[test]
    fn a_shift_of_setpoint_changes_keeps_the_loop_well_behaved() {
        let (learned, worst_end_k) = nominal_shift();
        assert!(
            worst_end_k < 0.1,
            "{worst_end_k} K off at the end of a segment"
        );
        let mut fresh = FuzzyNnPid::new(fuzzy_config(&HeaterParams::nominal()), 0.0);
        fresh.rho = learned.rho;
        let case = HeaterCase::step(HeaterParams::mismatched());
        let run = simulate(&case, HeaterController::FuzzyNnPid(Box::new(fresh)));
        let (fixed, _) = both(&case);
        assert!(run.settling_s.is_some());
        assert!(run.overshoot_pct < fixed.overshoot_pct);
    }

    /// Prints (with `--nocapture`) what the shift does to the tuning, for the report.
    #[test]
    fn shifted_tuning_numbers() {
        let (learned, _) = nominal_shift();
        let i0 = HeaterParams::nominal().steady_power_pct(SETPOINT_C);
        for (name, case) in [
            ("heater-step", HeaterCase::step(HeaterParams::nominal())),
            ("heater-load", HeaterCase::load()),
        ] {
            let i = if case.load.is_some() { i0 } else { 0.0 };
            let mut c = FuzzyNnPid::new(fuzzy_config(&HeaterParams::nominal()), i);
            c.rho = learned.rho;
            let run = simulate(&case, HeaterController::FuzzyNnPid(Box::new(c)));
            println!(
                "after the shift, rho {:?}: {name} overshoot {:.2} % settling {:?} s iae {:.1}",
                learned.rho, run.overshoot_pct, run.settling_s, run.iae_k_s
            );
            assert!(run.settling_s.is_some());
        }
    }

    /// Metric conventions: settling is measured from the event and is None when the run ends
    /// outside the band.
    #[test]
    fn settling_is_none_when_the_run_ends_outside_the_band() {
        let mut case = HeaterCase::step(HeaterParams::nominal());
        case.run_s = 20.0; // full power alone needs about 26 s
        let (fixed, _) = both(&case);
        assert_eq!(fixed.settling_s, None);
        // starting at steady state with no load nothing ever leaves the band
        case.start_c = case.setpoint_c;
        let (fixed, fuzzy) = both(&case);
        assert_eq!(fixed.settling_s, Some(0.0));
        assert_eq!(fuzzy.settling_s, Some(0.0));
        assert!(fixed.iae_k_s < 1e-9);
    }

    #[test]
    fn scenarios_are_registered_with_plots() {
        let names: Vec<_> = crate::scenarios().iter().map(|d| d.name).collect();
        for n in ["heater-step", "heater-load", "heater-mismatch"] {
            assert!(names.contains(&n), "{n} missing");
        }
        let runs = run_load();
        for def in scenarios() {
            for panel in &def.panels {
                for ch in panel.channels.iter().chain(panel.shared_channels) {
                    assert!(runs[0].trace.channel(ch).is_some(), "{ch}");
                }
            }
        }
    }
}
