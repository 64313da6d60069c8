//! The virtual master of a line: a position the gateway advances each cycle at a velocity the
//! PLC sets, ramped with an acceleration limit and, optionally, a jerk limit.
//!
//! # Calling contract
//!
//! Commands ([`VirtualMaster::set_velocity`], [`VirtualMaster::start`], [`VirtualMaster::stop`],
//! [`VirtualMaster::quick_stop`]) take effect from the next [`VirtualMaster::step`], which
//! advances the master by `dt_s` and returns its [`MasterState`] at the end of the step. The
//! semantics follow PLCopen MC part 1: `start` + `set_velocity` are MC_MoveVelocity on a virtual
//! axis, `stop` is MC_Stop (while stopping the axis refuses to start, and ends in Standstill),
//! `quick_stop` is MC_Stop with the quick-stop deceleration (CiA 402 quick stop, 605Ah).
//!
//! # Ramps and integration
//!
//! Every change of velocity is a ramp planned in closed form from the master's velocity and
//! acceleration at that moment to the target velocity at zero acceleration: without a jerk limit,
//! constant acceleration; with one, up to three constant-jerk pieces (jerk, constant acceleration,
//! jerk), time-optimal for the limits. A step evaluates the plan's polynomials, so velocity and
//! acceleration are exact at any `dt_s`, and the position advances by the exact integral of the
//! velocity over the step, split at the plan's piece boundaries. Without jerk that is the
//! trapezoidal rule on each constant-acceleration piece (exact for piecewise-constant
//! acceleration); a plain trapezoid over a whole step would not be exact when a ramp ends
//! mid-step. At the end of a ramp the velocity is set to the target exactly.
//!
//! # Position without drift
//!
//! The position is kept as a product count (`i64`) and a position within the product cycle
//! (`f64`, `[0, pitch)`), advanced with [`Modulo::advance`]: each step rounds at the scale of the
//! pitch, not of the distance run. 200 products/min for 8 h is 96 000 products (2.4e7 mm at a
//! 250 mm pitch); a continuous `f64` would still resolve 4e-9 mm there, but the sum of 2.9e7
//! rounded additions would not. The continuous position in [`MasterState`] is formed from the
//! two for each report.

use super::modulo::{Modulo, ModuloPosition};
use super::MasterState;
use std::fmt;

/// The master velocity (master units per second) of a line running `products_per_min` products
/// per minute at a pitch of `pitch_mu` master units per product: `ppm * pitch / 60`.
pub fn velocity_from_ppm(products_per_min: f64, pitch_mu: f64) -> f64 {
    products_per_min * pitch_mu / 60.0
}

/// The line rate (products per minute) of a master velocity `velocity_mu_per_s` at a pitch of
/// `pitch_mu` master units per product: `v * 60 / pitch`.
pub fn ppm_from_velocity(velocity_mu_per_s: f64, pitch_mu: f64) -> f64 {
    velocity_mu_per_s * 60.0 / pitch_mu
}

/// A ramp's limits: the acceleration (used for deceleration too) and an optional jerk limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    /// Acceleration and deceleration limit (master units/s^2), finite and positive.
    pub accel_mu_per_s2: f64,
    /// Jerk limit (master units/s^3), finite and positive; `None` for an acceleration-only ramp
    /// whose acceleration steps at the start and end.
    pub jerk_mu_per_s3: Option<f64>,
}

/// The configuration of a virtual master.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MasterConfig {
    /// Master units per product (the product pitch, e.g. 250 mm or 360 deg), finite, positive.
    pub pitch_mu: f64,
    /// The largest target velocity the PLC may set (master units/s), either sign.
    pub velocity_max_mu_per_s: f64,
    /// Ramp for target velocity changes, start and stop.
    pub ramp: Ramp,
    /// Ramp for quick stop; its deceleration must be at least the normal one.
    pub quick_stop: Ramp,
}

