//! The touch probe of the simulated drive (CiA 402-2 60B8h..60BBh) and the photo eye that
//! feeds it: what print-mark registration reads, the film axis' position latched at the
//! instant a printed mark passes the eye.
//!
//! **Photo eye** (node key `photo_eye`, [`PhotoEyeConfig`], load-side radians of the encoder
//! position, as the switches): mark `k` occupies `[p_k, p_k + mark_width_rad)`, `p_k =
//! first_mark_rad + k * (pitch_rad + drift_rad_per_mark) + n_k + adjust`, `n_k` the print's
//! noise (uniform in `±noise_rad` from `seed` and `k`); the marks listed in `missing` are not
//! printed. The eye's input is 1 while the position is inside a printed
//! mark it sees, and shows in 60FDh bit 16 ([`PHOTO_EYE_INPUT`], manufacturer-specific) in
//! every state and mode. A positive edge is the input going from 0 to 1 whichever way the
//! film moves: at `p_k` moving positive, at `p_k + mark_width_rad` moving negative.
//! 2010h (manufacturer, for tests): sub 1 "mark adjust" (INTEGER32, microradians) is the
//! `adjust` above from the moment it is written (the print shifting on the film; a mark that
//! moves under or away from the eye changes its input there and then); sub 2 "skip marks"
//! (UNSIGNED8) hides the next N printed marks the eye would see (no edge on entering or
//! leaving them) and counts down to 0 as they pass.
//!
//! **Touch probe 1** (60B8h function, 60B9h status, 60BAh/60BBh the positions latched at the
//! positive/negative edge, in 6064h's units: counts, the home shift and the 32-bit wrap of
//! 6064h, without the encoder noise of 2005h, which is a fault on 6064h only). 60B8h: bit 0
//! enable; bit 1 0 = the first edge (single), 1 = every edge (continuous); bits 2..3 the
//! trigger: 00 the photo eye, 01 the encoder's zero impulse (the index pulse of the switches
//! table, a pulse: a positive and a negative edge at the same position), 10/11 (60D0h, reserved)
//! nothing (enabled, never latches); bit 4/5 sample the positive/negative edge; the other bits
//! (touch probe 2, reserved) are ignored. 60B9h: bit 0 enabled, bit 1/2 a positive/negative
//! edge value stored, bit 6/7 toggled at each new positive/negative value (so a master that
//! reads 60B9h by PDO sees each new latch in continuous mode, where bits 1/2 stay set; two
//! latches of one kind between two of its reads cancel out, as on real drives). Single mode:
//! the first edge after arming stores and sets bit 1 (2); later edges of that kind are ignored
//! until sampling is re-armed: bit 4 (5) set again, or bit 0 set again, which clears bit 1 (2)
//! (bits 1 and the trigger are read at each edge, so switching to continuous resumes at once).
//! Clearing bit 0 clears the whole status (the values stay).
//!
//! **The latch** is exact: each integration step of the plant hands the drive its start and
//! end positions ([`SimNode::plant_moved`](crate::node::SimNode::plant_moved)); every mark
//! edge between them, in the order the film passes them, is an edge of the input at the
//! crossing position (the linear interpolation of the step's motion at the edge, which is the
//! edge itself), latched in counts, rounded. Not the sample at the end of the step, which at
//! speed is many counts further. It works in every mode and every CiA 402 state (a film pulled
//! by hand through a disabled drive is latched), as long as 60B8h enables it. A step that
//! passes more than [`MAX_MARKS_PER_STEP`] pitches resolves only the last of them (a photo eye's
//! switching frequency: at the 250 us drive loop that is 4 million marks a second).

use crate::config::{PhotoEyeConfig, SwitchConfig};

/// 60FDh bit 16 (manufacturer-specific, CiA 402-2 leaves bits 16..31 to the maker): the photo
/// eye's input, 1 while a printed mark it sees is under it.
pub const PHOTO_EYE_INPUT: u32 = 1 << 16;

