//! An arm group: two axes of one bus that are the joints of a two-joint arm, controlled
//! together by computed torque compounded with the RBF network (`ct_rbf`) or by computed torque
//! alone (`ct`), each cycle from both joints' TPDOs.
//!
//! The joints keep their own axis runtimes for everything a drive needs (CiA 402 sequence,
//! missing TPDOs, following error, torque limit, faults); the group gives them their enable,
//! their fault resets, and each cycle their reference and torque ([`JointDrive`]). If either
//! joint faults or goes offline, both are disabled (a real arm's brakes then hold it) until the
//! PLC resets the group.
//!
//! Motion, in joint space:
//! - a move: both joints' S-curves planned with their own limits, the shorter one slowed down
//!   in time (velocity limits scaled by `s`, acceleration by `s^2`, jerk by `s^3`) so both
//!   arrive together;
//! - halt and quick stop: both joint velocities ramp to zero at their acceleration limits;
//! - the reference pattern: the paper's test trajectory, from the moment it is started.
use std::time::Duration;

use control::arm::computed_torque::{ComputedTorque, CtOutput, CtRbf, JointReference, WeightBound};
use control::arm::plant::ArmState;
use control::arm::rbf::RbfNetwork;
use control::axis::AxisReference;
use control::trajectory::{MotionLimits, PointToPoint};
use nalgebra::Vector2;

use crate::axis::{ramp_step, JointDrive, SoftLimits};
use crate::image::{
    group_command_bits as gb, group_status_bits as gs, status_bits as sb, AxisCommand, AxisStatus,
    GroupCommand, GroupStatus,
};
use crate::settings::{AxisSettings, GroupController, GroupSettings};

/// The reference pattern: the paper's test trajectory (control-design note section 5).
pub fn pattern(t_s: f64) -> JointReference {
    control::arm::scenarios::reference(t_s)
}

/// Time the joints get to carry out a fault reset before a fault still shown is latched again.
pub const RESET_GRACE_S: f64 = 1.0;

// One per axis, so its size does not matter; boxing the move would allocate in the cycle.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Motion {
    Hold(Vector2<f64>),
    /// Both joints' moves, each sampled at `t0 + (t - t0) * warp[k]`.
    Move {
        moves: [PointToPoint; 2],
        warp: [f64; 2],
        t0: f64,
        end: f64,
    },
    Ramp {
        q: Vector2<f64>,
        v: Vector2<f64>,
        accel: Vector2<f64>,
    },
    Pattern {
        t0: f64,
    },
}

/// What the group needs of its joints each cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GroupInputs {
    /// Joint angles and speeds from this cycle's TPDOs [rad], [rad/s].
    pub q: [f64; 2],
    pub qdot: [f64; 2],
    /// Both TPDOs of this cycle arrived.
    pub fresh: bool,
    /// The joints' status after the last cycle.
    pub joints: [AxisStatus; 2],
    /// The joints are in Operation enabled with their loop closed.
    pub enabled: [bool; 2],
}

/// What the group gives its joints for this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GroupOutputs {
    pub commands: [AxisCommand; 2],
    pub drives: Option<[JointDrive; 2]>,
}

/// The runtime of one arm group.
pub struct GroupRuntime {
    cfg: GroupSettings,
    joints: [AxisSettings; 2],
    kind: GroupController,
    ctrl: CtRbf,
    /// The controller as built (weights zero): copied in at each enable instead of solving
    /// the Lyapunov equation again.
    fresh_ctrl: CtRbf,
    motion: Motion,
    t_s: f64,
    period_s: f64,
    demo: bool,
    plc_control: bool,
    last_command: u16,
    last_edges: (u32, u32),
    /// Fault-reset edges forwarded to the joints.
    reset_out: u32,
    /// The first fault: (code, joint 1 or 2).
    first_fault: Option<(u16, u16)>,
    /// After a fault reset, until when joint faults are not latched (the joints resetting).
    resetting_until: Option<f64>,
    faulted: bool,
    /// A stop (quick stop, halt, the PLC watchdog, a disable) cut a move or the pattern short:
    /// no target to be "in position" at until the next move.
    stopped_short: bool,
    /// A joint's soft limit stopped the motion (see [`SoftLimits`]): a held pattern bit does
    /// not start the pattern again until it is released and set again, or a move starts.
    limit_stopped: bool,
    enabled: bool,
    online: bool,
    reference: JointReference,
    q: Vector2<f64>,
    last: Option<CtOutput>,
    err_sq: Vector2<f64>,
    err_n: u64,
    motion_t0: f64,
}

impl std::fmt::Debug for GroupRuntime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GroupRuntime")
            .field("name", &self.cfg.name)
            .field("enabled", &self.enabled)
            .finish()
    }
}

