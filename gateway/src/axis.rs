//! One axis as the gateway runs it each cycle: the PLC's commands in, the CiA 402 sequence, the
//! motion (moves, jog, halt, quick stop, the demo pattern), the position controller, the safety
//! checks, and the controlword and target torque out. Pure logic: the bus engine feeds it the
//! drive's TPDO values and the time, and sends what it returns.
//!
//! Units: the runtime works load side in rad, rad/s and N m; [`AxisSettings`] converts encoder
//! counts (0x6064, 0x606C in counts/s) and thousandths of rated torque (0x6071).
use std::time::Duration;

use control::axis::controller::{AxisModel, Pid};
use control::axis::{AxisController, AxisMeasurement, AxisReference, ControlOutput};
use control::condition::{ConditionChange, FrictionMonitor};
use control::ii::{IiConfig, IiController};
use control::lugre::LuGreParams;
use control::trajectory::{MotionLimits, PointToPoint};
use drives::cia402::{Goal, Sequencer, SequencerEvent, Statusword};
use drives::Instant;

use crate::image::{
    cam_option_bits, command_bits as cb, status_bits as sb, AxisCommand, AxisStatus,
};
use crate::settings::validated::CSV_POSITION_GAIN;
use crate::settings::{AxisSettings, ControllerKind, DriveMode};
use control::motion::cam_in::CamIn;

/// Faults the gateway raises itself (the `fault_code` register; drive faults carry the drive's
/// EMCY error code instead).
pub mod fault {
    pub const HEARTBEAT_LOST: u16 = 0xFF01;
    pub const BOOT_FAILED: u16 = 0xFF02;
    pub const FOLLOWING_ERROR: u16 = 0xFF03;
    pub const PLC_WATCHDOG: u16 = 0xFF04;
    pub const TPDO_MISSING: u16 = 0xFF05;
    pub const SEQUENCE_TIMEOUT: u16 = 0xFF06;
    pub const REBOOTED: u16 = 0xFF07;
    /// The drive lacks the objects that stop it when the gateway stops (see
    /// [`crate::supervision`]) and the configuration does not allow it to run unsupervised.
    pub const UNSUPERVISED: u16 = 0xFF08;
    /// The bus' interface failed (down, gone, bus-off, nothing acknowledging: see the bus'
    /// `state` and `last_error` registers); the drive reacts to the silence by itself.
    pub const BUS_FAULT: u16 = 0xFF09;
    /// The drive left Operation enabled by itself, neither faulted nor asked to: its own
    /// reaction to a lost heartbeat or RPDO whose EMCY did not arrive, a local stop input, STO.
    /// It is not enabled again behind the PLC's back: the PLC resets the fault.
    pub const DRIVE_STOPPED: u16 = 0xFF0A;
    /// Homing failed: the drive reported a homing error (statusword bit 13), did not report
    /// homing attained within `homing.timeout_s`, or refused the homing mode (6060h = 6).
    pub const HOMING_FAILED: u16 = 0xFF0B;

    /// What a gateway fault code means, for the log; drive codes are named by their EMCY
    /// class (`drives::emcy::EmcyCode::name`).
    pub fn name(code: u16) -> Option<&'static str> {
        Some(match code {
            HEARTBEAT_LOST => "heartbeat lost",
            BOOT_FAILED => "boot failed",
            FOLLOWING_ERROR => "following error",
            PLC_WATCHDOG => "PLC watchdog",
            TPDO_MISSING => "TPDOs missing",
            SEQUENCE_TIMEOUT => "CiA 402 sequence timeout",
            REBOOTED => "drive rebooted",
            UNSUPERVISED => "drive refused: it cannot stop itself",
            BUS_FAULT => "bus fault",
            DRIVE_STOPPED => "the drive stopped by itself",
            HOMING_FAILED => "homing failed",
            _ => return None,
        })
    }
}

/// The words of each `drive_state` register value ([`drive_state_code`]), by value: the
/// register map's description and `linegate status` say them.
pub const DRIVE_STATE_NAMES: [&str; 9] = [
    "not ready",
    "switch on disabled",
    "ready to switch on",
    "switched on",
    "operation enabled",
    "quick stop active",
    "fault reaction active",
    "fault",
    "offline",
];

/// The `drive_state` register value of a CiA 402 state.
pub fn drive_state_code(s: Option<drives::cia402::DriveState>, online: bool) -> u16 {
    use drives::cia402::DriveState::*;
    if !online {
        return 8;
    }
    match s {
        None | Some(NotReadyToSwitchOn) => 0,
        Some(SwitchOnDisabled) => 1,
        Some(ReadyToSwitchOn) => 2,
        Some(SwitchedOn) => 3,
        Some(OperationEnabled) => 4,
        Some(QuickStopActive) => 5,
        Some(FaultReactionActive) => 6,
        Some(Fault) => 7,
    }
}

/// 6060h's value for homing mode (CiA 402-2).
const HOMING_MODE: i8 = 6;

/// What the reference generator is doing.
// One per axis, so its size does not matter; boxing the move would allocate in the cycle.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Motion {
    /// Holding a position.
    Hold(f64),
    /// A point-to-point move (held inline: a move started in the cycle allocates nothing).
    Move(PointToPoint),
    /// A velocity ramp (jog, halt, quick stop): position, velocity, target velocity, ramp rate.
    Ramp {
        p: f64,
        v: f64,
        v_target: f64,
        accel: f64,
    },
    /// The demo pattern around `centre`, started at `t0`.
    Demo { centre: f64, t0: f64 },
    /// Geared to the virtual master (in the axis' user units; see [`AxisRuntime::set_master`]).
    Gear(control::motion::gear::Gear),
    /// On a cam against the virtual master (in the axis' user units): `index` in `cams`.
    Cam { cam: CamIn, index: u16 },
}

/// Where the axis' homing stands (see [`AxisRuntime::wanted_mode`]). The drive runs the method
/// itself in homing mode (CiA 402-2 §10); the gateway switches the mode by SDO (the engine),
/// sets controlword bit 4 and reads statusword bits 12 (attained) and 13 (error).
#[derive(Debug, Clone, Copy, PartialEq)]
enum HomingRun {
    Idle,
    /// 6060h = 6 asked for, not yet confirmed. `started`: the drive has shown a statusword with
    /// bits 12 and 13 clear (homing not attained) since the home command: a later "attained" is
    /// this homing's, not a stale one (a drive that keeps bit 12 from an earlier homing, or the
    /// cyclic mode's "following the set-point" in the same bit).
    Switching {
        started: bool,
    },
    /// In homing mode with bit 4 set, since `since_s`.
    Running {
        since_s: f64,
        started: bool,
    },
    /// Going back to the cyclic mode; `ok`: the drive homed.
    Returning {
        ok: bool,
    },
}

/// Why a homing did not end homed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HomingFailure {
    /// The drive reported a homing error (statusword bit 13).
    DriveError,
    /// No homing attained within `homing.timeout_s`.
    Timeout,
    /// The drive refused the mode switch (the SDO abort code).
    ModeRefused(u32),
}

/// What the axis' homing did, for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HomingEvent {
    Started {
        method: i8,
    },
    /// Homed and back in the cyclic mode, at this position [rad].
    Homed {
        position_rad: f64,
    },
    Failed(HomingFailure),
    /// A halt, quick stop, disable or fault stopped it.
    Interrupted,
}

/// The counted edges of the command bits that act on a rising edge, in [`AxisRuntime`]'s
/// `last_edges` order.
fn edge_counts(c: &AxisCommand) -> [(u16, u32); 9] {
    [
        (cb::START_MOVE, c.start_edges),
        (cb::FAULT_RESET, c.reset_edges),
        (cb::GEAR_IN, c.gear_in_edges),
        (cb::GEAR_OUT, c.gear_out_edges),
        (cb::HOME, c.home_edges),
        (cb::CAM_IN, c.cam_in_edges),
        (cb::CAM_OUT, c.cam_out_edges),
        (cb::PHASE, c.phase_edges),
        (cb::REGISTRATION, c.registration_edges),
    ]
}

/// One period `dt` of a velocity ramp towards `v_target` at `accel`: advances position `p` and
/// velocity `v`, returns the acceleration applied.
pub fn ramp_step(p: &mut f64, v: &mut f64, v_target: f64, accel: f64, dt: f64) -> f64 {
    let dv = (v_target - *v).clamp(-accel * dt, accel * dt);
    *p += *v * dt + 0.5 * dv * dt;
    *v += dv;
    dv / dt
}

