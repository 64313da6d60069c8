//! Registration on stretched film (issue 18): the print marks, the photo eye and the touch
//! probe of the film axis, and [`Registration`] correcting the film's phase product by product.
//!
//! # The film and the eye
//!
//! - The film is printed with one mark per product; under the web's tension it stretches, so
//!   between two marks the pull roller feeds `pitch · (1 + stretch)` mm
//!   ([`PrintedFilm::repeat_mm`]), not the master's 250 mm. Mark `j` is at `j · repeat` mm of
//!   feed, product 0's at the film's start.
//! - The eye sits where the mark of a product that is in register passes it at the product's
//!   start (master coordinate 0); the jaw cuts [`Geometry::cut_offset_mm`] of feed after the
//!   mark, so product `k`'s cut belongs at `k · repeat + cut_offset` on the film, and the error
//!   is measured against that.
//! - The drive's touch probe latches the roller's encoder count (2^17 per turn, floored) at the
//!   edge; the gateway's cycle sees it at the next sample, with the film's position then. The
//!   master position at the mark is [`Registration::master_at_mark`] with the gear's slope 1.
//!
//! # The correction
//!
//! [`REGISTRATION`]: the mark due at 0 in the product, a window of ±20 mm, the whole error
//! corrected (gain 1) by a [`Phasing`] of the film over [`PHASE_DISTANCE_MM`] 40 mm of master,
//! started from 5 to 60 mm into the product: after the mark, and ended before the seal zone
//! (100 to 150 mm), so each product's cut already has its own mark's correction. The film's
//! reference is the gear's plus the phase; the jaw does not change.
//!
//! Without registration the marks walk away from the cut by `pitch · stretch` per product
//! (2.5 mm at 1 %); with it the cut follows the print to what the film's servo leaves.
//!
//! Left out: noise in the print or the eye, splices and missing marks (the rule's window and
//! alarm are tested in [`crate::motion::registration`]).

use super::machine::{FlowWrapper, FlowWrapperError, Geometry, Profile, Timing};
use super::metrics::CutDetector;
use super::tracking::{track_axis, AxisServo, Tracking};
use crate::axis::AxisReference;
use crate::motion::phasing::Phasing;
use crate::motion::registration::{Registration, RegistrationConfig};
use std::f64::consts::TAU;

/// The master distance over which each correction is applied (mm).
pub const PHASE_DISTANCE_MM: f64 = 40.0;

/// The film roller's encoder (counts per turn), which the touch probe latches.
const ROLLER_COUNTS_PER_REV: f64 = 131_072.0;

/// The registration of the scenario (module doc), for a 250 mm product.
pub const REGISTRATION: RegistrationConfig = RegistrationConfig {
    pitch: 250.0,
    expected: 0.0,
    window: 20.0,
    correct_from: 5.0,
    correct_to: 60.0,
    gain: 1.0,
    missed_alarm: 3,
};

/// The film as printed and stretched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrintedFilm {
    /// Feed between two marks (mm).
    pub repeat_mm: f64,
}

impl PrintedFilm {
    /// Film printed at `pitch_mm` stretched by `stretch` (0.01: 1 %).
    pub fn stretched(pitch_mm: f64, stretch: f64) -> PrintedFilm {
        PrintedFilm {
            repeat_mm: pitch_mm * (1.0 + stretch),
        }
    }

    /// Where mark `j` is (mm of feed).
    pub fn mark_mm(&self, j: i64) -> f64 {
        j as f64 * self.repeat_mm
    }
}

/// What a registration run gave.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RegisteredRun {
    /// Signed cut errors against the print (mm) of the measured products, in product order.
    pub cut_errors_mm: Vec<f64>,
    /// The corrections started (mm of film, positive: the film advanced), in order.
    pub corrections_mm: Vec<f64>,
    /// Marks latched, and of those ignored (outside the window).
    pub marks: u64,
    pub ignored: u64,
    /// The film's servo diverged.
    pub diverged: bool,
}

/// The film's encoder count at `film_mm` on a roller of `radius_mm`, as position (mm) again.
fn latched_mm(film_mm: f64, radius_mm: f64) -> f64 {
    let per_count = TAU * radius_mm / ROLLER_COUNTS_PER_REV;
    (film_mm / per_count).floor() * per_count
}

