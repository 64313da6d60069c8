//! The I&I (immersion and invariance) adaptive friction-compensating position loop of the
//! paper's section 2.3, in the corrected form of design note section 3.
//!
//! * LuGre observer with nominal `sigma0n, g_n`: `zhat' = v - sigma0n*|v|*zhat/g_n(v)`, advanced by
//!   the exact exponential update; regressor `phi(v, zhat) = -(zhat, zhat', v)` so that the
//!   friction is `F = -phi^T theta`, `theta = (sigma0, sigma1, sigma2)`.
//! * Control (eq. 45, corrected): `u = K0^-1*(theta_d'' - lambda*e' - c*s + m0*x2 - n0*phi^T*theta_est)`.
//! * Estimate (eq. 38-40): `theta_est = theta_hat + beta(v, zhat)` with the integral form of
//!   `beta` (eq. 50-52 corrected), whose gradient in `v` is exactly `gamma*Gamma*phi`:
//!   `beta = -gamma*Gamma*(zhat*v, v^2/2 - sigma0n*zhat*H(v), v^2/2)`, `H(v) = int_0^v |xi|/g_n dxi`.
//! * Update (eq. 47): `theta_hat' = -(d beta/d zhat)*zhat' - gamma*Gamma*phi*(K0*u - m0*v + n0*phi^T*theta_est)`,
//!   with `u` the command the drive actually applied (after saturation and bus delay).
//!
//! ## Discrete time
//! Each period the update is taken over the interval that just ended, when both end velocities
//! `v0, v1` are known. The `zhat` part of `beta` is differenced at fixed `v`, the `v` part at
//! fixed `zhat`, so `beta(v1, zhat) - beta(v0, zhat) = gamma*Gamma*phibar*(v1 - v0)` exactly, with
//! `phibar` the mean regressor over the velocity step. No acceleration is measured. The
//! increment of `theta_est` is then normalised by `1 + dt*gamma*n0*phibar^T*Gamma*phibar`, which
//! keeps the discrete error recursion `z1+ = (I - a*Gamma*phibar*phibar^T)*z1` contractive in the
//! `Gamma^-1` norm for any gain (the continuous law is its limit as `dt -> 0`).
//! `theta_est` is projected onto a box (componentwise, which is the `Gamma^-1`-norm projection
//! for diagonal `Gamma`) and `theta_hat` is reset to `theta_est - beta` so that the two stay
//! consistent (no estimator windup against the box).

use crate::axis::controller::{tracking_terms, AxisModel, FrictionEstimate};
use crate::axis::{AxisController, AxisMeasurement, AxisReference, ControlOutput};
use crate::lugre::LuGreParams;

/// Parameters of the I&I loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IiConfig {
    pub model: AxisModel,
    /// Target-system rate `lambda` (1/s) (eq. 41).
    pub lambda: f64,
    /// Manifold attraction rate `c` (1/s) (eq. 45).
    pub c: f64,
    /// Adaptation gain `gamma`.
    pub gamma: f64,
    /// `Gamma = diag(k1, 1, 1)`: the paper's `k1`, large because `zhat` is of order 1e-3 rad.
    pub k1: f64,
    /// Nominal friction: `sigma0n` and `g_n` drive the observer; `(sigma0, sigma1, sigma2)` are the
    /// initial estimates.
    pub nominal: LuGreParams,
    /// Upper corner of the projection box for `(sigma0, sigma1, sigma2)`; the lower corner is 0.
    pub theta_max: [f64; 3],
    /// Optional integral action (1/s): adds `-K0^-1*c*lambda*ki*integral(e)` to the feedback
    /// (conditional anti-windup), the integral term of the paper's PID reading (eq. 57-58).
    /// It removes the offset left in a dwell when the axis sticks with `zhat != z`.
    pub integral_rate_per_s: f64,
}

impl IiConfig {
    /// Defaults at loop bandwidth `wn` (`lambda = c = wn`, design note section 4): adaptation
    /// rate `gamma*n0 = 50/s` (`gamma` 0.5 on the packaging axis), `k1` 3e5, box at 4x the nominal
    /// parameters, integral rate 10/s. These gains were tuned on the benchmark scenarios: `gamma`
    /// trades accuracy against chatter, because the `beta` term passes velocity quantization
    /// noise straight into the estimate.
    pub fn new(model: AxisModel, nominal: LuGreParams, wn: f64) -> IiConfig {
        IiConfig {
            model,
            lambda: wn,
            c: wn,
            gamma: 50.0 / model.n0,
            k1: 3.0e5,
            nominal,
            theta_max: [
                4.0 * nominal.sigma0,
                4.0 * nominal.sigma1,
                4.0 * nominal.sigma2,
            ],
            integral_rate_per_s: 10.0,
        }
    }
}

