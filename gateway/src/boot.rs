//! Bringing one drive from power-on to Operational, in the spirit of CiA 302-2 ("boot slave"):
//!
//! 1. **Reset communication** (NMT 82h to the node) and wait for its boot-up message, so the
//!    drive starts from its defaults whatever state a previous run left it in; retried
//!    `retries` times after `boot_timeout` each;
//! 2. **identity**: 1018h sub 1 to 3 are read and compared with the configuration when given;
//! 3. **configuration** by SDO in pre-operational: mode of operation (6060h = 10, CST; 8 CSP or
//!    9 CSV for `mode = "csp"`, `"csv"`), the PDO
//!    plan of [`crate::plan`] (each PDO disabled, its mapping cleared, written, counted, its
//!    transmission type set, then enabled: CiA 301 §7.5.2.35 order), the unused PDOs disabled,
//!    the heartbeat producer time (1017h), the communication cycle period (1006h); the rated
//!    torque (6076h) is read back and compared with the configured one, because every torque
//!    setpoint is scaled by it;
//! 4. **supervision of the gateway** (see [`crate::supervision`]): the quick stop deceleration
//!    (6085h), the reaction to losing the gateway (6007h), the error behaviour (1029h sub 1),
//!    the torque RPDO's deadline (1400h sub 5) and the consumer heartbeat of the gateway (1016h
//!    sub 1); for a heater node its output's error mode and value (6443h/6444h sub 1). A node
//!    that answers "object does not exist" (or "read only") to one of these is not failed: the
//!    object is noted in [`Boot::missing_supervision`], for the engine to decide;
//! 5. **parameters** (see [`crate::parameters`]): the DCF's `ParameterValue` entries, then the
//!    `parameters` list, written in that order once the boot's own configuration is done (so
//!    a parameter that depends on the mode or the units finds them set); then every one read
//!    back and compared byte for byte, after all the writes, so that a write which changes an
//!    earlier parameter (a motor type that resets its current limits) is caught; then, with
//!    `store_parameters`, 1010h sub 1 = "save" (CiA 301 §7.5.2.13) so the drive keeps them
//!    without the gateway;
//! 6. **start** (NMT 01h).
//!
//! A failed step is retried on an SDO timeout; an SDO abort fails the drive at once with the
//! abort code in words. Steps marked optional tolerate "object does not exist" aborts (a drive
//! without 1006h, or with fewer PDOs). The sequencer is sans-IO: it queues requests on the
//! [`Master`] and is fed the master's events and the time.
use std::time::Duration;

use drives::master::{Master, MasterEvent};
use drives::nmt::{HeartbeatEvent, NmtCommand};
use drives::od::DataType;
use drives::sdo::{ReceivedAbort, SdoAbortCode, SdoClientEvent};
use drives::{Instant, NodeId};

use crate::parameters::{format_value, Parameter};
use crate::plan::{
    controlword_cob_id, torque_slot, TorqueSlot, DUMMY_INTEGER16, STATUS_EVENT_TIMER_MS,
    STATUS_INHIBIT_MS,
};
use crate::settings::validated::Identity;
use crate::settings::{AxisSettings, BusSettings};
use crate::supervision::{
    NodeSupervision, SupervisionObject, ABORT_CONNECTION, CONSUMER_HEARTBEAT, ERROR_BEHAVIOUR,
    OUTPUT_ERROR_MODE, OUTPUT_ERROR_VALUE, RPDO_DEADLINE,
};

/// One step of a boot.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// NMT reset communication, then wait for the boot-up message.
    ResetCommunication,
    /// Read an entry and compare it with `expected` (with a relative tolerance for
    /// `tolerance > 0`).
    Check {
        index: u16,
        sub: u8,
        expected: u32,
        tolerance: f64,
        what: &'static str,
    },
    /// Write an entry of type `data_type` (what `linegate check` compares with a drive's EDS).
    /// `optional`: "object does not exist" skips it; `supervision`: a supervision object, whose
    /// absence is noted rather than failing the boot; `what`: what the write is, for logs and
    /// errors, when more than its object (a parameter and where it comes from).
    Write {
        index: u16,
        sub: u8,
        data_type: DataType,
        data: Vec<u8>,
        optional: bool,
        supervision: Option<SupervisionObject>,
        what: Option<String>,
    },
    /// Read an entry written earlier and compare it with the bytes written (a parameter).
    Readback {
        index: u16,
        sub: u8,
        data_type: DataType,
        expected: Vec<u8>,
        what: String,
    },
    /// NMT start remote node.
    Start,
}

