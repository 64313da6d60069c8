//! Electronic gearing: a slave coupled to a master at a ratio of two integers, engaged with a
//! synchronisation ramp inside the slave's limits (PLCopen MC part 1: MC_GearIn, MC_GearOut).
//!
//! # Rule
//!
//! Once in sync the slave follows the master rigidly:
//! `slave = slave_at_sync + ratio * (master - master_at_sync)`, with velocity
//! `ratio * master velocity` and acceleration `ratio * master acceleration`, where
//! `(master_at_sync, slave_at_sync)` are the positions at the end of the step in which the slave's
//! velocity reached `ratio * master velocity` (PLCopen's InGear). The position offset is fixed
//! from then on.
//!
//! # Synchronisation
//!
//! [`Gear::gear_in`] is MC_GearIn: velocity-synchronised. From its current velocity the slave
//! ramps, at no more than its acceleration limit and within its velocity limit, to
//! `ratio * master velocity`, following the master's velocity as it changes (a ramping virtual
//! master). The position is not caught up: where the slave is when the velocities match is where
//! its offset is fixed. MC_GearInPos (position-synchronised, with a master and slave sync
//! position) is not implemented. The sync ramp is acceleration-limited only: the jerk limit of
//! [`MotionLimits`] is not used, and at the moment of sync the acceleration steps from the
//! ramp's to `ratio * master acceleration`. A sync step is constant acceleration, integrated
//! exactly (trapezoidal rule).
//!
//! In sync, the limits are not applied: the master's motion is the user's to keep within the
//! slave's reach (as in PLCopen); [`GearStatus::beyond_limits`] reports when it is not. If
//! `ratio * master velocity` is beyond the slave's velocity limit, the slave ramps to the limit
//! and stays there, not in sync, until the master slows.
//!
//! # Calling contract
//!
//! Each cycle, after the master's step, call [`Gear::step`] with the master's state at the end of
//! the cycle and the cycle time; it advances the slave over the same interval. Commands take
//! effect from the next step.

use super::{MasterState, SlaveSetpoint};
use crate::trajectory::MotionLimits;
use std::fmt;

/// A gear ratio `numerator / denominator` (PLCopen MC_GearIn's RatioNumerator, an INT that may
/// be negative, and RatioDenominator, a UINT). Neither may be zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GearRatio {
    numerator: i32,
    denominator: u32,
}

impl GearRatio {
    /// The ratio `numerator / denominator`; both nonzero (a zero ratio is no coupling).
    pub fn new(numerator: i32, denominator: u32) -> Result<GearRatio, GearError> {
        if numerator == 0 || denominator == 0 {
            return Err(GearError::InvalidRatio {
                numerator,
                denominator,
            });
        }
        Ok(GearRatio {
            numerator,
            denominator,
        })
    }

    /// The numerator (slave units per `denominator` master units).
    pub fn numerator(self) -> i32 {
        self.numerator
    }

    /// The denominator.
    pub fn denominator(self) -> u32 {
        self.denominator
    }

    /// `master * numerator / denominator`: a master distance, velocity or acceleration as the
    /// slave's.
    pub fn apply(self, master: f64) -> f64 {
        master * f64::from(self.numerator) / f64::from(self.denominator)
    }
}

/// How [`Gear::gear_out`] leaves the slave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GearOutMode {
    /// The slave keeps the velocity it had, at zero acceleration (PLCopen MC_GearOut: the slave
    /// stays in ContinuousMotion).
    KeepVelocity,
    /// The slave ramps to standstill at its acceleration limit (MC_GearOut followed by MC_Stop).
    Stop,
}

/// The coupling's state after a step, for the PLC.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GearStatus {
    /// Engaged: synchronising or in sync (PLCopen MC_GearIn Busy or InGear).
    pub coupled: bool,
    /// In sync: the slave follows the master by the rule (PLCopen InGear).
    pub in_sync: bool,
    /// `ratio * master velocity - slave velocity` while coupled, 0 when not (slave units/s).
    pub velocity_error_su_per_s: f64,
    /// Coupled, and `ratio *` the master's velocity or acceleration is beyond the slave's
    /// velocity or acceleration limit.
    pub beyond_limits: bool,
}