/// The soft limits of one axis or joint, as the reference generators keep to them: a reference
/// is allowed only if the axis could still stop inside the limits from it, braking at `decel`
/// (the axis' acceleration limit). So every motion (a jog, a move, a stop ramp, the demo
/// pattern, a group's joint) starts braking in time and comes to rest at the limit at the
/// latest, never past it, and the reference never jumps (no 0xFF03 from a limit).
///
/// Beyond a limit (enabled out there after a fault, a power-up or a machine moved by hand),
/// a reference that does not take the axis further out is allowed: motion back towards the
/// range, or standing still; the rest is refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftLimits {
    pub min_rad: f64,
    pub max_rad: f64,
    /// Deceleration to brake with for a limit [rad/s^2].
    pub decel_radps2: f64,
}

impl SoftLimits {
    /// Rounding slack [rad]: a move planned to end exactly at a limit ends there within it.
    const EPS_RAD: f64 = 1e-9;

    pub fn of(cfg: &AxisSettings) -> Self {
        Self {
            min_rad: cfg.soft_min_rad,
            max_rad: cfg.soft_max_rad,
            decel_radps2: cfg.acceleration_limit_rad_s2,
        }
    }

    /// How far past the upper and the lower limit the axis would come to rest from position
    /// `p` at velocity `v` braking at `decel` (negative: that far inside).
    fn excess(&self, p: f64, v: f64) -> (f64, f64) {
        let stop = v * v / (2.0 * self.decel_radps2);
        let up = p + if v > 0.0 { stop } else { 0.0 } - self.max_rad;
        let down = self.min_rad - (p - if v < 0.0 { stop } else { 0.0 });
        (up, down)
    }

    /// Whether the reference may go from `(p0, v0)` (last cycle's) to `(p1, v1)`: from `p1` the
    /// axis can still stop within the limits, or, where it already could not (beyond a limit),
    /// the step makes it no worse. Checked after the step, so "start braking when the distance
    /// to the limit is at most v^2/2a plus one cycle's travel" is what it amounts to.
    pub fn allows(&self, p0: f64, v0: f64, p1: f64, v1: f64) -> bool {
        let (up0, down0) = self.excess(p0, v0);
        let (up1, down1) = self.excess(p1, v1);
        up1 <= up0.max(0.0) + Self::EPS_RAD && down1 <= down0.max(0.0) + Self::EPS_RAD
    }

    /// Where a braking step from `p0` that came to `p` is to end. [`SoftLimits::allows`]
    /// checks the continuous stopping distance v^2/2a; braking in steps of one period goes up
    /// to a dt^2/8 further (the last, partial step: 25 urad at 200 rad/s^2 and 1 ms, half an
    /// encoder count of 2^17 per turn), so that last step ends at the limit instead: a
    /// reference braking from inside the limits never passes them.
    pub fn brake_end(&self, p0: f64, p: f64) -> f64 {
        if p > self.max_rad && p > p0 {
            self.max_rad.max(p0)
        } else if p < self.min_rad && p < p0 {
            self.min_rad.min(p0)
        } else {
            p
        }
    }
}

/// The direction of a jog: +1 for jog + (also when both bits are set), -1 for jog -.
fn jog_direction(cmd_bits: u16) -> f64 {
    if cmd_bits & cb::JOG_POSITIVE != 0 {
        1.0
    } else {
        -1.0
    }
}

/// Amplitude of the demo pattern [rad]: the reversal reference 0.1 (1 - cos(pi t)).
pub const DEMO_AMPLITUDE_RAD: f64 = 0.1;

/// One cycle's input from the bus.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisInput {
    /// Position actual 0x6064 [counts], unwrapped: the drive's INTEGER32 wraps after 2^31
    /// counts (16 384 turns at 2^17 counts per turn, 82 minutes of a jaw at 200 products a
    /// minute), this count goes on (the engine unwraps it, `control::motion::modulo`).
    pub position_counts: i64,
    /// Velocity actual 0x606C [counts/s].
    pub velocity_counts_s: i32,
    /// Whether this cycle's TPDO1 arrived.
    pub fresh: bool,
}

/// One cycle's output to the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AxisOutput {
    pub controlword: u16,
    /// Target torque 0x6071 [thousandths of rated torque] (`cst`).
    pub target_torque: i16,
    /// The set-point of an axis whose drive closes the loop: target position 0x607A [counts]
    /// (`csp`) or target velocity 0x60FF [counts/s] (`csv`); 0 for `cst`.
    pub setpoint: i32,
}

/// What an arm group gives one of its joints each cycle, in place of the joint's own motion
/// and position controller (load side, SI units).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointDrive {
    pub reference: AxisReference,
    /// Torque to command (limited to the joint's torque limit).
    pub torque_nm: f64,
    /// Its model-based (computed-torque) part and its learned (RBF network) part.
    pub model_nm: f64,
    pub learned_nm: f64,
    /// No motion generator of the group runs (no move, stop ramp or pattern).
    pub idle: bool,
    /// Where the joint is to be "in position": the group's target when it is idle and no
    /// stop cut its motion short; `None` otherwise.
    pub target_rad: Option<f64>,
}

/// The runtime of one axis.
pub struct AxisRuntime {
    cfg: AxisSettings,
    kind: ControllerKind,
    controller: Box<dyn AxisController + Send>,
    sequencer: Sequencer,
    /// The drive is in Operation enabled because the gateway took it there since it came
    /// online (see [`Self::enabled`]).
    enabled_by_gateway: bool,
    motion: Motion,
    t_s: f64,
    period_s: f64,
    last_command: u16,
    /// The PLC's counted edges seen last (see [`edge_counts`]).
    last_edges: [u32; 9],
    fault: Option<u16>,
    drive_fault_code: u16,
    online: bool,
    plc_control: bool,
    demo: bool,
    missing_in_row: u32,
    max_missing: u32,
    last_out: ControlOutput,
    /// The last set-point sent (`csp`, `csv`), held while a TPDO is missing.
    last_setpoint: i32,
    reference: AxisReference,
    position_rad: f64,
    velocity_radps: f64,
    /// Set when the axis needs a fault reset after a drive reboot.
    needs_reset: bool,
    /// A fault no reset clears while its cause stays (see [`AxisRuntime::inhibit`]).
    inhibit: Option<u16>,
    /// A stop (quick stop, halt, the PLC watchdog's quick stop, a soft limit, a disable, the
    /// PLC taking over from the demo) cut a motion generator short: there is no target to be
    /// "in position" at until the next move or jog.
    stopped_short: bool,
    /// A soft limit stopped the motion (see [`SoftLimits`]) in this direction (+1 up, -1
    /// down, 0 none): a jog held that way does not start again and the demo pattern stays
    /// stopped until a fresh jog edge, a move or a disable; a jog the other way runs.
    limit_stopped: f64,
    /// Since when (`t_s`) the axis has been at standstill and within its position window of
    /// the target, and at standstill (idle and below its standstill velocity), without a
    /// break.
    in_window_since: Option<f64>,
    still_since: Option<f64>,
    /// The controller has been stepped (or its kind changed) since it was built.
    controller_used: bool,
    /// A joint of an arm group: its reference and torque come from the group.
    joint: bool,
    joint_drive: Option<JointDrive>,
    /// Condition monitoring of the friction (`condition`), fed with the commanded torque at
    /// steady reference speed; its last change of condition, until the engine takes it.
    monitor: Option<FrictionMonitor>,
    condition_change: Option<ConditionChange>,
    last_relearn_edges: u32,
    /// Relearns asked for by maintenance (see [`AxisRuntime::maintenance_relearns`]), and the
    /// count last acted on.
    maintenance_relearns: u32,
    last_maintenance_relearns: u32,
    /// This cycle's state of the axis' virtual master as the axis sees it (phased), if it has
    /// one, and as it is.
    master: Option<control::motion::MasterState>,
    master_raw: Option<control::motion::MasterState>,
    /// The phase shifts of the coupling (MC_Phasing); reset when the axis is not coupled.
    phasing: control::motion::phasing::Phasing,
    /// The coupling's status after the last step (default: not coupled).
    gear_status: control::motion::gear::GearStatus,
    /// A cam in taken and waiting (engage position, or the running table's boundary), with
    /// its index in `cams`.
    cam_pending: Option<(CamIn, u16)>,
    /// The running cam's status after the last step (default: none).
    cam_status: control::motion::cam_in::CamInStatus,
    /// A single table ran to its end (until the next motion command).
    cam_ended: bool,
    homing: HomingRun,
    /// The drive reported homing attained since it came online.
    homed: bool,
    homing_event: Option<HomingEvent>,
    /// Print-mark registration (`registration`), none without it.
    registration: Option<crate::registration::AxisRegistration>,
}

