//! The axis benchmark of design note section 4: the same plant, the same bandwidth
//! (`lambda = c = wn`) for every controller, 1 kHz control with encoder quantization and the
//! one-period bus delay, plant at 20 kHz.
//!
//! Scenarios: `reversal` (`0.1*(1 - cos(pi*t))` rad, 10 s), `slow-sine` (`0.5*sin(0.2*pi*t)`,
//! 10 s), `drift` (reversal with `Fc, Fs` ramped +50 % over 1 s from t = 5 s), `step` (S-curve
//! index moves of 0.5 rad back and forth with dwells, 10 s), `srv02-reversal` (the reversal on
//! the paper's Quanser SRV02 in voltage mode). Controllers: `pid`, `pid_ff`, `ii`, `oracle`.
//!
//! Metrics (radians; command units, N m or V): `rms` and `max` of the true tracking error,
//! `reversal_peak` (peak |e| within +-50 ms of each reversal of the reference velocity, the start
//! from rest excluded), `rms_tail` (RMS over the last half), `du` (sum of |u_k - u_k-1|, chatter),
//! `saturation` (fraction of periods with the command at its limit), `ki` (integral rate (1/s):
//! for `pid` and `pid_ff` the one the grid search over [`KI_GRID`] found best for each on this
//! scenario, for `ii` its fixed small integral action, null for the oracle).

use crate::axis::controller::{AxisModel, Oracle, Pid};
use crate::axis::{
    AxisController, AxisMeasurement, AxisParams, AxisPlant, AxisReference, FrictionDrift, SyncDelay,
};
use crate::ii::{IiConfig, IiController};
use crate::lugre::LuGreParams;
use crate::scenario::{Panel, ScenarioDef, ScenarioRun, Trace};
use crate::trajectory::{self, MotionLimits, PointToPoint};

/// Control period (s) (1 kHz).
pub const DT_S: f64 = 1e-3;
/// Default closed-loop bandwidth (rad/s).
pub const WN: f64 = 30.0;
/// Half-width of the reversal windows (s).
pub const REVERSAL_WINDOW_S: f64 = 0.05;
/// The PID integral rates (1/s) searched.
pub const KI_GRID: [f64; 16] = [
    0.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0, 120.0, 150.0, 200.0,
    300.0,
];

/// A reference signal.
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// `0.1*(1 - cos(pi*t))`.
    Reversal,
    /// `0.5*sin(0.2*pi*t)`.
    SlowSine,
    /// Consecutive point-to-point moves (each starts where the previous ended).
    Moves(Vec<PointToPoint>),
}

impl Reference {
    pub fn sample(&self, t_s: f64) -> AxisReference {
        match self {
            Reference::Reversal => trajectory::reversal(t_s),
            Reference::SlowSine => trajectory::slow_sine(t_s),
            Reference::Moves(moves) => {
                let idx = moves
                    .iter()
                    .rposition(|m| m.end_s() - m.duration_s() <= t_s);
                match idx {
                    Some(i) => moves[i].sample(t_s),
                    None => moves.first().map(|m| m.sample(t_s)).unwrap_or_default(),
                }
            }
        }
    }
}

/// Back-and-forth index moves of 0.5 rad, 2 s apart (v 2 rad/s, a 20 rad/s^2, j 400 rad/s^3).
pub fn index_moves(duration_s: f64) -> Vec<PointToPoint> {
    let lim = MotionLimits {
        velocity_radps: 2.0,
        accel_radps2: 20.0,
        jerk_radps3: 400.0,
    };
    let mut moves = Vec::new();
    let mut t = 0.5;
    let mut at = 0.0;
    while t < duration_s {
        let to = if at == 0.0 { 0.5 } else { 0.0 };
        moves.push(PointToPoint::new(at, to, t, lim));
        at = to;
        t += 2.0;
    }
    moves
}

