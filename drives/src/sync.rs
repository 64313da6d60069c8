//! The SYNC object (CiA 301 §7.2.5): COB-ID from 1005h (default 080h), period from 1006h
//! (communication cycle period, µs), and the optional counter of 1019h (synchronous counter
//! overflow value, 2..=240; 0 = no counter, the SYNC then carries no data).

use crate::frame::{CanFrame, CanId};
use crate::time::Instant;
use core::time::Duration;
use thiserror::Error;

/// A received SYNC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sync {
    /// The counter, when the producer sends one.
    pub counter: Option<u8>,
}

impl Sync {
    /// Decodes a SYNC received on `cob` (0 or 1 data byte).
    pub fn from_frame(cob: CanId, frame: &CanFrame) -> Option<Sync> {
        if frame.id() != cob || frame.is_remote() {
            return None;
        }
        match frame.data() {
            [] => Some(Sync { counter: None }),
            [c] => Some(Sync { counter: Some(*c) }),
            _ => None,
        }
    }
}

/// Invalid SYNC producer parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum SyncConfigError {
    /// 1019h must be 0 or 2..=240.
    #[error("synchronous counter overflow value {0} is reserved (use 0 or 2..=240)")]
    Overflow(u8),
    /// A period of zero produces nothing.
    #[error("SYNC period must be positive")]
    Period,
}

/// A SYNC producer. Calling contract: `start(now)`, then `handle_timeout(now)` whenever
/// `poll_timeout` has passed, then `poll_transmit`.
#[derive(Debug)]
pub struct SyncProducer {
    cob: u16,
    period: Duration,
    overflow: u8,
    counter: u8,
    next: Option<Instant>,
    pending: Option<CanFrame>,
}

impl SyncProducer {
    /// A stopped producer on 11-bit `cob` with `period` and counter overflow `overflow`.
    pub fn new(cob: u16, period: Duration, overflow: u8) -> Result<Self, SyncConfigError> {
        if overflow == 1 || overflow > 240 {
            return Err(SyncConfigError::Overflow(overflow));
        }
        if period.is_zero() {
            return Err(SyncConfigError::Period);
        }
        Ok(SyncProducer {
            cob: cob & 0x7FF,
            period,
            overflow,
            counter: 1,
            next: None,
            pending: None,
        })
    }

    /// Starts producing; the first SYNC is sent at `now`. The counter restarts at 1.
    pub fn start(&mut self, now: Instant) {
        self.next = Some(now);
        self.counter = 1;
    }

    /// Stops producing.
    pub fn stop(&mut self) {
        self.next = None;
    }

    /// The next SYNC instant.
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.next
    }

    /// Produces the SYNC that is due.
    pub fn handle_timeout(&mut self, now: Instant) {
        let Some(next) = self.next else { return };
        if now < next {
            return;
        }
        let frame = if self.overflow == 0 {
            CanFrame::std(self.cob, &[])
        } else {
            let c = self.counter;
            self.counter = if c >= self.overflow { 1 } else { c + 1 };
            CanFrame::std(self.cob, &[c])
        };
        self.pending = Some(frame);
        let n = next + self.period;
        self.next = Some(if n <= now { now + self.period } else { n });
    }

    /// The SYNC to send.
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.pending.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn frame_round_trip(overflow in 2u8..=240, n in 1usize..500) {
            let mut p = SyncProducer::new(0x80, Duration::from_millis(1), overflow).unwrap();
            p.start(Instant::ZERO);
            let mut last = 0u8;
            for i in 0..n {
                p.handle_timeout(Instant::from_millis(i as u64));
                let f = p.poll_transmit().unwrap();
                let c = Sync::from_frame(CanId::Standard(0x80), &f).unwrap().counter.unwrap();
                prop_assert!((1..=overflow).contains(&c));
                prop_assert_eq!(c, if last == overflow { 1 } else { last + 1 });
                last = c;
            }
        }
    }

    #[test]
    fn counter_wraps_at_overflow() {
        assert_eq!(
            SyncProducer::new(0x80, Duration::from_millis(1), 1).unwrap_err(),
            SyncConfigError::Overflow(1)
        );
        let mut p = SyncProducer::new(0x80, Duration::from_millis(1), 3).unwrap();
        assert_eq!(p.poll_timeout(), None);
        p.start(Instant::ZERO);
        let mut seen = vec![];
        for ms in 0..5 {
            p.handle_timeout(Instant::from_millis(ms));
            let f = p.poll_transmit().unwrap();
            seen.push(
                Sync::from_frame(CanId::Standard(0x80), &f)
                    .unwrap()
                    .counter
                    .unwrap(),
            );
        }
        assert_eq!(seen, [1, 2, 3, 1, 2]);
        assert_eq!(p.poll_timeout(), Some(Instant::from_millis(5)));
    }

    #[test]
    fn without_counter_the_sync_is_empty() {
        let mut p = SyncProducer::new(0x80, Duration::from_millis(10), 0).unwrap();
        p.start(Instant::ZERO);
        p.handle_timeout(Instant::ZERO);
        assert_eq!(p.poll_transmit().unwrap().data(), &[] as &[u8]);
        p.handle_timeout(Instant::from_millis(9));
        assert!(p.poll_transmit().is_none());
    }
}