impl std::fmt::Debug for AxisRuntime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AxisRuntime")
            .field("name", &self.cfg.name)
            .field("fault", &self.fault)
            .finish()
    }
}

fn model(cfg: &AxisSettings) -> AxisModel {
    let j = cfg.inertia_kg_m2;
    AxisModel {
        k0: 1.0 / j,
        m0: cfg.damping_nm_s_rad / j,
        n0: 1.0 / j,
        command_limit: cfg.torque_limit_nm,
    }
}

fn nominal(cfg: &AxisSettings) -> LuGreParams {
    let f = cfg.friction;
    LuGreParams {
        fc_nm: f.coulomb_nm,
        fs_nm: f.static_nm,
        vs_radps: f.stribeck_rad_s,
        sigma0: f.sigma0_nm_rad,
        sigma1: f.sigma1_nm_s_rad,
        sigma2: f.sigma2_nm_s_rad,
        sigma1_decay_radps: None,
    }
}

/// The controller of `kind` for an axis.
pub fn make_controller(cfg: &AxisSettings, kind: ControllerKind) -> Box<dyn AxisController + Send> {
    let m = model(cfg);
    match kind {
        ControllerKind::Ii => {
            let mut c = IiConfig::new(m, nominal(cfg), cfg.bandwidth_rad_s);
            c.gamma = cfg.adaptation_gamma;
            c.k1 = cfg.adaptation_k1;
            c.integral_rate_per_s = cfg.ii_integral_rate_per_s;
            Box::new(IiController::new(c))
        }
        ControllerKind::PidFf => Box::new(
            Pid::new(m, cfg.bandwidth_rad_s, cfg.integral_rate_per_s)
                .with_friction_ff(nominal(cfg)),
        ),
        ControllerKind::Pid => Box::new(Pid::new(m, cfg.bandwidth_rad_s, cfg.integral_rate_per_s)),
    }
}

impl AxisRuntime {
    /// A runtime for `cfg` cycling every `period`; `demo` runs the built-in pattern until the
    /// PLC takes over; `max_missing` TPDOs missed in a row fault the axis.
    pub fn new(cfg: AxisSettings, period: Duration, demo: bool, max_missing: u32) -> Self {
        let kind = cfg.controller;
        Self {
            controller: make_controller(&cfg, kind),
            kind,
            sequencer: Sequencer::new(Duration::from_millis(500)),
            enabled_by_gateway: false,
            motion: Motion::Hold(0.0),
            t_s: 0.0,
            period_s: period.as_secs_f64(),
            last_command: 0,
            last_edges: [0; 9],
            fault: None,
            drive_fault_code: 0,
            online: false,
            plc_control: false,
            demo,
            missing_in_row: 0,
            max_missing,
            last_out: ControlOutput::default(),
            last_setpoint: 0,
            reference: AxisReference::default(),
            position_rad: 0.0,
            velocity_radps: 0.0,
            needs_reset: false,
            inhibit: None,
            stopped_short: false,
            limit_stopped: 0.0,
            in_window_since: None,
            still_since: None,
            controller_used: false,
            joint: false,
            joint_drive: None,
            monitor: cfg.condition.map(|c| match cfg.friction_baseline {
                Some(b) => FrictionMonitor::with_baseline(c, b),
                None => FrictionMonitor::new(c),
            }),
            condition_change: None,
            last_relearn_edges: 0,
            maintenance_relearns: 0,
            last_maintenance_relearns: 0,
            master: None,
            master_raw: None,
            phasing: Default::default(),
            gear_status: Default::default(),
            cam_pending: None,
            cam_status: Default::default(),
            cam_ended: false,
            homing: HomingRun::Idle,
            homed: false,
            homing_event: None,
            registration: cfg
                .registration
                .map(crate::registration::AxisRegistration::new),
            cfg,
        }
    }

    /// The change of the friction condition since the last call (for the log and the baseline
    /// file), if any.
    pub fn take_condition_change(&mut self) -> Option<ConditionChange> {
        self.condition_change.take()
    }

    /// The count of relearns of the friction baseline maintenance has asked for (a Sparkplug
    /// host's command, through the process image): a change is a relearn, like the PLC's
    /// `condition_command` bit 0.
    pub fn maintenance_relearns(&mut self, count: u32) {
        self.maintenance_relearns = count;
    }

    /// Feeds the condition monitor this cycle's sample (a relearn command first, the PLC's or
    /// maintenance's).
    fn monitor_friction(&mut self, c: &AxisCommand) {
        let Some(m) = &mut self.monitor else { return };
        if c.relearn_edges != self.last_relearn_edges
            || self.maintenance_relearns != self.last_maintenance_relearns
        {
            self.last_relearn_edges = c.relearn_edges;
            self.last_maintenance_relearns = self.maintenance_relearns;
            let from = m.condition();
            m.relearn();
            if from != m.condition() {
                self.condition_change = Some(ConditionChange {
                    from,
                    to: m.condition(),
                    levels: Default::default(),
                    drift_pct: 0.0,
                });
            }
        }
        if self.fault.is_some() {
            return; // the torque of a faulted cycle is not the friction's
        }
        let r = &self.reference;
        if let Some(ch) = m.sample(
            r.velocity_radps,
            r.accel_radps2,
            self.velocity_radps,
            self.last_out.command,
            self.period_s,
        ) {
            self.condition_change = Some(ch);
        }
    }

    /// Makes this axis a joint of an arm group: from now on it takes its reference and torque
    /// from [`AxisRuntime::drive_joint`] instead of its own motion and controller.
    pub fn make_joint(&mut self) {
        self.joint = true;
        self.demo = false;
    }

    /// The state of the axis' virtual master this cycle, stepped before the axis (the bus
    /// engine calls this before [`AxisRuntime::step`]).
    pub fn set_master(&mut self, state: control::motion::MasterState) {
        self.master_raw = Some(state);
        self.master = Some(self.phasing.apply(&state));
    }

    /// This axis as the master of others, in its user units: its reference (position,
    /// velocity, acceleration; while disabled it follows the actual position) and its
    /// measured position and velocity.
    pub fn as_master(&self) -> (control::motion::MasterState, control::motion::MasterState) {
        let k = self.user_per_rad();
        let r = self.reference;
        (
            control::motion::MasterState {
                position: r.position_rad * k,
                velocity: r.velocity_radps * k,
                acceleration: r.accel_radps2 * k,
            },
            control::motion::MasterState {
                position: self.position_rad * k,
                velocity: self.velocity_radps * k,
                acceleration: 0.0,
            },
        )
    }

    /// The command the demo gives an axis the PLC has not taken: enable; an axis with a master
    /// then couples as a line's PLC would, once enabled: cam in on its first table (absolute,
    /// scale 1, ramped in over a table period) if it has cams, else gear in 1:1, with print-mark
    /// registration where it has it. The coupling bit is set while it is not coupled, so a
    /// stop that uncouples it couples it again (a new edge); an axis without a master runs the
    /// demo pattern.
    fn demo_bits(&self) -> u16 {
        let mut bits = cb::ENABLE;
        if self.cfg.master.is_some() {
            if self.enabled() && !self.coupled() {
                bits |= if self.cfg.cams.is_empty() {
                    cb::GEAR_IN
                } else {
                    cb::CAM_IN
                };
            }
            if self.registration.is_some() {
                bits |= cb::REGISTRATION;
            }
        }
        bits
    }

    /// Whether the axis is coupled to its master, or about to be (a cam in waiting).
    fn coupled(&self) -> bool {
        matches!(self.motion, Motion::Gear(_) | Motion::Cam { .. }) || self.cam_pending.is_some()
    }

