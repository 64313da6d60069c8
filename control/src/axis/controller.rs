//! The common shape of the axis position controllers, and the baselines of design note
//! section 4: the PID at the loop bandwidth, the same PID plus static friction feedforward, and
//! the oracle. The adaptive I&I law is in [`crate::ii`].
//!
//! Every controller returns its command split into parts (feedback, reference feedforward,
//! friction compensation) and its friction estimate, like the paper's eq. 57-59 diagnostic view,
//! so the PLC, the logs and the tests can see them. All parts are in command units (N m for a
//! torque-mode drive, V for the SRV02) and add up to `unsaturated`.

use crate::lugre::LuGreParams;

/// What the controller knows of the plant: the `K0, m0, n0` of eq. 37 and the command limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisModel {
    pub k0: f64,
    pub m0: f64,
    pub n0: f64,
    pub command_limit: f64,
}

impl From<&crate::axis::AxisParams> for AxisModel {
    fn from(p: &crate::axis::AxisParams) -> AxisModel {
        AxisModel {
            k0: p.k0,
            m0: p.m0,
            n0: p.n0,
            command_limit: p.command_limit,
        }
    }
}

/// The sample a drive delivers at a SYNC.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisMeasurement {
    /// Encoder position (rad) (quantized).
    pub position_rad: f64,
    /// The drive's velocity estimate (rad/s).
    pub velocity_radps: f64,
    /// The command the drive applied over the period that just ended, after its saturation
    /// (torque actual value, CiA 402 0x6077). The adaptive law uses this, not what it asked for.
    pub command_applied: f64,
    /// The true friction torque (N m); filled only by simulations, read only by the oracle.
    pub true_friction_nm: Option<f64>,
}

/// Reference position, velocity and acceleration at the sample time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisReference {
    pub position_rad: f64,
    pub velocity_radps: f64,
    pub accel_radps2: f64,
}

/// A friction estimate: the parameters `theta = (sigma0, sigma1, sigma2)` and the torque.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrictionEstimate {
    pub sigma0: f64,
    pub sigma1: f64,
    pub sigma2: f64,
    /// Estimated bristle state `zhat` (rad) (0 for static models).
    pub bristle_rad: f64,
    /// Estimated friction torque (N m).
    pub friction_nm: f64,
}

/// One controller step's result.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControlOutput {
    /// The command to send, saturated at the model's limit.
    pub command: f64,
    /// The command before saturation, `feedback + feedforward + friction_comp`.
    pub unsaturated: f64,
    /// Feedback on the tracking error (and plant damping compensation from measured velocity).
    pub feedback: f64,
    /// Reference feedforward (model inverse on the reference).
    pub feedforward: f64,
    /// Friction compensation.
    pub friction_comp: f64,
    /// The controller's friction estimate, if it has one.
    pub estimate: Option<FrictionEstimate>,
}

impl ControlOutput {
    fn from_parts(
        feedback: f64,
        feedforward: f64,
        friction_comp: f64,
        limit: f64,
        estimate: Option<FrictionEstimate>,
    ) -> ControlOutput {
        let unsaturated = feedback + feedforward + friction_comp;
        ControlOutput {
            command: unsaturated.clamp(-limit, limit),
            unsaturated,
            feedback,
            feedforward,
            friction_comp,
            estimate,
        }
    }
}

/// A position controller stepped once per control period.
pub trait AxisController {
    /// One period: the sample taken at this SYNC, the reference at the same time, the period.
    fn step(
        &mut self,
        meas: &AxisMeasurement,
        reference: &AxisReference,
        dt_s: f64,
    ) -> ControlOutput;
}

/// PID at bandwidth `wn` (design note section 4 (a)), written in the `K0, m0` form so that it
/// is the same law in torque and voltage mode:
///
/// `u = K0^-1 * ( theta_d'' + m0*theta_d' - wn^2*(e + ki*integral e) - 2*wn*e' )`
///
/// i.e. `kp = J*wn^2`, `kd = 2*J*wn`, reference feedforward `J*theta_d'' + B*theta_d'` in torque
/// mode. `ki` is an integral rate (1/s) (the integral gain is `kp*ki`). The integrator stops while
/// the command saturates (conditional anti-windup). With `friction_ff` set it adds the static
/// Coulomb + viscous feedforward `Fc*sign(theta_d') + sigma2*theta_d'` with nominal parameters
/// (section 4 (b)).
#[derive(Debug, Clone)]
pub struct Pid {
    model: AxisModel,
    wn: f64,
    ki_per_s: f64,
    friction_ff: Option<LuGreParams>,
    integral: f64,
}

impl Pid {
    pub fn new(model: AxisModel, wn: f64, ki_per_s: f64) -> Pid {
        Pid {
            model,
            wn,
            ki_per_s,
            friction_ff: None,
            integral: 0.0,
        }
    }

    /// The same PID plus static friction feedforward with these nominal parameters.
    pub fn with_friction_ff(mut self, nominal: LuGreParams) -> Pid {
        self.friction_ff = Some(nominal);
        self
    }

    pub fn ki_per_s(&self) -> f64 {
        self.ki_per_s
    }
}

