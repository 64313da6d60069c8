//! The cycle pacer: wakes a dedicated thread at absolute deadlines `start + k * period`.
//!
//! Why not tokio's timer: its wheel has millisecond granularity, so a 1 ms `interval` is late by
//! about a period at the median on our machines. The pacer instead sleeps with
//! `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` to just before the deadline and spins the
//! last few tens of microseconds. Deadlines are absolute, so lateness never accumulates into
//! drift: after a late wake-up the next deadline is still `start + (k + 1) * period`.
//!
//! Overruns: when a wake-up is later than a whole period (the machine was descheduled), the
//! missed deadlines are skipped, not replayed in a burst, and counted in [`Tick::missed`]; the
//! cycle counter still advances by one per tick, and the next deadline stays on the grid.
//!
//! Real-time hints: [`request_realtime`] asks for `SCHED_FIFO` and locked memory. On a line PC
//! (PREEMPT_RT kernel, a user with rtprio) it succeeds; elsewhere it fails and the caller logs it.
#![allow(unsafe_code)]

use std::time::Duration;

/// A reading of `CLOCK_MONOTONIC` in nanoseconds: the time base of the cycle and of the
/// protocol state machines that are fed `now`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct MonoTime(pub u64);

impl MonoTime {
    /// The current monotonic time.
    pub fn now() -> Self {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
        Self(ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
    }

    /// `self + d`.
    pub fn plus(self, d: Duration) -> Self {
        Self(self.0 + d.as_nanos() as u64)
    }

    /// `self - earlier`, zero if `earlier` is later.
    pub fn since(self, earlier: Self) -> Duration {
        Duration::from_nanos(self.0.saturating_sub(earlier.0))
    }

    /// Microseconds, the unit the protocol state machines use.
    pub fn as_micros(self) -> u64 {
        self.0 / 1000
    }

    /// The same time as the protocol state machines' `Instant` (microseconds).
    pub fn to_instant(self) -> drives::Instant {
        drives::Instant::from_micros(self.as_micros())
    }

    /// A protocol `Instant` as a monotonic time.
    pub fn from_instant(t: drives::Instant) -> Self {
        Self(t.as_micros() * 1000)
    }
}

/// Sleeps until the absolute monotonic time `t` (returns at once if `t` has passed).
pub fn sleep_until(t: MonoTime) {
    let ts = libc::timespec {
        tv_sec: (t.0 / 1_000_000_000) as libc::time_t,
        tv_nsec: (t.0 % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// One wake-up of the pacer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Cycle counter: 0 for the first tick, then one more per tick.
    pub cycle: u64,
    /// The deadline this tick was due at.
    pub deadline: MonoTime,
    /// How late the wake-up was against its deadline.
    pub lateness: Duration,
    /// Deadlines skipped before this one because the previous wake-up overran them.
    pub missed: u64,
}

/// Wakes the calling thread at `start + k * period`, k = 0, 1, 2, ...
#[derive(Debug)]
pub struct Pacer {
    period: Duration,
    spin: Duration,
    next: MonoTime,
    cycle: u64,
}

impl Pacer {
    /// A pacer whose first deadline is one period from now. `spin` is the busy-wait margin
    /// before each deadline (zero sleeps all the way; 50 us is a good value on a line PC).
    pub fn new(period: Duration, spin: Duration) -> Self {
        assert!(!period.is_zero(), "pacer period must be positive");
        Self {
            period,
            spin: spin.min(period),
            next: MonoTime::now().plus(period),
            cycle: 0,
        }
    }

    /// The cycle period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// Blocks until the next deadline and reports the wake-up.
    pub fn wait(&mut self) -> Tick {
        let deadline = self.next;
        if !self.spin.is_zero() {
            sleep_until(MonoTime(
                deadline.0.saturating_sub(self.spin.as_nanos() as u64),
            ));
            while MonoTime::now() < deadline {
                std::hint::spin_loop();
            }
        } else {
            sleep_until(deadline);
        }
        let woke = MonoTime::now();
        let lateness = woke.since(deadline);
        let period_ns = self.period.as_nanos() as u64;
        // Skip deadlines that have already passed entirely; keep the grid.
        let missed = lateness.as_nanos() as u64 / period_ns;
        self.next = MonoTime(deadline.0 + (missed + 1) * period_ns);
        let tick = Tick {
            cycle: self.cycle,
            deadline,
            lateness,
            missed,
        };
        self.cycle += 1;
        tick
    }
}

/// Why real-time scheduling could not be had.
#[derive(Debug, thiserror::Error)]
pub enum RealtimeError {
    #[error(
        "SCHED_FIFO priority {priority} refused: {source} (needs CAP_SYS_NICE or an rtprio limit)"
    )]
    Scheduler {
        priority: i32,
        source: std::io::Error,
    },
    #[error("mlockall refused: {0} (needs CAP_IPC_LOCK or a memlock limit)")]
    LockMemory(std::io::Error),
}

/// Asks for `SCHED_FIFO` at `priority` for the calling thread and locks the process' memory.
pub fn request_realtime(priority: i32) -> Result<(), RealtimeError> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        return Err(RealtimeError::Scheduler {
            priority,
            source: std::io::Error::last_os_error(),
        });
    }
    // SAFETY: plain flags, no pointers.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Err(RealtimeError::LockMemory(std::io::Error::last_os_error()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_stay_on_the_absolute_grid() {
        let period = Duration::from_millis(1);
        let mut pacer = Pacer::new(period, Duration::ZERO);
        let first = pacer.wait();
        let mut last = first;
        let mut cycles = 1;
        while cycles < 20 {
            last = pacer.wait();
            cycles += 1;
        }
        // Every deadline is first + n * period, whatever the lateness of the wake-ups.
        let offset = last.deadline.0 - first.deadline.0;
        assert_eq!(offset % 1_000_000, 0, "deadline left the grid: {offset} ns");
        assert!(offset >= 19 * 1_000_000);
        assert_eq!(last.cycle, 19);
    }

    #[test]
    fn an_overrun_skips_missed_deadlines_instead_of_bursting() {
        let period = Duration::from_millis(1);
        let mut pacer = Pacer::new(period, Duration::ZERO);
        pacer.wait();
        std::thread::sleep(Duration::from_millis(5)); // a 5 ms stall
        let t = pacer.wait();
        assert!(t.missed >= 4, "missed {}", t.missed);
        let next = pacer.wait();
        assert_eq!(next.cycle, t.cycle + 1);
        assert_eq!((next.deadline.0 - t.deadline.0) % 1_000_000, 0);
        assert!(next.deadline > t.deadline);
    }

    #[test]
    fn monotime_arithmetic() {
        let a = MonoTime(1_500_000);
        assert_eq!(a.plus(Duration::from_micros(500)), MonoTime(2_000_000));
        assert_eq!(MonoTime(2_000_000).since(a), Duration::from_micros(500));
        assert_eq!(a.since(MonoTime(2_000_000)), Duration::ZERO);
        assert_eq!(a.as_micros(), 1500);
    }
}