/// Everything that defines one axis run except the controller.
#[derive(Debug, Clone)]
pub struct AxisSpec {
    pub plant: AxisParams,
    pub drift: Option<FrictionDrift>,
    pub reference: Reference,
    pub duration_s: f64,
    /// The one-period delay of a SYNC-synchronous drive (on in every scenario).
    pub bus_delay: bool,
    /// Closed-loop bandwidth (rad/s).
    pub wn: f64,
    /// What the controllers believe the friction to be.
    pub nominal: LuGreParams,
    /// I&I adaptation gain `gamma` and `k1` (see [`IiConfig`]).
    pub ii_gamma: f64,
    pub ii_k1: f64,
    /// I&I integral rate (1/s) (see [`IiConfig::integral_rate_per_s`]).
    pub ii_ki: f64,
}

impl AxisSpec {
    /// A 10 s run with the bus delay at [`WN`], nominal friction equal to the truth, and the
    /// default I&I gains of [`IiConfig::new`].
    pub fn new(plant: AxisParams, reference: Reference) -> AxisSpec {
        let d = IiConfig::new(AxisModel::from(&plant), plant.friction, WN);
        AxisSpec {
            ii_gamma: d.gamma,
            ii_k1: d.k1,
            ii_ki: d.integral_rate_per_s,
            nominal: plant.friction,
            plant,
            drift: None,
            reference,
            duration_s: 10.0,
            bus_delay: true,
            wn: WN,
        }
    }

    pub fn model(&self) -> AxisModel {
        AxisModel::from(&self.plant)
    }

    /// The default I&I configuration for this spec.
    pub fn ii_config(&self) -> IiConfig {
        IiConfig {
            gamma: self.ii_gamma,
            k1: self.ii_k1,
            integral_rate_per_s: self.ii_ki,
            ..IiConfig::new(self.model(), self.nominal, self.wn)
        }
    }
}

/// The metrics of one run (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisMetrics {
    pub rms: f64,
    pub max: f64,
    pub reversal_peak: Option<f64>,
    pub rms_tail: f64,
    pub du: f64,
    pub saturation: f64,
    /// True if the run was stopped because |e| exceeded 10 rad or went non-finite.
    pub diverged: bool,
    /// Largest |theta_est_i / theta_max_i| seen (for estimators with a box), else 0.
    pub max_box_ratio: f64,
    /// Smallest estimate component seen (for estimators), else 0.
    pub min_estimate: f64,
}

/// A finished run: metrics and (if asked) the trace.
#[derive(Debug, Clone)]
pub struct AxisRun {
    pub metrics: AxisMetrics,
    pub trace: Trace,
}

/// Channels recorded in an axis trace.
pub const CHANNELS: [&str; 9] = [
    "reference_rad",
    "position_rad",
    "error_rad",
    "command",
    "feedback",
    "feedforward",
    "friction_comp",
    "friction_est_nm",
    "friction_true_nm",
];

