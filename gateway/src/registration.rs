//! Print-mark registration on an axis of the bus (`[bus.axis.registration]`): the drive's
//! touch probe 1 latches the axis' position at each print mark (60B8h = 0x13 at boot, every
//! leading edge), TPDO3 brings the probe's status (60B9h) and the latched position (60BAh),
//! and the rule of [`control::motion::registration`] turns each mark into a phase shift of
//! the axis against its master.
//!
//! # What the axis does
//!
//! - A new latch is a TPDO3 whose 60B9h bit 6 differs from the last one's with bit 1 (a
//!   positive-edge value stored) set; the first TPDO3 after a boot only sets the reference.
//!   Two marks between two TPDO3s would cancel out in bit 6, but TPDO3 is event-driven: the
//!   drive sends one frame a mark (at 200 products a minute, 3.3 a second).
//! - 60BAh is 32 bits and wraps as 6064h does: it is unwrapped against the axis' continuous
//!   position (the latch is at most a few products behind it, far less than 2^31 counts).
//! - The registration runs while the PLC holds command bit 13 and the axis is geared to its
//!   virtual master, in sync: the film moves `ratio` film units per master unit, so a mark
//!   latched at film position `f_mark` with the film now at `f_now` and the master at `m_now`
//!   was seen at master position `m_now - (f_now - f_mark) / ratio`. A mark latched while it
//!   does not run is dropped unjudged; the product count starts afresh each time it starts.
//! - A mark is judged in a cycle with a fresh position (TPDO1 arrived), so that `f_now` and
//!   `m_now` are of the same SYNC.
//! - The first mark after it starts is a mark search ([`Registration::capture`]): accepted
//!   whatever its error, up to half a pitch, so that the phase the film was coupled at is
//!   corrected once; the window applies from the next mark on.
//! - Each accepted mark's error (times the gain) is started as a phase shift (MC_Phasing)
//!   once the master is in the correction zone and no shift runs: over `phase_distance`, or,
//!   for a shift larger than the window (a capture), over `phase_distance x |shift| /
//!   window`, so that no correction drives the film faster than a window-sized one.
//! - A product with no accepted mark repeats the last mark's correction (the controller's
//!   flywheel); `missed_alarm` of them in a row raise the alarm. It stays until the PLC sets
//!   bit 13 again (a rising edge), which also zeroes the counters.
use control::motion::registration::{MarkOutcome, Registration};

use drives::cia402::touch_probe::status::{POSITIVE_STORED, POSITIVE_TOGGLE};

use crate::settings::RegistrationSettings;

/// Bits of an axis' `registration` input register.
pub mod bits {
    /// Registration runs: bit 13 of the command is set and the axis is geared in sync.
    pub const ACTIVE: u16 = 1 << 0;
    /// `missed_alarm` marks were missed in a row (until bit 13 is set again).
    pub const ALARM: u16 = 1 << 1;
    /// A mark's correction waits for the correction zone.
    pub const PENDING: u16 = 1 << 2;
}

/// What the axis gives the registration each cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cycle {
    /// Command bit 13 is set, and whether it rose this cycle.
    pub on: bool,
    pub rising: bool,
    /// Film units per master unit, while the axis is geared in sync (else none).
    pub ratio: Option<f64>,
    /// The master's position as it is (not as the axis sees it through its phase shifts).
    pub master: Option<f64>,
    /// The axis' measured position [user units], and whether it is of this cycle.
    pub film: f64,
    pub fresh: bool,
    /// User units per encoder count.
    pub user_per_count: f64,
    /// A phase shift is being applied.
    pub shifting: bool,
}

/// The registration's figures for the PLC, since bit 13 last rose.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct View {
    pub bits: u16,
    /// The last accepted mark's error [master units]: positive, the mark came late.
    pub last_error: f64,
    /// The last correction started [master units] (a phase shift of the axis).
    pub last_correction: f64,
    pub accepted: u64,
    pub ignored: u64,
    pub missed: u64,
    /// Marks latched, judged or not.
    pub latched: u64,
}

/// The registration of one axis (module doc).
#[derive(Debug, Clone)]
pub struct AxisRegistration {
    settings: RegistrationSettings,
    /// The rule while it runs, and whether its first mark (the capture) was taken.
    rule: Option<Registration>,
    captured: bool,
    /// 60B9h of the last TPDO3 (none before the first).
    probe_status: Option<u16>,
    /// A new latch [continuous counts], not judged yet.
    latch: Option<i64>,
    /// The counts of the runs of the rule that ended since bit 13 rose.
    before: View,
    view: View,
    /// The alarm was raised (or cleared) and the engine has not taken the change yet.
    alarm_change: Option<bool>,
}

