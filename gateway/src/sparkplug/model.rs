//! What the edge node publishes: its devices (one per bus, axis, arm group and heater) and
//! their metrics, each with a name, an alias unique across the edge node, a data type, a
//! deadband and how to read it from the published process image.
//!
//! Metric names follow Sparkplug's folder convention (`Torque/Command`). Values are in the
//! units the register map uses: an axis' positions in its user units, torques in N m (load
//! side), temperatures in degC, powers and drifts in %, loads as ratios, cycle times in us.
use crate::image::{
    bus_state, group_status_bits as gsb, heater_status_bits as hsb, status_bits as sb, AxisStatus,
    BusHealth, BusTiming, GroupStatus, HeaterStatus, StatusSnapshot,
};
use crate::metrics::{Figures, Layout};
use crate::modbus::map::ServerCounter;

use super::payload::DataType;

/// The value of a metric at one instant.
#[derive(Debug, Clone, PartialEq)]
pub enum Sample {
    Bool(bool),
    U16(u16),
    U32(u32),
    U64(u64),
    I32(i32),
    F64(f64),
    Text(&'static str),
    String(String),
}

impl Sample {
    /// Whether `self` (now) differs from `last` (last published) by more than `deadband`.
    /// Every kind but `F64` changes on any change; a NaN is a change from a number and back.
    pub fn changed_from(&self, last: &Sample, deadband: Deadband) -> bool {
        match (self, last) {
            (Sample::F64(now), Sample::F64(was)) => {
                if now.is_nan() || was.is_nan() {
                    return now.is_nan() != was.is_nan();
                }
                let d = (now - was).abs();
                match deadband {
                    Deadband::None => d > 0.0,
                    Deadband::Absolute(b) => d >= b && d > 0.0,
                    Deadband::Relative(r) => d > 0.0 && d >= r * was.abs().max(f64::MIN_POSITIVE),
                }
            }
            (now, was) => now != was,
        }
    }
}

/// How far a float must move from its last published value to be published again.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Deadband {
    None,
    Absolute(f64),
    /// A fraction of the last published value.
    Relative(f64),
}

/// `[sparkplug.deadband]`, validated: one per kind of figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Deadbands {
    /// Positions and following errors [user units].
    pub position: f64,
    /// Velocities [user units/s].
    pub velocity: f64,
    /// Torques [N m].
    pub torque: f64,
    /// Temperatures [degC].
    pub temperature: f64,
    /// Heater power, friction drift [%].
    pub percent: f64,
    /// Friction estimates, RBF weights, PID gains: a fraction of the value.
    pub estimate: f64,
    /// Bus loads [ratio].
    pub load: f64,
    /// Cycle lateness [us].
    pub timing_us: f64,
}

impl Default for Deadbands {
    fn default() -> Self {
        Self {
            position: 0.01,
            velocity: 0.1,
            torque: 0.01,
            temperature: 0.1,
            percent: 0.5,
            estimate: 0.01,
            load: 0.01,
            timing_us: 10.0,
        }
    }
}

/// What a metric is read from.
pub struct Inputs<'a> {
    pub snap: &'a StatusSnapshot,
    pub figures: &'a Figures,
    /// Commands from the broker refused since the start.
    pub commands_refused: u64,
}

type Read = Box<dyn Fn(&Inputs) -> Sample + Send + Sync>;

/// One metric of a device.
pub struct MetricDef {
    pub name: String,
    pub alias: u64,
    pub datatype: DataType,
    pub deadband: Deadband,
    read: Read,
}

impl MetricDef {
    pub fn read(&self, inputs: &Inputs) -> Sample {
        (self.read)(inputs)
    }
}

impl std::fmt::Debug for MetricDef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MetricDef")
            .field("name", &self.name)
            .field("alias", &self.alias)
            .field("datatype", &self.datatype)
            .finish()
    }
}