/// The I&I adaptive controller state.
#[derive(Debug, Clone)]
pub struct IiController {
    cfg: IiConfig,
    zhat_rad: f64,
    theta_hat: [f64; 3],
    theta_est: [f64; 3],
    v_prev: Option<f64>,
    error_integral: f64,
}

impl IiController {
    pub fn new(cfg: IiConfig) -> IiController {
        let n = cfg.nominal;
        let theta = [n.sigma0, n.sigma1, n.sigma2];
        IiController {
            cfg,
            zhat_rad: 0.0,
            theta_hat: theta,
            theta_est: theta,
            v_prev: None,
            error_integral: 0.0,
        }
    }

    pub fn config(&self) -> &IiConfig {
        &self.cfg
    }

    /// `theta_est = theta_hat + beta`.
    pub fn theta_est(&self) -> [f64; 3] {
        self.theta_est
    }

    /// The integral state `theta_hat`.
    pub fn theta_hat(&self) -> [f64; 3] {
        self.theta_hat
    }

    /// Observer state `zhat` (rad).
    pub fn zhat_rad(&self) -> f64 {
        self.zhat_rad
    }

    fn gain(&self) -> [f64; 3] {
        let g = self.cfg.gamma;
        [g * self.cfg.k1, g, g]
    }

    /// `beta(v, zhat) = -gamma*Gamma*(zhat*v, v^2/2 - sigma0n*zhat*H(v), v^2/2)`.
    pub fn beta(&self, v_radps: f64, zhat_rad: f64) -> [f64; 3] {
        let gg = self.gain();
        let n = &self.cfg.nominal;
        let half_v2 = 0.5 * v_radps * v_radps;
        [
            -gg[0] * zhat_rad * v_radps,
            -gg[1] * (half_v2 - n.sigma0 * zhat_rad * n.h_integral(v_radps)),
            -gg[2] * half_v2,
        ]
    }

    /// The regressor `phi = -(zhat, zhat', v)` averaged over a velocity step `[v0, v1]` at fixed
    /// `zhat` (equal to `phi(v0, zhat)` when `v0 = v1`).
    pub fn mean_regressor(&self, v0_radps: f64, v1_radps: f64, zhat_rad: f64) -> [f64; 3] {
        let n = &self.cfg.nominal;
        let vm = 0.5 * (v0_radps + v1_radps);
        let zdot = vm - n.sigma0 * zhat_rad * n.mean_abs_over_g(v0_radps, v1_radps);
        [-zhat_rad, -zdot, -vm]
    }

    fn project(&self, theta: [f64; 3]) -> [f64; 3] {
        let mx = self.cfg.theta_max;
        [
            theta[0].clamp(0.0, mx[0]),
            theta[1].clamp(0.0, mx[1]),
            theta[2].clamp(0.0, mx[2]),
        ]
    }

    /// The estimator part of one period: observer and parameter update over the interval that
    /// ended with the sample `v1_radps`, during which `u_applied` acted.
    fn update_estimate(&mut self, v1_radps: f64, u_applied: f64, dt_s: f64) {
        let cfg = self.cfg;
        let m = cfg.model;
        let Some(v0) = self.v_prev else {
            self.v_prev = Some(v1_radps);
            return;
        };
        let v1 = v1_radps;
        let zh0 = self.zhat_rad;
        let zh1 = cfg.nominal.bristle_step(zh0, 0.5 * (v0 + v1), dt_s);
        self.zhat_rad = zh1;
        let gg = self.gain();
        let phibar = self.mean_regressor(v0, v1, zh1);
        let phi_theta: f64 = (0..3).map(|i| phibar[i] * self.theta_est[i]).sum();
        let predicted_dv = dt_s * (m.k0 * u_applied - m.m0 * 0.5 * (v0 + v1) + m.n0 * phi_theta);
        // theta_hat over the period (eq. 47): the zhat-part of beta differenced at fixed v0, and
        // the model prediction along the mean regressor.
        let b00 = self.beta(v0, zh0);
        let b01 = self.beta(v0, zh1);
        let b11 = self.beta(v1, zh1);
        let raw: [f64; 3] = std::array::from_fn(|i| {
            let theta_hat =
                self.theta_hat[i] - (b01[i] - b00[i]) - gg[i] * phibar[i] * predicted_dv;
            theta_hat + b11[i]
        });
        let q: f64 = (0..3).map(|i| gg[i] * phibar[i] * phibar[i]).sum();
        let rho = 1.0 / (1.0 + dt_s * m.n0 * q);
        let next: [f64; 3] =
            std::array::from_fn(|i| self.theta_est[i] + rho * (raw[i] - self.theta_est[i]));
        self.theta_est = self.project(next);
        self.theta_hat = std::array::from_fn(|i| self.theta_est[i] - b11[i]);
        self.v_prev = Some(v1);
    }

