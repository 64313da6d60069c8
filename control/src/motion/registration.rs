//! Print-mark registration: a photo eye sees a mark printed on the film once a product, the
//! drive's touch probe latches the film axis' position at that instant, and the mark must pass
//! the eye at the same place in every product (the master's coordinate in the product) for the
//! cut to land on the print. The film stretches and slips, so each mark's error is measured
//! and corrected by a phase shift of the film axis ([`super::phasing`]), applied where it does
//! no harm (outside the seal zone).
//!
//! # Rule
//!
//! - A mark latched at film position `f_mark` while the film is at `f_now`, with the master
//!   at `m_now` and the film moving `slope` film units per master unit (its gear ratio), was
//!   seen at master position `m_mark = m_now - (f_now - f_mark) / slope`
//!   ([`Registration::master_at_mark`]).
//! - Its error is `m_mark - (k · pitch + expected)` for the product `k` nearest it: positive,
//!   the mark (and the print) came late. A mark with `|error| > window` is ignored (a speck, a
//!   splice, a mark of the wrong colour) and counted.
//! - A product whose window passes with no accepted mark is a missed mark; `missed_alarm`
//!   missed in a row raise the alarm, which stays until [`Registration::reset_alarm`]. Until
//!   then a missed mark repeats the last accepted mark's correction (a flywheel: the film
//!   stretches on as it did), so one smudged mark does not cost a product's stretch.
//! - The last accepted error, times `gain`, is the pending correction: it is started (handed to
//!   the caller as a phase shift of the film, positive: the film ahead) once the master's
//!   coordinate in the product is inside `[correct_from, correct_to)` and no shift is running.
//!   A newer mark replaces a correction not yet started.
//!
//! Like the rest of the crate: no I/O, no clock.

use std::fmt;

/// Registration settings, in master units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegistrationConfig {
    /// The master's pitch (units per product): one mark each.
    pub pitch: f64,
    /// Where in the product (`0..pitch`) the eye should see the mark.
    pub expected: f64,
    /// Marks farther than this from `expected` are ignored (`0 < window < pitch / 2`).
    pub window: f64,
    /// Where in the product a correction may start (the zone outside the seal): from
    /// `correct_from` to `correct_to`, wrapping past the pitch if `correct_to < correct_from`.
    pub correct_from: f64,
    pub correct_to: f64,
    /// Fraction of the error corrected (0 < gain ≤ 1).
    pub gain: f64,
    /// Missed marks in a row that raise the alarm (≥ 1).
    pub missed_alarm: u32,
}

/// Why registration settings were refused: the field at fault and the rule it breaks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegistrationError {
    /// The field's name, as the configuration spells it (`window`, `correct_to`, ...).
    pub field: &'static str,
    pub reason: &'static str,
}

impl fmt::Display for RegistrationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "registration {}: {}", self.field, self.reason)
    }
}

impl std::error::Error for RegistrationError {}

impl RegistrationConfig {
    /// Checks the settings; an error names the field and the rule.
    pub fn validate(&self) -> Result<(), RegistrationError> {
        let fail = |field, reason| Err(RegistrationError { field, reason });
        if !(self.pitch.is_finite() && self.pitch > 0.0) {
            return fail("pitch", "must be above 0 (the master's pitch)");
        }
        if !(0.0..self.pitch).contains(&self.expected) {
            return fail(
                "expected",
                "must lie within the product: 0 to below the pitch",
            );
        }
        if !(self.window > 0.0 && self.window < self.pitch / 2.0) {
            return fail("window", "must be above 0 and below half the pitch");
        }
        if !(0.0..self.pitch).contains(&self.correct_from) {
            return fail(
                "correct_from",
                "must lie within the product: 0 to below the pitch",
            );
        }
        if !(0.0..=self.pitch).contains(&self.correct_to) {
            return fail(
                "correct_to",
                "must lie within the product: 0 to at most the pitch",
            );
        }
        if self.correct_from == self.correct_to {
            return fail(
                "correct_to",
                "equals correct_from: the correction zone is empty",
            );
        }
        if !(self.gain > 0.0 && self.gain <= 1.0) {
            return fail(
                "gain",
                "must be above 0 and at most 1 (the fraction of each mark's error corrected)",
            );
        }
        if self.missed_alarm == 0 {
            return fail("missed_alarm", "must be at least 1");
        }
        Ok(())
    }
}

/// What became of one latched mark.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MarkOutcome {
    /// Within the window: its error [master units] is the pending correction (times the gain).
    Accepted { product: i64, error: f64 },
    /// Outside the window: ignored.
    Ignored { error: f64 },
}

