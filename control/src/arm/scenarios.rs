//! The arm scenarios `arm-nominal` and `arm-disturbed` (note section 5; paper Figures 6-8).
//!
//! Both run 10 s with the controller at 1 ms (zero-order hold) and the plant integrated by RK4 at
//! 0.1 ms (10 substeps). The controller's model is 80 % of the true one in both; `arm-disturbed`
//! adds the torque `d_i = 2 + 3 |e_i| + 6 |e_i'|` [N m] on each joint `i`.

use nalgebra::Vector2;

use super::computed_torque::{CtOutput, CtRbf, JointReference};
use super::plant::{ArmParams, ArmPlant, ArmState};
use crate::scenario::{Panel, ScenarioDef, ScenarioRun, Trace};

/// Control period [s].
pub const CONTROL_DT_S: f64 = 1e-3;
/// RK4 substeps of the plant per control period (plant at 10 kHz).
pub const PLANT_SUBSTEPS: usize = 10;
/// Scenario length [s].
pub const RUN_S: f64 = 10.0;
/// Start of the tail window of `rms_tail_*` [s].
pub const TAIL_START_S: f64 = 3.0;
/// The controller's model as a fraction of the true one.
pub const MODEL_FACTOR: f64 = 0.8;
/// Trace decimation: one sample every this many control periods (10 ms).
const TRACE_EVERY: usize = 10;

/// The note's reference: `q1d = 1 + 0.2 sin(0.5 pi t)`, `q2d = 1 - 0.2 cos(0.5 pi t)`.
pub fn reference(t_s: f64) -> JointReference {
    let w = 0.5 * std::f64::consts::PI;
    let (s, c) = (w * t_s).sin_cos();
    JointReference {
        q_rad: Vector2::new(1.0 + 0.2 * s, 1.0 - 0.2 * c),
        qdot_rad_s: Vector2::new(0.2 * w * c, 0.2 * w * s),
        qddot_rad_s2: Vector2::new(-0.2 * w * w * s, 0.2 * w * w * c),
    }
}

/// The note's initial state: `q = (0.6, 0.3)`, `q' = (0.5, 0.5)`.
pub fn initial_state() -> ArmState {
    ArmState {
        q_rad: Vector2::new(0.6, 0.3),
        qdot_rad_s: Vector2::new(0.5, 0.5),
    }
}

/// The note's disturbance torque `d_i = 2 + 3 |e_i| + 6 |e_i'|` on each joint [N m], with
/// `e = q - qd` evaluated at the plant's own time and state (so it acts continuously).
pub fn disturbance_nm(t_s: f64, s: &ArmState) -> Vector2<f64> {
    let r = reference(t_s);
    let e = s.q_rad - r.q_rad;
    let edot = s.qdot_rad_s - r.qdot_rad_s;
    Vector2::new(
        2.0 + 3.0 * e[0].abs() + 6.0 * edot[0].abs(),
        2.0 + 3.0 * e[1].abs() + 6.0 * edot[1].abs(),
    )
}

/// Which arm controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmController {
    /// Computed torque with the nominal model (the paper's "example").
    Ct,
    /// Computed torque plus the RBF network.
    CtRbf,
}

impl ArmController {
    pub fn name(self) -> &'static str {
        match self {
            ArmController::Ct => "ct",
            ArmController::CtRbf => "ct_rbf",
        }
    }
}

/// Everything a run produces, at full rate where tests need it.
#[derive(Debug, Clone)]
pub struct ArmRun {
    /// Control-instant times [s].
    pub t_s: Vec<f64>,
    /// Position errors at the control instants [rad].
    pub e_rad: Vec<Vector2<f64>>,
    /// Frobenius norm of the network weights after each step (zero for `ct`).
    pub weight_norm: Vec<f64>,
    /// Decimated trace for plots.
    pub trace: Trace,
}

/// The controllers' model: 80 % of the true arm.
pub fn nominal_model() -> ArmParams {
    ArmParams::default().scaled(MODEL_FACTOR)
}

/// Simulates one controller for `run_s` seconds, with or without the disturbance.
pub fn simulate(controller: ArmController, disturbed: bool, run_s: f64) -> ArmRun {
    simulate_with(controller, CtRbf::paper(nominal_model()), disturbed, run_s)
}

