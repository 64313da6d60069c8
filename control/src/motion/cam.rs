//! Cam tables: the slave position as a function of the master position over one master cycle,
//! built from segments each with a normalised motion law of VDI 2143 Blatt 1 ([`super::laws`]).
//!
//! A table is read from a file as a [`CamTableFile`] and validated into a [`CamTable`]
//! ([`CamTable::new`], or `TryFrom`): the segments must tile `[0, master_period]` in order and
//! join with continuous position, velocity and acceleration (in slave units per master unit,
//! `ds/dm` and `d²s/dm²`), including the wrap from the last segment to the first of a periodic
//! table. The jerk is not checked and may jump at a boundary: with the acceleration continuous
//! and every law's `s'''` bounded, it stays bounded. A table that fails is a [`CamError`]
//! value naming the segment or boundary and the quantity.
//!
//! Boundary `k` (for `1 ≤ k < n`, with `n` segments) is where segment `k` starts. Boundary `0`
//! is master position 0: for a periodic table the wrap from the end of segment `n - 1` (less the
//! displacement per cycle) to the start of segment 0; for a single table the start, where the
//! slave comes from rest. A single table also has boundary `n`, its end, where the slave comes to
//! rest: outside its master range a single table holds the slave still (see [`CamTable::at`]),
//! so it must start and end with zero velocity and acceleration.
//!
//! A segment with [`Law::Poly5`] and boundary slopes (`start_slope`, `end_slope` in slave units
//! per master unit) becomes VDI 2143's polynomial of 5th degree with boundary values: the
//! quintic with those slopes and zero acceleration at both ends ([`Law::Poly5Slopes`]). That is
//! how a segment joins a constant-velocity segment (a straight line) at its slope.
//!
//! # Example: the cross-seal jaw of a flow wrapper
//!
//! 250 mm of film per product (the master); one jaw of radius 50 mm turns 360° per product. In
//! the seal zone (film 100..150 mm) the jaw's surface moves with the film, so the jaw turns at
//! `1/r` rad per mm, `(180/π)/50` °/mm; outside it the jaw catches up along two quintics that
//! join the seal zone at that slope, and each other at the wrap at the mean catch-up rate.
//!
//! ```
//! use control::motion::cam::{CamTable, CamTableFile, SegmentFile};
//! use control::motion::laws::Law;
//!
//! let seal_slope = 180.0 / std::f64::consts::PI / 50.0; // °/mm
//! let seal_deg = 50.0 * seal_slope;
//! let (a, b) = (180.0 - seal_deg / 2.0, 180.0 + seal_deg / 2.0); // seal zone centred on 180°
//! let wrap_slope = (360.0 - seal_deg) / 200.0; // °/mm at film 0 = 250 mm
//! let file = CamTableFile {
//!     master_period: 250.0,
//!     periodic: true,
//!     segments: vec![
//!         SegmentFile::new(0.0, 100.0, 0.0, a, Law::Poly5).with_slopes(wrap_slope, seal_slope),
//!         SegmentFile::new(100.0, 150.0, a, b, Law::StraightLine),
//!         SegmentFile::new(150.0, 250.0, b, 360.0, Law::Poly5)
//!             .with_slopes(seal_slope, wrap_slope),
//!     ],
//! };
//! let jaw = CamTable::new(&file)?;
//! assert_eq!(jaw.displacement_per_cycle(), 360.0);
//! // Three products on, in the middle of the seal zone, the jaw follows the film.
//! let p = jaw.at(3.0 * 250.0 + 125.0);
//! assert!((p.position - (3.0 * 360.0 + 180.0)).abs() < 1e-9);
//! assert!((p.dpos_dmaster - seal_slope).abs() < 1e-12);
//! // At 120 products per minute (500 mm/s of film) the jaw turns at 573 °/s in the seal zone
//! // and peaks at 851 °/s between seals.
//! let peaks = jaw.peaks(500.0);
//! assert!((peaks.velocity - 850.87).abs() < 0.01, "{peaks:?}");
//!
//! // A rest-to-rest poly5 before the seal zone stops the jaw where it must move with the film.
//! let mut broken = file.clone();
//! broken.segments[0] = SegmentFile::new(0.0, 100.0, 0.0, a, Law::Poly5);
//! let err = CamTable::new(&broken).unwrap_err();
//! assert!(err.to_string().contains("velocity"), "{err}");
//! # Ok::<(), control::motion::cam::CamError>(())
//! ```

use super::laws::Law;
use super::{MasterState, SlaveSetpoint};
use serde::Deserialize;
use std::fmt;

/// Relative tolerance of the table checks. Two values `left` and `right` that must agree (at a
/// boundary, or a segment's start against its predecessor's end) agree when
/// `|left - right| ≤ CONTINUITY_TOLERANCE · max(|left|, |right|, reference)`, where the
/// reference is the table's largest magnitude of that quantity's kind: for positions the
/// largest slave position or stroke `S`, for velocities `S / master_period`, for accelerations
/// `S / master_period²`, and for master positions `master_period`. The reference keeps values
/// that should be zero (an acceleration of `1e-15`) from counting as discontinuous.
///
/// `1e-6` accepts values typed with seven significant digits (a slope `1/r` worked out by hand)
/// and rejects anything that a drive would feel. Within the tolerance the validated table takes
/// each segment's start to be its predecessor's end, so its position is exactly continuous.
pub const CONTINUITY_TOLERANCE: f64 = 1e-6;

