//! How the drives and heater nodes supervise the gateway, so that each reaches a safe state by
//! itself when the gateway stops (killed, hung, cable cut, power loss of the PC).
//!
//! The gateway is a node on each bus (`[bus.master] node_id`, default 127) that produces its own
//! heartbeat (CiA 301 §7.2.8.3.2.2) from the bus thread: a stalled cycle stops it as surely as a
//! dead process. At boot each node is configured to watch it:
//! - **1016h sub 1** consumer heartbeat time: `(master node id << 16) | timeout_ms`
//!   (CiA 301 §7.5.2.20); a missed heartbeat is a communication error, EMCY 8130h;
//! - **1400h sub 5** event timer of the torque RPDO, used by the drive as deadline monitoring
//!   (CiA 301 §7.5.2.35): no RPDO within it is EMCY 8250h;
//! - **6007h** abort connection option code (CiA 402 §6.5.1, drives only): what the drive does on
//!   such an error while in Operation enabled: 1 fault, 2 disable voltage, 3 quick stop;
//! - **6085h** quick stop deceleration (CiA 402 §6.5.13, drives only), the axis' acceleration
//!   limit, so that the time to rest is known (see [`NodeSupervision::protection`]);
//! - **1029h sub 1** error behaviour on a communication error (CiA 301 §7.5.2.32): 1, no change of
//!   NMT state, so that the drive's CiA 402 reaction (6007h) is what acts and the gateway can
//!   bring it back without a new boot;
//! - heater nodes (CiA 401 style): **6443h sub 1** analogue output error mode = 1 (go to the
//!   error value on an error) and **6444h sub 1** analogue output error value = 0 (power 0).
//!
//! A node that lacks the objects that make it supervised is reported at boot by name, and the
//! gateway refuses to enable it unless the configuration says `allow_unsupervised = true` for it.
//! This is not a functional-safety (SIL) function: it is what a CANopen drive offers, set up.
use std::time::Duration;

use drives::{CanFrame, Instant};

use crate::settings::{AxisSettings, HeaterSettings};

/// CiA 402 6007h, abort connection option code: the drive's reaction to a communication error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommErrorReaction {
    /// 1: the drive goes to Fault (through Fault reaction active).
    Fault,
    /// 2: disable voltage: torque off at once, the axis coasts (or its brake holds it).
    DisableVoltage,
    /// 3: quick stop: the drive ramps to rest at 6085h.
    QuickStop,
}

impl CommErrorReaction {
    /// The 6007h value.
    pub fn code(self) -> i16 {
        match self {
            CommErrorReaction::Fault => 1,
            CommErrorReaction::DisableVoltage => 2,
            CommErrorReaction::QuickStop => 3,
        }
    }

    /// The configuration's spelling.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "fault" => Some(CommErrorReaction::Fault),
            "disable_voltage" => Some(CommErrorReaction::DisableVoltage),
            "quick_stop" => Some(CommErrorReaction::QuickStop),
            _ => None,
        }
    }

    /// In words, for `check` and the log.
    pub fn describe(self) -> &'static str {
        match self {
            CommErrorReaction::Fault => "fault (ramp to rest, then Fault)",
            CommErrorReaction::DisableVoltage => "disable voltage (torque off, the axis coasts)",
            CommErrorReaction::QuickStop => "quick stop (ramp to rest)",
        }
    }
}

/// `[bus.master]`, validated: the gateway as a node its drives watch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MasterSettings {
    /// The gateway's node id on this bus (its heartbeat COB-ID is 700h + it).
    pub node_id: u8,
    /// Heartbeat period of the gateway; `None`: no heartbeat (and no 1016h entry).
    pub heartbeat: Option<Duration>,
    /// Consumer time written into each node's 1016h (longer than `heartbeat`).
    pub consumer_timeout: Option<Duration>,
    /// Deadline of the torque RPDO (1400h sub 5); `None`: not monitored.
    pub rpdo_deadline: Option<Duration>,
}

