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
pub mod bcm;
pub mod candump;
pub mod faulty;
pub mod memory;
pub mod socketcan;

use drives::CanFrame;

use crate::pacer::MonoTime;

/// Why a transport failed. A failed send or receive is an event for the bus' link (see
/// [`crate::bus_link`]: retried, or the bus marked faulted and its nodes taken offline), never a
/// panic.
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

impl TransportError {
    /// The OS error number, where the failure came from a system call.
    pub fn errno(&self) -> Option<i32> {
        match self {
            TransportError::Io { source, .. } => source.raw_os_error(),
            _ => None,
        }
    }

    /// A send that may well work a moment later: the interface's transmit queue is full
    /// (ENOBUFS, what a real bus gives while nobody acknowledges: a pulled cable, the drives
    /// unpowered) or the socket's buffer is (EAGAIN). Everything else means the interface is
    /// unusable until it is opened again (ENETDOWN, ENODEV, ENXIO, ...).
    pub fn is_transient(&self) -> bool {
        matches!(
            self.errno(),
            Some(libc::ENOBUFS) | Some(libc::EAGAIN) | Some(libc::EINTR)
        )
    }

    /// The bus error code of the process image ([`crate::image::bus_error`]) for this failure.
    pub fn bus_error(&self) -> u16 {
        use crate::image::bus_error as be;
        match self {
            TransportError::NoSuchInterface { .. } => be::INTERFACE_GONE,
            TransportError::Disconnected => be::INTERFACE_GONE,
            TransportError::Io { .. } => match self.errno() {
                Some(libc::ENETDOWN) => be::INTERFACE_DOWN,
                Some(libc::ENODEV) | Some(libc::ENXIO) => be::INTERFACE_GONE,
                Some(libc::ENOBUFS) | Some(libc::EAGAIN) => be::TX_QUEUE_FULL,
                _ => be::IO_ERROR,
            },
        }
    }
}

/// What the CAN controller reports of its own state, in error frames (SocketCAN's
/// `CAN_ERR_CRTL`, `CAN_ERR_BUSOFF`, `CAN_ERR_RESTARTED`, `CAN_ERR_CNT`). Virtual interfaces
/// have no controller and report nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControllerReport {
    pub state: ControllerState,
    /// The transmit and receive error counters, when the driver reports them.
    pub tx_errors: Option<u8>,
    pub rx_errors: Option<u8>,
    /// Error frames received since the interface was opened.
    pub error_frames: u64,
}

/// The fault confinement state of a CAN controller (ISO 11898-1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ControllerState {
    /// Normal operation (error counters below 96), or nothing reported.
    #[default]
    ErrorActive,
    /// An error counter reached 96: still communicating.
    ErrorWarning,
    /// An error counter reached 128: the controller may no longer signal errors actively;
    /// with the transmit counter there, frames are not being acknowledged.
    ErrorPassive,
    /// The transmit error counter passed 255: the controller has left the bus.
    BusOff,
}

impl ControllerReport {
    /// Updates the report from a SocketCAN error frame (`can_id` with `CAN_ERR_FLAG`, its 8
    /// data bytes), after linux/can/error.h.
    pub fn note_error_frame(&mut self, can_id: u32, data: &[u8; 8]) {
        const CRTL: u32 = 0x0004;
        const BUSOFF: u32 = 0x0040;
        const RESTARTED: u32 = 0x0100;
        const CNT: u32 = 0x0200;
        const RX_WARNING: u8 = 0x04;
        const TX_WARNING: u8 = 0x08;
        const RX_PASSIVE: u8 = 0x10;
        const TX_PASSIVE: u8 = 0x20;
        const ACTIVE: u8 = 0x40;
        self.error_frames += 1;
        if can_id & BUSOFF != 0 {
            self.state = ControllerState::BusOff;
        } else if can_id & RESTARTED != 0 {
            self.state = ControllerState::ErrorActive;
        } else if can_id & CRTL != 0 {
            let d = data[1];
            if d & (RX_PASSIVE | TX_PASSIVE) != 0 {
                self.state = ControllerState::ErrorPassive;
            } else if d & (RX_WARNING | TX_WARNING) != 0 {
                self.state = ControllerState::ErrorWarning;
            } else if d & ACTIVE != 0 {
                self.state = ControllerState::ErrorActive;
            }
        }
        if can_id & CNT != 0 {
            self.tx_errors = Some(data[6]);
            self.rx_errors = Some(data[7]);
        }
    }
}

/// Frames handed to the system in one call by [`CanTransport::send_many`] at most (a cycle's
/// RPDOs, SYNC and heartbeat fit in one: 7 axes need 9).
pub const SEND_BATCH: usize = 32;

/// A CAN bus endpoint.
pub trait CanTransport: Send {
    /// Queues `frame` for sending without waiting for the bus.
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError>;

    /// Queues `frames` for sending, in order, in as few calls into the system as the transport
    /// allows (SocketCAN: one `sendmmsg` for up to [`SEND_BATCH`] frames). Returns how many
    /// were queued: all of them, or those before the first that could not be; `Err` only
    /// when the first one could not be (the error of that frame). Never `Ok(0)` for frames.
    fn send_many(&mut self, frames: &[CanFrame]) -> Result<usize, TransportError> {
        for (i, f) in frames.iter().enumerate() {
            if let Err(e) = self.send(f) {
                return if i == 0 { Err(e) } else { Ok(i) };
            }
        }
        Ok(frames.len())
    }

    /// The next received frame, waiting at most until `deadline`; `Ok(None)` when the
    /// deadline passes first.
    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError>;

    /// A received frame if one is waiting, without waiting.
    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError> {
        self.recv_until(MonoTime(0))
    }

    /// A short name for logs, for example `vcan0` or `memory`.
    fn name(&self) -> &str;

    /// What the CAN controller last reported (nothing, for transports without one).
    fn controller(&self) -> ControllerReport {
        ControllerReport::default()
    }

    /// Has the transport's own timer send `frames` in turn, one every `period`, from now on
    /// and until it is closed (SocketCAN: the kernel's broadcast manager, see [`bcm`]).
    /// `Ok(false)` when this transport has no such timer: the caller sends them itself.
    fn start_cyclic(
        &mut self,
        _frames: &[CanFrame],
        _period: std::time::Duration,
    ) -> Result<bool, TransportError> {
        Ok(false)
    }

    /// When the frame last returned by a receive arrived, if the transport knows better than
    /// the time it was read (SocketCAN: the kernel's receive timestamp).
    fn received_at(&self) -> Option<MonoTime> {
        None
    }
}

impl<T: CanTransport + ?Sized> CanTransport for Box<T> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        (**self).send(frame)
    }
    fn send_many(&mut self, frames: &[CanFrame]) -> Result<usize, TransportError> {
        (**self).send_many(frames)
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
    fn controller(&self) -> ControllerReport {
        (**self).controller()
    }
    fn start_cyclic(
        &mut self,
        frames: &[CanFrame],
        period: std::time::Duration,
    ) -> Result<bool, TransportError> {
        (**self).start_cyclic(frames, period)
    }
    fn received_at(&self) -> Option<MonoTime> {
        (**self).received_at()
    }
}
