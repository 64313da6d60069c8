//! A rotary cross-seal jaw that cuts the film (`[[cutter]]`, [`CutterConfig`]): each time
//! the jaw's true load angle passes `cut_angle_rad + 2 pi k` moving positive, the film is cut
//! where it is at that instant (its true position, interpolated linearly inside the plant step
//! in which the jaw passed the angle; both plants are advanced over the same interval), and
//! the cut is measured from the last print mark that started at or before it on the film
//! (the film node's `photo_eye`, its noise included, 2010h's adjust not). What a wrapper's
//! quality check measures on the finished pack: where the cut is on the print.
//!
//! With `jaw_units_per_rad` and `seal_zone`, each cut also carries the seal zone's largest
//! surface speed error: over every plant step whose middle has the jaw inside the zone (the
//! `seal_zone` of film centred on the cut angle, `seal_zone / jaw_units_per_rad` of jaw angle),
//! |jaw surface travel - film travel| / film travel in %, the two plants' true moves over the
//! same interval. Such a cut is given out once the jaw has left its zone.
//!
//! Like the rest of the simulator: no I/O, no clock. The binary prints each cut on stderr.

use crate::config::{CutterConfig, PhotoEyeConfig};

/// One cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cut {
    /// Which `[[cutter]]` (its index).
    pub cutter: usize,
    /// The jaw's turn (`k` of `cut_angle_rad + 2 pi k`).
    pub turn: i64,
    /// Where the film was cut (its load position, rad).
    pub film_rad: f64,
    /// The print mark before the cut.
    pub mark: i64,
    /// The film from that mark's start to the cut (rad; times `film_units_per_rad` in
    /// [`Cut::after_mark`]).
    pub after_mark_rad: f64,
    /// The largest surface speed error in the cut's seal zone (% of the film's), with a seal
    /// zone configured (`None` without, or if the film stood in the zone).
    pub seal_error_pct: Option<f64>,
}

/// A cutter and what it last saw.
#[derive(Debug, Clone)]
pub struct Cutter {
    /// What it is.
    pub config: CutterConfig,
    eye: PhotoEyeConfig,
    /// The jaw's and the film's positions after the last plant step.
    last: Option<(f64, f64)>,
    /// The seal zone being passed: its turn and largest error so far.
    zone: Option<(i64, f64)>,
    /// Cuts waiting for the end of their seal zone.
    pending: Vec<Cut>,
}

impl Cutter {
    /// A cutter measuring against the film's print `eye`.
    pub fn new(config: CutterConfig, eye: PhotoEyeConfig) -> Cutter {
        Cutter {
            config,
            eye,
            last: None,
            zone: None,
            pending: Vec::new(),
        }
    }

    /// The seal zone's half width in jaw angle (rad), if one is configured.
    fn half_zone_rad(&self) -> Option<f64> {
        Some(self.config.seal_zone? / 2.0 / self.config.jaw_units_per_rad?)
    }

    /// The seal: a step from `(j0, f0)` to `(j1, f1)` whose middle lies in a seal zone adds its
    /// surface speed error to that zone's; the cuts whose zone the jaw has left go to `out`.
    fn seal(&mut self, (j0, f0): (f64, f64), (j1, f1): (f64, f64), out: &mut Vec<Cut>) {
        let (Some(half), Some(rj)) = (self.half_zone_rad(), self.config.jaw_units_per_rad) else {
            return;
        };
        let tau = std::f64::consts::TAU;
        let a = self.config.cut_angle_rad;
        let mid = 0.5 * (j0 + j1);
        let turn = ((mid - a) / tau).round() as i64;
        let film = (f1 - f0) * self.config.film_units_per_rad;
        if (mid - (a + turn as f64 * tau)).abs() <= half && film.abs() > 0.0 {
            let err = ((j1 - j0) * rj - film).abs() / film.abs() * 100.0;
            self.zone = match self.zone {
                Some((t, m)) if t == turn => Some((t, m.max(err))),
                _ => Some((turn, err)),
            };
        }
        let zone = self.zone;
        let mut k = 0;
        while k < self.pending.len() {
            let end = a + self.pending[k].turn as f64 * tau + half;
            if j1 >= end {
                let mut cut = self.pending.remove(k);
                cut.seal_error_pct = zone.filter(|(t, _)| *t == cut.turn).map(|(_, m)| m);
                out.push(cut);
            } else {
                k += 1;
            }
        }
    }

    /// The plants moved: the jaw to `jaw_rad`, the film to `film_rad`. The cuts made since the
    /// last call, in order (a step of more than one turn cuts once a turn).
    pub fn moved(&mut self, jaw_rad: f64, film_rad: f64, out: &mut Vec<Cut>) {
        let Some((j0, f0)) = self.last.replace((jaw_rad, film_rad)) else {
            return;
        };
        if jaw_rad <= j0 {
            return; // standing, or moving back: a jaw cuts going forwards
        }
        let sealing = self.half_zone_rad().is_some();
        let tau = std::f64::consts::TAU;
        let a = self.config.cut_angle_rad;
        // The turns whose cut angle lies in (j0, jaw_rad].
        let first = ((j0 - a) / tau).floor() as i64 + 1;
        let last = ((jaw_rad - a) / tau).floor() as i64;
        for turn in first..=last.min(first.saturating_add(1000)) {
            let at = a + turn as f64 * tau;
            let film = f0 + (at - j0) / (jaw_rad - j0) * (film_rad - f0);
            let mark = self.mark_before(film);
            let cut = Cut {
                cutter: 0,
                turn,
                film_rad: film,
                mark,
                after_mark_rad: film - self.eye.mark_start(mark, 0.0),
                seal_error_pct: None,
            };
            if sealing {
                self.pending.push(cut);
            } else {
                out.push(cut);
            }
        }
        self.seal((j0, f0), (jaw_rad, film_rad), out);
    }