/// The most mark pitches (or index pulse periods) one integration step resolves; the marks
/// passed before the last this many are not seen.
pub const MAX_MARKS_PER_STEP: f64 = 1000.0;

use drives::cia402::touch_probe::{function, status};

/// An edge of a touch probe input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edge {
    /// The input went from 0 to 1 (a positive edge); else from 1 to 0.
    pub rising: bool,
    /// Where it happened (rad, the encoder's load position).
    pub at_rad: f64,
}

/// What triggers the touch probe (60B8h bits 2..3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// 00: touch probe 1 input, the photo eye.
    PhotoEye,
    /// 01: the encoder's zero impulse (index pulse).
    Index,
    /// 10 (60D0h) or 11 (reserved): not simulated, never triggers.
    Other,
}

impl PhotoEyeConfig {
    /// From one mark's start to the next (rad): the pitch plus the drift.
    pub fn period_rad(&self) -> f64 {
        self.pitch_rad + self.drift_rad_per_mark
    }

    /// Where mark `k` starts (rad) with the mark adjust `adjust_rad`, its print noise included.
    pub fn mark_start(&self, k: i64, adjust_rad: f64) -> f64 {
        self.first_mark_rad + k as f64 * self.period_rad() + self.noise(k) + adjust_rad
    }

    /// Mark `k`'s print noise (rad): uniform in `±noise_rad`, from `seed` and `k` alone
    /// (splitmix64), so every run prints the same film.
    pub fn noise(&self, k: i64) -> f64 {
        if self.noise_rad == 0.0 {
            return 0.0;
        }
        let mut z = self.seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        let u = (z >> 11) as f64 / (1u64 << 53) as f64;
        (2.0 * u - 1.0) * self.noise_rad
    }

    /// Whether mark `k` is printed.
    pub fn printed(&self, k: i64) -> bool {
        !self.missing.contains(&k)
    }

    /// The index of the mark that starts at or before `pos`, near enough (rounding may put it
    /// one off: callers look at its neighbours too); saturating, never panics.
    fn index_near(&self, pos: f64, adjust_rad: f64) -> i64 {
        ((pos - self.first_mark_rad - adjust_rad) / self.period_rad()).floor() as i64
    }

    /// The printed mark under the eye at `pos`, if any.
    pub fn mark_at(&self, pos: f64, adjust_rad: f64) -> Option<i64> {
        let k = self.index_near(pos, adjust_rad);
        (k.saturating_sub(1)..=k.saturating_add(1))
            .find(|&k| {
                let s = self.mark_start(k, adjust_rad);
                pos >= s && pos < s + self.mark_width_rad
            })
            .filter(|&k| self.printed(k))
    }
}

/// The photo eye's state: the printed mark under it and whether it sees it.
///
/// Calling contract: [`travel`](Self::travel) for each integration step of the plant, with
/// the configuration and the 2010h values in force; a zero-length travel updates the input to
/// a new adjust (or initialises the eye) where the film stands.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PhotoEye {
    /// The printed mark under the eye and whether the eye sees it (not one it skipped).
    under: Option<(i64, bool)>,
    /// Whether the eye has looked at the film yet (the first look makes no edge).
    started: bool,
}

impl PhotoEye {
    /// The input level: a printed mark the eye sees is under it.
    pub fn level(&self) -> bool {
        matches!(self.under, Some((_, true)))
    }