fn periodic_default() -> bool {
    true
}

/// A cam table as written in a configuration file.
///
/// ```toml
/// master_period = 250.0          # master units per cycle
/// periodic = true                # the default
/// [[segments]]
/// master_start = 0.0
/// master_end = 100.0
/// slave_start = 0.0
/// slave_end = 151.35
/// law = "poly5"
/// start_slope = 1.51352          # slave units per master unit
/// end_slope = 1.14592
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CamTableFile {
    /// Length of one master cycle (master units, e.g. 250 mm of film or 360° of the machine).
    pub master_period: f64,
    /// Whether the table repeats every `master_period`, adding its displacement per cycle each
    /// time ([`CamTable::at`]); `false` for a single table, held at its ends. Default `true`.
    #[serde(default = "periodic_default")]
    pub periodic: bool,
    /// The segments, in master order, tiling `[0, master_period]`.
    pub segments: Vec<SegmentFile>,
}

/// One segment of a [`CamTableFile`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentFile {
    /// Master position where the segment starts (master units): 0 for the first segment, the
    /// previous segment's `master_end` for the others.
    pub master_start: f64,
    /// Master position where the segment ends (master units), after `master_start`;
    /// `master_period` for the last segment.
    pub master_end: f64,
    /// Slave position at `master_start` (slave units): the previous segment's `slave_end`.
    pub slave_start: f64,
    /// Slave position at `master_end` (slave units).
    pub slave_end: f64,
    /// The normalised law from `slave_start` to `slave_end`.
    pub law: Law,
    /// Slope `ds/dm` at `master_start` (slave units per master unit), only with `law = "poly5"`:
    /// the quintic with boundary values. Default 0 when only `end_slope` is given.
    #[serde(default)]
    pub start_slope: Option<f64>,
    /// Slope `ds/dm` at `master_end` (slave units per master unit), only with `law = "poly5"`.
    /// Default 0 when only `start_slope` is given.
    #[serde(default)]
    pub end_slope: Option<f64>,
}

impl SegmentFile {
    /// A segment without boundary slopes.
    pub fn new(
        master_start: f64,
        master_end: f64,
        slave_start: f64,
        slave_end: f64,
        law: Law,
    ) -> SegmentFile {
        SegmentFile {
            master_start,
            master_end,
            slave_start,
            slave_end,
            law,
            start_slope: None,
            end_slope: None,
        }
    }

    /// The same segment with boundary slopes `ds/dm` (slave units per master unit).
    pub fn with_slopes(self, start_slope: f64, end_slope: f64) -> SegmentFile {
        SegmentFile {
            start_slope: Some(start_slope),
            end_slope: Some(end_slope),
            ..self
        }
    }

    fn check_finite(&self, segment: usize) -> Result<(), CamError> {
        let law_finite = match self.law {
            Law::Poly5Slopes { start, end } => start.is_finite() && end.is_finite(),
            _ => true,
        };
        let fields = [
            ("master_start", self.master_start.is_finite()),
            ("master_end", self.master_end.is_finite()),
            ("slave_start", self.slave_start.is_finite()),
            ("slave_end", self.slave_end.is_finite()),
            ("start_slope", self.start_slope.is_none_or(f64::is_finite)),
            ("end_slope", self.end_slope.is_none_or(f64::is_finite)),
            ("law", law_finite),
        ];
        match fields.into_iter().find(|(_, finite)| !finite) {
            Some((field, _)) => Err(CamError::NotFinite { segment, field }),
            None => Ok(()),
        }
    }
}

/// A segment of a validated [`CamTable`]: where it runs and its normalised law. A `poly5`
/// segment with boundary slopes has become [`Law::Poly5Slopes`].
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Master position where the segment starts (master units).
    pub master_start: f64,
    /// Master position where the segment ends (master units).
    pub master_end: f64,
    /// Slave position at `master_start` (slave units).
    pub slave_start: f64,
    /// Slave position at `master_end` (slave units).
    pub slave_end: f64,
    /// The normalised law.
    pub law: Law,
}

impl Segment {
    /// The cam function and its derivatives at `master_pos` (clamped to the segment): the law
    /// scaled by the stroke `Δs` and one factor `1/Δm` per derivative.
    fn point(&self, master_pos: f64) -> CamPoint {
        let span = self.master_end - self.master_start;
        let stroke = self.slave_end - self.slave_start;
        let v = self.law.eval((master_pos - self.master_start) / span);
        let slope = stroke / span;
        CamPoint {
            position: self.slave_start + stroke * v.s,
            dpos_dmaster: slope * v.ds,
            d2pos_dmaster2: slope / span * v.dds,
            d3pos_dmaster3: slope / (span * span) * v.ddds,
        }
    }
}

