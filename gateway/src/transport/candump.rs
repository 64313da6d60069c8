//! A wrapper that logs every frame sent and received in can-utils' `candump -L` format (the
//! format itself is `drives::candump`, which also reads such logs back as fixtures).
use std::io::Write;

use drives::CanFrame;

use super::{CanTransport, TransportError};
use crate::pacer::MonoTime;

/// Logs traffic of the wrapped transport to `log`.
#[derive(Debug)]
pub struct Recorder<T, W> {
    inner: T,
    log: W,
}

impl<T: CanTransport, W: Write + Send> Recorder<T, W> {
    pub fn new(inner: T, log: W) -> Self {
        Self { inner, log }
    }

    /// The log writer (for example to flush it).
    pub fn log_mut(&mut self) -> &mut W {
        &mut self.log
    }

    fn record(&mut self, frame: &CanFrame) {
        let at = MonoTime::now().to_instant();
        let line = drives::candump::format_line(at, self.inner.name(), frame);
        // Logging is a debugging aid: a full disk must not stop the bus.
        let _ = writeln!(self.log, "{line}");
    }
}

impl<T: CanTransport, W: Write + Send> CanTransport for Recorder<T, W> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        self.inner.send(frame)?;
        self.record(frame);
        Ok(())
    }

    fn send_many(&mut self, frames: &[CanFrame]) -> Result<usize, TransportError> {
        let n = self.inner.send_many(frames)?;
        for f in &frames[..n] {
            self.record(f);
        }
        Ok(n)
    }

    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        let got = self.inner.recv_until(deadline)?;
        if let Some(f) = &got {
            self.record(f);
        }
        Ok(got)
    }

    fn name(&self) -> &str {
        self.inner.name()
    }

    // The kernel's cyclic frames come back on the receive side, where they are recorded.
    fn start_cyclic(
        &mut self,
        frames: &[CanFrame],
        period: std::time::Duration,
    ) -> Result<bool, TransportError> {
        self.inner.start_cyclic(frames, period)
    }

    fn received_at(&self) -> Option<MonoTime> {
        self.inner.received_at()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::memory::MemoryBus;

    #[test]
    fn traffic_both_ways_is_logged_and_reads_back() {
        let bus = MemoryBus::new();
        let mut rec = Recorder::new(bus.endpoint(), Vec::new());
        let mut other = bus.endpoint();
        let out = CanFrame::new(0x601, &[0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]).unwrap();
        let back = CanFrame::new(0x581, &[0x43, 0x18, 0x10, 0x01, 0x60, 0x03, 0, 0]).unwrap();
        rec.send(&out).unwrap();
        other.send(&back).unwrap();
        assert_eq!(rec.try_recv().unwrap(), Some(back));
        let text = String::from_utf8(rec.log_mut().clone()).unwrap();
        let lines: Vec<_> = text.lines().collect();
        assert_eq!(lines.len(), 2);
        let (_, iface, f0) = drives::candump::parse_line(lines[0]).unwrap();
        let (_, _, f1) = drives::candump::parse_line(lines[1]).unwrap();
        assert_eq!((iface.as_str(), f0, f1), ("memory", out, back));
    }
}