impl AxisController for Pid {
    fn step(&mut self, meas: &AxisMeasurement, r: &AxisReference, dt_s: f64) -> ControlOutput {
        let m = self.model;
        let e = meas.position_rad - r.position_rad;
        let de = meas.velocity_radps - r.velocity_radps;
        let w2 = self.wn * self.wn;
        let feedforward = (r.accel_radps2 + m.m0 * r.velocity_radps) / m.k0;
        let (friction_comp, estimate) = match &self.friction_ff {
            None => (0.0, None),
            Some(p) => {
                let f = p.coulomb_viscous_nm(r.velocity_radps);
                (
                    m.n0 * f / m.k0,
                    Some(FrictionEstimate {
                        sigma0: 0.0,
                        sigma1: 0.0,
                        sigma2: p.sigma2,
                        bristle_rad: 0.0,
                        friction_nm: f,
                    }),
                )
            }
        };
        let candidate = self.integral + e * dt_s;
        let fb = |i: f64| -(w2 * (e + self.ki_per_s * i) + 2.0 * self.wn * de) / m.k0;
        let trial = ControlOutput::from_parts(
            fb(candidate),
            feedforward,
            friction_comp,
            m.command_limit,
            estimate,
        );
        if trial.unsaturated.abs() <= m.command_limit {
            self.integral = candidate;
            trial
        } else {
            ControlOutput::from_parts(
                fb(self.integral),
                feedforward,
                friction_comp,
                m.command_limit,
                estimate,
            )
        }
    }
}

/// The oracle (design note section 4 (c)): the I&I tracking law with exact compensation of the
/// true friction torque (the true bristle state and parameters), the best any friction
/// compensator could do with the same feedback, sensors and delay. It reads
/// [`AxisMeasurement::true_friction_nm`]; when that is `None` it applies no compensation.
///
/// `u = K0^-1 * ( theta_d'' - lambda*e' - c*s + m0*x2 + n0*F_true )`
#[derive(Debug, Clone)]
pub struct Oracle {
    model: AxisModel,
    lambda: f64,
    c: f64,
}

impl Oracle {
    pub fn new(model: AxisModel, lambda: f64, c: f64) -> Oracle {
        Oracle { model, lambda, c }
    }
}

impl AxisController for Oracle {
    fn step(&mut self, meas: &AxisMeasurement, r: &AxisReference, _dt_s: f64) -> ControlOutput {
        let m = self.model;
        let (feedback, feedforward) = tracking_terms(&m, self.lambda, self.c, meas, r);
        // Without the truth (outside a simulation) the oracle degrades to the bare tracking law.
        let (friction_comp, estimate) = match meas.true_friction_nm {
            Some(f) => (
                m.n0 * f / m.k0,
                Some(FrictionEstimate {
                    friction_nm: f,
                    ..FrictionEstimate::default()
                }),
            ),
            None => (0.0, None),
        };
        ControlOutput::from_parts(
            feedback,
            feedforward,
            friction_comp,
            m.command_limit,
            estimate,
        )
    }
}

/// Feedback and feedforward of the corrected eq. 45:
/// `e = x1 - theta_d, e' = x2 - theta_d', s = e' + lambda*e`,
/// feedback `K0^-1*(-lambda*e' - c*s + m0*x2)`, feedforward `K0^-1*theta_d''`.
pub(crate) fn tracking_terms(
    m: &AxisModel,
    lambda: f64,
    c: f64,
    meas: &AxisMeasurement,
    r: &AxisReference,
) -> (f64, f64) {
    let e = meas.position_rad - r.position_rad;
    let de = meas.velocity_radps - r.velocity_radps;
    let s = de + lambda * e;
    let feedback = (-lambda * de - c * s + m.m0 * meas.velocity_radps) / m.k0;
    (feedback, r.accel_radps2 / m.k0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> AxisModel {
        AxisModel::from(&crate::axis::AxisParams::packaging_axis())
    }

    #[test]
    fn pid_parts_add_up_and_gains_are_j_wn() {
        let mut pid = Pid::new(model(), 30.0, 0.0);
        let meas = AxisMeasurement {
            position_rad: 0.01,
            ..Default::default()
        };
        let out = pid.step(&meas, &AxisReference::default(), 1e-3);
        // kp = J*wn^2 = 0.01*900 = 9 N m/rad
        assert!((out.feedback + 0.09).abs() < 1e-12);
        assert_eq!(
            out.unsaturated,
            out.feedback + out.feedforward + out.friction_comp
        );
    }

    #[test]
    fn pid_integrator_stops_in_saturation() {
        let mut pid = Pid::new(model(), 30.0, 50.0);
        let meas = AxisMeasurement {
            position_rad: 1.0,
            ..Default::default()
        };
        for _ in 0..100 {
            let out = pid.step(&meas, &AxisReference::default(), 1e-3);
            assert_eq!(out.command, -6.0);
        }
        assert_eq!(pid.integral, 0.0);
    }

    #[test]
    fn oracle_compensates_exactly_the_true_friction() {
        let mut o = Oracle::new(model(), 30.0, 30.0);
        let meas = AxisMeasurement {
            true_friction_nm: Some(0.37),
            ..Default::default()
        };
        let out = o.step(&meas, &AxisReference::default(), 1e-3);
        assert!((out.friction_comp - 0.37).abs() < 1e-12);
        let out = o.step(&AxisMeasurement::default(), &AxisReference::default(), 1e-3);
        assert_eq!((out.friction_comp, out.estimate), (0.0, None));
    }

    #[test]
    fn pid_ff_adds_coulomb_viscous() {
        let nominal = LuGreParams::PACKAGING_AXIS;
        let mut pid = Pid::new(model(), 30.0, 0.0).with_friction_ff(nominal);
        let r = AxisReference {
            velocity_radps: -0.1,
            ..Default::default()
        };
        let out = pid.step(&AxisMeasurement::default(), &r, 1e-3);
        assert!((out.friction_comp - (-0.30 - 0.002)).abs() < 1e-12);
    }
}
