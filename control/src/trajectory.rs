//! Reference trajectories: a jerk-, acceleration- and velocity-limited point-to-point move that
//! reaches its target exactly, and the benchmark references of design note section 4.

use crate::axis::AxisReference;
use std::f64::consts::PI;

/// A time-optimal rest-to-rest move with jerk, acceleration and velocity limits (the classic
/// seven-segment S-curve: jerk `+j, 0, -j, 0, -j, 0, +j`). Segments shrink when a limit is not
/// reached; at and after the end time the reference is exactly the target.
#[derive(Debug, Clone, PartialEq)]
pub struct PointToPoint {
    start_rad: f64,
    target_rad: f64,
    t0_s: f64,
    sign: f64,
    jerk: f64,
    /// Segment durations (s).
    durations: [f64; 7],
    /// State `(p, v, a)` at the start of each segment, relative to the start, for a positive move.
    knots: [(f64, f64, f64); 7],
    duration_s: f64,
}

/// Limits of a move. All must be positive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimits {
    pub velocity_radps: f64,
    pub accel_radps2: f64,
    pub jerk_radps3: f64,
}

impl PointToPoint {
    /// A move from `start_rad` at rest to `target_rad` at rest, starting at `t0_s`.
    pub fn new(start_rad: f64, target_rad: f64, t0_s: f64, lim: MotionLimits) -> PointToPoint {
        assert!(
            lim.velocity_radps > 0.0 && lim.accel_radps2 > 0.0 && lim.jerk_radps3 > 0.0,
            "motion limits must be positive"
        );
        let d = (target_rad - start_rad).abs();
        let (vmax, amax, j) = (lim.velocity_radps, lim.accel_radps2, lim.jerk_radps3);
        // Peak velocity reachable over distance d: accel phase with (tj, ta) gives distance vp*ta.
        let accel_phase = |vp: f64| -> (f64, f64) {
            // returns (jerk time, constant-accel time) to reach vp from rest
            if vp * j >= amax * amax {
                (amax / j, vp / amax - amax / j)
            } else {
                ((vp / j).sqrt(), 0.0)
            }
        };
        let dist_to = |vp: f64| {
            let (tj, tc) = accel_phase(vp);
            vp * (2.0 * tj + tc)
        };
        let vp = if dist_to(vmax) <= d {
            vmax
        } else {
            // Not reaching vmax: solve vp*ta(vp) = d, first with constant-accel phase, else without.
            let a2j = amax * amax / j;
            let with_acc =
                0.5 * amax * (-amax / j + (amax * amax / (j * j) + 4.0 * d / amax).sqrt());
            if with_acc >= a2j {
                with_acc
            } else {
                (d * j.sqrt() / 2.0).powf(2.0 / 3.0)
            }
        };
        let (tj, tc) = accel_phase(vp);
        let tv = if vp > 0.0 {
            (d - dist_to(vp)).max(0.0) / vp
        } else {
            0.0
        };
        let durations = [tj, tc, tj, tv, tj, tc, tj];
        let jerks = [j, 0.0, -j, 0.0, -j, 0.0, j];
        let mut knots = [(0.0, 0.0, 0.0); 7];
        let mut st = (0.0, 0.0, 0.0);
        for i in 0..7 {
            knots[i] = st;
            st = advance(st, jerks[i], durations[i]);
        }
        PointToPoint {
            start_rad,
            target_rad,
            t0_s,
            sign: if target_rad >= start_rad { 1.0 } else { -1.0 },
            jerk: j,
            durations,
            knots,
            duration_s: durations.iter().sum(),
        }
    }

    /// Total move time (s).
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// End time (s).
    pub fn end_s(&self) -> f64 {
        self.t0_s + self.duration_s
    }

    /// Reference at time `t_s`.
    pub fn sample(&self, t_s: f64) -> AxisReference {
        let tau = t_s - self.t0_s;
        if tau <= 0.0 {
            return AxisReference {
                position_rad: self.start_rad,
                ..Default::default()
            };
        }
        if tau >= self.duration_s {
            return AxisReference {
                position_rad: self.target_rad,
                ..Default::default()
            };
        }
        let jerks = [self.jerk, 0.0, -self.jerk, 0.0, -self.jerk, 0.0, self.jerk];
        let mut t_seg = tau;
        let mut i = 0;
        while i < 6 && t_seg > self.durations[i] {
            t_seg -= self.durations[i];
            i += 1;
        }
        let (p, v, a) = advance(self.knots[i], jerks[i], t_seg);
        AxisReference {
            position_rad: self.start_rad + self.sign * p,
            velocity_radps: self.sign * v,
            accel_radps2: self.sign * a,
        }
    }
}

