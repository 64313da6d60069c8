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
//!
//! Besides axes, a bus carries arm groups (two of its axes stepped together by a
//! [`GroupRuntime`], which runs first each cycle and gives its joints their references and
//! torques) and heater nodes (a [`HeaterRuntime`] fed by a temperature TPDO every few SYNCs; not
//! waited for by [`BusEngine::inputs_complete`]). Axes and heaters share the boot, heartbeat,
//! reboot and EMCY handling of a node.
use std::collections::VecDeque;
use std::time::Duration;

use drives::master::{Master, MasterEvent};
use drives::nmt::{HeartbeatEvent, NmtCommand, NmtState};
use drives::sdo::{AbortOrigin, SdoAbortCode, SdoClientEvent};
use drives::time::earliest;
use drives::{CanFrame, CanNode, Instant, NodeId};

use control::motion::modulo::Unwrapper;

use crate::axis::{fault, AxisInput, AxisRuntime};
use crate::boot::{Boot, BootConfig, BootError, BootOutcome};
use crate::group::{GroupInputs, GroupRuntime};
use crate::heater::HeaterRuntime;
use crate::image::{
    heater_alarm_bits as ha, AxisCommand, AxisStatus, GroupCommand, GroupStatus, HeaterCommand,
    HeaterStatus,
};
use crate::plan::{
    controlword_cob_id, torque_slots, TorqueSlot, CONTROLWORD_INHIBIT_MS, CONTROLWORD_REFRESH_MS,
};
use crate::sdo_gate::{AccessFailure, AccessOp, AccessResult, SdoJob, QUEUE_DEPTH};
use crate::settings::{BusSettings, MasterRef, MasterSource};
use crate::shared_pdo::{velocity_counts_s, ControlwordSender, SharedTorques};
use crate::supervision::{is_master_loss_emcy, MasterHeartbeat, NodeSupervision};
use control::motion::MasterState;

/// One cycle's commands of the PLC for a bus (`None`: no PLC write seen yet).
#[derive(Debug, Clone, Default)]
pub struct BusCommands {
    pub axes: Vec<Option<AxisCommand>>,
    pub groups: Vec<Option<GroupCommand>>,
    pub heaters: Vec<Option<HeaterCommand>>,
    /// The bus' virtual masters' commands.
    pub masters: Vec<Option<crate::image::MasterCommand>>,
}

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
    /// The bus' interface failed: nothing goes out or comes in until it is open again.
    BusDown,
}

/// A drive whose boot failed is booted again after this long.
pub const BOOT_RETRY: Duration = Duration::from_secs(5);

/// How long after a refused write of 6060h it is tried again.
const MODE_RETRY: Duration = Duration::from_secs(1);

/// A change of an axis' friction condition: `from` and `to`, the sliding level of the window
/// it was judged on, its drift from the baseline and the baseline (learnt: `to` is normal and
/// `from` learning).
#[derive(Debug, Clone, PartialEq)]
pub struct FrictionChange {
    pub axis: String,
    pub node: u8,
    pub from: control::condition::Condition,
    pub to: control::condition::Condition,
    pub sliding_nm: f64,
    pub drift_pct: f64,
    pub baseline_nm: f64,
}

/// Something the bus reports to the log.
#[derive(Debug, Clone, PartialEq)]
pub enum EngineEvent {
    /// An axis' homing started, ended or failed.
    Homing {
        axis: String,
        node: u8,
        event: crate::axis::HomingEvent,
        /// The axis' user units per rad and unit name, to log positions in them.
        user_per_rad: f64,
        unit: String,
    },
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
    /// A booted node did not accept some of the supervision objects (named). `supervised`:
    /// it still reaches a safe state by itself when the gateway stops; otherwise it is refused
    /// unless `allowed` (`allow_unsupervised = true`).
    Supervision {
        axis: String,
        node: u8,
        missing: Vec<&'static str>,
        supervised: bool,
        allowed: bool,
    },
    /// A lost node's heartbeat came back without a boot-up message: it is booted again (and
    /// stays faulted until the PLC resets it).
    HeartbeatResumed {
        axis: String,
        node: u8,
    },
    /// An axis' fault bit rose, or its code changed while set (a cause replacing a symptom):
    /// `code` as the PLC reads it, `error_rad` the position error of the cycle it was seen in.
    AxisFault {
        axis: String,
        node: u8,
        code: u16,
        name: Option<&'static str>,
        error_rad: f64,
    },
    /// The PLC wrote a block for the first time: from now on it commands that axis, group or
    /// heater (which leaves the demo pattern if it ran one); the other blocks run on.
    PlcTakeover {
        /// "axis", "group" or "heater".
        kind: &'static str,
        name: String,
        demo: bool,
    },
    /// An axis' friction condition changed (condition monitoring).
    FrictionCondition(FrictionChange),
    /// An axis' print-mark registration missed `missed_in_row` marks in a row and raised its
    /// alarm (`raised`), or the PLC cleared it (bit 13 set again).
    RegistrationAlarm {
        axis: String,
        node: u8,
        raised: bool,
        missed_in_row: u32,
    },
    /// A drive's own error history (1003h), read by SDO after its EMCY: `reported` the
    /// number of errors sub 0 gave, `entries` the newest first (at most
    /// [`DRIVE_ERRORS_READ`]); `aborted` the SDO abort code if the read stopped short.
    DriveErrorHistory {
        axis: String,
        /// The axis' index on this bus.
        index: usize,
        node: u8,
        reported: u8,
        entries: Vec<u32>,
        aborted: Option<u32>,
    },
    /// An axis' fault bit fell (the PLC's reset was taken).
    AxisFaultCleared {
        axis: String,
        node: u8,
        code: u16,
    },
}

/// The name of a fault code an axis reports: a gateway fault, or the drive's EMCY class.
pub fn fault_name(code: u16) -> Option<&'static str> {
    fault::name(code).or_else(|| drives::emcy::EmcyCode(code).name())
}

/// What a node on the bus is to the gateway.
enum Unit {
    Axis(Box<AxisRuntime>),
    Heater(Box<HeaterRuntime>),
}

impl Unit {
    fn name(&self) -> &str {
        match self {
            Unit::Axis(a) => &a.settings().name,
            Unit::Heater(h) => &h.settings().name,
        }
    }

    fn set_online(&mut self, online: bool, now: Instant) {
        match self {
            Unit::Axis(a) => a.set_online(online, now),
            Unit::Heater(h) => h.set_online(online),
        }
    }