impl MasterSettings {
    /// Whether a node can detect the gateway's stop at all.
    pub fn detects_a_stop(&self) -> bool {
        self.consumer_timeout.is_some() || self.rpdo_deadline.is_some()
    }
}

/// The gateway's heartbeat producer (CiA 301 §7.2.8.3.2.2): state Operational (05h) every
/// period. Driven by the bus cycle: [`MasterHeartbeat::poll`] each cycle.
#[derive(Debug, Clone)]
pub struct MasterHeartbeat {
    frame: CanFrame,
    period: Duration,
    next: Option<Instant>,
}

impl MasterHeartbeat {
    /// The producer of `node_id` (1..=127) every `period`.
    pub fn new(node_id: u8, period: Duration) -> Self {
        let frame = CanFrame::new(0x700 + u16::from(node_id & 0x7F), &[0x05])
            .expect("a one-byte heartbeat frame is valid");
        Self {
            frame,
            period,
            next: None,
        }
    }

    /// The heartbeat frame when one is due at `now` (the first at once). After a stall the
    /// next one is a period after this one, not a burst of the missed ones.
    pub fn poll(&mut self, now: Instant) -> Option<CanFrame> {
        if self.next.is_some_and(|t| now < t) {
            return None;
        }
        // A period after the last one, or after now if that is already past (a stall).
        let next = self.next.unwrap_or(now) + self.period;
        self.next = Some(if next > now { next } else { now + self.period });
        Some(self.frame)
    }
}

/// The supervision a node's boot sets up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeSupervision {
    pub master_node_id: u8,
    /// 1016h sub 1 consumer time [ms], `None`: not written.
    pub consumer_timeout_ms: Option<u16>,
    /// 1400h sub 5 of the RPDO [ms], `None`: not written.
    pub rpdo_deadline_ms: Option<u16>,
    /// 6007h, for a drive; `None` for a heater node.
    pub reaction: Option<CommErrorReaction>,
    /// 6085h [counts/s^2, motor side], for a drive.
    pub quick_stop_decel_counts_s2: Option<u32>,
    /// The node may run without supervision (a visible choice of the configuration).
    pub allow_unsupervised: bool,
}

/// One supervision object the boot writes, and what it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisionObject {
    pub index: u16,
    pub sub: u8,
    pub name: &'static str,
}

pub const CONSUMER_HEARTBEAT: SupervisionObject = SupervisionObject {
    index: 0x1016,
    sub: 1,
    name: "1016h.01 consumer heartbeat time",
};
pub const RPDO_DEADLINE: SupervisionObject = SupervisionObject {
    index: 0x1400,
    sub: 5,
    name: "1400h.05 RPDO1 event timer (deadline)",
};
pub const ABORT_CONNECTION: SupervisionObject = SupervisionObject {
    index: 0x6007,
    sub: 0,
    name: "6007h abort connection option code",
};
pub const ERROR_BEHAVIOUR: SupervisionObject = SupervisionObject {
    index: 0x1029,
    sub: 1,
    name: "1029h.01 error behaviour (communication error)",
};
pub const OUTPUT_ERROR_MODE: SupervisionObject = SupervisionObject {
    index: 0x6443,
    sub: 1,
    name: "6443h.01 analogue output error mode",
};
pub const OUTPUT_ERROR_VALUE: SupervisionObject = SupervisionObject {
    index: 0x6444,
    sub: 1,
    name: "6444h.01 analogue output error value",
};

fn ms(d: Duration) -> u16 {
    d.as_millis().min(65_535) as u16
}