    /// The film moved from `from` to `to` (rad) with the mark adjust `adjust_rad`; `skip` is
    /// 2010h sub 2, counted down as marks are skipped. Each edge of the input goes to `out`,
    /// in the order the film passes them.
    pub fn travel(
        &mut self,
        cfg: &PhotoEyeConfig,
        adjust_rad: f64,
        skip: &mut u8,
        from: f64,
        to: f64,
        out: &mut impl FnMut(Edge),
    ) {
        let period = cfg.period_rad();
        if !(from.is_finite() && to.is_finite() && period > 0.0 && adjust_rad.is_finite()) {
            return;
        }
        let mut from = from;
        let span = MAX_MARKS_PER_STEP * period;
        if (to - from).abs() > span {
            // Too fast to resolve: the eye starts over where the last marks begin.
            from = to - (to - from).signum() * span;
            self.started = false;
        }
        let here = cfg.mark_at(from, adjust_rad);
        if !self.started {
            self.started = true;
            self.under = here.map(|k| (k, true));
        } else {
            self.enter(here, from, skip, out);
        }
        let w = cfg.mark_width_rad;
        // At most the marks within `span`, plus the neighbours rounding may add.
        let n = ((to - from).abs() / period).ceil() as i64 + 3;
        if to > from {
            // Moving positive a start is entered, an end left, each in (from, to].
            let k0 = cfg.index_near(from, adjust_rad).saturating_sub(1);
            for i in 0..n {
                let k = k0.saturating_add(i);
                let s = cfg.mark_start(k, adjust_rad);
                if s > to {
                    break;
                }
                if cfg.printed(k) {
                    if s > from {
                        self.enter(Some(k), s, skip, out);
                    }
                    if s + w > from && s + w <= to {
                        self.enter(None, s + w, skip, out);
                    }
                }
            }
        } else if to < from {
            // Moving negative an end is entered, a start left, each in (to, from].
            let k0 = cfg.index_near(from, adjust_rad).saturating_add(1);
            for i in 0..n {
                let k = k0.saturating_sub(i);
                let s = cfg.mark_start(k, adjust_rad);
                if s + w <= to {
                    break;
                }
                if cfg.printed(k) {
                    if s + w <= from {
                        self.enter(Some(k), s + w, skip, out);
                    }
                    if s > to && s <= from {
                        self.enter(None, s, skip, out);
                    }
                }
            }
        }
    }

    /// The eye is now over `mark` (none: between marks) at `at` (rad): a negative edge if it
    /// left a mark it saw, a positive one if it entered a mark it sees (one `skip` hides).
    fn enter(&mut self, mark: Option<i64>, at: f64, skip: &mut u8, out: &mut impl FnMut(Edge)) {
        if self.under.map(|(k, _)| k) == mark {
            return;
        }
        if self.level() {
            out(Edge {
                rising: false,
                at_rad: at,
            });
        }
        self.under = match mark {
            None => None,
            Some(k) if *skip > 0 => {
                *skip -= 1;
                Some((k, false))
            }
            Some(k) => {
                out(Edge {
                    rising: true,
                    at_rad: at,
                });
                Some((k, true))
            }
        };
    }
}

/// The encoder's zero impulses passed moving from `from` to `to` (rad), the pulses being
/// `period_rad` apart from the switches' `index_offset_rad`: each a positive and a negative
/// edge at the pulse, in the order passed. As [`SwitchConfig::index_crossed`]: a pulse at
/// `from` does not count (it was passed on arriving there), one at `to` does.
pub fn index_edges(
    sw: &SwitchConfig,
    period_rad: f64,
    from: f64,
    to: f64,
    out: &mut impl FnMut(Edge),
) {
    if !(period_rad.is_finite() && period_rad > 0.0 && from.is_finite() && to.is_finite()) {
        return;
    }
    let span = MAX_MARKS_PER_STEP * period_rad;
    let from = if (to - from).abs() > span {
        to - (to - from).signum() * span
    } else {
        from
    };
    let near = ((from - sw.index_offset_rad) / period_rad).floor() as i64;
    let n = ((to - from).abs() / period_rad).ceil() as i64 + 3;
    let pulse = |k: i64| sw.index_offset_rad + k as f64 * period_rad;
    let mut emit = |x: f64| {
        for rising in [true, false] {
            out(Edge { rising, at_rad: x });
        }
    };
    if to > from {
        let k0 = near.saturating_sub(1);
        for x in (0..n).map(|i| pulse(k0.saturating_add(i))) {
            if x > to {
                break;
            }
            if x > from {
                emit(x);
            }
        }
    } else if to < from {
        let k0 = near.saturating_add(2);
        for x in (0..n).map(|i| pulse(k0.saturating_sub(i))) {
            if x < to {
                break;
            }
            if x < from {
                emit(x);
            }
        }
    }
}

