//! The sealing-jaw heater: first order plus dead time with power limits (note section 6).
//!
//! `tau T' = -(T - T_amb) + K (u(t - theta) - l(t - theta))`, with power `u` clamped to
//! `[0, 100] %` and `l` a load disturbance expressed as the heater power it takes away [%]
//! (the cold film: it draws heat from the jaw, so it enters where the heater's heat enters).
//! Discretised exactly for inputs held over each step (zero-order hold), so the only
//! approximation is that the dead time is rounded to a whole number of steps.

use std::collections::VecDeque;

/// FOPDT parameters of the heater.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeaterParams {
    /// Static gain `K` [K per % power].
    pub gain_k_per_pct: f64,
    /// Time constant `tau` [s].
    pub tau_s: f64,
    /// Dead time `theta` [s].
    pub dead_time_s: f64,
    /// Ambient temperature, the temperature at zero power [C].
    pub ambient_c: f64,
    /// Power limits [%].
    pub power_min_pct: f64,
    pub power_max_pct: f64,
}

impl HeaterParams {
    /// The note's nominal jaw: 3 K/%, 40 s, 2 s dead time, 0-100 %, 25 C ambient.
    pub fn nominal() -> Self {
        Self {
            gain_k_per_pct: 3.0,
            tau_s: 40.0,
            dead_time_s: 2.0,
            ambient_c: 25.0,
            power_min_pct: 0.0,
            power_max_pct: 100.0,
        }
    }

    /// The `heater-mismatch` plant (a heavier jaw or another heater element): gain 1.5x,
    /// time constant 0.6x and dead time 2x the nominal values.
    pub fn mismatched() -> Self {
        let n = Self::nominal();
        Self {
            gain_k_per_pct: 1.5 * n.gain_k_per_pct,
            tau_s: 0.6 * n.tau_s,
            dead_time_s: 2.0 * n.dead_time_s,
            ..n
        }
    }

    /// Power that holds `temp_c` at steady state without load [%].
    pub fn steady_power_pct(&self, temp_c: f64) -> f64 {
        (temp_c - self.ambient_c) / self.gain_k_per_pct
    }
}

/// The simulated heater at a fixed step `dt_s`.
#[derive(Debug, Clone)]
pub struct HeaterPlant {
    pub params: HeaterParams,
    /// Jaw temperature [C].
    pub temp_c: f64,
    dt_s: f64,
    /// `exp(-dt / tau)`.
    decay: f64,
    /// Net heating power (`u - l`) applied over the last `dead_time / dt` steps, oldest first [%].
    pipeline_pct: VecDeque<f64>,
}

impl HeaterPlant {
    /// A heater at `temp_c` whose past inputs were constant at `past_net_power_pct` (so that a
    /// start at steady state is `past_net_power_pct = params.steady_power_pct(temp_c)`).
    pub fn new(params: HeaterParams, temp_c: f64, past_net_power_pct: f64, dt_s: f64) -> Self {
        let delay_steps = (params.dead_time_s / dt_s).round() as usize;
        Self {
            params,
            temp_c,
            dt_s,
            decay: (-dt_s / params.tau_s).exp(),
            pipeline_pct: std::iter::repeat_n(past_net_power_pct, delay_steps).collect(),
        }
    }

    /// Integration step [s].
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Applies `power_pct` (clamped to the limits, see [`HeaterPlant::clamp_power_pct`]) and the
    /// load `load_pct` for one step and returns the new temperature [C].
    pub fn step(&mut self, power_pct: f64, load_pct: f64) -> f64 {
        let u = self.clamp_power_pct(power_pct);
        self.pipeline_pct.push_back(u - load_pct);
        let delayed = self
            .pipeline_pct
            .pop_front()
            .expect("pipeline is never empty after push");
        let p = &self.params;
        let target = p.ambient_c + p.gain_k_per_pct * delayed;
        self.temp_c = target + (self.temp_c - target) * self.decay;
        self.temp_c
    }

    /// The power limits of the heater applied to a command [%].
    pub fn clamp_power_pct(&self, power_pct: f64) -> f64 {
        power_pct.clamp(self.params.power_min_pct, self.params.power_max_pct)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A constant power reaches `T_amb + K u` with the FOPDT step response: nothing happens for
    /// the dead time, then `1 - exp(-(t - theta)/tau)`.
    #[test]
    fn step_response_is_first_order_plus_dead_time() {
        let p = HeaterParams::nominal();
        let dt = 0.01;
        let mut h = HeaterPlant::new(p, 25.0, 0.0, dt);
        let mut temps = Vec::new();
        for _ in 0..10_000 {
            temps.push(h.step(50.0, 0.0));
        }
        // still at ambient just before the dead time has passed
        assert!((temps[198] - 25.0).abs() < 1e-12);
        // one time constant after the dead time: 63.2 % of 150 K
        let t_idx = ((2.0 + 40.0) / dt) as usize - 1;
        let expected = 25.0 + 150.0 * (1.0 - (-1.0_f64).exp());
        assert!((temps[t_idx] - expected).abs() < 1e-9, "{}", temps[t_idx]);
        assert!(h.step(50.0, 0.0) < 175.0);
    }

    #[test]
    fn power_is_clamped_and_steady_state_holds() {
        let p = HeaterParams::nominal();
        let u = p.steady_power_pct(160.0);
        assert!((u - 45.0).abs() < 1e-12);
        let mut h = HeaterPlant::new(p, 160.0, u, 0.1);
        for _ in 0..100 {
            h.step(u, 0.0);
        }
        assert!((h.temp_c - 160.0).abs() < 1e-9);
        assert_eq!(h.clamp_power_pct(130.0), 100.0);
        assert_eq!(h.clamp_power_pct(-5.0), 0.0);
    }

    #[test]
    fn mismatched_plant_is_the_issues() {
        let m = HeaterParams::mismatched();
        assert_eq!((m.gain_k_per_pct, m.tau_s, m.dead_time_s), (4.5, 24.0, 4.0));
    }
}