/// The group's controller; settings validation refuses a group for which this fails.
pub(crate) fn try_controller(
    cfg: &GroupSettings,
) -> Result<CtRbf, control::arm::lyapunov::LyapunovError> {
    let ct = ComputedTorque {
        model: cfg.model,
        kp: cfg.kp,
        kv: cfg.kv,
    };
    CtRbf::new(
        ct,
        RbfNetwork::paper(),
        cfg.lyapunov_q,
        cfg.learning_rate,
        WeightBound::Sigma(cfg.weight_leak),
    )
}

fn controller(cfg: &GroupSettings) -> CtRbf {
    try_controller(cfg).expect("validated: settings refuse a group without a controller")
}

fn zero_reference(q: Vector2<f64>) -> JointReference {
    JointReference {
        q_rad: q,
        qdot_rad_s: Vector2::zeros(),
        qddot_rad_s2: Vector2::zeros(),
    }
}

impl GroupRuntime {
    /// The group `cfg` over the joint axes `joints`, cycling every `period`; `demo` runs the
    /// pattern until the PLC writes.
    pub fn new(
        cfg: GroupSettings,
        joints: [AxisSettings; 2],
        period: Duration,
        demo: bool,
    ) -> Self {
        Self {
            kind: cfg.controller,
            ctrl: controller(&cfg),
            fresh_ctrl: controller(&cfg),
            cfg,
            joints,
            motion: Motion::Hold(Vector2::zeros()),
            t_s: 0.0,
            period_s: period.as_secs_f64(),
            demo,
            plc_control: false,
            last_command: 0,
            last_edges: (0, 0),
            reset_out: 0,
            first_fault: None,
            resetting_until: None,
            faulted: false,
            stopped_short: false,
            limit_stopped: false,
            enabled: false,
            online: false,
            reference: zero_reference(Vector2::zeros()),
            q: Vector2::zeros(),
            last: None,
            err_sq: Vector2::zeros(),
            err_n: 0,
            motion_t0: 0.0,
        }
    }

    pub fn settings(&self) -> &GroupSettings {
        &self.cfg
    }

    /// Indices (into the bus' axes) of joint 1 and joint 2.
    pub fn joints(&self) -> [usize; 2] {
        self.cfg.joints
    }

    fn user_per_rad(&self, k: usize) -> f64 {
        self.joints[k].user_units_per_rad()
    }

    fn limits(&self, k: usize, c: &GroupCommand) -> MotionLimits {
        self.joints[k].move_limits(
            c.velocity_limit[k],
            c.acceleration_limit[k],
            c.jerk_limit[k],
        )
    }

    fn start_motion(&mut self, m: Motion) {
        self.motion = m;
        self.motion_t0 = self.t_s;
        self.err_sq = Vector2::zeros();
        self.err_n = 0;
    }

    fn start_ramp(&mut self) {
        let accel = Vector2::new(
            self.joints[0].acceleration_limit_rad_s2,
            self.joints[1].acceleration_limit_rad_s2,
        );
        self.motion = Motion::Ramp {
            q: self.reference.q_rad,
            v: self.reference.qdot_rad_s,
            accel,
        };
    }

    fn sample(&mut self) -> JointReference {
        let t = self.t_s;
        let dt = self.period_s;
        match &mut self.motion {
            Motion::Hold(q) => zero_reference(*q),
            Motion::Pattern { t0 } => pattern(t - *t0),
            Motion::Move {
                moves,
                warp,
                t0,
                end,
            } => {
                let mut r = zero_reference(Vector2::zeros());
                for k in 0..2 {
                    let s = warp[k];
                    let a = moves[k].sample(*t0 + (t - *t0) * s);
                    r.q_rad[k] = a.position_rad;
                    r.qdot_rad_s[k] = a.velocity_radps * s;
                    r.qddot_rad_s2[k] = a.accel_radps2 * s * s;
                }
                if t >= *end {
                    self.motion = Motion::Hold(r.q_rad);
                    return zero_reference(r.q_rad);
                }
                r
            }
            Motion::Ramp { q, v, accel } => {
                let mut r = zero_reference(Vector2::zeros());
                for k in 0..2 {
                    r.qddot_rad_s2[k] = ramp_step(&mut q[k], &mut v[k], 0.0, accel[k], dt);
                    r.q_rad[k] = q[k];
                    r.qdot_rad_s[k] = v[k];
                }
                if v[0] == 0.0 && v[1] == 0.0 {
                    self.motion = Motion::Hold(r.q_rad);
                }
                r
            }
        }
    }

    /// This cycle's joint-space reference `r` kept to both joints' soft limits: if either
    /// joint's [`SoftLimits::allows`] refuses its step, both joints brake from last cycle's
    /// reference `prev` at their acceleration limits (the stop ramp), and that is the
    /// reference.
    fn keep_to_soft_limits(&mut self, prev: JointReference, r: JointReference) -> JointReference {
        let allowed = (0..2).all(|k| {
            SoftLimits::of(&self.joints[k]).allows(
                prev.q_rad[k],
                prev.qdot_rad_s[k],
                r.q_rad[k],
                r.qdot_rad_s[k],
            )
        });
        if allowed {
            return r;
        }
        if self.moving() {
            self.stopped_short = true;
        }
        self.limit_stopped = true;
        self.reference = prev;
        self.start_ramp();
        let mut r = self.sample();
        for k in 0..2 {
            r.q_rad[k] = SoftLimits::of(&self.joints[k]).brake_end(prev.q_rad[k], r.q_rad[k]);
        }
        match &mut self.motion {
            Motion::Hold(q) | Motion::Ramp { q, .. } => *q = r.q_rad,
            _ => {}
        }
        r
    }

