//! The process image: what the PLC commands and what it reads, shared between the control
//! cycle and the Modbus/TCP server without the server ever blocking the cycle.
//!
//! - Status flows from the cycle to readers through an [`ArcSwap`]: the cycle publishes a new
//!   snapshot with one atomic pointer swap, readers load the current one; neither waits.
//! - Commands flow from the server to the cycle through a mutex the cycle only ever
//!   `try_lock`s: a Modbus write takes the lock, validates the whole request on a copy and
//!   commits it at once, so the cycle sees every write whole (never half of a 32-bit value) or
//!   not yet; if the lock is busy at that instant, the cycle keeps its previous copy.
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use arc_swap::ArcSwap;

/// Bits of an axis' `condition_command` holding register.
pub mod condition_command_bits {
    /// Forget the friction baseline and learn a new one (rising edge).
    pub const RELEARN: u16 = 1 << 0;
    pub const ALL: u16 = 0x01;
}

/// Bits of `axisN.command` (holding register), set by the PLC.
pub mod command_bits {
    /// Keep the axis enabled (CiA 402 Operation enabled) while set.
    pub const ENABLE: u16 = 1 << 0;
    /// Rising edge: reset a drive or axis fault.
    pub const FAULT_RESET: u16 = 1 << 1;
    /// While set: quick stop (decelerate at the configured limit, then hold).
    pub const QUICK_STOP: u16 = 1 << 2;
    /// Rising edge: start a move to `target_position` with the given limits.
    pub const START_MOVE: u16 = 1 << 3;
    /// While set: stop the current move at the acceleration limit and hold.
    pub const HALT: u16 = 1 << 4;
    /// While set (and no move runs): jog in the positive direction at `jog_velocity`.
    pub const JOG_POSITIVE: u16 = 1 << 5;
    /// While set (and no move runs): jog in the negative direction at `jog_velocity`.
    pub const JOG_NEGATIVE: u16 = 1 << 6;
    /// Rising edge: gear in to the axis' virtual master at `gear_numerator / gear_denominator`
    /// (PLCopen MC_GearIn, velocity-synchronised inside the axis' limits); only on an axis
    /// with a `master`.
    pub const GEAR_IN: u16 = 1 << 7;
    /// Rising edge: gear out, ramping to a stop at the acceleration limit (MC_GearOut, MC_Stop).
    pub const GEAR_OUT: u16 = 1 << 8;
    /// Rising edge: home the axis with the drive's homing method (CiA 402 homing mode;
    /// PLCopen MC_Home); only on an axis with `homing`, enabled and with nothing running.
    pub const HOME: u16 = 1 << 9;
    /// Rising edge: cam in (PLCopen MC_CamIn) on `cam_table` of the axis' `cams`, with
    /// `cam_options`, the offsets, the scale, the engage position and the ramp-in; while a cam
    /// runs, the new one takes over at the running table's next cycle boundary. Only on an
    /// axis with `cams`.
    pub const CAM_IN: u16 = 1 << 10;
    /// Rising edge: cam out, ramping to a stop at the acceleration limit (MC_CamOut, MC_Stop);
    /// a cam in still waiting is dropped.
    pub const CAM_OUT: u16 = 1 << 11;
    /// Rising edge: shift the master as this axis sees it by `phase_shift` over
    /// `phase_distance` of the master's travel (PLCopen MC_Phasing); only while geared or on a
    /// cam, and not while a shift runs (`phasing`).
    pub const PHASE: u16 = 1 << 12;
    /// While set (only on an axis with `registration`): print-mark registration runs while
    /// the axis is geared in sync (see `crate::registration`); a rising edge clears its alarm
    /// and counters.
    pub const REGISTRATION: u16 = 1 << 13;
    /// Every defined bit.
    pub const ALL: u16 = 0x3FFF;
}

/// Bits of `axisN.cam_options` (holding register): how the next cam in lies on the master
/// and the slave (see `control::motion::cam_in`).
pub mod cam_option_bits {
    /// The table's master 0 is the master's position at the cam in plus `cam_master_offset`
    /// (a table switch: the boundary it takes effect at); clear: at `cam_master_offset`
    /// (and every master period from there for a periodic table).
    pub const MASTER_RELATIVE: u16 = 1 << 0;
    /// The slave's positions are relative to where it is when the cam starts (plus
    /// `cam_slave_offset`); clear: absolute (`cam_slave_offset` plus the table's position,
    /// modulo the period on a modulo axis), reached by the ramp-in.
    pub const SLAVE_RELATIVE: u16 = 1 << 1;
    /// Start when the table's master coordinate reaches `cam_engage_position`; clear: at once.
    pub const ENGAGE_AT: u16 = 1 << 2;
    /// Every defined bit.
    pub const ALL: u16 = 0x7;
}

/// Bits of `axisN.status` (input register), set by the gateway.
pub mod status_bits {
    /// The drive is in Operation enabled and the loop is closed.
    pub const ENABLED: u16 = 1 << 0;
    /// At the target: no motion generator runs (the move's profile is finished; no jog, no
    /// stop ramp), and |actual - target| has been within `settling.position_window_rad` and
    /// |velocity| within `settling.standstill_velocity_rad_s` for
    /// `settling.position_window_ms`. Never after a stop or a disable that cut a move or jog
    /// short, until the next move or jog (the target is then the move's, or where a jog
    /// ended, or where the axis was enabled).
    pub const IN_POSITION: u16 = 1 << 1;
    /// A motion generator runs: a move, a jog, a stop ramp or the demo pattern.
    pub const MOVING: u16 = 1 << 2;
    /// The axis or its drive is faulted (see `fault_code`).
    pub const FAULT: u16 = 1 << 3;
    /// A warning is active (for example a following error above half its limit).
    pub const WARNING: u16 = 1 << 4;
    /// The drive is online: booted, configured and its heartbeat seen.
    pub const BUS_OK: u16 = 1 << 5;
    /// The PLC has taken control (a write was seen); before that the demo pattern may run.
    pub const PLC_CONTROL: u16 = 1 << 6;
    /// A quick stop is active.
    pub const QUICK_STOP_ACTIVE: u16 = 1 << 7;
    /// No motion generator runs and |velocity actual| has been within
    /// `settling.standstill_velocity_rad_s` for `settling.position_window_ms`.
    pub const STANDSTILL: u16 = 1 << 8;
    /// The PLC's halt is set.
    pub const HALT_ACTIVE: u16 = 1 << 9;
    /// Geared to the master: synchronising or in sync (MC_GearIn Busy or InGear).
    pub const COUPLED: u16 = 1 << 10;
    /// In sync: the axis follows master x ratio at a fixed offset (MC_GearIn InGear).
    pub const IN_SYNC: u16 = 1 << 11;
    /// The drive reported homing attained since it last booted: positions are those of the
    /// home (`homing.offset_rad` there). Only on an axis with `homing`.
    pub const HOMED: u16 = 1 << 12;
    /// Homing runs: from the home command until the drive is back in its cyclic mode.
    pub const HOMING: u16 = 1 << 13;
    /// A cam in is taken and waits: for the master to reach the engage position, or for the
    /// running table's cycle boundary (a switch).
    pub const CAM_WAITING: u16 = 1 << 14;
    /// A single cam table ran to its end: the axis holds the table's end (MC_CamIn
    /// EndOfProfile); until the next cam in, move, jog, gear in or stop.
    pub const CAM_ENDED: u16 = 1 << 15;
}