/// The registration's figures, for the PLC.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RegistrationStatus {
    /// The last accepted mark's error [master units].
    pub last_error: f64,
    pub accepted: u64,
    pub ignored: u64,
    pub missed: u64,
    pub missed_in_row: u32,
    /// `missed_alarm` marks were missed in a row (until reset).
    pub alarm: bool,
    /// A correction is waiting for the correction zone.
    pub pending: bool,
}

/// Print-mark registration of one film axis (module doc).
#[derive(Debug, Clone)]
pub struct Registration {
    cfg: RegistrationConfig,
    status: RegistrationStatus,
    pending: Option<f64>,
    /// The product whose window closes next, and whether its mark was accepted.
    next_product: Option<i64>,
    seen: Option<i64>,
    /// The correction of the last mark accepted in the window (not a search's): repeated for
    /// a product whose mark is missing, while fewer than `missed_alarm` are missing in a row.
    last_correction: f64,
}

impl Registration {
    pub fn new(cfg: RegistrationConfig) -> Result<Registration, RegistrationError> {
        cfg.validate()?;
        Ok(Registration {
            cfg,
            status: RegistrationStatus::default(),
            pending: None,
            next_product: None,
            seen: None,
            last_correction: 0.0,
        })
    }

    /// The master position at which a mark latched at film position `f_mark` was seen, the
    /// film now at `f_now`, the master at `m_now`, the film moving `slope` film units per
    /// master unit (not 0).
    pub fn master_at_mark(f_mark: f64, f_now: f64, m_now: f64, slope: f64) -> f64 {
        m_now - (f_now - f_mark) / slope
    }

    /// The product a master position is in, and its coordinate there.
    fn product_of(&self, m: f64) -> (i64, f64) {
        let k = (m / self.cfg.pitch).floor();
        (k as i64, m - k * self.cfg.pitch)
    }

    /// A mark seen at master position `m_mark`.
    pub fn mark(&mut self, m_mark: f64) -> MarkOutcome {
        let outcome = self.judge(m_mark, self.cfg.window);
        if let MarkOutcome::Accepted { error, .. } = outcome {
            self.last_correction = self.cfg.gain * error;
        }
        outcome
    }

    /// The first mark after the film was threaded or coupled (a mark search): accepted
    /// whatever its error (up to half a pitch either way, the nearest product), so that the
    /// phase the film happened to be coupled at is corrected once; the window applies to the
    /// marks after it. The products that passed while the search looked are not missed
    /// marks: the count of missed starts here (an alarm they raised stays).
    pub fn capture(&mut self, m_mark: f64) -> MarkOutcome {
        let outcome = self.judge(m_mark, self.cfg.pitch / 2.0);
        if let MarkOutcome::Accepted { .. } = outcome {
            self.status.missed = 0;
            // A search's shift is the phase the film was coupled at, not a product's stretch.
            self.last_correction = 0.0;
        }
        outcome
    }

    fn judge(&mut self, m_mark: f64, window: f64) -> MarkOutcome {
        let c = self.cfg;
        let k = ((m_mark - c.expected) / c.pitch).round();
        let error = m_mark - (k * c.pitch + c.expected);
        if error.abs() > window || !error.is_finite() {
            self.status.ignored += 1;
            return MarkOutcome::Ignored { error };
        }
        let product = k as i64;
        self.seen = Some(product);
        self.status.accepted += 1;
        self.status.missed_in_row = 0;
        self.status.last_error = error;
        self.pending = Some(c.gain * error);
        MarkOutcome::Accepted { product, error }
    }

    /// One cycle with the master at `m` (continuous) and `shifting`: whether a phase shift of
    /// the film is running. Counts the products whose window closed with no mark, and returns
    /// the correction to start now, if one is due (a phase shift of the film, master units).
    pub fn step(&mut self, m: f64, shifting: bool) -> Option<f64> {
        let c = self.cfg;
        // The window of product k closes at k·pitch + expected + window.
        let closing = |k: i64| k as f64 * c.pitch + c.expected + c.window;
        let next = *self.next_product.get_or_insert_with(|| {
            // The first product whose window has not closed yet.
            ((m - c.expected - c.window) / c.pitch).floor() as i64 + 1
        });
        let mut k = next;
        while m >= closing(k) {
            if self.seen != Some(k) {
                self.status.missed += 1;
                self.status.missed_in_row += 1;
                if self.status.missed_in_row >= c.missed_alarm {
                    self.status.alarm = true;
                } else if self.pending.is_none() {
                    // A smudged or unprinted mark: the film stretches on as it did, so the
                    // last product's correction is applied again (a flywheel), until the alarm.
                    self.pending = Some(self.last_correction);
                }
            }
            k += 1;
        }
        self.next_product = Some(k);
        let (_, u) = self.product_of(m);
        let in_zone = if c.correct_from < c.correct_to {
            (c.correct_from..c.correct_to).contains(&u)
        } else {
            u >= c.correct_from || u < c.correct_to
        };
        if in_zone && !shifting {
            self.pending.take()
        } else {
            None
        }
    }

