//! Heartbeat (CiA 301 §7.2.8.3.2.2): the producer sends its NMT state every producer heartbeat
//! time (1017h, ms; 0 disables); a consumer (1016h) reports a node whose heartbeat has not been
//! received within its consumer heartbeat time. Monitoring of a node starts with the first
//! heartbeat received from it.

use super::NmtState;
use crate::frame::CanFrame;
use crate::node_id::{function, NodeId};
use crate::time::Instant;
use core::time::Duration;
use std::collections::{BTreeMap, VecDeque};

/// A heartbeat producer. Calling contract: `set_period` whenever 1017h changes,
/// `handle_timeout(now, state)` when `poll_timeout` has passed, then `poll_transmit`.
#[derive(Debug)]
pub struct HeartbeatProducer {
    cob: u16,
    period: Option<Duration>,
    next: Option<Instant>,
    tx: VecDeque<CanFrame>,
}

impl HeartbeatProducer {
    /// A disabled producer for `node`.
    pub fn new(node: NodeId) -> Self {
        HeartbeatProducer {
            cob: function::HEARTBEAT + u16::from(node.raw()),
            period: None,
            next: None,
            tx: VecDeque::new(),
        }
    }

    /// Sets the producer heartbeat time in ms (0 disables); the first heartbeat is due one
    /// period from `now`.
    pub fn set_period_ms(&mut self, now: Instant, ms: u16) {
        let period = (ms > 0).then(|| Duration::from_millis(u64::from(ms)));
        if period != self.period {
            self.period = period;
            self.next = period.map(|p| now + p);
        }
    }

    /// The producer time, `None` when disabled.
    pub fn period(&self) -> Option<Duration> {
        self.period
    }

    /// When the next heartbeat is due.
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.next
    }

    /// Sends the heartbeat with `state` if it is due.
    pub fn handle_timeout(&mut self, now: Instant, state: NmtState) {
        if let (Some(next), Some(p)) = (self.next, self.period) {
            if now >= next {
                self.tx
                    .push_back(CanFrame::std(self.cob, &[state.heartbeat_byte()]));
                // Keep the cadence; after a long stall, restart from now.
                let n = next + p;
                self.next = Some(if n <= now { now + p } else { n });
            }
        }
    }

    /// Next frame to send.
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }
}

/// What a heartbeat consumer reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeartbeatEvent {
    /// A boot-up message was received.
    BootUp(NodeId),
    /// A heartbeat carried a different state than the previous one.
    StateChanged {
        /// The node.
        node: NodeId,
        /// Its new state.
        state: NmtState,
    },
    /// No heartbeat within the consumer time (heartbeat event, §7.2.8.3.2.2).
    Timeout(NodeId),
    /// A heartbeat arrived again after a timeout.
    Resumed(NodeId),
}

#[derive(Debug, Clone, Copy)]
struct Monitored {
    period: Duration,
    last: Option<Instant>,
    state: Option<NmtState>,
    timed_out: bool,
}

/// A heartbeat consumer for any number of nodes (master side, or a device's 1016h).
#[derive(Debug, Default)]
pub struct HeartbeatConsumer {
    nodes: BTreeMap<NodeId, Monitored>,
    events: VecDeque<HeartbeatEvent>,
}

impl HeartbeatConsumer {
    /// A consumer monitoring no node.
    pub fn new() -> Self {
        Self::default()
    }

    /// Monitors `node` with the consumer time `period` (replacing an earlier entry); a zero
    /// period removes it.
    pub fn monitor(&mut self, node: NodeId, period: Duration) {
        if period.is_zero() {
            self.nodes.remove(&node);
        } else {
            self.nodes.insert(
                node,
                Monitored {
                    period,
                    last: None,
                    state: None,
                    timed_out: false,
                },
            );
        }
    }

    /// Monitors `node` as if a heartbeat had been heard at `now`: the consumer time runs from
    /// now, so a node that falls silent before its first heartbeat is still reported (a
    /// master that has just configured and started a node expects one within the time).
    pub fn monitor_from(&mut self, node: NodeId, period: Duration, now: Instant) {
        self.monitor(node, period);
        if let Some(m) = self.nodes.get_mut(&node) {
            m.last = Some(now);
        }
    }

    /// Configures from 1016h sub-entries: bits 23..16 node-ID, bits 15..0 time in ms.
    pub fn configure_from_entries(&mut self, entries: impl IntoIterator<Item = u32>) {
        self.nodes.clear();
        for e in entries {
            let node = ((e >> 16) & 0xFF) as u8;
            let ms = u64::from(e & 0xFFFF);
            if let (Ok(n), true) = (NodeId::new(node), ms > 0) {
                self.monitor(n, Duration::from_millis(ms));
            }
        }
    }

    /// The last state heard from `node`.
    pub fn state(&self, node: NodeId) -> Option<NmtState> {
        self.nodes.get(&node).and_then(|m| m.state)
    }