/// Bits of `groupN.command` (holding register), set by the PLC.
pub mod group_command_bits {
    /// Keep both joints enabled while set.
    pub const ENABLE: u16 = 1 << 0;
    /// Rising edge: reset the faults of both joints.
    pub const FAULT_RESET: u16 = 1 << 1;
    /// While set: stop both joints (ramp the joint-space reference to rest) and hold.
    pub const QUICK_STOP: u16 = 1 << 2;
    /// Rising edge: start the joint-space move to both targets, arriving together.
    pub const START_MOVE: u16 = 1 << 3;
    /// While set: stop the move (both joints) and hold.
    pub const HALT: u16 = 1 << 4;
    /// While set: track the reference pattern (the paper's test trajectory,
    /// `q1 = 1 + 0.2 sin(pi t / 2)`, `q2 = 1 - 0.2 cos(pi t / 2)` rad, from the moment it is set).
    pub const PATTERN: u16 = 1 << 5;
    /// Every defined bit.
    pub const ALL: u16 = 0x3F;
}

/// Bits of `groupN.status` (input register).
pub mod group_status_bits {
    /// Both joints are in Operation enabled and the group controller commands them.
    pub const ENABLED: u16 = 1 << 0;
    /// No motion runs and both joints are in position by the axis rule (their own windows and
    /// times) at the group's target; never after a stop or a disable that cut a move or the
    /// pattern short, until the next move.
    pub const IN_POSITION: u16 = 1 << 1;
    /// A move, a stop ramp or the pattern is running.
    pub const MOVING: u16 = 1 << 2;
    /// A joint is faulted: both were stopped (see `fault_code` and `fault_joint`).
    pub const FAULT: u16 = 1 << 3;
    /// A tracking error above half a joint's following-error limit.
    pub const WARNING: u16 = 1 << 4;
    /// Both joints' drives are online.
    pub const BUS_OK: u16 = 1 << 5;
    /// The PLC has written a group command.
    pub const PLC_CONTROL: u16 = 1 << 6;
    /// The reference pattern is running.
    pub const PATTERN: u16 = 1 << 7;
    /// No motion runs and both joints are at standstill (the axis rule).
    pub const STANDSTILL: u16 = 1 << 8;
    /// The PLC's halt is set.
    pub const HALT_ACTIVE: u16 = 1 << 9;
    /// A quick stop is active (the PLC's, or the PLC watchdog's).
    pub const QUICK_STOP_ACTIVE: u16 = 1 << 10;
}

/// Bits of `heaterN.command`.
pub mod heater_command_bits {
    /// Regulate to the setpoint while set; power 0 otherwise.
    pub const ENABLE: u16 = 1 << 0;
    /// Rising edge: acknowledge the alarms whose cause is gone.
    pub const ALARM_RESET: u16 = 1 << 1;
    pub const ALL: u16 = 0x03;
}

/// Bits of `heaterN.status`.
pub mod heater_status_bits {
    /// Enabled and regulating (no alarm).
    pub const REGULATING: u16 = 1 << 0;
    /// Within 2 % of the span from ambient to the setpoint.
    pub const AT_SETPOINT: u16 = 1 << 1;
    /// An alarm is active (see `alarms`): the output is 0 %.
    pub const ALARM: u16 = 1 << 2;
    /// The node is online.
    pub const BUS_OK: u16 = 1 << 3;
    /// The PLC has written a heater command.
    pub const PLC_CONTROL: u16 = 1 << 4;
}

/// Bits of `heaterN.alarms`: each latches until an alarm reset once its cause is gone.
pub mod heater_alarm_bits {
    /// The temperature exceeded `over_temperature_c`.
    pub const OVER_TEMPERATURE: u16 = 1 << 0;
    /// The reading is outside the sensor range, or the node reported a sensor EMCY (73xxh).
    pub const SENSOR_FAULT: u16 = 1 << 1;
    /// The node reported an output current fault (EMCY 23xxh): heater open circuit.
    pub const OPEN_CIRCUIT: u16 = 1 << 2;
    /// The node's heartbeat or temperature TPDOs stopped.
    pub const COMMUNICATION: u16 = 1 << 3;
    /// The node could not be booted (see the log).
    pub const BOOT_FAILED: u16 = 1 << 4;
    /// The node rebooted while running.
    pub const REBOOTED: u16 = 1 << 5;
    /// The node lacks the objects that switch its output off when the gateway stops (1016h,
    /// 6443h, 6444h) and the configuration does not allow it to run unsupervised; no reset
    /// clears it.
    pub const UNSUPERVISED: u16 = 1 << 6;
}

/// Bits of `masterN.command` (holding register), set by the PLC.
pub mod master_command_bits {
    /// Rising edge: start, ramping to `ppm` (MC_MoveVelocity on the virtual axis); refused
    /// while a stop or quick stop is under way or the quick stop bit is set.
    pub const START: u16 = 1 << 0;
    /// Rising edge: ramp to standstill at the configured acceleration (MC_Stop).
    pub const STOP: u16 = 1 << 1;
    /// While set: ramp to standstill at the quick-stop deceleration, and refuse a start.
    pub const QUICK_STOP: u16 = 1 << 2;
    pub const ALL: u16 = 0x07;
}

