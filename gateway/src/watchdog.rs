//! The PLC watchdog: the gateway stops the motion when it loses the PLC.
//!
//! Rules (README, "The PLC watchdog"):
//! - It is armed by the PLC's first write (before it, the demo pattern may run with no PLC).
//!   From then on `gateway.watchdog` (holding register 0) must change at least every
//!   `modbus.watchdog_timeout_ms` ([`DEFAULT_TIMEOUT_MS`] by default; 0 turns the watchdog
//!   off, which the gateway logs as a WARN at start).
//! - It expires when the value has not changed for longer than the timeout (a PLC that hangs,
//!   or whose connection went silent), and at once when the connection holding control closes
//!   (the connection that committed the last write: [`crate::image::PlcConnection`]).
//! - While expired, every axis and arm group of the bus is quick-stopped (enable kept: it
//!   ramps down at its acceleration limit and holds), and so is every virtual master (its start
//!   bit kept, so no edge: it stays at standstill when the PLC is back, until a new start);
//!   heaters are left as they are.
//! - Recovered: the value changes again (a change after the expiry, on any connection). That
//!   clears `watchdog_expired` (gateway.status bit 0), but the motion commanded before the
//!   expiry is not resumed: the motion bits of each axis (jog +/-, start move) and group
//!   (start move, pattern) that are still set stay inhibited for that axis or group until the
//!   PLC clears them; setting one again (a fresh rising edge after the recovery) commands new
//!   motion. Edges made while expired start nothing. Enable, quick stop, halt and fault reset
//!   act as written at once.
//! - Each expiry and each recovery is one [`WatchdogEvent`] ([`Watchdog::take_event`]), never
//!   one per cycle: the runner logs it (a WARN, an INFO), formatting only then.
use std::time::Duration;

use drives::Instant;

use crate::image::{
    command_bits as cb, group_command_bits as gb, master_command_bits as mb, AxisCommand,
    CommandImage, GroupCommand, MasterCommand,
};

/// The default timeout [ms]: a PLC task cycle of up to a few hundred milliseconds feeds it
/// comfortably, and an axis jogging at its default velocity limit (20 rad/s) travels at most
/// 10 rad before the stop begins.
pub const DEFAULT_TIMEOUT_MS: u64 = 500;

/// The motion bits inhibited after an expiry until the PLC sets them anew.
pub const AXIS_MOTION_BITS: u16 = cb::JOG_POSITIVE | cb::JOG_NEGATIVE | cb::START_MOVE;
pub const GROUP_MOTION_BITS: u16 = gb::START_MOVE | gb::PATTERN;

/// What the watchdog tells the process image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WatchdogState {
    /// The motion is stopped (gateway.status bit 0).
    pub expired: bool,
    /// The last watchdog value seen (gateway.watchdog_echo).
    pub echo: u16,
}

/// Why the watchdog expired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExpiryCause {
    /// `gateway.watchdog` did not change for longer than the timeout.
    Timeout,
    /// The connection holding control closed.
    ConnectionClosed,
}

/// A change of the watchdog's state, reported once per transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogEvent {
    /// Motion stops: the PLC was lost. `unchanged_for`: since the value last changed.
    Expired {
        cause: ExpiryCause,
        timeout: Duration,
        unchanged_for: Duration,
        echo: u16,
    },
    /// The PLC feeds it again (motion waits for fresh edges), after `expired_for`.
    Recovered { expired_for: Duration, echo: u16 },
}

/// The watchdog of one bus runner.
#[derive(Debug, Clone)]
pub struct Watchdog {
    timeout: Option<Duration>,
    /// The value seen last and when it last changed; `None` until the PLC's first write.
    seen: Option<(u16, Instant)>,
    /// The count of lost controllers seen (see [`crate::image::ProcessImage::controller_lost`]).
    lost_seen: u64,
    expired: bool,
    /// Per axis and group: the motion bits inhibited since the last expiry.
    axis_latch: Vec<u16>,
    group_latch: Vec<u16>,
    /// When it expired last.
    expired_at: Option<Instant>,
    /// The transition of the last [`Watchdog::observe`], not yet taken.
    event: Option<WatchdogEvent>,
}

impl Watchdog {
    /// A watchdog with `timeout` (`None`: off, it never expires).
    pub fn new(timeout: Option<Duration>) -> Self {
        Self {
            timeout,
            seen: None,
            lost_seen: 0,
            expired: false,
            axis_latch: Vec::new(),
            group_latch: Vec::new(),
            expired_at: None,
            event: None,
        }
    }

