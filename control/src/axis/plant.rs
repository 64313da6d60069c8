//! The axis plant of design note section 1 (paper eq. 37):
//!
//! ```text
//! x1' = x2
//! x2' = K0*u - m0*x2 - n0*F + n0*d          (n0*phi^T*theta = -n0*F)
//! ```
//!
//! with LuGre friction `F` ([`crate::lugre`]), integrated at `substep_hz` (>= 20 kHz) inside each
//! control period, the bristle state by its exact exponential update and the mechanics by
//! semi-implicit Euler. Sensors: an incremental encoder (quantized position) and a drive-like
//! velocity estimate (the encoder differentiated at the substep rate, the drive's current-loop
//! rate, then low-pass filtered as drives do for their "velocity actual value", CiA 402 0x606C).

use crate::lugre::LuGreParams;
use std::f64::consts::PI;

/// Physical parameters of an axis in the `K0, m0, n0` form of eq. 37.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisParams {
    /// Command gain `K0` (rad/s^2 per command unit): `1/J` in torque mode.
    pub k0: f64,
    /// Viscous rate `m0` (1/s): `B/J` in torque mode.
    pub m0: f64,
    /// Friction/disturbance gain `n0` (1/(kg m^2)): `1/J`.
    pub n0: f64,
    /// Command limit (torque (N m) or voltage (V)); the plant saturates at +-this.
    pub command_limit: f64,
    /// Encoder resolution (counts/rev) on the load side.
    pub counts_per_rev: u32,
    /// Time constant of the drive's velocity filter (s).
    pub velocity_filter_s: f64,
    /// Plant integration rate (Hz), >= 20 kHz (design note section 2).
    pub substep_hz: f64,
    /// True friction.
    pub friction: LuGreParams,
}

impl AxisParams {
    /// Default packaging-axis preset, torque mode (design note section 1): J 0.01 kg m^2,
    /// B 0.005 N m s/rad, 6 N m, 2^17 counts/rev. `u` is torque (N m).
    pub fn packaging_axis() -> AxisParams {
        let j = 0.01;
        let b = 0.005;
        AxisParams {
            k0: 1.0 / j,
            m0: b / j,
            n0: 1.0 / j,
            command_limit: 6.0,
            counts_per_rev: 1 << 17,
            velocity_filter_s: 1.0e-3,
            substep_hz: 20_000.0,
            friction: LuGreParams::PACKAGING_AXIS,
        }
    }

    /// Quanser SRV02 (high gear) in voltage mode, the paper's plant (design note section 1):
    /// `K0 = eta_g*eta_m*kt*Kg/(Rm*Jeq)`, `m0 = (eta_g*eta_m*kt*km*Kg^2 + Beq*Rm)/(Rm*Jeq)`,
    /// `n0 = 1/Jeq` (61.6, 40.3, 480). `u` is motor voltage (V). The limit is 10 V: the 24 V / 4 A
    /// amplifier reaches its 4 A current limit at `4 A * 2.6 ohm = 10.4 V` at stall.
    pub fn srv02() -> AxisParams {
        let (rm, kt, km, kg, eta_g, eta_m, beq, jeq) =
            (2.6, 7.68e-3, 7.68e-3, 70.0, 0.90, 0.69, 0.015, 2.08e-3);
        AxisParams {
            k0: eta_g * eta_m * kt * kg / (rm * jeq),
            m0: (eta_g * eta_m * kt * km * kg * kg + beq * rm) / (rm * jeq),
            n0: 1.0 / jeq,
            command_limit: 10.0,
            counts_per_rev: 4096,
            velocity_filter_s: 4.0e-3,
            substep_hz: 20_000.0,
            friction: LuGreParams::SRV02,
        }
    }

    /// Inertia seen by the command, `n0/K0`-free form: `J = 1/n0` (kg m^2).
    pub fn inertia_kgm2(&self) -> f64 {
        1.0 / self.n0
    }

    /// One encoder count (rad).
    pub fn rad_per_count(&self) -> f64 {
        2.0 * PI / f64::from(self.counts_per_rev)
    }
}

/// A drift of the Coulomb and static friction levels (design note section 2: lubricant cooling),
/// ramped linearly from `start_s` over `ramp_s` to `factor` times the nominal levels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionDrift {
    pub start_s: f64,
    pub ramp_s: f64,
    /// Final multiplier of `Fc` and `Fs` (1.5 for +50 %).
    pub factor: f64,
}

impl FrictionDrift {
    /// The level multiplier at time `t_s`.
    pub fn factor_at(&self, t_s: f64) -> f64 {
        if t_s <= self.start_s {
            1.0
        } else if self.ramp_s <= 0.0 || t_s >= self.start_s + self.ramp_s {
            self.factor
        } else {
            1.0 + (self.factor - 1.0) * (t_s - self.start_s) / self.ramp_s
        }
    }
}

