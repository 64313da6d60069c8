//! Fuzzy-neural self-tuning PID (note section 6; paper section 3, Figure 4).
//!
//! Two layers, as in the paper's Figure 4 (fuzzy inference of `dK` from `e` and `ec`, then a
//! learning part; the note allows "a small network on top"):
//! 1. Fuzzy layer: `K_f(e, ec) = K0 + dK(e, ec)`, `dK` inferred with the published rule tables
//!    ([`super::fuzzy`]), `e` and `ec` normalised to `[-3, 3]`.
//! 2. Adaptive output layer: `K = rho (.) K_f`, one learned weight `rho` per gain, trained
//!    online by gradient descent on `J = s^2 / 2` with `s = e + T_h ec`, the error predicted
//!    `T_h` ahead.
//!
//! How it reacts to the approach, not only to the error: the gradient is taken through a
//! model of how the temperature responds to each gain (below), so a fast approach whose
//! command was cut too late shows up as a sensitivity of the coming overshoot to the gains,
//! and `rho_d`'s regressor is `ec` itself. The learning starts as soon as the command leaves
//! saturation on the first approach, which is what cuts the mismatch overshoot from 25.7 %
//! (tables alone) to 18.2 %. The horizon `T_h` decides what counts as a bad approach: with it,
//! an approach that is on course to settle predicts no error and teaches nothing, so the
//! learning leaves the loop alone on the plant it was tuned for (see the process module doc).
//!
//! Signals: `e = setpoint - measurement` [K], `ec = de/dt = -dT/dt` [K/s] (derivative on the
//! measurement, so a setpoint step does not kick it).
//!
//! PID form: `u = Kp e + I + Kd ec`, `I' = Ki e + (u_sat - u)/T_t` (the integral state is in %
//! so a change of `Ki` never makes the output jump; back-calculation anti-windup as the
//! baseline).
//!
//! Gradient: `dJ/drho_x = s ds/drho_x` with `ds/drho_x = -(psi_x + T_h psi_x')`, where `psi_x`,
//! the sensitivity of the temperature to `rho_x`, is the response of the nominal plant model
//! (the one the loop was tuned for: gain, time constant and dead time) to the regressor
//! `phi_x = du/drho_x` (`K_f,p e`, the integral of `K_f,i e` over the last integral time,
//! `K_f,d ec`). While the command is saturated `phi_x = 0`: the gains have no effect on the
//! plant then. This is the MIT rule
//! with a filtered regressor; the model only has to get the sign of the gradient right, which
//! it does for phase errors below 90 degrees at the loop's crossover.
//!
//! Bounded learning: `rho` is clamped to `[rho_min, rho_max]` (`[0.2, 1.25]` in the scenarios),
//! and each step is normalised by `1 + g^2`, `g = (psi + T_h psi') / e_full` (normalised
//! gradient), so that large sensitivities cannot make it jump.

use std::collections::VecDeque;

use super::fuzzy::{
    defuzzify, firing_strengths, table_centres, DKD_RULES, DKI_RULES, DKP_RULES, SETS,
};
use super::heater::HeaterParams;

type Rules = [[f64; SETS]; SETS];

/// Tuning of the self-tuning PID.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuzzyNnPidConfig {
    /// Base gains `K0`: [% per K], [% per K s], [% s per K].
    pub kp0_pct_per_k: f64,
    pub ki0_pct_per_k_s: f64,
    pub kd0_pct_s_per_k: f64,
    /// Half-width of each gain's fuzzy output universe: `dK = (z / 3) dk_max`, `z` in `[-3, 3]`.
    pub dkp_max_pct_per_k: f64,
    pub dki_max_pct_per_k_s: f64,
    pub dkd_max_pct_s_per_k: f64,
    /// Error that maps to the edge of the universe (3) [K].
    pub e_full_k: f64,
    /// Error rate that maps to the edge of the universe [K/s].
    pub ec_full_k_s: f64,
    /// Learning rates of `rho_p`, `rho_i`, `rho_d` [1/s].
    pub eta: [f64; 3],
    /// Bounds of the learned multipliers.
    pub rho_min: f64,
    pub rho_max: f64,
    /// Prediction horizon `T_h` of the learning signal `s = e + T_h ec` [s].
    pub horizon_s: f64,
    /// The nominal plant used as sensitivity model.
    pub model: HeaterParams,
    /// Back-calculation tracking time [s].
    pub tracking_time_s: f64,
    pub power_min_pct: f64,
    pub power_max_pct: f64,
}

