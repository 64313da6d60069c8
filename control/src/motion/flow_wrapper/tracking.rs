//! How each axis follows its reference in the flow-wrapper scenario: perfectly (the
//! measurement's zero) or as a simulated servo under one of the three controllers, and the
//! PID's integral rate picked by grid search.

use crate::axis::controller::{AxisModel, Pid};
use crate::axis::{
    AxisController, AxisMeasurement, AxisParams, AxisPlant, AxisReference, SyncDelay,
};
use crate::axis_scenarios::{DT_S, KI_GRID, WN};
use crate::ii::{IiConfig, IiController};
use std::ops::Range;

/// How an axis follows its reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Tracking {
    /// Perfectly: the actual position and velocity are the reference's. The measurement's zero.
    Ideal,
    /// The I&I adaptive loop with [`IiConfig::new`] at [`WN`], its adaptation rate
    /// (`gamma * n0`) set to this (1/s); [`Tracking::II`] is the flow wrapper's.
    Ii {
        /// Adaptation rate `gamma * n0` (1/s).
        adaptation_rate_per_s: f64,
    },
    /// PID with static friction feedforward at [`WN`] and this integral rate (1/s).
    PidFf {
        /// Integral rate (1/s).
        ki_per_s: f64,
    },
    /// PID at [`WN`] with this integral rate (1/s).
    Pid {
        /// Integral rate (1/s).
        ki_per_s: f64,
    },
}

/// `ii`'s adaptation rate (`gamma * n0`, 1/s) on the flow wrapper's axes, a tenth of the
/// axis benchmark's 50/s ([`IiConfig::new`]). The film and the jaw turn one way at a speed the
/// line holds, so the friction they see changes with wear and temperature over minutes, not
/// within a product; a faster estimate only passes the velocity's quantization noise into the
/// torque (the `beta` term), which ripples the jaw in the seal zone. Swept offline
/// (`cargo run --release -p control --example ii_adaptation_sweep`): from 50/s to 5/s the cut
/// p99 goes from 0.110 to 0.052 mm at 120 ppm and from 0.392 to 0.314 mm at 200 ppm, the
/// seal-zone error from 0.90-1.38 % to 0.54-1.12 %, and it holds with the friction off by
/// x1.6 or x0.6 without re-tuning; at 60 ppm the cut p99 rises from 0.023 to 0.037 mm.
pub const II_ADAPTATION_RATE_PER_S: f64 = 5.0;

impl Tracking {
    /// The I&I loop as the flow wrapper commissions it ([`II_ADAPTATION_RATE_PER_S`]).
    pub const II: Tracking = Tracking::Ii {
        adaptation_rate_per_s: II_ADAPTATION_RATE_PER_S,
    };

    /// The integral rate (1/s): the PID's, or the I&I's fixed one; `None` for [`Tracking::Ideal`].
    pub fn integral_rate_per_s(&self, plant: &AxisParams) -> Option<f64> {
        match *self {
            Tracking::Ideal => None,
            Tracking::Ii {
                adaptation_rate_per_s,
            } => Some(ii_config(plant, plant.friction, adaptation_rate_per_s).integral_rate_per_s),
            Tracking::PidFf { ki_per_s } | Tracking::Pid { ki_per_s } => Some(ki_per_s),
        }
    }
}

/// [`IiConfig::new`] at [`WN`] for `plant`, commissioned with `nominal`, adapting at
/// `adaptation_rate_per_s`.
fn ii_config(
    plant: &AxisParams,
    nominal: crate::lugre::LuGreParams,
    adaptation_rate_per_s: f64,
) -> IiConfig {
    let model = AxisModel::from(plant);
    IiConfig {
        gamma: adaptation_rate_per_s / model.n0,
        ..IiConfig::new(model, nominal, WN)
    }
}

/// What one axis did over a run: the true position and velocity at each period's sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AxisTrack {
    /// True position (rad) at each sample.
    pub position_rad: Vec<f64>,
    /// True velocity (rad/s) at each sample.
    pub velocity_radps: Vec<f64>,
    /// Command sent at each sample (N m); 0 for [`Tracking::Ideal`].
    pub command_nm: Vec<f64>,
    /// True if the run stopped early because |error| exceeded 10 rad or went non-finite; the
    /// vectors then end there.
    pub diverged: bool,
}