    /// Runs one cycle: `cmd` is the PLC's group command (None: no PLC write seen yet).
    pub fn step(&mut self, inp: &GroupInputs, cmd: Option<&GroupCommand>) -> GroupOutputs {
        let bits = match cmd {
            Some(c) => {
                self.plc_control = true;
                c.command
            }
            None if self.demo => gb::ENABLE | gb::PATTERN,
            None => 0,
        };
        let mut rising = bits & !self.last_command;
        self.last_command = bits;
        if let Some(c) = cmd {
            if c.start_edges != self.last_edges.0 {
                rising |= gb::START_MOVE;
            }
            if c.reset_edges != self.last_edges.1 {
                rising |= gb::FAULT_RESET;
            }
            self.last_edges = (c.start_edges, c.reset_edges);
        }
        let default_cmd = GroupCommand::default();
        let c = cmd.unwrap_or(&default_cmd);

        // Faults: live from the joints (each latches its own until reset); the first one is
        // kept for the PLC until a reset finds both joints healthy.
        self.online = inp.joints.iter().all(|j| j.status & sb::BUS_OK != 0);
        // A reset acts only on a faulted group (a joint faulted, or the first fault still
        // shown): on a healthy one it is a no-op, it neither restarts the joints' drives nor
        // the network's learning.
        let joint_faulted = inp.joints.iter().any(|j| j.status & sb::FAULT != 0);
        if rising & gb::FAULT_RESET != 0 && (joint_faulted || self.first_fault.is_some()) {
            self.reset_out = self.reset_out.wrapping_add(1);
            self.first_fault = None;
            self.resetting_until = Some(self.t_s + RESET_GRACE_S);
        }
        // While the joints carry out a reset, their faults are still shown for a few cycles:
        // no new first fault is latched until they are clear or the grace time is over.
        let all_clear = inp.joints.iter().all(|j| j.status & sb::FAULT == 0);
        if all_clear || self.resetting_until.is_some_and(|t| self.t_s >= t) {
            self.resetting_until = None;
        }
        self.faulted = false;
        for (k, j) in inp.joints.iter().enumerate() {
            // A joint still booting is not a fault (it cannot be enabled yet); one that goes
            // offline while running raises its own fault (heartbeat lost).
            if j.status & sb::FAULT != 0 {
                self.faulted = true;
                if self.first_fault.is_none() && self.resetting_until.is_none() {
                    self.first_fault = Some((j.fault_code, k as u16 + 1));
                }
            }
        }
        let want_enabled = bits & gb::ENABLE != 0 && !self.faulted;
        let joint_cmd = AxisCommand {
            command: if want_enabled {
                crate::image::command_bits::ENABLE
            } else {
                0
            },
            reset_edges: self.reset_out,
            plc: self.plc_control,
            ..Default::default()
        };
        let commands = [joint_cmd; 2];

        if inp.fresh {
            self.q = Vector2::new(inp.q[0], inp.q[1]);
        }
        let was_enabled = self.enabled;
        self.enabled = want_enabled && inp.enabled[0] && inp.enabled[1];
        self.t_s += self.period_s;
        if want_enabled && !self.enabled && (inp.enabled[0] || inp.enabled[1]) {
            // One joint is powered, the other not yet (or the master has not seen it yet):
            // hold where the arm was with computed torque, so the powered joint does not
            // sag while the other's brake may already be released. No learning, no motion.
            let r = self.reference;
            let state = ArmState {
                q_rad: self.q,
                qdot_rad_s: Vector2::new(inp.qdot[0], inp.qdot[1]),
            };
            let out = self.ctrl.ct.command(&state, &r);
            return GroupOutputs {
                commands,
                drives: Some([0, 1].map(|k| JointDrive {
                    reference: AxisReference {
                        position_rad: r.q_rad[k],
                        ..Default::default()
                    },
                    torque_nm: out.tau_nm[k],
                    model_nm: out.tau_nm[k],
                    learned_nm: 0.0,
                    idle: false,
                    target_rad: None,
                })),
            };
        }
        if !self.enabled {
            // Not in control: follow the arm, start afresh when enabled. A motion under way
            // is lost: the PLC must not see "in position" where it stopped.
            if self.moving() {
                self.stopped_short = true;
            }
            self.limit_stopped = false;
            self.motion = Motion::Hold(self.q);
            self.reference = zero_reference(self.q);
            self.ctrl.clone_from(&self.fresh_ctrl);
            self.last = None;
            if cmd.is_some() {
                self.kind = if c.controller == 1 {
                    GroupController::Ct
                } else {
                    GroupController::CtRbf
                };
            }
            return GroupOutputs {
                commands,
                drives: None,
            };
        }
        if !was_enabled {
            self.start_motion(Motion::Hold(self.reference.q_rad));
        }

        // Motion commands.
        let stop = bits & gb::QUICK_STOP != 0
            || (bits & gb::HALT != 0 && !matches!(self.motion, Motion::Hold(_)));
        let stopping = matches!(self.motion, Motion::Ramp { .. } | Motion::Hold(_));
        if stop {
            if self.moving() {
                self.stopped_short = true;
            }
            if !stopping {
                self.start_ramp();
            }
        } else if bits & gb::PATTERN != 0 {
            if rising & gb::PATTERN != 0 {
                self.limit_stopped = false;
            }
            if !matches!(self.motion, Motion::Pattern { .. }) && !self.limit_stopped {
                self.stopped_short = false;
                self.start_motion(Motion::Pattern { t0: self.t_s });
            }
        } else if matches!(self.motion, Motion::Pattern { .. }) {
            self.start_ramp(); // pattern released: stop
        } else if rising & gb::START_MOVE != 0 {
            let t0 = self.t_s;
            let moves = [0, 1].map(|k| {
                let target = c.target_position[k] / self.user_per_rad(k);
                PointToPoint::new(self.reference.q_rad[k], target, t0, self.limits(k, c))
            });
            let durations = [0, 1].map(|k| moves[k].end_s() - t0);
            let longest = durations[0].max(durations[1]);
            let warp = durations.map(|d| if longest > 0.0 { d / longest } else { 1.0 });
            self.stopped_short = false;
            self.limit_stopped = false;
            self.start_motion(Motion::Move {
                moves,
                warp,
                t0,
                end: t0 + longest,
            });
        }
        // Both joints' soft limits: braked for in time, never passed (see SoftLimits).
        let prev = self.reference;
        let r = self.sample();
        let r = self.keep_to_soft_limits(prev, r);
        self.reference = r;

        if inp.fresh || self.last.is_none() {
            let state = ArmState {
                q_rad: self.q,
                qdot_rad_s: Vector2::new(inp.qdot[0], inp.qdot[1]),
            };
            let out = match self.kind {
                GroupController::CtRbf => self.ctrl.step(&state, &r, self.period_s),
                GroupController::Ct => self.ctrl.ct.command(&state, &r),
            };
            self.err_sq += out.e_rad.component_mul(&out.e_rad);
            self.err_n += 1;
            self.last = Some(out);
        }
        let out = self.last.expect("set above");
        let target = self.target();
        let drives = [0, 1].map(|k| JointDrive {
            reference: AxisReference {
                position_rad: r.q_rad[k],
                velocity_radps: r.qdot_rad_s[k],
                accel_radps2: r.qddot_rad_s2[k],
            },
            torque_nm: out.tau_nm[k],
            model_nm: out.tau_nm[k] - out.tau_rbf_nm[k],
            learned_nm: out.tau_rbf_nm[k],
            idle: !self.moving(),
            target_rad: target.map(|q| q[k]),
        });
        GroupOutputs {
            commands,
            drives: Some(drives),
        }
    }