/// The values of `masterN.state`, from `control::motion::master::MasterStatus`.
pub const MASTER_STATE_NAMES: [&str; 6] = [
    "standstill",
    "accelerating",
    "at velocity",
    "decelerating",
    "stopping",
    "quick stopping",
];

/// What the PLC commands for one virtual master.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MasterCommand {
    pub command: u16,
    /// Target rate [products/min], 0 to the master's `max_ppm`.
    pub ppm: f64,
    /// Counted rising edges of START and STOP (see [`AxisCommand::start_edges`]).
    pub start_edges: u32,
    pub stop_edges: u32,
    /// The PLC has written this block (see [`AxisCommand::plc`]).
    pub plc: bool,
}

/// What the PLC reads of one virtual master.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MasterStatus {
    /// [`MASTER_STATE_NAMES`] index.
    pub state: u16,
    /// Velocity [products/min].
    pub velocity_ppm: f64,
    /// Products since the start (whole pitches run).
    pub products: i64,
    /// Position within the current product [master units, 0 to below the pitch].
    pub position: f64,
}

/// What the PLC commands for one arm group (each joint in its axis' user units).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GroupCommand {
    pub command: u16,
    /// 0 = ct_rbf, 1 = ct.
    pub controller: u16,
    pub target_position: [f64; 2],
    /// Limits per joint; 0 means the joint's configured limit.
    pub velocity_limit: [f64; 2],
    pub acceleration_limit: [f64; 2],
    pub jerk_limit: [f64; 2],
    /// Counted rising edges (see [`AxisCommand`]).
    pub start_edges: u32,
    pub reset_edges: u32,
    /// The PLC has written this block (see [`AxisCommand::plc`]).
    pub plc: bool,
}

/// What the PLC reads of one arm group.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GroupStatus {
    pub status: u16,
    /// The first joint fault (the joint's fault code), 0 if none.
    pub fault_code: u16,
    /// Which joint faulted first: 0 none, 1 or 2.
    pub fault_joint: u16,
    /// Reference minus actual per joint [user units].
    pub tracking_error: [f64; 2],
    /// RMS of the tracking error since the current motion started [user units].
    pub tracking_rms: [f64; 2],
    /// Frobenius norm of the RBF weights.
    pub weight_norm: f64,
    /// Joint torques commanded and the network's part of them [N m].
    pub torque: [f64; 2],
    pub torque_rbf: [f64; 2],
    /// Time since the current motion (move, pattern, hold after enabling) started [s].
    pub motion_time_s: f64,
    /// Time the group controller took in the last cycle [us].
    pub compute_time_us: f64,
}

/// What the PLC commands for one heater.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeaterCommand {
    pub command: u16,
    /// 0 = fuzzy_nn_pid, 1 = pid; taken while disabled.
    pub controller: u16,
    pub setpoint_c: f64,
    pub reset_edges: u32,
    /// The PLC has written this block (see [`AxisCommand::plc`]).
    pub plc: bool,
}

/// What the PLC reads of one heater.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeaterStatus {
    pub status: u16,
    pub alarms: u16,
    pub temperature_c: f64,
    pub power_pct: f64,
    /// Gains in use [% per K], [% per K s], [% s per K].
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// Setpoint in use [degC] (0 while disabled).
    pub setpoint_c: f64,
    /// Last EMCY error code of the node (0 after its error reset).
    pub emcy_code: u16,
}

/// The values of [`AxisCommand::move_direction`], in register order.
pub const MOVE_DIRECTIONS: [control::motion::modulo::Direction; 3] = [
    control::motion::modulo::Direction::Shortest,
    control::motion::modulo::Direction::Positive,
    control::motion::modulo::Direction::Negative,
];

/// What the PLC commands for one axis (load side, user units as configured).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisCommand {
    pub command: u16,
    /// 0 = ii, 1 = pid_ff, 2 = pid.
    pub controller: u16,
    /// Target position [user units].
    pub target_position: f64,
    /// Move limits [user units/s, /s^2, /s^3]; 0 means the configured limit.
    pub velocity_limit: f64,
    pub acceleration_limit: f64,
    pub jerk_limit: f64,
    /// Jog speed [user units/s].
    pub jog_velocity: f64,
    /// Which way a move goes round on a modulo axis: 0 shortest, 1 positive, 2 negative
    /// ([`MOVE_DIRECTIONS`]); 0 on any other axis.
    pub move_direction: u16,
    /// Gear ratio of the next gear in: slave user units per master unit is
    /// `gear_numerator / gear_denominator` (neither 0).
    pub gear_numerator: i32,
    pub gear_denominator: u16,
    /// Rising edges of START_MOVE and FAULT_RESET written by the PLC, counted: a PLC that sets
    /// and clears the bit between two cycles still starts its move (the cycle sees the count
    /// change even when it never sees the bit set). Not in the register map.
    pub start_edges: u32,
    pub reset_edges: u32,
    /// Rising edges of GEAR_IN and GEAR_OUT, counted as `start_edges` are. Not in the map.
    pub gear_in_edges: u32,
    pub gear_out_edges: u32,
    /// Rising edges of HOME, counted as `start_edges` are. Not in the map.
    pub home_edges: u32,
    /// The next cam in: which of the axis' `cams` (0-based), [`cam_option_bits`], the master
    /// offset [master units], the slave offset [user units], the slave scale (0: 1, as until
    /// written), the engage position [master units, in the table] and the ramp-in distance
    /// [master units; 0: one master period of the table].
    pub cam_table: u16,
    pub cam_options: u16,
    pub cam_master_offset: f64,
    pub cam_slave_offset: f64,
    pub cam_slave_scale: f64,
    pub cam_engage_position: f64,
    pub cam_ramp_in: f64,
    /// Rising edges of CAM_IN and CAM_OUT, counted as `start_edges` are. Not in the map.
    pub cam_in_edges: u32,
    pub cam_out_edges: u32,
    /// The next phase shift [master units; positive: the axis ahead] and the master distance
    /// it is applied over [master units, above 0].
    pub phase_shift: f64,
    pub phase_distance: f64,
    /// Rising edges of PHASE, counted as `start_edges` are. Not in the map.
    pub phase_edges: u32,
    /// Rising edges of REGISTRATION, counted as `start_edges` are. Not in the map.
    pub registration_edges: u32,
    /// Condition monitoring commands: bit 0 relearn the friction baseline (rising edge).
    pub condition_command: u16,
    /// Rising edges of its bit 0, counted as `start_edges` are. Not in the register map.
    pub relearn_edges: u32,
    /// The PLC has written this block: from then on the PLC commands it (it leaves the demo
    /// pattern, if it ran one). Each block is taken on its own: the others keep running as
    /// they were. Set by the first accepted write of any of its registers.
    pub plc: bool,
}

