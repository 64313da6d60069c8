//! A set of simulated nodes and their mechanisms on one CAN bus, as one [`CanNode`].
//!
//! Calling contract: [`Simulator::boot`] once, then that of [`CanNode`]. What moves the
//! plants is the [`ClockMode`] (see the crate doc, "Timing"). [`ClockMode::Lockstep`]: on a
//! SYNC frame each mechanism whose node recognises the frame as its SYNC is stepped first by
//! one SYNC period (plant advanced with the latched commands, measurement published to the
//! dictionaries), then every node handles the frame (latches its RPDOs, sends its synchronous
//! TPDOs). [`ClockMode::RealTime`]: on every input (frame or timeout) every mechanism is first
//! advanced from where it was to `now`, then the input is handled, so at a SYNC the order is
//! the same; [`poll_timeout`](CanNode::poll_timeout) asks for a plant tick at least every
//! SYNC period, so the plants run on without SYNC. Frames a node sends are also delivered to
//! the simulator's other nodes, as on a real bus.

use crate::config::{
    ConfigError, NodeConfig, NodeKindConfig, PhotoEyeConfig, SimConfig, SwitchConfig,
};
use crate::cutter::{Cut, Cutter};
use crate::mechanism::Mechanism;
use crate::node::{NodeKind, SimNode};
use crate::objects::{self, index, DriveUnits, Identity};
use control::arm::plant::{ArmParams, ArmPlant, ArmState};
use control::axis::{AxisParams, AxisPlant};
use control::process::heater::HeaterPlant;
use drives::od::{DefaultValue, ObjectDictionary, Value};
use drives::time::earliest;
use drives::{CanFrame, CanId, CanNode, Instant, NodeId};
use nalgebra::Vector2;
use serde::Deserialize;
use std::collections::VecDeque;
use std::time::Duration;

/// What moves the plants (see the crate doc, "Timing").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    /// Each SYNC advances each mechanism by exactly one SYNC period (1006h); nothing moves
    /// without SYNC. Reproducible whatever the host's scheduling; the in-process default.
    #[default]
    Lockstep,
    /// Plant time follows `now` (times `time_scale` for a heater): the machine runs on when
    /// the master stops sending SYNC, as a real one does, and a late SYNC lets the latched
    /// torque act for longer, as on a real bus.
    RealTime,
    /// While SYNC comes, each SYNC advances each mechanism by one SYNC period, as
    /// [`ClockMode::Lockstep`] (the drive's control clock locked to the master's SYNC); once no
    /// SYNC has come for [`FREE_RUN_AFTER`] the plants run on in real time from the last SYNC,
    /// as [`ClockMode::RealTime`] (catching up the gap: no time is lost), until SYNC returns.
    /// The `vcan-sim` binary's default: a dead or hung master leaves a machine that runs on,
    /// while a master descheduled for some milliseconds at a time (User-Mode Linux on a shared
    /// CPU) is not turned into plant error, so the figures on a bus compare with the offline
    /// ones. The price: a drive reaction that fires less than `FREE_RUN_AFTER` after the last
    /// SYNC acts on the plant from that SYNC on, up to 100 ms early.
    SyncLocked,
}

impl std::str::FromStr for ClockMode {
    type Err = String;

    /// `"lockstep"`, `"realtime"` or `"synclocked"` (the TOML and `--clock` spelling).
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "lockstep" => Ok(ClockMode::Lockstep),
            "realtime" => Ok(ClockMode::RealTime),
            "synclocked" => Ok(ClockMode::SyncLocked),
            _ => Err(format!(
                "{s:?}: expected \"lockstep\", \"realtime\" or \"synclocked\""
            )),
        }
    }
}

/// SYNC-locked: no SYNC for this long and the plants run on their own clock. Longer than the
/// stalls of a descheduled master under User-Mode Linux (tens of ms), shorter than the
/// supervision timeouts the fail-safe tests use (200 ms and more).
pub const FREE_RUN_AFTER: Duration = Duration::from_millis(100);