/// The parts of one command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuzzyNnPidOutput {
    /// Command after the power limits [%].
    pub power_pct: f64,
    pub p_pct: f64,
    pub i_pct: f64,
    pub d_pct: f64,
    /// Gains in use this step: [% per K], [% per K s], [% s per K].
    pub kp_pct_per_k: f64,
    pub ki_pct_per_k_s: f64,
    pub kd_pct_s_per_k: f64,
    pub e_k: f64,
    pub ec_k_s: f64,
    /// Learning signal `s = e + T_h ec` [K].
    pub s_k: f64,
    /// Learned multipliers after this step.
    pub rho: [f64; 3],
}

/// The sensitivity model of one gain: dead-time line and first-order lag of the nominal plant.
#[derive(Debug, Clone, PartialEq)]
struct Sensitivity {
    delay: VecDeque<f64>,
    psi_k: f64,
}

impl Sensitivity {
    fn new(model: &HeaterParams, dt_s: f64) -> Self {
        let n = (model.dead_time_s / dt_s).round() as usize;
        Self {
            delay: std::iter::repeat_n(0.0, n).collect(),
            psi_k: 0.0,
        }
    }

    /// Feeds `phi` [%]; returns `(psi, psi')` [K], [K/s].
    fn step(&mut self, phi_pct: f64, model: &HeaterParams, dt_s: f64) -> (f64, f64) {
        self.delay.push_back(phi_pct);
        let delayed = self.delay.pop_front().unwrap_or(phi_pct);
        let target = model.gain_k_per_pct * delayed;
        let rate = (target - self.psi_k) / model.tau_s;
        self.psi_k = target + (self.psi_k - target) * (-dt_s / model.tau_s).exp();
        (self.psi_k, rate)
    }
}

/// The controller, called every `dt` (the same `dt` on every call).
#[derive(Debug, Clone, PartialEq)]
pub struct FuzzyNnPid {
    pub config: FuzzyNnPidConfig,
    /// Rule consequents of dKp, dKi, dKd on the normalised universe (the published tables).
    pub rules: [Rules; 3],
    /// Learned multipliers of the three gains, `K = rho K_f`.
    pub rho: [f64; 3],
    /// Integral state [%].
    pub i_pct: f64,
    /// Leaky integral of `K_f,i e` over the base integral time `Kp0/Ki0`, the regressor of
    /// `rho_i` [%].
    recent_integral_pct: f64,
    prev_measured_c: Option<f64>,
    sensitivities: Option<[Sensitivity; 3]>,
}

impl FuzzyNnPid {
    pub fn new(config: FuzzyNnPidConfig, initial_integral_pct: f64) -> Self {
        Self {
            config,
            rules: [
                table_centres(&DKP_RULES),
                table_centres(&DKI_RULES),
                table_centres(&DKD_RULES),
            ],
            rho: [1.0; 3],
            i_pct: initial_integral_pct,
            recent_integral_pct: 0.0,
            prev_measured_c: None,
            sensitivities: None,
        }
    }

    /// The fuzzy layer's gains `K_f = K0 + dK(e, ec)` (before the learned multipliers).
    pub fn fuzzy_gains(&self, e_k: f64, ec_k_s: f64) -> [f64; 3] {
        let c = &self.config;
        let w = firing_strengths(3.0 * e_k / c.e_full_k, 3.0 * ec_k_s / c.ec_full_k_s);
        let k0 = [c.kp0_pct_per_k, c.ki0_pct_per_k_s, c.kd0_pct_s_per_k];
        let dk = [
            c.dkp_max_pct_per_k,
            c.dki_max_pct_per_k_s,
            c.dkd_max_pct_s_per_k,
        ];
        [0, 1, 2].map(|g| (k0[g] + defuzzify(&w, &self.rules[g]) / 3.0 * dk[g]).max(0.0))
    }

