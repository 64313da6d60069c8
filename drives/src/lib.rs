//! # drives
//!
//! The CANopen protocol layer of linegate: CiA 301 communication services and the CiA 402 drive
//! profile, written as state machines that are fed frames and the current time and hand back the
//! frames to send, the next deadline and events. Both sides are here: the master side used by the
//! gateway and the device side used by `vcan-sim`.
//!
//! What this crate is not: it owns no socket, no timer and no thread, and reads no clock.
//!
//! ## Calling contract
//!
//! Every state machine follows the same shape (that of quinn-proto):
//!
//! * `handle_frame(now, &frame)` for each received frame (frames not addressed to the machine
//!   are ignored, never an error);
//! * `poll_transmit()` until `None`, sending the frames in order;
//! * `poll_event()` until `None`;
//! * `poll_timeout()` gives the next deadline; call `handle_timeout(now)` when it has passed.
//!
//! [`CanNode`] names this shape so a bus (real or simulated) can drive any of them.
//!
//! ## Modules
//!
//! | module | what |
//! |---|---|
//! | [`frame`], [`time`], [`node_id`] | the CAN frame, the caller's clock, `NodeId`/`CobId` |
//! | [`candump`] | the `candump -L` log format, for fixtures and replay |
//! | [`od`] | object dictionary: data types, typed values, access, limits, `$NODEID` defaults |
//! | [`sdo`] | SDO client and server: expedited, segmented, block (CRC); `SdoAbortCode` |
//! | [`nmt`] | NMT commands, slave state machine with boot-up, heartbeat producer/consumer |
//! | [`sync`], [`emcy`] | SYNC producer with counter; EMCY codec, producer, error codes by name |
//! | [`pdo`] | PDO communication and mapping parameters, bit-exact packing |
//! | [`device`] | a CANopen device: all of the above over one dictionary (for `vcan-sim`) |
//! | [`master`] | a CANopen master: NMT, SDO clients, heartbeat, EMCY, SYNC (for the gateway) |
//! | [`cia402`] | CiA 402 controlword/statusword, drive state machine, master sequencer, modes, and `Cia402Node` (a drive on the bus, for `vcan-sim`) |
//! | [`eds`] | EDS/DCF reader and writer, PDO summary |
//! | `socketcan` | with the `socketcan` feature: frame conversion to and from the `socketcan` crate (no sockets) |
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod candump;
pub mod cia402;
pub mod device;
pub mod eds;
pub mod emcy;
pub mod frame;
pub mod lss;
pub mod master;
pub mod nmt;
pub mod node_id;
pub mod od;
pub mod pdo;
pub mod sdo;
#[cfg(feature = "socketcan")]
pub mod socketcan;
pub mod sync;
pub mod time;

pub use frame::{CanFrame, CanId, FrameError};
pub use node_id::{CobId, NodeId};
pub use time::Instant;

/// The sans-IO shape shared by the state machines that talk on the bus.
pub trait CanNode {
    /// Handles one received frame.
    fn handle_frame(&mut self, now: Instant, frame: &CanFrame);
    /// Handles the passing of the deadline given by [`poll_timeout`](Self::poll_timeout).
    fn handle_timeout(&mut self, now: Instant);
    /// The next frame to send.
    fn poll_transmit(&mut self) -> Option<CanFrame>;
    /// The next deadline.
    fn poll_timeout(&self) -> Option<Instant>;
}