/// Everything the PLC commands.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CommandImage {
    /// Any change of this counter feeds the gateway's PLC watchdog.
    pub watchdog: u16,
    pub axes: Vec<AxisCommand>,
    pub groups: Vec<GroupCommand>,
    pub heaters: Vec<HeaterCommand>,
    pub masters: Vec<MasterCommand>,
}

impl CommandImage {
    /// Becomes a copy of `other` in the buffers it has (no allocation once they are as long).
    pub fn copy_from(&mut self, other: &Self) {
        let Self {
            watchdog,
            axes,
            groups,
            heaters,
            masters,
        } = other;
        self.watchdog = *watchdog;
        self.axes.clone_from(axes);
        self.groups.clone_from(groups);
        self.heaters.clone_from(heaters);
        self.masters.clone_from(masters);
    }
}

/// What the PLC reads of one axis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisStatus {
    pub status: u16,
    /// CiA 402 state (see the register map's description).
    pub drive_state: u16,
    /// Last fault: the EMCY error code of the drive, or a gateway code.
    pub fault_code: u16,
    /// [user units], [user units/s], [user units]
    pub actual_position: f64,
    pub actual_velocity: f64,
    pub following_error: f64,
    /// Torque command and its parts [N m, load side].
    pub torque_command: f64,
    pub torque_feedback: f64,
    pub torque_feedforward: f64,
    pub torque_friction: f64,
    /// Friction estimates (sigma0 [N m/rad], sigma1, sigma2 [N m s/rad]).
    pub sigma0_estimate: f64,
    pub sigma1_estimate: f64,
    pub sigma2_estimate: f64,
    /// Time the axis' step (motion, controller, checks) took in the last cycle [us].
    pub compute_time_us: f64,
    /// Condition monitoring of its friction (`control::condition`): the condition's code (0
    /// learning, 1 normal, 2 warning, 3 alarm; 0 too when it is off), the sliding level's
    /// drift from the baseline [%], the sliding level of the last window and the baseline's
    /// [N m] and the baseline's viscous slope [N m s/rad] (0 while none).
    pub friction_condition: u16,
    pub friction_drift_pct: f64,
    pub friction_sliding_nm: f64,
    pub friction_baseline_nm: f64,
    pub friction_baseline_viscous: f64,
    /// The cam running (or, with none running, waiting): 1 + its index in the axis' `cams`
    /// (the `cam_table` it was taken with), 0 for none (so a default status shows none); and
    /// the running table's master coordinate [master units] (0 with none).
    pub cam_active: u16,
    pub cam_master_position: f64,
    /// The phase the axis sees its master at [master units]: the shifts since it coupled,
    /// and whether one is being applied.
    pub phase_offset: f64,
    pub phasing: bool,
    /// Print-mark registration (`crate::registration::View`): its bits, the last mark's
    /// error and the last correction [master units], and its counts since bit 13 rose.
    pub registration: u16,
    pub registration_error: f64,
    pub registration_correction: f64,
    pub marks_accepted: u32,
    pub marks_missed: u32,
    pub marks_ignored: u32,
}

/// What the PLC reads of the gateway.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GatewayStatus {
    pub cycle_counter: u32,
    /// Wake-up lateness of the cycle, worst over the last status interval [us].
    pub cycle_jitter_us: f64,
    /// Time the last cycle's computation took [us].
    pub compute_time_us: f64,
    /// Worst-case planned load per bus [fraction].
    pub bus_load: Vec<f64>,
    /// The last watchdog value the gateway saw, and whether it has expired.
    pub watchdog_echo: u16,
    pub watchdog_expired: bool,
    /// Expiries of the PLC watchdog (of bus 0's runner, like `watchdog_expired`) since the
    /// start.
    pub watchdog_expiries: u64,
    /// Timing of each bus' cycle, in configuration order (published every
    /// [`crate::runner::STATS_EVERY`] cycles by that bus' runner).
    pub bus_timing: Vec<BusTiming>,
    /// The health of each bus' interface, in configuration order (published every cycle).
    pub bus_health: Vec<BusHealth>,
    /// Each bus' cycles since the start, in configuration order, published every cycle (the
    /// systemd watchdog's evidence that the bus thread runs; `bus_timing` has the count its
    /// figures cover).
    pub bus_cycles: Vec<u64>,
    /// The last events (faults, resets, alarms, takeovers, watchdog, bus faults).
    pub history: crate::history::History,
    /// The error history (1003h) of the drive that sent the last EMCY, as read by SDO.
    pub drive_errors: DriveErrors,
}

/// A drive's own error history (1003h), read after its EMCY: the record the PLC reads beside
/// the event history.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveErrors {
    /// Unix time of the read [s] (0: none yet).
    pub time_s: u32,
    /// Whose: `kind << 8 | index` as in an event's source (kind 1, an axis).
    pub source: u16,
    /// The number of errors the drive reported (1003h sub 0).
    pub reported: u16,
    /// Entries read, newest first (the rest 0).
    pub entries: [u32; crate::engine::DRIVE_ERRORS_READ as usize],
    /// The SDO abort code that stopped the read short (0: complete).
    pub abort_code: u32,
}

/// Values of the per-bus `state` register.
pub mod bus_state {
    /// The interface works.
    pub const OK: u16 = 0;
    /// The interface failed (see `last_error`); nothing is sent on it, it is being reopened.
    pub const FAULTED: u16 = 1;
    /// The interface is back and its drives are being booted again.
    pub const RECOVERING: u16 = 2;
    /// The interface could not be opened at start (see `last_error`); retried like a fault.
    pub const NOT_OPENED: u16 = 3;

    /// The state in words (`linegate status`).
    pub fn name(state: u16) -> &'static str {
        match state {
            OK => "ok",
            FAULTED => "faulted",
            RECOVERING => "recovering",
            NOT_OPENED => "not opened",
            _ => "unknown",
        }
    }
}