    pub fn step(&mut self, setpoint_c: f64, measured_c: f64, dt_s: f64) -> FuzzyNnPidOutput {
        let c = self.config;
        let e = setpoint_c - measured_c;
        let ec = match self.prev_measured_c {
            Some(prev) => -(measured_c - prev) / dt_s,
            None => 0.0,
        };
        self.prev_measured_c = Some(measured_c);
        let kf = self.fuzzy_gains(e, ec);
        let [kp_pct_per_k, ki_pct_per_k_s, kd_pct_s_per_k] = [0, 1, 2].map(|g| self.rho[g] * kf[g]);
        let p = kp_pct_per_k * e;
        let d = kd_pct_s_per_k * ec;
        let raw = p + self.i_pct + d;
        let sat = raw.clamp(c.power_min_pct, c.power_max_pct);
        let s = e + c.horizon_s * ec;
        let i_before = self.i_pct;
        self.i_pct += dt_s * (ki_pct_per_k_s * e + (sat - raw) / c.tracking_time_s);
        // What a change of rho_i changes: the integral of K_f,i e over about one integral time
        // (a change of rho_i now does not rescale the integral action built up long ago).
        let tau_i0_s = c.kp0_pct_per_k / c.ki0_pct_per_k_s.max(1e-12);
        self.recent_integral_pct += dt_s * (kf[1] * e - self.recent_integral_pct / tau_i0_s);

        // Learning: normalised gradient descent on s^2 / 2 through the sensitivity model.
        let saturated = sat != raw;
        let phi = if saturated {
            [0.0; 3]
        } else {
            [kf[0] * e, self.recent_integral_pct, kf[2] * ec]
        };
        let sens = self
            .sensitivities
            .get_or_insert_with(|| [0, 1, 2].map(|_| Sensitivity::new(&c.model, dt_s)));
        for g in 0..3 {
            let (psi, psi_rate) = sens[g].step(phi[g], &c.model, dt_s);
            let grad_s = (psi + c.horizon_s * psi_rate) / c.e_full_k;
            let step = c.eta[g] * dt_s * (s / c.e_full_k) * grad_s / (1.0 + grad_s * grad_s);
            self.rho[g] = (self.rho[g] + step).clamp(c.rho_min, c.rho_max);
        }

        FuzzyNnPidOutput {
            power_pct: sat,
            p_pct: p,
            i_pct: i_before,
            d_pct: d,
            kp_pct_per_k,
            ki_pct_per_k_s,
            kd_pct_s_per_k,
            e_k: e,
            ec_k_s: ec,
            s_k: s,
            rho: self.rho,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::process::scenarios::fuzzy_config;

    fn controller() -> FuzzyNnPid {
        FuzzyNnPid::new(fuzzy_config(&HeaterParams::nominal()), 0.0)
    }

    /// At e = 0, ec = 0 every table says ZO, so the gains are K0.
    #[test]
    fn gains_at_rest_are_k0() {
        let c = controller();
        let k = c.fuzzy_gains(0.0, 0.0);
        assert_eq!(
            k,
            [
                c.config.kp0_pct_per_k,
                c.config.ki0_pct_per_k_s,
                c.config.kd0_pct_s_per_k
            ]
        );
    }

    /// A large error with the temperature rising fast is rule (e PB, ec NB): dKp ZO, dKi ZO,
    /// dKd PB; the same error with the temperature falling is (PB, PB): dKp NB, dKi PB, dKd PB.
    #[test]
    fn gains_follow_the_tables_at_the_corners() {
        let c = controller();
        let cfg = c.config;
        let rising = c.fuzzy_gains(100.0, -100.0);
        assert!((rising[0] - cfg.kp0_pct_per_k).abs() < 1e-12);
        assert!((rising[1] - cfg.ki0_pct_per_k_s).abs() < 1e-12);
        assert!((rising[2] - (cfg.kd0_pct_s_per_k + cfg.dkd_max_pct_s_per_k)).abs() < 1e-12);
        let falling = c.fuzzy_gains(100.0, 100.0);
        assert!((falling[0] - (cfg.kp0_pct_per_k - cfg.dkp_max_pct_per_k)).abs() < 1e-12);
        assert!((falling[1] - (cfg.ki0_pct_per_k_s + cfg.dki_max_pct_per_k_s)).abs() < 1e-12);
    }

    /// The command is the sum of its parts, within the power limits.
    #[test]
    fn output_is_the_sum_of_its_parts() {
        let mut c = controller();
        c.i_pct = 40.0;
        c.step(160.0, 158.0, 0.1);
        let o = c.step(160.0, 158.3, 0.1);
        assert!((o.power_pct - (o.p_pct + o.i_pct + o.d_pct)).abs() < 1e-9);
        assert!((o.s_k - (o.e_k + c.config.horizon_s * o.ec_k_s)).abs() < 1e-12);
    }

    /// While the command is saturated the multipliers do not move (the gains had no effect).
    #[test]
    fn learning_is_frozen_in_saturation() {
        let mut c = controller();
        for _ in 0..200 {
            let o = c.step(160.0, 25.0, 0.1);
            assert_eq!(o.power_pct, 100.0);
        }
        assert_eq!(c.rho, [1.0; 3]);
    }

    /// Bounded: whatever the inputs, the multipliers stay in [rho_min, rho_max].
    #[test]
    fn multipliers_stay_within_bounds_under_wild_inputs() {
        let mut c = controller();
        c.config.eta = [50.0; 3];
        let mut x: u64 = 12345;
        for _ in 0..20_000 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let meas = 100.0 + (x >> 40) as f64 / (1u64 << 24) as f64 * 120.0;
            let o = c.step(160.0, meas, 0.1);
            assert!(o.power_pct.is_finite());
            for r in c.rho {
                assert!((c.config.rho_min..=c.config.rho_max).contains(&r));
            }
        }
    }
}
