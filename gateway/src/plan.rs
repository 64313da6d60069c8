//! The frames a bus carries each cycle, and the bus load they make.
//!
//! Per axis the gateway maps (CST, cyclic synchronous torque, CiA 402 mode 10):
//! - RPDO1, synchronous (master to drive, 4 bytes): controlword 0x6040 (16 bit), target torque
//!   0x6071 (16 bit), every cycle;
//! - TPDO1, synchronous (transmission type 1: after every SYNC, 8 bytes): position actual 0x6064
//!   (32 bit), velocity actual 0x606C (32 bit);
//! - TPDO2, event-driven (transmission type 255, 4 bytes): statusword 0x6041 (16 bit), error code
//!   0x603F (16 bit), sent on change with an inhibit time of [`STATUS_INHIBIT_MS`], so at most
//!   one per inhibit time (counted at that worst-case rate), and every [`STATUS_EVENT_TIMER_MS`]
//!   at least (so a lost frame is repaired).
//!
//! Per heater: TPDO1 temperature 0x6401 sub 1 and RPDO1 power 0x6411 sub 1 (16 bit each), once
//! per loop period (every `period_cycles` SYNCs).
//!
//! plus one SYNC per cycle (0 data bytes, 1 with a counter) and each drive's heartbeat
//! (1 byte every heartbeat period). The statusword is not sent every cycle because it changes
//! rarely; a synchronous statusword would cost a third more bus time per axis.
use crate::bus_load::{frame_bits_worst_case, BusLoad, IdKind};
use crate::settings::BusSettings;

/// Inhibit time of the status TPDO [ms] (CiA 301 object 0x1801 sub 3, in 100 us units: 100).
pub const STATUS_INHIBIT_MS: u32 = 10;
/// Event timer of the status TPDO [ms] (object 0x1801 sub 5).
pub const STATUS_EVENT_TIMER_MS: u32 = 100;

/// One frame of the cycle plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedFrame {
    /// What it is, for example `SYNC` or `knife RPDO1`.
    pub name: String,
    /// Data bytes.
    pub len: usize,
    /// Frames per cycle, worst case (1 for cyclic frames, less for event and heartbeat frames).
    pub per_cycle: f64,
}

/// The frames of one cycle on one bus.
#[derive(Debug, Clone, PartialEq)]
pub struct CyclePlan {
    pub frames: Vec<PlannedFrame>,
    pub period_s: f64,
    pub bitrate: u32,
}

impl CyclePlan {
    /// The plan for a bus.
    pub fn for_bus(bus: &BusSettings) -> Self {
        let period_s = bus.cycle.as_secs_f64();
        let status_rate = (period_s / (f64::from(STATUS_INHIBIT_MS) * 1e-3)).min(1.0);
        let hb_rate = (period_s / bus.heartbeat_period.as_secs_f64()).min(1.0);
        let mut frames = vec![PlannedFrame {
            name: "SYNC".into(),
            len: usize::from(bus.sync_counter.is_some()),
            per_cycle: 1.0,
        }];
        for axis in &bus.axes {
            let mut add = |pdo: &str, len, per_cycle| {
                frames.push(PlannedFrame {
                    name: format!("{} {pdo}", axis.name),
                    len,
                    per_cycle,
                })
            };
            add("RPDO1", 4, 1.0);
            add("TPDO1", 8, 1.0);
            add("TPDO2", 4, status_rate);
            add("heartbeat", 1, hb_rate);
        }
        for h in &bus.heaters {
            // Temperature TPDO and power RPDO once per loop period (2 bytes each).
            let rate = 1.0 / f64::from(h.period_cycles);
            for (pdo, per_cycle) in [("TPDO1", rate), ("RPDO1", rate), ("heartbeat", hb_rate)] {
                frames.push(PlannedFrame {
                    name: format!("{} {pdo}", h.name),
                    len: if pdo == "heartbeat" { 1 } else { 2 },
                    per_cycle,
                });
            }
        }
        Self {
            frames,
            period_s,
            bitrate: bus.bitrate,
        }
    }

    /// Frames sent every cycle.
    pub fn cyclic_frames(&self) -> usize {
        self.frames.iter().filter(|f| f.per_cycle >= 1.0).count()
    }

    /// Worst-case load of the plan.
    pub fn load(&self) -> BusLoad {
        let bits: f64 = self
            .frames
            .iter()
            .map(|f| f.per_cycle * f64::from(frame_bits_worst_case(IdKind::Standard, f.len)))
            .sum();
        BusLoad {
            frames: self.cyclic_frames(),
            bits: bits.ceil() as u32,
            load: bits / (self.period_s * f64::from(self.bitrate)),
        }
    }
}