    /// Gear in at the PLC's ratio (MC_GearIn): from the reference's motion, in user units, inside
    /// the move limits. Nothing without a master (the register map refuses the bit there). A
    /// term the PLC has not written is 1 (the map refuses a written 0), so a gear in with no
    /// ratio written couples 1:1 rather than doing nothing.
    fn gear_in(&mut self, c: &AxisCommand, lim: MotionLimits) {
        use control::motion::gear::{Gear, GearRatio};
        let or_one = |t: i64| if t == 0 { 1 } else { t };
        let numerator = or_one(i64::from(c.gear_numerator)) as i32;
        let denominator = or_one(i64::from(c.gear_denominator)) as u32;
        let Ok(ratio) = GearRatio::new(numerator, denominator) else {
            return;
        };
        if self.master.is_none() {
            return;
        }
        if let Motion::Gear(g) = &mut self.motion {
            g.gear_in(ratio);
            return;
        }
        let k = self.user_per_rad();
        let limits = MotionLimits {
            velocity_radps: lim.velocity_radps * k,
            accel_radps2: lim.accel_radps2 * k,
            jerk_radps3: lim.jerk_radps3 * k,
        };
        let slave = control::motion::SlaveSetpoint {
            position: self.reference.position_rad * k,
            velocity: self.reference.velocity_radps * k,
            acceleration: 0.0,
        };
        if let Ok(mut g) = Gear::new(limits, slave) {
            g.gear_in(ratio);
            self.stopped_short = false;
            self.limit_stopped = 0.0;
            self.motion = Motion::Gear(g);
        }
    }

    /// Cam in (MC_CamIn) on the PLC's `cam_table` with its options: at once from the
    /// reference's motion, or waiting for the engage position, or, while a periodic cam runs,
    /// at its next cycle boundary (a single one: at its end). Nothing without a master or
    /// with a table the axis does not have (the register map refuses both, and an engage
    /// position outside the table).
    fn cam_in(&mut self, c: &AxisCommand) {
        use control::motion::cam_in::CamInConfig;
        let (Some(master), Some(cam)) = (self.master, self.cfg.cams.get(usize::from(c.cam_table)))
        else {
            return;
        };
        let table = cam.table.clone();
        let o = c.cam_options;
        let cfg = CamInConfig {
            master_relative: o & cam_option_bits::MASTER_RELATIVE != 0,
            slave_relative: o & cam_option_bits::SLAVE_RELATIVE != 0,
            master_offset: c.cam_master_offset,
            slave_offset: c.cam_slave_offset,
            slave_scale: if c.cam_slave_scale == 0.0 {
                1.0
            } else {
                c.cam_slave_scale
            },
            ramp_in: if c.cam_ramp_in > 0.0 {
                c.cam_ramp_in
            } else {
                table.master_period()
            },
            engage_at: (o & cam_option_bits::ENGAGE_AT != 0).then_some(c.cam_engage_position),
            slave_period: self.cfg.modulo.map(|m| m.period()),
        };
        let Ok(new) = CamIn::new(table, cfg, master.position) else {
            return;
        };
        self.drop_cam();
        self.stopped_short = false;
        self.limit_stopped = 0.0;
        let new = match &self.motion {
            Motion::Cam { cam, .. } => new.at_boundary_of(cam),
            _ => new,
        };
        self.cam_pending = Some((new, c.cam_table));
    }

    /// Forgets a cam in that waits, and a single table's end (another motion command came).
    fn drop_cam(&mut self) {
        self.cam_pending = None;
        self.cam_ended = false;
    }

    /// Starts the waiting cam if it is due this cycle: from the reference's motion, advanced
    /// to this cycle.
    fn engage_due_cam(&mut self) {
        let (Some(master), Some((pending, _))) = (self.master, self.cam_pending.as_mut()) else {
            return;
        };
        if !pending.due(master.position) {
            return;
        }
        let Some((mut cam, index)) = self.cam_pending.take() else {
            return;
        };
        let k = self.user_per_rad();
        let r = self.reference;
        cam.engage(
            &master,
            control::motion::SlaveSetpoint {
                position: (r.position_rad + r.velocity_radps * self.period_s) * k,
                velocity: r.velocity_radps * k,
                acceleration: r.accel_radps2 * k,
            },
        );
        self.motion = Motion::Cam { cam, index };
    }

    /// Whether this axis is a joint of a group.
    pub fn is_joint(&self) -> bool {
        self.joint
    }

    /// The group's reference and torque for the next [`AxisRuntime::step`] (a joint without
    /// one holds its position with zero torque).
    pub fn drive_joint(&mut self, drive: JointDrive) {
        self.joint_drive = Some(drive);
    }

    /// Whether the drive is in Operation enabled with no fault: the loop is closed.
    pub fn is_enabled(&self) -> bool {
        self.enabled()
    }

    pub fn settings(&self) -> &AxisSettings {
        &self.cfg
    }

    /// Whether the PLC has taken control.
    pub fn plc_control(&self) -> bool {
        self.plc_control
    }

    /// The drive came online (booted) or went offline.
    pub fn set_online(&mut self, online: bool, now: Instant) {
        if online != self.online {
            // A drive that was offline may have lost its reference (a power cycle): it is homed
            // again. The boot has written the cyclic mode.
            if matches!(
                self.homing,
                HomingRun::Switching { .. } | HomingRun::Running { .. }
            ) {
                self.homing_event = Some(HomingEvent::Interrupted);
            }
            self.homing = HomingRun::Idle;
            self.homed = false;
        }
        if online && !self.online {
            self.sequencer = Sequencer::new(Duration::from_millis(500));
            self.sequencer.request(now, Goal::Disabled);
            self.enabled_by_gateway = false;
        }
        self.online = online;
    }

    /// The drive rebooted while running: it must be reset by the PLC before it runs again.
    /// This replaces an earlier fault (a lost heartbeat, missing TPDOs): the drive is back.
    pub fn rebooted(&mut self) {
        if let Some(r) = &mut self.registration {
            r.drive_rebooted();
        }
        self.needs_reset = true;
        self.homed = false;
        self.fault = Some(fault::REBOOTED);
    }

    /// Raises a gateway fault. The first one is kept until reset, except that a later one
    /// that names the cause replaces the symptom: a lost heartbeat replaces "TPDOs missing"
    /// (the TPDOs stop first, within a few cycles, the heartbeat timeout then tells the cause),
    /// and a bus fault replaces both (a pulled cable shows as missing TPDOs before the
    /// transmit queue has been full long enough to call it a bus fault).
    pub fn raise(&mut self, code: u16) {
        match self.fault {
            None => self.fault = Some(code),
            Some(fault::TPDO_MISSING) if code == fault::HEARTBEAT_LOST => self.fault = Some(code),
            Some(fault::TPDO_MISSING | fault::HEARTBEAT_LOST) if code == fault::BUS_FAULT => {
                self.fault = Some(code)
            }
            Some(_) => {}
        }
    }

    /// Holds the axis in fault `code` whatever the PLC resets, until lifted with `None` (a drive
    /// that may not be enabled, see [`fault::UNSUPERVISED`]).
    pub fn inhibit(&mut self, code: Option<u16>) {
        self.inhibit = code;
        if let Some(c) = code {
            self.raise(c);
        }
    }

    /// The active fault code, if any.
    pub fn fault(&self) -> Option<u16> {
        self.fault
    }

    /// The code the PLC reads while the axis' fault bit is set (a gateway fault, or the drive's
    /// EMCY code), `None` while it is not faulted.
    pub fn active_fault(&self) -> Option<u16> {
        self.faulted()
            .then(|| self.fault.unwrap_or(self.drive_fault_code))
    }

    /// Position error of the last cycle (reference minus actual) [rad].
    pub fn position_error_rad(&self) -> f64 {
        self.reference.position_rad - self.position_rad
    }

    /// An EMCY from the drive.
    /// A drive that stopped by itself and then tells why (its quick stop on losing the gateway,
    /// EMCY 8250h or 8130h, sent after the statusword that showed the stop) shows the drive's
    /// code instead of 0xFF0A: the cause replaces the symptom, and the axis stays faulted.
    pub fn emcy(&mut self, code: u16) {
        if code != 0 {
            self.drive_fault_code = code;
            if self.fault == Some(fault::DRIVE_STOPPED) {
                self.fault = Some(code);
            }
        }
    }

