//! NMT node control (CiA 301 §7.2.8.3.1): COB-ID 000h, byte 0 the command specifier,
//! byte 1 the addressed node-ID (0 = all nodes).

use crate::frame::CanFrame;
use crate::node_id::{function, NodeId};
use thiserror::Error;

/// An NMT command specifier.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum NmtCommand {
    /// Start remote node (01h).
    Start = 0x01,
    /// Stop remote node (02h).
    Stop = 0x02,
    /// Enter pre-operational (80h).
    EnterPreOperational = 0x80,
    /// Reset node (81h).
    ResetNode = 0x81,
    /// Reset communication (82h).
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// From the command specifier.
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::EnterPreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            _ => return None,
        })
    }
}

/// An NMT command with its addressee.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct NmtRequest {
    /// The command.
    pub command: NmtCommand,
    /// The addressed node, `None` for all nodes (node-ID 0 on the wire).
    pub node: Option<NodeId>,
}

/// A frame that is not a valid NMT command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum NmtCommandError {
    /// Not COB-ID 000h.
    #[error("not an NMT frame")]
    NotNmt,
    /// Not 2 data bytes.
    #[error("NMT frame must have 2 data bytes, got {0}")]
    Length(usize),
    /// Unknown command specifier.
    #[error("unknown NMT command specifier {0:#04x}")]
    Command(u8),
    /// Node-ID above 127.
    #[error("NMT node-ID {0} out of range")]
    Node(u8),
}

impl NmtRequest {
    /// The frame of this request.
    pub fn to_frame(self) -> CanFrame {
        CanFrame::std(
            function::NMT,
            &[self.command as u8, self.node.map_or(0, NodeId::raw)],
        )
    }

    /// Decodes an NMT frame.
    pub fn from_frame(frame: &CanFrame) -> Result<Self, NmtCommandError> {
        if frame.std_id() != Some(function::NMT) || frame.is_remote() {
            return Err(NmtCommandError::NotNmt);
        }
        let d = frame.data();
        if d.len() != 2 {
            return Err(NmtCommandError::Length(d.len()));
        }
        let command = NmtCommand::from_byte(d[0]).ok_or(NmtCommandError::Command(d[0]))?;
        let node = match d[1] {
            0 => None,
            n => Some(NodeId::new(n).map_err(|_| NmtCommandError::Node(n))?),
        };
        Ok(NmtRequest { command, node })
    }

    /// Whether `node` is addressed.
    pub fn addresses(&self, node: NodeId) -> bool {
        self.node.is_none_or(|n| n == node)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn round_trip(c in proptest::sample::select(vec![0x01u8, 0x02, 0x80, 0x81, 0x82]), n in 0u8..=127) {
            let req = NmtRequest {
                command: NmtCommand::from_byte(c).unwrap(),
                node: NodeId::new(n).ok(),
            };
            prop_assert_eq!(NmtRequest::from_frame(&req.to_frame()), Ok(req));
        }

        #[test]
        fn decode_never_panics(id in 0u16..0x800, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let _ = NmtRequest::from_frame(&CanFrame::new(id, &data).unwrap());
        }
    }

    #[test]
    fn rejects_bad_frames() {
        let f = |d: &[u8]| NmtRequest::from_frame(&CanFrame::new(0, d).unwrap());
        assert_eq!(f(&[1]), Err(NmtCommandError::Length(1)));
        assert_eq!(f(&[3, 0]), Err(NmtCommandError::Command(3)));
        assert_eq!(f(&[1, 128]), Err(NmtCommandError::Node(128)));
    }
}
