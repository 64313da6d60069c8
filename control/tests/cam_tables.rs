//! Cam tables through the public API: the flow wrapper's cross-seal jaw (valid, and broken in
//! the ways a cam editor's user breaks it) and properties of random valid tables.

use control::motion::cam::{CamError, CamTable, CamTableFile, Quantity, SegmentFile};
use control::motion::laws::Law;
use control::motion::MasterState;
use proptest::prelude::*;

/// Film per product (mm): the master cycle.
const PRODUCT_MM: f64 = 250.0;
/// The seal zone, in mm of film.
const SEAL_MM: (f64, f64) = (100.0, 150.0);
/// Jaw radius (mm): the circumference (314 mm) is longer than a product, so the jaw runs
/// faster between seals than in the seal zone.
const JAW_RADIUS_MM: f64 = 50.0;

/// Jaw rate in the seal zone (°/mm): the jaw's surface moves with the film, `1/r` rad per mm.
fn seal_slope() -> f64 {
    (1.0 / JAW_RADIUS_MM).to_degrees()
}

/// One jaw turning 360° per product, the seal zone centred on 180°, two quintics with
/// boundary slopes joining it at its slope and each other at the wrap at the mean catch-up
/// rate.
fn jaw_cam() -> CamTableFile {
    let k = seal_slope();
    let seal_deg = (SEAL_MM.1 - SEAL_MM.0) * k;
    let (a, b) = (180.0 - seal_deg / 2.0, 180.0 + seal_deg / 2.0);
    let wrap = (360.0 - seal_deg) / (PRODUCT_MM - (SEAL_MM.1 - SEAL_MM.0));
    CamTableFile {
        master_period: PRODUCT_MM,
        periodic: true,
        segments: vec![
            SegmentFile::new(0.0, SEAL_MM.0, 0.0, a, Law::Poly5).with_slopes(wrap, k),
            SegmentFile::new(SEAL_MM.0, SEAL_MM.1, a, b, Law::StraightLine),
            SegmentFile::new(SEAL_MM.1, PRODUCT_MM, b, 360.0, Law::Poly5).with_slopes(k, wrap),
        ],
    }
}

#[test]
fn the_jaw_cam_is_valid_and_follows_the_film_in_the_seal_zone() {
    let jaw = CamTable::new(&jaw_cam()).expect("the jaw cam is continuous");
    assert_eq!(jaw.displacement_per_cycle(), 360.0);
    // 500 mm/s of film (120 products a minute).
    let film_mmps = 500.0;
    for k in 0..=50 {
        let m = SEAL_MM.0 + k as f64;
        for cycle in [-2.0, 0.0, 7.0] {
            let s = jaw.setpoint(&MasterState {
                position: m + cycle * PRODUCT_MM,
                velocity: film_mmps,
                acceleration: 0.0,
            });
            // surface speed r·ω equals the film's
            let surface_mmps = s.velocity.to_radians() * JAW_RADIUS_MM;
            assert!(
                (surface_mmps - film_mmps).abs() < 1e-9,
                "{m}: {surface_mmps}"
            );
            assert!(s.acceleration.abs() < 1e-9);
            let expected = 180.0 + (m - 125.0) * seal_slope() + cycle * 360.0;
            assert!((s.position - expected).abs() < 1e-9);
        }
    }
    // Velocity and acceleration agree on both sides of every boundary, the wrap included:
    // within ε of a boundary they can differ by at most 2ε times the next derivative's peak.
    let peak = jaw.peaks(1.0);
    let eps = 1e-6;
    for b in [0.0, SEAL_MM.0, SEAL_MM.1, PRODUCT_MM] {
        let (l, r) = (jaw.at(b - eps), jaw.at(b + eps));
        assert!((l.dpos_dmaster - r.dpos_dmaster).abs() <= 2.0 * eps * peak.acceleration + 1e-12);
        assert!((l.d2pos_dmaster2 - r.d2pos_dmaster2).abs() <= 2.0 * eps * peak.jerk + 1e-12);
    }
    // Periodic, exactly: these master positions and their reduction are exact in binary.
    for (m, k) in [(37.5, 3i32), (212.25, -4), (100.0, 1)] {
        let (p, q) = (jaw.at(m), jaw.at(m + f64::from(k) * PRODUCT_MM));
        assert_eq!(q.position, p.position + f64::from(k) * 360.0);
        assert_eq!(q.dpos_dmaster, p.dpos_dmaster);
        assert_eq!(q.d2pos_dmaster2, p.d2pos_dmaster2);
    }
}