impl NodeSupervision {
    /// What the boot of axis `a` sets up.
    pub fn for_axis(m: &MasterSettings, a: &AxisSettings) -> Self {
        NodeSupervision {
            master_node_id: m.node_id,
            consumer_timeout_ms: m.consumer_timeout.map(ms),
            rpdo_deadline_ms: m.rpdo_deadline.map(ms),
            reaction: Some(a.comm_error_reaction),
            quick_stop_decel_counts_s2: Some(
                (a.acceleration_limit_rad_s2 / a.rad_per_count())
                    .round()
                    .clamp(1.0, f64::from(u32::MAX)) as u32,
            ),
            allow_unsupervised: a.allow_unsupervised,
        }
    }

    /// What the boot of heater node `h` on a bus of period `cycle` sets up. Its RPDO comes once
    /// per loop period (every that many SYNCs, so later when SYNC is late), so its deadline is at
    /// least ten of them: a jaw's temperature moves by tenths of a kelvin in that time, and the
    /// heartbeat (1016h) catches a dead gateway sooner anyway.
    pub fn for_heater(m: &MasterSettings, h: &HeaterSettings, cycle: Duration) -> Self {
        NodeSupervision {
            master_node_id: m.node_id,
            consumer_timeout_ms: m.consumer_timeout.map(ms),
            rpdo_deadline_ms: m
                .rpdo_deadline
                .map(|d| ms(d.max(cycle * 10 * u32::from(h.period_cycles)))),
            reaction: None,
            quick_stop_decel_counts_s2: None,
            allow_unsupervised: h.allow_unsupervised,
        }
    }

    /// Whether a node that lacks the objects in `missing` (of those the boot wrote) still
    /// reaches a safe state by itself when the gateway stops: it must detect the stop (1016h or
    /// the RPDO deadline) and react (a drive: 6007h; a heater node: 6443h and 6444h).
    pub fn is_supervised(&self, missing: &[SupervisionObject]) -> bool {
        let has = |o: &SupervisionObject| !missing.contains(o);
        let detects = (self.consumer_timeout_ms.is_some() && has(&CONSUMER_HEARTBEAT))
            || (self.rpdo_deadline_ms.is_some() && has(&RPDO_DEADLINE));
        let reacts = if self.reaction.is_some() {
            has(&ABORT_CONNECTION)
        } else {
            has(&OUTPUT_ERROR_MODE) && has(&OUTPUT_ERROR_VALUE)
        };
        detects && reacts
    }