/// Real time: the most plant time one input advances (a host that stalled for longer is
/// caught up over the following inputs, which are due at once: time is never dropped).
pub const MAX_ADVANCE: Duration = Duration::from_millis(100);

/// Nodes plus mechanisms.
#[derive(Debug, Default)]
pub struct Simulator {
    nodes: Vec<SimNode>,
    mechanisms: Vec<Mechanism>,
    tx: VecDeque<CanFrame>,
    syncs: u64,
    clock: ClockMode,
    /// Real time: the instant the plants have been advanced to.
    plant_at: Option<Instant>,
    /// SYNC-locked: the last SYNC, and whether the plants run on their own (no SYNC for
    /// [`FREE_RUN_AFTER`]).
    last_sync: Option<Instant>,
    free_running: bool,
    /// The jaws that cut a film, and the cuts not taken yet (the oldest dropped beyond
    /// [`MAX_CUTS`]).
    cutters: Vec<Cutter>,
    /// Per cutter: the mechanisms of its jaw and its film (resolved once, at construction).
    cutter_axes: Vec<(usize, usize)>,
    cuts: VecDeque<Cut>,
}

/// The cuts kept for [`Simulator::take_cuts`].
pub const MAX_CUTS: usize = 10_000;

fn set_default(od: &mut ObjectDictionary, index: u16, sub: u8, v: Value) {
    if let Ok(s) = od.sub_mut(index, sub) {
        s.default = Some(DefaultValue::fixed(v));
    }
}

/// Writes the configured faults as the defaults of the fault objects, so that they survive a
/// reboot like stored parameters would.
fn fault_defaults(od: &mut ObjectDictionary, c: &NodeConfig) {
    let f = &c.faults;
    set_default(
        od,
        index::TPDO_FAULTS,
        1,
        Value::Unsigned16(f.tpdo_drop_per_mille.min(1000)),
    );
    set_default(
        od,
        index::TPDO_FAULTS,
        2,
        Value::Unsigned16(f.tpdo_delay_per_mille.min(1000)),
    );
    set_default(
        od,
        index::TPDO_FAULTS,
        3,
        Value::Unsigned32(f.tpdo_delay_us),
    );
    set_default(
        od,
        index::TPDO_FAULTS,
        4,
        Value::Unsigned32(f.seed.unwrap_or(u32::from(c.node_id))),
    );
    set_default(
        od,
        index::CRASH,
        0,
        Value::Unsigned8(f.crash.min(crate::objects::crash::SDO_ABORT)),
    );
    set_default(
        od,
        index::ENCODER_NOISE,
        0,
        Value::Real32(f.encoder_noise_counts.max(0.0)),
    );
    set_default(
        od,
        index::TORQUE_LIMIT,
        0,
        Value::Unsigned16(f.torque_limit_per_mille),
    );
    if let Some(d) = f.friction_drift {
        set_default(od, index::FRICTION_DRIFT, 1, Value::Real32(d.factor));
        set_default(od, index::FRICTION_DRIFT, 2, Value::Real32(d.ramp_s));
    }
    for (sub, on) in [
        (1, f.heater_sensor_fault),
        (2, f.heater_open_circuit),
        (3, f.heater_stuck_on),
    ] {
        set_default(
            od,
            index::HEATER_FAULTS,
            sub,
            Value::Unsigned8(u8::from(on)),
        );
    }
}

fn invalid(key: String, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key,
        reason: reason.into(),
    }
}

impl Simulator {
    /// An empty simulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// The clock mode (default [`ClockMode::Lockstep`]).
    pub fn clock(&self) -> ClockMode {
        self.clock
    }

    /// Sets the clock mode; call before [`boot`](Self::boot).
    pub fn set_clock(&mut self, clock: ClockMode) {
        self.clock = clock;
    }

    /// The simulator with clock mode `clock` (builder form of [`set_clock`](Self::set_clock)).
    pub fn with_clock(mut self, clock: ClockMode) -> Self {
        self.clock = clock;
        self
    }