#[test]
fn a_rest_to_rest_poly5_beside_the_seal_zone_is_a_velocity_jump_at_its_boundary() {
    let k = seal_slope();
    // Before the seal zone: the jaw arrives at rest where it should move with the film.
    let mut file = jaw_cam();
    let s = &file.segments[0];
    file.segments[0] = SegmentFile::new(
        s.master_start,
        s.master_end,
        s.slave_start,
        s.slave_end,
        Law::Poly5,
    );
    assert_eq!(
        CamTable::new(&file),
        Err(CamError::Discontinuous {
            boundary: 1,
            master_position: SEAL_MM.0,
            quantity: Quantity::Velocity,
            left: 0.0,
            right: k,
        })
    );
    // After it: the jaw leaves the film at rest.
    let mut file = jaw_cam();
    let s = &file.segments[2];
    file.segments[2] = SegmentFile::new(
        s.master_start,
        s.master_end,
        s.slave_start,
        s.slave_end,
        Law::ModifiedSine,
    );
    assert_eq!(
        CamTable::new(&file),
        Err(CamError::Discontinuous {
            boundary: 2,
            master_position: SEAL_MM.1,
            quantity: Quantity::Velocity,
            left: k,
            right: 0.0,
        })
    );
    // The two catch-up segments disagree at the wrap.
    let mut file = jaw_cam();
    file.segments[2].end_slope = Some(1.4);
    match CamTable::new(&file) {
        Err(CamError::Discontinuous {
            boundary: 0,
            quantity: Quantity::Velocity,
            left,
            ..
        }) => assert!((left - 1.4).abs() < 1e-12),
        other => panic!("{other:?}"),
    }
    // A slope typed with five significant digits is caught too; seven are enough.
    for (digits, ok) in [(4, false), (6, true)] {
        let typed = format!("{:.*}", digits, k)
            .parse::<f64>()
            .expect("a number");
        let mut file = jaw_cam();
        file.segments[0].end_slope = Some(typed);
        assert_eq!(CamTable::new(&file).is_ok(), ok, "{typed}");
    }
}

/// A random valid table: boundary slopes drawn from `{0, up, down}`; a segment between two
/// zero slopes gets a rest-to-rest law, one between two equal nonzero slopes may be a straight
/// line at that slope, any other a quintic with those slopes. A single table starts and ends
/// at rest.
#[derive(Debug, Clone)]
struct RandomTable {
    file: CamTableFile,
    /// The slope at each segment's start.
    start_slopes: Vec<f64>,
}

fn random_table() -> impl Strategy<Value = RandomTable> {
    let segment = (
        1.0f64..100.0, // master length
        1.0f64..50.0,  // |stroke|
        any::<bool>(), // stroke sign
        0usize..3,     // slope at the start
        any::<bool>(), // straight when possible
        0usize..4,     // which rest-to-rest law
    );
    (
        any::<bool>(),
        -100.0f64..100.0,
        0.2f64..3.0,
        -3.0f64..-0.2,
        prop::collection::vec(segment, 1..7),
    )
        .prop_map(|(periodic, offset, up, down, segs)| {
            let choices = [0.0, up, down];
            let n = segs.len();
            let slope_at = |k: usize| match k {
                0 if !periodic => 0.0,
                k if k == n => {
                    if periodic {
                        choices[segs[0].3]
                    } else {
                        0.0
                    }
                }
                k => choices[segs[k].3],
            };
            let rest_laws = [
                Law::Poly5,
                Law::ModifiedSine,
                Law::ModifiedTrapezoid,
                Law::Cycloid,
            ];
            let (mut m, mut s) = (0.0, offset);
            let mut segments = Vec::new();
            for (k, &(len, stroke, positive, _, straight, law)) in segs.iter().enumerate() {
                let (k0, k1) = (slope_at(k), slope_at(k + 1));
                let signed = if positive { stroke } else { -stroke };
                let (law, stroke, slopes) = if k0 == k1 && k0 != 0.0 && straight {
                    (Law::StraightLine, k0 * len, None)
                } else if k0 == 0.0 && k1 == 0.0 {
                    (rest_laws[law], signed, None)
                } else {
                    (Law::Poly5, signed, Some((k0, k1)))
                };
                let seg = SegmentFile::new(m, m + len, s, s + stroke, law);
                segments.push(match slopes {
                    Some((a, b)) => seg.with_slopes(a, b),
                    None => seg,
                });
                (m, s) = (m + len, s + stroke);
            }
            RandomTable {
                file: CamTableFile {
                    master_period: m,
                    periodic,
                    segments,
                },
                start_slopes: (0..n).map(slope_at).collect(),
            }
        })
}

