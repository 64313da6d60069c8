//! The master side of a CANopen network (CiA 301): NMT commands, one SDO client per node,
//! the heartbeat consumer, EMCY reception and the SYNC producer, behind one [`CanNode`].
//! PDOs are the application's: received ones come out as [`MasterEvent::Frame`] to unpack with
//! a [`PdoMapping`](crate::pdo::PdoMapping); outgoing ones are queued with [`Master::send`].
//!
//! Calling contract: that of [`CanNode`], plus `poll_event` after each call.

use crate::emcy::Emcy;
use crate::frame::CanFrame;
use crate::nmt::{HeartbeatConsumer, HeartbeatEvent, NmtCommand, NmtRequest};
use crate::node_id::{function, NodeId};
use crate::sdo::{SdoClient, SdoClientError, SdoClientEvent};
use crate::sync::SyncProducer;
use crate::time::{earliest, Instant};
use crate::CanNode;
use core::time::Duration;
use std::collections::{BTreeMap, VecDeque};

/// What the master reports.
#[derive(Debug, Clone, PartialEq)]
pub enum MasterEvent {
    /// An SDO transfer with `node` finished.
    Sdo {
        /// The server.
        node: NodeId,
        /// Outcome.
        event: SdoClientEvent,
    },
    /// Heartbeat consumer event.
    Heartbeat(HeartbeatEvent),
    /// An emergency from `node`.
    Emcy {
        /// The producer.
        node: NodeId,
        /// The message.
        emcy: Emcy,
    },
    /// Any other frame (TPDOs of the drives, foreign traffic).
    Frame(CanFrame),
}

/// A CANopen master.
#[derive(Debug)]
pub struct Master {
    sdo_timeout: Duration,
    sdo: BTreeMap<NodeId, SdoClient>,
    heartbeat: HeartbeatConsumer,
    sync: Option<SyncProducer>,
    tx: VecDeque<CanFrame>,
    events: VecDeque<MasterEvent>,
}