    /// A gateway fault code of [`fault`]; a heater raises the matching alarm.
    fn raise(&mut self, code: u16) {
        match self {
            Unit::Axis(a) => a.raise(code),
            Unit::Heater(h) => h.raise(match code {
                fault::BOOT_FAILED => ha::BOOT_FAILED,
                fault::REBOOTED => ha::REBOOTED,
                _ => ha::COMMUNICATION,
            }),
        }
    }

    /// Holds the unit faulted whatever the PLC resets (`None` lifts it): an axis with gateway
    /// fault `code`, a heater with its `UNSUPERVISED` alarm.
    fn inhibit(&mut self, code: Option<u16>) {
        match self {
            Unit::Axis(a) => a.inhibit(code),
            Unit::Heater(h) => h.inhibit(code.is_some()),
        }
    }

    fn rebooted(&mut self) {
        match self {
            Unit::Axis(a) => a.rebooted(),
            Unit::Heater(h) => h.raise(ha::REBOOTED),
        }
    }

    fn emcy(&mut self, code: u16) {
        match self {
            Unit::Axis(a) => a.emcy(code),
            Unit::Heater(h) => h.emcy(code),
        }
    }
}

struct Slot {
    node: NodeId,
    unit: Unit,
    boot: Boot,
    link: DriveLink,
    input: AxisInput,
    /// Unwraps the drive's 32-bit position (6064h) into the continuous count of `input`; set
    /// by the first position TPDO.
    unwrap: Option<Unwrapper>,
    /// TPDO1 seen since the last SYNC.
    fresh: bool,
    /// When a failed boot is tried again.
    retry_at: Option<Instant>,
    /// Time the last cycle's computation of this unit took [us].
    compute_us: f64,
    /// The axis fault last reported to the log (see [`EngineEvent::AxisFault`]).
    reported_fault: Option<u16>,
    /// The PLC has commanded this unit (see [`EngineEvent::PlcTakeover`]).
    taken: bool,
    /// The read of the drive's error history (1003h) after an EMCY, if one runs.
    errors: Option<ErrorHistoryRead>,
    /// Another EMCY came during that read: read again when it ends.
    errors_again: bool,
    /// The axis' slot in a shared torque RPDO (the `shared` PDO layout).
    torque: Option<TorqueSlot>,
    /// Its controlword RPDO in the `shared` layout.
    controlword: ControlwordSender,
    /// The last position (continuous counts) and the cycle it came in: the `shared` layout's
    /// TPDO has no velocity.
    last_position: Option<(i64, u64)>,
    /// The mode of operation (6060h) the drive is known to be in: the boot's, then the last
    /// one written (`None` while it is not online).
    drive_mode: Option<i8>,
    /// A write of 6060h in flight (an axis' homing, see [`AxisRuntime::wanted_mode`]).
    mode_write: Option<i8>,
    /// After a refused write, when to try again.
    mode_retry_at: Option<Instant>,
}

/// CiA 402 controlword "quick stop" (bits 1 set, 2 clear: xxxx x01xb), sent to a drive of a
/// shared torque frame that goes offline.
const QUICK_STOP_CONTROLWORD: u16 = 0x0002;

/// A drive's controlword RPDO in the `shared` layout.
fn controlword_frame(node: NodeId, controlword: u16) -> CanFrame {
    CanFrame::new(controlword_cob_id(node.raw()), &controlword.to_le_bytes())
        .expect("an 11-bit COB-ID and 2 bytes make a valid frame")
}

/// Entries of a drive's error history (1003h) the gateway reads: CiA 301 allows up to 254,
/// drives keep 4 to 16; the newest come first.
pub const DRIVE_ERRORS_READ: u8 = 8;

/// A read of 1003h in progress: sub 0 first (how many), then sub 1 (the newest) on.
#[derive(Debug, Clone, Default)]
struct ErrorHistoryRead {
    reported: u8,
    entries: Vec<u32>,
}

impl Slot {
    fn axis(&self) -> Option<&AxisRuntime> {
        match &self.unit {
            Unit::Axis(a) => Some(a),
            Unit::Heater(_) => None,
        }
    }
}

/// The engine of one bus.
pub struct BusEngine {
    master: Master,
    sdo_timeout: Duration,
    /// The axes first (in configuration order, so axis `i` is slot `i`), then the heaters.
    slots: Vec<Slot>,
    n_axes: usize,
    groups: Vec<GroupRuntime>,
    group_compute_us: Vec<f64>,
    /// Per group, whether the PLC has commanded it.
    group_taken: Vec<bool>,
    /// The demo pattern runs where the PLC has not taken over.
    demo: bool,
    /// Per axis, the command its group gives it this cycle (kept across cycles).
    joint_cmds: Vec<Option<AxisCommand>>,
    cycle: Duration,
    /// This bus' SYNC frames in the order they are sent (see [`sync_frames`]), and the next.
    sync: Vec<CanFrame>,
    sync_next: usize,
    heartbeat_timeout: Duration,
    /// The gateway's own heartbeat, sent from the cycle (so a stalled cycle stops it).
    master_heartbeat: Option<MasterHeartbeat>,
    events: VecDeque<EngineEvent>,
    tx: VecDeque<CanFrame>,
    /// The shared torque RPDOs (the `shared` PDO layout; empty otherwise).
    shared: Vec<SharedTorques>,
    cycles: u64,
    late_tpdos: u64,
    /// The virtual masters of the bus' lines, stepped first every cycle.
    masters: Vec<crate::line_master::MasterRuntime>,
    /// The order the slots are stepped in: axes that are masters of others before their
    /// slaves (so a slave follows its master axis' state of the same cycle), then the heaters.
    step_order: Vec<usize>,
    /// Each axis as a master this cycle, once stepped: its setpoint and its actual state.
    axis_states: Vec<Option<(MasterState, MasterState)>>,
    /// SDO access of the service's clients (the PLC's CiA 309-2 requests).
    access: AccessQueue,
}

/// The SDO requests of the service's clients on this bus (see [`crate::sdo_gate`]): waiting
/// for their node's SDO client, and in progress (at most one per node).
#[derive(Debug, Default)]
struct AccessQueue {
    rx: Option<std::sync::mpsc::Receiver<SdoJob>>,
    waiting: VecDeque<SdoJob>,
    running: Vec<SdoJob>,
    /// The bus' interface is down: every request fails at once.
    bus_down: bool,
}

impl AccessQueue {
    fn running_on(&self, node: NodeId) -> bool {
        self.running.iter().any(|j| j.node == node)
    }

