//! One CAN bus as the gateway runs it: the CANopen master, the boot of each drive, and each
//! axis' runtime, driven cycle by cycle. Sans-IO like the protocol layer: the bus runner feeds
//! it frames and the time and sends what it returns, so the same engine runs on SocketCAN, on
//! the in-memory bus of the `sim` kind, and in tests on a virtual clock.
//!
//! A cycle (CiA 301 synchronous PDOs, the drives sampling at SYNC and applying the torque
//! received in between at the next SYNC):
//! 1. [`BusEngine::begin_cycle`] sends SYNC;
//! 2. the drives answer with TPDO1 (position, velocity), fed in with [`BusEngine::handle_frame`];
//! 3. once [`BusEngine::inputs_complete`] (or at the runner's cut-off), [`BusEngine::compute`]
//!    steps every online axis and queues its RPDO1 (controlword, target torque), which the
//!    drives apply at the next SYNC: the one-period delay of the offline model.
use std::collections::VecDeque;
use std::time::Duration;

use drives::master::{Master, MasterEvent};
use drives::nmt::{HeartbeatEvent, NmtCommand, NmtState};
use drives::time::earliest;
use drives::{CanFrame, CanNode, Instant, NodeId};

use crate::axis::{fault, AxisInput, AxisRuntime};
use crate::boot::{Boot, BootConfig, BootError, BootOutcome};
use crate::image::{AxisCommand, AxisStatus};
use crate::settings::BusSettings;

/// Where an axis' drive is in its life.
#[derive(Debug, Clone, PartialEq)]
pub enum DriveLink {
    /// Being booted.
    Booting,
    /// Booted and started; its TPDOs drive the axis.
    Online,
    /// The boot failed; the reason, for the log and the PLC.
    Failed(BootError),
    /// The heartbeat stopped.
    Lost,
}

/// A drive whose boot failed is booted again after this long.
pub const BOOT_RETRY: Duration = Duration::from_secs(5);

/// Something the bus reports to the log.
#[derive(Debug, Clone, PartialEq)]
pub enum EngineEvent {
    Booted {
        axis: String,
        node: u8,
    },
    BootFailed {
        axis: String,
        error: BootError,
    },
    HeartbeatLost {
        axis: String,
        node: u8,
    },
    Rebooted {
        axis: String,
        node: u8,
    },
    Emcy {
        axis: String,
        node: u8,
        code: u16,
        name: Option<&'static str>,
    },
}

struct Slot {
    node: NodeId,
    runtime: AxisRuntime,
    boot: Boot,
    link: DriveLink,
    input: AxisInput,
    /// TPDO1 seen since the last SYNC.
    fresh: bool,
    /// When a failed boot is tried again.
    retry_at: Option<Instant>,
}

/// The engine of one bus.
pub struct BusEngine {
    master: Master,
    slots: Vec<Slot>,
    cycle: Duration,
    /// SYNC counter overflow value (1019h), and the last counter sent.
    sync_overflow: Option<u8>,
    sync_counter: u8,
    heartbeat_timeout: Duration,
    events: VecDeque<EngineEvent>,
    tx: VecDeque<CanFrame>,
    cycles: u64,
    late_tpdos: u64,
}

impl std::fmt::Debug for BusEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BusEngine")
            .field("axes", &self.slots.len())
            .field("cycles", &self.cycles)
            .finish()
    }
}

impl BusEngine {
    /// The engine for `bus`; `demo` runs the built-in motion pattern until the PLC writes.
    pub fn new(bus: &BusSettings, demo: bool) -> Self {
        let slots = bus
            .axes
            .iter()
            .map(|a| {
                let node = NodeId::new(a.node_id).expect("validated node id");
                Slot {
                    node,
                    runtime: AxisRuntime::new(a.clone(), bus.cycle, demo, bus.max_missing_tpdos),
                    boot: Boot::new(BootConfig {
                        node,
                        identity: a.identity,
                        heartbeat_ms: bus.heartbeat_period.as_millis() as u16,
                        cycle: bus.cycle,
                        rated_torque_nm: a.rated_torque_nm,
                        boot_timeout: bus.boot_timeout,
                        retries: bus.retries,
                    }),
                    link: DriveLink::Booting,
                    input: AxisInput::default(),
                    fresh: false,
                    retry_at: None,
                }
            })
            .collect();
        Self {
            master: Master::new(bus.sdo_timeout),
            slots,
            cycle: bus.cycle,
            sync_overflow: bus.sync_counter,
            sync_counter: 0,
            heartbeat_timeout: bus.heartbeat_timeout,
            events: VecDeque::new(),
            tx: VecDeque::new(),
            cycles: 0,
            late_tpdos: 0,
        }
    }