    /// The current friction estimate `F_est = -phi(v, zhat)^T theta_est` at velocity `v`.
    pub fn friction_estimate(&self, v_radps: f64) -> FrictionEstimate {
        let phi = self.mean_regressor(v_radps, v_radps, self.zhat_rad);
        let t = self.theta_est;
        FrictionEstimate {
            sigma0: t[0],
            sigma1: t[1],
            sigma2: t[2],
            bristle_rad: self.zhat_rad,
            friction_nm: -(phi[0] * t[0] + phi[1] * t[1] + phi[2] * t[2]),
        }
    }
}

impl AxisController for IiController {
    fn step(&mut self, meas: &AxisMeasurement, r: &AxisReference, dt_s: f64) -> ControlOutput {
        let m = self.cfg.model;
        self.update_estimate(meas.velocity_radps, meas.command_applied, dt_s);
        let est = self.friction_estimate(meas.velocity_radps);
        let (mut feedback, feedforward) = tracking_terms(&m, self.cfg.lambda, self.cfg.c, meas, r);
        let friction_comp = m.n0 * est.friction_nm / m.k0;
        if self.cfg.integral_rate_per_s > 0.0 {
            let e = meas.position_rad - r.position_rad;
            let ki = self.cfg.c * self.cfg.lambda * self.cfg.integral_rate_per_s / m.k0;
            let candidate = self.error_integral + e * dt_s;
            let trial = feedback - ki * candidate + feedforward + friction_comp;
            if trial.abs() <= m.command_limit {
                self.error_integral = candidate;
            }
            feedback -= ki * self.error_integral;
        }
        let unsaturated = feedback + feedforward + friction_comp;
        ControlOutput {
            command: unsaturated.clamp(-m.command_limit, m.command_limit),
            unsaturated,
            feedback,
            feedforward,
            friction_comp,
            estimate: Some(est),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::axis::AxisParams;

    fn weighted_error(ctrl: &IiController, theta: [f64; 3]) -> f64 {
        let gg = ctrl.gain();
        let t = ctrl.theta_est();
        (0..3).map(|i| (t[i] - theta[i]).powi(2) / gg[i]).sum()
    }

    /// A plant whose velocity step is exactly what the regressor explains with the true theta
    /// (friction `-phibar^T theta` over the step, the bristle state equal to the observer's),
    /// solved by fixed-point iteration, closed around the I&I controller tracking a reversal.
    /// Returns the history of `z1^T Gamma^-1 z1` (gamma folded in, a constant factor).
    fn exact_regressor_run(
        theta: [f64; 3],
        cfg: IiConfig,
        steps: usize,
    ) -> (Vec<f64>, IiController) {
        let m = cfg.model;
        let mut ctrl = IiController::new(cfg);
        let nominal = cfg.nominal;
        let dt = 1e-3;
        let (mut x, mut v, mut z) = (0.0f64, 0.0f64, 0.0f64);
        let mut u_applied = 0.0;
        let mut history = Vec::new();
        for k in 0..steps {
            let t = k as f64 * dt;
            let meas = AxisMeasurement {
                position_rad: x,
                velocity_radps: v,
                command_applied: u_applied,
                true_friction_nm: None,
            };
            let out = ctrl.step(&meas, &crate::trajectory::reversal(t), dt);
            history.push(weighted_error(&ctrl, theta));
            u_applied = out.command;
            let (v0, z0) = (v, z);
            let mut v1 = v0;
            let mut z1 = z0;
            for _ in 0..60 {
                z1 = nominal.bristle_step(z0, 0.5 * (v0 + v1), dt);
                let phi = ctrl.mean_regressor(v0, v1, z1);
                let pt: f64 = (0..3).map(|i| phi[i] * theta[i]).sum();
                v1 = v0 + dt * (m.k0 * u_applied - m.m0 * 0.5 * (v0 + v1) + m.n0 * pt);
            }
            x += dt * 0.5 * (v0 + v1);
            v = v1;
            z = z1;
        }
        (history, ctrl)
    }

    fn config() -> IiConfig {
        let p = AxisParams::packaging_axis();
        IiConfig::new(AxisModel::from(&p), p.friction, 30.0)
    }

    #[test]
    fn exact_regressor_lyapunov_function_never_increases() {
        let theta = [400.0, 2.0, 0.05];
        for gamma in [1.0, 30.0, 1000.0] {
            let mut cfg = config();
            cfg.gamma = gamma;
            let (h, _) = exact_regressor_run(theta, cfg, 5000);
            for w in h.windows(2) {
                assert!(
                    w[1] <= w[0] * (1.0 + 1e-12) + 1e-18,
                    "gamma {gamma}: {} -> {}",
                    w[0],
                    w[1]
                );
            }
            // and with a high gain it converges within 5 s (slow excitation of sigma1 limits it)
            eprintln!("gamma {gamma}: {} -> {}", h[0], h[h.len() - 1]);
            assert!(
                gamma < 10.0 || h[h.len() - 1] < 0.6 * h[0],
                "gamma {gamma}: {} -> {}",
                h[0],
                h[h.len() - 1]
            );
        }
    }

    #[test]
    fn projection_keeps_estimates_in_box_and_theta_hat_consistent() {
        let theta = [400.0, 2.0, 0.05];
        let mut cfg = config();
        cfg.gamma = 10.0;
        cfg.theta_max = [350.0, 1.8, 0.03]; // the truth lies outside: the box must bind
        let m = cfg.model;
        let mut ctrl = IiController::new(cfg);
        let mut plant = crate::axis::AxisPlant::new(AxisParams {
            friction: LuGreParams {
                sigma0: theta[0],
                sigma1: theta[1],
                sigma2: theta[2],
                ..LuGreParams::PACKAGING_AXIS
            },
            ..AxisParams::packaging_axis()
        });
        let mut bound = [false; 3];
        for k in 0..4000 {
            let meas = AxisMeasurement {
                position_rad: plant.position_measured_rad(),
                velocity_radps: plant.velocity_estimate_radps(),
                command_applied: plant.command_applied(),
                true_friction_nm: None,
            };
            let out = ctrl.step(&meas, &crate::trajectory::reversal(k as f64 * 1e-3), 1e-3);
            let t = ctrl.theta_est();
            let b = ctrl.beta(meas.velocity_radps, ctrl.zhat_rad());
            for i in 0..3 {
                assert!(t[i] >= 0.0 && t[i] <= cfg.theta_max[i], "{t:?}");
                bound[i] |= t[i] == cfg.theta_max[i] || t[i] == 0.0;
                let th = ctrl.theta_hat()[i];
                assert!((th + b[i] - t[i]).abs() <= 1e-9 * (1.0 + t[i].abs() + b[i].abs()));
            }
            assert!(out.command.abs() <= m.command_limit);
            plant.step(out.command, 1e-3);
        }
        assert!(bound[0], "the sigma0 bound never became active");
    }

    #[test]
    fn beta_gradient_is_gamma_gamma_phi() {
        let ctrl = IiController::new(config());
        let gg = ctrl.gain();
        for &(v, zh) in &[(0.1, 1e-3), (-0.013, -4e-4), (0.002, 1.4e-3)] {
            let h = 1e-7;
            let (bp, bm) = (ctrl.beta(v + h, zh), ctrl.beta(v - h, zh));
            let phi = ctrl.mean_regressor(v, v, zh);
            for i in 0..3 {
                let d = (bp[i] - bm[i]) / (2.0 * h);
                assert!((d - gg[i] * phi[i]).abs() <= 1e-5 * (gg[i] * phi[i]).abs().max(1e-3));
            }
        }
    }

    #[test]
    fn parts_add_up_and_friction_estimate_matches_theta() {
        let mut ctrl = IiController::new(config());
        let r = AxisReference::default();
        for k in 0..10 {
            let meas = AxisMeasurement {
                position_rad: 1e-4 * k as f64,
                velocity_radps: 0.05 * k as f64,
                ..Default::default()
            };
            let out = ctrl.step(&meas, &r, 1e-3);
            assert!(
                (out.unsaturated - (out.feedback + out.feedforward + out.friction_comp)).abs()
                    < 1e-12
            );
            let est = out.estimate.unwrap();
            let zdot = meas.velocity_radps
                - est.sigma0 * 0.0
                - ctrl.config().nominal.sigma0 * meas.velocity_radps.abs() * est.bristle_rad
                    / ctrl.config().nominal.g(meas.velocity_radps);
            let f =
                est.sigma0 * est.bristle_rad + est.sigma1 * zdot + est.sigma2 * meas.velocity_radps;
            assert!((f - est.friction_nm).abs() < 1e-12);
        }
    }
}