proptest! {
    /// Continuity of `at` in position, slope and curvature across every boundary and the wrap:
    /// within ε the values move by at most 2ε times the peak of their derivative.
    #[test]
    fn random_valid_tables_are_continuous(t in random_table()) {
        let table = CamTable::new(&t.file).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let peak = table.peaks(1.0);
        let p = table.master_period();
        let eps = 1e-6 * p;
        // A single table's ends are boundaries too: it is held still outside them.
        let mut boundaries: Vec<f64> = table.segments().iter().map(|s| s.master_start).collect();
        boundaries.push(p);
        for b in boundaries {
            let (l, r) = (table.at(b - eps), table.at(b + eps));
            let slack = 1e-9 * (1.0 + peak.velocity * p);
            prop_assert!((l.position - r.position).abs() <= 2.0 * eps * peak.velocity + slack,
                         "position at {}: {} vs {}", b, l.position, r.position);
            prop_assert!((l.dpos_dmaster - r.dpos_dmaster).abs()
                         <= 2.0 * eps * peak.acceleration + 1e-9 * peak.velocity,
                         "slope at {}: {} vs {}", b, l.dpos_dmaster, r.dpos_dmaster);
            prop_assert!((l.d2pos_dmaster2 - r.d2pos_dmaster2).abs()
                         <= 2.0 * eps * peak.jerk + 1e-9 * peak.acceleration,
                         "curvature at {}: {} vs {}", b, l.d2pos_dmaster2, r.d2pos_dmaster2);
        }
    }

    /// Periodic evaluation k cycles on adds k displacements: exactly up to the rounding of
    /// `m + k·period` (a shift of the order of an ulp of it, times the slope).
    #[test]
    fn periodic_tables_add_their_displacement_every_cycle(
        t in random_table(), frac in 0.0f64..1.0, k in -5i32..6, j in -3i32..4
    ) {
        let mut file = t.file;
        file.periodic = true;
        // A table generated as single is also valid periodic: it starts and ends at rest.
        let table = CamTable::new(&file).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let p = table.master_period();
        let d = table.displacement_per_cycle();
        let m = (f64::from(j) + frac) * p;
        let (a, b) = (table.at(m), table.at(m + f64::from(k) * p));
        let peak = table.peaks(1.0);
        let shift = 1e-14 * 10.0 * p; // |m + k·p| < 10 p
        let scale = a.position.abs() + f64::from(k).abs() * d.abs();
        prop_assert!((b.position - a.position - f64::from(k) * d).abs()
                     <= 1e-14 * scale + shift * peak.velocity);
        prop_assert!((b.dpos_dmaster - a.dpos_dmaster).abs() <= shift * peak.acceleration + 1e-15);
    }

    /// Peaks from the law constants agree with sampling the table.
    #[test]
    fn peaks_agree_with_sampling(t in random_table(), v in 1.0f64..1000.0) {
        let table = CamTable::new(&t.file).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let peak = table.peaks(v);
        let (mut pv, mut pa, mut pj) = (0.0f64, 0.0f64, 0.0f64);
        for seg in table.segments() {
            let (n, span) = (4000, seg.master_end - seg.master_start);
            for i in 0..=n {
                // the last sample just inside the segment's end
                let u = if i == n { 1.0 - 1e-9 } else { i as f64 / n as f64 };
                let m = seg.master_start + span * u;
                let c = table.at(m);
                pv = pv.max(c.dpos_dmaster.abs() * v);
                pa = pa.max(c.d2pos_dmaster2.abs() * v * v);
                pj = pj.max(c.d3pos_dmaster3.abs() * v * v * v);
            }
        }
        for (name, sampled, exact) in [("velocity", pv, peak.velocity),
                                       ("acceleration", pa, peak.acceleration),
                                       ("jerk", pj, peak.jerk)] {
            let (lo, hi) = (exact * (1.0 - 1e-4) - 1e-12, exact * (1.0 + 1e-9) + 1e-12);
            prop_assert!(sampled <= hi, "{}: {} > {}", name, sampled, exact);
            prop_assert!(sampled >= lo, "{}: {} < {}", name, sampled, exact);
        }
    }

    /// Replacing the law after a boundary where the slope is not zero by a rest-to-rest poly5
    /// is caught at that boundary, as a velocity jump.
    #[test]
    fn a_rest_segment_after_a_moving_boundary_is_caught_there(t in random_table()) {
        let moving = (1..t.start_slopes.len()).find(|&k| t.start_slopes[k] != 0.0);
        prop_assume!(moving.is_some());
        let k = moving.unwrap_or_default();
        let mut file = t.file;
        file.segments[k].law = Law::Poly5;
        file.segments[k].start_slope = None;
        file.segments[k].end_slope = None;
        match CamTable::new(&file) {
            Err(CamError::Discontinuous {
                boundary, quantity: Quantity::Velocity, left, right, ..
            }) => {
                prop_assert_eq!(boundary, k);
                prop_assert!((left - t.start_slopes[k]).abs() < 1e-9 * left.abs());
                prop_assert_eq!(right, 0.0);
            }
            other => prop_assert!(false, "{:?}", other),
        }
    }
}