    /// A statusword from the drive's status TPDO.
    pub fn statusword(&mut self, now: Instant, sw: u16) {
        self.sequencer.handle_statusword(now, Statusword(sw));
        let attained = sw & Statusword::OP_MODE_12 != 0;
        let error = sw & Statusword::OP_MODE_13 != 0;
        match &mut self.homing {
            HomingRun::Switching { started } | HomingRun::Running { started, .. }
                if !attained && !error =>
            {
                *started = true
            }
            HomingRun::Running { started: true, .. } if error => {
                self.homing_failed(HomingFailure::DriveError)
            }
            HomingRun::Running { started: true, .. } if attained => {
                self.homing = HomingRun::Returning { ok: true }
            }
            _ => {}
        }
    }

    /// The mode of operation (6060h) the drive is to be in now: homing (6) from the home
    /// command until the drive reports the end, else the axis' cyclic mode. The engine writes
    /// it by SDO when it differs from the one last written, and reports the outcome with
    /// [`mode_written`](Self::mode_written).
    pub fn wanted_mode(&self) -> i8 {
        match self.homing {
            HomingRun::Switching { .. } | HomingRun::Running { .. } => HOMING_MODE,
            HomingRun::Idle | HomingRun::Returning { .. } => self.cfg.mode.code(),
        }
    }

    /// The engine's write of 6060h = `mode` ended: `Err` with the SDO abort code. Returns true
    /// when the axis has just been homed (the drive's positions changed reference: the engine
    /// starts its unwrapping of 6064h afresh).
    pub fn mode_written(&mut self, mode: i8, result: Result<(), u32>) -> bool {
        match (self.homing, result) {
            (HomingRun::Switching { started }, Ok(())) if mode == HOMING_MODE => {
                self.homing = HomingRun::Running {
                    since_s: self.t_s,
                    started,
                };
            }
            (HomingRun::Returning { ok }, Ok(())) if mode == self.cfg.mode.code() => {
                self.homing = HomingRun::Idle;
                self.homed = ok;
                if ok {
                    // The loop starts afresh from where the drive now says it is.
                    self.controller = make_controller(&self.cfg, self.kind);
                    self.homing_event = Some(HomingEvent::Homed {
                        position_rad: self.position_rad,
                    });
                    return true;
                }
            }
            (HomingRun::Switching { .. }, Err(code)) => {
                // The drive stays in its cyclic mode.
                self.raise(fault::HOMING_FAILED);
                self.homing = HomingRun::Idle;
                self.homing_event = Some(HomingEvent::Failed(HomingFailure::ModeRefused(code)));
            }
            (_, Err(code)) => {
                // Back to the cyclic mode refused: the axis stays faulted, the engine retries.
                self.raise(fault::HOMING_FAILED);
                self.homing_event = Some(HomingEvent::Failed(HomingFailure::ModeRefused(code)));
            }
            _ => {}
        }
        false
    }

    /// What the homing did since the last call, if anything (for the log).
    pub fn take_homing_event(&mut self) -> Option<HomingEvent> {
        self.homing_event.take()
    }

    /// Whether the axis is homed (see the `homed` status bit).
    pub fn is_homed(&self) -> bool {
        self.homed
    }

    fn homing_failed(&mut self, why: HomingFailure) {
        self.raise(fault::HOMING_FAILED);
        self.homing = HomingRun::Returning { ok: false };
        self.homing_event = Some(HomingEvent::Failed(why));
    }

    /// Stops a homing that runs (the drive's bit 4 falls: it stops the method).
    fn interrupt_homing(&mut self) {
        if matches!(
            self.homing,
            HomingRun::Switching { .. } | HomingRun::Running { .. }
        ) {
            self.homing = HomingRun::Returning { ok: false };
            self.homing_event = Some(HomingEvent::Interrupted);
        }
    }

    /// The controlword to send: the sequencer's, with bit 4 (homing operation start) while
    /// the drive runs its homing.
    fn controlword(&self) -> u16 {
        let start = match self.homing {
            HomingRun::Running { .. } => drives::cia402::HOMING_START,
            _ => 0,
        };
        self.sequencer.controlword().0 | start
    }

    /// Moves and gear-ins may start: the axis needs no homing, or is homed.
    fn may_move(&self) -> bool {
        self.homed || !self.cfg.homing.is_some_and(|h| h.required)
    }

    /// A cycle of homing: the drive moves by itself, the gateway follows its position (so the
    /// loop resumes bumplessly where the drive stops) and sends no torque.
    fn homing_cycle(&mut self) -> AxisOutput {
        if let (HomingRun::Running { since_s, .. }, Some(h)) = (self.homing, self.cfg.homing) {
            if self.t_s - since_s >= h.timeout.as_secs_f64() {
                self.homing_failed(HomingFailure::Timeout);
            }
        }
        self.stopped_short = true;
        self.in_window_since = None;
        self.still_since = None;
        self.motion = Motion::Hold(self.position_rad);
        self.reference = AxisReference {
            position_rad: self.position_rad,
            ..Default::default()
        };
        self.last_out = ControlOutput::default();
        self.last_setpoint = self.hold_setpoint();
        AxisOutput {
            controlword: self.controlword(),
            target_torque: 0,
            setpoint: self.last_setpoint,
        }
    }

    fn user_per_rad(&self) -> f64 {
        self.cfg.user_units_per_rad()
    }

    /// Where a move the PLC starts from `start` [rad] ends [rad]: the target itself, or on a
    /// modulo axis the position of the wrapped target reached the way `move_direction` says
    /// (both checked by the register map; a target outside the period holds the axis).
    fn move_target(&self, start: f64, c: &AxisCommand) -> f64 {
        let k = self.user_per_rad();
        let Some(m) = self.cfg.modulo else {
            return c.target_position / k;
        };
        let direction = crate::image::MOVE_DIRECTIONS
            .get(usize::from(c.move_direction))
            .copied()
            .unwrap_or(control::motion::modulo::Direction::Shortest);
        m.move_target(start * k, c.target_position, direction)
            .map_or(start, |t| t / k)
    }

    fn limits(&self, c: &AxisCommand) -> MotionLimits {
        self.cfg
            .move_limits(c.velocity_limit, c.acceleration_limit, c.jerk_limit)
    }

    /// In control: online, not faulted, and the drive in Operation enabled because the gateway
    /// took it there. A drive found in Operation enabled when it comes (back) online (its
    /// heartbeat resumed, a reconnected bus) is not: the gateway first takes it through
    /// Switch on disabled, and a move the PLC starts on a stale "enabled" would be cut short.
    fn enabled(&self) -> bool {
        self.online
            && self.sequencer.state() == Some(drives::cia402::DriveState::OperationEnabled)
            && self.enabled_by_gateway
            && self.fault.is_none()
    }

    /// The drive is in Fault or Fault reaction active.
    fn drive_faulted(&self) -> bool {
        matches!(
            self.sequencer.state(),
            Some(
                drives::cia402::DriveState::Fault | drives::cia402::DriveState::FaultReactionActive
            )
        )
    }

    /// The axis shows a fault (the `fault` status bit): its own or its drive's.
    fn faulted(&self) -> bool {
        self.fault.is_some() || self.drive_faulted()
    }

    fn start_ramp(&mut self, v_target: f64, accel: f64) {
        let (p, v) = (self.reference.position_rad, self.reference.velocity_radps);
        self.motion = Motion::Ramp {
            p,
            v,
            v_target,
            accel,
        };
    }

    /// A jog while its bit is held: ramp to `jog_velocity` in the bit's direction.
    fn jog(&mut self, cmd_bits: u16, c: &AxisCommand, lim: MotionLimits) {
        let dir = jog_direction(cmd_bits);
        let v = (c.jog_velocity / self.user_per_rad()).min(lim.velocity_radps) * dir;
        self.stopped_short = false;
        match &mut self.motion {
            Motion::Ramp {
                v_target, accel, ..
            } => {
                *v_target = v;
                *accel = lim.accel_radps2;
            }
            _ => self.start_ramp(v, lim.accel_radps2),
        }
    }