/// What the master is doing, for the PLC. PLCopen's axis states map as: `Standstill` is
/// Standstill; `Accelerating`, `AtVelocity` and `Decelerating` are ContinuousMotion
/// (`AtVelocity` is MC_MoveVelocity's InVelocity); `Stopping` and `QuickStopping` are Stopping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MasterStatus {
    /// Not running; velocity and acceleration are exactly 0 and the position is fixed.
    Standstill,
    /// Running, ramping towards a target velocity farther from zero (same sign) than the
    /// velocity.
    Accelerating,
    /// Running at exactly the target velocity (possibly 0) with zero acceleration.
    AtVelocity,
    /// Running, ramping towards a target velocity nearer zero, or of the opposite sign.
    Decelerating,
    /// Ramping to standstill with the normal ramp after [`VirtualMaster::stop`].
    Stopping,
    /// Ramping to standstill with the quick-stop ramp after [`VirtualMaster::quick_stop`].
    QuickStopping,
}

/// Why a master configuration or command was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MasterError {
    /// A configuration value that must be finite and positive is not.
    InvalidParameter {
        /// The field of [`MasterConfig`] (or [`Ramp`]).
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// The quick-stop deceleration is below the normal one.
    QuickStopSlowerThanRamp {
        /// Quick-stop deceleration (master units/s^2).
        quick_stop_mu_per_s2: f64,
        /// Normal acceleration (master units/s^2).
        accel_mu_per_s2: f64,
    },
    /// A target velocity that is not finite or beyond the configured maximum.
    VelocityOutOfRange {
        /// The velocity asked for (master units/s).
        requested_mu_per_s: f64,
        /// The configured maximum (master units/s).
        max_mu_per_s: f64,
    },
    /// A start while a stop or quick stop is under way (PLCopen: an axis in Stopping accepts no
    /// motion command until it reaches Standstill).
    Stopping,
}

impl fmt::Display for MasterError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            MasterError::InvalidParameter { name, value } => {
                write!(f, "master {name} = {value} is not finite and positive")
            }
            MasterError::QuickStopSlowerThanRamp {
                quick_stop_mu_per_s2,
                accel_mu_per_s2,
            } => write!(
                f,
                "quick-stop deceleration {quick_stop_mu_per_s2} is below the normal {accel_mu_per_s2}"
            ),
            MasterError::VelocityOutOfRange {
                requested_mu_per_s,
                max_mu_per_s,
            } => write!(
                f,
                "master velocity {requested_mu_per_s} is not finite or beyond +-{max_mu_per_s}"
            ),
            MasterError::Stopping => write!(f, "the master is stopping and cannot start"),
        }
    }
}

impl std::error::Error for MasterError {}

fn positive(name: &'static str, value: f64) -> Result<(), MasterError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(MasterError::InvalidParameter { name, value })
    }
}

impl Ramp {
    fn validate(&self, accel: &'static str, jerk: &'static str) -> Result<(), MasterError> {
        positive(accel, self.accel_mu_per_s2)?;
        match self.jerk_mu_per_s3 {
            Some(j) => positive(jerk, j),
            None => Ok(()),
        }
    }
}

impl MasterConfig {
    /// Checks every limit (finite, positive; quick stop at least as strong as the ramp).
    pub fn validate(&self) -> Result<(), MasterError> {
        positive("pitch_mu", self.pitch_mu)?;
        positive("velocity_max_mu_per_s", self.velocity_max_mu_per_s)?;
        self.ramp
            .validate("ramp.accel_mu_per_s2", "ramp.jerk_mu_per_s3")?;
        self.quick_stop
            .validate("quick_stop.accel_mu_per_s2", "quick_stop.jerk_mu_per_s3")?;
        if self.quick_stop.accel_mu_per_s2 < self.ramp.accel_mu_per_s2 {
            return Err(MasterError::QuickStopSlowerThanRamp {
                quick_stop_mu_per_s2: self.quick_stop.accel_mu_per_s2,
                accel_mu_per_s2: self.ramp.accel_mu_per_s2,
            });
        }
        Ok(())
    }
}

/// Kinematic state `(position, velocity, acceleration)` relative to a plan's start.
type Kin = (f64, f64, f64);

fn advance((p, v, a): Kin, jerk: f64, t: f64) -> Kin {
    (
        p + v * t + a * t * t / 2.0 + jerk * t * t * t / 6.0,
        v + a * t + jerk * t * t / 2.0,
        a + jerk * t,
    )
}