/// What a step gives: the slave's setpoint and the coupling's status.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GearOutput {
    /// Position, velocity and acceleration commanded to the slave at the end of the step; the
    /// acceleration is the one the slave moves on with (the ramp's while ramping, 0 at rest or
    /// constant velocity, `ratio *` the master's in sync).
    pub setpoint: SlaveSetpoint,
    /// The coupling's state.
    pub status: GearStatus,
}

/// Why a gear was refused a configuration or a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GearError {
    /// A zero numerator or denominator.
    InvalidRatio {
        /// The numerator given.
        numerator: i32,
        /// The denominator given.
        denominator: u32,
    },
    /// A slave velocity or acceleration limit that is not finite and positive.
    InvalidLimit {
        /// The field of [`MotionLimits`].
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// A starting slave position or velocity that is not finite.
    InvalidSlaveState {
        /// The slave state given.
        slave: SlaveSetpoint,
    },
    /// A cycle time that is not finite and positive.
    InvalidStep {
        /// The cycle time given (s).
        dt_s: f64,
    },
    /// A master state with a value that is not finite.
    InvalidMaster {
        /// The master state given.
        master: MasterState,
    },
    /// [`Gear::gear_out`] on a slave that is not coupled (PLCopen: MC_GearOut errors then).
    NotCoupled,
}

impl fmt::Display for GearError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            GearError::InvalidRatio {
                numerator,
                denominator,
            } => write!(f, "gear ratio {numerator}/{denominator} has a zero term"),
            GearError::InvalidLimit { name, value } => {
                write!(f, "slave limit {name} = {value} is not finite and positive")
            }
            GearError::InvalidSlaveState { slave } => {
                write!(f, "slave state {slave:?} is not finite")
            }
            GearError::InvalidStep { dt_s } => {
                write!(f, "cycle time {dt_s} s is not finite and positive")
            }
            GearError::InvalidMaster { master } => {
                write!(f, "master state {master:?} is not finite")
            }
            GearError::NotCoupled => write!(f, "gear out of a slave that is not coupled"),
        }
    }
}

impl std::error::Error for GearError {}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// Decoupled at constant velocity (0 at rest).
    Free,
    /// Decoupled, ramping to rest.
    Stopping,
    /// Coupled, ramping to `ratio * master velocity`.
    Syncing { ratio: GearRatio },
    /// Coupled by the rule.
    InSync {
        ratio: GearRatio,
        master_at_sync: f64,
        slave_at_sync: f64,
    },
}

/// An electronically geared slave (module doc: rule, synchronisation, calling contract).
#[derive(Debug, Clone, PartialEq)]
pub struct Gear {
    limits: MotionLimits,
    slave: SlaveSetpoint,
    mode: Mode,
    status: GearStatus,
}