    /// Adds a node; returns its index.
    pub fn add_node(&mut self, node: SimNode) -> usize {
        self.nodes.push(node);
        self.nodes.len() - 1
    }

    /// Adds a mechanism over nodes already added (indices from [`add_node`](Self::add_node)).
    /// Returns `None` when an index is out of range.
    pub fn add_mechanism(&mut self, m: Mechanism) -> Option<()> {
        if m.nodes().iter().any(|i| *i >= self.nodes.len()) {
            return None;
        }
        m.tune(&mut self.nodes);
        self.mechanisms.push(m);
        Some(())
    }

    /// A servo drive with the built-in dictionary.
    pub fn servo_node(c: &NodeConfig, cycle_us: u32) -> Result<SimNode, ConfigError> {
        let id = node_id(c)?;
        let units = units(c)?;
        let mut identity = Identity::servo();
        identity.serial = u32::from(c.node_id);
        if let Some(n) = &c.name {
            identity.device_name = n.clone();
        }
        let mut od = objects::drive_od(&units, &identity, cycle_us);
        fault_defaults(&mut od, c);
        let mut node = SimNode::new(NodeKind::Servo, id, od, cycle_us);
        node.set_switches(switches(c)?);
        node.set_photo_eye(photo_eye(c)?);
        Ok(if c.lss_unconfigured {
            node.lss_unconfigured()
        } else {
            node
        })
    }

    /// The packaging-axis plant of a node's configuration.
    pub fn axis_plant(c: &NodeConfig) -> AxisPlant {
        let mut p = AxisParams::packaging_axis();
        p.counts_per_rev =
            ((f64::from(c.encoder_counts_per_rev) * c.gear_ratio).round() as u32).max(1);
        AxisPlant::new(p).with_position_rad(c.start_position_rad)
    }

