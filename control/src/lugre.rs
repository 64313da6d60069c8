//! LuGre friction (design note section 2; the friction term of the paper's eq. 37).
//!
//! ```text
//! z' = v - sigma0*|v|*z/g(v),   g(v) = Fc + (Fs - Fc)*exp(-(v/vs)^2)
//! F  = sigma0*z + sigma1*z' + sigma2*v
//! ```
//!
//! The bristle state `z` is stiff (rate `sigma0*|v|/g(v)`), so it is advanced with the exact
//! exponential solution for a velocity held constant over the step ([`LuGreParams::bristle_step`]),
//! never with explicit Euler at the control rate.
//!
//! Passivity: the classic condition `sigma2 > sigma1*(Fs - Fc)/Fc` is *not* met by the presets
//! (as in most identified drives). We keep `sigma1` constant by default, because that is the model
//! structure the adaptive law of section 3 assumes (`theta = (sigma0, sigma1, sigma2)`); the
//! standard remedy `sigma1*exp(-(v/vd)^2)` is available through [`LuGreParams::sigma1_decay_radps`]
//! for studies of model mismatch.

/// LuGre parameters. Forces are torques (N m) on a rotary axis, velocities (rad/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LuGreParams {
    /// Coulomb level `Fc` (N m).
    pub fc_nm: f64,
    /// Static (breakaway) level `Fs` (N m).
    pub fs_nm: f64,
    /// Stribeck velocity `vs` (rad/s).
    pub vs_radps: f64,
    /// Bristle stiffness `sigma0` (N m/rad).
    pub sigma0: f64,
    /// Bristle damping `sigma1` (N m s/rad).
    pub sigma1: f64,
    /// Viscous coefficient `sigma2` (N m s/rad).
    pub sigma2: f64,
    /// If set, the bristle damping is `sigma1*exp(-(v/vd)^2)` with this `vd` (rad/s) (the passivity
    /// remedy of design note section 2). `None`: constant `sigma1` (default).
    pub sigma1_decay_radps: Option<f64>,
}

impl LuGreParams {
    /// The default packaging-axis preset of design note section 1.
    pub const PACKAGING_AXIS: LuGreParams = LuGreParams {
        fc_nm: 0.30,
        fs_nm: 0.45,
        vs_radps: 0.02,
        sigma0: 300.0,
        sigma1: 1.5,
        sigma2: 0.02,
        sigma1_decay_radps: None,
    };

    /// Load-side friction of a Quanser SRV02 (high gear). The design note gives no LuGre numbers
    /// for it; these are plausible values of our choosing: `Fc` 0.03 N m is about 0.23 V of
    /// motor voltage (the dead zone one sees on an SRV02), `sigma0` puts the presliding range
    /// at 1 mrad, `sigma1` is near critical damping of the bristle mode `sqrt(sigma0*Jeq)`.
    pub const SRV02: LuGreParams = LuGreParams {
        fc_nm: 0.03,
        fs_nm: 0.045,
        vs_radps: 0.05,
        sigma0: 30.0,
        sigma1: 0.2,
        sigma2: 0.002,
        sigma1_decay_radps: None,
    };

    /// Stribeck curve `g(v) = Fc + (Fs - Fc)*exp(-(v/vs)^2)` (N m).
    #[inline]
    pub fn g(&self, v_radps: f64) -> f64 {
        let r = v_radps / self.vs_radps;
        self.fc_nm + (self.fs_nm - self.fc_nm) * (-r * r).exp()
    }

    /// The bristle damping at this velocity (constant `sigma1` unless a decay is configured).
    #[inline]
    pub fn sigma1_at(&self, v_radps: f64) -> f64 {
        match self.sigma1_decay_radps {
            None => self.sigma1,
            Some(vd) => {
                let r = v_radps / vd;
                self.sigma1 * (-r * r).exp()
            }
        }
    }

    /// Bristle rate `z' = v - sigma0*|v|*z/g(v)` (rad/s).
    #[inline]
    pub fn bristle_rate(&self, z_rad: f64, v_radps: f64) -> f64 {
        v_radps - self.sigma0 * v_radps.abs() * z_rad / self.g(v_radps)
    }

    /// Exact bristle update over `h_s` for a velocity held constant (design note section 2):
    /// `z+ = zss + (z - zss)*exp(-h*sigma0*|v|/g(v))`, `zss = sign(v)*g(v)/sigma0`; `z` is
    /// unchanged at `v = 0`.
    #[inline]
    pub fn bristle_step(&self, z_rad: f64, v_radps: f64, h_s: f64) -> f64 {
        if v_radps == 0.0 {
            return z_rad;
        }
        let g = self.g(v_radps);
        let zss = v_radps.signum() * g / self.sigma0;
        zss + (z_rad - zss) * (-h_s * self.sigma0 * v_radps.abs() / g).exp()
    }

    /// Friction torque `F = sigma0*z + sigma1*z' + sigma2*v` (N m) for a bristle state and velocity.
    #[inline]
    pub fn friction_nm(&self, z_rad: f64, v_radps: f64) -> f64 {
        self.sigma0 * z_rad
            + self.sigma1_at(v_radps) * self.bristle_rate(z_rad, v_radps)
            + self.sigma2 * v_radps
    }

    /// Steady-state friction at constant velocity: `g(v)*sign(v) + sigma2*v` (N m).
    pub fn steady_state_nm(&self, v_radps: f64) -> f64 {
        if v_radps == 0.0 {
            return 0.0;
        }
        self.g(v_radps) * v_radps.signum() + self.sigma2 * v_radps
    }