/// The cam function `f` and its derivatives with respect to the master at one master position.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CamPoint {
    /// `f(m)` (slave units).
    pub position: f64,
    /// `f'(m)` (slave units per master unit).
    pub dpos_dmaster: f64,
    /// `f''(m)` (slave units per master unit²).
    pub d2pos_dmaster2: f64,
    /// `f'''(m)` (slave units per master unit³).
    pub d3pos_dmaster3: f64,
}

impl CamPoint {
    fn held(position: f64) -> CamPoint {
        CamPoint {
            position,
            ..CamPoint::default()
        }
    }

    /// The chain rule: `v = f'(m)·ṁ`, `a = f''(m)·ṁ² + f'(m)·m̈`.
    fn setpoint(&self, master: &MasterState) -> SlaveSetpoint {
        SlaveSetpoint {
            position: self.position,
            velocity: self.dpos_dmaster * master.velocity,
            acceleration: self.d2pos_dmaster2 * master.velocity * master.velocity
                + self.dpos_dmaster * master.acceleration,
        }
    }
}

/// A slave's peak demand over a cam cycle at a constant master velocity (slave units per s,
/// s², s³).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Peaks {
    /// Peak `|v|` (slave units/s).
    pub velocity: f64,
    /// Peak `|a|` (slave units/s²).
    pub acceleration: f64,
    /// Peak `|jerk|` inside the segments (slave units/s³). Always finite for a validated table:
    /// every law has a bounded `s'''` and the acceleration is continuous at the boundaries.
    pub jerk: f64,
}

/// A validated cam table (see the module doc). Built by [`CamTable::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct CamTable {
    master_period: f64,
    periodic: bool,
    /// Non-empty, tiling `[0, master_period]` exactly, positions continuous.
    segments: Vec<Segment>,
}

/// Which quantity a [`CamError::Discontinuous`] is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    /// Slave position (slave units).
    Position,
    /// `ds/dm` (slave units per master unit).
    Velocity,
    /// `d²s/dm²` (slave units per master unit²).
    Acceleration,
}

impl Quantity {
    /// The unit of the quantity's values.
    pub fn unit(self) -> &'static str {
        match self {
            Quantity::Position => "slave units",
            Quantity::Velocity => "slave units per master unit",
            Quantity::Acceleration => "slave units per master unit²",
        }
    }
}

impl fmt::Display for Quantity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Quantity::Position => "position",
            Quantity::Velocity => "velocity",
            Quantity::Acceleration => "acceleration",
        })
    }
}

/// Why a [`CamTableFile`] is not a valid cam table. Segments and boundaries are numbered from 0
/// (boundaries as in the module doc).
#[derive(Debug, Clone, PartialEq)]
pub enum CamError {
    /// `master_period` is not a positive finite number.
    InvalidPeriod {
        /// The value given.
        master_period: f64,
    },
    /// The table has no segments.
    Empty,
    /// A value of a segment is NaN or infinite.
    NotFinite {
        /// The segment.
        segment: usize,
        /// The field's name in the file (`"law"` for a normalised slope of [`Law::Poly5Slopes`]).
        field: &'static str,
    },
    /// A segment does not start where the previous one ends (or the first at 0).
    Gap {
        /// The segment.
        segment: usize,
        /// Where it should start (master units).
        expected_start: f64,
        /// Where it starts (master units).
        start: f64,
    },
    /// A segment's `master_end` is not after its start.
    NotIncreasing {
        /// The segment.
        segment: usize,
        /// Its `master_start` (master units).
        start: f64,
        /// Its `master_end` (master units).
        end: f64,
    },
    /// The last segment does not end at `master_period`.
    Period {
        /// The table's `master_period` (master units).
        master_period: f64,
        /// Where the last segment ends (master units).
        end: f64,
    },
    /// Boundary slopes are given for a law other than `poly5`.
    SlopesNeedPoly5 {
        /// The segment.
        segment: usize,
        /// Its law.
        law: Law,
    },
    /// Boundary slopes are given for a segment with zero slave stroke: the normalised law
    /// cannot express them. Split the segment in two with nonzero strokes.
    SlopesNeedStroke {
        /// The segment.
        segment: usize,
    },
    /// A quantity jumps at a boundary by more than [`CONTINUITY_TOLERANCE`] allows.
    Discontinuous {
        /// The boundary (see the module doc).
        boundary: usize,
        /// Its master position (master units).
        master_position: f64,
        /// Position, velocity or acceleration.
        quantity: Quantity,
        /// The value just before the boundary ([`Quantity::unit`]).
        left: f64,
        /// The value just after it.
        right: f64,
    },
}