/// As [`simulate`], with the compound controller given (to vary its settings); `ct` uses the
/// same computed-torque part as `rbf`.
pub fn simulate_with(
    controller: ArmController,
    mut rbf: CtRbf,
    disturbed: bool,
    run_s: f64,
) -> ArmRun {
    let truth = ArmParams::default();
    let ct = rbf.ct.clone();
    let mut plant = ArmPlant::new(truth, initial_state(), PLANT_SUBSTEPS);
    let steps = (run_s / CONTROL_DT_S).round() as usize;
    let mut run = ArmRun {
        t_s: Vec::with_capacity(steps + 1),
        e_rad: Vec::with_capacity(steps + 1),
        weight_norm: Vec::with_capacity(steps + 1),
        trace: Trace::default(),
    };
    for k in 0..=steps {
        let t = k as f64 * CONTROL_DT_S;
        let r = reference(t);
        let s = plant.state;
        let out: CtOutput = match controller {
            ArmController::Ct => ct.command(&s, &r),
            ArmController::CtRbf => rbf.step(&s, &r, CONTROL_DT_S),
        };
        let w_norm = match controller {
            ArmController::Ct => 0.0,
            ArmController::CtRbf => rbf.net.weights.norm(),
        };
        run.t_s.push(t);
        run.e_rad.push(out.e_rad);
        run.weight_norm.push(w_norm);
        if k % TRACE_EVERY == 0 {
            run.trace.push(
                t,
                &[
                    ("q1_rad", s.q_rad[0]),
                    ("q2_rad", s.q_rad[1]),
                    ("q1d_rad", r.q_rad[0]),
                    ("q2d_rad", r.q_rad[1]),
                    ("dq1_rad_s", s.qdot_rad_s[0]),
                    ("dq2_rad_s", s.qdot_rad_s[1]),
                    ("dq1d_rad_s", r.qdot_rad_s[0]),
                    ("dq2d_rad_s", r.qdot_rad_s[1]),
                    ("e1_rad", out.e_rad[0]),
                    ("e2_rad", out.e_rad[1]),
                    ("tau1_nm", out.tau_nm[0]),
                    ("tau2_nm", out.tau_nm[1]),
                    ("tau_rbf1_nm", out.tau_rbf_nm[0]),
                    ("tau_rbf2_nm", out.tau_rbf_nm[1]),
                    ("weight_norm", w_norm),
                ],
            );
        }
        if k == steps {
            break;
        }
        if disturbed {
            plant.step(&out.tau_nm, CONTROL_DT_S, disturbance_nm);
        } else {
            plant.step(&out.tau_nm, CONTROL_DT_S, |_, _| Vector2::zeros());
        }
    }
    run
}

/// RMS of joint `j`'s error over samples with `t >= from_s` [rad].
pub fn rms_rad(run: &ArmRun, j: usize, from_s: f64) -> f64 {
    let (sum, n) = run
        .t_s
        .iter()
        .zip(&run.e_rad)
        .filter(|(t, _)| **t >= from_s - 1e-12)
        .fold((0.0, 0usize), |(s, n), (_, e)| (s + e[j] * e[j], n + 1));
    (sum / n as f64).sqrt()
}

/// Max |e_j| over the whole run [rad].
pub fn max_abs_rad(run: &ArmRun, j: usize) -> f64 {
    run.e_rad.iter().map(|e| e[j].abs()).fold(0.0, f64::max)
}

fn to_scenario_run(scenario: &str, controller: ArmController, run: ArmRun) -> ScenarioRun {
    ScenarioRun {
        scenario: scenario.to_string(),
        controller: controller.name().to_string(),
        metrics: vec![
            ("rms_j1", Some(rms_rad(&run, 0, 0.0))),
            ("rms_j2", Some(rms_rad(&run, 1, 0.0))),
            ("rms_tail_j1", Some(rms_rad(&run, 0, TAIL_START_S))),
            ("rms_tail_j2", Some(rms_rad(&run, 1, TAIL_START_S))),
            ("max_j1", Some(max_abs_rad(&run, 0))),
            ("max_j2", Some(max_abs_rad(&run, 1))),
        ],
        trace: run.trace,
    }
}

fn run_both(scenario: &str, disturbed: bool) -> Vec<ScenarioRun> {
    [ArmController::Ct, ArmController::CtRbf]
        .into_iter()
        .map(|c| to_scenario_run(scenario, c, simulate(c, disturbed, RUN_S)))
        .collect()
}

fn run_nominal() -> Vec<ScenarioRun> {
    run_both("arm-nominal", false)
}

fn run_disturbed() -> Vec<ScenarioRun> {
    run_both("arm-disturbed", true)
}

