//! The two-joint arm plant (control-design note section 5; paper section 3, Figure 5).
//!
//! Dynamics `M(q) q'' + C(q, q') q' + G(q) + d = tau`, where `d` is an external disturbance torque
//! (the note's `d = 2 + 3|e| + 6|e'|`, supplied by the scenario). Integrated with classical RK4 and
//! a zero-order hold on `tau` over each control period, subdivided into substeps.

use nalgebra::{Matrix2, Vector2};

/// The arm's inertial and gravity parameters (note section 5, the common textbook example).
///
/// `M(q) = [v + q01 + 2 q02 cos q2, q01 + q02 cos q2; q01 + q02 cos q2, q01]`,
/// `C(q, q') = [-q02 q2' sin q2, -q02 (q1' + q2') sin q2; q02 q1' sin q2, 0]`,
/// `G(q) = [g1 g cos q1 + g2 g cos(q1 + q2); g2 g cos(q1 + q2)]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmParams {
    /// `v` [kg m^2].
    pub v_kgm2: f64,
    /// `q01` [kg m^2].
    pub q01_kgm2: f64,
    /// `q02` [kg m^2].
    pub q02_kgm2: f64,
    /// Gravity coefficient of joint 1's own link, `15` in the note [kg m].
    pub g1_kgm: f64,
    /// Gravity coefficient of the outer link, `8.75` in the note [kg m].
    pub g2_kgm: f64,
    /// Gravitational acceleration [m/s^2].
    pub g_m_s2: f64,
}

impl Default for ArmParams {
    /// The note's values: v 13.33, q01 8.98, q02 8.75, g 9.8.
    fn default() -> Self {
        Self {
            v_kgm2: 13.33,
            q01_kgm2: 8.98,
            q02_kgm2: 8.75,
            g1_kgm: 15.0,
            g2_kgm: 8.75,
            g_m_s2: 9.8,
        }
    }
}

impl ArmParams {
    /// Every term of M, C and G multiplied by `factor` (the note's model error: the controller's
    /// M0, C0, G0 are `0.8` times the true ones).
    pub fn scaled(&self, factor: f64) -> Self {
        Self {
            v_kgm2: self.v_kgm2 * factor,
            q01_kgm2: self.q01_kgm2 * factor,
            q02_kgm2: self.q02_kgm2 * factor,
            g1_kgm: self.g1_kgm * factor,
            g2_kgm: self.g2_kgm * factor,
            g_m_s2: self.g_m_s2,
        }
    }

    /// Inertia matrix `M(q)` [kg m^2].
    pub fn mass_matrix(&self, q_rad: &Vector2<f64>) -> Matrix2<f64> {
        let c2 = q_rad[1].cos();
        let m12 = self.q01_kgm2 + self.q02_kgm2 * c2;
        Matrix2::new(
            self.v_kgm2 + self.q01_kgm2 + 2.0 * self.q02_kgm2 * c2,
            m12,
            m12,
            self.q01_kgm2,
        )
    }

    /// Coriolis/centripetal matrix `C(q, q')` [kg m^2/s], such that the torque is `C q'`.
    pub fn coriolis_matrix(&self, q_rad: &Vector2<f64>, qdot_rad_s: &Vector2<f64>) -> Matrix2<f64> {
        let s2 = q_rad[1].sin();
        let h = self.q02_kgm2 * s2;
        Matrix2::new(
            -h * qdot_rad_s[1],
            -h * (qdot_rad_s[0] + qdot_rad_s[1]),
            h * qdot_rad_s[0],
            0.0,
        )
    }

    /// Gravity torque `G(q)` [N m].
    pub fn gravity_nm(&self, q_rad: &Vector2<f64>) -> Vector2<f64> {
        let c12 = (q_rad[0] + q_rad[1]).cos();
        let g = self.g_m_s2;
        Vector2::new(
            self.g1_kgm * g * q_rad[0].cos() + self.g2_kgm * g * c12,
            self.g2_kgm * g * c12,
        )
    }

    /// Joint accelerations `q'' = M^-1 (tau - C q' - G - d)` [rad/s^2].
    ///
    /// # Panics
    /// If `M(q)` is singular, which cannot happen for physical parameters (it is positive
    /// definite for every `q` when `v > q02^2/q01 - q01 + 2 q02`, true for the note's values).
    pub fn acceleration_rad_s2(
        &self,
        state: &ArmState,
        tau_nm: &Vector2<f64>,
        disturbance_nm: &Vector2<f64>,
    ) -> Vector2<f64> {
        let m = self.mass_matrix(&state.q_rad);
        let rhs = tau_nm
            - self.coriolis_matrix(&state.q_rad, &state.qdot_rad_s) * state.qdot_rad_s
            - self.gravity_nm(&state.q_rad)
            - disturbance_nm;
        m.cholesky()
            .expect("M(q) is positive definite for physical parameters")
            .solve(&rhs)
    }
}

/// Joint positions and velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    pub q_rad: Vector2<f64>,
    pub qdot_rad_s: Vector2<f64>,
}

/// The simulated arm: true parameters, state and time.
#[derive(Debug, Clone)]
pub struct ArmPlant {
    pub params: ArmParams,
    pub state: ArmState,
    /// Simulated time [s].
    pub t_s: f64,
    /// RK4 substeps per call to [`ArmPlant::step`].
    pub substeps: usize,
}