impl fmt::Display for CamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CamError::InvalidPeriod { master_period } => write!(
                f,
                "cam table: master_period {master_period} is not a positive finite number"
            ),
            CamError::Empty => f.write_str("cam table: no segments"),
            CamError::NotFinite { segment, field } => {
                write!(f, "cam segment {segment}: {field} is not a finite number")
            }
            CamError::Gap {
                segment,
                expected_start,
                start,
            } => write!(
                f,
                "cam segment {segment}: master_start {start} should be {expected_start} \
                 (the first segment starts at 0, the others where the previous one ends)"
            ),
            CamError::NotIncreasing {
                segment,
                start,
                end,
            } => write!(
                f,
                "cam segment {segment}: master_end {end} is not after master_start {start}"
            ),
            CamError::Period { master_period, end } => write!(
                f,
                "cam table: the last segment ends at master {end}, not at master_period \
                 {master_period}"
            ),
            CamError::SlopesNeedPoly5 { segment, law } => write!(
                f,
                "cam segment {segment}: start_slope and end_slope are for law poly5, not {law}"
            ),
            CamError::SlopesNeedStroke { segment } => write!(
                f,
                "cam segment {segment}: boundary slopes need a nonzero slave stroke; split the \
                 segment in two"
            ),
            CamError::Discontinuous {
                boundary,
                master_position,
                quantity,
                left,
                right,
            } => write!(
                f,
                "cam table: the {quantity} jumps from {left} to {right} {} at boundary \
                 {boundary} (master {master_position})",
                quantity.unit()
            ),
        }
    }
}

impl std::error::Error for CamError {}

/// The reference magnitudes of [`CONTINUITY_TOLERANCE`].
struct References {
    master: f64,
    position: f64,
    velocity: f64,
    acceleration: f64,
}

impl References {
    /// From a file whose values are all finite and non-empty.
    fn of(file: &CamTableFile) -> References {
        let segs = &file.segments;
        let cycle = match (segs.first(), segs.last()) {
            (Some(first), Some(last)) => (last.slave_end - first.slave_start).abs(),
            _ => 0.0,
        };
        let stroke = segs
            .iter()
            .map(|s| (s.slave_end - s.slave_start).abs())
            .fold(cycle, f64::max);
        let position = segs
            .iter()
            .flat_map(|s| [s.slave_start.abs(), s.slave_end.abs()])
            .fold(stroke, f64::max);
        let p = file.master_period;
        References {
            master: p,
            position,
            velocity: stroke / p,
            acceleration: stroke / (p * p),
        }
    }
}

/// Whether `left` and `right` agree within [`CONTINUITY_TOLERANCE`] relative to their
/// magnitudes and `reference`.
fn agree(left: f64, right: f64, reference: f64) -> bool {
    let scale = left.abs().max(right.abs()).max(reference);
    (left - right).abs() <= CONTINUITY_TOLERANCE * scale
}

impl TryFrom<CamTableFile> for CamTable {
    type Error = CamError;

    fn try_from(file: CamTableFile) -> Result<CamTable, CamError> {
        CamTable::new(&file)
    }
}

impl CamTable {
    /// Validates a file into a table. The checks, and the first failure reported: the period;
    /// that there are segments; finite values, segment by segment; then in segment order that
    /// each starts where the previous one ended, in master and slave position, runs forward,
    /// and (the last) ends at `master_period`, and that boundary slopes come with a `poly5` and
    /// a nonzero stroke; then velocity and acceleration at boundaries `1..n`, then at boundary 0
    /// (the wrap, or a single table's start) and a single table's end `n`.
    pub fn new(file: &CamTableFile) -> Result<CamTable, CamError> {
        let period = file.master_period;
        if !(period.is_finite() && period > 0.0) {
            return Err(CamError::InvalidPeriod {
                master_period: period,
            });
        }
        let n = file.segments.len();
        let Some(first) = file.segments.first() else {
            return Err(CamError::Empty);
        };
        for (i, s) in file.segments.iter().enumerate() {
            s.check_finite(i)?;
        }
        let refs = References::of(file);
        let mut segments = Vec::with_capacity(n);
        let (mut master_start, mut slave_start) = (0.0, first.slave_start);
        for (i, s) in file.segments.iter().enumerate() {
            if !agree(s.master_start, master_start, refs.master) {
                return Err(CamError::Gap {
                    segment: i,
                    expected_start: master_start,
                    start: s.master_start,
                });
            }
            if !agree(slave_start, s.slave_start, refs.position) {
                return Err(CamError::Discontinuous {
                    boundary: i,
                    master_position: master_start,
                    quantity: Quantity::Position,
                    left: slave_start,
                    right: s.slave_start,
                });
            }
            let master_end = if i + 1 == n {
                if !agree(s.master_end, period, refs.master) {
                    return Err(CamError::Period {
                        master_period: period,
                        end: s.master_end,
                    });
                }
                period
            } else {
                s.master_end
            };
            // Both finite here.
            if master_end <= master_start {
                return Err(CamError::NotIncreasing {
                    segment: i,
                    start: s.master_start,
                    end: s.master_end,
                });
            }
            let law = segment_law(i, s, master_end - master_start, s.slave_end - slave_start)?;
            segments.push(Segment {
                master_start,
                master_end,
                slave_start,
                slave_end: s.slave_end,
                law,
            });
            (master_start, slave_start) = (master_end, s.slave_end);
        }
        let table = CamTable {
            master_period: period,
            periodic: file.periodic,
            segments,
        };
        table.check_continuity(&refs)?;
        Ok(table)
    }