impl AxisRegistration {
    pub fn new(settings: RegistrationSettings) -> AxisRegistration {
        AxisRegistration {
            settings,
            rule: None,
            captured: false,
            probe_status: None,
            latch: None,
            before: View::default(),
            view: View::default(),
            alarm_change: None,
        }
    }

    /// The master distance a correction of `shift` is applied over (module doc).
    pub fn phase_distance(&self, shift: f64) -> f64 {
        let s = self.settings;
        s.phase_distance * (shift.abs() / s.config.window).max(1.0)
    }

    /// TPDO3: the probe's status and its positive-edge latch, unwrapped [continuous counts].
    pub fn probe(&mut self, status: u16, latch_counts: i64) {
        let toggled = self
            .probe_status
            .is_some_and(|s| (s ^ status) & POSITIVE_TOGGLE != 0);
        self.probe_status = Some(status);
        if toggled && status & POSITIVE_STORED != 0 {
            self.latch = Some(latch_counts);
            self.view.latched += 1;
        }
    }

    /// The drive booted again: its probe starts over.
    pub fn drive_rebooted(&mut self) {
        self.probe_status = None;
        self.latch = None;
    }

    /// One cycle: the phase shift to start now [master units], if one is due.
    pub fn step(&mut self, c: Cycle) -> Option<f64> {
        if c.rising {
            let was_alarm = self.view.bits & bits::ALARM != 0;
            self.rule = None;
            self.before = View::default();
            self.view = View::default();
            if was_alarm {
                self.alarm_change = Some(false);
            }
        }
        let (Some(ratio), Some(master), true) = (c.ratio, c.master, c.on) else {
            self.stop();
            return None;
        };
        if self.rule.is_none() {
            self.captured = false;
        }
        let rule = self.rule.get_or_insert_with(|| {
            Registration::new(self.settings.config).expect("validated with the settings")
        });
        if c.fresh {
            if let Some(latch) = self.latch.take() {
                let f_mark = latch as f64 * c.user_per_count;
                let m_mark = Registration::master_at_mark(f_mark, c.film, master, ratio);
                let outcome = if self.captured {
                    rule.mark(m_mark)
                } else {
                    rule.capture(m_mark)
                };
                if let MarkOutcome::Accepted { error, .. } = outcome {
                    self.view.last_error = error;
                    self.captured = true;
                }
            }
        }
        let shift = rule.step(master, c.shifting);
        if let Some(s) = shift {
            self.view.last_correction = s;
        }
        self.update_view(true);
        shift
    }

    /// The rule stops (bit 13 cleared, or out of sync): its counts are kept, the alarm too.
    fn stop(&mut self) {
        self.latch = None;
        if self.rule.is_some() {
            self.update_view(false);
            self.before = self.view;
            self.rule = None;
        }
        self.view.bits &= !(bits::ACTIVE | bits::PENDING);
    }

    fn update_view(&mut self, active: bool) {
        let Some(rule) = &self.rule else { return };
        let s = rule.status();
        let was_alarm = self.view.bits & bits::ALARM != 0;
        let alarm = was_alarm || s.alarm;
        self.view.accepted = self.before.accepted + s.accepted;
        self.view.ignored = self.before.ignored + s.ignored;
        self.view.missed = self.before.missed + s.missed;
        let bit = |on: bool, b: u16| if on { b } else { 0 };
        self.view.bits = bit(active, bits::ACTIVE)
            | bit(alarm, bits::ALARM)
            | bit(active && s.pending, bits::PENDING);
        if alarm && !was_alarm {
            self.alarm_change = Some(true);
        }
    }

    pub fn view(&self) -> View {
        self.view
    }

    /// Marks missed in a row now (0 when the rule does not run).
    pub fn missed_in_row(&self) -> u32 {
        self.rule.as_ref().map_or(0, |r| r.status().missed_in_row)
    }