    fn moving(&self) -> bool {
        !matches!(self.motion, Motion::Hold(_))
    }

    /// Where the joints are to be "in position": the held position after a finished move
    /// (its targets), after the pattern or where the group was enabled; `None` while a
    /// motion runs or after a stop cut one short.
    fn target(&self) -> Option<Vector2<f64>> {
        match self.motion {
            Motion::Hold(q) if !self.stopped_short => Some(q),
            _ => None,
        }
    }

    /// The group's status for the process image.
    pub fn status(&self, joints: [&AxisStatus; 2]) -> GroupStatus {
        let mut bits = 0;
        if self.enabled {
            bits |= gs::ENABLED;
        }
        if self.moving() {
            bits |= gs::MOVING;
        }
        if matches!(self.motion, Motion::Pattern { .. }) {
            bits |= gs::PATTERN;
        }
        // Each joint's bit follows the axis rule (its own window and time) against the target
        // the group gave it.
        let all = |bit: u16| joints.iter().all(|j| j.status & bit != 0);
        if self.enabled && self.target().is_some() && all(sb::IN_POSITION) {
            bits |= gs::IN_POSITION;
        }
        if self.enabled && !self.moving() && all(sb::STANDSTILL) {
            bits |= gs::STANDSTILL;
        }
        if self.last_command & gb::HALT != 0 {
            bits |= gs::HALT_ACTIVE;
        }
        if self.last_command & gb::QUICK_STOP != 0 {
            bits |= gs::QUICK_STOP_ACTIVE;
        }
        if self.faulted || self.first_fault.is_some() {
            bits |= gs::FAULT;
        }
        if joints.iter().any(|j| j.status & sb::WARNING != 0) {
            bits |= gs::WARNING;
        }
        if self.online {
            bits |= gs::BUS_OK;
        }
        if self.plc_control {
            bits |= gs::PLC_CONTROL;
        }
        let out = self.last.unwrap_or(CtOutput {
            tau_nm: Vector2::zeros(),
            e_rad: Vector2::zeros(),
            edot_rad_s: Vector2::zeros(),
            accel_cmd_rad_s2: Vector2::zeros(),
            fhat_rad_s2: Vector2::zeros(),
            tau_rbf_nm: Vector2::zeros(),
        });
        let n = self.err_n.max(1) as f64;
        let (code, joint) = self.first_fault.unwrap_or((0, 0));
        GroupStatus {
            status: bits,
            fault_code: code,
            fault_joint: joint,
            // Reference minus actual, like an axis' following error.
            tracking_error: [0, 1].map(|k| -out.e_rad[k] * self.user_per_rad(k)),
            tracking_rms: [0, 1].map(|k| (self.err_sq[k] / n).sqrt() * self.user_per_rad(k)),
            weight_norm: match self.kind {
                GroupController::CtRbf => self.ctrl.net.weights.norm(),
                GroupController::Ct => 0.0,
            },
            torque: [out.tau_nm[0], out.tau_nm[1]],
            torque_rbf: [out.tau_rbf_nm[0], out.tau_rbf_nm[1]],
            motion_time_s: self.t_s - self.motion_t0,
            compute_time_us: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::status_bits;
    use crate::settings::Settings;

    const CONFIG: &str = r#"
[[bus]]
name = "cell"
kind = "sim"
[[bus.axis]]
name = "shoulder"
node_id = 3
limits = { velocity_rad_s = 2.0, acceleration_rad_s2 = 10.0, jerk_rad_s3 = 200.0 }
[[bus.axis]]
name = "elbow"
node_id = 4
limits = { velocity_rad_s = 2.0, acceleration_rad_s2 = 10.0, jerk_rad_s3 = 200.0 }
[[bus.group]]
name = "arm"
joints = ["shoulder", "elbow"]
"#;

    fn group() -> GroupRuntime {
        let s = Settings::from_toml_str(CONFIG, "t.toml", Some(Default::default())).unwrap();
        let bus = &s.buses[0];
        let g = bus.groups[0].clone();
        let joints = g.joints.map(|j| bus.axes[j].clone());
        GroupRuntime::new(g, joints, Duration::from_millis(1), false)
    }

    fn healthy() -> AxisStatus {
        AxisStatus {
            status: status_bits::BUS_OK | status_bits::ENABLED,
            ..Default::default()
        }
    }

    /// Inputs of an arm that follows its reference exactly.
    fn following(g: &GroupRuntime) -> GroupInputs {
        let r = g.reference;
        GroupInputs {
            q: [r.q_rad[0], r.q_rad[1]],
            qdot: [r.qdot_rad_s[0], r.qdot_rad_s[1]],
            fresh: true,
            joints: [healthy(); 2],
            enabled: [true; 2],
        }
    }

    fn cmd(bits: u16) -> GroupCommand {
        GroupCommand {
            command: bits,
            ..Default::default()
        }
    }

    #[test]
    fn a_joint_space_move_makes_both_joints_arrive_together() {
        let mut g = group();
        let mut c = cmd(gb::ENABLE);
        for _ in 0..5 {
            g.step(&following(&g), Some(&c));
        }
        assert!(g.status([&healthy(), &healthy()]).status & gs::ENABLED != 0);
        // Joint 1 moves 20 deg, joint 2 moves 90 deg: joint 1 alone would be there first.
        c.target_position = [20.0, 90.0];
        c.start_edges += 1;
        let targets = [20f64.to_radians(), 90f64.to_radians()];
        let mut arrived: [Option<usize>; 2] = [None; 2];
        let mut peak_v1: f64 = 0.0;
        for k in 0..10_000 {
            let out = g.step(&following(&g), Some(&c));
            let d = out.drives.expect("enabled");
            peak_v1 = peak_v1.max(d[0].reference.velocity_radps.abs());
            for j in 0..2 {
                if arrived[j].is_none() && (d[j].reference.position_rad - targets[j]).abs() < 1e-9 {
                    arrived[j] = Some(k);
                }
            }
            if arrived.iter().all(Option::is_some) {
                break;
            }
        }
        let [a, b] = arrived.map(|a| a.expect("both joints reach their targets"));
        assert!(
            a.abs_diff(b) <= 1,
            "joint 1 at cycle {a}, joint 2 at cycle {b}"
        );
        assert!(a > 1000, "the 90 deg joint sets the time ({a} ms)");
        // Joint 1 was slowed down, not run at its own limit.
        assert!(peak_v1 < 1.0, "joint 1 peak speed {peak_v1} rad/s");
        assert_eq!(g.status([&healthy(), &healthy()]).status & gs::MOVING, 0);
    }

    /// The joints' commands say whether the PLC commands the group: while the group runs its
    /// demo they are not the PLC's (before, each joint showed "PLC in control" from the start,
    /// since a joint is always commanded), after the PLC's first write they are.
    #[test]
    fn the_joints_are_the_plcs_only_once_the_group_is() {
        let s = Settings::from_toml_str(CONFIG, "t.toml", Some(Default::default())).unwrap();
        let bus = &s.buses[0];
        let joints = bus.groups[0].joints.map(|j| bus.axes[j].clone());
        let mut g = GroupRuntime::new(
            bus.groups[0].clone(),
            joints.clone(),
            Duration::from_millis(1),
            true,
        );
        let mut joint =
            crate::axis::AxisRuntime::new(joints[0].clone(), Duration::from_millis(1), false, 3);
        joint.make_joint();
        let input = crate::axis::AxisInput {
            position_counts: 0,
            velocity_counts_s: 0,
            fresh: true,
        };
        let now = drives::Instant(0);
        let out = g.step(&following(&g), None);
        assert!(out.commands.iter().all(|c| !c.plc), "{:?}", out.commands);
        joint.step(now, input, Some(&out.commands[0]));
        assert_eq!(joint.status().status & status_bits::PLC_CONTROL, 0);
        let out = g.step(&following(&g), Some(&cmd(gb::ENABLE)));
        assert!(out.commands.iter().all(|c| c.plc), "{:?}", out.commands);
        joint.step(now, input, Some(&out.commands[0]));
        assert_ne!(joint.status().status & status_bits::PLC_CONTROL, 0);
    }

    #[test]
    fn a_fault_of_one_joint_stops_both_until_a_reset() {
        let mut g = group();
        let mut c = cmd(gb::ENABLE);
        let out = g.step(&following(&g), Some(&c));
        assert_eq!(out.commands[0].command, crate::image::command_bits::ENABLE);
        let mut inp = following(&g);
        inp.joints[1] = AxisStatus {
            status: status_bits::BUS_OK | status_bits::FAULT,
            fault_code: crate::axis::fault::FOLLOWING_ERROR,
            ..Default::default()
        };
        inp.enabled[1] = false;
        let out = g.step(&inp, Some(&c));
        assert_eq!(
            out.commands.map(|c| c.command),
            [0, 0],
            "both joints disabled"
        );
        assert!(out.drives.is_none());
        let st = g.status([&inp.joints[0], &inp.joints[1]]);
        assert!(st.status & gs::FAULT != 0);
        assert_eq!((st.fault_code, st.fault_joint), (0xFF03, 2));
        // The joint recovers (its own reset); the group keeps the fault shown until reset.
        let out = g.step(&following(&g), Some(&c));
        assert_eq!(
            out.commands.map(|c| c.command),
            [1, 1],
            "enable passes again"
        );
        assert!(g.status([&healthy(), &healthy()]).status & gs::FAULT != 0);
        c.reset_edges += 1;
        // The joint still shows its fault for a few cycles while it resets.
        for _ in 0..5 {
            let out = g.step(&inp, Some(&c));
            assert_eq!(
                out.commands[0].reset_edges, 1,
                "the reset reaches the joints"
            );
        }
        g.step(&following(&g), Some(&c));
        assert_eq!(g.status([&healthy(), &healthy()]).status & gs::FAULT, 0);
        assert_eq!(g.status([&healthy(), &healthy()]).fault_joint, 0);
        // A fault that persists past the grace time is latched again.
        c.reset_edges += 1;
        for _ in 0..1100 {
            g.step(&inp, Some(&c));
        }
        assert_eq!(g.status([&inp.joints[0], &inp.joints[1]]).fault_joint, 2);
    }

    #[test]
    fn joints_still_booting_are_not_a_fault() {
        let mut g = group();
        let mut inp = following(&g);
        inp.joints = [AxisStatus::default(); 2]; // offline, no fault
        inp.enabled = [false; 2];
        inp.fresh = false;
        for _ in 0..10 {
            g.step(&inp, Some(&cmd(gb::ENABLE)));
        }
        let st = g.status([&inp.joints[0], &inp.joints[1]]);
        assert_eq!(st.status & (gs::FAULT | gs::BUS_OK), 0, "{st:?}");
        assert_eq!(st.fault_joint, 0);
    }

    #[test]
    fn the_pattern_is_the_papers_reference_from_its_start() {
        let mut g = group();
        let c = cmd(gb::ENABLE);
        g.step(&following(&g), Some(&c));
        let c = cmd(gb::ENABLE | gb::PATTERN);
        let mut last = None;
        for _ in 0..500 {
            last = g.step(&following(&g), Some(&c)).drives;
        }
        let d = last.unwrap();
        let want = pattern(0.499);
        for (k, dk) in d.iter().enumerate() {
            assert!((dk.reference.position_rad - want.q_rad[k]).abs() < 1e-9);
        }
        let st = g.status([&healthy(), &healthy()]);
        assert!(st.status & gs::PATTERN != 0);
        assert!(
            (st.motion_time_s - 0.499).abs() < 1e-9,
            "{}",
            st.motion_time_s
        );
        // Released: the joints ramp to rest and hold.
        let c = cmd(gb::ENABLE);
        for _ in 0..2000 {
            g.step(&following(&g), Some(&c));
        }
        assert_eq!(g.status([&healthy(), &healthy()]).status & gs::MOVING, 0);
    }

    #[test]
    fn ct_rbf_learns_and_ct_does_not() {
        for (controller, learns) in [(0, true), (1, false)] {
            let mut g = group();
            let mut c = cmd(0);
            c.controller = controller;
            g.step(&following(&g), Some(&c));
            c.command = gb::ENABLE | gb::PATTERN;
            let mut inp = following(&g);
            for _ in 0..200 {
                // A held arm: the error the network sees persists.
                g.step(&inp, Some(&c));
                inp.enabled = [true; 2];
            }
            let w = g.status([&healthy(), &healthy()]).weight_norm;
            assert_eq!(w > 0.0, learns, "controller {controller}: weight norm {w}");
        }
    }

    /// A reset acts only on a faulted group: on a healthy, enabled one that is learning, its
    /// rising edge (a bit or a count) is not passed to the joints and keeps the weights.
    #[test]
    fn a_fault_reset_of_a_healthy_group_changes_nothing() {
        let (mut a, mut b) = (group(), group());
        let c = cmd(gb::ENABLE | gb::PATTERN);
        let mut reset = c;
        let inp = following(&a); // a held arm: the network keeps learning
        for k in 0..400 {
            match k {
                100 => reset.command |= gb::FAULT_RESET,
                150 => reset.command = c.command,
                200 => reset.reset_edges += 1,
                _ => {}
            }
            let (oa, ob) = (a.step(&inp, Some(&c)), b.step(&inp, Some(&reset)));
            assert_eq!(oa, ob, "cycle {k}");
            assert_eq!(
                ob.commands[0].reset_edges, 0,
                "cycle {k}: no reset to the joints"
            );
            let st = b.status([&healthy(), &healthy()]);
            assert_eq!(a.status([&healthy(), &healthy()]), st, "cycle {k}");
            assert!(st.status & gs::ENABLED != 0, "cycle {k}");
        }
        assert!(b.status([&healthy(), &healthy()]).weight_norm > 0.0);
    }

    /// The joints get a target (the axis rule's "in position" needs one) only while the group
    /// is idle after a finished move or where it was enabled; never during or after a stop
    /// that cut a move short. The group's bit needs both, whatever the joints claim.
    #[test]
    fn a_stop_in_the_middle_of_a_move_leaves_no_target_until_the_next_move() {
        let claims = AxisStatus {
            status: healthy().status | status_bits::IN_POSITION | status_bits::STANDSTILL,
            ..Default::default()
        };
        let bits = |g: &GroupRuntime| g.status([&claims, &claims]).status;
        for (what, stop, active) in [
            ("quick stop", gb::QUICK_STOP, gs::QUICK_STOP_ACTIVE),
            ("halt", gb::HALT, gs::HALT_ACTIVE),
        ] {
            let mut g = group();
            let mut c = cmd(gb::ENABLE);
            let d = g.step(&following(&g), Some(&c)).drives.unwrap();
            assert!(
                d[0].idle && d[0].target_rad.is_some(),
                "{what}: held where enabled"
            );
            c.target_position = [20.0, 90.0];
            c.start_edges += 1;
            for _ in 0..300 {
                let d = g.step(&following(&g), Some(&c)).drives.unwrap();
                assert!(!d[0].idle && d[1].target_rad.is_none(), "{what}: moving");
                assert_eq!(bits(&g) & (gs::IN_POSITION | gs::STANDSTILL), 0, "{what}");
            }
            let mut stopped = c;
            stopped.command |= stop;
            for k in 0..2000 {
                let d = g.step(&following(&g), Some(&stopped)).drives.unwrap();
                assert!(
                    d[0].target_rad.is_none() && d[1].target_rad.is_none(),
                    "{what} {k}"
                );
                assert_eq!(bits(&g) & (gs::IN_POSITION | active), active, "{what} {k}");
            }
            assert_ne!(bits(&g) & gs::STANDSTILL, 0, "{what}: at rest");
            for _ in 0..100 {
                let d = g.step(&following(&g), Some(&c)).drives.unwrap();
                assert!(
                    d[0].target_rad.is_none(),
                    "{what} released: still no target"
                );
                assert_eq!(bits(&g) & gs::IN_POSITION, 0, "{what} released");
            }
            c.start_edges += 1;
            for _ in 0..3000 {
                g.step(&following(&g), Some(&c));
            }
            let d = g.step(&following(&g), Some(&c)).drives.unwrap();
            let want = [20f64.to_radians(), 90f64.to_radians()];
            for k in 0..2 {
                assert!(
                    (d[k].target_rad.unwrap() - want[k]).abs() < 1e-9,
                    "{what}: {d:?}"
                );
            }
            assert_ne!(
                bits(&g) & gs::IN_POSITION,
                0,
                "{what}: the next move arrived"
            );
        }
    }

    /// The group `CONFIG` with joint 1's soft limits at `min..max` rad.
    fn group_limited(min: f64, max: f64) -> GroupRuntime {
        let text = CONFIG.replacen(
            "limits = { velocity_rad_s = 2.0,",
            &format!(
                "limits = {{ soft_min_rad = {min:?}, soft_max_rad = {max:?}, velocity_rad_s = 2.0,"
            ),
            1,
        );
        let s = Settings::from_toml_str(&text, "t.toml", Some(Default::default())).unwrap();
        let bus = &s.buses[0];
        let g = bus.groups[0].clone();
        let joints = g.joints.map(|j| bus.axes[j].clone());
        GroupRuntime::new(g, joints, Duration::from_millis(1), false)
    }

    /// The pattern takes joint 1 from 1.0 to 1.2 rad; with its soft maximum at 1.1 rad the
    /// group brakes for it at the joints' acceleration limits (10 rad/s^2) and holds there:
    /// joint 1's reference never passes the limit and its velocity never changes faster than
    /// the limit allows; the held pattern bit does not start the pattern again (it would jump
    /// back to its start), and after a release a move back runs.
    #[test]
    fn the_pattern_brakes_for_a_joint_soft_limit_and_holds_at_it() {
        let mut g = group_limited(-1.0, 1.1);
        let mut c = cmd(gb::ENABLE);
        g.step(&following(&g), Some(&c));
        c.command = gb::ENABLE | gb::PATTERN;
        let mut last_v: Option<f64> = None;
        let mut peak = f64::MIN;
        for k in 0..3000 {
            let d = g.step(&following(&g), Some(&c)).drives.unwrap();
            let (q, v) = (d[0].reference.position_rad, d[0].reference.velocity_radps);
            peak = peak.max(q);
            assert!(q <= 1.1 + 1e-9, "cycle {k}: joint 1 reference at {q} rad");
            if let Some(lv) = last_v.filter(|_| k > 0) {
                assert!(
                    (v - lv).abs() <= 10.0 * 1e-3 + 1e-9,
                    "cycle {k}: joint 1 velocity {lv} -> {v} rad/s in one cycle"
                );
            }
            last_v = Some(v);
        }
        assert!(peak > 1.09, "it went up to the limit: {peak}");
        let st = g.status([&healthy(), &healthy()]);
        assert_eq!(
            st.status & (gs::MOVING | gs::PATTERN),
            0,
            "held at the limit: {st:?}"
        );
        // Released, then a move back.
        c.command = gb::ENABLE;
        g.step(&following(&g), Some(&c));
        c.target_position = [0.5f64.to_degrees(), 45.0];
        c.start_edges += 1;
        for _ in 0..5000 {
            g.step(&following(&g), Some(&c));
        }
        let q = g.reference.q_rad;
        assert!(
            (q[0] - 0.5).abs() < 1e-9 && (q[1] - 45f64.to_radians()).abs() < 1e-9,
            "{q}"
        );
    }

    /// Joint 1 beyond its soft maximum when enabled: a move back towards the range runs; a
    /// move out past the limit (the register map refuses such a target; the group guards
    /// anyway) stops at the limit.
    #[test]
    fn beyond_a_joint_soft_limit_only_motion_back_is_accepted() {
        let mut g = group_limited(-1.0, 1.1);
        let mut inp = following(&g);
        inp.q = [1.5, 0.0];
        inp.enabled = [false; 2]; // the joints' drives switching on
        let mut c = cmd(gb::ENABLE);
        g.step(&inp, Some(&c));
        inp.enabled = [true; 2];
        g.step(&inp, Some(&c));
        assert_eq!(g.reference.q_rad[0], 1.5, "holds where it was enabled");
        c.target_position = [1.0f64.to_degrees(), 0.0];
        c.start_edges += 1;
        for _ in 0..3000 {
            g.step(&following(&g), Some(&c));
        }
        assert!(
            (g.reference.q_rad[0] - 1.0).abs() < 1e-9,
            "{}",
            g.reference.q_rad
        );
        c.target_position = [1.6f64.to_degrees(), 0.0];
        c.start_edges += 1;
        for _ in 0..3000 {
            let d = g.step(&following(&g), Some(&c)).drives.unwrap();
            assert!(d[0].reference.position_rad <= 1.1 + 1e-9, "{d:?}");
        }
        assert!(g.reference.q_rad[0] > 1.09, "{}", g.reference.q_rad);
    }
}