    /// This cycle's reference `r` kept to the soft limits: if [`SoftLimits::allows`] refuses
    /// it, the motion is replaced by braking from last cycle's reference `prev` at the axis'
    /// acceleration limit (to rest at the limit at the latest), and that is the reference.
    fn keep_to_soft_limits(&mut self, prev: AxisReference, r: AxisReference) -> AxisReference {
        let lim = SoftLimits::of(&self.cfg);
        if lim.allows(
            prev.position_rad,
            prev.velocity_radps,
            r.position_rad,
            r.velocity_radps,
        ) {
            return r;
        }
        if self.generator_active() {
            self.stopped_short = true;
        }
        let dir = if prev.velocity_radps != 0.0 {
            prev.velocity_radps
        } else {
            r.position_rad - prev.position_rad
        };
        self.limit_stopped = if dir > 0.0 { 1.0 } else { -1.0 };
        let (mut p, mut v) = (prev.position_rad, prev.velocity_radps);
        let a = ramp_step(&mut p, &mut v, 0.0, lim.decel_radps2, self.period_s);
        let p = lim.brake_end(prev.position_rad, p);
        self.motion = if v == 0.0 {
            Motion::Hold(p)
        } else {
            Motion::Ramp {
                p,
                v,
                v_target: 0.0,
                accel: lim.decel_radps2,
            }
        };
        AxisReference {
            position_rad: p,
            velocity_radps: v,
            accel_radps2: a,
        }
    }

    /// Sample of the reference at the current time, advancing ramps by one period.
    fn reference_now(&mut self) -> AxisReference {
        let t = self.t_s;
        let dt = self.period_s;
        match &mut self.motion {
            Motion::Hold(p) => AxisReference {
                position_rad: *p,
                ..Default::default()
            },
            Motion::Move(m) => {
                let r = m.sample(t);
                if t >= m.end_s() {
                    // The profile is finished: its end is the target to hold.
                    self.motion = Motion::Hold(r.position_rad);
                }
                r
            }
            Motion::Demo { centre, t0 } => {
                let r = control::trajectory::reversal(t - *t0);
                AxisReference {
                    position_rad: *centre + r.position_rad * DEMO_AMPLITUDE_RAD / 0.1,
                    ..r
                }
            }
            Motion::Gear(g) => {
                let k = self.cfg.user_units_per_rad();
                let out = self.master.and_then(|m| g.step(&m, dt).ok());
                let sp = out.map_or(g.setpoint(), |o| o.setpoint);
                self.gear_status = out.map_or(g.status(), |o| o.status);
                AxisReference {
                    position_rad: sp.position / k,
                    velocity_radps: sp.velocity / k,
                    accel_radps2: sp.acceleration / k,
                }
            }
            Motion::Cam { cam, .. } => {
                let k = self.cfg.user_units_per_rad();
                let Some(m) = self.master else {
                    return AxisReference {
                        position_rad: self.reference.position_rad,
                        ..Default::default()
                    };
                };
                let (sp, st) = cam.step(&m);
                self.cam_status = st;
                if st.ended {
                    // A single table's end: the slave holds it (the table ends at rest).
                    self.cam_ended = true;
                    self.motion = Motion::Hold(sp.position / k);
                }
                AxisReference {
                    position_rad: sp.position / k,
                    velocity_radps: sp.velocity / k,
                    accel_radps2: sp.acceleration / k,
                }
            }
            Motion::Ramp {
                p,
                v,
                v_target,
                accel,
            } => {
                let a = ramp_step(p, v, *v_target, *accel, dt);
                let r = AxisReference {
                    position_rad: *p,
                    velocity_radps: *v,
                    accel_radps2: a,
                };
                if *v == 0.0 && *v_target == 0.0 {
                    self.motion = Motion::Hold(r.position_rad);
                }
                r
            }
        }
    }