impl Step {
    fn write_u8(index: u16, sub: u8, v: u8) -> Self {
        Step::Write {
            index,
            sub,
            data_type: DataType::Unsigned8,
            data: vec![v],
            optional: false,
            supervision: None,
            what: None,
        }
    }
    fn write_u16(index: u16, sub: u8, v: u16) -> Self {
        Step::Write {
            index,
            sub,
            data_type: DataType::Unsigned16,
            data: v.to_le_bytes().to_vec(),
            optional: false,
            supervision: None,
            what: None,
        }
    }
    fn write_u32(index: u16, sub: u8, v: u32) -> Self {
        Step::Write {
            index,
            sub,
            data_type: DataType::Unsigned32,
            data: v.to_le_bytes().to_vec(),
            optional: false,
            supervision: None,
            what: None,
        }
    }
    fn optional(mut self) -> Self {
        if let Step::Write { optional, .. } = &mut self {
            *optional = true;
        }
        self
    }
    /// A write of supervision object `o`, of type `data_type`, with `data`.
    fn supervise(o: SupervisionObject, data_type: DataType, data: Vec<u8>) -> Self {
        Step::Write {
            index: o.index,
            sub: o.sub,
            data_type,
            data,
            optional: false,
            supervision: Some(o),
            what: None,
        }
    }

    /// A short description for logs and errors, for example `write 6060h.00`.
    pub fn describe(&self) -> String {
        match self {
            Step::ResetCommunication => {
                "reset communication and wait for the boot-up message".into()
            }
            Step::Check {
                index, sub, what, ..
            } => format!("check {what} ({index:04X}h.{sub:02X})"),
            Step::Write { what: Some(w), .. } => format!("write {w}"),
            Step::Write { index, sub, .. } => format!("write {index:04X}h.{sub:02X}"),
            Step::Readback { what, .. } => format!("read back {what}"),
            Step::Start => "NMT start".into(),
        }
    }
}

/// What the boot of one drive needs from the configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct BootConfig {
    pub node: NodeId,
    pub identity: Option<Identity>,
    pub heartbeat_ms: u16,
    pub cycle: Duration,
    /// Configured motor rated torque [N m]; 6076h holds mN m.
    pub rated_torque_nm: f64,
    pub boot_timeout: Duration,
    pub retries: u32,
    /// A heater I/O node instead of a drive: its temperature TPDO every this many SYNCs.
    pub heater_tpdo_every: Option<u8>,
    /// How the node is told to watch the gateway.
    pub supervision: NodeSupervision,
    /// The drive's own parameters, written after the boot's configuration (none for a heater).
    pub parameters: Vec<Parameter>,
    /// Store them in the drive (1010h sub 1 = "save") once read back.
    pub store_parameters: bool,
    /// The axis' slot in a shared torque RPDO (the `shared` PDO layout), or `None` for the
    /// drive's own RPDO1 with controlword and torque.
    pub torque: Option<TorqueSlot>,
    /// The mode of operation written to 6060h, and so the set-point RPDO1 carries.
    pub mode: crate::settings::DriveMode,
    /// Touch probe 1 for print-mark registration: 60B8h set to every positive edge of the
    /// probe input, and TPDO3 (60B9h status, 60BAh the latched position) on each change.
    pub touch_probe: bool,
}