impl Master {
    /// A master whose SDO transfers time out after `sdo_timeout`.
    pub fn new(sdo_timeout: Duration) -> Self {
        Master {
            sdo_timeout,
            sdo: BTreeMap::new(),
            heartbeat: HeartbeatConsumer::new(),
            sync: None,
            tx: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    /// Monitors `node`'s heartbeat with consumer time `heartbeat` (zero: not monitored).
    pub fn monitor(&mut self, node: NodeId, heartbeat: Duration) {
        self.heartbeat.monitor(node, heartbeat);
    }

    /// Monitors `node` with consumer time `heartbeat`, counting from `now` (see
    /// [`HeartbeatConsumer::monitor_from`]).
    pub fn monitor_from(&mut self, node: NodeId, heartbeat: Duration, now: Instant) {
        self.heartbeat.monitor_from(node, heartbeat, now);
    }

    /// Whether `node`'s heartbeat is lost.
    pub fn heartbeat_lost(&self, node: NodeId) -> bool {
        self.heartbeat.is_timed_out(node)
    }

    /// Sends an NMT command to `node` (`None`: all nodes).
    pub fn nmt(&mut self, command: NmtCommand, node: Option<NodeId>) {
        self.tx.push_back(NmtRequest { command, node }.to_frame());
    }

    /// Queues an application frame (an RPDO of a drive).
    pub fn send(&mut self, frame: CanFrame) {
        self.tx.push_back(frame);
    }

    /// Starts producing SYNC with `producer`, the first at `now`.
    pub fn start_sync(&mut self, now: Instant, mut producer: SyncProducer) {
        producer.start(now);
        self.sync = Some(producer);
    }

    /// Stops producing SYNC.
    pub fn stop_sync(&mut self) {
        self.sync = None;
    }

    fn client(&mut self, node: NodeId) -> &mut SdoClient {
        let t = self.sdo_timeout;
        self.sdo
            .entry(node)
            .or_insert_with(|| SdoClient::new(node, t))
    }

    fn drain_client(&mut self, node: NodeId) {
        if let Some(c) = self.sdo.get_mut(&node) {
            while let Some(f) = c.poll_transmit() {
                self.tx.push_back(f);
            }
            while let Some(event) = c.poll_event() {
                self.events.push_back(MasterEvent::Sdo { node, event });
            }
        }
    }

    /// Aborts `node`'s SDO transfer in progress, if any (the abort goes on the bus), and
    /// forgets its outcome: for a transfer nobody waits for any more, such as a read the
    /// node's reboot overtook, so that the next sequence finds the client idle.
    pub fn cancel_sdo(&mut self, node: NodeId) {
        if let Some(c) = self.sdo.get_mut(&node) {
            c.abort(crate::sdo::SdoAbortCode::GeneralError);
            while let Some(f) = c.poll_transmit() {
                self.tx.push_back(f);
            }
            while c.poll_event().is_some() {}
        }
    }

    /// Reads an entry of `node` (expedited or segmented).
    pub fn upload(
        &mut self,
        now: Instant,
        node: NodeId,
        index: u16,
        sub: u8,
    ) -> Result<(), SdoClientError> {
        self.client(node).upload(now, index, sub)?;
        self.drain_client(node);
        Ok(())
    }

    /// Writes an entry of `node` (expedited or segmented).
    pub fn download(
        &mut self,
        now: Instant,
        node: NodeId,
        index: u16,
        sub: u8,
        data: Vec<u8>,
    ) -> Result<(), SdoClientError> {
        self.client(node).download(now, index, sub, data)?;
        self.drain_client(node);
        Ok(())
    }

    /// Reads an entry of `node` with the block protocol.
    pub fn block_upload(
        &mut self,
        now: Instant,
        node: NodeId,
        index: u16,
        sub: u8,
    ) -> Result<(), SdoClientError> {
        self.client(node).block_upload(now, index, sub)?;
        self.drain_client(node);
        Ok(())
    }

    /// Writes an entry of `node` with the block protocol.
    pub fn block_download(
        &mut self,
        now: Instant,
        node: NodeId,
        index: u16,
        sub: u8,
        data: Vec<u8>,
    ) -> Result<(), SdoClientError> {
        self.client(node).block_download(now, index, sub, data)?;
        self.drain_client(node);
        Ok(())
    }

    /// Next event.
    pub fn poll_event(&mut self) -> Option<MasterEvent> {
        self.events.pop_front()
    }
}

impl CanNode for Master {
    fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        let id = frame.std_id();
        match id {
            Some(id @ 0x581..=0x5FF) => {
                if let Ok(node) = NodeId::new((id - function::SDO_TX) as u8) {
                    if let Some(c) = self.sdo.get_mut(&node) {
                        c.handle_frame(now, frame);
                        self.drain_client(node);
                        return;
                    }
                }
                self.events.push_back(MasterEvent::Frame(*frame));
            }
            Some(0x701..=0x77F) => {
                self.heartbeat.handle_frame(now, frame);
                while let Some(e) = self.heartbeat.poll_event() {
                    self.events.push_back(MasterEvent::Heartbeat(e));
                }
            }
            Some(0x081..=0x0FF) if frame.data().len() == 8 => match Emcy::from_frame(frame) {
                Ok((node, emcy)) => self.events.push_back(MasterEvent::Emcy { node, emcy }),
                Err(_) => self.events.push_back(MasterEvent::Frame(*frame)),
            },
            _ => self.events.push_back(MasterEvent::Frame(*frame)),
        }
    }

    fn handle_timeout(&mut self, now: Instant) {
        let nodes: Vec<NodeId> = self.sdo.keys().copied().collect();
        for n in nodes {
            if let Some(c) = self.sdo.get_mut(&n) {
                c.handle_timeout(now);
            }
            self.drain_client(n);
        }
        self.heartbeat.handle_timeout(now);
        while let Some(e) = self.heartbeat.poll_event() {
            self.events.push_back(MasterEvent::Heartbeat(e));
        }
        if let Some(s) = &mut self.sync {
            s.handle_timeout(now);
            while let Some(f) = s.poll_transmit() {
                self.tx.push_back(f);
            }
        }
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }

    fn poll_timeout(&self) -> Option<Instant> {
        let sdo = self.sdo.values().filter_map(SdoClient::poll_timeout).min();
        [
            sdo,
            self.heartbeat.poll_timeout(),
            self.sync.as_ref().and_then(SyncProducer::poll_timeout),
        ]
        .into_iter()
        .fold(None, earliest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emcy::{EmcyCode, ErrorRegister};

    fn n(i: u8) -> NodeId {
        NodeId::new(i).unwrap()
    }

    #[test]
    fn routes_frames_and_produces_nmt_and_sync() {
        let mut m = Master::new(Duration::from_millis(50));
        m.nmt(NmtCommand::ResetCommunication, None);
        assert_eq!(
            m.poll_transmit(),
            Some(CanFrame::new(0, &[0x82, 0]).unwrap())
        );
        m.upload(Instant::ZERO, n(2), 0x1000, 0).unwrap();
        m.upload(Instant::ZERO, n(3), 0x1018, 1).unwrap();
        assert_eq!(
            m.upload(Instant::ZERO, n(3), 0x1018, 2),
            Err(SdoClientError::Busy)
        );
        assert_eq!(m.poll_transmit().unwrap().std_id(), Some(0x602));
        assert_eq!(m.poll_transmit().unwrap().std_id(), Some(0x603));
        // Node 3 answers first; node 2's client stays busy.
        m.handle_frame(
            Instant::ZERO,
            &CanFrame::new(0x583, &[0x43, 0x18, 0x10, 1, 0x60, 3, 0, 0]).unwrap(),
        );
        assert_eq!(
            m.poll_event(),
            Some(MasterEvent::Sdo {
                node: n(3),
                event: SdoClientEvent::Uploaded {
                    index: 0x1018,
                    sub: 1,
                    data: vec![0x60, 3, 0, 0]
                }
            })
        );
        let emcy = Emcy::new(
            EmcyCode::EXCESS_DRIVE_TEMPERATURE,
            ErrorRegister(ErrorRegister::TEMPERATURE),
        );
        m.handle_frame(
            Instant::ZERO,
            &CanFrame::new(0x82, &emcy.to_bytes()).unwrap(),
        );
        assert_eq!(m.poll_event(), Some(MasterEvent::Emcy { node: n(2), emcy }));
        let tpdo = CanFrame::new(0x182, &[1, 2]).unwrap();
        m.handle_frame(Instant::ZERO, &tpdo);
        assert_eq!(m.poll_event(), Some(MasterEvent::Frame(tpdo)));
        m.start_sync(
            Instant::ZERO,
            SyncProducer::new(0x80, Duration::from_millis(1), 0).unwrap(),
        );
        assert_eq!(m.poll_timeout(), Some(Instant::ZERO));
        m.handle_timeout(Instant::ZERO);
        assert_eq!(m.poll_transmit(), Some(CanFrame::new(0x80, &[]).unwrap()));
        // Node 2 never answers: 0504 0000h at 50 ms.
        m.stop_sync();
        assert_eq!(m.poll_timeout(), Some(Instant::from_millis(50)));
        m.handle_timeout(Instant::from_millis(50));
        assert!(matches!(
            m.poll_event(),
            Some(MasterEvent::Sdo { node, event: SdoClientEvent::Aborted { code: crate::sdo::ReceivedAbort::Known(crate::sdo::SdoAbortCode::ProtocolTimedOut), .. } }) if node == n(2)
        ));
    }
}
