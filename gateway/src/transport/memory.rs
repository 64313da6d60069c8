//! An in-memory CAN bus: every frame sent by one endpoint reaches every other endpoint, in
//! order, as on SocketCAN (a sender does not receive its own frames).
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::sync::{Arc, Mutex};

use drives::CanFrame;

use super::{CanTransport, TransportError};
use crate::pacer::MonoTime;

#[derive(Debug, Default)]
struct Hub {
    endpoints: Vec<(usize, Sender<CanFrame>)>,
    next_id: usize,
}

/// The bus. Clone it to hand it around; [`MemoryBus::endpoint`] attaches a new endpoint.
#[derive(Debug, Clone, Default)]
pub struct MemoryBus {
    hub: Arc<Mutex<Hub>>,
}

impl MemoryBus {
    pub fn new() -> Self {
        Self::default()
    }

    /// A new endpoint; it receives every frame sent after this call by the other endpoints.
    pub fn endpoint(&self) -> MemoryEndpoint {
        let (tx, rx) = channel();
        let mut hub = self.hub.lock().unwrap_or_else(|p| p.into_inner());
        let id = hub.next_id;
        hub.next_id += 1;
        hub.endpoints.push((id, tx));
        MemoryEndpoint {
            id,
            hub: self.hub.clone(),
            rx,
        }
    }
}

/// One endpoint of a [`MemoryBus`].
#[derive(Debug)]
pub struct MemoryEndpoint {
    id: usize,
    hub: Arc<Mutex<Hub>>,
    rx: Receiver<CanFrame>,
}

impl CanTransport for MemoryEndpoint {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        let mut hub = self.hub.lock().unwrap_or_else(|p| p.into_inner());
        // Endpoints that were dropped are forgotten.
        hub.endpoints
            .retain(|(id, tx)| *id == self.id || tx.send(*frame).is_ok());
        Ok(())
    }

    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        let left = deadline.since(MonoTime::now());
        if left.is_zero() {
            return match self.rx.try_recv() {
                Ok(f) => Ok(Some(f)),
                Err(TryRecvError::Empty) => Ok(None),
                Err(TryRecvError::Disconnected) => Err(TransportError::Disconnected),
            };
        }
        match self.rx.recv_timeout(left) {
            Ok(f) => Ok(Some(f)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(TransportError::Disconnected),
        }
    }

    fn name(&self) -> &str {
        "memory"
    }
}

impl Drop for MemoryEndpoint {
    fn drop(&mut self) {
        let mut hub = self.hub.lock().unwrap_or_else(|p| p.into_inner());
        hub.endpoints.retain(|(id, _)| *id != self.id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u16, b: u8) -> CanFrame {
        CanFrame::new(id, &[b]).unwrap()
    }

    #[test]
    fn every_other_endpoint_gets_every_frame_in_order() {
        let bus = MemoryBus::new();
        let (mut a, mut b, mut c) = (bus.endpoint(), bus.endpoint(), bus.endpoint());
        for i in 0..10 {
            a.send(&f(0x180, i)).unwrap();
        }
        for ep in [&mut b, &mut c] {
            for i in 0..10 {
                assert_eq!(ep.try_recv().unwrap(), Some(f(0x180, i)));
            }
            assert_eq!(ep.try_recv().unwrap(), None);
        }
        assert_eq!(a.try_recv().unwrap(), None, "no echo to the sender");
    }

    #[test]
    fn recv_until_times_out() {
        let bus = MemoryBus::new();
        let mut a = bus.endpoint();
        let _b = bus.endpoint();
        let deadline = MonoTime::now().plus(std::time::Duration::from_millis(2));
        assert_eq!(a.recv_until(deadline).unwrap(), None);
        assert!(MonoTime::now() >= deadline);
    }

    #[test]
    fn a_dropped_endpoint_does_not_break_the_bus() {
        let bus = MemoryBus::new();
        let mut a = bus.endpoint();
        let b = bus.endpoint();
        let mut c = bus.endpoint();
        drop(b);
        a.send(&f(0x701, 5)).unwrap();
        assert_eq!(c.try_recv().unwrap(), Some(f(0x701, 5)));
    }
}