    /// Ends the transfer running on `node`, if any, with `outcome`.
    fn finish(&mut self, node: NodeId, outcome: AccessResult) -> bool {
        match self.running.iter().position(|j| j.node == node) {
            Some(i) => {
                self.running.swap_remove(i).answer(outcome);
                true
            }
            None => false,
        }
    }
}

/// A finished SDO transfer as the caller of [`crate::sdo_gate`] sees it.
fn access_outcome(event: &SdoClientEvent) -> AccessResult {
    match event {
        SdoClientEvent::Uploaded { data, .. } => Ok(data.clone()),
        SdoClientEvent::Downloaded { .. } => Ok(Vec::new()),
        SdoClientEvent::Aborted {
            code,
            origin: AbortOrigin::Remote,
            ..
        } => Err(AccessFailure::Aborted(code.code())),
        SdoClientEvent::Aborted { code, .. }
            if code.code() == SdoAbortCode::ProtocolTimedOut.code() =>
        {
            Err(AccessFailure::NoAnswer)
        }
        SdoClientEvent::Aborted { code, .. } => Err(AccessFailure::AbortedHere(code.code())),
    }
}

impl std::fmt::Debug for BusEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BusEngine")
            .field("axes", &self.slots.len())
            .field("cycles", &self.cycles)
            .finish()
    }
}

/// The order a bus' slots are stepped in (see `BusEngine::step_order`): the axes by how many
/// axis masters are above them (none first), in configuration order among equals; then the
/// heaters. The settings refuse a cycle of axis masters.
fn step_order(bus: &crate::settings::BusSettings) -> Vec<usize> {
    let depth = |mut i: usize| {
        let mut d = 0;
        while let Some(MasterRef::Axis { axis, .. }) = bus.axes[i].master {
            d += 1;
            i = axis;
            if d > bus.axes.len() {
                break;
            }
        }
        d
    };
    let mut order: Vec<usize> = (0..bus.axes.len()).collect();
    order.sort_by_key(|&i| depth(i));
    order.extend(bus.axes.len()..bus.axes.len() + bus.heaters.len());
    order
}

impl BusEngine {
    /// The engine for `bus`; `demo` runs the built-in motion pattern until the PLC writes.
    pub fn new(bus: &BusSettings, demo: bool) -> Self {
        let m = bus.master;
        let boot = |node, identity, rated_torque_nm, heater_tpdo_every, supervision| {
            Boot::new(BootConfig {
                node,
                identity,
                heartbeat_ms: bus.heartbeat_period.as_millis() as u16,
                cycle: bus.cycle,
                rated_torque_nm,
                boot_timeout: bus.boot_timeout,
                retries: bus.retries,
                heater_tpdo_every,
                supervision,
                parameters: Vec::new(),
                store_parameters: false,
                torque: None,
                mode: crate::settings::DriveMode::Cst,
                touch_probe: false,
            })
        };
        let heater_supervision = |h| NodeSupervision::for_heater(&m, h, bus.cycle);
        let cycles_of =
            |ms: u32| (u128::from(ms) * 1000 / bus.cycle.as_micros().max(1)).max(1) as u64;
        let controlword = ControlwordSender::new(
            cycles_of(CONTROLWORD_INHIBIT_MS),
            cycles_of(CONTROLWORD_REFRESH_MS),
        );
        let torque_slots = torque_slots(bus);
        let slot = |node, unit, boot, torque| Slot {
            node,
            unit,
            boot,
            link: DriveLink::Booting,
            input: AxisInput::default(),
            unwrap: None,
            fresh: false,
            retry_at: None,
            compute_us: 0.0,
            reported_fault: None,
            taken: false,
            errors: None,
            errors_again: false,
            torque,
            controlword: controlword.clone(),
            last_position: None,
            drive_mode: None,
            mode_write: None,
            mode_retry_at: None,
        };
        let mut slots: Vec<Slot> = bus
            .axes
            .iter()
            .enumerate()
            .map(|(i, a)| {
                let node = NodeId::new(a.node_id).expect("validated node id");
                let mut rt = AxisRuntime::new(a.clone(), bus.cycle, demo, bus.max_missing_tpdos);
                if bus.groups.iter().any(|g| g.joints.contains(&i)) {
                    rt.make_joint();
                }
                slot(
                    node,
                    Unit::Axis(Box::new(rt)),
                    Boot::new(BootConfig::for_axis(bus, a)),
                    torque_slots[i],
                )
            })
            .collect();
        for h in &bus.heaters {
            let node = NodeId::new(h.node_id).expect("validated node id");
            slots.push(slot(
                node,
                // The heater's demo (regulating to 160 degC without a PLC) only ever runs on a
                // simulated jaw: `--demo` on a real line moves axes, it does not heat jaws.
                Unit::Heater(Box::new(HeaterRuntime::new(
                    h.clone(),
                    demo && bus.kind == crate::settings::BusKind::Sim,
                ))),
                boot(
                    node,
                    h.identity,
                    0.0,
                    Some(h.period_cycles),
                    heater_supervision(h),
                ),
                None,
            ));
        }
        let groups: Vec<GroupRuntime> = bus
            .groups
            .iter()
            .map(|g| {
                let joints = g.joints.map(|j| bus.axes[j].clone());
                GroupRuntime::new(g.clone(), joints, bus.cycle, demo)
            })
            .collect();
        Self {
            master: Master::new(bus.sdo_timeout),
            sdo_timeout: bus.sdo_timeout,
            n_axes: bus.axes.len(),
            joint_cmds: vec![None; bus.axes.len()],
            group_compute_us: vec![0.0; groups.len()],
            group_taken: vec![false; groups.len()],
            demo,
            groups,
            slots,
            cycle: bus.cycle,
            sync: sync_frames(bus.sync_counter),
            sync_next: 0,
            heartbeat_timeout: bus.heartbeat_timeout,
            master_heartbeat: m.heartbeat.map(|p| MasterHeartbeat::new(m.node_id, p)),
            events: VecDeque::new(),
            tx: VecDeque::new(),
            shared: SharedTorques::for_slots(&torque_slots),
            cycles: 0,
            late_tpdos: 0,
            masters: bus
                .masters
                .iter()
                .map(|m| {
                    crate::line_master::MasterRuntime::new(m.clone(), bus.cycle.as_secs_f64(), demo)
                })
                .collect(),
            step_order: step_order(bus),
            axis_states: vec![None; bus.axes.len()],
            access: AccessQueue::default(),
        }
    }

    /// Takes the SDO requests of the service's clients from `rx` (see [`crate::sdo_gate`]).
    pub fn attach_access(&mut self, rx: std::sync::mpsc::Receiver<SdoJob>) {
        self.access.rx = Some(rx);
    }