/// The edge node itself (`None`) or one of its devices.
#[derive(Debug)]
pub struct Device {
    /// The Sparkplug device id; `None` for the node's own metrics.
    pub id: Option<String>,
    pub unit: Unit,
    pub metrics: Vec<MetricDef>,
    /// It takes [`RELEARN`] (an axis with condition monitoring, where the configuration
    /// allows it); the metric is in its birth, always false.
    pub takes_relearn: bool,
}

/// The node's metrics and every device's, aliases numbered from 1 across all of them.
#[derive(Debug)]
pub struct Catalog {
    /// The node first, then the devices in configuration order: buses, axes, groups, heaters.
    pub devices: Vec<Device>,
}

/// The name of the node's rebirth command metric (Sparkplug 3.0, 6.4.8).
pub const REBIRTH: &str = "Node Control/Rebirth";
/// The node's birth/death sequence metric.
pub const BD_SEQ: &str = "bdSeq";
/// The axis command a configuration may allow (`sparkplug.commands`): forget the friction
/// baseline and learn a new one, as the PLC's `condition_command` bit 0 does.
pub const RELEARN: &str = "Condition/Relearn baseline";

/// The commands a host may send besides a rebirth (`sparkplug.commands`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Commands {
    /// [`RELEARN`] to an axis with condition monitoring.
    pub relearn: bool,
}

/// What a device of the catalogue stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    Node,
    Bus(usize),
    /// The axis' index in the process image.
    Axis(usize),
    Group(usize),
    Heater(usize),
}

/// The device id of a bus: `bus_<name>` (an axis may have its bus' name).
pub fn bus_device(name: &str) -> String {
    format!("bus_{name}")
}

/// A condition code in words.
fn condition_name(code: u16) -> &'static str {
    match code {
        0 => "learning",
        1 => "normal",
        2 => "warning",
        3 => "alarm",
        _ => "unknown",
    }
}

struct Builder {
    next_alias: u64,
    metrics: Vec<MetricDef>,
}

impl Builder {
    fn add(
        &mut self,
        name: &str,
        datatype: DataType,
        deadband: Deadband,
        read: impl Fn(&Inputs) -> Sample + Send + Sync + 'static,
    ) {
        self.metrics.push(MetricDef {
            name: name.to_string(),
            alias: self.next_alias,
            datatype,
            deadband,
            read: Box::new(read),
        });
        self.next_alias += 1;
    }

    fn flag(&mut self, name: &str, read: impl Fn(&Inputs) -> bool + Send + Sync + 'static) {
        self.add(name, DataType::Boolean, Deadband::None, move |i| {
            Sample::Bool(read(i))
        });
    }

    fn float(
        &mut self,
        name: &str,
        deadband: Deadband,
        read: impl Fn(&Inputs) -> f64 + Send + Sync + 'static,
    ) {
        self.add(name, DataType::Double, deadband, move |i| {
            Sample::F64(read(i))
        });
    }

    fn finish(&mut self, id: Option<String>, unit: Unit) -> Device {
        Device {
            id,
            unit,
            metrics: std::mem::take(&mut self.metrics),
            takes_relearn: false,
        }
    }
}

fn axis(s: &StatusSnapshot, i: usize) -> AxisStatus {
    s.axes.get(i).cloned().unwrap_or_default()
}
fn group(s: &StatusSnapshot, i: usize) -> GroupStatus {
    s.groups.get(i).cloned().unwrap_or_default()
}
fn heater(s: &StatusSnapshot, i: usize) -> HeaterStatus {
    s.heaters.get(i).cloned().unwrap_or_default()
}
fn timing(s: &StatusSnapshot, i: usize) -> BusTiming {
    s.gateway.bus_timing.get(i).cloned().unwrap_or_default()
}
fn health(s: &StatusSnapshot, i: usize) -> BusHealth {
    s.gateway.bus_health.get(i).cloned().unwrap_or_default()
}

impl Catalog {
    /// The catalogue of a configuration (its [`Layout`]), no command but a rebirth.
    pub fn new(layout: &Layout, deadbands: Deadbands) -> Self {
        Self::with_commands(layout, deadbands, Commands::default())
    }

