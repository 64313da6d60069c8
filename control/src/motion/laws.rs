//! Normalised motion laws after VDI 2143 Blatt 1 ("Bewegungsgesetze für Kurvengetriebe").
//!
//! A law maps the normalised master coordinate `u` in `[0, 1]` to the normalised slave stroke
//! `s(u)` with `s(0) = 0` and `s(1) = 1`, and gives its derivatives with respect to `u`. A cam
//! segment ([`super::cam`]) scales it to its master span `Δm` and slave stroke `Δs`: the slave
//! position is `slave_start + Δs·s(u)` with `u = (m - master_start)/Δm`, its slope
//! `Δs/Δm·s'(u)`, and so on with one more factor `1/Δm` per derivative.
//!
//! The characteristic values of VDI 2143 (written `Cv`, `Ca`, `Cj` here) are the peaks of the
//! normalised derivatives: `Cv = max |s'|`, `Ca = max |s''|`, `Cj = max |s'''|` over `[0, 1]`
//! (see [`Characteristic`]). At a constant master velocity `ṁ` a segment's peak slave velocity
//! is `Cv·Δs/Δm·ṁ`, its peak acceleration `Ca·Δs/Δm²·ṁ²` and its peak jerk `Cj·Δs/Δm³·ṁ³`.
//!
//! Names in a configuration file (serde, `snake_case`): `"straight_line"`, `"poly5"`,
//! `"modified_sine"`, `"modified_trapezoid"`, `"cycloid"`, `"harmonic"`. The quintic with
//! boundary velocities ([`Law::Poly5Slopes`]) is not named in a file: a cam file gives a
//! `poly5` segment its boundary slopes in slave units per master unit instead (see
//! [`super::cam::SegmentFile`]).

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::fmt;

/// A normalised motion law (VDI 2143 Blatt 1). All but the straight line and
/// [`Law::Poly5Slopes`] are rest-to-rest: `s'` and `s''` are zero at both ends, except for
/// [`Law::Harmonic`], whose acceleration is not.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    /// `"straight_line"`: constant velocity, `s = u` (VDI 2143: "Gerade"). For a segment between
    /// segments that end at the same slope, e.g. the seal zone of a flow wrapper's jaw. As a
    /// rest-to-rest law its acceleration would be infinite at the ends; a cam table rejects that
    /// as a velocity discontinuity at the boundary.
    StraightLine,
    /// `"poly5"`: the polynomial of 5th degree (3-4-5), `s = 10u³ - 15u⁴ + 6u⁵`, rest-to-rest
    /// with zero acceleration at both ends.
    Poly5,
    /// `"modified_sine"`: the modified sine (VDI 2143; Rothbart, *Cam Design Handbook*):
    /// sine acceleration flanks over the first and last eighth, a cycloid-like centre.
    ModifiedSine,
    /// `"modified_trapezoid"`: the modified trapezoid (VDI 2143; Rothbart): the acceleration
    /// rises along a quarter sine over an eighth, stays constant for a quarter, and falls along a
    /// quarter sine, then the same negated.
    ModifiedTrapezoid,
    /// `"cycloid"`: the cycloid, `s = u - sin(2πu)/(2π)` (VDI 2143: "geneigte Sinuslinie").
    Cycloid,
    /// `"harmonic"`: the simple harmonic law, `s = (1 - cos(πu))/2`. Rest in velocity but not
    /// in acceleration (`s''(0) = π²/2`): only continuous next to a segment that matches it, e.g.
    /// a harmonic rise followed by a harmonic return of the same span.
    Harmonic,
    /// The quintic Hermite polynomial with the normalised boundary slopes `s'(0) = start`,
    /// `s'(1) = end` and `s''(0) = s''(1) = 0`: VDI 2143's polynomial of 5th degree with
    /// boundary values, for a velocity-to-velocity segment. The normalised slope is the
    /// physical one divided by the segment's mean slope `Δs/Δm`. `start = end = 0` is
    /// [`Law::Poly5`], `start = end = 1` is [`Law::StraightLine`].
    ///
    /// Not named in a configuration file (see the module doc).
    #[serde(skip)]
    Poly5Slopes {
        /// `s'(0)`, dimensionless.
        start: f64,
        /// `s'(1)`, dimensionless.
        end: f64,
    },
}