/// Values of the per-bus `last_error` register: the cause of the last bus fault.
pub mod bus_error {
    pub const NONE: u16 = 0;
    /// The interface is down (ENETDOWN; `ip link set ... down`, or the driver stopped it).
    pub const INTERFACE_DOWN: u16 = 1;
    /// The interface is gone (ENODEV/ENXIO: a USB adapter unplugged, the module unloaded).
    pub const INTERFACE_GONE: u16 = 2;
    /// The transmit queue stayed full (ENOBUFS or EAGAIN) for [`crate::bus_link::TX_STALL`]:
    /// nothing on the bus acknowledges (cable, termination, every drive unpowered).
    pub const TX_QUEUE_FULL: u16 = 3;
    /// The CAN controller reported bus-off.
    pub const BUS_OFF: u16 = 4;
    /// The CAN controller reported error passive.
    pub const ERROR_PASSIVE: u16 = 5;
    /// Any other error of the interface (the errno is in `last_errno` and the log).
    pub const IO_ERROR: u16 = 6;

    /// The name of a cause, for the log and the register map.
    pub fn name(code: u16) -> &'static str {
        match code {
            NONE => "none",
            INTERFACE_DOWN => "interface down",
            INTERFACE_GONE => "interface gone",
            TX_QUEUE_FULL => "transmit queue full",
            BUS_OFF => "bus-off",
            ERROR_PASSIVE => "error passive",
            _ => "I/O error",
        }
    }
}

/// The health of one bus' interface.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BusHealth {
    /// A [`bus_state`] value.
    pub state: u16,
    /// The [`bus_error`] cause of the last fault, and its errno (0 when none).
    pub last_error: u16,
    pub last_errno: u16,
    /// Bus faults since the start.
    pub faults: u64,
    /// When the last fault happened (Unix time, seconds; 0 before the first).
    pub fault_time_unix_s: u64,
    /// Sends that found the transmit queue full and were tried again, since the start.
    pub tx_retries: u64,
    /// Frames given up after the cycle's budget for retries was spent, since the start.
    pub tx_dropped: u64,
    /// The controller's transmit and receive error counters, where its driver reports them.
    pub tx_error_counter: u16,
    pub rx_error_counter: u16,
    /// Attempts to open the interface again after a fault, since the start.
    pub reopen_attempts: u64,
    /// Frames sent and received, and their bits on the wire (worst-case stuffing), since the
    /// start.
    pub frames_tx: u64,
    pub frames_rx: u64,
    pub bits: u64,
    /// Load of the bus over the last [`crate::runner::STATS_EVERY`] cycles, measured from the
    /// frames sent and received [fraction of the bit rate; 0 when the bit rate is unknown].
    pub load_measured: f64,
}

/// Buckets of the coarse timing histograms of [`BusTiming`].
pub const TIMING_BUCKETS: usize = 16;

/// The coarse, log-spaced bucket of a duration of `us` microseconds: bucket 0 counts
/// `[0, 1)` us, bucket `k` (1 to 14) counts `[2^(k-1), 2^k)` us, bucket 15 counts 16384 us and
/// more. So the edges are 1, 2, 4, ..., 16384 us: a 1 ms cycle's lateness of a few us lands in
/// buckets 1 to 4, a missed period in 11 (1024 to 2047 us) or above.
pub fn timing_bucket(us: u64) -> usize {
    if us == 0 {
        0
    } else {
        (64 - us.leading_zeros() as usize).min(TIMING_BUCKETS - 1)
    }
}

/// Buckets above the coarse histograms' open top bucket (which counts 16384 us and more), for
/// the metrics endpoint: `[16384, 32768)`, `[32768, 65536)` and `[65536, 131072)` us, so a
/// scrape resolves lateness up to 131 ms (past the 100 ms the metrics promise).
pub const TIMING_TAIL_BUCKETS: usize = 3;

/// The tail bucket of a duration of `us` microseconds, if it is one (see
/// [`TIMING_TAIL_BUCKETS`]); `None` below 16384 us and from 131072 us on.
pub fn timing_tail_bucket(us: u64) -> Option<usize> {
    match us {
        16_384..=32_767 => Some(0),
        32_768..=65_535 => Some(1),
        65_536..=131_071 => Some(2),
        _ => None,
    }
}

/// The lower edge of coarse bucket `k` in microseconds (0 for bucket 0).
pub fn timing_bucket_low_us(k: usize) -> u64 {
    if k == 0 {
        0
    } else {
        1 << (k - 1)
    }
}

/// Percentiles of a duration over a window [us].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TimingFigures {
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

/// What the PLC reads of one bus' cycle timing.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BusTiming {
    /// Cycles run since the start.
    pub cycles: u64,
    /// Position TPDOs that missed their cycle, since the start.
    pub late_tpdos: u64,
    /// Deadlines skipped because a wake-up was later than a whole period, since the start.
    pub missed_deadlines: u64,
    /// Cycles the window figures below cover (the window restarts every
    /// [`crate::runner::STATS_WINDOW`] cycles).
    pub window_cycles: u64,
    /// Wake-up lateness against the absolute deadline over the window.
    pub lateness: TimingFigures,
    /// Compute time (every axis' controller and the RPDOs) over the window.
    pub compute: TimingFigures,
    /// Coarse histograms since the start (see [`timing_bucket`] for the edges); the counts
    /// wrap at 2^32 on the wire. A client gets the histogram of any window of its choice by
    /// subtracting two readings.
    pub lateness_hist: [u64; TIMING_BUCKETS],
    pub compute_hist: [u64; TIMING_BUCKETS],
    /// The part of the top coarse bucket in each of the [`TIMING_TAIL_BUCKETS`] (not in the
    /// register map; for the metrics endpoint), since the start.
    pub lateness_tail: [u64; TIMING_TAIL_BUCKETS],
    pub compute_tail: [u64; TIMING_TAIL_BUCKETS],
    /// Sums of the durations the histograms counted, in whole microseconds as they were
    /// bucketed, since the start (the `_sum` of the metrics' histograms).
    pub lateness_sum_us: u64,
    pub compute_sum_us: u64,
}

/// A consistent snapshot of all status, published by the cycle.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StatusSnapshot {
    pub gateway: GatewayStatus,
    pub axes: Vec<AxisStatus>,
    pub groups: Vec<GroupStatus>,
    pub heaters: Vec<HeaterStatus>,
    pub masters: Vec<MasterStatus>,
}

