//! The simulator's configuration (`config/sim.toml`): file structs with unknown keys refused
//! and named defaults. Parsing TOML text is pure, so it lives in the library; reading the file
//! is the binary's.

use crate::simulator::ClockMode;
use control::process::heater::HeaterParams;
use serde::Deserialize;

/// The whole file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// CAN interface the binary uses unless `--iface` is given.
    #[serde(default = "default_iface")]
    pub iface: String,
    /// Default SYNC period (us): the communication cycle period 1006h of every node starts
    /// at this value; the plant advances by 1006h per SYNC (by this value if 1006h is 0).
    #[serde(default = "default_cycle_us")]
    pub cycle_us: u32,
    /// What moves the plants (see the crate doc, "Timing"): `"lockstep"` (each SYNC advances
    /// them by one SYNC period), `"realtime"` (they follow the clock) or `"synclocked"` (one
    /// period per SYNC while SYNC comes, the clock 100 ms after it stops). Unset: the library's
    /// [`Simulator::from_config`](crate::Simulator::from_config) takes lockstep, the
    /// `vcan-sim` binary synclocked (its `--clock` wins over both).
    #[serde(default)]
    pub clock: Option<ClockMode>,
    /// The nodes.
    #[serde(default, rename = "node")]
    pub nodes: Vec<NodeConfig>,
    /// Two-joint arms, each coupling two `kind = "arm_joint"` nodes.
    #[serde(default, rename = "arm")]
    pub arms: Vec<ArmConfig>,
    /// Rotary jaws that cut a film (`[[cutter]]`, [`crate::cutter`]).
    #[serde(default, rename = "cutter")]
    pub cutters: Vec<CutterConfig>,
}

/// `[[cutter]]`: the rotary cross-seal jaw of a flow wrapper, which cuts the film where the
/// film is when the jaw's angle passes its cut angle (so where the cut lands on the print is
/// a measured outcome, not a set-point).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CutterConfig {
    /// The jaw's node (an axis node).
    pub jaw_node: u8,
    /// The film's node (an axis node with a `photo_eye`: each cut is measured from the print
    /// mark before it).
    pub film_node: u8,
    /// The jaw's load angle that cuts (rad), every turn: `cut_angle_rad + 2 pi k`, passed
    /// moving positive.
    pub cut_angle_rad: f64,
    /// Film length per radian of the film axis, for the report (the pull roller's radius:
    /// 40 for mm on a 40 mm roller; default 1: radians).
    #[serde(default = "default_film_units")]
    pub film_units_per_rad: f64,
    /// The jaw's radius in the same film units (50 for mm on a 50 mm jaw): with `seal_zone`,
    /// each cut also reports the seal zone's largest surface speed error.
    #[serde(default)]
    pub jaw_units_per_rad: Option<f64>,
    /// The seal zone's length in film units, centred on the cut: while the jaw's angle is in
    /// it, its surface speed is compared with the film's.
    #[serde(default)]
    pub seal_zone: Option<f64>,
}

fn default_film_units() -> f64 {
    1.0
}

/// What a node simulates.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum NodeKindConfig {
    /// A servo drive on its own axis (the packaging-axis preset).
    #[default]
    Axis,
    /// A servo drive that is one joint of an `[[arm]]`.
    ArmJoint,
    /// An analog I/O node on a sealing-jaw heater.
    Heater,
}