    /// Takes new SDO requests (without waiting) and starts those whose node's SDO client is
    /// free; the runner calls it once a cycle, after the cycle's frames. The frames it queues
    /// go out with the next [`poll_transmit`](Self::poll_transmit).
    pub fn serve_access(&mut self, now: Instant) {
        let a = &mut self.access;
        if let Some(rx) = &a.rx {
            while a.waiting.len() + a.running.len() < QUEUE_DEPTH {
                match rx.try_recv() {
                    Ok(job) => a.waiting.push_back(job),
                    Err(_) => break,
                }
            }
        }
        if self.access.waiting.is_empty() {
            return; // nothing asked of the master: no frame, no event
        }
        let mut later = VecDeque::new();
        while let Some(job) = self.access.waiting.pop_front() {
            if !job.wanted() {
                continue; // its caller gave up
            }
            if self.access.bus_down {
                job.answer(Err(AccessFailure::BusDown));
                continue;
            }
            if let AccessOp::Nmt { command, all } = job.op {
                // No SDO client needed. A node the gateway runs reacts as it does to anyone's
                // NMT command (a reset is a reboot: the boot runs again; see `route`).
                self.master.nmt(command, (!all).then_some(job.node));
                job.answer(Ok(Vec::new()));
                continue;
            }
            let slot = self.slots.iter().find(|s| s.node == job.node);
            let free = match slot.map(|s| (&s.link, s.errors.is_some() || s.mode_write.is_some())) {
                None => true,
                Some((DriveLink::Lost, _)) => {
                    job.answer(Err(AccessFailure::NodeLost));
                    continue;
                }
                Some((DriveLink::BusDown, _)) => {
                    job.answer(Err(AccessFailure::BusDown));
                    continue;
                }
                // The boot, the read of the error history or a mode switch has the node's SDO
                // client.
                Some((DriveLink::Booting, _)) | Some((_, true)) => false,
                Some((DriveLink::Online | DriveLink::Failed(_), false)) => true,
            };
            if !free || self.access.running_on(job.node) {
                later.push_back(job);
                continue;
            }
            // (NMT was sent above: what is left reads or writes.)
            let started = match &job.op {
                AccessOp::Write { index, sub, data } => {
                    self.master
                        .download(now, job.node, *index, *sub, data.clone())
                }
                op => match op.object() {
                    Some((index, sub)) => self.master.upload(now, job.node, index, sub),
                    None => continue,
                },
            };
            match started {
                Ok(()) => self.access.running.push(job),
                Err(drives::sdo::SdoClientError::Busy) => later.push_back(job),
                Err(drives::sdo::SdoClientError::TooLong) => job.answer(Err(
                    AccessFailure::AbortedHere(SdoAbortCode::OutOfMemory.code()),
                )),
            }
        }
        self.access.waiting = later;
        self.drain_master(now);
    }

    /// Starts booting every drive.
    pub fn start(&mut self, now: Instant) {
        for s in &mut self.slots {
            s.boot.start(now, &mut self.master);
        }
        self.drain_master(now);
    }

    /// Sends this cycle's SYNC (CiA 301 §7.2.5: COB-ID 080h, no data, or the counter 1..=
    /// overflow when 1019h is set), and the gateway's heartbeat when it is due. Call at each
    /// cycle deadline: the cycle is the SYNC time base, so no second timer can drift against
    /// it, and a cycle that stalls stops the heartbeat the drives watch.
    pub fn begin_cycle(&mut self, now: Instant) {
        self.tx.push_back(self.sync[self.sync_next]);
        self.sync_next = (self.sync_next + 1) % self.sync.len();
        self.begin_cycle_on_sync(now);
    }

    /// Starts a cycle on a SYNC that somebody else sent (the kernel's timer, see
    /// [`BusEngine::sync_frames`]): the same as [`BusEngine::begin_cycle`] without sending one.
    /// The heartbeat stays the bus thread's, so a thread that stalls still goes silent.
    pub fn begin_cycle_on_sync(&mut self, now: Instant) {
        for s in &mut self.slots {
            s.fresh = false;
        }
        if let Some(hb) = self.master_heartbeat.as_mut().and_then(|h| h.poll(now)) {
            self.tx.push_back(hb);
        }
        self.cycles += 1;
    }

    /// The SYNC frames of this bus, in the order they are sent (see [`sync_frames`]).
    pub fn sync_frames(&self) -> Vec<CanFrame> {
        self.sync.clone()
    }

    /// Whether every online axis has its TPDO1 of this cycle (heaters send theirs every
    /// few cycles, in a phase of their own, and are not waited for).
    pub fn inputs_complete(&self) -> bool {
        self.slots[..self.n_axes]
            .iter()
            .all(|s| s.link != DriveLink::Online || s.fresh)
    }

    /// Steps every axis with `commands` (one per axis; `None` when the PLC has not written) and
    /// queues the RPDOs; groups and heaters get no PLC command.
    pub fn compute(&mut self, now: Instant, commands: &[Option<AxisCommand>]) {
        let all = BusCommands {
            axes: commands.to_vec(),
            groups: vec![None; self.groups.len()],
            heaters: vec![None; self.slots.len() - self.n_axes],
            masters: vec![None; self.masters.len()],
        };
        self.compute_all(now, &all);
    }

    /// Hands each axis the count of friction relearns maintenance asked for (`count` of this
    /// bus' axis index; see [`ProcessImage::request_relearn`](crate::image::ProcessImage)).
    pub fn maintenance_relearns(&mut self, count: impl Fn(usize) -> u32) {
        for (i, s) in self.slots.iter_mut().enumerate().take(self.n_axes) {
            if let Unit::Axis(rt) = &mut s.unit {
                rt.maintenance_relearns(count(i));
            }
        }
    }