    /// The alarm was raised (`true`) or cleared by the PLC (`false`) since the last call.
    pub fn take_alarm_change(&mut self) -> Option<bool> {
        self.alarm_change.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::motion::registration::RegistrationConfig;

    /// 250 mm products, the mark due at 0, a 20 mm window, corrections from 160 to 240 mm,
    /// full gain, the alarm after 3 missed; the film 1:1 with the master, 0.01 mm a count.
    fn reg() -> AxisRegistration {
        AxisRegistration::new(RegistrationSettings {
            config: RegistrationConfig {
                pitch: 250.0,
                expected: 0.0,
                window: 20.0,
                correct_from: 160.0,
                correct_to: 240.0,
                gain: 1.0,
                missed_alarm: 3,
            },
            phase_distance: 40.0,
        })
    }

    fn cycle(master: f64) -> Cycle {
        Cycle {
            on: true,
            rising: false,
            ratio: Some(1.0),
            master: Some(master),
            film: master,
            fresh: true,
            user_per_count: 0.01,
            shifting: false,
        }
    }

    #[test]
    fn a_toggled_latch_is_judged_and_corrected_in_the_zone() {
        let mut r = reg();
        r.probe(0x01, 0); // enabled: the reference, no mark
        assert_eq!(r.view().latched, 0);
        assert_eq!(r.step(cycle(1000.0)), None);
        r.captured = true; // past the mark search
                           // The mark of product 4 latched at film 1003 mm (100 300 counts), seen now at 1010.
        r.probe(0x01 | POSITIVE_STORED | POSITIVE_TOGGLE, 100_300);
        assert_eq!(r.step(cycle(1010.0)), None, "not in the zone yet");
        let v = r.view();
        assert_eq!((v.latched, v.accepted), (1, 1));
        assert!((v.last_error - 3.0).abs() < 1e-9, "{v:?}");
        assert_eq!(v.bits, bits::ACTIVE | bits::PENDING);
        let shift = r.step(cycle(1170.0)).expect("in the zone");
        assert!((shift - 3.0).abs() < 1e-9);
        assert_eq!(r.view().last_correction, shift);
        // The same status again (an event timer's repeat): no new mark.
        r.probe(0x01 | POSITIVE_STORED | POSITIVE_TOGGLE, 100_300);
        assert_eq!(r.view().latched, 1);
    }

    #[test]
    fn the_ratio_maps_the_film_back_to_the_master() {
        let mut r = reg();
        r.probe(0x01, 0);
        r.step(cycle(1000.0));
        r.captured = true;
        // Film at 2 mm a master mm: latched 8 mm of film back is 4 master mm back.
        r.probe(0x43, 201_200);
        let c = Cycle {
            ratio: Some(2.0),
            film: 2020.0,
            ..cycle(1010.0)
        };
        r.step(c);
        assert!((r.view().last_error - 6.0).abs() < 1e-9, "{:?}", r.view());
    }

    #[test]
    fn three_products_without_a_mark_raise_the_alarm_until_bit_13_rises() {
        let mut r = reg();
        r.probe(0x01, 0);
        let mut m = 1000.0;
        while m < 1600.0 {
            r.step(cycle(m));
            m += 1.0;
        }
        let v = r.view();
        assert!(v.bits & bits::ALARM != 0, "{v:?}");
        assert_eq!(v.missed, 3);
        assert_eq!(r.take_alarm_change(), Some(true));
        assert_eq!(r.take_alarm_change(), None);
        // Bit 13 cleared: the rule stops, the alarm stays.
        r.step(Cycle {
            on: false,
            ..cycle(m)
        });
        assert_eq!(r.view().bits, bits::ALARM);
        // Set again: cleared, counters zero.
        r.step(Cycle {
            rising: true,
            ..cycle(m)
        });
        assert_eq!(r.view().bits & bits::ALARM, 0);
        assert_eq!(r.view().missed, 0);
        assert_eq!(r.take_alarm_change(), Some(false));
    }

    /// The first mark after the start is taken whatever its error (the film was coupled at
    /// any phase), and applied over a distance that keeps its speed a window's; the next
    /// mark as far off is ignored.
    #[test]
    fn the_first_mark_is_a_search_and_the_window_applies_after_it() {
        let mut r = reg();
        r.probe(0x01, 0);
        r.step(cycle(1000.0));
        // 90 mm late: outside the 20 mm window, taken as the capture.
        r.probe(0x43, 109_000);
        r.step(cycle(1100.0));
        assert_eq!((r.view().accepted, r.view().ignored), (1, 0));
        let shift = r.step(cycle(1170.0)).expect("in the zone");
        assert!((shift - 90.0).abs() < 1e-9);
        assert!((r.phase_distance(shift) - 40.0 * 90.0 / 20.0).abs() < 1e-9);
        assert_eq!(r.phase_distance(5.0), 40.0);
        // Product 5's mark as late: ignored now.
        r.probe(0x03, 134_000);
        r.step(cycle(1345.0));
        assert_eq!((r.view().accepted, r.view().ignored), (1, 1));
    }

    #[test]
    fn a_mark_latched_out_of_sync_is_dropped_and_a_stale_position_waits() {
        let mut r = reg();
        r.probe(0x01, 0);
        r.probe(0x43, 100_300);
        r.step(Cycle {
            ratio: None,
            ..cycle(1010.0)
        });
        assert_eq!(r.view().accepted, 0);
        r.step(cycle(1011.0));
        assert_eq!(r.view().accepted, 0, "dropped, not judged later");
        r.captured = true;
        r.probe(0x03, 105_300);
        r.step(Cycle {
            fresh: false,
            ..cycle(1060.0)
        });
        assert_eq!(
            r.view().accepted + r.view().ignored,
            0,
            "waits for a fresh sample"
        );
        r.step(cycle(1061.0));
        assert_eq!(r.view().ignored, 1, "53 mm late: outside the window");
    }
}