impl BootConfig {
    /// What the boot of axis `a` on `bus` needs: used by the engine and by `linegate check`.
    pub fn for_axis(bus: &BusSettings, a: &AxisSettings) -> Self {
        BootConfig {
            node: NodeId::new(a.node_id).expect("validated node id"),
            identity: a.identity,
            heartbeat_ms: bus.heartbeat_period.as_millis() as u16,
            cycle: bus.cycle,
            rated_torque_nm: a.rated_torque_nm,
            boot_timeout: bus.boot_timeout,
            retries: bus.retries,
            heater_tpdo_every: None,
            supervision: NodeSupervision::for_axis(&bus.master, a),
            parameters: a.parameters.clone(),
            store_parameters: a.store_parameters,
            mode: a.mode,
            touch_probe: a.registration.is_some(),
            torque: bus
                .axes
                .iter()
                .position(|x| x.node_id == a.node_id)
                .and_then(|i| torque_slot(bus, i)),
        }
    }
}

/// COB-ID "PDO does not exist / not valid" bit (CiA 301 §7.5.2.35, bit 31).
const COB_INVALID: u32 = 0x8000_0000;

/// The steps that boot a drive for linegate's cycle.
pub fn plan(cfg: &BootConfig) -> Vec<Step> {
    let n = u32::from(cfg.node.raw());
    let mut steps = vec![Step::ResetCommunication];
    if let Some(id) = cfg.identity {
        steps.push(Step::Check {
            index: 0x1018,
            sub: 1,
            expected: id.vendor_id,
            tolerance: 0.0,
            what: "vendor id",
        });
        if let Some(p) = id.product_code {
            steps.push(Step::Check {
                index: 0x1018,
                sub: 2,
                expected: p,
                tolerance: 0.0,
                what: "product code",
            });
        }
        if let Some(r) = id.revision {
            steps.push(Step::Check {
                index: 0x1018,
                sub: 3,
                expected: r,
                tolerance: 0.0,
                what: "revision number",
            });
        }
    }
    if let Some(every) = cfg.heater_tpdo_every {
        return heater_plan(cfg, steps, every);
    }
    steps.push(Step::Check {
        index: 0x6076,
        sub: 0,
        expected: (cfg.rated_torque_nm * 1000.0).round() as u32,
        tolerance: 0.01,
        what: "motor rated torque [mN m]",
    });
    // 6060h is INTEGER8 (CiA 402-2 §6.8.1): 10 cyclic synchronous torque, 8 position,
    // 9 velocity.
    steps.push(Step::Write {
        index: 0x6060,
        sub: 0,
        data_type: DataType::Integer8,
        data: vec![cfg.mode.code() as u8],
        optional: false,
        supervision: None,
        what: None,
    });
    // A PDO: disable, clear the mapping, map, count, transmission type (and timers), enable.
    let mut pdo = |comm: u16,
                   map: u16,
                   cob: u32,
                   entries: &[u32],
                   tx_type: u8,
                   inhibit_100us: Option<u16>,
                   event_ms: Option<u16>| {
        steps.push(Step::write_u32(comm, 1, COB_INVALID | cob));
        steps.push(Step::write_u8(map, 0, 0));
        for (i, e) in entries.iter().enumerate() {
            steps.push(Step::write_u32(map, i as u8 + 1, *e));
        }
        steps.push(Step::write_u8(map, 0, entries.len() as u8));
        steps.push(Step::write_u8(comm, 2, tx_type));
        if let Some(v) = inhibit_100us {
            steps.push(Step::write_u16(comm, 3, v));
        }
        if let Some(v) = event_ms {
            steps.push(Step::write_u16(comm, 5, v));
        }
        steps.push(Step::write_u32(comm, 1, cob));
    };
    match cfg.torque {
        None => {
            // RPDO1: controlword 6040h (16 bit) + the set-point, applied at the next SYNC:
            // target torque 6071h (16 bit), target position 607Ah or target velocity 60FFh
            // (32 bit).
            pdo(
                0x1400,
                0x1600,
                0x200 + n,
                &[0x6040_0010, cfg.mode.setpoint_mapping()],
                1,
                None,
                None,
            );
            // TPDO1: position actual 6064h (32) + velocity actual 606Ch (32), after every SYNC.
            pdo(
                0x1800,
                0x1A00,
                0x180 + n,
                &[0x6064_0020, 0x606C_0020],
                1,
                None,
                None,
            );
        }
        Some(t) => {
            // RPDO1: the shared torques, this drive's 6071h in its slot, dummies elsewhere;
            // applied at the next SYNC.
            let entries: Vec<u32> = (0..t.slots)
                .map(|k| {
                    if k == t.slot {
                        0x6071_0010
                    } else {
                        DUMMY_INTEGER16
                    }
                })
                .collect();
            pdo(0x1400, 0x1600, u32::from(t.cob_id), &entries, 1, None, None);
            // RPDO2: the controlword, asynchronous (applied on receipt; sent on change).
            let cw = u32::from(controlword_cob_id(cfg.node.raw()));
            pdo(0x1401, 0x1601, cw, &[0x6040_0010], 255, None, None);
            // TPDO1: position actual 6064h (32) alone, after every SYNC.
            pdo(0x1800, 0x1A00, 0x180 + n, &[0x6064_0020], 1, None, None);
        }
    }
    // TPDO2: statusword 6041h (16) + error code 603Fh (16), on change.
    pdo(
        0x1801,
        0x1A01,
        0x280 + n,
        &[0x6041_0010, 0x603F_0010],
        255,
        Some((STATUS_INHIBIT_MS * 10) as u16),
        Some(STATUS_EVENT_TIMER_MS as u16),
    );
    if cfg.touch_probe {
        // TPDO3: touch probe status 60B9h (16) + the positive edge's position 60BAh (32), on
        // change: one frame a mark. Then the probe itself: every mark's leading edge.
        pdo(
            0x1802,
            0x1A02,
            0x380 + n,
            &[0x60B9_0010, 0x60BA_0020],
            255,
            None,
            None,
        );
        steps.push(Step::write_u16(
            0x60B8,
            0,
            drives::cia402::touch_probe::REGISTRATION_FUNCTION,
        ));
    }
    // The other default PDOs off, where the drive has them.
    for (comm, cob) in [
        (0x1401, 0x300),
        (0x1402, 0x400),
        (0x1403, 0x500),
        (0x1802, 0x380),
        (0x1803, 0x480),
    ] {
        if (comm == 0x1401 && cfg.torque.is_some()) || (comm == 0x1802 && cfg.touch_probe) {
            continue;
        }
        steps.push(Step::write_u32(comm, 1, COB_INVALID | (cob + n)).optional());
    }
    supervision_steps(&cfg.supervision, &mut steps);
    steps.push(Step::write_u16(0x1017, 0, cfg.heartbeat_ms));
    steps.push(Step::write_u32(0x1006, 0, cfg.cycle.as_micros() as u32).optional());
    parameter_steps(cfg, &mut steps);
    steps.push(Step::Start);
    steps
}