    /// Steps every group, axis and heater with the PLC's commands and queues the RPDOs.
    pub fn compute_all(&mut self, now: Instant, commands: &BusCommands) {
        self.note_takeovers(commands);
        // The virtual masters first: the axes geared to them follow this cycle's state.
        for (m, master) in self.masters.iter_mut().enumerate() {
            master.step(commands.masters.get(m).and_then(|c| c.as_ref()));
        }
        // Groups first: they give their joints this cycle's commands, references and torques.
        let joint_cmds = &mut self.joint_cmds;
        for (g, group) in self.groups.iter_mut().enumerate() {
            let t0 = std::time::Instant::now();
            let [j1, j2] = group.joints();
            let (a, b) = (&self.slots[j1], &self.slots[j2]);
            let (ra, rb) = (
                a.axis().expect("joints are axes"),
                b.axis().expect("joints are axes"),
            );
            let q = |s: &Slot, rt: &AxisRuntime| {
                let k = rt.settings().rad_per_count();
                (
                    s.input.position_counts as f64 * k,
                    f64::from(s.input.velocity_counts_s) * k,
                )
            };
            let (qa, qb) = (q(a, ra), q(b, rb));
            let inputs = GroupInputs {
                q: [qa.0, qb.0],
                qdot: [qa.1, qb.1],
                fresh: a.fresh && b.fresh,
                joints: [ra.status(), rb.status()],
                enabled: [ra.is_enabled(), rb.is_enabled()],
            };
            let out = group.step(&inputs, commands.groups.get(g).and_then(|c| c.as_ref()));
            joint_cmds[j1] = Some(out.commands[0]);
            joint_cmds[j2] = Some(out.commands[1]);
            if let Some(d) = out.drives {
                for (k, j) in [j1, j2].into_iter().enumerate() {
                    if let Unit::Axis(rt) = &mut self.slots[j].unit {
                        rt.drive_joint(d[k]);
                    }
                }
            }
            self.group_compute_us[g] = t0.elapsed().as_secs_f64() * 1e6;
        }
        for k in 0..self.step_order.len() {
            let i = self.step_order[k];
            let s = &mut self.slots[i];
            let t0 = std::time::Instant::now();
            let online = s.link == DriveLink::Online;
            let id = 0x200 + u16::from(s.node.raw());
            match &mut s.unit {
                Unit::Axis(rt) => {
                    if online && !s.fresh {
                        self.late_tpdos += 1;
                    }
                    let input = AxisInput {
                        fresh: s.fresh,
                        ..s.input
                    };
                    let cmd = if rt.is_joint() {
                        joint_cmds[i].as_ref()
                    } else {
                        commands.axes.get(i).and_then(|c| c.as_ref())
                    };
                    match rt.settings().master {
                        Some(MasterRef::Virtual(m)) => {
                            if let Some(m) = self.masters.get(m) {
                                rt.set_master(m.state());
                            }
                        }
                        Some(MasterRef::Axis { axis, source }) => {
                            if let Some((setpoint, actual)) = self.axis_states[axis] {
                                rt.set_master(match source {
                                    MasterSource::Setpoint => setpoint,
                                    MasterSource::Actual => actual,
                                });
                            }
                        }
                        None => {}
                    }
                    let out = rt.step(now, input, cmd);
                    self.axis_states[i] = Some(rt.as_master());
                    if let Some(event) = rt.take_homing_event() {
                        self.events.push_back(EngineEvent::Homing {
                            axis: rt.settings().name.clone(),
                            node: s.node.raw(),
                            event,
                            user_per_rad: rt.settings().user_units_per_rad(),
                            unit: rt.settings().user_unit.clone(),
                        });
                    }
                    if let Some((raised, missed_in_row)) = rt.take_registration_alarm() {
                        self.events.push_back(EngineEvent::RegistrationAlarm {
                            axis: rt.settings().name.clone(),
                            node: s.node.raw(),
                            raised,
                            missed_in_row,
                        });
                    }
                    if let Some(ch) = rt.take_condition_change() {
                        self.events
                            .push_back(EngineEvent::FrictionCondition(FrictionChange {
                                axis: rt.settings().name.clone(),
                                node: s.node.raw(),
                                from: ch.from,
                                to: ch.to,
                                sliding_nm: ch.levels.sliding_nm,
                                drift_pct: ch.drift_pct,
                                baseline_nm: rt.status().friction_baseline_nm,
                            }));
                    }
                    let active = rt.active_fault();
                    if active != s.reported_fault {
                        let axis = rt.settings().name.clone();
                        let node = s.node.raw();
                        let ev = if let Some(code) = active {
                            EngineEvent::AxisFault {
                                axis,
                                node,
                                code,
                                name: fault_name(code),
                                error_rad: rt.position_error_rad(),
                            }
                        } else {
                            EngineEvent::AxisFaultCleared {
                                axis,
                                node,
                                code: s.reported_fault.unwrap_or_default(),
                            }
                        };
                        self.events.push_back(ev);
                        s.reported_fault = active;
                    }
                    match (online, s.torque) {
                        (true, None) => {
                            // Controlword, then the set-point of the axis' mode.
                            let mut data = [0u8; 6];
                            data[..2].copy_from_slice(&out.controlword.to_le_bytes());
                            let len = match rt.settings().mode {
                                crate::settings::DriveMode::Cst => {
                                    data[2..4].copy_from_slice(&out.target_torque.to_le_bytes());
                                    4
                                }
                                _ => {
                                    data[2..].copy_from_slice(&out.setpoint.to_le_bytes());
                                    6
                                }
                            };
                            self.tx
                                .push_back(CanFrame::new(id, &data[..len]).expect("valid RPDO"));
                        }
                        (true, Some(t)) => {
                            self.shared[t.chunk].set(t.slot, out.target_torque);
                            if let Some(cw) = s.controlword.step(self.cycles, out.controlword) {
                                self.tx.push_back(controlword_frame(s.node, cw));
                            }
                        }
                        (false, Some(_)) => {
                            // The chunk's frame goes on for the others, so this drive's RPDO
                            // deadline is fed with torque 0: tell it to quick stop instead,
                            // once (a drive that still hears ramps to rest by its own 6085h, as
                            // it would on the deadline in its own RPDO).
                            if s.controlword.has_sent() {
                                self.tx
                                    .push_back(controlword_frame(s.node, QUICK_STOP_CONTROLWORD));
                            }
                            s.controlword.reset();
                            s.last_position = None;
                        }
                        (false, None) => {}
                    }
                }
                Unit::Heater(h) => {
                    let cmd = commands
                        .heaters
                        .get(i - self.n_axes)
                        .and_then(|c| c.as_ref());
                    if let Some(power) = h.step(cmd) {
                        if online {
                            self.tx.push_back(
                                CanFrame::new(id, &power.to_le_bytes()).expect("valid RPDO"),
                            );
                        }
                    }
                }
            }
            s.compute_us = t0.elapsed().as_secs_f64() * 1e6;
        }
        for f in &mut self.shared {
            if let Some((data, len)) = f.take() {
                self.tx
                    .push_back(CanFrame::new(f.cob_id, &data[..len]).expect("valid RPDO"));
            }
        }
        self.switch_modes(now);
    }