    /// Clears the missed-marks alarm (the PLC's reset).
    pub fn reset_alarm(&mut self) {
        self.status.alarm = false;
        self.status.missed_in_row = 0;
    }

    pub fn status(&self) -> RegistrationStatus {
        RegistrationStatus {
            pending: self.pending.is_some(),
            ..self.status
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::phasing::Phasing;
    use crate::motion::MasterState;

    /// 250 mm products, the mark due at 30 mm, a 20 mm window, corrections from 160 mm to
    /// 240 mm (outside a seal zone at 100..150 mm), full gain, an alarm after 3 missed.
    fn cfg() -> RegistrationConfig {
        RegistrationConfig {
            pitch: 250.0,
            expected: 30.0,
            window: 20.0,
            correct_from: 160.0,
            correct_to: 240.0,
            gain: 1.0,
            missed_alarm: 3,
        }
    }

    #[test]
    fn settings_are_checked() {
        assert!(cfg().validate().is_ok());
        for bad in [
            RegistrationConfig {
                pitch: 0.0,
                ..cfg()
            },
            RegistrationConfig {
                expected: 250.0,
                ..cfg()
            },
            RegistrationConfig {
                window: 125.0,
                ..cfg()
            },
            RegistrationConfig {
                correct_to: 160.0,
                ..cfg()
            },
            RegistrationConfig { gain: 0.0, ..cfg() },
            RegistrationConfig {
                missed_alarm: 0,
                ..cfg()
            },
            RegistrationConfig {
                window: f64::NAN,
                ..cfg()
            },
        ] {
            assert!(Registration::new(bad).is_err(), "{bad:?}");
        }
    }

    /// A mark 90 mm off is outside the window, but a mark search takes it (the nearest
    /// product), and one past half a pitch is the next product's, 160 mm early.
    #[test]
    fn a_capture_takes_a_mark_outside_the_window() {
        let mut r = Registration::new(cfg()).unwrap();
        r.step(1000.0, false);
        assert_eq!(r.mark(1120.0), MarkOutcome::Ignored { error: 90.0 });
        assert_eq!(
            r.capture(1120.0),
            MarkOutcome::Accepted {
                product: 4,
                error: 90.0
            }
        );
        assert_eq!(
            r.capture(1120.0 + 100.0),
            MarkOutcome::Accepted {
                product: 5,
                error: -60.0
            }
        );
        assert_eq!(r.status().accepted, 2);
        assert_eq!(r.status().ignored, 1);
        // Products 4 and 5 pass with no mark while a search looks: not counted once it finds.
        let mut r = Registration::new(cfg()).unwrap();
        r.step(1000.0, false);
        r.step(1400.0, false);
        assert_eq!(r.status().missed, 2);
        r.capture(1520.0);
        assert_eq!((r.status().missed, r.status().missed_in_row), (0, 0));
    }

    #[test]
    fn a_mark_gives_its_error_and_the_correction_waits_for_the_zone() {
        let mut r = Registration::new(cfg()).unwrap();
        r.step(1000.0, false);
        // Product 4 (1000..1250): the mark due at 1030, seen at 1034.5: 4.5 mm late.
        assert_eq!(
            r.mark(1034.5),
            MarkOutcome::Accepted {
                product: 4,
                error: 4.5
            }
        );
        assert!(r.status().pending);
        // In the seal zone: not yet. At 160 mm into the product: now.
        assert_eq!(r.step(1120.0, false), None);
        assert_eq!(r.step(1160.0, true), None, "a shift is running");
        assert_eq!(r.step(1160.5, false), Some(4.5));
        assert_eq!(r.step(1161.0, false), None, "once");
        // A mark 25 mm off is outside the window: ignored, no correction.
        assert!(matches!(r.mark(1250.0 + 55.0), MarkOutcome::Ignored { .. }));
        assert_eq!(r.status().ignored, 1);
        assert!(!r.status().pending);
        // A correction zone that wraps past the pitch: 240 .. 20 mm.
        let mut w = Registration::new(RegistrationConfig {
            correct_from: 240.0,
            correct_to: 20.0,
            ..cfg()
        })
        .unwrap();
        w.mark(28.0);
        assert_eq!(w.step(100.0, false), None);
        assert_eq!(w.step(255.0, false), Some(-2.0));
    }

    #[test]
    fn products_without_a_mark_are_missed_and_three_in_a_row_raise_the_alarm() {
        let mut r = Registration::new(cfg()).unwrap();
        let mut m = 0.0;
        let mut run_to = |r: &mut Registration, to: f64| {
            while m < to {
                m += 0.5;
                r.step(m, false);
            }
        };
        // Products 0 and 1 with their marks, then 2, 3, 4 without.
        run_to(&mut r, 31.0);
        r.mark(31.0);
        run_to(&mut r, 280.0);
        r.mark(280.0);
        run_to(&mut r, 250.0 * 4.0 + 49.0);
        assert_eq!(r.status().missed, 2);
        assert!(!r.status().alarm);
        run_to(&mut r, 250.0 * 4.0 + 50.5);
        let s = r.status();
        assert_eq!((s.missed, s.missed_in_row, s.alarm), (3, 3, true), "{s:?}");
        // A mark again: the run ends, the alarm stays until reset.
        run_to(&mut r, 250.0 * 5.0 + 30.0);
        r.mark(250.0 * 5.0 + 30.0);
        assert_eq!(r.status().missed_in_row, 0);
        assert!(r.status().alarm);
        r.reset_alarm();
        assert!(!r.status().alarm);
    }

    /// Film stretched 1 % against its print: every mark comes 2.5 mm later than the last. With
    /// the correction applied each product by a phase shift of the film, the error stays at
    /// one product's stretch instead of growing.
    #[test]
    fn corrections_through_phasing_hold_a_stretching_film_in_register() {
        let (errors, r) = stretching_film(&[]);
        let late: Vec<f64> = errors.iter().skip(5).copied().collect();
        let worst = late.iter().fold(0.0f64, |a, e| a.max(e.abs()));
        println!(
            "1 % stretch, corrected each product: {} marks, after the fifth the error at most {worst:.3} mm",
            errors.len()
        );
        assert!(errors.len() >= 38, "{}", errors.len());
        assert_eq!(r.status().missed, 0, "{:?}", r.status());
        // Uncorrected the 40th mark would be 97.5 mm late (outside the window long before).
        assert!(worst < 2.6, "{worst}: {late:?}");
    }

    /// Two marks in a row not printed (one short of the alarm): the flywheel repeats the last
    /// correction for each, so the marks after the gap are as close as before it. Without it
    /// the first mark after the gap is three products' stretch late (7.5 mm).
    #[test]
    fn a_missing_mark_repeats_the_last_correction() {
        let (errors, r) = stretching_film(&[15, 16]);
        let worst = errors.iter().skip(5).fold(0.0f64, |a, e| a.max(e.abs()));
        assert_eq!(r.status().missed, 2, "{:?}", r.status());
        assert!(!r.status().alarm);
        assert!(worst < 2.6, "{worst}: {errors:?}");
    }

    /// The marks' errors of a film printed 1 % long (a mark every 252.5 mm, `missing` not
    /// printed), geared 1:1 and corrected by phasing each product, over 40 products.
    fn stretching_film(missing: &[i64]) -> (Vec<f64>, Registration) {
        let c = cfg();
        let mut r = Registration::new(c).unwrap();
        let mut phase = Phasing::default();
        // The film geared 1:1 to the master: film = master seen (phased). Marks printed every
        // 252.5 mm of film, the first at 30 mm.
        let (dt, v) = (1e-3, 500.0);
        let mut next_mark = 0;
        let mut errors = Vec::new();
        let mut m = 0.0;
        let mut film_prev = 0.0;
        for _ in 0..(40.0 * 250.0 / (v * dt)) as usize {
            m += v * dt;
            let film = phase
                .apply(&MasterState {
                    position: m,
                    velocity: v,
                    acceleration: 0.0,
                })
                .position;
            let mark = 30.0 + next_mark as f64 * 252.5;
            if film_prev < mark && film >= mark {
                // The probe latched the film at the mark; slope 1 (the shift's own slope
                // is neglected here as the gateway neglects it).
                let m_mark = Registration::master_at_mark(mark, film, m, 1.0);
                if !missing.contains(&next_mark) {
                    if let MarkOutcome::Accepted { error, .. } = r.mark(m_mark) {
                        errors.push(error);
                    }
                }
                next_mark += 1;
            }
            film_prev = film;
            if let Some(shift) = r.step(m, phase.is_running()) {
                phase.start(m, shift, 50.0).unwrap();
            }
        }
        (errors, r)
    }
}
