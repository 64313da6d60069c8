//! A fault-injecting wrapper around any transport, driven by a seeded generator so a failing
//! test replays exactly.
use drives::CanFrame;

use super::{CanTransport, TransportError};
use crate::pacer::MonoTime;

/// What to inject.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultPlan {
    /// Probability that a sent frame is lost.
    pub drop_tx: f64,
    /// Probability that a received frame is lost.
    pub drop_rx: f64,
    /// Probability that a sent frame goes out twice.
    pub duplicate_tx: f64,
}

/// Counts of what was injected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FaultCounts {
    pub dropped_tx: u64,
    pub dropped_rx: u64,
    pub duplicated_tx: u64,
}

/// A transport that loses, duplicates or cuts traffic on purpose.
#[derive(Debug)]
pub struct Faulty<T> {
    inner: T,
    plan: FaultPlan,
    rng: fastrand::Rng,
    /// While set, nothing goes out and nothing comes in (a pulled cable).
    pub cut: bool,
    pub counts: FaultCounts,
}

impl<T: CanTransport> Faulty<T> {
    pub fn new(inner: T, plan: FaultPlan, seed: u64) -> Self {
        Self {
            inner,
            plan,
            rng: fastrand::Rng::with_seed(seed),
            cut: false,
            counts: FaultCounts::default(),
        }
    }

    /// The wrapped transport.
    pub fn inner_mut(&mut self) -> &mut T {
        &mut self.inner
    }
}

impl<T: CanTransport> CanTransport for Faulty<T> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        if self.cut || self.rng.f64() < self.plan.drop_tx {
            self.counts.dropped_tx += 1;
            return Ok(());
        }
        self.inner.send(frame)?;
        if self.rng.f64() < self.plan.duplicate_tx {
            self.counts.duplicated_tx += 1;
            self.inner.send(frame)?;
        }
        Ok(())
    }

    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        loop {
            match self.inner.recv_until(deadline)? {
                Some(_) if self.cut => self.counts.dropped_rx += 1,
                Some(_) if self.rng.f64() < self.plan.drop_rx => self.counts.dropped_rx += 1,
                other => return Ok(other),
            }
        }
    }

    fn name(&self) -> &str {
        self.inner.name()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::memory::MemoryBus;

    fn run(seed: u64) -> (usize, FaultCounts) {
        let bus = MemoryBus::new();
        let mut tx = Faulty::new(
            bus.endpoint(),
            FaultPlan {
                drop_tx: 0.1,
                duplicate_tx: 0.05,
                ..Default::default()
            },
            seed,
        );
        let mut rx = bus.endpoint();
        for i in 0..1000u16 {
            tx.send(&CanFrame::new(0x200, &i.to_le_bytes()).unwrap())
                .unwrap();
        }
        let mut n = 0;
        while rx.try_recv().unwrap().is_some() {
            n += 1;
        }
        (n, tx.counts)
    }

    #[test]
    fn injection_is_seeded_and_counted() {
        let (n, c) = run(7);
        assert_eq!(n as u64, 1000 - c.dropped_tx + c.duplicated_tx);
        assert!(c.dropped_tx > 50 && c.dropped_tx < 150, "{c:?}");
        assert!(c.duplicated_tx > 20 && c.duplicated_tx < 90, "{c:?}");
        assert_eq!(run(7), (n, c), "same seed, same faults");
    }

    #[test]
    fn a_cut_bus_passes_nothing() {
        let bus = MemoryBus::new();
        let mut a = Faulty::new(bus.endpoint(), FaultPlan::default(), 1);
        let mut b = bus.endpoint();
        a.cut = true;
        a.send(&CanFrame::new(0x80, &[]).unwrap()).unwrap();
        assert_eq!(b.try_recv().unwrap(), None);
        b.send(&CanFrame::new(0x181, &[1]).unwrap()).unwrap();
        assert_eq!(a.try_recv().unwrap(), None);
        a.cut = false;
        b.send(&CanFrame::new(0x181, &[2]).unwrap()).unwrap();
        assert_eq!(a.try_recv().unwrap().unwrap().data(), &[2]);
    }
}