fn advance((p, v, a): (f64, f64, f64), j: f64, t: f64) -> (f64, f64, f64) {
    (
        p + v * t + a * t * t / 2.0 + j * t * t * t / 6.0,
        v + a * t + j * t * t / 2.0,
        a + j * t,
    )
}

/// The reversal reference `0.1*(1 - cos(pi*t))` (rad) (design note section 4): starts at rest,
/// reverses every second.
pub fn reversal(t_s: f64) -> AxisReference {
    let a = 0.1;
    AxisReference {
        position_rad: a * (1.0 - (PI * t_s).cos()),
        velocity_radps: a * PI * (PI * t_s).sin(),
        accel_radps2: a * PI * PI * (PI * t_s).cos(),
    }
}

/// The slow sine `0.5*sin(0.2*pi*t)` (rad) (design note section 4).
pub fn slow_sine(t_s: f64) -> AxisReference {
    let (a, w) = (0.5, 0.2 * PI);
    AxisReference {
        position_rad: a * (w * t_s).sin(),
        velocity_radps: a * w * (w * t_s).cos(),
        accel_radps2: -a * w * w * (w * t_s).sin(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: MotionLimits = MotionLimits {
        velocity_radps: 2.0,
        accel_radps2: 20.0,
        jerk_radps3: 400.0,
    };

    fn check(m: &PointToPoint, lim: MotionLimits) {
        let n = 20_000;
        let dt = m.duration_s() / n as f64;
        let mut prev = m.sample(m.t0_s);
        for k in 1..=n + 10 {
            let r = m.sample(m.t0_s + k as f64 * dt);
            assert!(r.velocity_radps.abs() <= lim.velocity_radps * (1.0 + 1e-9));
            assert!(r.accel_radps2.abs() <= lim.accel_radps2 * (1.0 + 1e-9));
            let jerk = (r.accel_radps2 - prev.accel_radps2) / dt;
            assert!(jerk.abs() <= lim.jerk_radps3 * (1.0 + 1e-6), "jerk {jerk}");
            // continuity of position and velocity
            assert!((r.position_rad - prev.position_rad).abs() <= lim.velocity_radps * dt * 1.0001);
            prev = r;
        }
        let end = m.sample(m.end_s());
        assert_eq!(end.position_rad, m.target_rad);
        assert_eq!(end.velocity_radps, 0.0);
        // the polynomial end state matches the target to rounding
        let just_before = m.sample(m.end_s() - 1e-9);
        assert!((just_before.position_rad - m.target_rad).abs() < 1e-9);
        assert!(just_before.velocity_radps.abs() < 1e-6);
    }

    #[test]
    fn long_move_reaches_all_limits() {
        let m = PointToPoint::new(0.0, 3.0, 0.5, LIM);
        check(&m, LIM);
        let peak = (0..1000)
            .map(|k| {
                m.sample(0.5 + k as f64 * m.duration_s() / 1000.0)
                    .velocity_radps
            })
            .fold(0.0, f64::max);
        assert!((peak - 2.0).abs() < 1e-9);
    }

    #[test]
    fn short_moves_and_negative_moves() {
        for &d in &[-3.0, 0.5, -0.05, 1e-4, 0.21] {
            let m = PointToPoint::new(1.0, 1.0 + d, 0.0, LIM);
            check(&m, LIM);
        }
    }

    proptest::proptest! {
        #[test]
        fn any_move_ends_exactly_on_target(start in -5.0f64..5.0, d in -5.0f64..5.0,
                                           v in 0.1f64..5.0, a in 1.0f64..50.0, j in 10.0f64..2000.0) {
            let lim = MotionLimits { velocity_radps: v, accel_radps2: a, jerk_radps3: j };
            let m = PointToPoint::new(start, start + d, 0.0, lim);
            let before = m.sample(m.duration_s() * (1.0 - 1e-12));
            proptest::prop_assert!((before.position_rad - (start + d)).abs() < 1e-6);
            proptest::prop_assert_eq!(m.sample(m.duration_s()).position_rad, start + d);
        }
    }

    #[test]
    fn benchmark_references_are_consistent() {
        let r = reversal(0.0);
        assert_eq!((r.position_rad, r.velocity_radps), (0.0, 0.0));
        let h = 1e-6;
        for &t in &[0.3, 1.0, 2.7] {
            for f in [reversal, slow_sine] {
                let d = (f(t + h).position_rad - f(t - h).position_rad) / (2.0 * h);
                assert!((d - f(t).velocity_radps).abs() < 1e-6);
                let a = (f(t + h).velocity_radps - f(t - h).velocity_radps) / (2.0 * h);
                assert!((a - f(t).accel_radps2).abs() < 1e-5);
            }
        }
    }
}
