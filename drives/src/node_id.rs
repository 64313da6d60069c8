//! Node-IDs and COB-IDs (CiA 301 §7.3.5 pre-defined connection set, §7.5.2.x COB-ID entries).

use crate::frame::CanId;
use thiserror::Error;

/// A CANopen node-ID, 1..=127 (CiA 301 §7.3.5). 0 is reserved for "all nodes" in NMT.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(u8);

/// A node-ID outside 1..=127.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("node-ID {0} is outside 1..=127")]
pub struct InvalidNodeId(pub u8);

impl NodeId {
    /// Validates `id` in 1..=127.
    pub fn new(id: u8) -> Result<Self, InvalidNodeId> {
        if (1..=127).contains(&id) {
            Ok(NodeId(id))
        } else {
            Err(InvalidNodeId(id))
        }
    }

    /// The raw value.
    pub fn raw(self) -> u8 {
        self.0
    }
}

impl TryFrom<u8> for NodeId {
    type Error = InvalidNodeId;
    fn try_from(v: u8) -> Result<Self, Self::Error> {
        NodeId::new(v)
    }
}

impl core::fmt::Display for NodeId {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// A COB-ID entry as stored in the object dictionary (e.g. 1005h, 1014h, 1400h.1, 1800h.1):
/// bit 31 "not valid" (PDO/EMCY) or reserved, bit 30 RTR-not-allowed (PDO) or "generate" (SYNC
/// producer, 1005h), bit 29 frame format (1 = 29-bit), bits 28..0 the CAN-ID (CiA 301 §7.5.2.36).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CobId(pub u32);

impl CobId {
    /// Bit 31: the object is not valid (not used).
    pub const INVALID: u32 = 1 << 31;
    /// Bit 30: for PDOs, RTR not allowed; for 1005h, this node generates SYNC.
    pub const BIT30: u32 = 1 << 30;
    /// Bit 29: 29-bit CAN-ID.
    pub const EXTENDED: u32 = 1 << 29;

    /// A valid 11-bit COB-ID.
    pub fn standard(id: u16) -> Self {
        CobId(u32::from(id & 0x7FF))
    }

    /// Whether bit 31 is clear.
    pub fn is_valid(self) -> bool {
        self.0 & Self::INVALID == 0
    }

    /// Whether bit 30 is set.
    pub fn bit30(self) -> bool {
        self.0 & Self::BIT30 != 0
    }

    /// The CAN identifier described by this entry.
    pub fn can_id(self) -> CanId {
        if self.0 & Self::EXTENDED != 0 {
            CanId::Extended(self.0 & 0x1FFF_FFFF)
        } else {
            CanId::Standard((self.0 & 0x7FF) as u16)
        }
    }

    /// The same entry with bit 31 set or cleared.
    pub fn with_valid(self, valid: bool) -> Self {
        if valid {
            CobId(self.0 & !Self::INVALID)
        } else {
            CobId(self.0 | Self::INVALID)
        }
    }
}

/// Function codes of the pre-defined connection set (CiA 301 §7.3.5, Table 73).
pub mod function {
    /// NMT node control.
    pub const NMT: u16 = 0x000;
    /// SYNC.
    pub const SYNC: u16 = 0x080;
    /// EMCY base (+ node-ID).
    pub const EMCY: u16 = 0x080;
    /// TPDO1..4 bases.
    pub const TPDO: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
    /// RPDO1..4 bases.
    pub const RPDO: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
    /// SDO server to client (tx of the server).
    pub const SDO_TX: u16 = 0x580;
    /// SDO client to server (rx of the server).
    pub const SDO_RX: u16 = 0x600;
    /// NMT error control (heartbeat, boot-up).
    pub const HEARTBEAT: u16 = 0x700;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_id_range() {
        assert!(NodeId::new(0).is_err());
        assert!(NodeId::new(128).is_err());
        assert_eq!(NodeId::new(127).unwrap().raw(), 127);
    }

    #[test]
    fn cob_id_bits() {
        let c = CobId(0x8000_0181);
        assert!(!c.is_valid());
        assert_eq!(c.can_id(), CanId::Standard(0x181));
        assert!(c.with_valid(true).is_valid());
        assert_eq!(CobId(0x2000_1234).can_id(), CanId::Extended(0x1234));
        assert!(CobId(0x4000_0080).bit30());
    }
}