/// The jaw cam as a user writes it in a configuration file.
const JAW_TOML: &str = r#"
master_period = 250.0
[[segments]]
master_start = 0.0
master_end = 100.0
slave_start = 0.0
slave_end = 151.0
law = "poly5"
start_slope = 1.5
end_slope = 1.0
[[segments]]
master_start = 100.0
master_end = 150.0
slave_start = 151.0
slave_end = 201.0
law = "straight_line"
[[segments]]
master_start = 150.0
master_end = 250.0
slave_start = 201.0
slave_end = 360.0
law = "poly5"
start_slope = 1.0
end_slope = 1.5
"#;

#[test]
fn a_table_read_from_toml_is_periodic_by_default_and_validates() {
    let file: CamTableFile = toml::from_str(JAW_TOML).expect("the file parses");
    assert!(file.periodic, "periodic is the default");
    let table = CamTable::new(&file).expect("a continuous table");
    assert_eq!(table.displacement_per_cycle(), 360.0);
    // In the straight segment the slave moves 1 unit per master unit.
    assert!((table.at(125.0).dpos_dmaster - 1.0).abs() < 1e-12);
}

#[test]
fn a_misspelt_key_or_law_in_a_file_is_an_error_naming_it() {
    let typo = JAW_TOML.replacen("end_slope = 1.0", "end_slop = 1.0", 1);
    let e = toml::from_str::<CamTableFile>(&typo)
        .unwrap_err()
        .to_string();
    assert!(e.contains("end_slop"), "{e}");
    let law = JAW_TOML.replacen("\"straight_line\"", "\"straight\"", 1);
    let e = toml::from_str::<CamTableFile>(&law)
        .unwrap_err()
        .to_string();
    assert!(e.contains("straight"), "{e}");
}

#[test]
fn a_velocity_jump_written_in_a_file_is_refused_at_its_boundary() {
    // The seal zone's straight line joined by a rest-to-rest poly5: a velocity step at 100 mm.
    let broken = JAW_TOML.replacen("start_slope = 1.5\nend_slope = 1.0\n", "", 1);
    let file: CamTableFile = toml::from_str(&broken).expect("the file parses");
    match CamTable::new(&file) {
        Err(CamError::Discontinuous {
            boundary, quantity, ..
        }) => {
            assert_eq!(boundary, 1);
            assert_eq!(quantity, Quantity::Velocity);
        }
        other => panic!("expected a velocity discontinuity at boundary 1, got {other:?}"),
    }
}