/// One axis under control, stepped a period at a time (the reference of each period may
/// depend on what the axes did so far: registration).
pub struct AxisServo {
    /// `None`: [`Tracking::Ideal`].
    ctrl: Option<Box<dyn AxisController>>,
    plant: AxisPlant,
    delay: SyncDelay,
    diverged: bool,
}

/// One period's sample of an [`AxisServo`]: the true position and velocity at its start and
/// the command computed from them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoSample {
    pub position_rad: f64,
    pub velocity_radps: f64,
    pub command_nm: f64,
}

impl AxisServo {
    /// `plant` under `tracking`, at rest at `start_rad`; the controllers know its friction.
    pub fn new(plant: &AxisParams, tracking: Tracking, start_rad: f64) -> AxisServo {
        Self::with_nominal(plant, plant.friction, tracking, start_rad)
    }

    /// The same, with `nominal` the friction the controllers are commissioned with (`ii`'s
    /// nominal and initial estimate, `pid_ff`'s feedforward) where it is not the plant's: a
    /// machine that wore, or a preset that was never measured.
    pub fn with_nominal(
        plant: &AxisParams,
        nominal: crate::lugre::LuGreParams,
        tracking: Tracking,
        start_rad: f64,
    ) -> AxisServo {
        let model = AxisModel::from(plant);
        let ctrl: Option<Box<dyn AxisController>> = match tracking {
            Tracking::Ideal => None,
            Tracking::Ii {
                adaptation_rate_per_s,
            } => Some(Box::new(IiController::new(ii_config(
                plant,
                nominal,
                adaptation_rate_per_s,
            )))),
            Tracking::PidFf { ki_per_s } => Some(Box::new(
                Pid::new(model, WN, ki_per_s).with_friction_ff(nominal),
            )),
            Tracking::Pid { ki_per_s } => Some(Box::new(Pid::new(model, WN, ki_per_s))),
        };
        AxisServo {
            ctrl,
            plant: AxisPlant::new(*plant).with_position_rad(start_rad),
            delay: SyncDelay::new(true),
            diverged: false,
        }
    }

    /// One period following `r`, in the order of [`crate::axis_scenarios::simulate`]: sample,
    /// control, the bus delay, the plant's period. `None` once |error| exceeded 10 rad or went
    /// non-finite (and from then on). [`Tracking::Ideal`] is the reference itself.
    pub fn step(&mut self, r: &AxisReference) -> Option<ServoSample> {
        let Some(ctrl) = self.ctrl.as_mut() else {
            return Some(ServoSample {
                position_rad: r.position_rad,
                velocity_radps: r.velocity_radps,
                command_nm: 0.0,
            });
        };
        let p = &mut self.plant;
        let e = p.position_rad() - r.position_rad;
        if self.diverged || !e.is_finite() || e.abs() > 10.0 {
            self.diverged = true;
            return None;
        }
        let (position_rad, velocity_radps) = (p.position_rad(), p.velocity_radps());
        let meas = AxisMeasurement {
            position_rad: p.position_measured_rad(),
            velocity_radps: p.velocity_estimate_radps(),
            command_applied: p.command_applied(),
            true_friction_nm: None,
        };
        let out = ctrl.step(&meas, r, DT_S);
        p.step(self.delay.push(out.command), DT_S);
        Some(ServoSample {
            position_rad,
            velocity_radps,
            command_nm: out.command,
        })
    }
}

/// Simulates one axis following `refs` (one per period) with `tracking` ([`AxisServo`]).
pub fn track_axis(plant: &AxisParams, refs: &[AxisReference], tracking: Tracking) -> AxisTrack {
    track_axis_with_nominal(plant, plant.friction, refs, tracking)
}

/// [`track_axis`] with the controllers commissioned on `nominal` friction
/// ([`AxisServo::with_nominal`]).
pub fn track_axis_with_nominal(
    plant: &AxisParams,
    nominal: crate::lugre::LuGreParams,
    refs: &[AxisReference],
    tracking: Tracking,
) -> AxisTrack {
    let start = refs.first().map_or(0.0, |r| r.position_rad);
    let mut servo = AxisServo::with_nominal(plant, nominal, tracking, start);
    let mut track = AxisTrack {
        position_rad: Vec::with_capacity(refs.len()),
        velocity_radps: Vec::with_capacity(refs.len()),
        command_nm: Vec::with_capacity(refs.len()),
        diverged: false,
    };
    for r in refs {
        let Some(s) = servo.step(r) else {
            track.diverged = true;
            break;
        };
        track.position_rad.push(s.position_rad);
        track.velocity_radps.push(s.velocity_radps);
        track.command_nm.push(s.command_nm);
    }
    track
}