/// Figures 6/7 (angles and velocities with their references) and 8 (control inputs).
fn panels() -> Vec<Panel> {
    vec![
        Panel {
            title: "joint 1 angle tracking",
            y_label: "q1 [rad]",
            channels: &["q1_rad"],
            shared_channels: &["q1d_rad"],
        },
        Panel {
            title: "joint 2 angle tracking",
            y_label: "q2 [rad]",
            channels: &["q2_rad"],
            shared_channels: &["q2d_rad"],
        },
        Panel {
            title: "joint 1 angular velocity tracking",
            y_label: "q1' [rad/s]",
            channels: &["dq1_rad_s"],
            shared_channels: &["dq1d_rad_s"],
        },
        Panel {
            title: "joint 2 angular velocity tracking",
            y_label: "q2' [rad/s]",
            channels: &["dq2_rad_s"],
            shared_channels: &["dq2d_rad_s"],
        },
        Panel {
            title: "joint 1 control input",
            y_label: "tau1 [N m]",
            channels: &["tau1_nm"],
            shared_channels: &[],
        },
        Panel {
            title: "joint 2 control input",
            y_label: "tau2 [N m]",
            channels: &["tau2_nm"],
            shared_channels: &[],
        },
        Panel {
            title: "tracking errors",
            y_label: "e [rad]",
            channels: &["e1_rad", "e2_rad"],
            shared_channels: &[],
        },
    ]
}