/// Runs one controller on a spec. `record_every` periods a trace sample is taken (0: none).
/// `theta_max` is the estimator's box, used for the box ratio metric.
pub fn simulate(
    spec: &AxisSpec,
    ctrl: &mut dyn AxisController,
    record_every: usize,
    theta_max: Option<[f64; 3]>,
) -> AxisRun {
    let mut plant = AxisPlant::new(spec.plant);
    if let Some(d) = spec.drift {
        plant = plant.with_drift(d);
    }
    let mut delay = SyncDelay::new(spec.bus_delay);
    let n = (spec.duration_s / DT_S).round() as usize;
    let tail_from = n / 2;
    let limit = spec.plant.command_limit;
    let mut trace = Trace::default();
    let (mut sum2, mut sum2_tail, mut max_e, mut du, mut sat) = (0.0, 0.0, 0.0f64, 0.0, 0usize);
    let mut u_prev = 0.0;
    let mut errors = Vec::with_capacity(n);
    let mut reversals: Vec<usize> = Vec::new();
    let mut last_sign = 0.0;
    let (mut max_box_ratio, mut min_estimate) = (0.0f64, f64::INFINITY);
    let mut diverged = false;
    let mut steps = 0usize;
    for k in 0..n {
        let t = k as f64 * DT_S;
        let r = spec.reference.sample(t);
        let e_true = plant.position_rad() - r.position_rad;
        if !e_true.is_finite() || e_true.abs() > 10.0 {
            diverged = true;
            break;
        }
        steps += 1;
        errors.push(e_true);
        sum2 += e_true * e_true;
        if k >= tail_from {
            sum2_tail += e_true * e_true;
        }
        max_e = max_e.max(e_true.abs());
        if r.velocity_radps.abs() > 1e-12 {
            let s = r.velocity_radps.signum();
            if last_sign != 0.0 && s != last_sign {
                reversals.push(k);
            }
            last_sign = s;
        }
        let meas = AxisMeasurement {
            position_rad: plant.position_measured_rad(),
            velocity_radps: plant.velocity_estimate_radps(),
            command_applied: plant.command_applied(),
            true_friction_nm: Some(plant.friction_nm()),
        };
        let out = ctrl.step(&meas, &r, DT_S);
        if let Some(est) = out.estimate {
            if let Some(mx) = theta_max {
                let th = [est.sigma0, est.sigma1, est.sigma2];
                for i in 0..3 {
                    max_box_ratio = max_box_ratio.max(th[i] / mx[i]);
                    min_estimate = min_estimate.min(th[i]);
                }
            }
        }
        if k > 0 {
            du += (out.command - u_prev).abs();
        }
        u_prev = out.command;
        if out.unsaturated.abs() >= limit {
            sat += 1;
        }
        if record_every > 0 && k % record_every == 0 {
            trace.push(
                t,
                &[
                    ("reference_rad", r.position_rad),
                    ("position_rad", plant.position_rad()),
                    ("error_rad", e_true),
                    ("command", out.command),
                    ("feedback", out.feedback),
                    ("feedforward", out.feedforward),
                    ("friction_comp", out.friction_comp),
                    (
                        "friction_est_nm",
                        out.estimate.map_or(0.0, |e| e.friction_nm),
                    ),
                    ("friction_true_nm", plant.friction_nm()),
                ],
            );
        }
        let u_apply = delay.push(out.command);
        plant.step(u_apply, DT_S);
    }
    let w = (REVERSAL_WINDOW_S / DT_S).round() as usize;
    let reversal_peak = if reversals.is_empty() {
        None
    } else {
        Some(
            reversals
                .iter()
                .map(|&k| {
                    errors[k.saturating_sub(w)..(k + w + 1).min(errors.len())]
                        .iter()
                        .fold(0.0f64, |m, e| m.max(e.abs()))
                })
                .fold(0.0, f64::max),
        )
    };
    let steps_f = steps.max(1) as f64;
    let tail_n = steps.saturating_sub(tail_from).max(1) as f64;
    let metrics = if diverged {
        AxisMetrics {
            rms: f64::INFINITY,
            max: f64::INFINITY,
            reversal_peak: None,
            rms_tail: f64::INFINITY,
            du,
            saturation: sat as f64 / steps_f,
            diverged,
            max_box_ratio,
            min_estimate: if min_estimate.is_finite() {
                min_estimate
            } else {
                0.0
            },
        }
    } else {
        AxisMetrics {
            rms: (sum2 / steps_f).sqrt(),
            max: max_e,
            reversal_peak,
            rms_tail: (sum2_tail / tail_n).sqrt(),
            du,
            saturation: sat as f64 / steps_f,
            diverged,
            max_box_ratio,
            min_estimate: if min_estimate.is_finite() {
                min_estimate
            } else {
                0.0
            },
        }
    };
    AxisRun { metrics, trace }
}

/// The best PID integral rate on this spec by grid search over [`KI_GRID`] (lowest RMS), with
/// its metrics.
pub fn best_pid(spec: &AxisSpec) -> (f64, AxisMetrics) {
    best_pid_with(spec, false)
}

/// As [`best_pid`], for the PID with static friction feedforward if `friction_ff` is set.
pub fn best_pid_with(spec: &AxisSpec, friction_ff: bool) -> (f64, AxisMetrics) {
    let mut best: Option<(f64, AxisMetrics)> = None;
    for &ki in KI_GRID.iter() {
        let mut pid = Pid::new(spec.model(), spec.wn, ki);
        if friction_ff {
            pid = pid.with_friction_ff(spec.nominal);
        }
        let m = simulate(spec, &mut pid, 0, None).metrics;
        if best.as_ref().is_none_or(|(_, b)| m.rms < b.rms) {
            best = Some((ki, m));
        }
    }
    best.expect("grid is not empty")
}

