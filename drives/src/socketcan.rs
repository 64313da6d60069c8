//! Conversion between [`CanFrame`] and the `socketcan` crate's frame type (feature `socketcan`).
//! Type conversion only: this module opens no socket, so the crate stays sans-IO.

use crate::frame::{CanFrame, CanId};
use ::socketcan::{CanFrame as SockFrame, EmbeddedFrame, ExtendedId, Id, StandardId};

/// Converts a protocol frame to a SocketCAN frame. A [`CanFrame`] always holds a valid
/// identifier and at most 8 bytes, so the conversion is total.
pub fn to_socketcan(frame: &CanFrame) -> SockFrame {
    let id: Id = match frame.id() {
        CanId::Standard(raw) => {
            Id::Standard(StandardId::new(raw).expect("CanFrame holds a valid 11-bit id"))
        }
        CanId::Extended(raw) => {
            Id::Extended(ExtendedId::new(raw).expect("CanFrame holds a valid 29-bit id"))
        }
    };
    let out = if frame.is_remote() {
        SockFrame::new_remote(id, usize::from(frame.dlc()))
    } else {
        SockFrame::new(id, frame.data())
    };
    out.expect("CanFrame holds at most 8 bytes")
}

/// Converts a SocketCAN frame to a protocol frame; `None` for error frames.
pub fn from_socketcan(frame: &SockFrame) -> Option<CanFrame> {
    let id = match frame.id() {
        Id::Standard(s) => CanId::Standard(s.as_raw()),
        Id::Extended(e) => CanId::Extended(e.as_raw()),
    };
    match frame {
        SockFrame::Data(_) => CanFrame::with_id(id, frame.data()).ok(),
        SockFrame::Remote(_) => CanFrame::remote(id, frame.dlc() as u8).ok(),
        SockFrame::Error(_) => None,
    }
}