    /// One cycle's observation: the PLC's commands (`None` before its first write), the count
    /// of lost controllers and the time.
    pub fn observe(
        &mut self,
        commands: Option<&CommandImage>,
        controller_lost: u64,
        now: Instant,
    ) -> WatchdogState {
        let (Some(timeout), Some(c)) = (self.timeout, commands) else {
            return self.state();
        };
        let Some((value, since)) = self.seen else {
            // Armed by the first write.
            self.seen = Some((c.watchdog, now));
            if controller_lost != self.lost_seen {
                self.lost_seen = controller_lost;
                self.expire(ExpiryCause::ConnectionClosed, timeout, Duration::ZERO, now);
            }
            return self.state();
        };
        let unchanged = now.saturating_since(since);
        if controller_lost != self.lost_seen {
            // The connection holding control closed: expired at once, whatever it wrote last.
            self.lost_seen = controller_lost;
            self.seen = Some((c.watchdog, now));
            self.expire(ExpiryCause::ConnectionClosed, timeout, unchanged, now);
        } else if c.watchdog != value {
            self.seen = Some((c.watchdog, now));
            if self.expired {
                self.expired = false;
                self.event = Some(WatchdogEvent::Recovered {
                    expired_for: self
                        .expired_at
                        .map_or(Duration::ZERO, |t| now.saturating_since(t)),
                    echo: c.watchdog,
                });
            }
        } else if unchanged > timeout {
            self.expire(ExpiryCause::Timeout, timeout, unchanged, now);
        }
        self.state()
    }

    /// The expiry or recovery the last [`Watchdog::observe`] made, once (a later transition
    /// replaces one not taken).
    pub fn take_event(&mut self) -> Option<WatchdogEvent> {
        self.event.take()
    }

    fn expire(&mut self, cause: ExpiryCause, timeout: Duration, unchanged: Duration, now: Instant) {
        if !self.expired {
            self.expired_at = Some(now);
            self.event = Some(WatchdogEvent::Expired {
                cause,
                timeout,
                unchanged_for: unchanged,
                echo: self.seen.map_or(0, |(v, _)| v),
            });
        }
        self.expired = true;
        self.axis_latch
            .iter_mut()
            .for_each(|l| *l = AXIS_MOTION_BITS);
        self.group_latch
            .iter_mut()
            .for_each(|l| *l = GROUP_MOTION_BITS);
    }

    /// The state after the last [`Watchdog::observe`].
    pub fn state(&self) -> WatchdogState {
        WatchdogState {
            expired: self.expired,
            echo: self.seen.map_or(0, |(v, _)| v),
        }
    }

    /// Applies the watchdog to this cycle's commands of the bus' axes and groups: while
    /// expired, enable and quick stop only; after a recovery, without the motion bits still
    /// held from before the expiry.
    pub fn gate(&mut self, axes: &mut [Option<AxisCommand>], groups: &mut [Option<GroupCommand>]) {
        let fill = if self.expired { u16::MAX } else { 0 };
        self.axis_latch.resize(axes.len(), fill & AXIS_MOTION_BITS);
        self.group_latch
            .resize(groups.len(), fill & GROUP_MOTION_BITS);
        for (c, latch) in axes.iter_mut().zip(&mut self.axis_latch) {
            let Some(c) = c else { continue };
            if self.expired {
                c.command = (c.command & cb::ENABLE) | cb::QUICK_STOP;
            } else {
                *latch &= c.command;
                c.command &= !*latch;
            }
        }
        for (c, latch) in groups.iter_mut().zip(&mut self.group_latch) {
            let Some(c) = c else { continue };
            if self.expired {
                c.command = (c.command & gb::ENABLE) | gb::QUICK_STOP;
            } else {
                *latch &= c.command;
                c.command &= !*latch;
            }
        }
    }
}