    /// Builds the nodes and mechanisms of `config` (not booted), with its `clock` (lockstep
    /// if unset).
    pub fn from_config(config: &SimConfig) -> Result<Self, ConfigError> {
        let mut sim = Simulator::new().with_clock(config.clock.unwrap_or_default());
        let cycle = config.cycle_us;
        if !(100..=1_000_000).contains(&cycle) {
            return Err(invalid("cycle_us".into(), "must be 100..=1000000 us"));
        }
        let mut seen = Vec::new();
        let mut joints = Vec::new();
        for (i, c) in config.nodes.iter().enumerate() {
            if seen.contains(&c.node_id) {
                return Err(invalid(
                    format!("node[{i}].node_id"),
                    format!("{} is used twice", c.node_id),
                ));
            }
            seen.push(c.node_id);
            for (key, v) in [
                ("start_position_rad", c.start_position_rad),
                ("start_temperature_c", c.start_temperature_c),
                ("heater_load_pct", c.heater_load_pct),
                ("load_torque_nm", c.load_torque_nm),
            ] {
                if !v.is_finite() || v.abs() > 1e6 {
                    return Err(invalid(
                        format!("node[{i}].{key}"),
                        "must be a finite number",
                    ));
                }
            }
            if !(c.time_scale.is_finite() && (1.0..=1000.0).contains(&c.time_scale)) {
                return Err(invalid(
                    format!("node[{i}].time_scale"),
                    format!("{} is not in 1.0..=1000.0", c.time_scale),
                ));
            }
            let f = &c.faults;
            let heater_faults = f.heater_sensor_fault || f.heater_open_circuit || f.heater_stuck_on;
            if heater_faults && c.kind != NodeKindConfig::Heater {
                return Err(invalid(
                    format!("node[{i}].faults.heater_*"),
                    "heater faults are for kind = \"heater\" nodes only",
                ));
            }
            if c.kind == NodeKindConfig::Heater && c.switches != SwitchConfig::default() {
                return Err(invalid(
                    format!("node[{i}].switches"),
                    "switches are for servo nodes (kind = \"axis\" or \"arm_joint\") only",
                ));
            }
            if c.kind == NodeKindConfig::Heater && c.photo_eye.is_some() {
                return Err(invalid(
                    format!("node[{i}].photo_eye"),
                    "a photo eye is for servo nodes (kind = \"axis\" or \"arm_joint\") only",
                ));
            }
            match c.kind {
                NodeKindConfig::Axis => {
                    let n = sim.add_node(Self::servo_node(c, cycle)?);
                    sim.add_mechanism(Mechanism::Axis {
                        node: n,
                        plant: Self::axis_plant(c),
                        load_torque_nm: c.load_torque_nm,
                        brake: c.brake,
                    });
                }
                NodeKindConfig::ArmJoint => {
                    let n = sim.add_node(Self::servo_node(c, cycle)?);
                    joints.push((c.node_id, n, c.start_position_rad));
                }
                NodeKindConfig::Heater => {
                    let id = node_id(c)?;
                    let mut identity = Identity::heater();
                    identity.serial = u32::from(c.node_id);
                    if let Some(nm) = &c.name {
                        identity.device_name = nm.clone();
                    }
                    let mut od = objects::heater_od(&identity, cycle);
                    fault_defaults(&mut od, c);
                    set_default(
                        &mut od,
                        index::TIME_SCALE,
                        0,
                        Value::Real32(c.time_scale as f32),
                    );
                    let n = sim.add_node(SimNode::new(NodeKind::Heater, id, od, cycle));
                    let p = c.heater_model.params();
                    let t = c.start_temperature_c;
                    sim.add_mechanism(Mechanism::Heater {
                        node: n,
                        plant: HeaterPlant::new(
                            p,
                            t,
                            p.steady_power_pct(t),
                            f64::from(cycle) * 1e-6 * c.time_scale,
                        ),
                        load_pct: c.heater_load_pct,
                        time_scale: c.time_scale,
                        carry_s: 0.0,
                    });
                }
            }
        }
        for (a, arm) in config.arms.iter().enumerate() {
            let mut idx = [0usize; 2];
            let mut q = Vector2::zeros();
            for k in 0..2 {
                let pos = joints
                    .iter()
                    .position(|(id, _, _)| *id == arm.joints[k])
                    .ok_or_else(|| {
                        invalid(
                            format!("arm[{a}].joints"),
                            format!("node {} is not a free arm_joint node", arm.joints[k]),
                        )
                    })?;
                let (_, n, q0) = joints.remove(pos);
                idx[k] = n;
                q[k] = q0;
            }
            let state = ArmState {
                q_rad: q,
                qdot_rad_s: Vector2::zeros(),
            };
            // The joints start at their nodes' start_position_rad, at rest.
            sim.add_mechanism(Mechanism::Arm {
                nodes: idx,
                plant: ArmPlant::new(ArmParams::default(), state, 4),
                brakes: arm.brakes,
                disturbance: arm.disturbance,
                reference_start_s: None,
            });
        }
        if let Some((id, _, _)) = joints.first() {
            return Err(invalid(
                "arm".into(),
                format!("arm_joint node {id} is in no [[arm]]"),
            ));
        }
        for (i, c) in config.cutters.iter().enumerate() {
            let key = |k: &str| format!("cutter[{i}].{k}");
            let axis = |id: u8| {
                config
                    .nodes
                    .iter()
                    .find(|n| n.node_id == id && n.kind == NodeKindConfig::Axis)
            };
            if axis(c.jaw_node).is_none() {
                return Err(invalid(
                    key("jaw_node"),
                    format!("{} is not an axis node", c.jaw_node),
                ));
            }
            let Some(eye) = axis(c.film_node).and_then(|n| n.photo_eye.clone()) else {
                return Err(invalid(
                    key("film_node"),
                    format!("{} is not an axis node with a photo_eye (the print the cut is measured on)", c.film_node),
                ));
            };
            if c.jaw_node == c.film_node {
                return Err(invalid(key("film_node"), "the jaw cuts another axis' film"));
            }
            if !(c.cut_angle_rad.is_finite() && c.cut_angle_rad.abs() <= 1e6) {
                return Err(invalid(key("cut_angle_rad"), "must be a finite number"));
            }
            if !(c.film_units_per_rad.is_finite() && c.film_units_per_rad > 0.0) {
                return Err(invalid(key("film_units_per_rad"), "must be above 0"));
            }
            match (c.jaw_units_per_rad, c.seal_zone) {
                (None, None) => {}
                (Some(r), Some(zone)) => {
                    if !(r.is_finite() && r > 0.0) {
                        return Err(invalid(key("jaw_units_per_rad"), "must be above 0"));
                    }
                    if !(zone.is_finite() && zone > 0.0 && zone < std::f64::consts::TAU * r) {
                        return Err(invalid(
                            key("seal_zone"),
                            "must be above 0 and shorter than the jaw's circumference",
                        ));
                    }
                }
                (Some(_), None) => {
                    return Err(invalid(
                        key("seal_zone"),
                        "is needed with jaw_units_per_rad",
                    ))
                }
                (None, Some(_)) => {
                    return Err(invalid(
                        key("jaw_units_per_rad"),
                        "is needed with seal_zone",
                    ))
                }
            }
            let mechanism = |id: u8| {
                sim.mechanisms.iter().position(|m| {
                    matches!(m, Mechanism::Axis { node, .. } if sim.nodes[*node].node_id().raw() == id)
                })
            };
            let (Some(jaw), Some(film)) = (mechanism(c.jaw_node), mechanism(c.film_node)) else {
                return Err(invalid(key("jaw_node"), "the jaw or the film has no plant"));
            };
            sim.cutters.push(Cutter::new(*c, eye));
            sim.cutter_axes.push((jaw, film));
        }
        Ok(sim)
    }