    /// Starts booting every drive.
    pub fn start(&mut self, now: Instant) {
        for s in &mut self.slots {
            s.boot.start(now, &mut self.master);
        }
        self.drain_master(now);
    }

    /// Sends this cycle's SYNC (CiA 301 §7.2.5: COB-ID 080h, no data, or the counter 1..=
    /// overflow when 1019h is set). Call at each cycle deadline: the cycle is the SYNC
    /// time base, so no second timer can drift against it.
    pub fn begin_cycle(&mut self, _now: Instant) {
        for s in &mut self.slots {
            s.fresh = false;
        }
        let frame = match self.sync_overflow {
            Some(max) => {
                self.sync_counter = if self.sync_counter >= max {
                    1
                } else {
                    self.sync_counter + 1
                };
                CanFrame::new(0x080, &[self.sync_counter])
            }
            None => CanFrame::new(0x080, &[]),
        };
        self.tx.push_back(frame.expect("valid SYNC frame"));
        self.cycles += 1;
    }

    /// Whether every online axis has its TPDO1 of this cycle.
    pub fn inputs_complete(&self) -> bool {
        self.slots
            .iter()
            .all(|s| s.link != DriveLink::Online || s.fresh)
    }

    /// Steps every axis with `commands` (one per axis; `None` when the PLC has not written) and
    /// queues the RPDOs.
    pub fn compute(&mut self, now: Instant, commands: &[Option<AxisCommand>]) {
        for (i, s) in self.slots.iter_mut().enumerate() {
            let online = s.link == DriveLink::Online;
            if online && !s.fresh {
                self.late_tpdos += 1;
            }
            let input = AxisInput {
                fresh: s.fresh,
                ..s.input
            };
            let out = s
                .runtime
                .step(now, input, commands.get(i).and_then(|c| c.as_ref()));
            if online {
                let mut data = [0u8; 4];
                data[..2].copy_from_slice(&out.controlword.to_le_bytes());
                data[2..].copy_from_slice(&out.target_torque.to_le_bytes());
                let id = 0x200 + u16::from(s.node.raw());
                self.tx
                    .push_back(CanFrame::new(id, &data).expect("valid RPDO"));
            }
        }
    }