impl Watchdog {
    /// Quick-stops every virtual master while expired (see the module doc); the other bits
    /// are left as written, so a start bit held through the expiry is no new edge after it.
    pub fn gate_masters(&self, masters: &mut [Option<MasterCommand>]) {
        if self.expired {
            for c in masters.iter_mut().flatten() {
                c.command |= mb::QUICK_STOP;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_expired_watchdog_quick_stops_the_virtual_masters() {
        let mut w = Watchdog::new(Some(200 * MS));
        let img = image(7, cb::ENABLE, 0);
        let start = MasterCommand {
            command: mb::START,
            ..Default::default()
        };
        let mut masters = [Some(start), None];
        w.observe(Some(&img), 0, at(1000));
        w.gate_masters(&mut masters);
        assert_eq!(masters[0].unwrap().command, mb::START, "not expired");
        w.observe(Some(&img), 0, at(1201));
        w.gate_masters(&mut masters);
        assert_eq!(masters[0].unwrap().command, mb::START | mb::QUICK_STOP);
        assert_eq!(
            masters[1], None,
            "a master the PLC never wrote stays unwritten"
        );
    }

    const MS: Duration = Duration::from_millis(1);

    fn at(ms: u64) -> Instant {
        Instant::from_millis(ms)
    }

    fn image(watchdog: u16, axis_bits: u16, group_bits: u16) -> CommandImage {
        CommandImage {
            watchdog,
            axes: vec![AxisCommand {
                command: axis_bits,
                ..Default::default()
            }],
            groups: vec![GroupCommand {
                command: group_bits,
                ..Default::default()
            }],
            heaters: vec![],
            masters: vec![],
        }
    }

    /// The bus' slices of `img` after the watchdog: (axis bits, group bits).
    fn gated(w: &mut Watchdog, img: &CommandImage) -> (u16, u16) {
        let mut axes = vec![Some(img.axes[0])];
        let mut groups = vec![Some(img.groups[0])];
        w.gate(&mut axes, &mut groups);
        (axes[0].unwrap().command, groups[0].unwrap().command)
    }

    #[test]
    fn before_the_first_write_it_never_expires_and_off_it_never_does() {
        let mut w = Watchdog::new(Some(200 * MS));
        for t in 0..2000 {
            assert!(!w.observe(None, 0, at(t)).expired);
        }
        let mut off = Watchdog::new(None);
        let img = image(0, cb::ENABLE | cb::JOG_POSITIVE, 0);
        for t in 0..2000 {
            assert!(!off.observe(Some(&img), t / 100, at(t)).expired);
            assert_eq!(gated(&mut off, &img).0, img.axes[0].command);
        }
    }

    #[test]
    fn it_expires_when_the_value_stays_for_longer_than_the_timeout() {
        let mut w = Watchdog::new(Some(200 * MS));
        let mut img = image(7, cb::ENABLE, 0);
        assert_eq!(w.observe(Some(&img), 0, at(1000)).echo, 7);
        assert!(
            !w.observe(Some(&img), 0, at(1200)).expired,
            "200 ms: not yet"
        );
        assert!(w.observe(Some(&img), 0, at(1201)).expired);
        img.watchdog = 8;
        let s = w.observe(Some(&img), 0, at(1300));
        assert_eq!(
            s,
            WatchdogState {
                expired: false,
                echo: 8
            }
        );
        // Fed every 150 ms: never expires.
        for k in 0..100u16 {
            img.watchdog = 100 + k;
            assert!(
                !w.observe(Some(&img), 0, at(1300 + 150 * u64::from(k)))
                    .expired
            );
        }
    }

    /// Every observation from `t0` to `t1` ms (every ms, the value fed by `feed`), with the
    /// events taken after each.
    fn events(
        w: &mut Watchdog,
        img: &mut CommandImage,
        lost: impl Fn(u64) -> u64,
        feed: impl Fn(u64) -> Option<u16>,
        (t0, t1): (u64, u64),
    ) -> Vec<(u64, WatchdogEvent)> {
        let mut out = Vec::new();
        for t in t0..t1 {
            if let Some(v) = feed(t) {
                img.watchdog = v;
            }
            w.observe(Some(img), lost(t), at(t));
            if let Some(e) = w.take_event() {
                out.push((t, e));
            }
        }
        out
    }

    #[test]
    fn each_expiry_and_recovery_is_one_event() {
        let mut w = Watchdog::new(Some(200 * MS));
        let mut img = image(1, cb::ENABLE, 0);
        // Fed every 100 ms for 1 s: nothing; then silent for 1 s: one expiry after 200 ms,
        // none for the 800 expired cycles after it; fed again: one recovery.
        let fed = |t: u64| (t < 1000 && t.is_multiple_of(100)).then_some(t as u16 + 1);
        let ev = events(&mut w, &mut img, |_| 0, fed, (0, 2000));
        assert_eq!(
            ev,
            [(
                1101,
                WatchdogEvent::Expired {
                    cause: ExpiryCause::Timeout,
                    timeout: 200 * MS,
                    unchanged_for: 201 * MS,
                    echo: 901,
                }
            )]
        );
        let ev = events(&mut w, &mut img, |_| 0, |t| Some(t as u16), (2000, 3000));
        assert_eq!(
            ev,
            [(
                2000,
                WatchdogEvent::Recovered {
                    expired_for: 899 * MS,
                    echo: 2000
                }
            )]
        );
        // The connection closes (while fed): one expiry at once, with its cause.
        let ev = events(
            &mut w,
            &mut img,
            |t| u64::from(t >= 3050),
            |t| Some(t as u16),
            (3000, 3100),
        );
        assert_eq!(ev.len(), 2, "{ev:?}");
        assert_eq!(
            ev[0],
            (
                3050,
                WatchdogEvent::Expired {
                    cause: ExpiryCause::ConnectionClosed,
                    timeout: 200 * MS,
                    unchanged_for: MS,
                    echo: 3050,
                }
            )
        );
        // Fed at the next cycle (another connection): recovered.
        assert!(matches!(ev[1], (3051, WatchdogEvent::Recovered { .. })));
        // A connection closing while already expired by the timeout: no second expiry.
        let ev = events(
            &mut w,
            &mut img,
            |t| 1 + u64::from(t >= 3500),
            |_| None,
            (3100, 4000),
        );
        assert_eq!(ev.len(), 1, "{ev:?}");
        assert!(matches!(
            ev[0],
            (
                3300,
                WatchdogEvent::Expired {
                    cause: ExpiryCause::Timeout,
                    ..
                }
            )
        ));
        // Off: never an event.
        let mut off = Watchdog::new(None);
        let ev = events(&mut off, &mut img, |t| t / 100, |_| None, (0, 2000));
        assert!(ev.is_empty());
    }

    #[test]
    fn the_connection_holding_control_closing_expires_it_at_once() {
        let mut w = Watchdog::new(Some(1000 * MS));
        let mut img = image(1, cb::ENABLE, 0);
        w.observe(Some(&img), 0, at(0));
        img.watchdog = 2;
        assert!(!w.observe(Some(&img), 0, at(10)).expired);
        assert!(w.observe(Some(&img), 1, at(11)).expired, "lost: at once");
        assert!(w.observe(Some(&img), 1, at(500)).expired, "stays expired");
        img.watchdog = 3; // a PLC (the same or another) feeds it again
        assert!(!w.observe(Some(&img), 1, at(501)).expired);
        // A PLC that wrote and closed before the watchdog's first look.
        let mut w = Watchdog::new(Some(1000 * MS));
        assert!(w.observe(Some(&img), 1, at(0)).expired);
    }

    /// The measured fault of issue 16: after an expiry, writing a new watchdog value resumed
    /// the latched jog. Now the jog stays inhibited until the PLC releases it and sets it
    /// again; the same for a held start bit and a group's pattern.
    #[test]
    fn recovering_resumes_no_latched_motion_until_a_fresh_edge() {
        let mut w = Watchdog::new(Some(200 * MS));
        let jog = cb::ENABLE | cb::JOG_POSITIVE | cb::START_MOVE;
        let pattern = gb::ENABLE | gb::PATTERN;
        let mut img = image(1, jog, pattern);
        w.observe(Some(&img), 0, at(0));
        assert_eq!(gated(&mut w, &img), (jog, pattern), "passed while fed");
        assert!(w.observe(Some(&img), 0, at(300)).expired);
        assert_eq!(
            gated(&mut w, &img),
            (cb::ENABLE | cb::QUICK_STOP, gb::ENABLE | gb::QUICK_STOP)
        );
        // Fed again: recovered, but the bits held since before the expiry do nothing.
        img.watchdog = 2;
        assert!(!w.observe(Some(&img), 0, at(301)).expired);
        for t in 302..1302 {
            img.watchdog = t as u16;
            w.observe(Some(&img), 0, at(t));
            assert_eq!(gated(&mut w, &img), (cb::ENABLE, gb::ENABLE), "at {t} ms");
        }
        // The jog and the pattern released, then set again: a fresh edge commands motion.
        // The start bit, still held all along, stays inhibited until it is released too.
        img.axes[0].command = cb::ENABLE | cb::START_MOVE;
        img.groups[0].command = gb::ENABLE;
        assert_eq!(gated(&mut w, &img), (cb::ENABLE, gb::ENABLE));
        img.axes[0].command = jog | cb::JOG_NEGATIVE;
        img.groups[0].command = pattern;
        assert_eq!(
            gated(&mut w, &img),
            (cb::ENABLE | cb::JOG_NEGATIVE | cb::JOG_POSITIVE, pattern)
        );
        img.axes[0].command = cb::ENABLE;
        gated(&mut w, &img);
        img.axes[0].command = cb::ENABLE | cb::START_MOVE;
        assert_eq!(gated(&mut w, &img).0, cb::ENABLE | cb::START_MOVE);
    }

    #[test]
    fn a_bit_released_and_set_again_while_expired_is_still_inhibited() {
        let mut w = Watchdog::new(Some(200 * MS));
        let mut img = image(1, cb::ENABLE | cb::JOG_POSITIVE, 0);
        w.observe(Some(&img), 0, at(0));
        gated(&mut w, &img);
        w.observe(Some(&img), 0, at(300));
        img.axes[0].command = cb::ENABLE;
        gated(&mut w, &img);
        img.axes[0].command = cb::ENABLE | cb::JOG_POSITIVE;
        gated(&mut w, &img);
        img.watchdog = 2;
        w.observe(Some(&img), 0, at(301));
        assert_eq!(
            gated(&mut w, &img).0,
            cb::ENABLE,
            "edges made while expired start nothing"
        );
    }
}
