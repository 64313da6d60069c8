//! Computed-torque control of the arm, alone (the paper's "example") and compounded with the RBF
//! network (note section 5; paper section 3, Figures 5-8).
//!
//! Sign convention: `e = q - qd`, so with an exact model the closed loop is
//! `e'' + kv e' + kp e = 0`, i.e. `x' = A x` with `x = (e, e')`, `A = [0 I; -kp I -kv I]`.

use nalgebra::{Matrix2, Matrix4, SMatrix, Vector2, Vector4};

use super::lyapunov::{solve_continuous_lyapunov, LyapunovError};
use super::plant::{ArmParams, ArmState};
use super::rbf::{Hidden, RbfNetwork, Weights};

/// Desired joint trajectory at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointReference {
    pub q_rad: Vector2<f64>,
    pub qdot_rad_s: Vector2<f64>,
    pub qddot_rad_s2: Vector2<f64>,
}

/// The parts of a computed-torque command, for logging and tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CtOutput {
    /// Total joint torque command [N m].
    pub tau_nm: Vector2<f64>,
    /// Position error `e = q - qd` [rad].
    pub e_rad: Vector2<f64>,
    /// Velocity error `e' = q' - qd'` [rad/s].
    pub edot_rad_s: Vector2<f64>,
    /// Commanded acceleration `qd'' - kv e' - kp e` [rad/s^2].
    pub accel_cmd_rad_s2: Vector2<f64>,
    /// Network estimate `fhat` of the model error in acceleration units [rad/s^2] (zero for `ct`).
    pub fhat_rad_s2: Vector2<f64>,
    /// Network compensation torque `-M0 fhat` [N m] (zero for `ct`).
    pub tau_rbf_nm: Vector2<f64>,
}

/// Computed torque with the nominal model: `tau = M0 (qd'' - kv e' - kp e) + C0 q' + G0`.
#[derive(Debug, Clone, PartialEq)]
pub struct ComputedTorque {
    /// The controller's model (M0, C0, G0).
    pub model: ArmParams,
    /// Position gain [1/s^2].
    pub kp: f64,
    /// Velocity gain [1/s].
    pub kv: f64,
}

impl ComputedTorque {
    /// The paper's example gains kp 9, kv 6 (a double closed-loop pole at -3 rad/s).
    pub fn paper(model: ArmParams) -> Self {
        Self {
            model,
            kp: 9.0,
            kv: 6.0,
        }
    }

    /// The error-system matrix `A = [0 I; -kp I -kv I]`.
    pub fn error_system(&self) -> Matrix4<f64> {
        let mut a = Matrix4::zeros();
        a.fixed_view_mut::<2, 2>(0, 2)
            .copy_from(&Matrix2::identity());
        a.fixed_view_mut::<2, 2>(2, 0)
            .copy_from(&(Matrix2::identity() * -self.kp));
        a.fixed_view_mut::<2, 2>(2, 2)
            .copy_from(&(Matrix2::identity() * -self.kv));
        a
    }

    /// The command for state `s` and reference `r`, with an extra acceleration-level
    /// compensation `fhat` subtracted: `tau = M0 (qd'' - kv e' - kp e - fhat) + C0 q' + G0`.
    pub fn command_with(&self, s: &ArmState, r: &JointReference, fhat: Vector2<f64>) -> CtOutput {
        let e = s.q_rad - r.q_rad;
        let edot = s.qdot_rad_s - r.qdot_rad_s;
        let accel = r.qddot_rad_s2 - edot * self.kv - e * self.kp;
        let m0 = self.model.mass_matrix(&s.q_rad);
        let tau_rbf = -(m0 * fhat);
        let tau = m0 * accel
            + self.model.coriolis_matrix(&s.q_rad, &s.qdot_rad_s) * s.qdot_rad_s
            + self.model.gravity_nm(&s.q_rad)
            + tau_rbf;
        CtOutput {
            tau_nm: tau,
            e_rad: e,
            edot_rad_s: edot,
            accel_cmd_rad_s2: accel,
            fhat_rad_s2: fhat,
            tau_rbf_nm: tau_rbf,
        }
    }