/// "save" (CiA 301 §7.5.2.13): the signature written into 1010h to store parameters.
pub const STORE_SIGNATURE: u32 = u32::from_le_bytes(drives::device::SAVE_SIGNATURE);

/// The drive's parameters: every write, then every readback, then the store (module doc).
fn parameter_steps(cfg: &BootConfig, steps: &mut Vec<Step>) {
    for p in &cfg.parameters {
        steps.push(Step::Write {
            index: p.index,
            sub: p.sub,
            data_type: p.data_type,
            data: p.data.clone(),
            optional: false,
            supervision: None,
            what: Some(p.describe()),
        });
    }
    for p in cfg.parameters.iter().filter(|p| p.readback) {
        steps.push(Step::Readback {
            index: p.index,
            sub: p.sub,
            data_type: p.data_type,
            expected: p.data.clone(),
            what: p.describe(),
        });
    }
    if cfg.store_parameters {
        steps.push(Step::Write {
            index: 0x1010,
            sub: 1,
            data_type: DataType::Unsigned32,
            data: STORE_SIGNATURE.to_le_bytes().to_vec(),
            optional: false,
            supervision: None,
            what: Some("1010h.01 (store parameters: \"save\")".into()),
        });
    }
}

/// The writes that make a node watch the gateway (see [`crate::supervision`]); the consumer
/// heartbeat last, once the node's reaction is set.
fn supervision_steps(s: &NodeSupervision, steps: &mut Vec<Step>) {
    match s.reaction {
        Some(r) => {
            if let Some(d) = s.quick_stop_decel_counts_s2 {
                steps.push(Step::write_u32(0x6085, 0, d).optional());
            }
            steps.push(Step::supervise(
                ABORT_CONNECTION,
                DataType::Integer16,
                r.code().to_le_bytes().to_vec(),
            ));
        }
        None => {
            steps.push(Step::supervise(
                OUTPUT_ERROR_MODE,
                DataType::Unsigned8,
                vec![1],
            ));
            steps.push(Step::supervise(
                OUTPUT_ERROR_VALUE,
                DataType::Integer32,
                0i32.to_le_bytes().to_vec(),
            ));
        }
    }
    // 1: no change of NMT state; the CiA 402 reaction (or the output's error value) acts.
    steps.push(Step::supervise(
        ERROR_BEHAVIOUR,
        DataType::Unsigned8,
        vec![1],
    ));
    if let Some(ms) = s.rpdo_deadline_ms {
        steps.push(Step::supervise(
            RPDO_DEADLINE,
            DataType::Unsigned16,
            ms.to_le_bytes().to_vec(),
        ));
    }
    if let Some(ms) = s.consumer_timeout_ms {
        let entry = (u32::from(s.master_node_id) << 16) | u32::from(ms);
        steps.push(Step::supervise(
            CONSUMER_HEARTBEAT,
            DataType::Unsigned32,
            entry.to_le_bytes().to_vec(),
        ));
    }
}