/// Touch probe 1: the function in force (60B8h) and what it has latched (60B9h..60BBh).
///
/// Calling contract: [`set_function`](Self::set_function) with 60B8h whenever it may have
/// changed (after every input), [`edge`](Self::edge) for each edge of the source's input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TouchProbe {
    function: u16,
    status: u16,
    positive: i32,
    negative: i32,
    /// Single mode: the positive (negative) edge will be stored.
    armed: [bool; 2],
}

impl TouchProbe {
    /// 60B9h.
    pub fn status(&self) -> u16 {
        self.status
    }

    /// 60BAh: the position at the last positive edge stored (counts).
    pub fn positive(&self) -> i32 {
        self.positive
    }

    /// 60BBh: the position at the last negative edge stored (counts).
    pub fn negative(&self) -> i32 {
        self.negative
    }

    /// The trigger source, `None` while the probe is disabled.
    pub fn source(&self) -> Option<Source> {
        if self.function & function::ENABLE == 0 {
            return None;
        }
        Some(match self.function & function::SOURCE {
            0 => Source::PhotoEye,
            function::SOURCE_INDEX => Source::Index,
            _ => Source::Other,
        })
    }

    /// 60B8h is `f`: enabling, disabling and arming by its changes. Whether 60B9h changed.
    pub fn set_function(&mut self, f: u16) -> bool {
        let old = std::mem::replace(&mut self.function, f);
        let before = self.status;
        // A bit set now that was not set while enabled: enabling arms what is sampled.
        let rose = |bit: u16| f & bit != 0 && (old & bit == 0 || old & function::ENABLE == 0);
        if f & function::ENABLE == 0 {
            self.status = 0;
            self.armed = [false; 2];
            return self.status != before;
        }
        self.status |= status::ENABLED;
        for (i, (sample, stored)) in [
            (function::POSITIVE, status::POSITIVE_STORED),
            (function::NEGATIVE, status::NEGATIVE_STORED),
        ]
        .into_iter()
        .enumerate()
        {
            if rose(sample) {
                self.armed[i] = true;
                self.status &= !stored;
            } else if f & sample == 0 {
                self.armed[i] = false;
            }
        }
        self.status != before
    }