    /// Velocity and acceleration at every boundary, in the order of [`CamTable::new`].
    fn check_continuity(&self, refs: &References) -> Result<(), CamError> {
        let segs = &self.segments;
        let check = |boundary: usize, master_position: f64, left: CamPoint, right: CamPoint| {
            for (quantity, l, r, reference) in [
                (
                    Quantity::Velocity,
                    left.dpos_dmaster,
                    right.dpos_dmaster,
                    refs.velocity,
                ),
                (
                    Quantity::Acceleration,
                    left.d2pos_dmaster2,
                    right.d2pos_dmaster2,
                    refs.acceleration,
                ),
            ] {
                if !agree(l, r, reference) {
                    return Err(CamError::Discontinuous {
                        boundary,
                        master_position,
                        quantity,
                        left: l,
                        right: r,
                    });
                }
            }
            Ok(())
        };
        let start = |s: &Segment| s.point(s.master_start);
        let end = |s: &Segment| s.point(s.master_end);
        for (k, pair) in segs.windows(2).enumerate() {
            check(k + 1, pair[1].master_start, end(&pair[0]), start(&pair[1]))?;
        }
        let (Some(first), Some(last)) = (segs.first(), segs.last()) else {
            return Ok(());
        };
        if self.periodic {
            check(0, 0.0, end(last), start(first))
        } else {
            check(0, 0.0, CamPoint::held(first.slave_start), start(first))?;
            check(
                segs.len(),
                self.master_period,
                end(last),
                CamPoint::held(last.slave_end),
            )
        }
    }

    /// Length of the master cycle (master units).
    pub fn master_period(&self) -> f64 {
        self.master_period
    }

    /// Whether the table repeats every master cycle.
    pub fn is_periodic(&self) -> bool {
        self.periodic
    }

    /// The validated segments, in master order.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// The slave's displacement over one master cycle (slave units): the last segment's
    /// `slave_end` less the first's `slave_start`, e.g. 360° for a rotary knife cutting once a
    /// turn. A periodic table adds it every cycle; for a single table it is the total stroke.
    pub fn displacement_per_cycle(&self) -> f64 {
        match (self.segments.first(), self.segments.last()) {
            (Some(first), Some(last)) => last.slave_end - first.slave_start,
            _ => 0.0,
        }
    }

    /// The cam function and its derivatives at `master_pos` (master units), anywhere.
    ///
    /// Periodic: `master_pos = k·master_period + r` with `r` in `[0, master_period)`, and
    /// `f(master_pos) = f(r) + k·displacement_per_cycle()`; the derivatives are those at `r`.
    /// Single: inside `[0, master_period]` the table's value; before 0 the slave is held at the
    /// first segment's start, after `master_period` at the last segment's end, with zero
    /// derivatives (the master's motion does not move it). At a boundary the segment that
    /// starts there is used (the values agree to [`CONTINUITY_TOLERANCE`]). A NaN master
    /// position gives NaN.
    pub fn at(&self, master_pos: f64) -> CamPoint {
        let period = self.master_period;
        if !self.periodic {
            return match (self.segments.first(), self.segments.last()) {
                (Some(first), _) if master_pos < 0.0 => CamPoint::held(first.slave_start),
                (_, Some(last)) if master_pos > period => CamPoint::held(last.slave_end),
                _ => self.in_cycle(master_pos),
            };
        }
        let mut cycles = (master_pos / period).floor();
        let mut r = master_pos - cycles * period;
        // Rounding can leave r just outside [0, period).
        if r < 0.0 {
            r += period;
            cycles -= 1.0;
        }
        if r >= period {
            r -= period;
            cycles += 1.0;
        }
        let mut p = self.in_cycle(r);
        if cycles != 0.0 {
            p.position += cycles * self.displacement_per_cycle();
        }
        p
    }

    /// The point at `r` in `[0, master_period]`, by the segment that contains it.
    fn in_cycle(&self, r: f64) -> CamPoint {
        let later = self.segments.get(1..).unwrap_or_default();
        let k = later.partition_point(|s| s.master_start <= r);
        match self.segments.get(k) {
            Some(s) => s.point(r),
            None => CamPoint::default(),
        }
    }

    /// The slave's setpoint for the master's state, by the chain rule:
    /// position `f(m)`, velocity `f'(m)·ṁ`, acceleration `f''(m)·ṁ² + f'(m)·m̈`.
    pub fn setpoint(&self, master: &MasterState) -> SlaveSetpoint {
        self.at(master.position).setpoint(master)
    }

    /// The slave's peak velocity, acceleration and jerk over a cycle while the master runs at
    /// the constant `master_velocity` (master units/s): per segment from its law's
    /// characteristic values (VDI 2143), `Cv·|Δs|/Δm·|ṁ|`, `Ca·|Δs|/Δm²·ṁ²`, `Cj·|Δs|/Δm³·|ṁ|³`,
    /// the maximum over the segments. These are the exact peaks, not bounds, and cost nothing
    /// like sampling would; they hold while the master is not accelerating (a master ramp
    /// adds `f'(m)·m̈` to the acceleration).
    pub fn peaks(&self, master_velocity: f64) -> Peaks {
        let v = master_velocity.abs();
        self.segments.iter().fold(Peaks::default(), |acc, s| {
            let c = s.law.characteristic();
            let span = s.master_end - s.master_start;
            let slope = ((s.slave_end - s.slave_start) / span).abs();
            Peaks {
                velocity: acc.velocity.max(c.cv * slope * v),
                acceleration: acc.acceleration.max(c.ca * slope / span * v * v),
                jerk: acc.jerk.max(c.cj * slope / (span * span) * v * v * v),
            }
        })
    }
}