    /// Boots every node (boot-up messages) and publishes the initial measurements.
    pub fn boot(&mut self, now: Instant) {
        for n in &mut self.nodes {
            n.boot(now);
        }
        for m in &self.mechanisms {
            m.publish(now, &mut self.nodes);
        }
        self.plant_at = Some(now);
        self.collect(now);
    }

    /// Real time: advances every mechanism from where it was to `now` (at most
    /// [`MAX_ADVANCE`]); `frame` is the frame about to be handled, if any (a mechanism whose
    /// SYNC it is publishes its last measurement as that SYNC's).
    fn advance_plants(&mut self, now: Instant, frame: Option<&CanFrame>) {
        let from = *self.plant_at.get_or_insert(now);
        let elapsed = now.saturating_since(from).min(MAX_ADVANCE);
        let to = from + elapsed;
        for m in &mut self.mechanisms {
            let first = m.nodes()[0];
            let at_sync = frame.is_some_and(|f| self.nodes[first].is_sync(f));
            m.advance(to, elapsed, at_sync, &mut self.nodes);
        }
        self.plant_at = Some(to);
    }

    /// The cuts made since the last call, oldest first (at most [`MAX_CUTS`]).
    pub fn take_cuts(&mut self) -> Vec<Cut> {
        self.cuts.drain(..).collect()
    }

    /// The configuration of cutter `i` (for a report's units).
    pub fn cutter(&self, i: usize) -> Option<&crate::config::CutterConfig> {
        self.cutters.get(i).map(|c| &c.config)
    }

    /// Each cutter sees where its jaw and its film are now (after the plants moved).
    fn watch_cuts(&mut self) {
        let position = |m: &Mechanism| match m {
            Mechanism::Axis { plant, .. } => Some(plant.position_rad()),
            _ => None,
        };
        for (i, &(jaw, film)) in self.cutter_axes.iter().enumerate() {
            let (Some(jaw), Some(film)) = (
                position(&self.mechanisms[jaw]),
                position(&self.mechanisms[film]),
            ) else {
                continue;
            };
            let mut out = Vec::new();
            self.cutters[i].moved(jaw, film, &mut out);
            for mut cut in out {
                cut.cutter = i;
                if self.cuts.len() >= MAX_CUTS {
                    self.cuts.pop_front();
                }
                self.cuts.push_back(cut);
            }
        }
    }