/// A planned velocity ramp: up to three constant-jerk pieces from `(v0, a0)` to `(target, 0)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct VelocityRamp {
    target_mu_per_s: f64,
    /// `(duration_s, jerk)` of each piece.
    pieces: [(f64, f64); 3],
    /// State at the start of each piece, and at the end, relative to the plan's start position.
    knots: [Kin; 4],
    duration_s: f64,
    elapsed_s: f64,
    /// Position relative to the plan's start at `elapsed_s`.
    position_mu: f64,
}

impl VelocityRamp {
    /// The time-optimal ramp from velocity `v0` and acceleration `a0` to `target` at zero
    /// acceleration within `ramp`; `None` if there is nothing to do.
    ///
    /// With a jerk limit `j`: bringing the acceleration to zero at once would end at
    /// `v0 + a0|a0|/(2j)`; the ramp goes the way `s` from there to `target`. In that direction's
    /// frame (`a0s = s a0`, `dvs = s (target - v0)`), the peak acceleration of a ramp without a
    /// constant-acceleration piece solves `dvs = (2 ap^2 - a0s^2)/(2j)`; if it exceeds the limit
    /// `A`, the peak is `A` and the constant piece makes up the rest of `dvs`.
    fn plan(v0: f64, a0: f64, target: f64, ramp: &Ramp) -> Option<VelocityRamp> {
        let accel = ramp.accel_mu_per_s2;
        let (a_start, pieces) = match ramp.jerk_mu_per_s3 {
            None => {
                let dv = target - v0;
                let s = if dv > 0.0 {
                    1.0
                } else if dv < 0.0 {
                    -1.0
                } else {
                    0.0
                };
                (s * accel, [(dv.abs() / accel, 0.0), (0.0, 0.0), (0.0, 0.0)])
            }
            Some(j) => {
                let d = target - (v0 + a0 * a0.abs() / (2.0 * j));
                let s = if d > 0.0 || (d == 0.0 && a0 >= 0.0) {
                    1.0
                } else {
                    -1.0
                };
                let (a0s, dvs) = (s * a0, s * (target - v0));
                let triangle = (j * dvs + a0s * a0s / 2.0).max(0.0).sqrt();
                let ap = triangle.min(accel);
                let rise = (ap - a0s).abs();
                let hold = if triangle > accel {
                    let dv_rise = rise * (ap + a0s) / (2.0 * j);
                    let dv_fall = ap * ap / (2.0 * j);
                    ((dvs - dv_rise - dv_fall) / accel).max(0.0)
                } else {
                    0.0
                };
                let rise_jerk = if ap >= a0s { s * j } else { -s * j };
                (a0, [(rise / j, rise_jerk), (hold, 0.0), (ap / j, -s * j)])
            }
        };
        let duration_s: f64 = pieces.iter().map(|p| p.0).sum();
        if duration_s <= 0.0 {
            return None;
        }
        let mut knots = [(0.0, v0, a_start); 4];
        for i in 0..3 {
            knots[i + 1] = advance(knots[i], pieces[i].1, pieces[i].0);
        }
        Some(VelocityRamp {
            target_mu_per_s: target,
            pieces,
            knots,
            duration_s,
            elapsed_s: 0.0,
            position_mu: 0.0,
        })
    }

    /// State at `t_s` after the plan's start; past the end, the target velocity held.
    fn at(&self, t_s: f64) -> Kin {
        if t_s >= self.duration_s {
            let end = self.knots[3];
            return (
                end.0 + self.target_mu_per_s * (t_s - self.duration_s),
                self.target_mu_per_s,
                0.0,
            );
        }
        let mut start = 0.0;
        for i in 0..3 {
            let (d, jerk) = self.pieces[i];
            if t_s < start + d || i == 2 {
                return advance(self.knots[i], jerk, t_s - start);
            }
            start += d;
        }
        self.knots[3]
    }

