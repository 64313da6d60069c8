//! The baseline process controller: a fixed PI(D) tuned by SIMC (Skogestad 2003) with
//! back-calculation anti-windup (note section 6, "a fixed PID tuned by a standard rule").
//!
//! SIMC for a FOPDT plant `K e^{-theta s} / (tau s + 1)` with closed-loop time constant `tau_c`:
//! `Kc = tau / (K (tau_c + theta))`, `tau_I = min(tau, 4 (tau_c + theta))`, no derivative.
//! We take Skogestad's recommended "tight" choice `tau_c = theta`. For the nominal jaw
//! (3 K/%, 40 s, 2 s) that gives `Kc = 3.33 %/K`, `tau_I = 16 s` (`Ki = 0.208 %/(K s)`).
//!
//! Form: `u = Kc e + I`, `I' = Kc/tau_I e + (u_sat - u)/T_t`, `e = setpoint - measurement`.
//! The back-calculation term with tracking time `T_t` unwinds the integrator while the power is
//! saturated; we use `T_t = tau_I / 2 = 8 s`, inside the usual range `(0, tau_I]`. How much
//! this matters on `heater-step` (overshoot %, settling s): `T_t` 4 s: 0, 52.1; 8 s: 0, 43.0;
//! 11 s: 0, 26.0; 12 s: 1.6, 25.4; 16 s (`= tau_I`): 7.4, 47.6; none: 43.4, 86.2. We keep 8 s
//! rather than the knife-edge 11 s that a grid search on this one step would pick.

use super::heater::HeaterParams;

/// PI gains and limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PiTuning {
    /// Proportional gain [% per K].
    pub kc_pct_per_k: f64,
    /// Integral time [s].
    pub tau_i_s: f64,
    /// Back-calculation tracking time [s].
    pub tracking_time_s: f64,
    pub power_min_pct: f64,
    pub power_max_pct: f64,
}

impl PiTuning {
    /// SIMC PI for `plant` with closed-loop time constant `tau_c_s`.
    pub fn simc(plant: &HeaterParams, tau_c_s: f64) -> Self {
        let tau_i_s = plant.tau_s.min(4.0 * (tau_c_s + plant.dead_time_s));
        Self {
            kc_pct_per_k: plant.tau_s / (plant.gain_k_per_pct * (tau_c_s + plant.dead_time_s)),
            tau_i_s,
            tracking_time_s: tau_i_s / 2.0,
            power_min_pct: plant.power_min_pct,
            power_max_pct: plant.power_max_pct,
        }
    }

    /// SIMC "tight" tuning, `tau_c = theta`.
    pub fn simc_tight(plant: &HeaterParams) -> Self {
        Self::simc(plant, plant.dead_time_s)
    }

    /// Integral gain `Kc / tau_I` [% per K s].
    pub fn ki_pct_per_k_s(&self) -> f64 {
        self.kc_pct_per_k / self.tau_i_s
    }
}

/// The parts of a PI command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PiOutput {
    /// Command after the power limits [%].
    pub power_pct: f64,
    /// Proportional part `Kc e` [%].
    pub p_pct: f64,
    /// Integral state `I` [%].
    pub i_pct: f64,
    /// Error `setpoint - measurement` [K].
    pub e_k: f64,
}

/// PI with back-calculation anti-windup, called every `dt`.
#[derive(Debug, Clone, PartialEq)]
pub struct SimcPi {
    pub tuning: PiTuning,
    /// Integral state [%].
    pub i_pct: f64,
}

impl SimcPi {
    pub fn new(tuning: PiTuning, initial_integral_pct: f64) -> Self {
        Self {
            tuning,
            i_pct: initial_integral_pct,
        }
    }

    pub fn step(&mut self, setpoint_c: f64, measured_c: f64, dt_s: f64) -> PiOutput {
        let t = &self.tuning;
        let e = setpoint_c - measured_c;
        let p = t.kc_pct_per_k * e;
        let raw = p + self.i_pct;
        let sat = raw.clamp(t.power_min_pct, t.power_max_pct);
        let out = PiOutput {
            power_pct: sat,
            p_pct: p,
            i_pct: self.i_pct,
            e_k: e,
        };
        self.i_pct += dt_s * (t.ki_pct_per_k_s() * e + (sat - raw) / t.tracking_time_s);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The documented numbers: Kc = 40 / (3 * 4) %/K, tau_I = min(40, 16) s.
    #[test]
    fn simc_tight_numbers_for_the_nominal_jaw() {
        let t = PiTuning::simc_tight(&HeaterParams::nominal());
        assert!((t.kc_pct_per_k - 10.0 / 3.0).abs() < 1e-12);
        assert!((t.tau_i_s - 16.0).abs() < 1e-12);
        assert!((t.tracking_time_s - 8.0).abs() < 1e-12);
    }

    /// Anti-windup: after a long saturation the integral state is held near the limit instead
    /// of growing without bound.
    #[test]
    fn integrator_does_not_wind_up_in_saturation() {
        let mut pi = SimcPi::new(PiTuning::simc_tight(&HeaterParams::nominal()), 0.0);
        for _ in 0..2000 {
            pi.step(160.0, 25.0, 0.1); // e = 135 K, P alone is 450 %
        }
        // equilibrium of I' = Ki e + (100 - (Kc e + I))/Tt
        let t = pi.tuning;
        let e = 135.0;
        let eq = 100.0 - t.kc_pct_per_k * e + t.tracking_time_s * t.ki_pct_per_k_s() * e;
        assert!((pi.i_pct - eq).abs() < 1e-6, "{} vs {eq}", pi.i_pct);
        assert!(
            pi.i_pct < 0.0,
            "the integral is unwound below zero while P saturates"
        );
    }
}