/// The rest of a heater node's boot (after the reset and the identity checks): RPDO1 power
/// 6411h sub 1 (16 bit, synchronous: applied at the next SYNC), TPDO1 temperature 6401h sub 1
/// (16 bit, every `every` SYNCs), the other default PDOs off, heartbeat, cycle period, start.
fn heater_plan(cfg: &BootConfig, mut steps: Vec<Step>, every: u8) -> Vec<Step> {
    let n = u32::from(cfg.node.raw());
    for (comm, map, cob, entry, tx_type) in [
        (0x1400, 0x1600, 0x200 + n, 0x6411_0110, 1),
        (0x1800, 0x1A00, 0x180 + n, 0x6401_0110, every),
    ] {
        steps.push(Step::write_u32(comm, 1, COB_INVALID | cob));
        steps.push(Step::write_u8(map, 0, 0));
        steps.push(Step::write_u32(map, 1, entry));
        steps.push(Step::write_u8(map, 0, 1));
        steps.push(Step::write_u8(comm, 2, tx_type));
        steps.push(Step::write_u32(comm, 1, cob));
    }
    for (comm, cob) in [
        (0x1401, 0x300),
        (0x1402, 0x400),
        (0x1403, 0x500),
        (0x1801, 0x280),
        (0x1802, 0x380),
        (0x1803, 0x480),
    ] {
        steps.push(Step::write_u32(comm, 1, COB_INVALID | (cob + n)).optional());
    }
    supervision_steps(&cfg.supervision, &mut steps);
    steps.push(Step::write_u16(0x1017, 0, cfg.heartbeat_ms));
    steps.push(Step::write_u32(0x1006, 0, cfg.cycle.as_micros() as u32).optional());
    steps.push(Step::Start);
    steps
}

/// Why a drive could not be booted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BootError {
    #[error("node {node}: no boot-up message after {tries} reset communication request(s) ({timeout_ms} ms each): is it powered, wired, at this bit rate and node id?")]
    NoBootUp {
        node: u8,
        tries: u32,
        timeout_ms: u64,
    },
    #[error("node {node}: {step}: SDO abort {code:#010x} ({text})")]
    Abort {
        node: u8,
        step: String,
        code: u32,
        text: String,
    },
    #[error("node {node}: {step}: no SDO answer after {tries} tries")]
    Timeout { node: u8, step: String, tries: u32 },
    #[error("node {node}: {what} is {found} ({found:#x}), the configuration expects {expected} ({expected:#x})")]
    Mismatch {
        node: u8,
        what: &'static str,
        expected: u32,
        found: u32,
    },
    #[error("node {node}: {step}: the answer has {len} bytes, expected up to 4")]
    BadAnswer { node: u8, step: String, len: usize },
    #[error("node {node}: read back {what}: the drive holds {found}, the boot wrote {written}")]
    Readback {
        node: u8,
        what: String,
        written: String,
        found: String,
    },
}