/// One node.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NodeConfig {
    /// Node-ID, 1..=127, unique.
    pub node_id: u8,
    /// What it simulates.
    #[serde(default)]
    pub kind: NodeKindConfig,
    /// Name (1008h); default "vcan-sim servo" / "vcan-sim heater".
    #[serde(default)]
    pub name: Option<String>,
    /// Encoder increments per motor revolution (608Fh).
    #[serde(default = "default_counts")]
    pub encoder_counts_per_rev: u32,
    /// Motor revolutions per load revolution (6091h).
    #[serde(default = "default_gear")]
    pub gear_ratio: f64,
    /// Motor rated torque (6076h), N m.
    #[serde(default = "default_rated")]
    pub rated_torque_nm: f64,
    /// Initial load angle (rad); an `arm_joint` starts there at rest (q' = 0).
    #[serde(default)]
    pub start_position_rad: f64,
    /// Axis: a constant load torque on the axis (N m, load side), pulling towards decreasing
    /// position (gravity on a vertical axis whose positive direction is up, a tensioned film
    /// pulling back); applied in every drive state: it is physics, not drive. Default 0.
    #[serde(default)]
    pub load_torque_nm: f64,
    /// Axis: a holding brake (default false): while the drive is not powered (not in
    /// Operation enabled, Quick stop active or Fault reaction active) the axis is held at
    /// zero velocity, whatever the load.
    #[serde(default)]
    pub brake: bool,
    /// Axis: the drive starts without a node id, as one fresh from its maker (default false):
    /// it answers only LSS (CiA 305) until a master gives it an id, then boots with that id.
    /// `node_id` then only names it here (and is its serial number, 1018h sub 4).
    #[serde(default)]
    pub lss_unconfigured: bool,
    /// Heater: initial jaw temperature (degC), at steady state.
    #[serde(default = "default_temp")]
    pub start_temperature_c: f64,
    /// Heater: film load (% of heater power).
    #[serde(default)]
    pub heater_load_pct: f64,
    /// Heater: plant seconds per second of SYNC period, 1.0..=1000.0 (default 1.0). The
    /// heater plant advances `1006h x time_scale` per SYNC, so a test can see a full heat-up
    /// in seconds; the gateway's `[[bus.heater]] time_scale` must be set to the same value.
    /// Shown read-only in 2008h (REAL32). Ignored by the other kinds.
    #[serde(default = "default_time_scale")]
    pub time_scale: f64,
    /// Heater: which jaw, `"nominal"` ([`HeaterParams::nominal`]) or `"mismatched"`
    /// ([`HeaterParams::mismatched`]). Ignored by the other kinds.
    ///
    #[serde(default)]
    pub heater_model: HeaterModel,
    /// Faults from the start (the same as writing the 2000h.. objects).
    #[serde(default)]
    pub faults: FaultConfig,
    /// Servo (axis, arm_joint): the limit switches, the home switch and the encoder's index
    /// pulse, for the drive's digital inputs 60FDh and its homing mode (6); see
    /// [`SwitchConfig`] and [`crate::homing`]. Default: no switches, the index pulse at motor
    /// angle 0. Not for heaters.
    #[serde(default)]
    pub switches: SwitchConfig,
    /// Servo (axis, arm_joint): a photo eye that sees print marks on the film the axis drives,
    /// the input of the touch probe (60B8h..60BBh) and 60FDh bit 16; see [`PhotoEyeConfig`]
    /// and [`crate::touch_probe`]. Default none: the touch probe objects are there, the eye's
    /// input never changes. Not for heaters.
    #[serde(default)]
    pub photo_eye: Option<PhotoEyeConfig>,
}

/// The `switches` table of a servo node: where its switches are, load side, in radians of
/// the encoder position (the drive compares its encoder with them). Every key is optional;
/// a switch left out is not there (its 60FDh bit stays 0, and a homing method that looks for
/// it searches forever). The drive shows them in 60FDh (bit 0 negative limit, bit 1 positive
/// limit, bit 2 home switch) in every state and mode; only its homing mode acts on them: it
/// has no limit-switch fault reaction, so outside homing a limit switch does not stop it.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct SwitchConfig {
    /// The negative limit switch is active while the position is at or below this (rad).
    #[serde(default)]
    pub negative_limit_rad: Option<f64>,
    /// The positive limit switch is active while the position is at or above this (rad).
    #[serde(default)]
    pub positive_limit_rad: Option<f64>,
    /// The home switch is active while the position is at or above this (rad): a positive
    /// home switch (CiA 402-2 homing methods 3, 4, 19, 20).
    #[serde(default)]
    pub home_switch_rad: Option<f64>,
    /// Where the encoder's index pulse is (rad, default 0): once a motor revolution, at motor
    /// angle 0, i.e. at the load positions `index_offset_rad + k * 2 pi / gear_ratio`.
    #[serde(default)]
    pub index_offset_rad: f64,
}