    /// The shortest SYNC period of the mechanisms.
    fn period(&self) -> Option<Duration> {
        self.mechanisms
            .iter()
            .map(|m| m.cycle_us(&self.nodes))
            .min()
            .map(Duration::from_micros)
    }

    /// Real time (and SYNC-locked while free running): when the plants are due to tick (one
    /// SYNC period after the instant they were advanced to). SYNC-locked while SYNC comes:
    /// when SYNC is overdue ([`FREE_RUN_AFTER`] after the last).
    fn plant_tick(&self) -> Option<Instant> {
        let period = self.period()?;
        match self.clock {
            ClockMode::Lockstep => None,
            ClockMode::RealTime => Some(self.plant_at? + period),
            ClockMode::SyncLocked if self.free_running => Some(self.plant_at? + period),
            ClockMode::SyncLocked => Some(self.last_sync.or(self.plant_at)? + FREE_RUN_AFTER),
        }
    }

    /// The identifiers whose frames any node takes (see [`SimNode::accepted_ids`]), sorted,
    /// each once, into `out`: what the simulator's socket lets through, besides 701h..77Fh.
    /// Frames of other identifiers (another node's TPDOs, a babbling node) never wake it, as
    /// a drive's acceptance filter keeps them from its firmware.
    pub fn accepted_ids(&self, out: &mut Vec<CanId>) {
        out.clear();
        for n in &self.nodes {
            n.accepted_ids(out);
        }
        out.sort_unstable_by_key(|id| match id {
            CanId::Standard(v) => u32::from(*v),
            CanId::Extended(v) => *v | 1 << 31,
        });
        out.dedup();
    }

    /// The nodes.
    pub fn nodes(&self) -> &[SimNode] {
        &self.nodes
    }

    /// The node with `id`.
    pub fn node(&self, id: NodeId) -> Option<&SimNode> {
        self.nodes.iter().find(|n| n.node_id() == id)
    }

    /// The node with `id`, mutable (fault injection from a test).
    pub fn node_mut(&mut self, id: NodeId) -> Option<&mut SimNode> {
        self.nodes.iter_mut().find(|n| n.node_id() == id)
    }

    /// The mechanisms.
    pub fn mechanisms(&self) -> &[Mechanism] {
        &self.mechanisms
    }

    /// The axis plant of node `id`, if it drives an independent axis (true state, for tests).
    pub fn axis(&self, id: NodeId) -> Option<&AxisPlant> {
        self.mechanisms.iter().find_map(|m| match m {
            Mechanism::Axis { node, plant, .. } if self.nodes[*node].node_id() == id => Some(plant),
            _ => None,
        })
    }

    /// The arm plant one of whose joints is node `id` (true state, for tests).
    pub fn arm(&self, id: NodeId) -> Option<&ArmPlant> {
        self.mechanisms.iter().find_map(|m| match m {
            Mechanism::Arm { nodes, plant, .. }
                if nodes.iter().any(|n| self.nodes[*n].node_id() == id) =>
            {
                Some(plant)
            }
            _ => None,
        })
    }

    /// The arm's reference clock (s) of the arm one of whose joints is node `id`: plant time
    /// since the SYNC at which both joints were first in Operation enabled, `None` while the
    /// arm is held (see [`crate::config::ArmDisturbance::Paper`]).
    pub fn arm_reference_clock_s(&self, id: NodeId) -> Option<f64> {
        self.mechanisms.iter().find_map(|m| match m {
            Mechanism::Arm {
                nodes,
                plant,
                reference_start_s,
                ..
            } if nodes.iter().any(|n| self.nodes[*n].node_id() == id) => {
                reference_start_s.map(|t0| plant.t_s - t0)
            }
            _ => None,
        })
    }