/// The outcome of a boot.
#[derive(Debug, Clone, PartialEq)]
pub enum BootOutcome {
    /// The drive is configured and started.
    Operational,
    Failed(BootError),
}

/// Boots one drive: feed it the master's events for this node and the time.
#[derive(Debug)]
pub struct Boot {
    cfg: BootConfig,
    steps: Vec<Step>,
    current: usize,
    tries: u32,
    deadline: Option<Instant>,
    waiting_sdo: bool,
    done: Option<BootOutcome>,
    missing: Vec<SupervisionObject>,
}

impl Boot {
    pub fn new(cfg: BootConfig) -> Self {
        let steps = plan(&cfg);
        Self {
            cfg,
            steps,
            current: 0,
            tries: 0,
            deadline: None,
            waiting_sdo: false,
            done: None,
            missing: Vec::new(),
        }
    }

    /// The node being booted.
    pub fn node(&self) -> NodeId {
        self.cfg.node
    }

    /// The outcome, once there is one.
    pub fn outcome(&self) -> Option<&BootOutcome> {
        self.done.as_ref()
    }

    /// The supervision objects the node did not accept in the last boot (see the module doc).
    pub fn missing_supervision(&self) -> &[SupervisionObject] {
        &self.missing
    }

    /// The supervision the boot sets up.
    pub fn supervision(&self) -> &NodeSupervision {
        &self.cfg.supervision
    }

    /// The step under way (for logs).
    pub fn current_step(&self) -> Option<&Step> {
        self.steps.get(self.current)
    }

    /// When [`Boot::handle_timeout`] must be called.
    pub fn poll_timeout(&self) -> Option<Instant> {
        if self.done.is_some() {
            None
        } else {
            self.deadline
        }
    }

    /// Starts (or restarts, after a reboot seen while running) the sequence.
    pub fn start(&mut self, now: Instant, master: &mut Master) {
        self.current = 0;
        self.tries = 0;
        self.done = None;
        self.missing.clear();
        self.issue(now, master);
    }

    fn fail(&mut self, e: BootError) {
        self.deadline = None;
        self.done = Some(BootOutcome::Failed(e));
    }

    fn issue(&mut self, now: Instant, master: &mut Master) {
        let node = self.cfg.node;
        self.tries += 1;
        self.waiting_sdo = false;
        match self.steps.get(self.current).cloned() {
            None => {
                self.deadline = None;
                self.done = Some(BootOutcome::Operational);
            }
            Some(Step::ResetCommunication) => {
                master.nmt(NmtCommand::ResetCommunication, Some(node));
                self.deadline = Some(now + self.cfg.boot_timeout);
            }
            Some(Step::Start) => {
                master.nmt(NmtCommand::Start, Some(node));
                self.advance(now, master);
            }
            Some(Step::Check { index, sub, .. } | Step::Readback { index, sub, .. }) => {
                self.waiting_sdo = master.upload(now, node, index, sub).is_ok();
                // The SDO client has its own timeout and reports it as an abort 05040000h.
                self.deadline = None;
            }
            Some(Step::Write {
                index, sub, data, ..
            }) => {
                self.waiting_sdo = master.download(now, node, index, sub, data).is_ok();
                self.deadline = None;
            }
        }
    }

    fn advance(&mut self, now: Instant, master: &mut Master) {
        self.current += 1;
        self.tries = 0;
        self.issue(now, master);
    }

    fn retry_or_fail(&mut self, now: Instant, master: &mut Master, e: BootError) {
        if self.tries <= self.cfg.retries {
            self.issue(now, master);
        } else {
            self.fail(e);
        }
    }