/// Runs the flow wrapper at `ppm` (steady, `timing`) on film stretched by `stretch`, with
/// `registration` or without, the jaw under `jaw` and the film under `film`.
pub fn run_registered(
    machine: &FlowWrapper,
    ppm: f64,
    stretch: f64,
    timing: Timing,
    registration: Option<RegistrationConfig>,
    jaw: Tracking,
    film: Tracking,
) -> Result<RegisteredRun, FlowWrapperError> {
    if !(stretch.is_finite() && stretch.abs() < 0.1) {
        return Err(FlowWrapperError::InvalidParameter {
            name: "stretch",
            value: stretch,
        });
    }
    let g: &Geometry = machine.geometry();
    let r_mm = g.roller_radius_mm;
    let printed = PrintedFilm::stretched(g.pitch_mm, stretch);
    let run = machine.master_run(Profile::Steady { ppm }, timing)?;
    let refs = machine.references(&run)?;
    let jaw_track = track_axis(machine.jaw_plant(), &refs.jaw, jaw);
    let mut reg = registration
        .map(Registration::new)
        .transpose()
        .map_err(|_| FlowWrapperError::InvalidParameter {
            name: "registration",
            value: f64::NAN,
        })?;
    let start = refs.film.first().map_or(0.0, |r| r.position_rad);
    let mut servo = AxisServo::new(machine.film_plant(), film, start);
    let mut phasing = Phasing::default();
    let mut detector = CutDetector::new(g.cut_angle_rad());
    let mut out = RegisteredRun::default();
    let (mut next_mark, mut film_prev) = (1i64, None::<f64>);
    let n = run.states.len().min(jaw_track.position_rad.len());
    for k in 0..n {
        let m = run.states[k];
        // The film's reference: the gear's, plus the phase the registration has shifted.
        let seen = phasing.apply(&m);
        let gear = refs.film[k];
        let r = AxisReference {
            position_rad: gear.position_rad + (seen.position - m.position) / r_mm,
            velocity_radps: gear.velocity_radps + (seen.velocity - m.velocity) / r_mm,
            accel_radps2: gear.accel_radps2 + (seen.acceleration - m.acceleration) / r_mm,
        };
        let Some(sample) = servo.step(&r) else {
            out.diverged = true;
            break;
        };
        let film_mm = sample.position_rad * r_mm;
        // The eye: a mark passed since the last sample is latched, seen now.
        if let (Some(prev), Some(reg)) = (film_prev, reg.as_mut()) {
            let mark = printed.mark_mm(next_mark);
            if prev < mark && film_mm >= mark {
                next_mark += 1;
                out.marks += 1;
                let f_mark = latched_mm(mark, r_mm);
                let m_mark = Registration::master_at_mark(f_mark, film_mm, m.position, 1.0);
                if matches!(
                    reg.mark(m_mark),
                    crate::motion::registration::MarkOutcome::Ignored { .. }
                ) {
                    out.ignored += 1;
                }
            }
        }
        film_prev = Some(film_mm);
        if let Some(reg) = reg.as_mut() {
            if let Some(shift) = reg.step(m.position, phasing.is_running()) {
                if phasing.start(m.position, shift, PHASE_DISTANCE_MM).is_ok() {
                    out.corrections_mm.push(shift);
                }
            }
        }
        if let Some(cut) = detector.sample(jaw_track.position_rad[k], film_mm) {
            if run.measured.contains(&cut.period) {
                let ideal = printed.mark_mm(cut.product) + g.cut_offset_mm;
                out.cut_errors_mm.push(cut.film_mm - ideal);
            }
        }
    }
    out.diverged |= jaw_track.diverged;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::flow_wrapper::{measure, Timing};

    const SHORT: Timing = Timing {
        settle_s: 1.0,
        measure_s: 5.0,
    };

    fn p99(errors: &[f64]) -> f64 {
        crate::motion::flow_wrapper::metrics::cut_stats(errors)
            .p99_mm
            .unwrap()
    }

    /// With unstretched film and no registration the cuts are the scenario's own.
    #[test]
    fn unstretched_film_without_registration_cuts_as_the_plain_run() {
        let m = FlowWrapper::standard().unwrap();
        let got = run_registered(&m, 120.0, 0.0, SHORT, None, Tracking::II, Tracking::II).unwrap();
        let run = m.master_run(Profile::Steady { ppm: 120.0 }, SHORT).unwrap();
        let refs = m.references(&run).unwrap();
        let jaw = track_axis(m.jaw_plant(), &refs.jaw, Tracking::II);
        let film = track_axis(m.film_plant(), &refs.film, Tracking::II);
        let plain = measure(&m, &run, &refs, &jaw, &film);
        assert!(!got.cut_errors_mm.is_empty());
        assert_eq!(got.cut_errors_mm, plain.cut_errors_mm);
        assert_eq!((got.marks, got.corrections_mm.len()), (0, 0));
    }

    /// 1 % stretch: without registration the cut walks 2.5 mm a product off the print; with
    /// it every mark is corrected before its product's cut, and the cut stays on the print.
    #[test]
    fn registration_holds_the_cut_on_stretched_film_which_drifts_without_it() {
        let m = FlowWrapper::standard().unwrap();
        let run = |reg| run_registered(&m, 120.0, 0.01, SHORT, reg, Tracking::II, Tracking::II);
        let off = run(None).unwrap();
        let steps: Vec<f64> = off.cut_errors_mm.windows(2).map(|w| w[0] - w[1]).collect();
        assert!(steps.len() >= 8, "{off:?}");
        for s in &steps {
            assert!(
                (s - 2.5).abs() < 0.05,
                "the cut drifts 2.5 mm a product: {steps:?}"
            );
        }
        let on = run(Some(REGISTRATION)).unwrap();
        assert!(!on.diverged && on.ignored == 0, "{on:?}");
        assert_eq!(on.cut_errors_mm.len(), off.cut_errors_mm.len());
        assert!(p99(&on.cut_errors_mm) < 0.5, "{:?}", on.cut_errors_mm);
        // Each correction is the stretch of one product, once in register.
        for c in &on.corrections_mm[2..] {
            assert!((c - 2.5).abs() < 0.05, "{:?}", on.corrections_mm);
        }
    }

    #[test]
    fn the_latch_is_a_whole_encoder_count() {
        let per_count = TAU * 40.0 / ROLLER_COUNTS_PER_REV;
        let l = latched_mm(252.5, 40.0);
        assert!(l <= 252.5 && 252.5 - l < per_count);
        assert!(((l / per_count).round() - l / per_count).abs() < 1e-9);
    }
}