/// The simulated axis: mechanics, LuGre bristle state, encoder and velocity estimate.
///
/// Calling contract: read the sensors ([`AxisPlant::encoder_counts`],
/// [`AxisPlant::velocity_estimate_radps`], [`AxisPlant::command_applied`]) at a SYNC, then call
/// [`AxisPlant::step`] with the command the drive applies until the next SYNC.
#[derive(Debug, Clone)]
pub struct AxisPlant {
    params: AxisParams,
    drift: Option<FrictionDrift>,
    /// Disturbance torque `d` (N m), held over a step; set it before each step.
    pub disturbance_nm: f64,
    time_s: f64,
    position_rad: f64,
    velocity_radps: f64,
    bristle_rad: f64,
    counts: i64,
    velocity_estimate_radps: f64,
    command_applied: f64,
    friction_nm: f64,
}

impl AxisPlant {
    /// A plant at rest at angle 0 with relaxed bristles.
    pub fn new(params: AxisParams) -> AxisPlant {
        AxisPlant {
            params,
            drift: None,
            disturbance_nm: 0.0,
            time_s: 0.0,
            position_rad: 0.0,
            velocity_radps: 0.0,
            bristle_rad: 0.0,
            counts: 0,
            velocity_estimate_radps: 0.0,
            command_applied: 0.0,
            friction_nm: 0.0,
        }
    }

    /// The same plant at rest at another angle (the encoder counts from there, as an absolute
    /// encoder would).
    pub fn with_position_rad(mut self, position_rad: f64) -> AxisPlant {
        self.position_rad = position_rad;
        self.counts = (position_rad / self.params.rad_per_count()).floor() as i64;
        self
    }

    /// Adds a friction drift.
    pub fn with_drift(mut self, drift: FrictionDrift) -> AxisPlant {
        self.drift = Some(drift);
        self
    }

    pub fn params(&self) -> &AxisParams {
        &self.params
    }

    /// The friction parameters in force at the current time (drift applied).
    pub fn friction_params(&self) -> LuGreParams {
        match self.drift {
            None => self.params.friction,
            Some(d) => self
                .params
                .friction
                .with_levels_scaled(d.factor_at(self.time_s)),
        }
    }

    /// Advances by `dt_s` with the command `u_applied` held (zero-order hold), saturated at the
    /// command limit. Integrates at `substep_hz`, with at least one substep.
    pub fn step(&mut self, u_applied: f64, dt_s: f64) {
        let lim = self.params.command_limit;
        let u = u_applied.clamp(-lim, lim);
        self.command_applied = u;
        let n = ((dt_s * self.params.substep_hz).ceil() as usize).max(1);
        let h = dt_s / n as f64;
        let p = self.params;
        let rad_per_count = p.rad_per_count();
        let alpha = h / (p.velocity_filter_s + h);
        for _ in 0..n {
            let fr = self.friction_params();
            let v = self.velocity_radps;
            let z = fr.bristle_step(self.bristle_rad, v, h);
            self.bristle_rad = z;
            let f = fr.friction_nm(z, v);
            self.friction_nm = f;
            let acc = p.k0 * u - p.m0 * v - p.n0 * f + p.n0 * self.disturbance_nm;
            self.velocity_radps = v + h * acc;
            self.position_rad += h * self.velocity_radps;
            self.time_s += h;
            let counts = (self.position_rad / rad_per_count).floor() as i64;
            let raw = (counts - self.counts) as f64 * rad_per_count / h;
            self.counts = counts;
            self.velocity_estimate_radps += alpha * (raw - self.velocity_estimate_radps);
        }
    }

    /// Advances by `dt_s` held still (a holding brake engaged): the velocity is zero, the
    /// position, bristle state and friction stay, the encoder does not move, no command.
    pub fn hold(&mut self, dt_s: f64) {
        self.velocity_radps = 0.0;
        self.velocity_estimate_radps = 0.0;
        self.command_applied = 0.0;
        self.time_s += dt_s.max(0.0);
    }

    /// Encoder position (counts) at the last sample.
    pub fn encoder_counts(&self) -> i64 {
        self.counts
    }

    /// Encoder position (rad) (quantized).
    pub fn position_measured_rad(&self) -> f64 {
        self.counts as f64 * self.params.rad_per_count()
    }

    /// The drive's velocity estimate (rad/s) (filtered encoder derivative).
    pub fn velocity_estimate_radps(&self) -> f64 {
        self.velocity_estimate_radps
    }

    /// The command the drive applied over the last step, after saturation (what a drive
    /// reports as torque actual value, CiA 402 0x6077).
    pub fn command_applied(&self) -> f64 {
        self.command_applied
    }

    /// True load angle (rad) (for metrics; a controller must not read it).
    pub fn position_rad(&self) -> f64 {
        self.position_rad
    }

    /// True velocity (rad/s).
    pub fn velocity_radps(&self) -> f64 {
        self.velocity_radps
    }

    /// True bristle state `z` (rad).
    pub fn bristle_rad(&self) -> f64 {
        self.bristle_rad
    }