/// The `photo_eye` table of a servo node: the print marks on the film, load side, in radians of
/// the encoder position (the convention of [`SwitchConfig`]: the film moves with the axis
/// without slip, so the eye and the encoder see the same coordinate). Mark `k` (any integer,
/// negative too) occupies `[p_k, p_k + mark_width_rad)` with `p_k = first_mark_rad + k *
/// (pitch_rad + drift_rad_per_mark) + n_k + adjust`, `adjust` being 2010h sub 1 (see
/// [`crate::touch_probe`]) and `n_k` the print's noise, uniform in `±noise_rad`, the same for
/// the same `seed` and `k` in every run; the eye's input is 1 while the position is inside a
/// printed mark. The simulator checks `pitch_rad > 0`, `0 < mark_width_rad < pitch_rad`,
/// marks that do not overlap even at the noise's extremes (`mark_width_rad + 2 noise_rad <
/// pitch_rad + drift_rad_per_mark`) and finite numbers.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PhotoEyeConfig {
    /// Where mark 0 starts (rad, default 0).
    #[serde(default)]
    pub first_mark_rad: f64,
    /// The print's pitch: from one mark's start to the next (rad, > 0).
    pub pitch_rad: f64,
    /// How long a mark is along the film (rad, `0 < mark_width_rad < pitch_rad`).
    pub mark_width_rad: f64,
    /// Added to the pitch (rad, default 0): a film printed a little longer or shorter than the
    /// machine's product (stretch), so that the marks drift against the master's pitch.
    #[serde(default)]
    pub drift_rad_per_mark: f64,
    /// The indices `k` of marks that are not printed (default none): a gap in the print.
    #[serde(default)]
    pub missing: Vec<i64>,
    /// Where each mark is printed scatters by up to this much (rad, default 0, `>= 0`): the
    /// printing press's register error.
    #[serde(default)]
    pub noise_rad: f64,
    /// The noise's seed (default 0).
    #[serde(default)]
    pub seed: u64,
}

/// The heater plant of a `kind = "heater"` node.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum HeaterModel {
    /// The note's nominal jaw (3 K/%, 40 s, 2 s dead time).
    #[default]
    Nominal,
    /// The `heater-mismatch` jaw: gain 1.5x, time constant 0.6x, dead time 2x.
    Mismatched,
}

impl HeaterModel {
    /// The plant parameters.
    pub fn params(self) -> HeaterParams {
        match self {
            HeaterModel::Nominal => HeaterParams::nominal(),
            HeaterModel::Mismatched => HeaterParams::mismatched(),
        }
    }
}

/// Faults of a node (see the README's fault object table).
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct FaultConfig {
    /// Per mille of TPDOs dropped (2000h sub 1).
    #[serde(default)]
    pub tpdo_drop_per_mille: u16,
    /// Per mille of TPDOs delayed (2000h sub 2).
    #[serde(default)]
    pub tpdo_delay_per_mille: u16,
    /// Delay of a delayed TPDO, us (2000h sub 3).
    #[serde(default)]
    pub tpdo_delay_us: u32,
    /// Seed of the fault generator (2000h sub 4).
    #[serde(default)]
    pub seed: Option<u32>,
    /// 1: no heartbeat; 2: silent; 3: SDO requests unanswered; 4: every SDO aborted (2001h).
    #[serde(default)]
    pub crash: u8,
    /// Encoder noise, counts standard deviation (2005h).
    #[serde(default)]
    pub encoder_noise_counts: f32,
    /// Torque limit per mille of rated torque, 0 = off (2006h).
    #[serde(default)]
    pub torque_limit_per_mille: u16,
    /// Friction drift: factor and ramp (2004h).
    #[serde(default)]
    pub friction_drift: Option<DriftConfig>,
    /// Heater only: broken thermocouple (2007h sub 1).
    #[serde(default)]
    pub heater_sensor_fault: bool,
    /// Heater only: heater open circuit (2007h sub 2).
    #[serde(default)]
    pub heater_open_circuit: bool,
    /// Heater only: output stuck on, a welded solid-state relay (2007h sub 3).
    #[serde(default)]
    pub heater_stuck_on: bool,
}