    /// Worst-case time from the gateway's last frame to the drive's detection of the stop: the
    /// shorter of the RPDO deadline (plus the period of the RPDO, `rpdo_period`) and the
    /// heartbeat consumer time (the gateway may die just after a heartbeat).
    pub fn detection(&self, rpdo_period: Duration) -> Option<Duration> {
        let hb = self
            .consumer_timeout_ms
            .map(|ms| Duration::from_millis(u64::from(ms)));
        let dl = self
            .rpdo_deadline_ms
            .map(|ms| Duration::from_millis(u64::from(ms)) + rpdo_period);
        match (hb, dl) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// What protects the node when the gateway stops, and the worst-case time until it is at
    /// rest (a drive moving at `velocity_limit_rad_s` decelerating at `decel_rad_s2`) or its
    /// output is safe (a heater), for `linegate check`.
    pub fn protection(
        &self,
        rpdo_period: Duration,
        velocity_limit_rad_s: f64,
        decel_rad_s2: f64,
    ) -> Protection {
        let detection = self.detection(rpdo_period);
        let mut by = Vec::new();
        if let Some(ms) = self.consumer_timeout_ms {
            by.push(format!(
                "heartbeat of node {} watched ({ms} ms, 1016h)",
                self.master_node_id
            ));
        }
        if let Some(ms) = self.rpdo_deadline_ms {
            by.push(format!("RPDO deadline {ms} ms (1400h.05)"));
        }
        let (reaction, ramp) = match self.reaction {
            Some(r @ (CommErrorReaction::QuickStop | CommErrorReaction::Fault)) => (
                r.describe().to_string(),
                Some(Duration::from_secs_f64(
                    (velocity_limit_rad_s / decel_rad_s2).max(0.0),
                )),
            ),
            Some(r @ CommErrorReaction::DisableVoltage) => (r.describe().to_string(), None),
            None => ("power to 0 (6443h/6444h)".to_string(), Some(Duration::ZERO)),
        };
        let bound = match (detection, ramp) {
            (Some(d), Some(r)) => Some(d + r),
            _ => None,
        };
        Protection {
            by,
            reaction,
            detection,
            bound,
        }
    }
}

/// What `check` prints for one node.
#[derive(Debug, Clone, PartialEq)]
pub struct Protection {
    /// What detects the gateway's stop.
    pub by: Vec<String>,
    /// What the node then does.
    pub reaction: String,
    pub detection: Option<Duration>,
    /// Detection plus the ramp to rest; `None` when no bound follows from the drive (a coasting
    /// axis, or nothing detects the stop).
    pub bound: Option<Duration>,
}

/// Whether an EMCY code is a communication error that means the node lost the gateway (CiA 301
/// table 21: 8130h life guard or heartbeat error, 8250h RPDO timeout).
pub fn is_master_loss_emcy(code: u16) -> bool {
    matches!(code, 0x8130 | 0x8250)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_heartbeat_is_sent_at_once_then_every_period_and_never_in_a_burst() {
        let t0 = Instant::from_micros(1_000_000);
        let mut hb = MasterHeartbeat::new(127, Duration::from_millis(100));
        let f = hb.poll(t0).expect("the first at once");
        assert_eq!((f.std_id(), f.data()), (Some(0x77F), &[0x05][..]));
        assert!(hb.poll(t0 + Duration::from_millis(99)).is_none());
        assert!(hb.poll(t0 + Duration::from_millis(100)).is_some());
        // A 2 s stall: one heartbeat, then the period again.
        let late = t0 + Duration::from_millis(2100);
        assert!(hb.poll(late).is_some());
        assert!(hb.poll(late + Duration::from_millis(1)).is_none());
        assert!(hb.poll(late + Duration::from_millis(100)).is_some());
    }

    fn drive() -> NodeSupervision {
        NodeSupervision {
            master_node_id: 127,
            consumer_timeout_ms: Some(300),
            rpdo_deadline_ms: Some(10),
            reaction: Some(CommErrorReaction::QuickStop),
            quick_stop_decel_counts_s2: Some(1000),
            allow_unsupervised: false,
        }
    }

    #[test]
    fn a_drive_is_supervised_when_it_detects_the_stop_and_reacts() {
        let s = drive();
        assert!(s.is_supervised(&[]));
        assert!(s.is_supervised(&[RPDO_DEADLINE, ERROR_BEHAVIOUR]));
        assert!(s.is_supervised(&[CONSUMER_HEARTBEAT]));
        assert!(!s.is_supervised(&[CONSUMER_HEARTBEAT, RPDO_DEADLINE]));
        assert!(!s.is_supervised(&[ABORT_CONNECTION]));
        let heater = NodeSupervision {
            reaction: None,
            ..s
        };
        assert!(heater.is_supervised(&[]));
        assert!(!heater.is_supervised(&[OUTPUT_ERROR_VALUE]));
        let nothing = NodeSupervision {
            consumer_timeout_ms: None,
            rpdo_deadline_ms: None,
            ..s
        };
        assert!(!nothing.is_supervised(&[]));
    }

    #[test]
    fn the_bound_is_the_shorter_detection_plus_the_ramp() {
        let p = drive().protection(Duration::from_millis(1), 10.0, 100.0);
        assert_eq!(p.detection, Some(Duration::from_millis(11)));
        assert_eq!(p.bound, Some(Duration::from_millis(111)));
        let coast = NodeSupervision {
            reaction: Some(CommErrorReaction::DisableVoltage),
            ..drive()
        };
        assert_eq!(
            coast
                .protection(Duration::from_millis(1), 10.0, 100.0)
                .bound,
            None
        );
    }
}