/// A law's normalised stroke and its derivatives with respect to `u` at one `u`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawValue {
    /// `s(u)`.
    pub s: f64,
    /// `s'(u) = ds/du`.
    pub ds: f64,
    /// `s''(u)`.
    pub dds: f64,
    /// `s'''(u)`.
    pub ddds: f64,
}

/// The characteristic values of a law (VDI 2143): the peaks of its normalised derivatives over
/// `u` in `[0, 1]`.
///
/// For the straight line the values are those of the open segment (`Ca = Cj = 0`); the
/// infinite acceleration it would have at rest ends is not a characteristic value but a table
/// error (see [`Law::StraightLine`]). Likewise the harmonic's `Cj` is the interior peak.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Characteristic {
    /// `Cv = max |s'|`, the velocity coefficient.
    pub cv: f64,
    /// `Ca = max |s''|`, the acceleration coefficient.
    pub ca: f64,
    /// `Cj = max |s'''|`, the jerk coefficient.
    pub cj: f64,
}

impl Characteristic {
    /// Straight line: `Cv = 1`, `Ca = 0`, `Cj = 0`.
    pub const STRAIGHT_LINE: Characteristic = Characteristic {
        cv: 1.0,
        ca: 0.0,
        cj: 0.0,
    };
    /// Polynomial 5 (3-4-5): `Cv = 15/8 = 1.875` at `u = 1/2`, `Ca = 10/√3 ≈ 5.7735` at
    /// `u = 1/2 ∓ √3/6`, `Cj = 60` at the ends.
    pub const POLY5: Characteristic = Characteristic {
        cv: 1.875,
        // 10/√3; f64::sqrt is not const.
        ca: 5.773_502_691_896_258,
        cj: 60.0,
    };
    /// Modified sine: `Cv = 4π/(4+π) ≈ 1.760`, `Ca = 4π²/(4+π) ≈ 5.528` at `u = 1/8` and `7/8`,
    /// `Cj = 16π³/(4+π) ≈ 69.47` at the ends (VDI 2143; Rothbart: 1.76, 5.53, 69.5).
    pub const MODIFIED_SINE: Characteristic = Characteristic {
        cv: 4.0 * PI / (4.0 + PI),
        ca: 4.0 * PI * PI / (4.0 + PI),
        cj: 16.0 * PI * PI * PI / (4.0 + PI),
    };
    /// Modified trapezoid: `Cv = 2`, `Ca = 8π/(2+π) ≈ 4.888` over `u` in `[1/8, 3/8]`,
    /// `Cj = 32π²/(2+π) ≈ 61.43` at the ends (VDI 2143; Rothbart: 2.00, 4.89, 61.4).
    pub const MODIFIED_TRAPEZOID: Characteristic = Characteristic {
        cv: 2.0,
        ca: 8.0 * PI / (2.0 + PI),
        cj: 32.0 * PI * PI / (2.0 + PI),
    };
    /// Cycloid: `Cv = 2`, `Ca = 2π ≈ 6.283`, `Cj = 4π² ≈ 39.48`.
    pub const CYCLOID: Characteristic = Characteristic {
        cv: 2.0,
        ca: 2.0 * PI,
        cj: 4.0 * PI * PI,
    };
    /// Simple harmonic: `Cv = π/2 ≈ 1.571`, `Ca = π²/2 ≈ 4.935` at the ends, `Cj = π³/2 ≈ 15.50`
    /// at `u = 1/2`.
    pub const HARMONIC: Characteristic = Characteristic {
        cv: PI / 2.0,
        ca: PI * PI / 2.0,
        cj: PI * PI * PI / 2.0,
    };
}