impl StatusSnapshot {
    /// Becomes a copy of `other` in the buffers it has (no allocation once they are as long).
    /// Every field is named, so a new one cannot be forgotten here.
    pub fn copy_from(&mut self, other: &Self) {
        let Self {
            gateway,
            axes,
            groups,
            heaters,
            masters,
        } = other;
        let GatewayStatus {
            cycle_counter,
            cycle_jitter_us,
            compute_time_us,
            bus_load,
            watchdog_echo,
            watchdog_expired,
            watchdog_expiries,
            bus_timing,
            bus_health,
            bus_cycles,
            history,
            drive_errors,
        } = gateway;
        let g = &mut self.gateway;
        g.cycle_counter = *cycle_counter;
        g.cycle_jitter_us = *cycle_jitter_us;
        g.compute_time_us = *compute_time_us;
        g.bus_load.clone_from(bus_load);
        g.watchdog_echo = *watchdog_echo;
        g.watchdog_expired = *watchdog_expired;
        g.watchdog_expiries = *watchdog_expiries;
        g.bus_timing.clone_from(bus_timing);
        g.bus_health.clone_from(bus_health);
        g.bus_cycles.clone_from(bus_cycles);
        g.history = *history;
        g.drive_errors = *drive_errors;
        self.axes.clone_from(axes);
        self.groups.clone_from(groups);
        self.heaters.clone_from(heaters);
        self.masters.clone_from(masters);
    }
}

/// Snapshots a bus runner publishes into, kept across cycles so that publishing allocates
/// nothing: the one it replaced goes back here, and is written again once no reader (a Modbus
/// request, the metrics) holds it any more.
#[derive(Debug)]
pub struct StatusSpares {
    spares: Vec<Arc<StatusSnapshot>>,
    allocated: u64,
}

/// Snapshots kept per runner besides the current one: each covers a reader (a Modbus request,
/// the metrics) that still holds an older snapshot while the runner publishes again.
const STATUS_SPARES: usize = 4;

impl StatusSpares {
    /// Spares for publishing into `image`, allocated now (before the first cycle), as copies of
    /// its current status so they have its size.
    pub fn new(image: &ProcessImage) -> Self {
        let current = image.status();
        Self {
            spares: (0..STATUS_SPARES)
                .map(|_| Arc::new((*current).clone()))
                .collect(),
            allocated: 0,
        }
    }

    /// Snapshots allocated in the cycle because readers held every spare.
    pub fn allocated(&self) -> u64 {
        self.allocated
    }

    /// A snapshot nobody else holds, a copy of `current`.
    fn take(&mut self, current: &StatusSnapshot) -> Arc<StatusSnapshot> {
        let free = self
            .spares
            .iter_mut()
            .position(|a| Arc::get_mut(a).is_some());
        match free {
            Some(i) => {
                let mut a = self.spares.swap_remove(i);
                if let Some(s) = Arc::get_mut(&mut a) {
                    s.copy_from(current);
                }
                a
            }
            None => {
                self.allocated += 1;
                Arc::new(current.clone())
            }
        }
    }

    /// Keeps `a` for a later cycle, if there is room.
    fn give(&mut self, a: Arc<StatusSnapshot>) {
        if self.spares.len() < STATUS_SPARES {
            self.spares.push(a);
        }
    }
}

/// The shared process image.
#[derive(Debug)]
pub struct ProcessImage {
    status: ArcSwap<StatusSnapshot>,
    commands: Mutex<CommandImage>,
    /// Bumped on every committed write; lets the cycle skip the lock when nothing changed.
    command_seq: AtomicU64,
    /// The PLC link (see [`PlcConnection`]): the connection holding control (the last one
    /// that committed a write; 0: none), how many times such a connection closed, and the
    /// next connection's id.
    controller: AtomicU64,
    controller_lost: AtomicU64,
    next_connection: AtomicU64,
    /// The peers of the connection holding (or that last held) control and of the last one
    /// lost, for the watchdog's log lines (see [`ProcessImage::plc_peers`]).
    peers: Mutex<PlcPeers>,
    /// Per axis: relearns of its friction baseline asked for by maintenance (a Sparkplug
    /// host, `sparkplug.commands`) rather than the PLC; each bus runner hands them to its
    /// axes every cycle.
    relearn_requests: Vec<AtomicU32>,
}

/// The addresses of the PLC link's connections, when the server knows them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PlcPeers {
    /// The connection that last took control (it may have closed since).
    pub controller: Option<SocketAddr>,
    /// The last connection that closed while it held control.
    pub lost: Option<SocketAddr>,
}

/// One Modbus connection as a possible PLC: the connection that last committed a write holds
/// control; when it closes (this is dropped) while it still holds control, the PLC is lost,
/// counted in [`ProcessImage::controller_lost`], which the PLC watchdog takes as an expiry
/// (see [`crate::watchdog`]).
#[derive(Debug)]
pub struct PlcConnection {
    image: Arc<ProcessImage>,
    id: u64,
    peer: Option<SocketAddr>,
}

impl PlcConnection {
    /// This connection committed a write: it now holds control.
    pub fn wrote(&self) {
        let img = &self.image;
        if img.controller.swap(self.id, Ordering::AcqRel) != self.id {
            // Taking control: the peer is recorded by the connection still holding control
            // once under the lock (two connections taking it at once: the later one's).
            let mut peers = img.lock_peers();
            if img.controller.load(Ordering::Acquire) == self.id {
                peers.controller = self.peer;
            }
        }
    }
}

impl Drop for PlcConnection {
    fn drop(&mut self) {
        let img = &self.image;
        if img
            .controller
            .compare_exchange(self.id, 0, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
        {
            // Before the count: whoever sees the count change finds this peer.
            img.lock_peers().lost = self.peer;
            img.controller_lost.fetch_add(1, Ordering::AcqRel);
        }
    }
}

impl ProcessImage {
    /// An image for `axes` axes and `buses` buses, all zero.
    pub fn new(axes: usize, buses: usize) -> Arc<Self> {
        Self::with_units(axes, 0, 0, buses)
    }

    /// An image for `axes` axes, `groups` arm groups, `heaters` heaters and `buses` buses.
    pub fn with_units(axes: usize, groups: usize, heaters: usize, buses: usize) -> Arc<Self> {
        Self::with_masters(axes, groups, heaters, 0, buses)
    }