    /// The heater plant of node `id` (true state, for tests).
    pub fn heater(&self, id: NodeId) -> Option<&HeaterPlant> {
        self.mechanisms.iter().find_map(|m| match m {
            Mechanism::Heater { node, plant, .. } if self.nodes[*node].node_id() == id => {
                Some(plant)
            }
            _ => None,
        })
    }

    /// SYNC frames seen.
    pub fn syncs(&self) -> u64 {
        self.syncs
    }

    /// Drains node output; each frame is delivered to the other nodes (bounded: a node's
    /// answers to another node are delivered in later rounds, at most 16).
    fn collect(&mut self, now: Instant) {
        for _round in 0..16 {
            let mut out = Vec::new();
            for (i, n) in self.nodes.iter_mut().enumerate() {
                while let Some(f) = n.poll_transmit() {
                    out.push((i, f));
                }
            }
            if out.is_empty() {
                return;
            }
            for (i, f) in &out {
                for (j, n) in self.nodes.iter_mut().enumerate() {
                    if j != *i && n.listens_to(f) {
                        n.handle_frame(now, f);
                    }
                }
                self.tx.push_back(*f);
            }
        }
    }
}

fn node_id(c: &NodeConfig) -> Result<NodeId, ConfigError> {
    NodeId::new(c.node_id).map_err(|_| {
        invalid(
            "node.node_id".into(),
            format!("{} is not in 1..=127", c.node_id),
        )
    })
}

/// The `switches` of a servo node: finite positions, the negative limit below the positive.
fn switches(c: &NodeConfig) -> Result<SwitchConfig, ConfigError> {
    let s = c.switches;
    let key = |k: &str| format!("node {}: switches.{k}", c.node_id);
    for (k, v) in [
        ("negative_limit_rad", s.negative_limit_rad),
        ("positive_limit_rad", s.positive_limit_rad),
        ("home_switch_rad", s.home_switch_rad),
        ("index_offset_rad", Some(s.index_offset_rad)),
    ] {
        if v.is_some_and(|v| !v.is_finite() || v.abs() > 1e6) {
            return Err(invalid(key(k), "must be a finite number"));
        }
    }
    if let (Some(lo), Some(hi)) = (s.negative_limit_rad, s.positive_limit_rad) {
        if lo >= hi {
            return Err(invalid(
                key("negative_limit_rad"),
                format!("{lo} is not below positive_limit_rad {hi}"),
            ));
        }
    }
    Ok(s)
}

/// The `photo_eye` of a servo node: finite numbers, a positive pitch, a mark shorter than the
/// pitch, and marks that do not overlap once the drift is added.
fn photo_eye(c: &NodeConfig) -> Result<Option<PhotoEyeConfig>, ConfigError> {
    let Some(e) = &c.photo_eye else {
        return Ok(None);
    };
    let key = |k: &str| format!("node {}: photo_eye.{k}", c.node_id);
    for (k, v) in [
        ("first_mark_rad", e.first_mark_rad),
        ("pitch_rad", e.pitch_rad),
        ("mark_width_rad", e.mark_width_rad),
        ("drift_rad_per_mark", e.drift_rad_per_mark),
        ("noise_rad", e.noise_rad),
    ] {
        if !v.is_finite() || v.abs() > 1e6 {
            return Err(invalid(key(k), "must be a finite number"));
        }
    }
    if e.pitch_rad <= 0.0 {
        return Err(invalid(
            key("pitch_rad"),
            format!("{} is not > 0", e.pitch_rad),
        ));
    }
    if !(e.mark_width_rad > 0.0 && e.mark_width_rad < e.pitch_rad) {
        return Err(invalid(
            key("mark_width_rad"),
            format!(
                "{} is not in (0, pitch_rad {})",
                e.mark_width_rad, e.pitch_rad
            ),
        ));
    }
    if e.noise_rad < 0.0 {
        return Err(invalid(
            key("noise_rad"),
            format!("{} is not >= 0", e.noise_rad),
        ));
    }
    if e.period_rad() <= e.mark_width_rad + 2.0 * e.noise_rad {
        return Err(invalid(
            key("drift_rad_per_mark"),
            format!(
                "pitch_rad + drift_rad_per_mark ({}) is not above mark_width_rad {} + 2 \
                 noise_rad {}: the marks would overlap",
                e.period_rad(),
                e.mark_width_rad,
                e.noise_rad
            ),
        ));
    }
    Ok(Some(e.clone()))
}