/// The law of a validated segment: `poly5` with boundary slopes becomes the normalised quintic
/// with slopes `k·Δm/Δs`.
fn segment_law(segment: usize, s: &SegmentFile, span: f64, stroke: f64) -> Result<Law, CamError> {
    match (s.law, s.start_slope, s.end_slope) {
        (law, None, None) => Ok(law),
        (Law::Poly5, k0, k1) => {
            let (k0, k1) = (k0.unwrap_or(0.0), k1.unwrap_or(0.0));
            if k0 == 0.0 && k1 == 0.0 {
                return Ok(Law::Poly5);
            }
            let mean = stroke / span;
            let (start, end) = (k0 / mean, k1 / mean);
            if start.is_finite() && end.is_finite() {
                Ok(Law::Poly5Slopes { start, end })
            } else {
                Err(CamError::SlopesNeedStroke { segment })
            }
        }
        (law, ..) => Err(CamError::SlopesNeedPoly5 { segment, law }),
    }
}

/// A slave coupled to a master through a cam table with offsets and a scale (the engagement
/// itself, when and how the coupling starts, belongs to the gateway's runtime):
/// `slave = slave_offset + slave_scale · f(master - master_offset)`.
#[derive(Debug, Clone, PartialEq)]
pub struct CamCoupling {
    /// The cam table.
    pub table: CamTable,
    /// Master position at which the table's master 0 lies (master units).
    pub master_offset: f64,
    /// Slave position added to the scaled table position (slave units).
    pub slave_offset: f64,
    /// Factor on the table's slave positions and derivatives (dimensionless; negative mirrors
    /// the motion).
    pub slave_scale: f64,
}

impl CamCoupling {
    /// The table as it is: no offsets, scale 1.
    pub fn new(table: CamTable) -> CamCoupling {
        CamCoupling {
            table,
            master_offset: 0.0,
            slave_offset: 0.0,
            slave_scale: 1.0,
        }
    }

