//! CAN transports: where the protocol state machines' frames go out and come in.
//!
//! One trait, [`CanTransport`], with (the smoltcp shape):
//! - [`socketcan::SocketCanTransport`]: a Linux SocketCAN interface (`can0`, `vcan0`);
//! - [`memory::MemoryBus`]: an in-memory bus for fast deterministic tests and the embedded
//!   `sim` default, with SocketCAN's delivery rule (every other endpoint gets every frame);
//! - [`faulty::Faulty`]: a wrapper that drops, duplicates or cuts traffic from a seeded
//!   generator, to test what a bad cable or a dying drive does;
//! - [`candump::Recorder`]: a wrapper that logs traffic in candump's format.
//!
//! The calls are blocking with a deadline because the control cycle runs on a dedicated thread
//! paced by absolute deadlines (see [`crate::pacer`]), not on the async runtime.
pub mod candump;
pub mod faulty;
pub mod memory;
pub mod socketcan;

use drives::CanFrame;

use crate::pacer::MonoTime;

/// Why a transport failed. A failed send or receive is an event for the bus supervisor (the
/// bus is marked faulted and its axes stopped), never a panic.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("CAN interface {interface}: {source}")]
    Io {
        interface: String,
        source: std::io::Error,
    },
    #[error("CAN interface {interface} does not exist (on a PC with CAN support: sudo modprobe vcan; sudo ip link add dev {interface} type vcan; sudo ip link set up {interface})")]
    NoSuchInterface { interface: String },
    #[error("the bus is disconnected")]
    Disconnected,
}

/// A CAN bus endpoint.
pub trait CanTransport: Send {
    /// Queues `frame` for sending without waiting for the bus.
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError>;

    /// The next received frame, waiting at most until `deadline`; `Ok(None)` when the
    /// deadline passes first.
    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError>;

    /// A received frame if one is waiting, without waiting.
    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError> {
        self.recv_until(MonoTime(0))
    }

    /// A short name for logs, for example `vcan0` or `memory`.
    fn name(&self) -> &str;
}

impl<T: CanTransport + ?Sized> CanTransport for Box<T> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        (**self).send(frame)
    }
    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        (**self).recv_until(deadline)
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError> {
        (**self).try_recv()
    }
    fn name(&self) -> &str {
        (**self).name()
    }
}