    /// The catalogue, with the command metrics `commands` allows in the births.
    pub fn with_commands(layout: &Layout, deadbands: Deadbands, commands: Commands) -> Self {
        use Deadband::{Absolute as Abs, None as Exact, Relative as Rel};
        let d = deadbands;
        let mut b = Builder {
            next_alias: 1,
            metrics: Vec::new(),
        };
        let mut devices = Vec::new();

        // ---- The node ---------------------------------------------------------------------
        // bdSeq's value is the session's (see `Session`), not read from the image.
        b.add(BD_SEQ, DataType::UInt64, Exact, |_| Sample::U64(0));
        b.flag(REBIRTH, |_| false);
        b.add("Properties/Version", DataType::String, Exact, |_| {
            Sample::Text(env!("CARGO_PKG_VERSION"))
        });
        let gateway = layout.gateway.clone();
        b.add("Properties/Gateway", DataType::String, Exact, move |_| {
            Sample::String(gateway.clone())
        });
        b.flag("PLC/Watchdog expired", |i| i.snap.gateway.watchdog_expired);
        b.add("PLC/Watchdog expiries", DataType::UInt64, Exact, |i| {
            Sample::U64(i.snap.gateway.watchdog_expiries)
        });
        b.add("PLC/Connections lost", DataType::UInt64, Exact, |i| {
            Sample::U64(i.figures.plc_lost)
        });
        if layout.modbus {
            b.add("Modbus/Clients", DataType::UInt16, Exact, |i| {
                Sample::U16(i.figures.modbus_clients)
            });
            for (k, c) in ServerCounter::ALL.iter().enumerate() {
                let (name, _) = c.doc();
                b.add(
                    &format!("Modbus/{name}"),
                    DataType::UInt32,
                    Exact,
                    move |i| Sample::U32(i.figures.server[k]),
                );
            }
        }
        b.add("Log/Lines dropped", DataType::UInt64, Exact, |i| {
            Sample::U64(i.figures.log_lines_dropped)
        });
        b.add("Sparkplug/Commands refused", DataType::UInt64, Exact, |i| {
            Sample::U64(i.commands_refused)
        });
        devices.push(b.finish(None, Unit::Node));

        // ---- Buses ------------------------------------------------------------------------
        for (k, name) in layout.buses.iter().enumerate() {
            b.add("State", DataType::String, Exact, move |i| {
                Sample::Text(bus_state::name(health(i.snap, k).state))
            });
            b.add("Last error", DataType::UInt16, Exact, move |i| {
                Sample::U16(health(i.snap, k).last_error)
            });
            b.add("Faults", DataType::UInt64, Exact, move |i| {
                Sample::U64(health(i.snap, k).faults)
            });
            b.add("Frames dropped", DataType::UInt64, Exact, move |i| {
                Sample::U64(health(i.snap, k).tx_dropped)
            });
            b.float("Load/Planned", Abs(d.load), move |i| {
                i.snap.gateway.bus_load.get(k).copied().unwrap_or(0.0)
            });
            b.float("Load/Measured", Abs(d.load), move |i| {
                health(i.snap, k).load_measured
            });
            b.float("Cycle/Lateness p99", Abs(d.timing_us), move |i| {
                timing(i.snap, k).lateness.p99_us
            });
            b.float("Cycle/Lateness max", Abs(d.timing_us), move |i| {
                timing(i.snap, k).lateness.max_us
            });
            b.add("Cycle/Late TPDOs", DataType::UInt64, Exact, move |i| {
                Sample::U64(timing(i.snap, k).late_tpdos)
            });
            b.add(
                "Cycle/Missed deadlines",
                DataType::UInt64,
                Exact,
                move |i| Sample::U64(timing(i.snap, k).missed_deadlines),
            );
            devices.push(b.finish(Some(bus_device(name)), Unit::Bus(k)));
        }

        // ---- Axes -------------------------------------------------------------------------
        for (k, l) in layout.axes.iter().enumerate() {
            b.add("Status", DataType::UInt16, Exact, move |i| {
                Sample::U16(axis(i.snap, k).status)
            });
            for (name, bit) in [
                ("Enabled", sb::ENABLED),
                ("Faulted", sb::FAULT),
                ("Warning", sb::WARNING),
                ("Online", sb::BUS_OK),
                ("Moving", sb::MOVING),
                ("In position", sb::IN_POSITION),
                ("Homed", sb::HOMED),
                ("In sync", sb::IN_SYNC),
            ] {
                b.flag(name, move |i| axis(i.snap, k).status & bit != 0);
            }
            b.add("Drive state", DataType::UInt16, Exact, move |i| {
                Sample::U16(axis(i.snap, k).drive_state)
            });
            b.add("Fault code", DataType::UInt16, Exact, move |i| {
                Sample::U16(axis(i.snap, k).fault_code)
            });
            b.float("Position", Abs(d.position), move |i| {
                axis(i.snap, k).actual_position
            });
            b.float("Velocity", Abs(d.velocity), move |i| {
                axis(i.snap, k).actual_velocity
            });
            b.float("Following error", Abs(d.position), move |i| {
                axis(i.snap, k).following_error
            });
            type Part = fn(&AxisStatus) -> f64;
            let torques: [(&str, Part); 4] = [
                ("Torque/Command", |s| s.torque_command),
                ("Torque/Feedback", |s| s.torque_feedback),
                ("Torque/Feedforward", |s| s.torque_feedforward),
                ("Torque/Friction", |s| s.torque_friction),
            ];
            for (name, part) in torques {
                b.float(name, Abs(d.torque), move |i| part(&axis(i.snap, k)));
            }
            let estimates: [(&str, Part); 3] = [
                ("Friction/Sigma0", |s| s.sigma0_estimate),
                ("Friction/Sigma1", |s| s.sigma1_estimate),
                ("Friction/Sigma2", |s| s.sigma2_estimate),
            ];
            for (name, part) in estimates {
                b.float(name, Rel(d.estimate), move |i| part(&axis(i.snap, k)));
            }
            b.add("Condition/State", DataType::String, Exact, move |i| {
                Sample::Text(condition_name(axis(i.snap, k).friction_condition))
            });
            b.float("Condition/Drift", Abs(d.percent), move |i| {
                axis(i.snap, k).friction_drift_pct
            });
            b.float("Condition/Sliding torque", Abs(d.torque), move |i| {
                axis(i.snap, k).friction_sliding_nm
            });
            b.float("Condition/Baseline torque", Abs(d.torque), move |i| {
                axis(i.snap, k).friction_baseline_nm
            });
            b.float("Registration/Correction", Abs(d.position), move |i| {
                axis(i.snap, k).registration_correction
            });
            b.add(
                "Registration/Marks missed",
                DataType::UInt32,
                Exact,
                move |i| Sample::U32(axis(i.snap, k).marks_missed),
            );
            let takes_relearn = commands.relearn && l.monitored;
            if takes_relearn {
                b.flag(RELEARN, |_| false);
            }
            let mut device = b.finish(Some(l.name.clone()), Unit::Axis(k));
            device.takes_relearn = takes_relearn;
            devices.push(device);
        }

        // ---- Arm groups -------------------------------------------------------------------
        for (k, l) in layout.groups.iter().enumerate() {
            b.add("Status", DataType::UInt16, Exact, move |i| {
                Sample::U16(group(i.snap, k).status)
            });
            for (name, bit) in [
                ("Enabled", gsb::ENABLED),
                ("Faulted", gsb::FAULT),
                ("Warning", gsb::WARNING),
                ("Online", gsb::BUS_OK),
                ("Moving", gsb::MOVING),
            ] {
                b.flag(name, move |i| group(i.snap, k).status & bit != 0);
            }
            b.add("Fault code", DataType::UInt16, Exact, move |i| {
                Sample::U16(group(i.snap, k).fault_code)
            });
            b.add("Fault joint", DataType::UInt16, Exact, move |i| {
                Sample::U16(group(i.snap, k).fault_joint)
            });
            for j in 0..2 {
                b.float(
                    &format!("Joint {}/Tracking error", j + 1),
                    Abs(d.position),
                    move |i| group(i.snap, k).tracking_error[j],
                );
                b.float(
                    &format!("Joint {}/Torque", j + 1),
                    Abs(d.torque),
                    move |i| group(i.snap, k).torque[j],
                );
            }
            b.float("RBF weight norm", Rel(d.estimate), move |i| {
                group(i.snap, k).weight_norm
            });
            devices.push(b.finish(Some(l.name.clone()), Unit::Group(k)));
        }

        // ---- Heaters ----------------------------------------------------------------------
        for (k, l) in layout.heaters.iter().enumerate() {
            b.add("Status", DataType::UInt16, Exact, move |i| {
                Sample::U16(heater(i.snap, k).status)
            });
            b.add("Alarms", DataType::UInt16, Exact, move |i| {
                Sample::U16(heater(i.snap, k).alarms)
            });
            for (name, bit) in [
                ("Regulating", hsb::REGULATING),
                ("At setpoint", hsb::AT_SETPOINT),
                ("Alarm", hsb::ALARM),
                ("Online", hsb::BUS_OK),
            ] {
                b.flag(name, move |i| heater(i.snap, k).status & bit != 0);
            }
            b.float("Temperature", Abs(d.temperature), move |i| {
                heater(i.snap, k).temperature_c
            });
            b.float("Setpoint", Abs(d.temperature), move |i| {
                heater(i.snap, k).setpoint_c
            });
            b.float("Power", Abs(d.percent), move |i| {
                heater(i.snap, k).power_pct
            });
            type Gain = fn(&HeaterStatus) -> f64;
            let gains: [(&str, Gain); 3] = [
                ("Gains/Kp", |s| s.kp),
                ("Gains/Ki", |s| s.ki),
                ("Gains/Kd", |s| s.kd),
            ];
            for (name, gain) in gains {
                b.float(name, Rel(d.estimate), move |i| gain(&heater(i.snap, k)));
            }
            b.add("EMCY code", DataType::UInt16, Exact, move |i| {
                Sample::U16(heater(i.snap, k).emcy_code)
            });
            devices.push(b.finish(Some(l.name.clone()), Unit::Heater(k)));
        }
        Catalog { devices }
    }