impl Law {
    /// The law's value and derivatives at `u`. `u` outside `[0, 1]` is clamped to it; a NaN `u`
    /// gives NaN values.
    pub fn eval(self, u: f64) -> LawValue {
        let u = u.clamp(0.0, 1.0);
        match self {
            Law::StraightLine => LawValue {
                s: u,
                ds: 1.0,
                dds: 0.0,
                ddds: 0.0,
            },
            Law::Poly5 => quintic(Quintic::new(0.0, 0.0), u),
            Law::Poly5Slopes { start, end } => quintic(Quintic::new(start, end), u),
            Law::ModifiedSine => modified_sine(u),
            Law::ModifiedTrapezoid => {
                if u <= 0.5 {
                    modified_trapezoid_half(u)
                } else {
                    // Point symmetry about (1/2, 1/2): s(u) = 1 - s(1 - u).
                    let m = modified_trapezoid_half(1.0 - u);
                    LawValue {
                        s: 1.0 - m.s,
                        ds: m.ds,
                        dds: -m.dds,
                        ddds: m.ddds,
                    }
                }
            }
            Law::Cycloid => {
                let w = 2.0 * PI;
                let (sin, cos) = (w * u).sin_cos();
                LawValue {
                    s: u - sin / w,
                    ds: 1.0 - cos,
                    dds: w * sin,
                    ddds: w * w * cos,
                }
            }
            Law::Harmonic => {
                let (sin, cos) = (PI * u).sin_cos();
                LawValue {
                    s: 0.5 * (1.0 - cos),
                    ds: 0.5 * PI * sin,
                    dds: 0.5 * PI * PI * cos,
                    ddds: -0.5 * PI * PI * PI * sin,
                }
            }
        }
    }

    /// The law's characteristic values (VDI 2143). For [`Law::Poly5Slopes`] they are computed
    /// exactly from the polynomial's extrema (the roots of the next derivative); for the others
    /// they are the constants of [`Characteristic`].
    pub fn characteristic(self) -> Characteristic {
        match self {
            Law::StraightLine => Characteristic::STRAIGHT_LINE,
            Law::Poly5 => Characteristic::POLY5,
            Law::ModifiedSine => Characteristic::MODIFIED_SINE,
            Law::ModifiedTrapezoid => Characteristic::MODIFIED_TRAPEZOID,
            Law::Cycloid => Characteristic::CYCLOID,
            Law::Harmonic => Characteristic::HARMONIC,
            Law::Poly5Slopes { start, end } => Quintic::new(start, end).characteristic(),
        }
    }
}

impl fmt::Display for Law {
    /// The configuration name (`poly5`, ...); the quintic with slopes shows its normalised
    /// slopes.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Law::StraightLine => f.write_str("straight_line"),
            Law::Poly5 => f.write_str("poly5"),
            Law::ModifiedSine => f.write_str("modified_sine"),
            Law::ModifiedTrapezoid => f.write_str("modified_trapezoid"),
            Law::Cycloid => f.write_str("cycloid"),
            Law::Harmonic => f.write_str("harmonic"),
            Law::Poly5Slopes { start, end } => {
                write!(f, "poly5 with normalised slopes {start} and {end}")
            }
        }
    }
}

/// The quintic `s = c1·u + c3·u³ + c4·u⁴ + c5·u⁵`: the Hermite polynomial with `s(0) = 0`,
/// `s(1) = 1`, `s'(0) = v0`, `s'(1) = v1`, `s''(0) = s''(1) = 0`, i.e. the sum of the
/// quintic Hermite basis functions `H_p1 + v0·H_v0 + v1·H_v1` with
/// `H_p1 = 10u³ - 15u⁴ + 6u⁵`, `H_v0 = u - 6u³ + 8u⁴ - 3u⁵`, `H_v1 = -4u³ + 7u⁴ - 3u⁵`.
#[derive(Debug, Clone, Copy)]
struct Quintic {
    c1: f64,
    c3: f64,
    c4: f64,
    c5: f64,
}

impl Quintic {
    fn new(v0: f64, v1: f64) -> Quintic {
        Quintic {
            c1: v0,
            c3: 10.0 - 6.0 * v0 - 4.0 * v1,
            c4: -15.0 + 8.0 * v0 + 7.0 * v1,
            c5: 6.0 - 3.0 * v0 - 3.0 * v1,
        }
    }