    /// The slave's setpoint for the master's state (chain rule as in [`CamTable::setpoint`]).
    pub fn setpoint(&self, master: &MasterState) -> SlaveSetpoint {
        let shifted = MasterState {
            position: master.position - self.master_offset,
            ..*master
        };
        let t = self.table.setpoint(&shifted);
        SlaveSetpoint {
            position: self.slave_offset + self.slave_scale * t.position,
            velocity: self.slave_scale * t.velocity,
            acceleration: self.slave_scale * t.acceleration,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(periodic: bool, segments: Vec<SegmentFile>) -> Result<CamTable, CamError> {
        let master_period = segments.last().map_or(1.0, |s| s.master_end);
        CamTable::new(&CamTableFile {
            master_period,
            periodic,
            segments,
        })
    }

    /// Rise 0 -> 10 over master 0..90 with a modified sine, dwell to 180, return along a cycloid
    /// to 300, dwell to 360.
    fn rise_dwell_return() -> Vec<SegmentFile> {
        vec![
            SegmentFile::new(0.0, 90.0, 0.0, 10.0, Law::ModifiedSine),
            SegmentFile::new(90.0, 180.0, 10.0, 10.0, Law::StraightLine),
            SegmentFile::new(180.0, 300.0, 10.0, 0.0, Law::Cycloid),
            SegmentFile::new(300.0, 360.0, 0.0, 0.0, Law::Poly5),
        ]
    }

    #[test]
    fn a_rise_dwell_return_cam_is_valid_single_and_periodic() {
        for periodic in [false, true] {
            let t = table(periodic, rise_dwell_return()).expect("valid");
            assert_eq!(t.displacement_per_cycle(), 0.0);
            assert!((t.at(45.0).position - 5.0).abs() < 1e-14);
            assert_eq!(t.at(135.0).position, 10.0);
        }
        let t = table(true, rise_dwell_return()).expect("valid");
        assert!((t.at(360.0 + 45.0).position - 5.0).abs() < 1e-13);
    }

    #[test]
    fn bad_geometry_is_named() {
        let err = |periodic, segs| table(periodic, segs).unwrap_err();
        for p in [0.0, -360.0, f64::NAN, f64::INFINITY] {
            let f = CamTableFile {
                master_period: p,
                periodic: true,
                segments: rise_dwell_return(),
            };
            assert!(matches!(
                CamTable::new(&f),
                Err(CamError::InvalidPeriod { .. })
            ));
        }
        assert_eq!(err(true, vec![]), CamError::Empty);
        let mut s = rise_dwell_return();
        s[2].slave_end = f64::NAN;
        assert_eq!(
            err(true, s),
            CamError::NotFinite {
                segment: 2,
                field: "slave_end"
            }
        );
        let mut s = rise_dwell_return();
        s[0].master_start = 1.0;
        assert_eq!(
            err(true, s),
            CamError::Gap {
                segment: 0,
                expected_start: 0.0,
                start: 1.0
            }
        );
        let mut s = rise_dwell_return();
        s[2].master_start = 181.0;
        assert_eq!(
            err(true, s),
            CamError::Gap {
                segment: 2,
                expected_start: 180.0,
                start: 181.0
            }
        );
        let mut s = rise_dwell_return();
        s[1].master_end = 90.0;
        s[2].master_start = 90.0;
        assert_eq!(
            err(true, s),
            CamError::NotIncreasing {
                segment: 1,
                start: 90.0,
                end: 90.0
            }
        );
        let f = CamTableFile {
            master_period: 400.0,
            periodic: true,
            segments: rise_dwell_return(),
        };
        assert_eq!(
            CamTable::new(&f),
            Err(CamError::Period {
                master_period: 400.0,
                end: 360.0
            })
        );
        let mut s = rise_dwell_return();
        s[2].slave_start = 10.5;
        assert_eq!(
            err(true, s),
            CamError::Discontinuous {
                boundary: 2,
                master_position: 180.0,
                quantity: Quantity::Position,
                left: 10.0,
                right: 10.5
            }
        );
    }

    #[test]
    fn within_the_tolerance_a_segment_starts_where_its_predecessor_ends() {
        let mut s = rise_dwell_return();
        s[2].master_start = 180.0 + 1e-5;
        s[2].slave_start = 10.0 - 1e-6;
        s[3].master_end = 360.0 - 1e-4;
        let f = CamTableFile {
            master_period: 360.0,
            periodic: true,
            segments: s,
        };
        let t = CamTable::new(&f).expect("within tolerance");
        assert_eq!(t.segments()[2].master_start, 180.0);
        assert_eq!(t.segments()[2].slave_start, 10.0);
        assert_eq!(t.segments()[3].master_end, 360.0);
        // but not beyond it
        let mut f = f;
        f.segments[2].master_start = 180.001;
        assert!(matches!(
            CamTable::new(&f),
            Err(CamError::Gap { segment: 2, .. })
        ));
    }

    #[test]
    fn slopes_only_with_poly5_and_a_stroke() {
        let mut s = rise_dwell_return();
        s[2] = s[2].clone().with_slopes(0.0, 0.0);
        assert_eq!(
            table(true, s).unwrap_err(),
            CamError::SlopesNeedPoly5 {
                segment: 2,
                law: Law::Cycloid
            }
        );
        let mut s = rise_dwell_return();
        s[3] = s[3].clone().with_slopes(0.1, 0.0);
        assert_eq!(
            table(true, s).unwrap_err(),
            CamError::SlopesNeedStroke { segment: 3 }
        );
        // Zero slopes on a poly5 are the rest-to-rest poly5, even without a stroke.
        let mut s = rise_dwell_return();
        s[3] = s[3].clone().with_slopes(0.0, 0.0);
        assert_eq!(table(true, s).expect("valid").segments()[3].law, Law::Poly5);
    }

    #[test]
    fn a_straight_line_from_rest_is_a_velocity_jump() {
        // A single table, held still before and after: the straight line starts at slope 1/3.
        let line = vec![SegmentFile::new(0.0, 90.0, 0.0, 30.0, Law::StraightLine)];
        let err = table(false, line.clone()).unwrap_err();
        assert_eq!(
            err,
            CamError::Discontinuous {
                boundary: 0,
                master_position: 0.0,
                quantity: Quantity::Velocity,
                left: 0.0,
                right: 30.0 / 90.0
            }
        );
        assert_eq!(
            err.to_string(),
            "cam table: the velocity jumps from 0 to 0.3333333333333333 slave units per master \
             unit at boundary 0 (master 0)"
        );
        // Periodic, the same line is a constant gear ratio, continuous across the wrap.
        let t = table(true, line).expect("a gear");
        assert_eq!(t.at(900.0).position, 300.0);
        // Between dwells, the line jumps at its start.
        let mut s = rise_dwell_return();
        s[0].law = Law::StraightLine;
        assert!(matches!(
            table(true, s),
            Err(CamError::Discontinuous {
                boundary: 1,
                quantity: Quantity::Velocity,
                ..
            })
        ));
    }

    #[test]
    fn the_harmonic_needs_a_matching_acceleration() {
        let up_down = vec![
            SegmentFile::new(0.0, 180.0, 0.0, 10.0, Law::Harmonic),
            SegmentFile::new(180.0, 360.0, 10.0, 0.0, Law::Harmonic),
        ];
        // Periodic, rise and return are one cosine.
        let t = table(true, up_down.clone()).expect("a cosine");
        for k in 0..=36 {
            let m = k as f64 * 10.0;
            let cos = 5.0 * (1.0 - (m.to_radians()).cos());
            assert!((t.at(m).position - cos).abs() < 1e-12);
        }
        // Single, it starts and ends with an acceleration jump of (π²/2)·10/180².
        let a0 = std::f64::consts::PI.powi(2) / 2.0 * 10.0 / (180.0 * 180.0);
        match table(false, up_down).unwrap_err() {
            CamError::Discontinuous {
                boundary: 0,
                quantity: Quantity::Acceleration,
                left,
                right,
                ..
            } => assert!(left == 0.0 && (right - a0).abs() < 1e-15),
            e => panic!("{e}"),
        }
    }

    #[test]
    fn a_single_table_is_held_outside_its_range() {
        let mut s = rise_dwell_return();
        s[3].slave_end = 0.0;
        s[2].slave_end = 0.0;
        let t = table(false, s).expect("valid");
        for m in [-1e9, -0.5] {
            assert_eq!(t.at(m), CamPoint::held(0.0));
        }
        for m in [360.5, 1e9] {
            assert_eq!(t.at(m), CamPoint::held(0.0));
        }
        let t = table(
            false,
            vec![SegmentFile::new(0.0, 10.0, 1.0, 3.0, Law::Cycloid)],
        )
        .expect("valid");
        assert_eq!(t.at(-1.0).position, 1.0);
        assert_eq!(t.at(11.0).position, 3.0);
        assert_eq!(t.displacement_per_cycle(), 2.0);
        assert!(t.at(f64::NAN).position.is_nan());
    }

    #[test]
    fn setpoint_is_the_chain_rule() {
        let t = table(true, rise_dwell_return()).expect("valid");
        // The master at 40 units/s accelerating at 15 units/s² (through the rise and the
        // cycloid's return): the slave's velocity and acceleration are the time derivatives of
        // its position.
        let state = |t_s: f64| MasterState {
            position: 20.0 + 40.0 * t_s + 7.5 * t_s * t_s,
            velocity: 40.0 + 15.0 * t_s,
            acceleration: 15.0,
        };
        // The jerk jumps at the boundaries (master 90, 180, 300): the central difference of the
        // velocity is off there by up to about h/4 of the jump (≈ 230 units/s³ at 300).
        let h = 1e-5;
        for k in 0..40 {
            let t_s = k as f64 * 0.2;
            let (a, b, c) = (
                t.setpoint(&state(t_s - h)),
                t.setpoint(&state(t_s)),
                t.setpoint(&state(t_s + h)),
            );
            let v = (c.position - a.position) / (2.0 * h);
            let acc = (c.velocity - a.velocity) / (2.0 * h);
            assert!((v - b.velocity).abs() < 1e-5 * (1.0 + v.abs()), "{t_s}");
            assert!(
                (acc - b.acceleration).abs() < 1e-3 * (1.0 + acc.abs()),
                "{t_s}"
            );
        }
    }

    #[test]
    fn peaks_from_the_law_constants() {
        let t = table(true, rise_dwell_return()).expect("valid");
        let p = t.peaks(-100.0);
        let ms = crate::motion::laws::Characteristic::MODIFIED_SINE;
        let cy = crate::motion::laws::Characteristic::CYCLOID;
        // The rise is steeper than the return in velocity (1.76·10/90 > 2·10/120), the cycloid
        // is harder in jerk (4π²·10/120³ < 69.47·10/90³).
        assert!((p.velocity - ms.cv * 10.0 / 90.0 * 100.0).abs() < 1e-12);
        let rise_a = ms.ca * 10.0 / (90.0 * 90.0) * 1e4;
        let return_a = cy.ca * 10.0 / (120.0 * 120.0) * 1e4;
        assert!((p.acceleration - rise_a.max(return_a)).abs() < 1e-12);
        assert!((p.jerk - ms.cj * 10.0 / 90f64.powi(3) * 1e6).abs() < 1e-9);
        // and sampling agrees.
        let (mut v, mut a, mut j) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..=360_000 {
            let c = t.at(k as f64 / 1000.0);
            v = v.max(c.dpos_dmaster.abs() * 100.0);
            a = a.max(c.d2pos_dmaster2.abs() * 1e4);
            j = j.max(c.d3pos_dmaster3.abs() * 1e6);
        }
        for (sampled, exact) in [(v, p.velocity), (a, p.acceleration), (j, p.jerk)] {
            assert!(sampled <= exact * (1.0 + 1e-12) && sampled >= exact * (1.0 - 1e-6));
        }
    }

    #[test]
    fn coupling_offsets_and_scale() {
        let t = table(true, rise_dwell_return()).expect("valid");
        let c = CamCoupling {
            master_offset: 1000.0,
            slave_offset: -3.0,
            slave_scale: -2.0,
            ..CamCoupling::new(t.clone())
        };
        let m = MasterState {
            position: 1045.0,
            velocity: 50.0,
            acceleration: 4.0,
        };
        let s = c.setpoint(&m);
        let plain = t.setpoint(&MasterState {
            position: 45.0,
            ..m
        });
        assert!((s.position - (-3.0 - 2.0 * 5.0)).abs() < 1e-13);
        assert_eq!(s.velocity, -2.0 * plain.velocity);
        assert_eq!(s.acceleration, -2.0 * plain.acceleration);
        assert!(s.velocity < 0.0);
        assert_eq!(CamCoupling::new(t.clone()).setpoint(&m), t.setpoint(&m));
    }
}
