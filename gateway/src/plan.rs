//! The frames a bus carries each cycle, and the bus load they make.
//!
//! Per axis the gateway maps (CST, cyclic synchronous torque, CiA 402 mode 10):
//! - RPDO1 (master to drive, 4 bytes): controlword 0x6040 (16 bit), target torque 0x6071 (16 bit);
//! - TPDO1 (drive to master, 6 bytes): statusword 0x6041 (16 bit), position actual 0x6064 (32 bit);
//! - TPDO2 (drive to master, 6 bytes): velocity actual 0x606C (32 bit), torque actual 0x6077 (16 bit).
//!
//! plus one SYNC per cycle (0 data bytes, 1 with a counter) and each drive's heartbeat
//! (1 byte every heartbeat period, counted as its average share of a cycle).
use crate::bus_load::{cycle_load, frame_bits_worst_case, BusLoad, IdKind};
use crate::settings::BusSettings;

/// One frame of the cycle plan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlannedFrame {
    /// What it is, for example `SYNC` or `axis0 RPDO1`.
    pub name: String,
    /// Data bytes.
    pub len: usize,
}

/// The frames of one cycle on one bus.
#[derive(Debug, Clone, PartialEq)]
pub struct CyclePlan {
    pub frames: Vec<PlannedFrame>,
    /// Heartbeat frames per cycle, on average.
    pub heartbeats_per_cycle: f64,
    pub period_s: f64,
    pub bitrate: u32,
}

/// Data bytes of the per-axis PDOs, in the order above.
pub const AXIS_PDO_LENGTHS: [(&str, usize); 3] = [("RPDO1", 4), ("TPDO1", 6), ("TPDO2", 6)];

impl CyclePlan {
    /// The plan for a bus.
    pub fn for_bus(bus: &BusSettings) -> Self {
        let mut frames = vec![PlannedFrame {
            name: "SYNC".into(),
            len: usize::from(bus.sync_counter.is_some()),
        }];
        for axis in &bus.axes {
            for (pdo, len) in AXIS_PDO_LENGTHS {
                frames.push(PlannedFrame {
                    name: format!("{} {pdo}", axis.name),
                    len,
                });
            }
        }
        let period_s = bus.cycle.as_secs_f64();
        Self {
            frames,
            heartbeats_per_cycle: bus.axes.len() as f64 * period_s
                / bus.heartbeat_period.as_secs_f64(),
            period_s,
            bitrate: bus.bitrate,
        }
    }

    /// Worst-case load of the plan, heartbeats included.
    pub fn load(&self) -> BusLoad {
        let lens: Vec<usize> = self.frames.iter().map(|f| f.len).collect();
        let mut load = cycle_load(&lens, self.period_s, self.bitrate);
        let hb_bits =
            self.heartbeats_per_cycle * f64::from(frame_bits_worst_case(IdKind::Standard, 1));
        load.load += hb_bits / (self.period_s * f64::from(self.bitrate));
        load
    }
}