    /// Writes 6060h to each online drive whose axis wants another mode of operation (homing
    /// and back, see [`AxisRuntime::wanted_mode`]), when its SDO client is free; the answer
    /// comes back in [`route`](Self::route). The frame goes out with this cycle's.
    fn switch_modes(&mut self, now: Instant) {
        for s in &mut self.slots {
            let Unit::Axis(rt) = &s.unit else { continue };
            let wanted = rt.wanted_mode();
            if s.link != DriveLink::Online
                || s.drive_mode.is_none_or(|m| m == wanted)
                || s.mode_write.is_some()
                || s.errors.is_some()
                || s.mode_retry_at.is_some_and(|t| now < t)
                || self.access.running_on(s.node)
            {
                continue;
            }
            if self
                .master
                .download(now, s.node, 0x6060, 0, vec![wanted as u8])
                .is_ok()
            {
                s.mode_write = Some(wanted);
                s.mode_retry_at = None;
            }
        }
        while let Some(f) = self.master.poll_transmit() {
            self.tx.push_back(f);
        }
    }

    /// The answer to a slot's write of 6060h.
    fn mode_written(slot: &mut Slot, now: Instant, event: &SdoClientEvent) {
        let Some(mode) = slot.mode_write.take() else {
            return;
        };
        let result = match event {
            SdoClientEvent::Downloaded { .. } => {
                slot.drive_mode = Some(mode);
                Ok(())
            }
            SdoClientEvent::Aborted { code, .. } => {
                slot.mode_retry_at = Some(now + MODE_RETRY);
                Err(code.code())
            }
            SdoClientEvent::Uploaded { .. } => return,
        };
        if let Unit::Axis(rt) = &mut slot.unit {
            if rt.mode_written(mode, result) {
                // Homed: 6064h counts from the home now.
                slot.unwrap = None;
                slot.last_position = None;
            }
        }
    }

    /// A [`EngineEvent::PlcTakeover`] for each unit the PLC commands for the first time.
    fn note_takeovers(&mut self, commands: &BusCommands) {
        let demo = self.demo;
        for (g, group) in self.groups.iter().enumerate() {
            if !self.group_taken[g] && commands.groups.get(g).is_some_and(Option::is_some) {
                self.group_taken[g] = true;
                self.events.push_back(EngineEvent::PlcTakeover {
                    kind: "group",
                    name: group.settings().name.clone(),
                    demo,
                });
            }
        }
        for (i, s) in self.slots.iter_mut().enumerate() {
            if s.taken {
                continue;
            }
            let (kind, cmd) = match &s.unit {
                Unit::Axis(rt) if rt.is_joint() => continue, // commanded through its group
                Unit::Axis(_) => ("axis", commands.axes.get(i).is_some_and(Option::is_some)),
                Unit::Heater(_) => (
                    "heater",
                    commands
                        .heaters
                        .get(i - self.n_axes)
                        .is_some_and(Option::is_some),
                ),
            };
            if cmd {
                s.taken = true;
                self.events.push_back(EngineEvent::PlcTakeover {
                    kind,
                    name: s.unit.name().to_string(),
                    demo,
                });
            }
        }
    }