/// The arm scenarios, for [`crate::scenarios`].
pub fn scenarios() -> Vec<ScenarioDef> {
    vec![
        ScenarioDef {
            name: "arm-nominal",
            description: "2-joint arm, 10 s at 1 ms, controller model 80 % of the truth, no \
                          disturbance: computed torque vs computed torque + RBF network",
            run: run_nominal,
            panels: panels(),
        },
        ScenarioDef {
            name: "arm-disturbed",
            description: "2-joint arm as arm-nominal plus the disturbance d = 2 + 3|e| + 6|e'| \
                          [N m] on each joint",
            run: run_disturbed,
            panels: panels(),
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::computed_torque::ComputedTorque;

    fn metrics(disturbed: bool) -> (ArmRun, ArmRun) {
        (
            simulate(ArmController::Ct, disturbed, RUN_S),
            simulate(ArmController::CtRbf, disturbed, RUN_S),
        )
    }

    fn assert_rbf_beats_ct(disturbed: bool) {
        let (ct, rbf) = metrics(disturbed);
        for j in 0..2 {
            let tail = rms_rad(&rbf, j, TAIL_START_S) / rms_rad(&ct, j, TAIL_START_S);
            let all = rms_rad(&rbf, j, 0.0) / rms_rad(&ct, j, 0.0);
            assert!(
                tail <= 0.2,
                "disturbed {disturbed} joint {}: tail ratio {tail}",
                j + 1
            );
            assert!(
                all <= 0.6,
                "disturbed {disturbed} joint {}: rms ratio {all}",
                j + 1
            );
        }
    }

    /// Issue 4: on `arm-nominal` ct_rbf rms_tail <= 0.2 x ct and rms <= 0.6 x ct, each joint.
    #[test]
    fn arm_nominal_rbf_beats_computed_torque() {
        assert_rbf_beats_ct(false);
    }

    /// Issue 4: the same on `arm-disturbed`.
    #[test]
    fn arm_disturbed_rbf_beats_computed_torque() {
        assert_rbf_beats_ct(true);
    }

    /// Issue 4: the network weights stay bounded over 60 s of the disturbed scenario: finite,
    /// below a generous absolute bound, and not drifting (the last 30 s never exceed the first
    /// 30 s' maximum by more than 5 %).
    #[test]
    fn weights_stay_bounded_over_60_s() {
        let run = simulate(ArmController::CtRbf, true, 60.0);
        let half = run.weight_norm.len() / 2;
        let first = run.weight_norm[..half].iter().copied().fold(0.0, f64::max);
        let last = run.weight_norm[half..].iter().copied().fold(0.0, f64::max);
        assert!(run.weight_norm.iter().all(|w| w.is_finite()));
        assert!(first > 0.1, "the network did learn: |W| {first}");
        assert!(last < 100.0, "|W| {last}");
        assert!(last <= 1.05 * first, "|W| drifts: {first} then {last}");
        // and the tracking stays good to the end
        let tail = rms_rad(&run, 0, 50.0).max(rms_rad(&run, 1, 50.0));
        assert!(tail < 0.05, "tail rms over 50-60 s {tail}");
    }

    /// Runs `ct` with the exact model and no disturbance for `run_s`, either sampled every
    /// `dt_s` with a zero-order hold or evaluated continuously inside the integrator; returns
    /// the worst deviation of `e` from `expected(t)`.
    fn exact_model_deviation(
        s0: ArmState,
        sampled: bool,
        dt_s: f64,
        run_s: f64,
        expected: impl Fn(f64) -> Vector2<f64>,
    ) -> f64 {
        let truth = ArmParams::default();
        let ct = ComputedTorque::paper(truth);
        let mut plant = ArmPlant::new(truth, s0, PLANT_SUBSTEPS);
        let mut worst: f64 = 0.0;
        for k in 0..(run_s / dt_s).round() as usize {
            let t = k as f64 * dt_s;
            plant.t_s = t;
            let out = ct.command(&plant.state, &reference(t));
            worst = worst.max((out.e_rad - expected(t)).amax());
            if sampled {
                plant.step(&out.tau_nm, dt_s, |_, _| Vector2::zeros());
            } else {
                plant.step_with(
                    dt_s,
                    |t, s| ct.command(s, &reference(t)).tau_nm,
                    |_, _| Vector2::zeros(),
                );
            }
        }
        worst
    }

    fn on_reference() -> ArmState {
        let r0 = reference(0.0);
        ArmState {
            q_rad: r0.q_rad,
            qdot_rad_s: r0.qdot_rad_s,
        }
    }

    /// Issue 4: with the exact model and no disturbance, computed torque started on the
    /// reference tracks it to numerical precision (the control law evaluated continuously).
    #[test]
    fn exact_model_tracks_to_numerical_precision() {
        let worst = exact_model_deviation(on_reference(), false, CONTROL_DT_S, 10.0, |_| {
            Vector2::zeros()
        });
        assert!(worst < 1e-10, "max |e| {worst}");
    }

    /// Sampled at 1 ms with a zero-order hold, the same loop stays within 1e-3 rad, and the
    /// error is the hold's: first order in the period (halving dt about halves it).
    #[test]
    fn exact_model_sampled_error_is_first_order_in_the_period() {
        let zero = |_: f64| Vector2::zeros();
        let e1 = exact_model_deviation(on_reference(), true, 1e-3, 4.0, zero);
        let e2 = exact_model_deviation(on_reference(), true, 5e-4, 4.0, zero);
        assert!(e1 < 1e-3, "max |e| at 1 ms {e1}");
        let ratio = e1 / e2;
        assert!((1.7..2.3).contains(&ratio), "halving dt: {e1} -> {e2}");
    }

    /// With the exact model, the error from the note's initial state obeys
    /// `e'' + kv e' + kp e = 0`: `e(t) = (e0 + (e0' + 3 e0) t) exp(-3 t)` for kp 9, kv 6.
    #[test]
    fn exact_model_error_follows_the_linear_error_system() {
        let r0 = reference(0.0);
        let e0 = initial_state().q_rad - r0.q_rad;
        let ed0 = initial_state().qdot_rad_s - r0.qdot_rad_s;
        let worst = exact_model_deviation(initial_state(), false, CONTROL_DT_S, 5.0, |t| {
            (e0 + (ed0 + e0 * 3.0) * t) * (-3.0 * t).exp()
        });
        assert!(worst < 1e-9, "deviation from the analytic error {worst}");
    }

    /// The weight law's P B comes from the solved P (the closed form of note section 5 for
    /// kp 9, kv 6, Q = 50 I gives p12 = 25/9, p22 = 125/27).
    #[test]
    fn weight_law_uses_solved_lyapunov_matrix() {
        let c = CtRbf::paper(ArmParams::default().scaled(0.8));
        assert!((c.pb[(0, 0)] - 25.0 / 9.0).abs() < 1e-9);
        assert!((c.pb[(2, 0)] - 125.0 / 27.0).abs() < 1e-9);
        assert!(c.pb[(0, 1)].abs() < 1e-12 && c.pb[(1, 0)].abs() < 1e-12);
    }

    #[test]
    fn scenarios_are_registered_with_plot_channels() {
        let names: Vec<_> = crate::scenarios().iter().map(|d| d.name).collect();
        assert!(names.contains(&"arm-nominal") && names.contains(&"arm-disturbed"));
        let run = simulate(ArmController::CtRbf, true, 0.1);
        for def in scenarios() {
            for panel in &def.panels {
                for ch in panel.channels.iter().chain(panel.shared_channels) {
                    assert!(run.trace.channel(ch).is_some(), "{ch}");
                }
            }
        }
    }

    #[test]
    fn disturbance_is_the_notes_law() {
        let r = reference(1.3);
        let s = ArmState {
            q_rad: r.q_rad + Vector2::new(0.1, -0.2),
            qdot_rad_s: r.qdot_rad_s + Vector2::new(-0.5, 0.25),
        };
        let d = disturbance_nm(1.3, &s);
        assert!((d[0] - (2.0 + 0.3 + 3.0)).abs() < 1e-12);
        assert!((d[1] - (2.0 + 0.6 + 1.5)).abs() < 1e-12);
    }
}