    /// The device ids, in catalogue order (the node left out).
    pub fn device_ids(&self) -> impl Iterator<Item = &str> {
        self.devices.iter().filter_map(|d| d.id.as_deref())
    }

    /// The device of `id` (`None`: the node), by index.
    pub fn find(&self, id: Option<&str>) -> Option<usize> {
        self.devices.iter().position(|d| d.id.as_deref() == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadbands_hold_back_small_changes_but_not_accumulated_ones() {
        let was = Sample::F64(10.0);
        let db = Deadband::Absolute(0.5);
        assert!(!Sample::F64(10.4).changed_from(&was, db));
        assert!(Sample::F64(10.5).changed_from(&was, db));
        assert!(Sample::F64(9.4).changed_from(&was, db));
        assert!(!Sample::F64(10.0).changed_from(&was, Deadband::None));
        assert!(Sample::F64(10.000001).changed_from(&was, Deadband::None));
        let rel = Deadband::Relative(0.01);
        assert!(!Sample::F64(10.05).changed_from(&was, rel));
        assert!(Sample::F64(10.11).changed_from(&was, rel));
        // From zero, any change is more than 1 % of it.
        assert!(Sample::F64(1e-9).changed_from(&Sample::F64(0.0), rel));
        assert!(Sample::F64(f64::NAN).changed_from(&was, db));
        assert!(!Sample::F64(f64::NAN).changed_from(&Sample::F64(f64::NAN), db));
        assert!(Sample::U16(3).changed_from(&Sample::U16(2), db));
        assert!(!Sample::Text("ok").changed_from(&Sample::Text("ok"), db));
    }
}