    /// The baseline command (no network).
    pub fn command(&self, s: &ArmState, r: &JointReference) -> CtOutput {
        self.command_with(s, r, Vector2::zeros())
    }
}

/// How the weight law is kept bounded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeightBound {
    /// No bound (pure gradient law; for comparison only).
    None,
    /// Sigma-modification `W' = gamma (h x^T P B - sigma W)` (Ioannou): a leak that bounds `W`
    /// for any bounded `x`, at the price of a small bias.
    Sigma(f64),
}

/// Computed torque compounded with the RBF network (note section 5):
/// `tau = M0 (qd'' - kv e' - kp e) + C0 q' + G0 - M0 fhat`, `fhat = W^T h(x)`,
/// `W' = gamma_w (h x^T P B - sigma W)`, `B = [0; I]`, `A^T P + P A = -Q`.
///
/// Why this law: the closed loop is `x' = A x + B (f - fhat)` with
/// `f = M0^-1 ((M0 - M) q'' + (C0 - C) q' + G0 - G - d)`; with `f = W*^T h + eps` and
/// `V = x^T P x / 2 + tr(W~^T W~) / (2 gamma_w)` the gradient law cancels the cross term.
#[derive(Debug, Clone, PartialEq)]
pub struct CtRbf {
    pub ct: ComputedTorque,
    pub net: RbfNetwork,
    /// `P B`, 4x2, from the solved Lyapunov matrix.
    pub pb: SMatrix<f64, 4, 2>,
    /// Learning rate `gamma_w`.
    pub gamma_w: f64,
    pub bound: WeightBound,
}

impl CtRbf {
    /// Builds the controller, solving `A^T P + P A = -q_lyap I` for the gains of `ct`.
    pub fn new(
        ct: ComputedTorque,
        net: RbfNetwork,
        q_lyap: f64,
        gamma_w: f64,
        bound: WeightBound,
    ) -> Result<Self, LyapunovError> {
        let p = solve_continuous_lyapunov(&ct.error_system(), &(Matrix4::identity() * q_lyap))?;
        let mut b = SMatrix::<f64, 4, 2>::zeros();
        b.fixed_view_mut::<2, 2>(2, 0)
            .copy_from(&Matrix2::identity());
        Ok(Self {
            ct,
            net,
            pb: p * b,
            gamma_w,
            bound,
        })
    }

    /// The note's settings: Q = 50 I, gamma_w 20, 5 centres over [-2, 2], width 3, with
    /// sigma-modification `sigma = 0.002` (see the arm module doc for the choice).
    pub fn paper(model: ArmParams) -> Self {
        Self::new(
            ComputedTorque::paper(model),
            RbfNetwork::paper(),
            50.0,
            20.0,
            WeightBound::Sigma(0.002),
        )
        .expect("A is Hurwitz for kp, kv > 0")
    }