    /// An edge (`rising`: positive) of the source's input at `counts`: stored if the function
    /// samples that edge and, in single mode, is armed. Whether it was stored.
    pub fn edge(&mut self, rising: bool, counts: i32) -> bool {
        let f = self.function;
        let (i, sample, stored, toggle) = if rising {
            (
                0,
                function::POSITIVE,
                status::POSITIVE_STORED,
                status::POSITIVE_TOGGLE,
            )
        } else {
            (
                1,
                function::NEGATIVE,
                status::NEGATIVE_STORED,
                status::NEGATIVE_TOGGLE,
            )
        };
        let continuous = f & function::CONTINUOUS != 0;
        if f & function::ENABLE == 0 || f & sample == 0 || !(continuous || self.armed[i]) {
            return false;
        }
        if rising {
            self.positive = counts;
        } else {
            self.negative = counts;
        }
        self.status = (self.status | stored) ^ toggle;
        if !continuous {
            self.armed[i] = false;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eye() -> PhotoEyeConfig {
        PhotoEyeConfig {
            first_mark_rad: 0.3,
            pitch_rad: 1.0,
            mark_width_rad: 0.1,
            drift_rad_per_mark: 0.0,
            missing: vec![2],
            noise_rad: 0.0,
            seed: 0,
        }
    }

    /// The print's noise: within its bound, the same for the same seed, another film for
    /// another seed, and the eye's edges where the noisy marks are.
    #[test]
    fn a_noisy_print_is_the_same_film_every_run() {
        let noisy = |seed| PhotoEyeConfig {
            noise_rad: 0.02,
            seed,
            missing: vec![],
            ..eye()
        };
        let (a, b) = (noisy(7), noisy(8));
        let n: Vec<f64> = (0..200).map(|k| a.noise(k)).collect();
        assert!(n.iter().all(|x| x.abs() <= 0.02), "{n:?}");
        assert!(n.iter().any(|x| *x > 0.01) && n.iter().any(|x| *x < -0.01));
        assert_eq!(n, (0..200).map(|k| noisy(7).noise(k)).collect::<Vec<_>>());
        assert!((0..200).any(|k| a.noise(k) != b.noise(k)));
        let mut skip = 0;
        let e = edges(&a, 0.0, &mut skip, &[0.0, 2.5, 5.5]);
        let want: Vec<(bool, f64)> = (0..6)
            .flat_map(|k| {
                let s = 0.3 + k as f64 + a.noise(k);
                [(true, s), (false, s + 0.1)]
            })
            .collect();
        assert!(close(&e, &want), "{e:?}");
        assert_eq!(eye().noise(3), 0.0, "no noise by default");
    }

    /// The edges of a travel from `from` through each of `to`, starting from a fresh eye.
    fn edges(cfg: &PhotoEyeConfig, adjust: f64, skip: &mut u8, path: &[f64]) -> Vec<(bool, f64)> {
        let mut e = PhotoEye::default();
        let mut v = Vec::new();
        for w in path.windows(2) {
            e.travel(cfg, adjust, skip, w[0], w[1], &mut |x: Edge| {
                v.push((x.rising, x.at_rad))
            });
        }
        v
    }

    fn close(a: &[(bool, f64)], b: &[(bool, f64)]) -> bool {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| x.0 == y.0 && (x.1 - y.1).abs() < 1e-12)
    }

    #[test]
    fn marks_and_their_edges_both_ways() {
        let c = eye();
        assert_eq!(c.mark_at(0.3, 0.0), Some(0));
        assert_eq!(c.mark_at(0.4, 0.0), None, "the end is outside");
        assert_eq!(c.mark_at(-0.65, 0.0), Some(-1));
        assert_eq!(c.mark_at(2.35, 0.0), None, "mark 2 is missing");
        let drifting = PhotoEyeConfig {
            drift_rad_per_mark: 0.1,
            ..eye()
        };
        assert!((drifting.mark_start(3, 0.01) - (0.3 + 3.0 * 1.1 + 0.01)).abs() < 1e-12);
        assert_eq!(drifting.mark_at(3.62, 0.01), Some(3));
        assert_eq!(drifting.mark_at(3.32, 0.01), None);
        let mut skip = 0;
        // Positive, in one step across marks 0 and 1, then across the missing 2 to 3.
        let e = edges(&c, 0.0, &mut skip, &[0.0, 1.5, 3.5]);
        let want = [
            (true, 0.3),
            (false, 0.4),
            (true, 1.3),
            (false, 1.4),
            (true, 3.3),
            (false, 3.4),
        ];
        assert!(close(&e, &want), "{e:?}");
        // Negative: the positive edge is the mark's end.
        let e = edges(&c, 0.0, &mut skip, &[1.5, -0.5]);
        assert!(
            close(&e, &[(true, 1.4), (false, 1.3), (true, 0.4), (false, 0.3)]),
            "{e:?}"
        );
        // A step ending on a start is inside; one ending on an end is out.
        let e = edges(&c, 0.0, &mut skip, &[0.0, 0.3, 0.4]);
        assert!(close(&e, &[(true, 0.3), (false, 0.4)]), "{e:?}");
        // Turning back inside a mark.
        let e = edges(&c, 0.0, &mut skip, &[0.0, 0.35, 0.2]);
        assert!(close(&e, &[(true, 0.3), (false, 0.3)]), "{e:?}");
    }

    #[test]
    fn skipped_marks_and_the_adjust() {
        let c = eye();
        let mut skip = 1;
        let e = edges(&c, 0.0, &mut skip, &[0.0, 1.5]);
        assert!(close(&e, &[(true, 1.3), (false, 1.4)]), "{e:?}");
        assert_eq!(skip, 0);
        let e = edges(&c, 0.05, &mut skip, &[0.0, 0.5]);
        assert!(close(&e, &[(true, 0.35), (false, 0.45)]), "{e:?}");
        // A mark moved under the standing eye is an edge where it stands.
        let mut e = PhotoEye::default();
        let mut v = Vec::new();
        let mut out = |x: Edge| v.push((x.rising, x.at_rad));
        e.travel(&c, 0.0, &mut skip, 0.25, 0.25, &mut out);
        assert!(!e.level());
        e.travel(&c, -0.06, &mut skip, 0.25, 0.25, &mut out);
        assert!(e.level());
        assert!(close(&v, &[(true, 0.25)]), "{v:?}");
    }

    #[test]
    fn too_many_marks_in_a_step_resolve_the_last() {
        let c = eye();
        let mut skip = 0;
        let e = edges(&c, 0.0, &mut skip, &[0.0, 5000.0]);
        assert_eq!(e.len(), 2 * 1000, "{}", e.len());
        assert!((e.last().unwrap().1 - 4999.4).abs() < 1e-9);
    }

    #[test]
    fn index_pulses_are_a_positive_and_a_negative_edge() {
        let sw = SwitchConfig {
            index_offset_rad: 0.1,
            ..SwitchConfig::default()
        };
        let run = |from, to| {
            let mut v = Vec::new();
            index_edges(&sw, 1.0, from, to, &mut |e: Edge| {
                v.push((e.rising, e.at_rad))
            });
            v
        };
        assert!(close(
            &run(0.1, 2.1),
            &[(true, 1.1), (false, 1.1), (true, 2.1), (false, 2.1)]
        ));
        assert!(close(&run(0.1, -0.9), &[(true, -0.9), (false, -0.9)]));
        assert!(run(0.2, 0.9).is_empty());
    }

    #[test]
    fn single_continuous_rearm_and_disable() {
        let mut p = TouchProbe::default();
        assert!(!p.edge(true, 5), "disabled");
        assert!(p.set_function(0x11));
        assert_eq!(p.status(), 0x01);
        assert!(!p.edge(false, 6), "negative edge not sampled");
        assert!(p.edge(true, 7));
        assert_eq!((p.status(), p.positive()), (0x43, 7));
        assert!(!p.edge(true, 8), "single: not re-armed");
        p.set_function(0x01);
        p.set_function(0x11);
        assert_eq!(p.status(), 0x41, "re-armed: bit 1 cleared, the toggle kept");
        assert!(p.edge(true, 9));
        assert_eq!((p.status(), p.positive()), (0x03, 9));
        // Continuous, both edges.
        p.set_function(0x33);
        assert!(p.edge(false, 10) && p.edge(false, 11) && p.edge(true, 12));
        assert_eq!(p.status(), 0x47, "{:02X}", p.status());
        assert_eq!((p.positive(), p.negative()), (12, 11));
        p.set_function(0x32);
        assert_eq!(p.status(), 0, "disabled: the whole status cleared");
        assert_eq!(p.source(), None);
        p.set_function(0x35);
        assert_eq!(p.source(), Some(Source::Index));
        p.set_function(0x3D);
        assert_eq!(p.source(), Some(Source::Other));
    }
}