    /// Handles the deadline (a missing boot-up message).
    pub fn handle_timeout(&mut self, now: Instant, master: &mut Master) {
        if self.done.is_some() || self.deadline.is_none_or(|d| now < d) {
            return;
        }
        if matches!(self.steps.get(self.current), Some(Step::ResetCommunication)) {
            let e = BootError::NoBootUp {
                node: self.cfg.node.raw(),
                tries: self.tries,
                timeout_ms: self.cfg.boot_timeout.as_millis() as u64,
            };
            self.retry_or_fail(now, master, e);
        }
    }

    /// Handles a master event; events of other nodes are ignored.
    pub fn handle_event(&mut self, now: Instant, master: &mut Master, event: &MasterEvent) {
        if self.done.is_some() {
            return;
        }
        let node = self.cfg.node;
        let step = match self.steps.get(self.current) {
            Some(s) => s.clone(),
            None => return,
        };
        match event {
            MasterEvent::Heartbeat(HeartbeatEvent::BootUp(n))
                if *n == node && step == Step::ResetCommunication =>
            {
                self.advance(now, master);
            }
            MasterEvent::Sdo { node: n, event } if *n == node && self.waiting_sdo => {
                match (event, &step) {
                    (SdoClientEvent::Downloaded { .. }, Step::Write { .. }) => {
                        self.advance(now, master)
                    }
                    (
                        SdoClientEvent::Uploaded { data, .. },
                        Step::Check {
                            expected,
                            tolerance,
                            what,
                            ..
                        },
                    ) => {
                        if data.len() > 4 || data.is_empty() {
                            return self.fail(BootError::BadAnswer {
                                node: node.raw(),
                                step: step.describe(),
                                len: data.len(),
                            });
                        }
                        let mut b = [0u8; 4];
                        b[..data.len()].copy_from_slice(data);
                        let found = u32::from_le_bytes(b);
                        let ok = if *tolerance > 0.0 {
                            (f64::from(found) - f64::from(*expected)).abs()
                                <= tolerance * f64::from(*expected)
                        } else {
                            found == *expected
                        };
                        if ok {
                            self.advance(now, master);
                        } else {
                            self.fail(BootError::Mismatch {
                                node: node.raw(),
                                what,
                                expected: *expected,
                                found,
                            });
                        }
                    }
                    (
                        SdoClientEvent::Uploaded { data, .. },
                        Step::Readback {
                            data_type,
                            expected,
                            what,
                            ..
                        },
                    ) => {
                        if data == expected {
                            self.advance(now, master);
                        } else {
                            self.fail(BootError::Readback {
                                node: node.raw(),
                                what: what.clone(),
                                written: format_value(*data_type, expected),
                                found: format_value(*data_type, data),
                            });
                        }
                    }
                    (SdoClientEvent::Aborted { code, .. }, _) => {
                        let raw = code.code();
                        let optional = matches!(step, Step::Write { optional: true, .. });
                        let missing = matches!(
                            code,
                            ReceivedAbort::Known(
                                SdoAbortCode::ObjectDoesNotExist
                                    | SdoAbortCode::SubIndexDoesNotExist
                            )
                        );
                        if optional && missing {
                            return self.advance(now, master);
                        }
                        if let Step::Write {
                            supervision: Some(o),
                            ..
                        } = step
                        {
                            let read_only =
                                matches!(code, ReceivedAbort::Known(SdoAbortCode::ReadOnly));
                            if missing || read_only {
                                self.missing.push(o);
                                return self.advance(now, master);
                            }
                        }
                        if matches!(code, ReceivedAbort::Known(SdoAbortCode::ProtocolTimedOut)) {
                            let e = BootError::Timeout {
                                node: node.raw(),
                                step: step.describe(),
                                tries: self.tries,
                            };
                            return self.retry_or_fail(now, master, e);
                        }
                        let text = match code {
                            ReceivedAbort::Known(c) => c.description().to_string(),
                            ReceivedAbort::Unknown(_) => {
                                "a code outside CiA 301 table 22".to_string()
                            }
                        };
                        self.fail(BootError::Abort {
                            node: node.raw(),
                            step: step.describe(),
                            code: raw,
                            text,
                        });
                    }
                    _ => {}
                }
            }
            _ => {}
        }
    }
}