    /// One control period: computes the command with the current weights, then integrates the
    /// weight law over `dt_s` (forward Euler, the law's rate is far below 1/dt).
    pub fn step(&mut self, s: &ArmState, r: &JointReference, dt_s: f64) -> CtOutput {
        let e = s.q_rad - r.q_rad;
        let edot = s.qdot_rad_s - r.qdot_rad_s;
        let x = Vector4::new(e[0], e[1], edot[0], edot[1]);
        let h: Hidden = self.net.hidden(&x);
        let fhat = self.net.output(&h);
        let out = self.ct.command_with(s, r, fhat);
        let grad: Weights = h * (x.transpose() * self.pb);
        let leak = match self.bound {
            WeightBound::None => Weights::zeros(),
            WeightBound::Sigma(sigma) => self.net.weights * sigma,
        };
        self.net.weights += (grad - leak) * (self.gamma_w * dt_s);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn held_error_weight_norms(bound: WeightBound) -> (f64, f64) {
        let model = ArmParams::default().scaled(0.8);
        let mut c = CtRbf::new(
            ComputedTorque::paper(model),
            RbfNetwork::paper(),
            50.0,
            20.0,
            bound,
        )
        .unwrap();
        let r = JointReference {
            q_rad: Vector2::new(1.0, 1.0),
            qdot_rad_s: Vector2::zeros(),
            qddot_rad_s2: Vector2::zeros(),
        };
        // An error the network is never allowed to remove (the state is held): the pure
        // gradient law integrates it for ever, the classic parameter drift.
        let s = ArmState {
            q_rad: Vector2::new(1.05, 0.97),
            qdot_rad_s: Vector2::new(0.01, 0.0),
        };
        let mut at_500 = 0.0;
        for k in 0..100_000 {
            c.step(&s, &r, 0.01);
            if k == 49_999 {
                at_500 = c.net.weights.norm();
            }
        }
        (at_500, c.net.weights.norm())
    }

    /// Sigma-modification bounds the weights where the pure gradient law drifts: under a
    /// persistent error, |W| grows linearly without the leak and settles at
    /// `|h x^T P B| / sigma` with it.
    #[test]
    fn sigma_modification_stops_parameter_drift() {
        let (free_500, free_1000) = held_error_weight_norms(WeightBound::None);
        assert!(
            (free_1000 / free_500 - 2.0).abs() < 1e-6,
            "{free_500} {free_1000}"
        );
        let (sig_500, sig_1000) = held_error_weight_norms(WeightBound::Sigma(0.002));
        assert!(sig_1000 < 0.5 * free_1000);
        assert!(
            (sig_1000 - sig_500).abs() < 0.01 * sig_1000,
            "{sig_500} {sig_1000}"
        );
    }

    /// The compound law's sign: with the network output fixed at the true model error `f`,
    /// the closed loop is the exact linear error system (`tau = baseline - M0 fhat`,
    /// `e'' + kv e' + kp e = f - fhat`).
    #[test]
    fn network_compensation_enters_with_the_derived_sign() {
        let truth = ArmParams::default();
        let model = truth.scaled(0.8);
        let ct = ComputedTorque::paper(model);
        let s = ArmState {
            q_rad: Vector2::new(0.8, 1.2),
            qdot_rad_s: Vector2::new(0.3, -0.2),
        };
        let r = JointReference {
            q_rad: Vector2::new(0.9, 1.1),
            qdot_rad_s: Vector2::new(0.1, 0.0),
            qddot_rad_s2: Vector2::new(0.2, -0.1),
        };
        let fhat = Vector2::new(0.7, -1.3);
        let out = ct.command_with(&s, &r, fhat);
        let qdd = truth.acceleration_rad_s2(&s, &out.tau_nm, &Vector2::zeros());
        let e_dd = qdd - r.qddot_rad_s2;
        let residual = e_dd + out.edot_rad_s * ct.kv + out.e_rad * ct.kp;
        // f = M0^-1 ((M0 - M) q'' + (C0 - C) q' + G0 - G)
        let m0 = model.mass_matrix(&s.q_rad);
        let f = m0.cholesky().unwrap().solve(
            &((m0 - truth.mass_matrix(&s.q_rad)) * qdd
                + (model.coriolis_matrix(&s.q_rad, &s.qdot_rad_s)
                    - truth.coriolis_matrix(&s.q_rad, &s.qdot_rad_s))
                    * s.qdot_rad_s
                + model.gravity_nm(&s.q_rad)
                - truth.gravity_nm(&s.q_rad)),
        );
        assert!(
            (residual - (f - fhat)).amax() < 1e-9,
            "{residual} vs {}",
            f - fhat
        );
    }
}