/// A friction drift.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DriftConfig {
    /// Final multiplier of the Coulomb and static friction.
    pub factor: f32,
    /// Ramp time (s).
    #[serde(default)]
    pub ramp_s: f32,
}

/// A two-joint arm.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// Node-IDs of joint 1 and joint 2.
    pub joints: [u8; 2],
    /// Holding brakes (default true): while either joint's drive is not in Operation enabled,
    /// Quick stop active or Fault reaction active, both joints are held (q frozen, q' = 0), so
    /// the arm does not fall before the master enables it or after it disables it. Once both
    /// are powered again the brakes release and the dynamics run from rest.
    #[serde(default = "default_true")]
    pub brakes: bool,
    /// Load torque on the plant side (default `"none"`); see [`ArmDisturbance`].
    #[serde(default)]
    pub disturbance: ArmDisturbance,
}

impl ArmConfig {
    /// An arm on `joints` with every default (brakes on, no disturbance).
    pub fn new(joints: [u8; 2]) -> Self {
        ArmConfig {
            joints,
            brakes: true,
            disturbance: ArmDisturbance::None,
        }
    }
}

/// A test load torque on an arm's joints.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum ArmDisturbance {
    /// No load.
    #[default]
    None,
    /// The note's load `d_i = 2 + 3|e_i| + 6|e_i'|` (N m) against the paper's reference,
    /// [`control::arm::scenarios::disturbance_nm`]`(t, state)`, where `t` is the arm's
    /// reference clock: plant time since the SYNC at which both joints were first in
    /// Operation enabled, reset whenever the brakes engage again (both drives powered again
    /// restarts it at 0). The clock is the simulator's guess of when the master started the
    /// paper's pattern, off by a few ms at most (the master sees the state and starts its
    /// pattern a SYNC or two later); this is a test load, not a model of a real process.
    /// While the clock does not run (either drive not powered) there is no load.
    Paper,
}

fn default_iface() -> String {
    "vcan0".into()
}
fn default_cycle_us() -> u32 {
    1000
}
fn default_counts() -> u32 {
    1 << 17
}
fn default_gear() -> f64 {
    1.0
}
fn default_rated() -> f64 {
    2.0
}
fn default_temp() -> f64 {
    25.0
}
fn default_time_scale() -> f64 {
    1.0
}
fn default_true() -> bool {
    true
}

/// A configuration that cannot be simulated, with the key and the reason.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// TOML syntax or an unknown/mistyped key.
    #[error("{0}")]
    Parse(String),
    /// A value out of range.
    #[error("{key}: {reason}")]
    Invalid {
        /// The key.
        key: String,
        /// Why.
        reason: String,
    },
}

impl SimConfig {
    /// Parses `text`.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))
    }

    /// `n` independent axes, node-IDs 1..=n, every default.
    pub fn axes(n: u8) -> Self {
        SimConfig {
            iface: default_iface(),
            cycle_us: default_cycle_us(),
            clock: None,
            nodes: (1..=n).map(NodeConfig::axis).collect(),
            arms: Vec::new(),
            cutters: Vec::new(),
        }
    }
}

impl NodeConfig {
    /// An axis node with every default.
    pub fn axis(node_id: u8) -> Self {
        NodeConfig {
            node_id,
            kind: NodeKindConfig::Axis,
            name: None,
            encoder_counts_per_rev: default_counts(),
            gear_ratio: default_gear(),
            rated_torque_nm: default_rated(),
            start_position_rad: 0.0,
            load_torque_nm: 0.0,
            brake: false,
            lss_unconfigured: false,
            start_temperature_c: default_temp(),
            heater_load_pct: 0.0,
            time_scale: default_time_scale(),
            heater_model: HeaterModel::Nominal,
            faults: FaultConfig::default(),
            switches: SwitchConfig::default(),
            photo_eye: None,
        }
    }

    /// A heater node with every default.
    pub fn heater(node_id: u8) -> Self {
        NodeConfig {
            kind: NodeKindConfig::Heater,
            ..Self::axis(node_id)
        }
    }
}