/// The four controllers of the benchmark on one spec, in order pid, pid_ff, ii, oracle.
/// `pid` and `pid_ff` have the same `kp, kd` and each its own best integral rate (the
/// feedforward changes what the integrator has to do, so sharing `pid`'s would handicap it).
/// `record_every` as in [`simulate`].
pub fn run_all(spec: &AxisSpec, record_every: usize) -> Vec<(&'static str, Option<f64>, AxisRun)> {
    let (ki, _) = best_pid(spec);
    let (ki_ff, _) = best_pid_with(spec, true);
    let model = spec.model();
    let mut out = Vec::new();
    let mut pid = Pid::new(model, spec.wn, ki);
    out.push((
        "pid",
        Some(ki),
        simulate(spec, &mut pid, record_every, None),
    ));
    let mut pid_ff = Pid::new(model, spec.wn, ki_ff).with_friction_ff(spec.nominal);
    out.push((
        "pid_ff",
        Some(ki_ff),
        simulate(spec, &mut pid_ff, record_every, None),
    ));
    let cfg = spec.ii_config();
    let mut ii = IiController::new(cfg);
    out.push((
        "ii",
        Some(cfg.integral_rate_per_s),
        simulate(spec, &mut ii, record_every, Some(cfg.theta_max)),
    ));
    let mut oracle = Oracle::new(model, spec.wn, spec.wn);
    out.push((
        "oracle",
        None,
        simulate(spec, &mut oracle, record_every, None),
    ));
    out
}

/// The metrics of a run as a JSON row / table row.
pub fn metric_row(m: &AxisMetrics, ki: Option<f64>) -> Vec<(&'static str, Option<f64>)> {
    let fin = |x: f64| if x.is_finite() { Some(x) } else { None };
    vec![
        ("rms", fin(m.rms)),
        ("max", fin(m.max)),
        ("reversal_peak", m.reversal_peak),
        ("rms_tail", fin(m.rms_tail)),
        ("du", Some(m.du)),
        ("saturation", Some(m.saturation)),
        ("ki", ki),
    ]
}

/// The spec of a named axis scenario.
pub fn spec(name: &str) -> Option<AxisSpec> {
    let axis = AxisParams::packaging_axis();
    Some(match name {
        "reversal" => AxisSpec::new(axis, Reference::Reversal),
        "slow-sine" => AxisSpec::new(axis, Reference::SlowSine),
        "drift" => {
            let mut s = AxisSpec::new(axis, Reference::Reversal);
            s.drift = Some(FrictionDrift {
                start_s: 5.0,
                ramp_s: 1.0,
                factor: 1.5,
            });
            s
        }
        "step" => AxisSpec::new(axis, Reference::Moves(index_moves(10.0))),
        "srv02-reversal" => {
            // The SRV02's 4096-count encoder makes its velocity estimate ~30x noisier than the
            // packaging axis': a smaller k1 keeps the sigma0 estimate from chattering.
            let mut s = AxisSpec::new(AxisParams::srv02(), Reference::Reversal);
            s.ii_k1 = 1.0e5;
            s
        }
        _ => return None,
    })
}

/// Trace decimation of the registered scenarios: every 5 ms.
const RECORD_EVERY: usize = 5;

fn run_named(name: &'static str) -> Vec<ScenarioRun> {
    let spec = spec(name).expect("registered axis scenario");
    run_all(&spec, RECORD_EVERY)
        .into_iter()
        .map(|(ctrl, ki, run)| ScenarioRun {
            scenario: name.to_string(),
            controller: ctrl.to_string(),
            metrics: metric_row(&run.metrics, ki),
            trace: run.trace,
        })
        .collect()
}