    /// Runs one cycle: `cmd` is the PLC's command image (None: no PLC write seen yet).
    pub fn step(
        &mut self,
        now: Instant,
        input: AxisInput,
        cmd: Option<&AxisCommand>,
    ) -> AxisOutput {
        // Measurement. Without this cycle's TPDO the loop does not run on a stale sample: the
        // reference waits and the last torque is held (the drive has it latched anyway), until
        // too many are missing in a row.
        if input.fresh {
            self.missing_in_row = 0;
            self.position_rad = input.position_counts as f64 * self.cfg.rad_per_count();
            self.velocity_radps = f64::from(input.velocity_counts_s) * self.cfg.rad_per_count();
        } else if self.online && self.enabled() {
            self.missing_in_row += 1;
            if self.missing_in_row >= self.max_missing {
                self.raise(fault::TPDO_MISSING);
            } else {
                self.sequencer.handle_timeout(now);
                return AxisOutput {
                    controlword: self.controlword(),
                    target_torque: self.cfg.torque_to_permille(self.last_out.command),
                    setpoint: self.last_setpoint,
                };
            }
        }
        self.t_s += self.period_s;
        self.sequencer.handle_timeout(now);
        while let Some(ev) = self.sequencer.poll_event() {
            match ev {
                SequencerEvent::Reached(Goal::OperationEnabled) => self.enabled_by_gateway = true,
                SequencerEvent::Faulted(_) => {}
                SequencerEvent::Timeout {
                    goal: Goal::OperationEnabled,
                    ..
                } => self.raise(fault::SEQUENCE_TIMEOUT),
                _ => {}
            }
        }
        let cmd_bits = match cmd {
            Some(c) => {
                // A joint is always commanded, by its group: it is the PLC's when the group is.
                self.plc_control |= !self.joint || c.plc;
                c.command
            }
            None if self.demo => self.demo_bits(),
            None => 0,
        };
        let mut rising = cmd_bits & !self.last_command;
        self.last_command = cmd_bits;
        if let Some(c) = cmd {
            // Edges the PLC made between two cycles (set and cleared before the cycle saw it).
            for (k, (bit, count)) in edge_counts(c).into_iter().enumerate() {
                if count != self.last_edges[k] {
                    rising |= bit;
                }
                self.last_edges[k] = count;
            }
        }
        let default_cmd = AxisCommand::default();
        let c = cmd.unwrap_or(&default_cmd);

        // Fault reset (rising edge): only a faulted axis is reset. On a healthy one it is a
        // no-op; CiA 402's fault reset would take its drive through Switch on disabled and
        // restart it (zero torque, a fresh controller) under a running line.
        if rising & cb::FAULT_RESET != 0 && self.faulted() {
            self.fault = None;
            self.needs_reset = false;
            self.drive_fault_code = 0;
            self.missing_in_row = 0;
            self.sequencer.request(now, Goal::FaultReset);
            self.enabled_by_gateway = false;
        }
        if let Some(code) = self.inhibit {
            self.raise(code);
        }
        let drive_faulted = self.drive_faulted();
        let goal = self.sequencer.goal();
        let state = self.sequencer.state();
        let in_op = state == Some(drives::cia402::DriveState::OperationEnabled);
        if !in_op {
            // Enabled by the gateway, out of Operation enabled with nothing asked of it and no
            // fault shown: the drive stopped itself. Enabling it again at once would be a
            // restart nobody commanded (EN 60204-1: no unexpected start-up).
            // (The controlword still asks for Operation enabled: a stop the gateway's own
            // sequence makes, a fault reset's pass through Switch on disabled, is not one.)
            let asking = self.sequencer.controlword().0 & 0x008F == 0x000F;
            // An EMCY that came before the statusword names the cause.
            if self.enabled_by_gateway && asking && goal.is_none() && !drive_faulted && self.online
            {
                self.raise(match self.drive_fault_code {
                    0 => fault::DRIVE_STOPPED,
                    code => code,
                });
            }
            self.enabled_by_gateway = false;
        }
        // Enable / disable.
        let want_enabled =
            cmd_bits & cb::ENABLE != 0 && self.fault.is_none() && !drive_faulted && self.online;
        if want_enabled {
            // Only an enable the gateway walked the drive through counts. A drive found in
            // Operation enabled (it kept its state while offline, or its statusword predates
            // the disable in flight) is taken through Switch on disabled first: taken over as
            // it stands, the disable already sent would land after it and stop it under a
            // running axis (seen on vcan as 0xFF0A after a reset just after a reboot).
            let found_enabled = in_op && !self.enabled_by_gateway;
            if found_enabled {
                if goal.is_none() {
                    self.sequencer.request(now, Goal::Disabled);
                }
            } else if !in_op
                && goal != Some(Goal::OperationEnabled)
                && goal != Some(Goal::FaultReset)
            {
                self.sequencer.request(now, Goal::OperationEnabled);
            }
        } else if self.online
            && !drive_faulted
            && goal != Some(Goal::FaultReset)
            && !matches!(
                state,
                Some(drives::cia402::DriveState::SwitchOnDisabled) | None
            )
            && goal != Some(Goal::Disabled)
        {
            self.sequencer.request(now, Goal::Disabled);
        }

        if !self.enabled() {
            self.interrupt_homing();
            self.drop_cam();
            // Not in control: follow the actual position so enabling is bumpless. A move, jog
            // or ramp under way is lost: the PLC must not see "in position" where it stopped.
            if self.generator_active() {
                self.stopped_short = true;
            }
            self.in_window_since = None;
            self.still_since = None;
            self.limit_stopped = 0.0;
            self.motion = Motion::Hold(self.position_rad);
            self.reference = AxisReference {
                position_rad: self.position_rad,
                ..Default::default()
            };
            self.joint_drive = None;
            if !self.joint && c.controller != self.kind as u16 {
                self.kind = match c.controller {
                    1 => ControllerKind::PidFf,
                    2 => ControllerKind::Pid,
                    _ => ControllerKind::Ii,
                };
                self.controller_used = true;
            }
            // A fresh controller for the next enable, built once, not on every cycle.
            if self.controller_used {
                self.controller = make_controller(&self.cfg, self.kind);
                self.controller_used = false;
            }
            self.last_out = ControlOutput::default();
            self.last_setpoint = self.hold_setpoint();
            return AxisOutput {
                controlword: self.sequencer.controlword().0,
                target_torque: 0,
                setpoint: self.last_setpoint,
            };
        }

        if self.joint {
            let d = self.joint_drive.take().unwrap_or(JointDrive {
                reference: AxisReference {
                    position_rad: self.position_rad,
                    ..Default::default()
                },
                ..Default::default()
            });
            self.reference = d.reference;
            self.settle(d.idle, d.target_rad.filter(|_| d.idle));
            let lim = self.cfg.torque_limit_nm;
            self.last_out = ControlOutput {
                command: d.torque_nm.clamp(-lim, lim),
                unsaturated: d.torque_nm,
                feedback: 0.0,
                feedforward: d.model_nm,
                friction_comp: d.learned_nm,
                estimate: None,
            };
            return self.checked_output();
        }

        // Motion commands.
        let lim = self.limits(c);
        let quick_stop = cmd_bits & cb::QUICK_STOP != 0;
        let halt = cmd_bits & cb::HALT != 0;
        // Homing (MC_Home): from standstill with nothing running; a halt or quick stop ends it.
        if let Some(h) = self.cfg.homing {
            if rising & cb::HOME != 0 && self.homing == HomingRun::Idle && !self.generator_active()
            {
                self.homing = HomingRun::Switching { started: false };
                self.homed = false;
                self.drop_cam();
                self.homing_event = Some(HomingEvent::Started { method: h.method });
            }
        }
        if self.homing != HomingRun::Idle {
            if quick_stop || halt {
                self.interrupt_homing();
            }
            return self.homing_cycle();
        }
        if quick_stop || (halt && !matches!(self.motion, Motion::Hold(_))) {
            self.drop_cam();
            if self.generator_active() {
                self.stopped_short = true;
            }
            let accel = self.cfg.acceleration_limit_rad_s2;
            if !matches!(
                self.motion,
                Motion::Hold(_) | Motion::Ramp { v_target: 0.0, .. }
            ) {
                self.start_ramp(0.0, accel);
            }
        } else if cmd.is_none() && self.demo && self.cfg.master.is_none() {
            if !matches!(self.motion, Motion::Demo { .. }) && self.limit_stopped == 0.0 {
                self.motion = Motion::Demo {
                    centre: self.reference.position_rad,
                    t0: self.t_s,
                };
            }
        } else if rising & cb::GEAR_IN != 0 && self.may_move() {
            self.drop_cam();
            self.gear_in(c, lim);
        } else if rising & cb::GEAR_OUT != 0 && matches!(self.motion, Motion::Gear(_)) {
            // Gear out to a stop (MC_GearOut then MC_Stop): a ramp from the gear's motion.
            self.start_ramp(0.0, lim.accel_radps2);
        } else if rising & cb::CAM_IN != 0 && self.may_move() {
            self.cam_in(c);
        } else if rising & cb::CAM_OUT != 0
            && (self.cam_pending.is_some() || matches!(self.motion, Motion::Cam { .. }))
        {
            // Cam out to a stop (MC_CamOut then MC_Stop): a ramp from the cam's motion.
            self.drop_cam();
            if matches!(self.motion, Motion::Cam { .. }) {
                self.start_ramp(0.0, lim.accel_radps2);
            }
        } else if rising & cb::START_MOVE != 0 && self.may_move() {
            self.drop_cam();
            let start = self.reference.position_rad;
            let target = self.move_target(start, c);
            self.stopped_short = false;
            self.limit_stopped = 0.0;
            self.motion = Motion::Move(PointToPoint::new(start, target, self.t_s, lim));
        } else if cmd_bits & (cb::JOG_POSITIVE | cb::JOG_NEGATIVE) != 0
            && !matches!(self.motion, Motion::Move(_))
        {
            if rising & (cb::JOG_POSITIVE | cb::JOG_NEGATIVE) != 0 {
                self.limit_stopped = 0.0;
                self.drop_cam();
            }
            if self.limit_stopped != jog_direction(cmd_bits) {
                self.jog(cmd_bits, c, lim);
            }
        } else if let Motion::Ramp { v_target, .. } = &mut self.motion {
            if *v_target != 0.0 && cmd_bits & (cb::JOG_POSITIVE | cb::JOG_NEGATIVE) == 0 {
                *v_target = 0.0; // jog released: ramp down
            }
        } else if let Motion::Demo { .. } = self.motion {
            self.motion = Motion::Hold(self.reference.position_rad); // the PLC took over
            self.stopped_short = true;
        }
        // Print-mark registration: while bit 13 is set and the axis is geared in sync, each
        // mark's error becomes a phase shift, started in the correction zone.
        if let Some(reg) = &mut self.registration {
            let ratio = match &self.motion {
                Motion::Gear(g) if self.gear_status.in_sync => g
                    .ratio()
                    .map(|r| f64::from(r.numerator()) / f64::from(r.denominator())),
                _ => None,
            };
            let k = self.cfg.user_units_per_rad();
            let cycle = crate::registration::Cycle {
                on: cmd_bits & cb::REGISTRATION != 0,
                rising: rising & cb::REGISTRATION != 0,
                ratio,
                master: self.master_raw.map(|m| m.position),
                film: self.position_rad * k,
                fresh: input.fresh,
                user_per_count: self.cfg.rad_per_count() * k,
                shifting: self.phasing.is_running(),
            };
            if let (Some(shift), Some(m)) = (reg.step(cycle), self.master_raw) {
                let _busy = self
                    .phasing
                    .start(m.position, shift, reg.phase_distance(shift));
            }
        }
        // A phase shift (MC_Phasing): superimposed on the coupling, from the next cycle.
        if rising & cb::PHASE != 0 && self.coupled() {
            if let Some(m) = self.master_raw {
                let _busy = self
                    .phasing
                    .start(m.position, c.phase_shift, c.phase_distance);
            }
        }
        if !self.coupled() {
            self.phasing = Default::default();
        }
        // Software limits: braked for in time, never passed (see SoftLimits).
        let prev = self.reference;
        self.gear_status = Default::default();
        self.cam_status = Default::default();
        self.engage_due_cam();
        let r = self.reference_now();
        let r = self.keep_to_soft_limits(prev, r);
        self.reference = r;
        let idle = !self.generator_active();
        let target = match self.motion {
            Motion::Hold(p) if !self.stopped_short => Some(p),
            _ => None,
        };
        self.settle(idle, target);
        if self.cfg.mode != DriveMode::Cst {
            // The drive closes the loop on the set-point: no torque of linegate's.
            self.last_out = ControlOutput::default();
            return self.checked_output();
        }

        let meas = AxisMeasurement {
            position_rad: self.position_rad,
            velocity_radps: self.velocity_radps,
            command_applied: self.last_out.command,
            true_friction_nm: None,
        };
        self.last_out = self.controller.step(&meas, &r, self.period_s);
        self.controller_used = true;
        let out = self.checked_output();
        self.monitor_friction(c);
        out
    }

    /// A motion generator runs: a move whose profile is not finished, a jog, a stop ramp or
    /// the demo pattern.
    fn generator_active(&self) -> bool {
        match &self.motion {
            Motion::Hold(_) => false,
            Motion::Move(m) => self.t_s < m.end_s(),
            Motion::Ramp { .. } | Motion::Demo { .. } | Motion::Gear(_) | Motion::Cam { .. } => {
                true
            }
        }
    }