    fn ds(&self, u: f64) -> f64 {
        self.c1 + u * u * (3.0 * self.c3 + u * (4.0 * self.c4 + u * 5.0 * self.c5))
    }

    fn dds(&self, u: f64) -> f64 {
        u * (6.0 * self.c3 + u * (12.0 * self.c4 + u * 20.0 * self.c5))
    }

    fn ddds(&self, u: f64) -> f64 {
        6.0 * self.c3 + u * (24.0 * self.c4 + u * 60.0 * self.c5)
    }

    /// Peaks over `[0, 1]`: each derivative's extremes are at the ends or at a root of the next
    /// derivative. `s'' = u·(6c3 + 12c4·u + 20c5·u²)`, so the interior extremes of `s'` are the
    /// roots of that quadratic; those of `s''` the roots of `s'''` (quadratic), those of `s'''`
    /// the root of `s'''' = 24c4 + 120c5·u`.
    fn characteristic(&self) -> Characteristic {
        let peak = |f: &dyn Fn(f64) -> f64, roots: [Option<f64>; 2]| {
            roots
                .into_iter()
                .flatten()
                .filter(|r| (0.0..=1.0).contains(r))
                .chain([0.0, 1.0])
                .map(|u| f(u).abs())
                .fold(0.0, f64::max)
        };
        Characteristic {
            cv: peak(
                &|u| self.ds(u),
                quadratic_roots(20.0 * self.c5, 12.0 * self.c4, 6.0 * self.c3),
            ),
            ca: peak(
                &|u| self.dds(u),
                quadratic_roots(60.0 * self.c5, 24.0 * self.c4, 6.0 * self.c3),
            ),
            cj: peak(
                &|u| self.ddds(u),
                quadratic_roots(0.0, 120.0 * self.c5, 24.0 * self.c4),
            ),
        }
    }
}

fn quintic(q: Quintic, u: f64) -> LawValue {
    LawValue {
        s: u * (q.c1 + u * u * (q.c3 + u * (q.c4 + u * q.c5))),
        ds: q.ds(u),
        dds: q.dds(u),
        ddds: q.ddds(u),
    }
}

/// The real roots of `a·x² + b·x + c` (a linear or constant polynomial when `a = 0`), by the
/// cancellation-free formula. A double root may be missed when rounding makes the discriminant
/// negative; at a double root of the derivative the function has an inflection, not an
/// extremum, so the peaks do not need it.
fn quadratic_roots(a: f64, b: f64, c: f64) -> [Option<f64>; 2] {
    if a == 0.0 {
        return [(b != 0.0).then_some(-c / b), None];
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return [None, None];
    }
    let q = -0.5 * (b + disc.sqrt().copysign(b));
    if q == 0.0 {
        return [Some(0.0), None];
    }
    [Some(q / a), Some(c / q)]
}

/// The modified sine in Rothbart's three pieces (*Cam Design Handbook*, table of the modified
/// sine; VDI 2143), with `K = 4 + π`:
/// - `u ≤ 1/8`: `s = (πu - sin(4πu)/4)/K`;
/// - `1/8 ≤ u ≤ 7/8`: `s = (2 + πu - (9/4)·sin(π/3 + 4πu/3))/K`;
/// - `u ≥ 7/8`: `s = (4 + πu - sin(4πu)/4)/K`.
fn modified_sine(u: f64) -> LawValue {
    let k = 4.0 + PI;
    if u <= 0.125 || u >= 0.875 {
        let offset = if u <= 0.125 { 0.0 } else { 4.0 };
        let w = 4.0 * PI;
        let (sin, cos) = (w * u).sin_cos();
        LawValue {
            s: (offset + PI * u - 0.25 * sin) / k,
            ds: PI * (1.0 - cos) / k,
            dds: 0.25 * w * w * sin / k,
            ddds: 0.25 * w * w * w * cos / k,
        }
    } else {
        let w = 4.0 * PI / 3.0;
        let (sin, cos) = (PI / 3.0 + w * u).sin_cos();
        LawValue {
            s: (2.0 + PI * u - 2.25 * sin) / k,
            ds: (PI - 2.25 * w * cos) / k,
            dds: 2.25 * w * w * sin / k,
            ddds: 2.25 * w * w * w * cos / k,
        }
    }
}