impl Gear {
    /// A decoupled slave at `slave`'s position, moving on at its velocity (0 at rest) with zero
    /// acceleration, limited by `limits` (velocity and acceleration, in slave units; the jerk
    /// limit is not used, see the module doc).
    pub fn new(limits: MotionLimits, slave: SlaveSetpoint) -> Result<Gear, GearError> {
        for (name, value) in [
            ("velocity_radps", limits.velocity_radps),
            ("accel_radps2", limits.accel_radps2),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(GearError::InvalidLimit { name, value });
            }
        }
        if !(slave.position.is_finite() && slave.velocity.is_finite()) {
            return Err(GearError::InvalidSlaveState { slave });
        }
        Ok(Gear {
            limits,
            slave: SlaveSetpoint {
                acceleration: 0.0,
                ..slave
            },
            mode: Mode::Free,
            status: GearStatus::default(),
        })
    }

    /// Engages at `ratio` (MC_GearIn): the slave synchronises from its current motion. While in
    /// sync at another ratio, the slave adapts with a new synchronisation ramp and a new offset
    /// (PLCopen allows MC_GearIn on a geared slave); at the same ratio, nothing changes.
    pub fn gear_in(&mut self, ratio: GearRatio) {
        match self.mode {
            Mode::InSync { ratio: r, .. } if r == ratio => {}
            _ => self.mode = Mode::Syncing { ratio },
        }
    }

    /// Disengages (MC_GearOut), leaving the slave as `mode` says. Refused when not coupled.
    pub fn gear_out(&mut self, mode: GearOutMode) -> Result<(), GearError> {
        if !matches!(self.mode, Mode::Syncing { .. } | Mode::InSync { .. }) {
            return Err(GearError::NotCoupled);
        }
        match mode {
            GearOutMode::KeepVelocity => self.mode = Mode::Free,
            GearOutMode::Stop => self.mode = Mode::Stopping,
        }
        Ok(())
    }

    /// Decouples if coupled and ramps the slave to standstill at its acceleration limit (MC_Stop
    /// on the slave), from any state.
    pub fn stop(&mut self) {
        self.mode = Mode::Stopping;
    }

    /// The ratio engaged, if coupled.
    pub fn ratio(&self) -> Option<GearRatio> {
        match self.mode {
            Mode::Syncing { ratio } | Mode::InSync { ratio, .. } => Some(ratio),
            Mode::Free | Mode::Stopping => None,
        }
    }

    /// The slave's setpoint after the last step.
    pub fn setpoint(&self) -> SlaveSetpoint {
        self.slave
    }

    /// The coupling's status after the last step.
    pub fn status(&self) -> GearStatus {
        self.status
    }

    /// Advances the slave by `dt_s` seconds (> 0) to the master's state `master` at the end of
    /// the same interval. On an error nothing changes.
    pub fn step(&mut self, master: &MasterState, dt_s: f64) -> Result<GearOutput, GearError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(GearError::InvalidStep { dt_s });
        }
        if !(master.position.is_finite()
            && master.velocity.is_finite()
            && master.acceleration.is_finite())
        {
            return Err(GearError::InvalidMaster { master: *master });
        }
        let (p0, v0) = (self.slave.position, self.slave.velocity);
        match self.mode {
            Mode::Free => {
                self.slave = SlaveSetpoint {
                    position: p0 + v0 * dt_s,
                    velocity: v0,
                    acceleration: 0.0,
                };
            }
            Mode::Stopping => {
                let v1 = self.ramp_towards(0.0, dt_s);
                self.slave = SlaveSetpoint {
                    position: p0 + (v0 + v1) / 2.0 * dt_s,
                    velocity: v1,
                    acceleration: if v1 == 0.0 { 0.0 } else { (v1 - v0) / dt_s },
                };
                if v1 == 0.0 {
                    self.mode = Mode::Free;
                }
            }
            Mode::Syncing { ratio } => {
                let target = ratio.apply(master.velocity);
                let vmax = self.limits.velocity_radps;
                let v1 = self.ramp_towards(target.clamp(-vmax, vmax), dt_s);
                let p1 = p0 + (v0 + v1) / 2.0 * dt_s;
                if v1 == target {
                    self.slave = SlaveSetpoint {
                        position: p1,
                        velocity: target,
                        acceleration: ratio.apply(master.acceleration),
                    };
                    self.mode = Mode::InSync {
                        ratio,
                        master_at_sync: master.position,
                        slave_at_sync: p1,
                    };
                } else {
                    self.slave = SlaveSetpoint {
                        position: p1,
                        velocity: v1,
                        acceleration: (v1 - v0) / dt_s,
                    };
                }
            }
            Mode::InSync {
                ratio,
                master_at_sync,
                slave_at_sync,
            } => {
                self.slave = SlaveSetpoint {
                    position: slave_at_sync + ratio.apply(master.position - master_at_sync),
                    velocity: ratio.apply(master.velocity),
                    acceleration: ratio.apply(master.acceleration),
                };
            }
        }
        self.status = match self.ratio() {
            None => GearStatus::default(),
            Some(ratio) => GearStatus {
                coupled: true,
                in_sync: matches!(self.mode, Mode::InSync { .. }),
                velocity_error_su_per_s: ratio.apply(master.velocity) - self.slave.velocity,
                beyond_limits: ratio.apply(master.velocity).abs() > self.limits.velocity_radps
                    || ratio.apply(master.acceleration).abs() > self.limits.accel_radps2,
            },
        };
        Ok(GearOutput {
            setpoint: self.slave,
            status: self.status,
        })
    }

    /// The slave velocity after one step towards `target` at the acceleration limit: `target`
    /// itself (exactly) when it is within one step's reach.
    fn ramp_towards(&self, target: f64, dt_s: f64) -> f64 {
        let v0 = self.slave.velocity;
        let reach = self.limits.accel_radps2 * dt_s;
        if (target - v0).abs() <= reach {
            target
        } else if target > v0 {
            v0 + reach
        } else {
            v0 - reach
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::master::{MasterConfig, MasterStatus, Ramp, VirtualMaster};

    /// 2^-10 s: sums of it are exact, so ramp ends fall on a step exactly.
    const DT: f64 = 1.0 / 1024.0;

    const LIMITS: MotionLimits = MotionLimits {
        velocity_radps: 1500.0,
        accel_radps2: 1000.0,
        jerk_radps3: 1e5,
    };

    /// A 250 mm pitch master at 250 mm/s^2, optionally jerk-limited.
    fn master(jerk: Option<f64>) -> VirtualMaster {
        VirtualMaster::new(MasterConfig {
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
        })
        .unwrap()
    }

    fn running_master(ppm: f64, jerk: Option<f64>) -> VirtualMaster {
        let mut m = master(jerk);
        m.set_ppm(ppm).unwrap();
        m.start().unwrap();
        for _ in 0..8192 {
            m.step(DT);
        }
        assert_eq!(m.status(), MasterStatus::AtVelocity);
        m
    }

    fn at_rest(position: f64) -> SlaveSetpoint {
        SlaveSetpoint {
            position,
            ..Default::default()
        }
    }

    fn ratio(n: i32, d: u32) -> GearRatio {
        GearRatio::new(n, d).unwrap()
    }

    /// One master step and one gear step; checks the slave's limits on every step that is not
    /// in sync (the sync ramp, the step that reaches sync, gear-out ramps).
    fn cycle(m: &mut VirtualMaster, g: &mut Gear, lim: MotionLimits) -> (MasterState, GearOutput) {
        let before = g.setpoint();
        let ms = m.step(DT);
        let out = g.step(&ms, DT).unwrap();
        let s = out.setpoint;
        let was_in_sync = matches!(g.mode, Mode::InSync { .. }) && !just_synced(g, &ms, &s);
        if !was_in_sync {
            let accel = (s.velocity - before.velocity) / DT;
            assert!(
                accel.abs() <= lim.accel_radps2 * (1.0 + 1e-9),
                "accel {accel}"
            );
            assert!(
                s.velocity.abs() <= lim.velocity_radps.max(before.velocity.abs()),
                "velocity {}",
                s.velocity
            );
            // The step is constant acceleration: trapezoidal position.
            let dp = (before.velocity + s.velocity) / 2.0 * DT;
            assert!((s.position - before.position - dp).abs() < 1e-9);
        }
        (ms, out)
    }

    fn just_synced(g: &Gear, ms: &MasterState, s: &SlaveSetpoint) -> bool {
        matches!(g.mode, Mode::InSync { master_at_sync, slave_at_sync, .. }
            if master_at_sync == ms.position && slave_at_sync == s.position)
    }

    /// Runs until in sync (at most `max` cycles); returns the cycle count and the sync points.
    fn sync(
        m: &mut VirtualMaster,
        g: &mut Gear,
        lim: MotionLimits,
        max: usize,
    ) -> (usize, f64, f64) {
        for k in 1..=max {
            let (ms, out) = cycle(m, g, lim);
            assert!(out.status.coupled);
            if out.status.in_sync {
                assert_eq!(out.status.velocity_error_su_per_s, 0.0);
                return (k, ms.position, out.setpoint.position);
            }
        }
        panic!("not in sync after {max} cycles");
    }

    /// The rule, over `n` cycles, to 1e-9.
    fn follows(m: &mut VirtualMaster, g: &mut Gear, r: f64, at_sync: (f64, f64), n: usize) {
        for k in 0..n {
            let (ms, out) = cycle(m, g, LIMITS);
            assert!(out.status.in_sync && out.status.coupled);
            let expected = at_sync.1 + r * (ms.position - at_sync.0);
            assert!(
                (out.setpoint.position - expected).abs() < 1e-9,
                "cycle {k}: {} vs {expected}",
                out.setpoint.position
            );
            assert!((out.setpoint.velocity - r * ms.velocity).abs() < 1e-9);
            assert!((out.setpoint.acceleration - r * ms.acceleration).abs() < 1e-9);
        }
    }

    #[test]
    fn ratio_and_limits_are_validated() {
        assert_eq!(
            GearRatio::new(1, 0),
            Err(GearError::InvalidRatio {
                numerator: 1,
                denominator: 0
            })
        );
        assert!(GearRatio::new(0, 5).is_err());
        let r = ratio(-3, 2);
        assert_eq!((r.numerator(), r.denominator()), (-3, 2));
        assert_eq!(r.apply(10.0), -15.0);
        let mut lim = LIMITS;
        lim.velocity_radps = 0.0;
        assert!(matches!(
            Gear::new(lim, at_rest(0.0)),
            Err(GearError::InvalidLimit {
                name: "velocity_radps",
                ..
            })
        ));
        lim = LIMITS;
        lim.accel_radps2 = f64::NAN;
        assert!(Gear::new(lim, at_rest(0.0)).is_err());
        assert!(matches!(
            Gear::new(LIMITS, at_rest(f64::INFINITY)),
            Err(GearError::InvalidSlaveState { .. })
        ));
    }

    #[test]
    fn bad_steps_are_refused_and_change_nothing() {
        let mut g = Gear::new(LIMITS, at_rest(5.0)).unwrap();
        g.gear_in(ratio(1, 1));
        let before = g.clone();
        let ms = MasterState::default();
        assert_eq!(g.step(&ms, 0.0), Err(GearError::InvalidStep { dt_s: 0.0 }));
        assert!(g.step(&ms, f64::NAN).is_err());
        let bad = MasterState {
            velocity: f64::NAN,
            ..ms
        };
        assert!(matches!(
            g.step(&bad, DT),
            Err(GearError::InvalidMaster { .. })
        ));
        assert_eq!(g, before);
        assert_eq!(
            Gear::new(LIMITS, at_rest(0.0))
                .unwrap()
                .gear_out(GearOutMode::Stop),
            Err(GearError::NotCoupled)
        );
    }

    #[test]
    fn engaged_at_master_standstill_is_in_sync_at_once() {
        let mut m = running_master(120.0, None);
        m.stop();
        for _ in 0..4096 {
            m.step(DT);
        }
        assert_eq!(m.status(), MasterStatus::Standstill);
        let mut g = Gear::new(LIMITS, at_rest(42.0)).unwrap();
        g.gear_in(ratio(2, 1));
        let (k, master_at_sync, slave_at_sync) = sync(&mut m, &mut g, LIMITS, 1);
        assert_eq!((k, slave_at_sync), (1, 42.0));
        // The line starts: the slave follows with no sync phase (2 * 250 mm/s^2 is in reach).
        m.set_ppm(120.0).unwrap();
        m.start().unwrap();
        follows(&mut m, &mut g, 2.0, (master_at_sync, slave_at_sync), 4096);
    }

    /// Master at 500 mm/s, ratio 3/2: the slave ramps from rest to 750 at 1000 su/s^2, 0.75 s
    /// (768 cycles), then follows the rule over 10 000 cycles while the master changes speed.
    #[test]
    fn sync_ramp_in_limits_then_the_rule_holds() {
        let mut m = running_master(120.0, Some(2000.0));
        let mut g = Gear::new(LIMITS, at_rest(-10.0)).unwrap();
        g.gear_in(ratio(3, 2));
        let (k, pm, ps) = sync(&mut m, &mut g, LIMITS, 2000);
        assert_eq!(k, 768);
        // Velocity-synchronised: the offset is where the ramp ended, 750^2 / 2000 su past the
        // start, not caught up with the master.
        assert!((ps - (-10.0 + 281.25)).abs() < 1e-9);
        m.set_ppm(60.0).unwrap();
        follows(&mut m, &mut g, 1.5, (pm, ps), 3000);
        m.set_ppm(150.0).unwrap();
        follows(&mut m, &mut g, 1.5, (pm, ps), 3000);
        m.set_ppm(90.0).unwrap();
        follows(&mut m, &mut g, 1.5, (pm, ps), 4000);
    }

    /// Engaged as the master ramps 60 -> 120 ppm (1.5 * 250 = 375 su/s^2 of target motion
    /// against the slave's 1000): the slave syncs during the master's ramp.
    #[test]
    fn sync_while_the_master_accelerates() {
        let mut m = running_master(60.0, None);
        let mut g = Gear::new(LIMITS, at_rest(0.0)).unwrap();
        m.set_ppm(120.0).unwrap();
        g.gear_in(ratio(3, 2));
        let (k, pm, ps) = sync(&mut m, &mut g, LIMITS, 2000);
        assert_eq!(m.status(), MasterStatus::Accelerating);
        // Closing at 1000 - 375 su/s^2 from 375 su/s: 0.6 s, 614.4 cycles.
        assert_eq!(k, 615);
        follows(&mut m, &mut g, 1.5, (pm, ps), 2000);
    }

    /// A slave too weak for the master's ramp (375 su/s^2 asked, 300 allowed) still syncs, once
    /// the master is at velocity; the status says it was beyond its limits meanwhile.
    #[test]
    fn sync_after_a_master_ramp_beyond_the_slave() {
        let lim = MotionLimits {
            accel_radps2: 300.0,
            ..LIMITS
        };
        let mut m = running_master(60.0, None);
        let mut g = Gear::new(lim, at_rest(0.0)).unwrap();
        m.set_ppm(120.0).unwrap();
        g.gear_in(ratio(3, 2));
        let mut was_beyond = false;
        for _ in 0..1024 {
            let (_, out) = cycle(&mut m, &mut g, lim);
            assert!(!out.status.in_sync);
            assert!(out.status.velocity_error_su_per_s > 0.0);
            was_beyond |= out.status.beyond_limits;
        }
        assert!(was_beyond);
        assert_eq!(m.status(), MasterStatus::AtVelocity);
        // 750 su/s from rest at 300 su/s^2: 2.5 s in all, 1536 cycles more.
        let (k, _, _) = sync(&mut m, &mut g, lim, 4000);
        assert_eq!(k, 1536);
        assert!(!g.status().beyond_limits);
    }

    #[test]
    fn re_engaging_with_a_new_ratio_adapts() {
        let mut m = running_master(120.0, None);
        let mut g = Gear::new(LIMITS, at_rest(0.0)).unwrap();
        g.gear_in(ratio(1, 1));
        let (_, pm, ps) = sync(&mut m, &mut g, LIMITS, 1000);
        follows(&mut m, &mut g, 1.0, (pm, ps), 100);
        g.gear_in(ratio(1, 1)); // the same ratio: stays in sync, same offset
        follows(&mut m, &mut g, 1.0, (pm, ps), 100);
        g.gear_in(ratio(2, 1));
        assert_eq!(g.ratio(), Some(ratio(2, 1)));
        // 500 -> 1000 su/s at 1000 su/s^2: 0.5 s, 512 cycles, inside the limits.
        let (k, pm2, ps2) = sync(&mut m, &mut g, LIMITS, 1000);
        assert_eq!(k, 512);
        follows(&mut m, &mut g, 2.0, (pm2, ps2), 2000);
    }

    /// Ratio -1/2 with the slave moving forwards at 100 su/s: it reverses to -250 su/s,
    /// 350 su/s at 1000 su/s^2 = 0.35 s (358.4 cycles).
    #[test]
    fn negative_ratio() {
        let mut m = running_master(120.0, None);
        let start = SlaveSetpoint {
            position: 7.0,
            velocity: 100.0,
            acceleration: 0.0,
        };
        let mut g = Gear::new(LIMITS, start).unwrap();
        g.gear_in(ratio(-1, 2));
        let (k, pm, ps) = sync(&mut m, &mut g, LIMITS, 1000);
        assert_eq!(k, 359);
        assert!(g.setpoint().velocity == -250.0);
        m.set_ppm(30.0).unwrap();
        follows(&mut m, &mut g, -0.5, (pm, ps), 3000);
    }

    #[test]
    fn gear_out_keeps_the_velocity() {
        let mut m = running_master(120.0, None);
        let mut g = Gear::new(LIMITS, at_rest(0.0)).unwrap();
        g.gear_in(ratio(3, 2));
        sync(&mut m, &mut g, LIMITS, 1000);
        g.gear_out(GearOutMode::KeepVelocity).unwrap();
        assert_eq!(g.ratio(), None);
        let p0 = g.setpoint().position;
        m.stop(); // the master stopping no longer moves the slave's velocity
        for k in 1..=4096 {
            let (_, out) = cycle(&mut m, &mut g, LIMITS);
            assert_eq!(out.status, GearStatus::default());
            assert_eq!(
                (out.setpoint.velocity, out.setpoint.acceleration),
                (750.0, 0.0)
            );
            assert!((out.setpoint.position - (p0 + 750.0 * k as f64 * DT)).abs() < 1e-9);
        }
        // A free slave stops on command.
        g.stop();
        for _ in 0..768 {
            cycle(&mut m, &mut g, LIMITS);
        }
        assert_eq!(g.setpoint().velocity, 0.0);
    }

    /// 750 su/s to rest at 1000 su/s^2: 0.75 s (768 cycles), 281.25 su, then a fixed position.
    #[test]
    fn gear_out_stops_at_the_deceleration_limit() {
        let mut m = running_master(120.0, None);
        let mut g = Gear::new(LIMITS, at_rest(0.0)).unwrap();
        g.gear_in(ratio(3, 2));
        sync(&mut m, &mut g, LIMITS, 1000);
        g.gear_out(GearOutMode::Stop).unwrap();
        let p0 = g.setpoint().position;
        let mut outs = Vec::new();
        for _ in 0..2000 {
            let (_, out) = cycle(&mut m, &mut g, LIMITS);
            assert!(!out.status.coupled);
            outs.push(out.setpoint);
        }
        assert!(outs[766].velocity > 0.0);
        assert_eq!(outs[766].acceleration, -1000.0);
        assert_eq!((outs[767].velocity, outs[767].acceleration), (0.0, 0.0));
        assert!((outs[767].position - p0 - 281.25).abs() < 1e-9);
        assert!(outs[767..].iter().all(|s| *s == outs[767]));
    }

    /// Ratio 4/1 of 500 mm/s is beyond the slave's 1500 su/s: it ramps to 1500 and stays there,
    /// never in sync.
    #[test]
    fn target_beyond_the_velocity_limit_is_not_reached() {
        let mut m = running_master(120.0, None);
        let mut g = Gear::new(LIMITS, at_rest(0.0)).unwrap();
        g.gear_in(ratio(4, 1));
        for _ in 0..4000 {
            let (_, out) = cycle(&mut m, &mut g, LIMITS);
            assert!(out.status.coupled && !out.status.in_sync && out.status.beyond_limits);
        }
        assert_eq!(g.setpoint().velocity, 1500.0);
        assert_eq!(g.status().velocity_error_su_per_s, 500.0);
    }
}