    /// Handles a received frame.
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        if let Some(id) = frame.std_id() {
            // TPDOs of our drives, straight to the axes (the hot path).
            let node = (id & 0x7F) as u8;
            if let Some(s) = self.slots.iter_mut().find(|s| s.node.raw() == node) {
                match id & !0x7F {
                    0x180 if frame.data().len() >= 8 && !frame.is_remote() => {
                        let d = frame.data();
                        s.input.position_counts = i32::from_le_bytes([d[0], d[1], d[2], d[3]]);
                        s.input.velocity_counts_s = i32::from_le_bytes([d[4], d[5], d[6], d[7]]);
                        s.fresh = true;
                        return;
                    }
                    0x280 if frame.data().len() >= 4 && !frame.is_remote() => {
                        let d = frame.data();
                        s.runtime.statusword(now, u16::from_le_bytes([d[0], d[1]]));
                        s.runtime.emcy(u16::from_le_bytes([d[2], d[3]]));
                        return;
                    }
                    _ => {}
                }
            }
        }
        self.master.handle_frame(now, frame);
        self.drain_master(now);
    }

    /// Handles timeouts (SDO, boot, heartbeat, boot retries).
    pub fn handle_timeout(&mut self, now: Instant) {
        for s in &mut self.slots {
            if matches!(s.link, DriveLink::Failed(_)) && s.retry_at.is_some_and(|t| now >= t) {
                // A drive powered up later than the gateway, or a transient failure: boot
                // it again (the axis stays faulted until the PLC resets it).
                s.retry_at = None;
                s.link = DriveLink::Booting;
                s.boot.start(now, &mut self.master);
            }
        }
        self.master.handle_timeout(now);
        for s in &mut self.slots {
            s.boot.handle_timeout(now, &mut self.master);
        }
        self.drain_master(now);
    }

    fn drain_master(&mut self, now: Instant) {
        while let Some(ev) = self.master.poll_event() {
            self.route(now, &ev);
        }
        for s in &mut self.slots {
            if s.link == DriveLink::Booting {
                match s.boot.outcome() {
                    Some(BootOutcome::Operational) => {
                        s.link = DriveLink::Online;
                        s.runtime.set_online(true, now);
                        // The drive was just configured to send heartbeats: expect one within the
                        // consumer time from now, not only after the first one arrives.
                        self.master
                            .monitor_from(s.node, self.heartbeat_timeout, now);
                        self.events.push_back(EngineEvent::Booted {
                            axis: s.runtime.settings().name.clone(),
                            node: s.node.raw(),
                        });
                    }
                    Some(BootOutcome::Failed(e)) => {
                        s.link = DriveLink::Failed(e.clone());
                        s.retry_at = Some(now + BOOT_RETRY);
                        s.runtime.raise(fault::BOOT_FAILED);
                        self.events.push_back(EngineEvent::BootFailed {
                            axis: s.runtime.settings().name.clone(),
                            error: e.clone(),
                        });
                    }
                    None => {}
                }
            }
        }
        while let Some(f) = self.master.poll_transmit() {
            self.tx.push_back(f);
        }
    }

    fn route(&mut self, now: Instant, ev: &MasterEvent) {
        let node = match ev {
            MasterEvent::Sdo { node, .. } | MasterEvent::Emcy { node, .. } => Some(*node),
            MasterEvent::Heartbeat(
                HeartbeatEvent::BootUp(n)
                | HeartbeatEvent::Timeout(n)
                | HeartbeatEvent::Resumed(n)
                | HeartbeatEvent::StateChanged { node: n, .. },
            ) => Some(*n),
            MasterEvent::Frame(_) => None,
        };
        let Some(slot) = node.and_then(|n| self.slots.iter_mut().find(|s| s.node == n)) else {
            return;
        };
        let name = slot.runtime.settings().name.clone();
        match ev {
            MasterEvent::Heartbeat(HeartbeatEvent::BootUp(_))
                if slot.link == DriveLink::Online || slot.link == DriveLink::Lost =>
            {
                // The drive rebooted while running: reconfigure it, and keep the axis faulted
                // until the PLC resets it.
                slot.runtime.set_online(false, now);
                slot.runtime.rebooted();
                slot.link = DriveLink::Booting;
                slot.boot.start(now, &mut self.master);
                // The boot-up just seen answers the reset the boot sends first.
                slot.boot.handle_event(now, &mut self.master, ev);
                self.events.push_back(EngineEvent::Rebooted {
                    axis: name,
                    node: slot.node.raw(),
                });
            }
            MasterEvent::Heartbeat(HeartbeatEvent::Timeout(_))
                if slot.link == DriveLink::Online =>
            {
                slot.link = DriveLink::Lost;
                slot.runtime.raise(fault::HEARTBEAT_LOST);
                slot.runtime.set_online(false, now);
                self.events.push_back(EngineEvent::HeartbeatLost {
                    axis: name,
                    node: slot.node.raw(),
                });
            }
            MasterEvent::Heartbeat(HeartbeatEvent::StateChanged { state, .. })
                if slot.link == DriveLink::Online && *state != NmtState::Operational =>
            {
                // Someone stopped the node (or it fell back to pre-operational): start it again;
                // its PDOs are silent meanwhile and the missing-TPDO check faults the axis.
                self.master.nmt(NmtCommand::Start, Some(slot.node));
            }
            MasterEvent::Emcy { emcy, .. } => {
                slot.runtime.emcy(emcy.code.0);
                self.events.push_back(EngineEvent::Emcy {
                    axis: name,
                    node: slot.node.raw(),
                    code: emcy.code.0,
                    name: emcy.code.name(),
                });
            }
            _ => slot.boot.handle_event(now, &mut self.master, ev),
        }
    }

    /// The next frame to send.
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }

    /// The next deadline of the protocol (SDO, boot, heartbeat), besides the cycle.
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.slots
            .iter()
            .flat_map(|s| [s.retry_at, s.boot.poll_timeout()])
            .fold(self.master.poll_timeout(), earliest)
    }

    /// The next event for the log.
    pub fn poll_event(&mut self) -> Option<EngineEvent> {
        self.events.pop_front()
    }

    /// Every axis' status, in configuration order.
    pub fn statuses(&self) -> Vec<AxisStatus> {
        self.slots.iter().map(|s| s.runtime.status()).collect()
    }

    /// Every axis' drive link.
    pub fn links(&self) -> Vec<(String, DriveLink)> {
        self.slots
            .iter()
            .map(|s| (s.runtime.settings().name.clone(), s.link.clone()))
            .collect()
    }

    /// The runtimes (for traces and tests).
    pub fn runtime(&self, axis: usize) -> Option<&AxisRuntime> {
        self.slots.get(axis).map(|s| &s.runtime)
    }

    /// Cycles run and TPDOs that missed their cycle.
    pub fn counters(&self) -> (u64, u64) {
        (self.cycles, self.late_tpdos)
    }

    /// The cycle period.
    pub fn cycle(&self) -> Duration {
        self.cycle
    }

    /// Asks every drive to stop (NMT stop) at shutdown, after the axes were disabled.
    pub fn stop_all(&mut self) {
        for s in &self.slots {
            if s.link == DriveLink::Online {
                self.master
                    .nmt(NmtCommand::EnterPreOperational, Some(s.node));
            }
        }
        while let Some(f) = self.master.poll_transmit() {
            self.tx.push_back(f);
        }
    }
}