fn units(c: &NodeConfig) -> Result<DriveUnits, ConfigError> {
    let key = |k: &str| format!("node {}: {k}", c.node_id);
    if c.encoder_counts_per_rev == 0 {
        return Err(invalid(key("encoder_counts_per_rev"), "must be > 0"));
    }
    if !(c.gear_ratio.is_finite() && (0.001..=1000.0).contains(&c.gear_ratio)) {
        return Err(invalid(key("gear_ratio"), "must be 0.001..=1000"));
    }
    if !(c.rated_torque_nm.is_finite() && (0.001..=1000.0).contains(&c.rated_torque_nm)) {
        return Err(invalid(key("rated_torque_nm"), "must be 0.001..=1000 N m"));
    }
    Ok(DriveUnits {
        counts_per_rev: c.encoder_counts_per_rev,
        gear_ratio: c.gear_ratio,
        rated_torque_mnm: (c.rated_torque_nm * 1000.0).round() as u32,
    })
}

impl CanNode for Simulator {
    fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        let mut sync = false;
        match self.clock {
            ClockMode::Lockstep => {
                for m in &mut self.mechanisms {
                    let first = m.nodes()[0];
                    if self.nodes[first].is_sync(frame) {
                        sync = true;
                        m.step(now, &mut self.nodes);
                    }
                }
            }
            ClockMode::RealTime => {
                sync = self
                    .mechanisms
                    .iter()
                    .any(|m| self.nodes[m.nodes()[0]].is_sync(frame));
                self.advance_plants(now, Some(frame));
            }
            ClockMode::SyncLocked => {
                sync = self
                    .mechanisms
                    .iter()
                    .any(|m| self.nodes[m.nodes()[0]].is_sync(frame));
                if self.free_running {
                    // Run on to now; a SYNC ends the free run.
                    self.advance_plants(now, Some(frame));
                    self.free_running = !sync;
                } else if sync {
                    for m in &mut self.mechanisms {
                        let first = m.nodes()[0];
                        if self.nodes[first].is_sync(frame) {
                            m.step(now, &mut self.nodes);
                        }
                    }
                    self.plant_at = Some(now);
                }
                if sync {
                    self.last_sync = Some(now);
                }
            }
        }
        if sync {
            self.syncs += 1;
        }
        if !self.cutters.is_empty() {
            self.watch_cuts();
        }
        for n in &mut self.nodes {
            n.handle_frame(now, frame);
        }
        self.collect(now);
    }

    fn handle_timeout(&mut self, now: Instant) {
        match self.clock {
            ClockMode::Lockstep => {}
            ClockMode::RealTime => self.advance_plants(now, None),
            ClockMode::SyncLocked => {
                if !self.free_running && self.plant_tick().is_some_and(|t| now >= t) {
                    // SYNC stopped (or never came): the plants run on from the last SYNC.
                    self.free_running = true;
                }
                if self.free_running {
                    self.advance_plants(now, None);
                }
            }
        }
        if !self.cutters.is_empty() {
            self.watch_cuts();
        }
        for n in &mut self.nodes {
            if n.poll_timeout().is_some_and(|t| t <= now) {
                n.handle_timeout(now);
            }
        }
        self.collect(now);
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }

    fn poll_timeout(&self) -> Option<Instant> {
        self.nodes
            .iter()
            .map(CanNode::poll_timeout)
            .fold(self.plant_tick(), earliest)
    }
}