fn panels(command_unit: &'static str) -> Vec<Panel> {
    let (u_label, f_label) = match command_unit {
        "V" => ("u [V]", "u_friction [V]"),
        _ => ("u [N m]", "u_friction [N m]"),
    };
    vec![
        Panel {
            title: "angle: reference and actual",
            y_label: "theta [rad]",
            channels: &["position_rad"],
            shared_channels: &["reference_rad"],
        },
        Panel {
            title: "tracking error",
            y_label: "e [rad]",
            channels: &["error_rad"],
            shared_channels: &[],
        },
        Panel {
            title: "command",
            y_label: u_label,
            channels: &["command"],
            shared_channels: &[],
        },
        Panel {
            title: "command parts: feedback and friction compensation",
            y_label: f_label,
            channels: &["feedback", "friction_comp"],
            shared_channels: &[],
        },
        Panel {
            title: "friction: estimate vs truth",
            y_label: "F [N m]",
            channels: &["friction_est_nm", "friction_true_nm"],
            shared_channels: &[],
        },
    ]
}

/// The axis scenarios for the registry ([`crate::scenarios`]).
pub fn all() -> Vec<ScenarioDef> {
    vec![
        ScenarioDef {
            name: "reversal",
            description: "packaging axis, 0.1*(1-cos(pi t)) rad, 10 s, reversals every second",
            run: || run_named("reversal"),
            panels: panels("N m"),
        },
        ScenarioDef {
            name: "slow-sine",
            description: "packaging axis, 0.5*sin(0.2 pi t) rad, 10 s",
            run: || run_named("slow-sine"),
            panels: panels("N m"),
        },
        ScenarioDef {
            name: "drift",
            description: "reversal with Fc, Fs ramped +50 % over 1 s from t = 5 s",
            run: || run_named("drift"),
            panels: panels("N m"),
        },
        ScenarioDef {
            name: "step",
            description: "S-curve index moves of 0.5 rad back and forth with 2 s dwell period",
            run: || run_named("step"),
            panels: panels("N m"),
        },
        ScenarioDef {
            name: "srv02-reversal",
            description: "Quanser SRV02 in voltage mode (the paper's plant), reversal reference",
            run: || run_named("srv02-reversal"),
            panels: panels("V"),
        },
    ]
}

/// One case of the robustness grid: the I&I with wrong nominal friction against the PID.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustnessCase {
    /// Nominal `sigma0n` as a multiple of the true `sigma0`.
    pub sigma0_factor: f64,
    /// Nominal `Fc` as a multiple of the true `Fc`.
    pub fc_factor: f64,
    pub ii: AxisMetrics,
    /// RMS of the best PID on the same run (it does not use the nominal friction).
    pub pid_rms: f64,
    /// The PID's sum |du| on the same run.
    pub pid_du: f64,
}

/// The robustness grid of issue 3: the reversal on the packaging axis for `duration_s`, with the
/// I&I's nominal `sigma0n` x0.5 and x2 and `Fc` -50 % and +50 % (the four corners), against the
/// PID with the integral rate found best on the 10 s reversal.
pub fn robustness_grid(duration_s: f64) -> Vec<RobustnessCase> {
    let mut base = spec("reversal").expect("reversal");
    let (ki, _) = best_pid(&base);
    base.duration_s = duration_s;
    let mut pid = Pid::new(base.model(), base.wn, ki);
    let pid_metrics = simulate(&base, &mut pid, 0, None).metrics;
    let truth = base.plant.friction;
    let mut out = Vec::new();
    for sigma0_factor in [0.5, 2.0] {
        for fc_factor in [0.5, 1.5] {
            let mut s = base.clone();
            s.nominal = LuGreParams {
                sigma0: truth.sigma0 * sigma0_factor,
                fc_nm: truth.fc_nm * fc_factor,
                ..truth
            };
            let cfg = s.ii_config();
            let mut ii = IiController::new(cfg);
            let ii_metrics = simulate(&s, &mut ii, 0, Some(cfg.theta_max)).metrics;
            out.push(RobustnessCase {
                sigma0_factor,
                fc_factor,
                ii: ii_metrics,
                pid_rms: pid_metrics.rms,
                pid_du: pid_metrics.du,
            });
        }
    }
    out
}