    /// Updates the in-position and standstill timers with this cycle's sample. `idle`: no
    /// motion generator runs; `target`: where the axis is to be in position (`None` while a
    /// generator runs or after a stop cut one short). CiA 402 position window 6067h and
    /// position window time 6068h, PLCopen's standstill; "in position" needs standstill too,
    /// so an axis that passes through its window on arrival (overshooting at a few deg/s) is
    /// not reported there.
    fn settle(&mut self, idle: bool, target: Option<f64>) {
        let t = self.t_s;
        let still = idle && self.velocity_radps.abs() <= self.cfg.standstill_velocity_rad_s;
        self.still_since = still.then(|| self.still_since.unwrap_or(t));
        let in_window = still
            && target
                .is_some_and(|p| (self.position_rad - p).abs() <= self.cfg.position_window_rad);
        self.in_window_since = in_window.then(|| self.in_window_since.unwrap_or(t));
    }

    /// Whether a condition that began at `since` has held for the position window time.
    fn held(&self, since: Option<f64>) -> bool {
        let window_s = self.cfg.position_window_time.as_secs_f64();
        since.is_some_and(|t0| self.t_s - t0 >= window_s - 1e-9)
    }

    /// The output for `last_out`, unless the following error is exceeded: then the axis faults
    /// and commands no torque.
    fn checked_output(&mut self) -> AxisOutput {
        if (self.position_rad - self.reference.position_rad).abs() > self.cfg.following_error_rad {
            self.raise(fault::FOLLOWING_ERROR);
            self.last_out = ControlOutput::default();
            self.last_setpoint = self.hold_setpoint();
            return AxisOutput {
                controlword: self.sequencer.controlword().0,
                target_torque: 0,
                setpoint: self.last_setpoint,
            };
        }
        self.last_setpoint = self.setpoint_of(&self.reference);
        AxisOutput {
            controlword: self.sequencer.controlword().0,
            target_torque: self.cfg.torque_to_permille(self.last_out.command),
            setpoint: self.last_setpoint,
        }
    }

    /// A position [rad] in the drive's counts: its INTEGER32 position wraps, and so does this.
    fn counts(&self, rad: f64) -> i32 {
        (rad / self.cfg.rad_per_count()).round() as i64 as i32
    }

    /// The set-point that holds the axis where it is: its actual position (`csp`), standstill
    /// (`csv`).
    fn hold_setpoint(&self) -> i32 {
        match self.cfg.mode {
            DriveMode::Csp => self.counts(self.position_rad),
            DriveMode::Csv | DriveMode::Cst => 0,
        }
    }

    /// The set-point of reference `r`: its position (`csp`), its velocity with the position
    /// correction (`csv`).
    fn setpoint_of(&self, r: &AxisReference) -> i32 {
        match self.cfg.mode {
            DriveMode::Csp => self.counts(r.position_rad),
            DriveMode::Csv => {
                let v = r.velocity_radps + CSV_POSITION_GAIN * (r.position_rad - self.position_rad);
                (v / self.cfg.rad_per_count())
                    .round()
                    .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
            }
            DriveMode::Cst => 0,
        }
    }

    /// The axis' status for the process image.
    pub fn status(&self) -> AxisStatus {
        let k = self.user_per_rad();
        let mut bits = 0;
        if self.enabled() {
            bits |= sb::ENABLED;
        }
        if self.generator_active() {
            bits |= sb::MOVING;
        }
        let err = self.reference.position_rad - self.position_rad;
        if self.enabled() && self.held(self.in_window_since) {
            bits |= sb::IN_POSITION;
        }
        if self.enabled() && self.held(self.still_since) {
            bits |= sb::STANDSTILL;
        }
        if self.faulted() {
            bits |= sb::FAULT;
        }
        if err.abs() > 0.5 * self.cfg.following_error_rad {
            bits |= sb::WARNING;
        }
        if self.online {
            bits |= sb::BUS_OK;
        }
        if self.plc_control {
            bits |= sb::PLC_CONTROL;
        }
        if self.last_command & cb::QUICK_STOP != 0 {
            bits |= sb::QUICK_STOP_ACTIVE;
        }
        if self.last_command & cb::HALT != 0 {
            bits |= sb::HALT_ACTIVE;
        }
        if self.enabled() && (self.gear_status.coupled || self.cam_status.coupled) {
            bits |= sb::COUPLED;
        }
        if self.enabled() && (self.gear_status.in_sync || self.cam_status.in_sync) {
            bits |= sb::IN_SYNC;
        }
        if self.enabled() && self.cam_pending.is_some() {
            bits |= sb::CAM_WAITING;
        }
        if self.enabled() && self.cam_ended {
            bits |= sb::CAM_ENDED;
        }
        let reg = self
            .registration
            .as_ref()
            .map(|r| r.view())
            .unwrap_or_default();
        let (cam_active, cam_master_position) = match (&self.motion, &self.cam_pending) {
            (Motion::Cam { index, .. }, _) => (index + 1, self.cam_status.table_position),
            (_, Some((pending, index))) => (
                index + 1,
                self.master
                    .map_or(0.0, |m| pending.table_position(m.position)),
            ),
            _ => (0, 0.0),
        };
        if self.homed {
            bits |= sb::HOMED;
        }
        match self.homing {
            HomingRun::Idle => {}
            HomingRun::Switching { .. } | HomingRun::Running { .. } => {
                bits |= sb::HOMING | sb::MOVING
            }
            HomingRun::Returning { .. } => bits |= sb::HOMING,
        }
        let est = self.last_out.estimate.unwrap_or_default();
        let baseline = self
            .monitor
            .as_ref()
            .and_then(|m| m.baseline())
            .unwrap_or_default();
        AxisStatus {
            status: bits,
            drive_state: drive_state_code(self.sequencer.state(), self.online),
            fault_code: self.fault.unwrap_or(self.drive_fault_code),
            actual_position: self.position_rad * k,
            actual_velocity: self.velocity_radps * k,
            following_error: err * k,
            torque_command: self.last_out.command,
            torque_feedback: self.last_out.feedback,
            torque_feedforward: self.last_out.feedforward,
            torque_friction: self.last_out.friction_comp,
            sigma0_estimate: est.sigma0,
            sigma1_estimate: est.sigma1,
            sigma2_estimate: est.sigma2,
            compute_time_us: 0.0,
            friction_condition: self.monitor.as_ref().map_or(0, |m| m.condition().code()),
            friction_drift_pct: self.monitor.as_ref().map_or(0.0, |m| m.levels().1),
            friction_sliding_nm: self
                .monitor
                .as_ref()
                .map_or(0.0, |m| m.levels().0.sliding_nm),
            friction_baseline_nm: baseline.sliding_nm,
            friction_baseline_viscous: baseline.viscous_nm_s_rad,
            cam_active,
            cam_master_position,
            phase_offset: self
                .master_raw
                .map_or(0.0, |m| self.phasing.offset(m.position)),
            phasing: self.phasing.is_running(),
            registration: reg.bits,
            registration_error: reg.last_error,
            registration_correction: reg.last_correction,
            marks_accepted: reg.accepted.min(u64::from(u32::MAX)) as u32,
            marks_missed: reg.missed.min(u64::from(u32::MAX)) as u32,
            marks_ignored: reg.ignored.min(u64::from(u32::MAX)) as u32,
        }
    }

    /// TPDO3 of an axis with `registration`: the touch probe's status (60B9h) and its
    /// positive-edge latch (60BAh), unwrapped to continuous counts.
    pub fn touch_probe(&mut self, status: u16, latch_counts: i64) {
        if let Some(r) = &mut self.registration {
            r.probe(status, latch_counts);
        }
    }

    /// The registration alarm was raised (`true`) or cleared (`false`) since the last call,
    /// with the marks missed in a row.
    pub fn take_registration_alarm(&mut self) -> Option<(bool, u32)> {
        let r = self.registration.as_mut()?;
        r.take_alarm_change().map(|a| (a, r.missed_in_row()))
    }

    /// The reference and the controller output of the last cycle (for traces).
    pub fn last(&self) -> (AxisReference, ControlOutput, f64) {
        (self.reference, self.last_out, self.position_rad)
    }
}
