//! The CAN data frame as seen by the protocol layer (CiA 301 §7.1 uses CAN 2.0A/B data and
//! remote frames). The gateway converts to and from SocketCAN frames; nothing here touches a socket.

use thiserror::Error;

/// A CAN identifier: 11-bit (CAN 2.0A, base frame) or 29-bit (CAN 2.0B, extended frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CanId {
    /// 11-bit identifier, 0..=0x7FF.
    Standard(u16),
    /// 29-bit identifier, 0..=0x1FFF_FFFF.
    Extended(u32),
}

impl CanId {
    /// An 11-bit identifier, `None` when `id > 0x7FF`.
    pub fn standard(id: u16) -> Option<Self> {
        (id <= 0x7FF).then_some(CanId::Standard(id))
    }

    /// A 29-bit identifier, `None` when `id > 0x1FFF_FFFF`.
    pub fn extended(id: u32) -> Option<Self> {
        (id <= 0x1FFF_FFFF).then_some(CanId::Extended(id))
    }

    /// The raw identifier value.
    pub fn raw(self) -> u32 {
        match self {
            CanId::Standard(id) => u32::from(id),
            CanId::Extended(id) => id,
        }
    }
}

/// Why a frame could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum FrameError {
    /// More than 8 data bytes.
    #[error("a CAN frame carries at most 8 data bytes, got {0}")]
    TooLong(usize),
    /// The identifier does not fit its format.
    #[error("CAN identifier {0:#x} out of range")]
    BadId(u32),
}

/// A classic CAN frame: identifier, up to 8 data bytes, and the RTR flag.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: CanId,
    len: u8,
    data: [u8; 8],
    rtr: bool,
}

impl CanFrame {
    /// A data frame with an 11-bit identifier.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, FrameError> {
        let id = CanId::standard(id).ok_or(FrameError::BadId(u32::from(id)))?;
        Self::with_id(id, data)
    }

    /// A data frame with any identifier.
    pub fn with_id(id: CanId, data: &[u8]) -> Result<Self, FrameError> {
        if data.len() > 8 {
            return Err(FrameError::TooLong(data.len()));
        }
        if let CanId::Standard(raw) = id {
            if raw > 0x7FF {
                return Err(FrameError::BadId(u32::from(raw)));
            }
        }
        if let CanId::Extended(raw) = id {
            if raw > 0x1FFF_FFFF {
                return Err(FrameError::BadId(raw));
            }
        }
        let mut buf = [0u8; 8];
        buf[..data.len()].copy_from_slice(data);
        Ok(CanFrame {
            id,
            len: data.len() as u8,
            data: buf,
            rtr: false,
        })
    }

    /// A remote (RTR) frame requesting `len` bytes.
    pub fn remote(id: CanId, len: u8) -> Result<Self, FrameError> {
        if len > 8 {
            return Err(FrameError::TooLong(usize::from(len)));
        }
        let mut f = Self::with_id(id, &[])?;
        f.len = len;
        f.rtr = true;
        Ok(f)
    }

    /// A data frame with an 11-bit identifier from a protocol module that already knows both are
    /// valid (id <= 0x7FF, at most 8 bytes). Out-of-range input is clamped, never a panic.
    pub(crate) fn std(id: u16, data: &[u8]) -> Self {
        let n = data.len().min(8);
        let mut buf = [0u8; 8];
        buf[..n].copy_from_slice(&data[..n]);
        CanFrame {
            id: CanId::Standard(id & 0x7FF),
            len: n as u8,
            data: buf,
            rtr: false,
        }
    }

    /// The identifier.
    pub fn id(&self) -> CanId {
        self.id
    }

    /// The 11-bit identifier, `None` for extended frames.
    pub fn std_id(&self) -> Option<u16> {
        match self.id {
            CanId::Standard(id) => Some(id),
            CanId::Extended(_) => None,
        }
    }

    /// The data bytes (empty for a remote frame).
    pub fn data(&self) -> &[u8] {
        if self.rtr {
            &[]
        } else {
            &self.data[..usize::from(self.len)]
        }
    }

    /// The data length code.
    pub fn dlc(&self) -> u8 {
        self.len
    }

    /// Whether this is a remote transmission request.
    pub fn is_remote(&self) -> bool {
        self.rtr
    }
}

impl core::fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.id {
            CanId::Standard(id) => write!(f, "{id:03X}#")?,
            CanId::Extended(id) => write!(f, "{id:08X}#")?,
        }
        if self.rtr {
            return write!(f, "R{}", self.len);
        }
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn rejects_long_data_and_bad_ids() {
        assert_eq!(CanFrame::new(0x123, &[0; 9]), Err(FrameError::TooLong(9)));
        assert_eq!(CanFrame::new(0x800, &[]), Err(FrameError::BadId(0x800)));
        assert!(CanId::extended(0x2000_0000).is_none());
        assert!(CanFrame::with_id(CanId::Extended(0x2000_0000), &[]).is_err());
        assert_eq!(
            format!("{:?}", CanFrame::new(0x701, &[5]).unwrap()),
            "701#05"
        );
    }

    #[test]
    fn remote_frame_has_no_data() {
        let f = CanFrame::remote(CanId::Standard(0x181), 8).unwrap();
        assert!(f.is_remote());
        assert!(f.data().is_empty());
        assert_eq!(f.dlc(), 8);
    }

    proptest! {
        #[test]
        fn frame_round_trip(id in 0u16..=0x7FF, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = CanFrame::new(id, &data).unwrap();
            prop_assert_eq!(f.std_id(), Some(id));
            prop_assert_eq!(f.data(), &data[..]);
        }

        #[test]
        fn extended_round_trip(id in 0u32..=0x1FFF_FFFF, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = CanFrame::with_id(CanId::Extended(id), &data).unwrap();
            prop_assert_eq!(f.id().raw(), id);
            prop_assert_eq!(f.std_id(), None);
            prop_assert_eq!(f.data(), &data[..]);
        }
    }
}