    /// Static (Coulomb + viscous) friction model with these parameters, as a drive's friction
    /// table or LinuxCNC's feedforward terms would give: `Fc*sign(v) + sigma2*v` (N m).
    pub fn coulomb_viscous_nm(&self, v_radps: f64) -> f64 {
        let sign = if v_radps > 0.0 {
            1.0
        } else if v_radps < 0.0 {
            -1.0
        } else {
            0.0
        };
        self.fc_nm * sign + self.sigma2 * v_radps
    }

    /// `H(v) = integral_0^v |xi|/g(xi) dxi` (design note section 3, used by `beta`), in closed
    /// form: with `w = xi^2`, `integral dw / (a + b*exp(-w/c)) = (w + c*ln(a + b*exp(-w/c)))/a`,
    /// so `H(v) = sign(v)/(2 Fc) * (v^2 + vs^2 * ln(g(v)/Fs))`.
    #[inline]
    pub fn h_integral(&self, v_radps: f64) -> f64 {
        let v2 = v_radps * v_radps;
        let vs2 = self.vs_radps * self.vs_radps;
        let mag = (v2 + vs2 * (self.g(v_radps) / self.fs_nm).ln()) / (2.0 * self.fc_nm);
        if v_radps < 0.0 {
            -mag
        } else {
            mag
        }
    }

    /// Mean of `|xi|/g(xi)` over `[v0, v1]`, that is `(H(v1) - H(v0))/(v1 - v0)`, falling back to
    /// the midpoint value when the interval is too short for the difference to be accurate.
    #[inline]
    pub fn mean_abs_over_g(&self, v0_radps: f64, v1_radps: f64) -> f64 {
        let dv = v1_radps - v0_radps;
        let scale = v0_radps.abs() + v1_radps.abs() + self.vs_radps;
        if dv.abs() <= 1e-7 * scale {
            let vm = 0.5 * (v0_radps + v1_radps);
            vm.abs() / self.g(vm)
        } else {
            (self.h_integral(v1_radps) - self.h_integral(v0_radps)) / dv
        }
    }

    /// These parameters with `Fc` and `Fs` scaled (friction drift, design note section 2).
    pub fn with_levels_scaled(&self, factor: f64) -> LuGreParams {
        LuGreParams {
            fc_nm: self.fc_nm * factor,
            fs_nm: self.fs_nm * factor,
            ..*self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: LuGreParams = LuGreParams::PACKAGING_AXIS;

    /// At constant velocity the bristle settles at zss and F equals g(v) sign(v) + sigma2 v.
    #[test]
    fn steady_state_is_stribeck_plus_viscous() {
        for &v in &[-1.0, -0.05, -0.01, 0.003, 0.02, 0.1, 2.0] {
            let mut z = 0.0;
            for _ in 0..200_000 {
                z = P.bristle_step(z, v, 1e-4);
            }
            let f = P.friction_nm(z, v);
            let want = P.g(v) * f64::signum(v) + P.sigma2 * v;
            assert!((f - want).abs() < 1e-9, "v {v}: F {f} want {want}");
            assert!((P.steady_state_nm(v) - want).abs() < 1e-15);
        }
    }

    /// The exponential update over 50 us matches explicit Euler at 1 us (the reference).
    #[test]
    fn exponential_update_matches_fine_explicit_reference() {
        for &(v, z0) in &[(0.3, -1.5e-3), (-0.05, 1.0e-3), (0.01, 0.0), (2.0, 0.0)] {
            let mut z_exact = z0;
            let mut z_ref = z0;
            for _ in 0..40 {
                z_exact = P.bristle_step(z_exact, v, 50e-6);
                for _ in 0..50 {
                    z_ref += 1e-6 * P.bristle_rate(z_ref, v);
                }
                let tol = 1e-3 * (P.fs_nm / P.sigma0);
                assert!(
                    (z_exact - z_ref).abs() < tol,
                    "v {v}: exact {z_exact} ref {z_ref}"
                );
            }
        }
        assert_eq!(P.bristle_step(7e-4, 0.0, 1e-3), 7e-4);
    }

    /// Explicit Euler at the 1 kHz control rate diverges at moderate speed: why we do not use it.
    #[test]
    fn explicit_euler_at_control_rate_is_unstable() {
        let v = 3.0; // bristle rate sigma0*|v|/g = 3000/s, three times 1/h
        let (mut z, mut worst) = (0.0f64, 0.0f64);
        for _ in 0..20 {
            z += 1e-3 * P.bristle_rate(z, v);
            worst = worst.max(z.abs());
        }
        assert!(worst > 10.0 * P.fs_nm / P.sigma0);
    }

    #[test]
    fn h_integral_matches_quadrature() {
        for &v in &[-0.5, -0.02, 0.0, 0.001, 0.015, 0.04, 0.3, 3.0] {
            let n = 20_000;
            let h = v / n as f64;
            let mut s = 0.0;
            for i in 0..n {
                let xi = (i as f64 + 0.5) * h;
                s += xi.abs() / P.g(xi) * h;
            }
            let got = P.h_integral(v);
            assert!(
                (got - s).abs() <= 1e-7 * s.abs().max(1e-12),
                "v {v}: {got} vs {s}"
            );
        }
    }

    #[test]
    fn mean_abs_over_g_is_continuous_at_short_intervals() {
        let a = P.mean_abs_over_g(0.01, 0.01 + 1e-12);
        let b = P.mean_abs_over_g(0.01, 0.01 + 1e-5);
        assert!((a - 0.01 / P.g(0.01)).abs() < 1e-9);
        assert!((a - b).abs() < 1e-3 * a);
    }
}