    /// Whether `node` is currently timed out.
    pub fn is_timed_out(&self, node: NodeId) -> bool {
        self.nodes.get(&node).is_some_and(|m| m.timed_out)
    }

    /// Handles heartbeat frames (700h + node-ID, 1 byte); others are ignored.
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        let Some(id) = frame.std_id() else { return };
        if !(0x701..=0x77F).contains(&id) || frame.is_remote() || frame.data().len() != 1 {
            return;
        }
        let Ok(node) = NodeId::new((id - function::HEARTBEAT) as u8) else {
            return;
        };
        let Some(state) = NmtState::from_heartbeat_byte(frame.data()[0]) else {
            return;
        };
        if state == NmtState::Initialising {
            self.events.push_back(HeartbeatEvent::BootUp(node));
        }
        let Some(m) = self.nodes.get_mut(&node) else {
            return;
        };
        if m.timed_out {
            self.events.push_back(HeartbeatEvent::Resumed(node));
        }
        if m.state != Some(state) && state != NmtState::Initialising {
            self.events
                .push_back(HeartbeatEvent::StateChanged { node, state });
        }
        m.state = Some(state);
        m.last = Some(now);
        m.timed_out = false;
    }

    /// The earliest deadline among monitored nodes.
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.nodes
            .values()
            .filter(|m| !m.timed_out)
            .filter_map(|m| m.last.map(|l| l + m.period))
            .min()
    }

    /// Reports every node whose deadline has passed, once per loss.
    pub fn handle_timeout(&mut self, now: Instant) {
        for (node, m) in self.nodes.iter_mut() {
            if let Some(last) = m.last {
                if !m.timed_out && now >= last + m.period {
                    m.timed_out = true;
                    self.events.push_back(HeartbeatEvent::Timeout(*node));
                }
            }
        }
    }

    /// Next event.
    pub fn poll_event(&mut self) -> Option<HeartbeatEvent> {
        self.events.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn producer_period() {
        let mut p = HeartbeatProducer::new(NodeId::new(2).unwrap());
        assert_eq!(p.poll_timeout(), None);
        p.set_period_ms(Instant::ZERO, 100);
        assert_eq!(p.poll_timeout(), Some(Instant::from_millis(100)));
        p.handle_timeout(Instant::from_millis(99), NmtState::Operational);
        assert!(p.poll_transmit().is_none());
        p.handle_timeout(Instant::from_millis(100), NmtState::Operational);
        assert_eq!(p.poll_transmit(), Some(CanFrame::new(0x702, &[5]).unwrap()));
        assert_eq!(p.poll_timeout(), Some(Instant::from_millis(200)));
        p.set_period_ms(Instant::from_millis(150), 0);
        assert_eq!(p.poll_timeout(), None);
    }

    #[test]
    fn consumer_timeout_and_resume() {
        let n = NodeId::new(9).unwrap();
        let mut c = HeartbeatConsumer::new();
        c.configure_from_entries([0x0009_0064]);
        assert_eq!(
            c.poll_timeout(),
            None,
            "monitoring starts with the first heartbeat"
        );
        let hb = CanFrame::new(0x709, &[0x7F]).unwrap();
        c.handle_frame(Instant::from_millis(10), &hb);
        assert_eq!(
            c.poll_event(),
            Some(HeartbeatEvent::StateChanged {
                node: n,
                state: NmtState::PreOperational
            })
        );
        assert_eq!(c.poll_timeout(), Some(Instant::from_millis(110)));
        c.handle_timeout(Instant::from_millis(109));
        assert_eq!(c.poll_event(), None);
        c.handle_timeout(Instant::from_millis(110));
        assert_eq!(c.poll_event(), Some(HeartbeatEvent::Timeout(n)));
        assert!(c.is_timed_out(n));
        c.handle_timeout(Instant::from_millis(500));
        assert_eq!(c.poll_event(), None, "one event per loss");
        c.handle_frame(Instant::from_millis(600), &hb);
        assert_eq!(c.poll_event(), Some(HeartbeatEvent::Resumed(n)));
    }
}

#[cfg(test)]
mod monitor_from_tests {
    use super::*;

    #[test]
    fn a_node_silent_from_the_start_is_reported_after_the_consumer_time() {
        let mut c = HeartbeatConsumer::new();
        let n = NodeId::new(4).unwrap();
        c.monitor_from(n, Duration::from_millis(300), Instant::from_millis(1000));
        assert_eq!(c.poll_timeout(), Some(Instant::from_millis(1300)));
        c.handle_timeout(Instant::from_millis(1299));
        assert_eq!(c.poll_event(), None);
        c.handle_timeout(Instant::from_millis(1300));
        assert_eq!(c.poll_event(), Some(HeartbeatEvent::Timeout(n)));
    }
}