    /// True friction torque (N m) at the end of the last substep.
    pub fn friction_nm(&self) -> f64 {
        self.friction_nm
    }

    /// Simulated time (s).
    pub fn time_s(&self) -> f64 {
        self.time_s
    }
}

/// The one-period delay of a SYNC-synchronous drive: a setpoint written after the sample at
/// SYNC k is applied from SYNC k+1 (CiA 402 cyclic synchronous modes). `push` takes the new
/// setpoint and returns the one to apply over the coming period.
#[derive(Debug, Clone)]
pub struct SyncDelay {
    enabled: bool,
    pending: f64,
}

impl SyncDelay {
    /// `enabled = false` applies each setpoint at once (an ideal, bus-less drive).
    pub fn new(enabled: bool) -> SyncDelay {
        SyncDelay {
            enabled,
            pending: 0.0,
        }
    }

    pub fn push(&mut self, setpoint: f64) -> f64 {
        if self.enabled {
            std::mem::replace(&mut self.pending, setpoint)
        } else {
            setpoint
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srv02_coefficients_match_design_note() {
        let p = AxisParams::srv02();
        assert!((p.k0 - 61.6).abs() < 0.2, "K0 {}", p.k0);
        assert!((p.m0 - 40.3).abs() < 0.1, "m0 {}", p.m0);
        assert!((p.n0 - 480.0).abs() < 1.0, "n0 {}", p.n0);
    }

    /// Below the Coulomb level the axis only deflects in presliding; above breakaway it slides.
    /// (Between Fc and Fs LuGre drifts and eventually breaks away, a known property of the model.)
    #[test]
    fn stiction_holds_below_breakaway() {
        let mut plant = AxisPlant::new(AxisParams::packaging_axis());
        for _ in 0..1000 {
            plant.step(0.25, 1e-3);
        }
        assert!(
            plant.position_rad().abs() < 5.0e-3,
            "{}",
            plant.position_rad()
        );
        assert!(plant.velocity_radps().abs() < 1.0e-2);
        let mut plant = AxisPlant::new(AxisParams::packaging_axis());
        for _ in 0..1000 {
            plant.step(0.60, 1e-3);
        }
        assert!(plant.position_rad() > 0.5, "{}", plant.position_rad());
    }

    #[test]
    fn starts_at_rest_where_told() {
        let plant = AxisPlant::new(AxisParams::packaging_axis()).with_position_rad(1.0);
        assert!((plant.position_measured_rad() - 1.0).abs() < plant.params().rad_per_count());
        let mut p2 = plant.clone();
        p2.step(0.0, 1e-3);
        assert_eq!(p2.velocity_estimate_radps(), 0.0);
    }

    #[test]
    fn command_is_saturated_and_reported() {
        let mut plant = AxisPlant::new(AxisParams::packaging_axis());
        plant.step(100.0, 1e-3);
        assert_eq!(plant.command_applied(), 6.0);
    }

    #[test]
    fn encoder_quantizes_and_velocity_estimate_tracks() {
        let mut plant = AxisPlant::new(AxisParams::packaging_axis());
        for _ in 0..300 {
            plant.step(1.5, 1e-3);
        }
        let q = plant.params().rad_per_count();
        let err = plant.position_rad() - plant.position_measured_rad();
        assert!((0.0..q).contains(&err));
        let v = plant.velocity_radps();
        assert!((plant.velocity_estimate_radps() - v).abs() < 0.02 * v.abs() + 0.05);
    }

    /// A disturbance torque enters like the command in torque mode (`n0*d` with `n0 = K0`), so a
    /// command that cancels it leaves the axis at rest.
    #[test]
    fn disturbance_torque_enters_as_n0_d() {
        let run = |u: f64, d: f64| {
            let mut plant = AxisPlant::new(AxisParams::packaging_axis());
            plant.disturbance_nm = d;
            for _ in 0..500 {
                plant.step(u, 1e-3);
            }
            plant.position_rad()
        };
        assert!((run(1.0, 0.0) - run(0.0, 1.0)).abs() < 1e-12);
        assert!(run(1.0, -1.0).abs() < 1e-12);
        assert!(run(0.0, -1.0) < -0.1);
    }

    #[test]
    fn sync_delay_applies_next_period() {
        let mut d = SyncDelay::new(true);
        assert_eq!(d.push(1.0), 0.0);
        assert_eq!(d.push(2.0), 1.0);
        let mut d = SyncDelay::new(false);
        assert_eq!(d.push(1.0), 1.0);
    }

    #[test]
    fn drift_ramps() {
        let d = FrictionDrift {
            start_s: 5.0,
            ramp_s: 1.0,
            factor: 1.5,
        };
        assert_eq!(d.factor_at(4.0), 1.0);
        assert!((d.factor_at(5.5) - 1.25).abs() < 1e-12);
        assert_eq!(d.factor_at(7.0), 1.5);
    }
}
