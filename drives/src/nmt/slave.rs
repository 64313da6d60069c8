//! The NMT slave state machine (CiA 301 §7.3.2.2, Figure 48 and Table 73).
//!
//! Calling contract: create it, then call [`NmtSlave::boot`] once the application is initialised
//! (it sends the boot-up message and enters pre-operational). Feed every frame to
//! `handle_frame`; after a [`NmtSlaveEvent::Reset`] the owner resets the application or
//! communication parameters and calls `boot` again.

use super::{NmtCommand, NmtRequest, NmtState};
use crate::frame::CanFrame;
use crate::node_id::{function, NodeId};
use std::collections::VecDeque;

/// Which reset an NMT command asked for (§7.3.2.2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetKind {
    /// Reset node: application and communication parameters to their power-on values.
    Application,
    /// Reset communication: communication parameters (1000h..1FFFh) only.
    Communication,
}

/// What the NMT slave reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtSlaveEvent {
    /// The state changed.
    StateChanged {
        /// Before.
        from: NmtState,
        /// After.
        to: NmtState,
    },
    /// A reset was commanded; the state is now Initialising.
    Reset(ResetKind),
}

/// An NMT slave.
#[derive(Debug)]
pub struct NmtSlave {
    node: NodeId,
    state: NmtState,
    tx: VecDeque<CanFrame>,
    events: VecDeque<NmtSlaveEvent>,
}

impl NmtSlave {
    /// A slave in Initialising.
    pub fn new(node: NodeId) -> Self {
        NmtSlave {
            node,
            state: NmtState::Initialising,
            tx: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    /// The node-ID.
    pub fn node_id(&self) -> NodeId {
        self.node
    }

    /// The current state.
    pub fn state(&self) -> NmtState {
        self.state
    }

    /// Ends initialisation: sends the boot-up message (700h + node-ID, one byte 00h) and enters
    /// pre-operational (§7.2.8.3.2.3). No effect outside Initialising.
    pub fn boot(&mut self) {
        if self.state == NmtState::Initialising {
            self.tx.push_back(CanFrame::std(
                function::HEARTBEAT + u16::from(self.node.raw()),
                &[0x00],
            ));
            self.set(NmtState::PreOperational);
        }
    }

    fn set(&mut self, to: NmtState) {
        if to != self.state {
            self.events.push_back(NmtSlaveEvent::StateChanged {
                from: self.state,
                to,
            });
            self.state = to;
        }
    }

    /// A state change decided by the device itself (error behaviour, CiA 301 §7.5.2.32):
    /// only pre-operational or stopped, and not from Initialising.
    pub fn enter_locally(&mut self, to: NmtState) {
        if self.state != NmtState::Initialising
            && matches!(to, NmtState::PreOperational | NmtState::Stopped)
        {
            self.set(to);
        }
    }

    /// Handles NMT commands addressed to this node; other frames are ignored.
    pub fn handle_frame(&mut self, frame: &CanFrame) {
        let Ok(req) = NmtRequest::from_frame(frame) else {
            return;
        };
        if !req.addresses(self.node) || self.state == NmtState::Initialising {
            return;
        }
        match req.command {
            NmtCommand::Start => self.set(NmtState::Operational),
            NmtCommand::Stop => self.set(NmtState::Stopped),
            NmtCommand::EnterPreOperational => self.set(NmtState::PreOperational),
            NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                let kind = if req.command == NmtCommand::ResetNode {
                    ResetKind::Application
                } else {
                    ResetKind::Communication
                };
                self.set(NmtState::Initialising);
                self.events.push_back(NmtSlaveEvent::Reset(kind));
            }
        }
    }

    /// Next frame to send (the boot-up message).
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }

    /// Next event.
    pub fn poll_event(&mut self) -> Option<NmtSlaveEvent> {
        self.events.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(c: NmtCommand, node: u8) -> CanFrame {
        NmtRequest {
            command: c,
            node: NodeId::new(node).ok(),
        }
        .to_frame()
    }

    #[test]
    fn boot_and_every_transition() {
        let mut s = NmtSlave::new(NodeId::new(3).unwrap());
        s.handle_frame(&cmd(NmtCommand::Start, 3));
        assert_eq!(
            s.state(),
            NmtState::Initialising,
            "no command before boot-up"
        );
        s.boot();
        assert_eq!(
            s.poll_transmit().unwrap(),
            CanFrame::new(0x703, &[0]).unwrap()
        );
        assert_eq!(s.state(), NmtState::PreOperational);
        s.handle_frame(&cmd(NmtCommand::Start, 4));
        assert_eq!(s.state(), NmtState::PreOperational, "other node addressed");
        s.handle_frame(&cmd(NmtCommand::Start, 0));
        assert_eq!(s.state(), NmtState::Operational);
        s.handle_frame(&cmd(NmtCommand::Stop, 3));
        assert_eq!(s.state(), NmtState::Stopped);
        s.handle_frame(&cmd(NmtCommand::EnterPreOperational, 3));
        assert_eq!(s.state(), NmtState::PreOperational);
        s.handle_frame(&cmd(NmtCommand::Stop, 3));
        s.handle_frame(&cmd(NmtCommand::Start, 3));
        assert_eq!(s.state(), NmtState::Operational);
        s.handle_frame(&cmd(NmtCommand::EnterPreOperational, 3));
        assert_eq!(s.state(), NmtState::PreOperational);
        while s.poll_event().is_some() {}
        s.handle_frame(&cmd(NmtCommand::ResetCommunication, 3));
        assert_eq!(s.state(), NmtState::Initialising);
        assert_eq!(
            s.poll_event(),
            Some(NmtSlaveEvent::StateChanged {
                from: NmtState::PreOperational,
                to: NmtState::Initialising
            })
        );
        assert_eq!(
            s.poll_event(),
            Some(NmtSlaveEvent::Reset(ResetKind::Communication))
        );
        s.boot();
        while s.poll_event().is_some() {}
        s.handle_frame(&cmd(NmtCommand::ResetNode, 0));
        assert_eq!(
            s.poll_event().unwrap(),
            NmtSlaveEvent::StateChanged {
                from: NmtState::PreOperational,
                to: NmtState::Initialising
            }
        );
        assert_eq!(
            s.poll_event(),
            Some(NmtSlaveEvent::Reset(ResetKind::Application))
        );
    }
}