    /// The print mark that starts at or before `film` (printed or not: a missing mark still
    /// has its place on the print).
    fn mark_before(&self, film: f64) -> i64 {
        let period = self.eye.period_rad();
        let mut k = ((film - self.eye.first_mark_rad) / period).floor() as i64;
        while self.eye.mark_start(k, 0.0) > film {
            k -= 1;
        }
        while self.eye.mark_start(k + 1, 0.0) <= film {
            k += 1;
        }
        k
    }
}

impl Cut {
    /// The film from the mark's start to the cut, in the cutter's film units.
    pub fn after_mark(&self, c: &CutterConfig) -> f64 {
        self.after_mark_rad * c.film_units_per_rad
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eye() -> PhotoEyeConfig {
        PhotoEyeConfig {
            first_mark_rad: 0.0,
            pitch_rad: 6.25,
            mark_width_rad: 0.125,
            drift_rad_per_mark: 0.0625,
            missing: vec![],
            noise_rad: 0.0,
            seed: 0,
        }
    }

    fn cutter() -> Cutter {
        Cutter::new(
            CutterConfig {
                jaw_node: 2,
                film_node: 1,
                cut_angle_rad: std::f64::consts::PI,
                film_units_per_rad: 40.0,
                jaw_units_per_rad: None,
                seal_zone: None,
            },
            eye(),
        )
    }

    /// A jaw of 50 mm radius on a 40 mm film roller, 50 mm seal zone: its surface at
    /// `ratio` times the film's speed in the zone, 1 ms steps of 0.5 mm of film.
    fn seal_run(ratio: f64) -> Vec<Cut> {
        let mut c = cutter();
        c.config.jaw_units_per_rad = Some(50.0);
        c.config.seal_zone = Some(50.0);
        let mut cuts = Vec::new();
        let (mut jaw, mut film) = (2.0, 0.0);
        for _ in 0..2000 {
            let df = 0.5 / 40.0;
            jaw += ratio * df * 40.0 / 50.0;
            film += df;
            c.moved(jaw, film, &mut cuts);
        }
        cuts
    }

    #[test]
    fn the_seal_zone_compares_the_jaws_surface_speed_with_the_films() {
        let matched = seal_run(1.0);
        assert!(!matched.is_empty());
        for cut in &matched {
            assert!(cut.seal_error_pct.unwrap() < 1e-9, "{cut:?}");
        }
        let fast = seal_run(1.02);
        assert!(
            (fast[0].seal_error_pct.unwrap() - 2.0).abs() < 1e-9,
            "{:?}",
            fast[0]
        );
        // Without a seal zone nothing is measured, and the cut goes out at once.
        let mut c = cutter();
        let mut cuts = Vec::new();
        c.moved(3.0, 10.0, &mut cuts);
        c.moved(3.2, 10.2, &mut cuts);
        assert_eq!(cuts[0].seal_error_pct, None);
    }

    #[test]
    fn a_cut_is_where_the_film_is_when_the_jaw_passes_its_angle() {
        let mut c = cutter();
        let mut cuts = Vec::new();
        c.moved(3.0, 10.0, &mut cuts);
        assert!(cuts.is_empty(), "the first sample is the reference");
        // The jaw from 3.0 to 3.2 rad passes pi at 70.8 % of the step; the film 10 -> 10.2.
        c.moved(3.2, 10.2, &mut cuts);
        assert_eq!(cuts.len(), 1);
        let cut = cuts[0];
        let frac = (std::f64::consts::PI - 3.0) / 0.2;
        assert!((cut.film_rad - (10.0 + 0.2 * frac)).abs() < 1e-12);
        // Marks every 6.3125 rad: mark 1 starts at 6.3125.
        assert_eq!((cut.turn, cut.mark), (0, 1));
        assert!((cut.after_mark_rad - (cut.film_rad - 6.3125)).abs() < 1e-12);
        assert!((cut.after_mark(&c.config) - 40.0 * cut.after_mark_rad).abs() < 1e-9);
    }

    #[test]
    fn no_cut_standing_or_backwards_and_one_a_turn_in_a_long_step() {
        let mut c = cutter();
        let mut cuts = Vec::new();
        c.moved(3.0, 0.0, &mut cuts);
        c.moved(3.0, 0.0, &mut cuts);
        c.moved(2.0, 0.0, &mut cuts);
        c.moved(3.2, 0.0, &mut cuts); // forwards again past pi, from 2.0
        assert_eq!(cuts.len(), 1);
        cuts.clear();
        // Two turns and a bit in one step: two cuts.
        c.moved(3.2 + 2.0 * std::f64::consts::TAU + 0.1, 20.0, &mut cuts);
        assert_eq!(cuts.iter().map(|c| c.turn).collect::<Vec<_>>(), vec![1, 2]);
        assert!(cuts[0].film_rad < cuts[1].film_rad);
    }

    #[test]
    fn the_mark_before_a_cut_is_found_far_out_and_below_zero() {
        let c = cutter();
        for k in [-40i64, -1, 0, 1, 7, 12_345] {
            let start = c.eye.mark_start(k, 0.0);
            assert_eq!(c.mark_before(start), k);
            assert_eq!(c.mark_before(start + 1.0), k);
            assert_eq!(c.mark_before(start - 1e-9), k - 1);
        }
    }
}
