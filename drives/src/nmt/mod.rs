//! Network management (CiA 301 §7.2.8): the NMT node-control commands, the NMT state machine of
//! a slave with its boot-up message, and the heartbeat error-control protocol.

mod command;
mod heartbeat;
mod slave;

pub use command::{NmtCommand, NmtCommandError, NmtRequest};
pub use heartbeat::{HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer};
pub use slave::{NmtSlave, NmtSlaveEvent, ResetKind};

/// The NMT state of a node (CiA 301 §7.3.2.2, Figure 48), as carried in the heartbeat
/// (§7.2.8.3.2.2: 00h boot-up, 04h stopped, 05h operational, 7Fh pre-operational).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtState {
    /// Initialisation (reset application / reset communication); announced by the boot-up.
    Initialising,
    /// Stopped: only NMT and error control.
    Stopped,
    /// Operational: all services, PDOs included.
    Operational,
    /// Pre-operational: SDO, SYNC, EMCY, but no PDO.
    PreOperational,
}

impl NmtState {
    /// The heartbeat byte.
    pub fn heartbeat_byte(self) -> u8 {
        match self {
            NmtState::Initialising => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }

    /// The state of a heartbeat byte (bit 7, the node-guarding toggle, is ignored).
    pub fn from_heartbeat_byte(b: u8) -> Option<Self> {
        Some(match b & 0x7F {
            0x00 => NmtState::Initialising,
            0x04 => NmtState::Stopped,
            0x05 => NmtState::Operational,
            0x7F => NmtState::PreOperational,
            _ => return None,
        })
    }

    /// Whether SDO, SYNC and EMCY are served (§7.3.2.2.3, Table 74).
    pub fn sdo_allowed(self) -> bool {
        matches!(self, NmtState::Operational | NmtState::PreOperational)
    }

    /// Whether PDOs are exchanged.
    pub fn pdo_allowed(self) -> bool {
        self == NmtState::Operational
    }
}

#[cfg(test)]
mod tests {
    use super::NmtState;

    #[test]
    fn heartbeat_byte_round_trip() {
        for b in 0..=255u8 {
            if let Some(s) = NmtState::from_heartbeat_byte(b) {
                assert_eq!(s.heartbeat_byte(), b & 0x7F);
            } else {
                assert!(![0x00, 0x04, 0x05, 0x7F].contains(&(b & 0x7F)));
            }
        }
        assert!(!NmtState::Stopped.sdo_allowed());
        assert!(NmtState::PreOperational.sdo_allowed() && !NmtState::PreOperational.pdo_allowed());
    }
}