    /// Advances by `dt_s`: the distance moved, the velocity and acceleration at the end, and
    /// whether the ramp is over.
    fn step(&mut self, dt_s: f64) -> (f64, f64, f64, bool) {
        self.elapsed_s += dt_s;
        let (p, v, a) = self.at(self.elapsed_s);
        let moved = p - self.position_mu;
        self.position_mu = p;
        (moved, v, a, self.elapsed_s >= self.duration_s)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Standstill,
    Running,
    Stopping,
    QuickStopping,
}

/// The virtual master of a line (module doc: calling contract, ramps, integration, drift).
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualMaster {
    config: MasterConfig,
    cycle: Modulo,
    position: ModuloPosition,
    velocity_mu_per_s: f64,
    accel_mu_per_s2: f64,
    target_mu_per_s: f64,
    mode: Mode,
    ramp: Option<VelocityRamp>,
}

impl VirtualMaster {
    /// A master at standstill at position 0 with target velocity 0, after checking `config`.
    pub fn new(config: MasterConfig) -> Result<VirtualMaster, MasterError> {
        config.validate()?;
        let cycle = Modulo::new(config.pitch_mu).map_err(|_| MasterError::InvalidParameter {
            name: "pitch_mu",
            value: config.pitch_mu,
        })?;
        Ok(VirtualMaster {
            config,
            cycle,
            position: ModuloPosition::default(),
            velocity_mu_per_s: 0.0,
            accel_mu_per_s2: 0.0,
            target_mu_per_s: 0.0,
            mode: Mode::Standstill,
            ramp: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &MasterConfig {
        &self.config
    }

    /// Sets the target velocity (master units/s, either sign, within the configured maximum).
    /// While running it is ramped to at once; at standstill or while stopping it is kept for
    /// the next [`VirtualMaster::start`].
    pub fn set_velocity(&mut self, velocity_mu_per_s: f64) -> Result<(), MasterError> {
        let max = self.config.velocity_max_mu_per_s;
        if !velocity_mu_per_s.is_finite() || velocity_mu_per_s.abs() > max {
            return Err(MasterError::VelocityOutOfRange {
                requested_mu_per_s: velocity_mu_per_s,
                max_mu_per_s: max,
            });
        }
        self.target_mu_per_s = velocity_mu_per_s;
        if self.mode == Mode::Running {
            self.replan(velocity_mu_per_s, self.config.ramp);
        }
        Ok(())
    }

    /// Sets the target velocity as a line rate (products per minute), see
    /// [`velocity_from_ppm`].
    pub fn set_ppm(&mut self, products_per_min: f64) -> Result<(), MasterError> {
        self.set_velocity(velocity_from_ppm(products_per_min, self.config.pitch_mu))
    }

    /// The target velocity (master units/s).
    pub fn target_velocity_mu_per_s(&self) -> f64 {
        self.target_mu_per_s
    }

    /// Starts from standstill, ramping to the target velocity. Running already: nothing to do.
    /// Refused while stopping.
    pub fn start(&mut self) -> Result<(), MasterError> {
        match self.mode {
            Mode::Running => Ok(()),
            Mode::Stopping | Mode::QuickStopping => Err(MasterError::Stopping),
            Mode::Standstill => {
                self.mode = Mode::Running;
                self.replan(self.target_mu_per_s, self.config.ramp);
                Ok(())
            }
        }
    }

    /// Ramps to standstill with the normal ramp (MC_Stop). Ignored at standstill and while
    /// stopping (a quick stop under way stays a quick stop).
    pub fn stop(&mut self) {
        if self.mode == Mode::Running {
            self.mode = Mode::Stopping;
            self.replan(0.0, self.config.ramp);
        }
    }

    /// Ramps to standstill with the quick-stop ramp. Ignored at standstill.
    pub fn quick_stop(&mut self) {
        if matches!(self.mode, Mode::Running | Mode::Stopping) {
            self.mode = Mode::QuickStopping;
            self.replan(0.0, self.config.quick_stop);
        }
    }

    fn replan(&mut self, target: f64, ramp: Ramp) {
        self.ramp = VelocityRamp::plan(self.velocity_mu_per_s, self.accel_mu_per_s2, target, &ramp);
        if self.ramp.is_none() {
            self.finish_ramp(target);
        }
    }

    fn finish_ramp(&mut self, target: f64) {
        self.ramp = None;
        self.velocity_mu_per_s = target;
        self.accel_mu_per_s2 = 0.0;
        if matches!(self.mode, Mode::Stopping | Mode::QuickStopping) {
            self.mode = Mode::Standstill;
        }
    }

    /// Advances the master by `dt_s` seconds and returns its state at the end of the step. A
    /// `dt_s` that is not finite and positive advances nothing.
    pub fn step(&mut self, dt_s: f64) -> MasterState {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return self.state();
        }
        let moved = match self.ramp.as_mut() {
            Some(ramp) => {
                let (moved, v, a, done) = ramp.step(dt_s);
                self.velocity_mu_per_s = v;
                self.accel_mu_per_s2 = a;
                if done {
                    let target = ramp.target_mu_per_s;
                    self.finish_ramp(target);
                }
                moved
            }
            None if self.mode == Mode::Running => self.velocity_mu_per_s * dt_s,
            None => 0.0,
        };
        if moved != 0.0 {
            // `moved` is finite (finite limits, finite dt); a refusal would keep the position.
            if let Ok(p) = self.cycle.advance(self.position, moved) {
                self.position = p;
            }
        }
        self.state()
    }

    /// The state after the last step: continuous position (master units), velocity, acceleration.
    pub fn state(&self) -> MasterState {
        MasterState {
            position: self.cycle.to_continuous(self.position),
            velocity: self.velocity_mu_per_s,
            acceleration: self.accel_mu_per_s2,
        }
    }

    /// The position as a product count (`turns`, products since position 0, negative if the
    /// master ran backwards past it) and position within the product cycle (`wrapped`, in
    /// `[0, pitch)`).
    pub fn product_position(&self) -> ModuloPosition {
        self.position
    }

    /// What the master is doing (see [`MasterStatus`]).
    pub fn status(&self) -> MasterStatus {
        match self.mode {
            Mode::Standstill => MasterStatus::Standstill,
            Mode::Stopping => MasterStatus::Stopping,
            Mode::QuickStopping => MasterStatus::QuickStopping,
            Mode::Running => match self.ramp {
                None => MasterStatus::AtVelocity,
                Some(r) => {
                    let (v, t) = (self.velocity_mu_per_s, r.target_mu_per_s);
                    if v * t >= 0.0 && t.abs() > v.abs() {
                        MasterStatus::Accelerating
                    } else {
                        MasterStatus::Decelerating
                    }
                }
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 2^-10 s: sums of it are exact, so ramp ends fall on a step exactly.
    const DT: f64 = 1.0 / 1024.0;

    /// A flow wrapper: 250 mm pitch, 250 mm/s^2 (60 -> 120 ppm in 1 s), quick stop 2000 mm/s^2.
    fn config(jerk: Option<f64>) -> MasterConfig {
        MasterConfig {
            pitch_mu: 250.0,
            velocity_max_mu_per_s: 1000.0,
            ramp: Ramp {
                accel_mu_per_s2: 250.0,
                jerk_mu_per_s3: jerk,
            },
            quick_stop: Ramp {
                accel_mu_per_s2: 2000.0,
                jerk_mu_per_s3: None,
            },
        }
    }

    fn master(jerk: Option<f64>) -> VirtualMaster {
        VirtualMaster::new(config(jerk)).unwrap()
    }

    /// Steps `n` times, checking the limits on every step; returns the states.
    fn run(m: &mut VirtualMaster, n: usize, dt: f64) -> Vec<MasterState> {
        let mut prev = m.state();
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            let quick_before = m.status() == MasterStatus::QuickStopping;
            let s = m.step(dt);
            let quick = quick_before || m.status() == MasterStatus::QuickStopping;
            let lim = if quick {
                m.config.quick_stop
            } else {
                m.config.ramp
            };
            assert!(s.acceleration.abs() <= lim.accel_mu_per_s2 * (1.0 + 1e-12));
            assert!((s.velocity - prev.velocity).abs() <= lim.accel_mu_per_s2 * dt * (1.0 + 1e-9));
            if let Some(j) = lim.jerk_mu_per_s3 {
                let jerk = (s.acceleration - prev.acceleration) / dt;
                assert!(jerk.abs() <= j * (1.0 + 1e-9), "jerk {jerk}");
            }
            assert!(s.velocity.abs() <= m.config.velocity_max_mu_per_s);
            prev = s;
            out.push(s);
        }
        out
    }

    #[test]
    fn config_is_validated() {
        let bad = |f: fn(&mut MasterConfig)| {
            let mut c = config(Some(1000.0));
            f(&mut c);
            VirtualMaster::new(c).unwrap_err()
        };
        assert_eq!(
            bad(|c| c.pitch_mu = 0.0),
            MasterError::InvalidParameter {
                name: "pitch_mu",
                value: 0.0
            }
        );
        assert!(matches!(
            bad(|c| c.ramp.jerk_mu_per_s3 = Some(f64::NAN)),
            MasterError::InvalidParameter {
                name: "ramp.jerk_mu_per_s3",
                ..
            }
        ));
        assert!(matches!(
            bad(|c| c.velocity_max_mu_per_s = -1.0),
            MasterError::InvalidParameter { .. }
        ));
        assert_eq!(
            bad(|c| c.quick_stop.accel_mu_per_s2 = 100.0),
            MasterError::QuickStopSlowerThanRamp {
                quick_stop_mu_per_s2: 100.0,
                accel_mu_per_s2: 250.0
            }
        );
    }

    #[test]
    fn ppm_converts_with_the_pitch() {
        assert_eq!(velocity_from_ppm(120.0, 250.0), 500.0);
        assert_eq!(velocity_from_ppm(200.0, 360.0), 1200.0);
        assert_eq!(ppm_from_velocity(500.0, 250.0), 120.0);
        let mut m = master(None);
        m.set_ppm(60.0).unwrap();
        assert_eq!(m.target_velocity_mu_per_s(), 250.0);
    }

    #[test]
    fn bad_velocities_are_refused() {
        let mut m = master(None);
        for v in [1000.5, -2000.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                m.set_velocity(v),
                Err(MasterError::VelocityOutOfRange { .. })
            ));
        }
        assert_eq!(m.target_velocity_mu_per_s(), 0.0);
        assert_eq!(m.set_velocity(-1000.0), Ok(()));
    }

    #[test]
    fn start_ramps_to_exactly_the_set_velocity_and_stays() {
        let mut m = master(None);
        m.set_ppm(120.0).unwrap();
        assert_eq!(m.status(), MasterStatus::Standstill);
        assert_eq!(m.step(DT), MasterState::default());
        m.start().unwrap();
        assert_eq!(m.status(), MasterStatus::Accelerating);
        // 500 mm/s at 250 mm/s^2: 2 s, 2048 steps; the step before is still ramping.
        let states = run(&mut m, 4096, DT);
        assert_eq!(states[2046].velocity, 500.0 - 250.0 * DT);
        assert_eq!(states[2046].acceleration, 250.0);
        for s in &states[2047..] {
            assert_eq!((s.velocity, s.acceleration), (500.0, 0.0));
        }
        assert_eq!(m.status(), MasterStatus::AtVelocity);
        // Position: 500 mm of ramp, then 2 s at 500 mm/s.
        assert!((states[4095].position - 1500.0).abs() < 1e-9);
    }

    #[test]
    fn speed_change_60_to_120_ppm_takes_dv_over_a() {
        let mut m = master(None);
        m.set_ppm(60.0).unwrap();
        m.start().unwrap();
        run(&mut m, 2048, DT);
        assert_eq!(m.status(), MasterStatus::AtVelocity);
        let p0 = m.state().position;
        m.set_ppm(120.0).unwrap();
        assert_eq!(m.status(), MasterStatus::Accelerating);
        // (500 - 250) / 250 = 1 s = 1024 steps.
        let states = run(&mut m, 1024, DT);
        assert!(states[..1023].iter().all(|s| s.velocity < 500.0));
        assert_eq!(states[1023].velocity, 500.0);
        assert_eq!(m.status(), MasterStatus::AtVelocity);
        // Mean velocity 375 mm/s for 1 s.
        assert!((m.state().position - p0 - 375.0).abs() < 1e-9);
        // And back down: Decelerating for another second.
        m.set_ppm(60.0).unwrap();
        assert_eq!(m.status(), MasterStatus::Decelerating);
        let states = run(&mut m, 1024, DT);
        assert_eq!(states[1023].velocity, 250.0);
    }

    #[test]
    fn stop_ends_at_zero_velocity_and_a_fixed_position() {
        let mut m = master(None);
        m.set_ppm(120.0).unwrap();
        m.start().unwrap();
        run(&mut m, 2048, DT);
        let p0 = m.state().position;
        m.stop();
        assert_eq!(m.status(), MasterStatus::Stopping);
        assert_eq!(m.start(), Err(MasterError::Stopping));
        // 500 mm/s at 250 mm/s^2: 2 s, 500 mm.
        let states = run(&mut m, 2048, DT);
        assert_eq!(states[2047].velocity, 0.0);
        assert_eq!(m.status(), MasterStatus::Standstill);
        let end = m.state();
        assert!((end.position - p0 - 500.0).abs() < 1e-9);
        for _ in 0..10_000 {
            assert_eq!(m.step(DT), end);
        }
        // The target velocity is kept: start resumes to it.
        m.start().unwrap();
        run(&mut m, 2048, DT);
        assert_eq!(m.state().velocity, 500.0);
    }

    #[test]
    fn quick_stop_decelerates_at_the_quick_stop_rate() {
        let mut m = master(None);
        m.set_ppm(120.0).unwrap();
        m.start().unwrap();
        run(&mut m, 1024, DT); // mid-ramp: 250 mm/s, accelerating
        m.quick_stop();
        assert_eq!(m.status(), MasterStatus::QuickStopping);
        m.stop(); // does not weaken the quick stop
        assert_eq!(m.status(), MasterStatus::QuickStopping);
        // 250 mm/s at 2000 mm/s^2: 0.125 s, 128 steps, each exactly -2000 * DT.
        let mut prev = m.state();
        for k in 0..128 {
            let s = m.step(DT);
            assert_eq!(s.velocity - prev.velocity, -2000.0 * DT, "step {k}");
            prev = s;
        }
        assert_eq!(prev.velocity, 0.0);
        assert_eq!(m.status(), MasterStatus::Standstill);
    }

    /// Acceleration only: the position is the exact integral even when the ramp ends mid-step.
    #[test]
    fn target_changed_mid_ramp_integrates_exactly() {
        let mut m = master(None);
        m.set_velocity(500.0).unwrap();
        m.start().unwrap();
        run(&mut m, 1024, DT); // 1 s: 250 mm/s, 125 mm
        m.set_velocity(100.0).unwrap();
        assert_eq!(m.status(), MasterStatus::Decelerating);
        // 250 -> 100 mm/s takes 0.6 s (614.4 steps), 105 mm; then 0.4 s at 100 mm/s.
        let states = run(&mut m, 1024, DT);
        assert!(states[613].velocity > 100.0);
        assert_eq!(states[614].velocity, 100.0);
        assert!((states[1023].position - 270.0).abs() < 1e-9);
        // The same with a 1 ms step (whose sums are not exact) ends within rounding.
        let mut m = master(None);
        m.set_velocity(500.0).unwrap();
        m.start().unwrap();
        run(&mut m, 1000, 1e-3);
        m.set_velocity(100.0).unwrap();
        run(&mut m, 1000, 1e-3);
        assert!((m.state().position - 270.0).abs() < 1e-9);
    }

    /// 60 -> 120 ppm with a 2000 mm/s^3 jerk limit: dv / A + A / j = 1 + 0.125 s.
    #[test]
    fn jerk_limited_speed_change() {
        let mut m = master(Some(2000.0));
        m.set_ppm(60.0).unwrap();
        m.start().unwrap();
        run(&mut m, 4096, DT);
        assert_eq!(m.status(), MasterStatus::AtVelocity);
        let p0 = m.state().position;
        m.set_ppm(120.0).unwrap();
        let states = run(&mut m, 1152 + 100, DT);
        assert!(states[..1151].iter().all(|s| s.velocity < 500.0));
        // Jerk phases of 0.125 s (128 steps) and 0.875 s at 250 mm/s^2 in between.
        assert_eq!(states[127].acceleration, 250.0);
        assert_eq!(states[1151].velocity, 500.0);
        for s in &states[1151..] {
            assert_eq!((s.velocity, s.acceleration), (500.0, 0.0));
        }
        // A symmetric ramp's mean velocity is 375 mm/s; then 100 steps at 500 mm/s.
        let expected = p0 + 375.0 * 1.125 + 500.0 * 100.0 * DT;
        assert!((m.state().position - expected).abs() < 1e-9);
    }

    /// A short change with jerk limit never reaches the acceleration limit: 7.8125 mm/s at
    /// 2000 mm/s^3 takes `2 sqrt(dv / j)` = 0.125 s with a peak of `sqrt(j dv)` = 125 mm/s^2.
    #[test]
    fn jerk_limited_short_change_is_triangular() {
        let mut m = master(Some(2000.0));
        m.set_velocity(7.8125).unwrap();
        m.start().unwrap();
        let states = run(&mut m, 200, DT);
        assert!(states[..127].iter().all(|s| s.velocity < 7.8125));
        assert_eq!(states[127].velocity, 7.8125);
        let peak = states.iter().map(|s| s.acceleration).fold(0.0, f64::max);
        assert!((peak - 125.0).abs() < 1e-9, "peak {peak}");
    }

    /// With jerk: targets changed mid-ramp both ways, a stop mid-ramp; the limits hold on every
    /// step, each target is reached exactly, and the positions at common times do not depend
    /// on the step size (the integration is exact, not a per-step approximation).
    #[test]
    fn jerk_limited_retargeting_is_exact_at_any_step_size() {
        let scenario = |steps_per_slot: usize| {
            let dt = DT / steps_per_slot as f64;
            let mut m = master(Some(2000.0));
            m.set_velocity(500.0).unwrap();
            m.start().unwrap();
            let mut at = Vec::new();
            let mut go = |m: &mut VirtualMaster, slots: usize| {
                for s in run(m, slots * steps_per_slot, dt)
                    .iter()
                    .skip(steps_per_slot - 1)
                    .step_by(steps_per_slot)
                {
                    at.push(*s);
                }
            };
            go(&mut m, 1000); // in the constant-acceleration piece, at 229 mm/s
            m.set_velocity(100.0).unwrap(); // lower while accelerating: overshoots, comes back
            go(&mut m, 100);
            m.set_velocity(-300.0).unwrap(); // reverse mid-ramp
            go(&mut m, 3000);
            assert_eq!(m.state().velocity, -300.0);
            m.set_velocity(400.0).unwrap();
            go(&mut m, 500);
            m.stop(); // mid-ramp
            go(&mut m, 3000);
            assert_eq!(m.status(), MasterStatus::Standstill);
            assert_eq!(m.state().velocity, 0.0);
            at
        };
        let coarse = scenario(1);
        let fine = scenario(4);
        assert_eq!(coarse.len(), fine.len());
        for (k, (c, f)) in coarse.iter().zip(&fine).enumerate() {
            assert!((c.position - f.position).abs() < 1e-9, "slot {k}");
            assert!((c.velocity - f.velocity).abs() < 1e-9, "slot {k}");
            assert!((c.acceleration - f.acceleration).abs() < 1e-9, "slot {k}");
        }
    }

    /// 200 products/min at a 360 deg pitch for 8 h at 1 ms: 96 000 products, and the position
    /// within the cycle within 1e-6 deg of exact (each of the 2.88e7 additions rounds at the
    /// scale of 360 deg; summed in one growing `f64` the same additions end 1.2e-2 deg off).
    #[test]
    fn eight_hours_do_not_drift() {
        let mut m = VirtualMaster::new(MasterConfig {
            pitch_mu: 360.0,
            velocity_max_mu_per_s: 2000.0,
            ramp: Ramp {
                accel_mu_per_s2: 1e9,
                jerk_mu_per_s3: None,
            },
            quick_stop: Ramp {
                accel_mu_per_s2: 1e9,
                jerk_mu_per_s3: None,
            },
        })
        .unwrap();
        m.set_ppm(200.0).unwrap();
        m.start().unwrap();
        // A 1.2e-6 s ramp inside the first step leaves the master v^2 / 2a = 7.2e-4 deg short
        // of 1200 deg/s * t.
        for _ in 0..8 * 3600 * 1000 {
            m.step(1e-3);
        }
        let p = m.product_position();
        let off = if p.wrapped > 180.0 {
            (p.turns - 95_999) as f64 * 360.0 - (360.0 - p.wrapped)
        } else {
            (p.turns - 96_000) as f64 * 360.0 + p.wrapped
        };
        assert!((off + 7.2e-4).abs() < 1e-6, "{p:?}");
    }

    #[test]
    fn bad_dt_advances_nothing() {
        let mut m = master(None);
        m.set_velocity(500.0).unwrap();
        m.start().unwrap();
        run(&mut m, 10, DT);
        let s = m.state();
        for dt in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(m.step(dt), s);
        }
    }
}