/// The best integral rate from [`KI_GRID`] for one axis, PID with (`friction_ff`) or
/// without static friction feedforward: the lowest RMS tracking error over the measured
/// periods (a diverged run loses).
pub fn best_ki_per_s(
    plant: &AxisParams,
    refs: &[AxisReference],
    measured: Range<usize>,
    friction_ff: bool,
) -> f64 {
    best_ki_per_s_with_nominal(plant, plant.friction, refs, measured, friction_ff)
}

/// [`best_ki_per_s`] with `pid_ff`'s feedforward from `nominal` friction, not the plant's.
pub fn best_ki_per_s_with_nominal(
    plant: &AxisParams,
    nominal: crate::lugre::LuGreParams,
    refs: &[AxisReference],
    measured: Range<usize>,
    friction_ff: bool,
) -> f64 {
    let mut best = (f64::INFINITY, KI_GRID[0]);
    for &ki_per_s in KI_GRID.iter() {
        let tracking = if friction_ff {
            Tracking::PidFf { ki_per_s }
        } else {
            Tracking::Pid { ki_per_s }
        };
        let t = track_axis_with_nominal(plant, nominal, refs, tracking);
        let rms = if t.diverged {
            f64::INFINITY
        } else {
            let sum: f64 = measured
                .clone()
                .filter_map(|k| Some(t.position_rad.get(k)? - refs.get(k)?.position_rad))
                .map(|e| e * e)
                .sum();
            (sum / measured.len().max(1) as f64).sqrt()
        };
        if rms < best.0 {
            best = (rms, ki_per_s);
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::flow_wrapper::{FlowWrapper, Profile, Timing};

    fn steady(ppm: f64) -> (FlowWrapper, crate::motion::flow_wrapper::MasterRun) {
        let m = FlowWrapper::standard().unwrap();
        let timing = Timing {
            settle_s: 1.0,
            measure_s: 2.0,
        };
        let run = m.master_run(Profile::Steady { ppm }, timing).unwrap();
        (m, run)
    }

    #[test]
    fn ideal_tracking_is_the_reference_and_a_servo_is_not() {
        let (m, run) = steady(120.0);
        let refs = m.references(&run).unwrap();
        let ideal = track_axis(m.jaw_plant(), &refs.jaw, Tracking::Ideal);
        assert_eq!(ideal.position_rad.len(), refs.jaw.len());
        assert!(ideal.command_nm.iter().all(|&u| u == 0.0));
        for (p, r) in ideal.position_rad.iter().zip(&refs.jaw) {
            assert_eq!(*p, r.position_rad);
        }
        let servo = track_axis(m.jaw_plant(), &refs.jaw, Tracking::II);
        assert!(!servo.diverged);
        let k = run.measured.start;
        let e = servo.position_rad[k] - refs.jaw[k].position_rad;
        assert!(e != 0.0 && e.abs() < 0.05, "{e}");
        // The jaw's plant needs torque to follow its cam; the command stays within the drive.
        let peak = servo.command_nm.iter().fold(0.0f64, |a, u| a.max(u.abs()));
        assert!(peak > 1.0 && peak < m.jaw_plant().command_limit, "{peak}");
    }

    /// The uncompensated friction of the film roller (a constant torque at a constant speed)
    /// needs integral action: the grid does not pick 0 for the bare PID.
    #[test]
    fn the_grid_gives_the_bare_pid_integral_action() {
        let (m, run) = steady(120.0);
        let refs = m.references(&run).unwrap();
        let ki = best_ki_per_s(m.film_plant(), &refs.film, run.measured.clone(), false);
        assert!(KI_GRID.contains(&ki) && ki > 0.0, "{ki}");
    }

    #[test]
    fn the_integral_rate_is_reported() {
        let p = crate::motion::flow_wrapper::jaw_plant();
        assert_eq!(Tracking::Ideal.integral_rate_per_s(&p), None);
        assert_eq!(
            Tracking::Pid { ki_per_s: 20.0 }.integral_rate_per_s(&p),
            Some(20.0)
        );
        assert_eq!(
            Tracking::II.integral_rate_per_s(&p),
            Some(IiConfig::new(AxisModel::from(&p), p.friction, WN).integral_rate_per_s)
        );
    }
}