/// The first half (`u ≤ 1/2`) of the modified trapezoid, with `A = 8π/(2+π)` (so that
/// `s(1/2) = 1/2`): acceleration `A·sin(4πu)` on `[0, 1/8]`, `A` on `[1/8, 3/8]`,
/// `A·cos(4π(u - 3/8))` on `[3/8, 1/2]`, integrated twice from rest.
fn modified_trapezoid_half(u: f64) -> LawValue {
    let a = Characteristic::MODIFIED_TRAPEZOID.ca;
    let w = 4.0 * PI;
    // Velocity and position at u = 1/8 and u = 3/8.
    let v1 = a / w;
    let s1 = a * (1.0 / (8.0 * w) - 1.0 / (w * w));
    let v2 = v1 + a / 4.0;
    let s2 = s1 + v1 / 4.0 + a / 32.0;
    if u <= 0.125 {
        let (sin, cos) = (w * u).sin_cos();
        LawValue {
            s: a * (u / w - sin / (w * w)),
            ds: a * (1.0 - cos) / w,
            dds: a * sin,
            ddds: a * w * cos,
        }
    } else if u <= 0.375 {
        let t = u - 0.125;
        LawValue {
            s: s1 + v1 * t + 0.5 * a * t * t,
            ds: v1 + a * t,
            dds: a,
            ddds: 0.0,
        }
    } else {
        let t = u - 0.375;
        let (sin, cos) = (w * t).sin_cos();
        LawValue {
            s: s2 + v2 * t + a * (1.0 - cos) / (w * w),
            ds: v2 + a * sin / w,
            dds: a * cos,
            ddds: -a * w * sin,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use serde::de::{value::StrDeserializer, IntoDeserializer};

    /// Every named law with its published characteristic values `[Cv, Ca, Cj]` (VDI 2143;
    /// Rothbart), each with half a unit of its last published digit, and whether it is
    /// rest-to-rest in velocity.
    type Published = [(f64, f64); 3];
    // The rounded published values are the point here, not approximations of π.
    #[allow(clippy::approx_constant)]
    const NAMED: [(Law, &str, Published, bool); 6] = [
        (
            Law::StraightLine,
            "straight_line",
            [(1.0, 0.0), (0.0, 0.0), (0.0, 0.0)],
            false,
        ),
        (
            Law::Poly5,
            "poly5",
            [(1.875, 0.0), (5.7735, 5e-5), (60.0, 0.0)],
            true,
        ),
        (
            Law::ModifiedSine,
            "modified_sine",
            [(1.76, 5e-3), (5.528, 5e-4), (69.5, 5e-2)],
            true,
        ),
        (
            Law::ModifiedTrapezoid,
            "modified_trapezoid",
            [(2.00, 5e-3), (4.888, 5e-4), (61.4, 5e-2)],
            true,
        ),
        (
            Law::Cycloid,
            "cycloid",
            [(2.0, 0.0), (6.2832, 5e-5), (39.478, 5e-4)],
            true,
        ),
        (
            Law::Harmonic,
            "harmonic",
            [(1.5708, 5e-5), (4.9348, 5e-5), (15.503, 5e-4)],
            true,
        ),
    ];

    /// Peaks of |s'|, |s''|, |s'''| sampled on `n + 1` points of `[0, 1]`.
    fn sampled_peaks(law: Law, n: usize) -> [f64; 3] {
        let mut p = [0.0f64; 3];
        for k in 0..=n {
            let v = law.eval(k as f64 / n as f64);
            p[0] = p[0].max(v.ds.abs());
            p[1] = p[1].max(v.dds.abs());
            p[2] = p[2].max(v.ddds.abs());
        }
        p
    }

    #[test]
    fn characteristic_values_match_sampling_and_the_published_values() {
        for (law, name, published, _) in NAMED {
            let c = law.characteristic();
            let constants = [c.cv, c.ca, c.cj];
            // 2^17 intervals: the grid holds u = 1/8, 3/8, 1/2 exactly; elsewhere the sampled peak
            // is short of the true one by O(step²).
            let sampled = sampled_peaks(law, 1 << 17);
            for q in 0..3 {
                let (k, s, (p, rounding)) = (constants[q], sampled[q], published[q]);
                assert!(
                    s <= k * (1.0 + 1e-12) + 1e-12,
                    "{name} coefficient {q}: {s} > {k}"
                );
                assert!(s >= k * (1.0 - 1e-8), "{name} coefficient {q}: {s} < {k}");
                assert!((k - p).abs() <= rounding + 1e-12, "{name} {q}: {k} vs {p}");
            }
        }
    }

    #[test]
    fn closed_forms_of_the_constants() {
        assert!((Characteristic::POLY5.ca - 10.0 / 3f64.sqrt()).abs() < 1e-15);
        // Poly5's peak acceleration is at u = 1/2 - √3/6.
        let u = 0.5 - 3f64.sqrt() / 6.0;
        assert!((Law::Poly5.eval(u).dds - Characteristic::POLY5.ca).abs() < 1e-12);
        // The modified sine peaks where its flanks meet the centre, the trapezoid on its plateau.
        let ms = Characteristic::MODIFIED_SINE;
        assert!((Law::ModifiedSine.eval(0.125).dds - ms.ca).abs() < 1e-12);
        assert!((Law::ModifiedSine.eval(0.875).dds + ms.ca).abs() < 1e-12);
        assert!((Law::ModifiedSine.eval(0.5).ds - ms.cv).abs() < 1e-12);
        assert!((Law::ModifiedSine.eval(0.0).ddds - ms.cj).abs() < 1e-12);
        let mt = Characteristic::MODIFIED_TRAPEZOID;
        assert!((Law::ModifiedTrapezoid.eval(0.25).dds - mt.ca).abs() < 1e-12);
        assert!((Law::ModifiedTrapezoid.eval(0.5).ds - 2.0).abs() < 1e-12);
    }

    #[test]
    fn end_values() {
        for (law, name, _, rest) in NAMED {
            let (a, b) = (law.eval(0.0), law.eval(1.0));
            assert_eq!(a.s, 0.0, "{name}");
            assert!((b.s - 1.0).abs() < 1e-15, "{name}: s(1) = {}", b.s);
            let end_velocity = if rest { 0.0 } else { 1.0 };
            assert!(
                (a.ds - end_velocity).abs() < 1e-14,
                "{name}: s'(0) = {}",
                a.ds
            );
            assert!(
                (b.ds - end_velocity).abs() < 1e-14,
                "{name}: s'(1) = {}",
                b.ds
            );
            let end_accel = if law == Law::Harmonic {
                PI * PI / 2.0
            } else {
                0.0
            };
            assert!(
                (a.dds - end_accel).abs() < 1e-13,
                "{name}: s''(0) = {}",
                a.dds
            );
            assert!(
                (b.dds + end_accel).abs() < 1e-13,
                "{name}: s''(1) = {}",
                b.dds
            );
        }
    }

    #[test]
    fn the_quintic_with_slopes_contains_poly5_and_the_straight_line() {
        for k in 0..=64 {
            let u = k as f64 / 64.0;
            let rest = Law::Poly5Slopes {
                start: 0.0,
                end: 0.0,
            }
            .eval(u);
            let p5 = Law::Poly5.eval(u);
            assert_eq!(rest, p5);
            let line = Law::Poly5Slopes {
                start: 1.0,
                end: 1.0,
            }
            .eval(u);
            assert!((line.s - u).abs() < 1e-14 && (line.ds - 1.0).abs() < 1e-13);
            assert!(line.dds.abs() < 1e-12 && line.ddds.abs() < 1e-12);
        }
    }

    #[test]
    fn outside_the_unit_interval_u_is_clamped() {
        for (law, ..) in NAMED {
            assert_eq!(law.eval(-0.5), law.eval(0.0));
            assert_eq!(law.eval(7.0), law.eval(1.0));
            assert!(law.eval(f64::NAN).s.is_nan());
        }
    }

    #[test]
    fn configuration_names() {
        for (law, name, ..) in NAMED {
            let de: StrDeserializer<serde::de::value::Error> = name.into_deserializer();
            assert_eq!(Law::deserialize(de), Ok(law));
            assert_eq!(law.to_string(), name);
        }
        for bad in ["poly_5", "Poly5", "poly5_slopes", "modified sine"] {
            let de: StrDeserializer<serde::de::value::Error> = bad.into_deserializer();
            assert!(Law::deserialize(de).is_err(), "{bad}");
        }
    }

    /// Central difference of `f` at `u` with step `h`.
    fn diff(f: impl Fn(f64) -> f64, u: f64, h: f64) -> f64 {
        (f(u + h) - f(u - h)) / (2.0 * h)
    }

    fn any_law() -> impl Strategy<Value = Law> {
        prop_oneof![
            Just(Law::StraightLine),
            Just(Law::Poly5),
            Just(Law::ModifiedSine),
            Just(Law::ModifiedTrapezoid),
            Just(Law::Cycloid),
            Just(Law::Harmonic),
            (-3.0f64..3.0, -3.0f64..3.0).prop_map(|(start, end)| Law::Poly5Slopes { start, end }),
        ]
    }

    proptest! {
        /// s' is the derivative of s, s'' of s', s''' of s''. s, s', s'' are C1 at the joins of
        /// the piecewise laws; s''' has kinks there (s'''' jumps by up to 16π²·Ca), which costs
        /// the central difference up to h/4 of that jump.
        #[test]
        fn derivatives_are_derivatives(law in any_law(), u in 1e-5f64..(1.0 - 1e-5)) {
            let h = 1e-6;
            let scale = match law {
                Law::Poly5Slopes { start, end } => 1.0 + start.abs() + end.abs(),
                _ => 1.0,
            };
            let e = |u| law.eval(u);
            let v = e(u);
            prop_assert!((diff(|u| e(u).s, u, h) - v.ds).abs() < 1e-8 * scale);
            prop_assert!((diff(|u| e(u).ds, u, h) - v.dds).abs() < 1e-7 * scale);
            prop_assert!((diff(|u| e(u).dds, u, h) - v.ddds).abs() < 1e-3 * scale);
        }

        /// The rest-to-rest laws are point symmetric about (1/2, 1/2).
        #[test]
        fn rest_to_rest_laws_are_point_symmetric(u in 0.0f64..1.0) {
            for (law, name, _, rest) in NAMED {
                if !rest {
                    continue;
                }
                let (a, b) = (law.eval(u), law.eval(1.0 - u));
                prop_assert!((a.s + b.s - 1.0).abs() < 1e-14, "{}", name);
                prop_assert!((a.ds - b.ds).abs() < 1e-13, "{}", name);
                prop_assert!((a.dds + b.dds).abs() < 1e-11, "{}", name);
                prop_assert!((a.ddds - b.ddds).abs() < 1e-9, "{}", name);
            }
        }

        /// The quintic's boundary values, and its characteristic values (computed from the roots)
        /// against sampling.
        #[test]
        fn quintic_with_slopes(start in -3.0f64..3.0, end in -3.0f64..3.0) {
            let law = Law::Poly5Slopes { start, end };
            let (a, b) = (law.eval(0.0), law.eval(1.0));
            // Rounding in the sums of coefficients of up to ~50.
            prop_assert!(a.s == 0.0 && (b.s - 1.0).abs() < 1e-13);
            prop_assert!(a.ds == start && (b.ds - end).abs() < 1e-12);
            prop_assert!(a.dds == 0.0 && b.dds.abs() < 1e-11);
            let c = law.characteristic();
            let sampled = sampled_peaks(law, 1 << 14);
            for (q, k) in [c.cv, c.ca, c.cj].into_iter().enumerate() {
                let s = sampled[q];
                prop_assert!(s <= k * (1.0 + 1e-12) + 1e-12, "{}: {} > {}", q, s, k);
                prop_assert!(s >= k * (1.0 - 1e-5) - 1e-9, "{}: {} < {}", q, s, k);
            }
        }
    }
}