    /// An image for `axes` axes, `groups` arm groups, `heaters` heaters, `masters` virtual
    /// masters and `buses` buses.
    pub fn with_masters(
        axes: usize,
        groups: usize,
        heaters: usize,
        masters: usize,
        buses: usize,
    ) -> Arc<Self> {
        let status = StatusSnapshot {
            gateway: GatewayStatus {
                bus_load: vec![0.0; buses],
                bus_timing: vec![BusTiming::default(); buses],
                bus_health: vec![BusHealth::default(); buses],
                bus_cycles: vec![0; buses],
                ..Default::default()
            },
            axes: vec![AxisStatus::default(); axes],
            groups: vec![GroupStatus::default(); groups],
            heaters: vec![HeaterStatus::default(); heaters],
            masters: vec![MasterStatus::default(); masters],
        };
        Arc::new(Self {
            status: ArcSwap::from_pointee(status),
            commands: Mutex::new(CommandImage {
                watchdog: 0,
                axes: vec![AxisCommand::default(); axes],
                groups: vec![GroupCommand::default(); groups],
                heaters: vec![HeaterCommand::default(); heaters],
                masters: vec![MasterCommand::default(); masters],
            }),
            command_seq: AtomicU64::new(0),
            controller: AtomicU64::new(0),
            controller_lost: AtomicU64::new(0),
            next_connection: AtomicU64::new(1),
            peers: Mutex::new(PlcPeers::default()),
            relearn_requests: (0..axes).map(|_| AtomicU32::new(0)).collect(),
        })
    }

    /// Maintenance asks axis `axis` (its index in the image) to forget its friction baseline
    /// and learn a new one, as the PLC's relearn command does; false if there is no such axis.
    pub fn request_relearn(&self, axis: usize) -> bool {
        match self.relearn_requests.get(axis) {
            Some(n) => {
                n.fetch_add(1, Ordering::AcqRel);
                true
            }
            None => false,
        }
    }

    /// How many relearns maintenance has asked of axis `axis` (never waits).
    pub fn relearn_requests(&self, axis: usize) -> u32 {
        self.relearn_requests
            .get(axis)
            .map_or(0, |n| n.load(Ordering::Acquire))
    }

    /// A new connection of the Modbus server, from `peer` if known (see [`PlcConnection`]).
    pub fn plc_connection(self: &Arc<Self>, peer: Option<SocketAddr>) -> PlcConnection {
        PlcConnection {
            image: self.clone(),
            id: self.next_connection.fetch_add(1, Ordering::Relaxed),
            peer,
        }
    }

    /// The peers of the PLC link (never waits: all unknown if the server is updating them at
    /// this instant). For log lines, not for every cycle.
    pub fn plc_peers(&self) -> PlcPeers {
        self.peers.try_lock().map(|p| *p).unwrap_or_default()
    }

    fn lock_peers(&self) -> std::sync::MutexGuard<'_, PlcPeers> {
        self.peers.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// How many times the connection holding control closed (never waits).
    pub fn controller_lost(&self) -> u64 {
        self.controller_lost.load(Ordering::Acquire)
    }

    /// The current status snapshot (never waits).
    pub fn status(&self) -> Arc<StatusSnapshot> {
        self.status.load_full()
    }

    /// Publishes a new status snapshot (never waits).
    pub fn publish(&self, snapshot: StatusSnapshot) {
        self.status.store(Arc::new(snapshot));
    }

    /// Changes part of the status with `edit` (several bus runners each own a slice of the
    /// axes); lock-free, retried if another runner published meanwhile.
    pub fn update_status(&self, edit: impl Fn(&mut StatusSnapshot)) {
        self.status.rcu(|old| {
            let mut s = (**old).clone();
            edit(&mut s);
            s
        });
    }

    /// [`update_status`](Self::update_status) without an allocation: the new snapshot is one of
    /// `spares` (the bus runner's, every cycle). Lock-free too: if another runner published
    /// between the read and the swap, it is done again on the newer snapshot.
    pub fn update_status_into(
        &self,
        spares: &mut StatusSpares,
        edit: impl Fn(&mut StatusSnapshot),
    ) {
        loop {
            let current = self.status.load_full();
            let mut next = spares.take(&current);
            if let Some(s) = Arc::get_mut(&mut next) {
                edit(s);
            } else {
                // Not reached: a spare is taken only when nobody else holds it.
                let mut s = (*next).clone();
                edit(&mut s);
                next = Arc::new(s);
            }
            let previous = self.status.compare_and_swap(&current, next.clone());
            if Arc::ptr_eq(&previous, &current) {
                drop(previous);
                drop(next);
                spares.give(current);
                return;
            }
            drop(previous);
            // Lost the race: `next` is ours alone again once the failed swap let go of it.
            spares.give(next);
        }
    }

    /// Whether the PLC has written anything yet.
    pub fn plc_has_written(&self) -> bool {
        self.command_seq.load(Ordering::Acquire) > 0
    }

    /// For the cycle: the commands if they changed since `seen_seq`, without waiting. Returns
    /// `None` when nothing changed or a write is being committed at this instant.
    pub fn try_commands(&self, seen_seq: &mut u64) -> Option<CommandImage> {
        let seq = self.command_seq.load(Ordering::Acquire);
        if seq == *seen_seq {
            return None;
        }
        let guard = self.commands.try_lock().ok()?;
        *seen_seq = self.command_seq.load(Ordering::Acquire);
        Some(guard.clone())
    }

    /// [`try_commands`](Self::try_commands) into `out`, which keeps its buffers: true when
    /// `out` now holds newer commands. No allocation once `out` has the image's size.
    pub fn try_commands_into(&self, seen_seq: &mut u64, out: &mut CommandImage) -> bool {
        let seq = self.command_seq.load(Ordering::Acquire);
        if seq == *seen_seq {
            return false;
        }
        let Ok(guard) = self.commands.try_lock() else {
            return false;
        };
        *seen_seq = self.command_seq.load(Ordering::Acquire);
        out.copy_from(&guard);
        true
    }

    /// A copy of the current commands (waits for a concurrent write; not for the cycle).
    pub fn commands(&self) -> CommandImage {
        self.lock().clone()
    }

