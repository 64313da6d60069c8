//! Service data objects (CiA 301 §7.2.4): confirmed access to one object dictionary entry,
//! expedited, segmented or in blocks. [`SdoServer`] answers on the device, [`SdoClient`] asks on
//! the master. Both are sans-IO state machines with the same calling contract:
//!
//! 1. feed every received frame to `handle_frame(now, ..)` (frames of other COB-IDs are ignored);
//! 2. drain `poll_transmit()` and send the frames in order;
//! 3. drain `poll_event()`;
//! 4. call `handle_timeout(now)` once `now >= poll_timeout()`.

mod abort;
mod client;
pub mod crc;
mod server;

pub use abort::{ReceivedAbort, SdoAbortCode};
pub use client::{SdoClient, SdoClientError, SdoClientEvent};
pub use server::{SdoServer, SdoServerEvent};

use crate::frame::CanFrame;
use core::time::Duration;

/// Default SDO timeout of this crate (CiA 301 leaves it to the application).
pub const DEFAULT_TIMEOUT: Duration = Duration::from_millis(500);

/// Block size this crate asks for and offers (CiA 301 §7.2.4.3.9: 1..=127 segments).
pub const MAX_BLOCK_SIZE: u8 = 127;

/// Who aborted a transfer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AbortOrigin {
    /// This side sent the abort.
    Local,
    /// The peer sent the abort.
    Remote,
}

/// Command byte values and masks (CiA 301 §7.2.4.3).
pub(crate) mod cs {
    /// Abort transfer (client and server).
    pub const ABORT: u8 = 0x80;
    /// ccs=1 initiate download.
    pub const CCS_INIT_DOWNLOAD: u8 = 1;
    /// ccs=0 download segment.
    pub const CCS_DOWNLOAD_SEGMENT: u8 = 0;
    /// ccs=2 initiate upload.
    pub const CCS_INIT_UPLOAD: u8 = 2;
    /// ccs=3 upload segment.
    pub const CCS_UPLOAD_SEGMENT: u8 = 3;
    /// ccs=5 block upload.
    pub const CCS_BLOCK_UPLOAD: u8 = 5;
    /// ccs=6 block download.
    pub const CCS_BLOCK_DOWNLOAD: u8 = 6;
    /// scs=0 upload segment.
    pub const SCS_UPLOAD_SEGMENT: u8 = 0;
    /// scs=1 download segment response.
    pub const SCS_DOWNLOAD_SEGMENT: u8 = 1;
    /// scs=2 initiate upload response.
    pub const SCS_INIT_UPLOAD: u8 = 2;
    /// scs=3 initiate download response.
    pub const SCS_INIT_DOWNLOAD: u8 = 3;
    /// scs=5 block download response.
    pub const SCS_BLOCK_DOWNLOAD: u8 = 5;
    /// scs=6 block upload response.
    pub const SCS_BLOCK_UPLOAD: u8 = 6;
}

/// The 8-byte SDO frame, zero-padded (short frames from sloppy peers are read as padded).
pub(crate) fn payload(frame: &CanFrame) -> [u8; 8] {
    let mut b = [0u8; 8];
    let d = frame.data();
    b[..d.len()].copy_from_slice(d);
    b
}

/// Index and sub-index of an initiate or abort frame.
pub(crate) fn multiplexer(b: &[u8; 8]) -> (u16, u8) {
    (u16::from_le_bytes([b[1], b[2]]), b[3])
}

/// An 8-byte SDO frame with command byte, multiplexer and 4 data bytes.
pub(crate) fn initiate(cob: u16, cmd: u8, index: u16, sub: u8, data: [u8; 4]) -> CanFrame {
    let i = index.to_le_bytes();
    CanFrame::std(
        cob,
        &[cmd, i[0], i[1], sub, data[0], data[1], data[2], data[3]],
    )
}

/// An abort transfer frame (CiA 301 §7.2.4.3.17).
pub(crate) fn abort_frame(cob: u16, index: u16, sub: u8, code: u32) -> CanFrame {
    initiate(cob, cs::ABORT, index, sub, code.to_le_bytes())
}

/// A segment frame: command byte and up to 7 data bytes, zero-padded to 8.
pub(crate) fn segment(cob: u16, cmd: u8, data: &[u8]) -> CanFrame {
    let mut b = [0u8; 8];
    b[0] = cmd;
    let n = data.len().min(7);
    b[1..1 + n].copy_from_slice(&data[..n]);
    CanFrame::std(cob, &b)
}

#[cfg(test)]
mod tests;