impl ArmPlant {
    pub fn new(params: ArmParams, state: ArmState, substeps: usize) -> Self {
        Self {
            params,
            state,
            t_s: 0.0,
            substeps: substeps.max(1),
        }
    }

    /// Advances by `dt_s` with `tau_nm` held constant (zero-order hold), using `substeps` RK4
    /// steps. `disturbance_nm(t, state)` is evaluated at every RK4 stage, so a disturbance that
    /// depends on the state (the note's `2 + 3|e| + 6|e'|`) is integrated consistently.
    pub fn step<F>(&mut self, tau_nm: &Vector2<f64>, dt_s: f64, disturbance_nm: F)
    where
        F: Fn(f64, &ArmState) -> Vector2<f64>,
    {
        self.step_with(dt_s, |_, _| *tau_nm, disturbance_nm);
    }

    /// Advances by `dt_s` with a torque that is a function of time and state, evaluated at every
    /// RK4 stage (a continuous-time controller; used to separate the controller's own accuracy
    /// from the effect of sampling).
    pub fn step_with<T, F>(&mut self, dt_s: f64, torque_nm: T, disturbance_nm: F)
    where
        T: Fn(f64, &ArmState) -> Vector2<f64>,
        F: Fn(f64, &ArmState) -> Vector2<f64>,
    {
        let h = dt_s / self.substeps as f64;
        let p = self.params;
        let deriv = |t: f64, s: &ArmState| -> (Vector2<f64>, Vector2<f64>) {
            let d = disturbance_nm(t, s);
            let tau = torque_nm(t, s);
            (s.qdot_rad_s, p.acceleration_rad_s2(s, &tau, &d))
        };
        let add = |s: &ArmState, k: &(Vector2<f64>, Vector2<f64>), f: f64| ArmState {
            q_rad: s.q_rad + k.0 * f,
            qdot_rad_s: s.qdot_rad_s + k.1 * f,
        };
        let t0 = self.t_s;
        for i in 0..self.substeps {
            let s = self.state;
            let t = t0 + i as f64 * h;
            let k1 = deriv(t, &s);
            let k2 = deriv(t + 0.5 * h, &add(&s, &k1, 0.5 * h));
            let k3 = deriv(t + 0.5 * h, &add(&s, &k2, 0.5 * h));
            let k4 = deriv(t + h, &add(&s, &k3, h));
            self.state = ArmState {
                q_rad: s.q_rad + (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0) * (h / 6.0),
                qdot_rad_s: s.qdot_rad_s + (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1) * (h / 6.0),
            };
        }
        self.t_s = t0 + dt_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// M(q) is symmetric positive definite over the whole workspace (q2 enters only through
    /// cos q2, so one revolution of q2 covers every configuration; q1 is swept too for honesty).
    #[test]
    fn mass_matrix_is_symmetric_positive_definite_over_workspace() {
        for p in [ArmParams::default(), ArmParams::default().scaled(0.8)] {
            let mut min_eig = f64::INFINITY;
            for i in 0..=72 {
                for j in 0..=72 {
                    let q = Vector2::new(
                        -std::f64::consts::PI + i as f64 * std::f64::consts::TAU / 72.0,
                        -std::f64::consts::PI + j as f64 * std::f64::consts::TAU / 72.0,
                    );
                    let m = p.mass_matrix(&q);
                    assert_eq!(m[(0, 1)], m[(1, 0)]);
                    let eig = m.symmetric_eigenvalues();
                    min_eig = min_eig.min(eig.min());
                }
            }
            assert!(min_eig > 0.5, "smallest eigenvalue of M {min_eig}");
        }
    }

    /// Passivity property of this C: `M' - 2C` is skew-symmetric, which checks C against M.
    #[test]
    fn m_dot_minus_two_c_is_skew_symmetric() {
        let p = ArmParams::default();
        let q = Vector2::new(0.7, -1.1);
        let qd = Vector2::new(0.4, -0.9);
        let eps = 1e-6;
        let m_dot = (p.mass_matrix(&(q + qd * eps)) - p.mass_matrix(&(q - qd * eps))) / (2.0 * eps);
        let n = m_dot - 2.0 * p.coriolis_matrix(&q, &qd);
        assert!((n + n.transpose()).norm() < 1e-6, "{n}");
    }

    /// Without torque, gravity or disturbance the arm conserves kinetic energy; RK4 at the
    /// scenario's substep keeps it to a tight tolerance over 2 s of free motion.
    #[test]
    fn free_motion_conserves_energy() {
        let p = ArmParams {
            g_m_s2: 0.0,
            ..ArmParams::default()
        };
        let s0 = ArmState {
            q_rad: Vector2::new(0.3, 0.5),
            qdot_rad_s: Vector2::new(1.0, -2.0),
        };
        let energy =
            |s: &ArmState| 0.5 * s.qdot_rad_s.dot(&(p.mass_matrix(&s.q_rad) * s.qdot_rad_s));
        let e0 = energy(&s0);
        let mut plant = ArmPlant::new(p, s0, 10);
        for _ in 0..2000 {
            plant.step(&Vector2::zeros(), 1e-3, |_, _| Vector2::zeros());
        }
        let e1 = energy(&plant.state);
        assert!(((e1 - e0) / e0).abs() < 1e-9, "energy {e0} -> {e1}");
    }
}