    /// Applies `edit` to a copy of the commands and commits the copy only if `edit` succeeds:
    /// a request is applied whole or not at all.
    pub fn write_commands<E>(
        &self,
        edit: impl FnOnce(&mut CommandImage) -> Result<(), E>,
    ) -> Result<(), E> {
        let mut guard = self.lock();
        let mut copy = guard.clone();
        edit(&mut copy)?;
        *guard = copy;
        self.command_seq.fetch_add(1, Ordering::Release);
        Ok(())
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, CommandImage> {
        // A panic while holding the lock cannot leave a half-applied write (edits work on a
        // copy), so a poisoned lock still holds a consistent image.
        self.commands.lock().unwrap_or_else(|p| p.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_changes_nothing() {
        let img = ProcessImage::new(2, 1);
        let mut seq = 0;
        let r: Result<(), &str> = img.write_commands(|c| {
            c.axes[0].target_position = 5.0;
            Err("out of range")
        });
        assert!(r.is_err());
        assert_eq!(img.commands().axes[0].target_position, 0.0);
        assert!(
            img.try_commands(&mut seq).is_none(),
            "no change was committed"
        );
    }

    #[test]
    fn the_cycle_sees_committed_writes_once() {
        let img = ProcessImage::new(1, 1);
        let mut seq = 0;
        img.write_commands::<()>(|c| {
            c.axes[0].target_position = 1.5;
            c.axes[0].velocity_limit = 2.0;
            Ok(())
        })
        .unwrap();
        let seen = img.try_commands(&mut seq).unwrap();
        assert_eq!(
            (seen.axes[0].target_position, seen.axes[0].velocity_limit),
            (1.5, 2.0)
        );
        assert!(img.try_commands(&mut seq).is_none());
    }

    #[test]
    fn the_cycle_never_waits_for_a_writer() {
        let img = ProcessImage::new(1, 1);
        let mut seq = 0;
        img.write_commands::<()>(|c| {
            c.watchdog = 1;
            Ok(())
        })
        .unwrap();
        let guard = img.commands.lock().unwrap(); // a writer in the middle of a request
        assert!(img.try_commands(&mut seq).is_none());
        drop(guard);
        assert_eq!(img.try_commands(&mut seq).unwrap().watchdog, 1);
    }

    #[test]
    fn only_the_connection_holding_control_is_lost_when_it_closes() {
        let img = ProcessImage::new(1, 1);
        let (plc, hmi, reader) = (
            img.plc_connection(None),
            img.plc_connection(None),
            img.plc_connection(None),
        );
        drop(reader); // never wrote
        assert_eq!(img.controller_lost(), 0);
        plc.wrote();
        hmi.wrote(); // the HMI wrote last: it holds control
        drop(plc);
        assert_eq!(img.controller_lost(), 0);
        drop(hmi);
        assert_eq!(img.controller_lost(), 1);
        let again = img.plc_connection(None);
        again.wrote();
        drop(again);
        assert_eq!(img.controller_lost(), 2);
    }

    #[test]
    fn the_peers_of_the_controller_and_of_the_lost_one_are_kept() {
        let img = ProcessImage::new(1, 1);
        let (a, b): (SocketAddr, SocketAddr) = (
            "10.0.0.1:5000".parse().unwrap(),
            "10.0.0.2:6000".parse().unwrap(),
        );
        let (plc, hmi) = (img.plc_connection(Some(a)), img.plc_connection(Some(b)));
        assert_eq!(img.plc_peers(), PlcPeers::default());
        plc.wrote();
        assert_eq!(img.plc_peers().controller, Some(a));
        hmi.wrote();
        plc.wrote(); // back to the PLC
        drop(hmi); // not holding control: not lost
        assert_eq!(
            img.plc_peers(),
            PlcPeers {
                controller: Some(a),
                lost: None
            }
        );
        drop(plc);
        assert_eq!(
            img.plc_peers(),
            PlcPeers {
                controller: Some(a),
                lost: Some(a)
            }
        );
        let guard = img.peers.lock().unwrap(); // the server updating them: never waits
        assert_eq!(img.plc_peers(), PlcPeers::default());
        drop(guard);
    }

    #[test]
    fn publish_and_read_status() {
        let img = ProcessImage::new(1, 2);
        let mut s = (*img.status()).clone();
        s.axes[0].actual_position = 3.25;
        s.gateway.cycle_counter = 7;
        img.publish(s);
        let now = img.status();
        assert_eq!(now.axes[0].actual_position, 3.25);
        assert_eq!(now.gateway.cycle_counter, 7);
        assert_eq!(now.gateway.bus_load.len(), 2);
        assert_eq!(now.gateway.bus_timing.len(), 2);
    }

    #[test]
    fn coarse_timing_buckets_have_the_documented_edges() {
        assert_eq!(timing_bucket(0), 0);
        assert_eq!(timing_bucket(1), 1);
        assert_eq!(timing_bucket(2), 2);
        assert_eq!(timing_bucket(3), 2);
        assert_eq!(timing_bucket(4), 3);
        assert_eq!(timing_bucket(1023), 10);
        assert_eq!(timing_bucket(1024), 11);
        assert_eq!(timing_bucket(16383), 14);
        assert_eq!(timing_bucket(16384), 15);
        assert_eq!(timing_bucket(u64::MAX), 15);
        for k in 1..TIMING_BUCKETS {
            let low = timing_bucket_low_us(k);
            assert_eq!(timing_bucket(low), k, "lower edge of {k} is in {k}");
            assert_eq!(timing_bucket(low - 1), k - 1, "below it is {}", k - 1);
        }
    }

    #[test]
    fn tail_buckets_split_the_top_coarse_bucket() {
        assert_eq!(timing_tail_bucket(16_383), None);
        assert_eq!(timing_tail_bucket(16_384), Some(0));
        assert_eq!(timing_tail_bucket(32_767), Some(0));
        assert_eq!(timing_tail_bucket(32_768), Some(1));
        assert_eq!(timing_tail_bucket(65_536), Some(2));
        assert_eq!(timing_tail_bucket(131_071), Some(2));
        assert_eq!(timing_tail_bucket(131_072), None);
        for us in [16_384, 50_000, 131_071, 131_072, u64::MAX] {
            assert_eq!(
                timing_bucket(us),
                TIMING_BUCKETS - 1,
                "a tail value is in the top bucket"
            );
        }
    }
}