    /// Handles a received frame.
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        if let Some(id) = frame.std_id() {
            // TPDOs of our drives, straight to the axes (the hot path).
            let node = (id & 0x7F) as u8;
            if let Some(s) = self.slots.iter_mut().find(|s| s.node.raw() == node) {
                let d = frame.data();
                match (&mut s.unit, id & !0x7F) {
                    (Unit::Axis(_), 0x180)
                        if d.len() >= if s.torque.is_some() { 4 } else { 8 }
                            && !frame.is_remote() =>
                    {
                        let raw = i32::from_le_bytes([d[0], d[1], d[2], d[3]]);
                        s.input.position_counts = match &mut s.unwrap {
                            Some(u) => u.update(raw),
                            None => s.unwrap.insert(Unwrapper::new(raw)).continuous_counts(),
                        };
                        s.input.velocity_counts_s = if s.torque.is_some() {
                            // Position alone: the velocity over the SYNCs since the last one
                            // (0 on the first, and after a reboot; a second TPDO in one cycle
                            // keeps the last).
                            let now = (s.input.position_counts, self.cycles);
                            let v = match s.last_position {
                                Some((p, c)) if now.1 > c => {
                                    velocity_counts_s(p, now.0, now.1 - c, self.cycle.as_secs_f64())
                                }
                                Some(_) => s.input.velocity_counts_s,
                                None => 0,
                            };
                            s.last_position = Some(now);
                            v
                        } else {
                            i32::from_le_bytes([d[4], d[5], d[6], d[7]])
                        };
                        s.fresh = true;
                        return;
                    }
                    // TPDO3 of an axis with registration: the touch probe's status and
                    // latch, unwrapped against the position (none before the first TPDO1).
                    (Unit::Axis(rt), 0x380) if d.len() >= 6 && !frame.is_remote() => {
                        let status = u16::from_le_bytes([d[0], d[1]]);
                        let raw = i32::from_le_bytes([d[2], d[3], d[4], d[5]]);
                        if let Some(u) = &s.unwrap {
                            rt.touch_probe(status, u.continuous_of(raw));
                        }
                        return;
                    }
                    (Unit::Axis(rt), 0x280) if d.len() >= 4 && !frame.is_remote() => {
                        rt.statusword(now, u16::from_le_bytes([d[0], d[1]]));
                        rt.emcy(u16::from_le_bytes([d[2], d[3]]));
                        return;
                    }
                    (Unit::Heater(h), 0x180) if d.len() >= 2 && !frame.is_remote() => {
                        if s.link == DriveLink::Online {
                            h.sample(i16::from_le_bytes([d[0], d[1]]));
                        }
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
            // Not under a client's SDO transfer (one reading why the boot failed, say).
            if matches!(s.link, DriveLink::Failed(_))
                && s.retry_at.is_some_and(|t| now >= t)
                && !self.access.running_on(s.node)
            {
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
                        // The boot wrote the axis' cyclic mode.
                        s.drive_mode = match &s.unit {
                            Unit::Axis(a) => Some(a.settings().mode.code()),
                            Unit::Heater(_) => None,
                        };
                        s.mode_write = None;
                        s.mode_retry_at = None;
                        s.unit.set_online(true, now);
                        // The drive was just configured to send heartbeats: expect one within the
                        // consumer time from now, not only after the first one arrives.
                        self.master
                            .monitor_from(s.node, self.heartbeat_timeout, now);
                        self.events.push_back(EngineEvent::Booted {
                            axis: s.unit.name().to_string(),
                            node: s.node.raw(),
                        });
                        let missing = s.boot.missing_supervision();
                        let sup = s.boot.supervision();
                        let supervised = sup.is_supervised(missing);
                        let refused = !supervised && !sup.allow_unsupervised;
                        s.unit.inhibit(refused.then_some(fault::UNSUPERVISED));
                        if !missing.is_empty() || !supervised {
                            self.events.push_back(EngineEvent::Supervision {
                                axis: s.unit.name().to_string(),
                                node: s.node.raw(),
                                missing: missing.iter().map(|o| o.name).collect(),
                                supervised,
                                allowed: sup.allow_unsupervised,
                            });
                        }
                    }
                    Some(BootOutcome::Failed(e)) => {
                        s.link = DriveLink::Failed(e.clone());
                        s.retry_at = Some(now + BOOT_RETRY);
                        s.unit.raise(fault::BOOT_FAILED);
                        self.events.push_back(EngineEvent::BootFailed {
                            axis: s.unit.name().to_string(),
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
        // A client's SDO transfer: its answer, or the node lost under it (a reboot, or a lost
        // heartbeat, before the boot that follows takes the node's SDO client).
        if let MasterEvent::Sdo { node, event } = ev {
            if self.access.finish(*node, access_outcome(event)) {
                self.after_access(now, *node);
                return;
            }
        }
        if let (
            MasterEvent::Heartbeat(HeartbeatEvent::BootUp(n) | HeartbeatEvent::Timeout(n)),
            true,
        ) = (ev, node.is_some_and(|n| self.access.running_on(n)))
        {
            self.master.cancel_sdo(*n);
            self.access.finish(*n, Err(AccessFailure::NodeLost));
        }
        let Some(index) = node.and_then(|n| self.slots.iter().position(|s| s.node == n)) else {
            return;
        };
        let slot = &mut self.slots[index];
        // A read of 1003h that a reboot or a lost heartbeat overtakes is
        // dropped, so the boot finds the node's SDO client idle.
        let leaves_online = matches!(
            ev,
            MasterEvent::Heartbeat(HeartbeatEvent::BootUp(_) | HeartbeatEvent::Timeout(_))
        );
        if leaves_online && slot.errors.take().is_some() {
            slot.errors_again = false;
            self.master.cancel_sdo(slot.node);
        }
        if leaves_online {
            if slot.mode_write.take().is_some() {
                self.master.cancel_sdo(slot.node);
            }
            slot.drive_mode = None;
        }
        let name = slot.unit.name().to_string();
        match ev {
            MasterEvent::Heartbeat(HeartbeatEvent::BootUp(_))
                if slot.link == DriveLink::Online || slot.link == DriveLink::Lost =>
            {
                // The drive rebooted while running: reconfigure it, and keep the axis faulted
                // until the PLC resets it.
                slot.unit.set_online(false, now);
                slot.unit.rebooted();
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
                slot.unit.raise(fault::HEARTBEAT_LOST);
                slot.unit.set_online(false, now);
                self.events.push_back(EngineEvent::HeartbeatLost {
                    axis: name,
                    node: slot.node.raw(),
                });
            }
            MasterEvent::Heartbeat(HeartbeatEvent::Resumed(_)) if slot.link == DriveLink::Lost => {
                // A reseated connector, or the gateway itself stalled: the drive never rebooted,
                // so nothing else would bring it back. Boot it again (the gateway's view of its
                // configuration is stale); the fault stays until the PLC resets it.
                slot.link = DriveLink::Booting;
                slot.boot.start(now, &mut self.master);
                self.events.push_back(EngineEvent::HeartbeatResumed {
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
                slot.unit.emcy(emcy.code.0);
                // A drive records an error in 1003h as it sends its EMCY: read it (an axis, on
                // line, the boot's SDO done); an EMCY during the read asks for another one.
                let axis = matches!(slot.unit, Unit::Axis(_));
                if emcy.code.0 != 0 && axis && slot.link == DriveLink::Online {
                    // During a client's SDO transfer, read it once that ends.
                    if slot.errors.is_some()
                        || slot.mode_write.is_some()
                        || self.access.running_on(slot.node)
                    {
                        slot.errors_again = true;
                    } else if self.master.upload(now, slot.node, 0x1003, 0).is_ok() {
                        slot.errors = Some(ErrorHistoryRead::default());
                    }
                }
                if is_master_loss_emcy(emcy.code.0) {
                    // The node lost the gateway (a stall, or a lost frame burst) and reacted
                    // (6007h, or its output's error value): it comes back on the PLC's reset only.
                    slot.unit.raise(emcy.code.0);
                }
                self.events.push_back(EngineEvent::Emcy {
                    axis: name,
                    node: slot.node.raw(),
                    code: emcy.code.0,
                    name: emcy.code.name(),
                });
            }
            MasterEvent::Sdo { event, .. }
                if slot.mode_write.is_some() && slot.link == DriveLink::Online =>
            {
                let node = slot.node;
                Self::mode_written(slot, now, event);
                self.after_access(now, node);
            }
            MasterEvent::Sdo { event, .. }
                if slot.errors.is_some() && slot.link == DriveLink::Online =>
            {
                Self::error_history_step(
                    now,
                    &mut self.master,
                    &mut self.events,
                    index,
                    slot,
                    event,
                );
            }
            _ => slot.boot.handle_event(now, &mut self.master, ev),
        }
    }

    /// The next step of a slot's 1003h read, on the answer `event`.
    fn error_history_step(
        now: Instant,
        master: &mut Master,
        events: &mut VecDeque<EngineEvent>,
        index: usize,
        slot: &mut Slot,
        event: &SdoClientEvent,
    ) {
        let Some(read) = slot.errors.as_mut() else {
            return;
        };
        let next_sub = match event {
            SdoClientEvent::Uploaded {
                index: 0x1003,
                sub: 0,
                data,
            } => {
                read.reported = data.first().copied().unwrap_or(0);
                (read.reported > 0).then_some(1)
            }
            SdoClientEvent::Uploaded {
                index: 0x1003,
                sub,
                data,
            } => {
                let mut w = [0u8; 4];
                for (d, b) in w.iter_mut().zip(data) {
                    *d = *b;
                }
                read.entries.push(u32::from_le_bytes(w));
                let last = read.reported.min(DRIVE_ERRORS_READ);
                (*sub < last).then_some(sub + 1)
            }
            SdoClientEvent::Aborted { .. } => None,
            _ => return,
        };
        let aborted = match event {
            SdoClientEvent::Aborted { code, .. } => Some(code.code()),
            _ => None,
        };
        if let Some(sub) = next_sub {
            if master.upload(now, slot.node, 0x1003, sub).is_ok() {
                return;
            }
        }
        let read = slot.errors.take().unwrap_or_default();
        events.push_back(EngineEvent::DriveErrorHistory {
            axis: slot.unit.name().to_string(),
            index,
            node: slot.node.raw(),
            reported: read.reported,
            entries: read.entries,
            aborted,
        });
        if std::mem::take(&mut slot.errors_again)
            && master.upload(now, slot.node, 0x1003, 0).is_ok()
        {
            slot.errors = Some(ErrorHistoryRead::default());
        }
    }

    /// After a client's SDO transfer on `node`: the error history read an EMCY asked for
    /// meanwhile.
    fn after_access(&mut self, now: Instant, node: NodeId) {
        let Some(slot) = self.slots.iter_mut().find(|s| s.node == node) else {
            return;
        };
        if slot.errors.is_none()
            && std::mem::take(&mut slot.errors_again)
            && slot.link == DriveLink::Online
            && self.master.upload(now, node, 0x1003, 0).is_ok()
        {
            slot.errors = Some(ErrorHistoryRead::default());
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

    /// Every axis' status, in configuration order, with its compute time.
    pub fn statuses(&self) -> Vec<AxisStatus> {
        let mut v = Vec::new();
        self.statuses_into(&mut v);
        v
    }

    /// [`statuses`](Self::statuses) into `out` (cleared first): the runner's publication,
    /// which reuses its buffer and so allocates nothing in the cycle.
    pub fn statuses_into(&self, out: &mut Vec<AxisStatus>) {
        out.clear();
        out.extend(self.slots[..self.n_axes].iter().filter_map(|s| {
            s.axis().map(|a| AxisStatus {
                compute_time_us: s.compute_us,
                ..a.status()
            })
        }));
    }

    /// Every group's status, in configuration order.
    pub fn group_statuses(&self) -> Vec<GroupStatus> {
        let mut v = Vec::new();
        self.group_statuses_into(&mut v);
        v
    }

    /// [`group_statuses`](Self::group_statuses) into `out` (cleared first).
    pub fn group_statuses_into(&self, out: &mut Vec<GroupStatus>) {
        out.clear();
        out.extend(
            self.groups
                .iter()
                .zip(&self.group_compute_us)
                .map(|(g, us)| {
                    let [a, b] = g.joints().map(|j| {
                        self.slots[j]
                            .axis()
                            .map(|rt| rt.status())
                            .unwrap_or_default()
                    });
                    GroupStatus {
                        compute_time_us: *us,
                        ..g.status([&a, &b])
                    }
                }),
        );
    }

    /// Every heater's status, in configuration order.
    pub fn heater_statuses(&self) -> Vec<HeaterStatus> {
        let mut v = Vec::new();
        self.heater_statuses_into(&mut v);
        v
    }

    /// [`heater_statuses`](Self::heater_statuses) into `out` (cleared first).
    pub fn heater_statuses_into(&self, out: &mut Vec<HeaterStatus>) {
        out.clear();
        out.extend(
            self.slots[self.n_axes..]
                .iter()
                .filter_map(|s| match &s.unit {
                    Unit::Heater(h) => Some(h.status()),
                    Unit::Axis(_) => None,
                }),
        );
    }

    /// Every virtual master's status, in configuration order.
    pub fn master_statuses(&self) -> Vec<crate::image::MasterStatus> {
        let mut v = Vec::new();
        self.master_statuses_into(&mut v);
        v
    }

    /// [`master_statuses`](Self::master_statuses) into `out` (cleared first).
    pub fn master_statuses_into(&self, out: &mut Vec<crate::image::MasterStatus>) {
        out.clear();
        out.extend(self.masters.iter().map(|m| m.status()));
    }

    /// Virtual master `m` of this bus.
    pub fn line_master(&self, m: usize) -> Option<&crate::line_master::MasterRuntime> {
        self.masters.get(m)
    }

    /// Every node's link (axes, then heaters).
    pub fn links(&self) -> Vec<(String, DriveLink)> {
        self.slots
            .iter()
            .map(|s| (s.unit.name().to_string(), s.link.clone()))
            .collect()
    }

    /// The runtimes (for traces and tests).
    pub fn runtime(&self, axis: usize) -> Option<&AxisRuntime> {
        self.slots[..self.n_axes].get(axis).and_then(Slot::axis)
    }

    /// The groups (for tests).
    pub fn group(&self, group: usize) -> Option<&GroupRuntime> {
        self.groups.get(group)
    }

    /// The bus' interface failed (see [`crate::bus_link`]): every node goes offline with
    /// [`fault::BUS_FAULT`] (kept until the PLC resets it), pending SDO transfers and frames are
    /// forgotten. The drives themselves react to the silence (RPDO deadline, heartbeat
    /// consumer: see [`crate::supervision`]).
    pub fn bus_down(&mut self, now: Instant) {
        for s in &mut self.slots {
            s.unit.raise(fault::BUS_FAULT);
            s.unit.set_online(false, now);
            s.link = DriveLink::BusDown;
            s.retry_at = None;
            s.fresh = false;
            s.errors = None;
            s.errors_again = false;
        }
        self.master = Master::new(self.sdo_timeout);
        self.tx.clear();
        self.access.bus_down = true;
        for job in self
            .access
            .running
            .drain(..)
            .chain(self.access.waiting.drain(..))
        {
            job.answer(Err(AccessFailure::BusDown));
        }
    }

    /// The bus' interface is open again: every node is booted again (the normal boot
    /// sequence); the faults stay until the PLC resets them.
    pub fn bus_up(&mut self, now: Instant) {
        self.access.bus_down = false;
        for s in &mut self.slots {
            s.link = DriveLink::Booting;
            s.boot.start(now, &mut self.master);
        }
        self.drain_master(now);
    }

    /// Whether a node is still being booted.
    pub fn booting(&self) -> bool {
        self.slots.iter().any(|s| s.link == DriveLink::Booting)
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

/// The SYNC frames of a bus with counter overflow `sync_counter` (1019h), in the order they
/// are sent: one without data, or one per counter value 1..=overflow. For a producer that
/// repeats them by itself (the kernel's, see [`crate::transport::bcm`]).
pub fn sync_frames(sync_counter: Option<u8>) -> Vec<CanFrame> {
    let frame = |data: &[u8]| CanFrame::new(0x080, data).expect("valid SYNC frame");
    match sync_counter {
        Some(max) => (1..=max).map(|c| frame(&[c])).collect(),
        None => vec![frame(&[])],
    }
}
