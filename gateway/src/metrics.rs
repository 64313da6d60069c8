//! The Prometheus endpoint (`[metrics] listen`, off by default): `GET /metrics` answers the
//! text exposition format 0.0.4 of the published process image.
//!
//! It never touches a bus thread: every scrape loads the current status snapshot (one atomic
//! pointer load, [`ProcessImage::status`]) and the Modbus server's atomic counters, and renders
//! them on the runtime's (niced) worker threads. The bus threads publish timing every
//! [`crate::runner::STATS_EVERY`] cycles, so the histograms are at most that old.
//!
//! The HTTP side is a small HTTP/1.1 responder, not a framework: one request per connection,
//! the request head bounded ([`MAX_REQUEST_BYTES`]) and read within [`READ_TIMEOUT`], at most
//! [`MAX_CONNECTIONS`] at once (more are closed at once), `Connection: close`.
//!
//! Names follow the Prometheus naming guide: `linegate_` prefix, base units (seconds, radians,
//! newton metres, degrees Celsius, ratios rather than percents), `_total` on counters. Every
//! sample has a `gateway` label (`gateway.name`); per-unit ones `bus`, `axis`, `group`,
//! `heater`, by their configured names.
use std::fmt::Write as _;
use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};

use crate::image::{
    bus_state, group_status_bits as gsb, heater_alarm_bits as hab, heater_status_bits as hsb,
    status_bits as sb, timing_bucket_low_us, BusTiming, ProcessImage, StatusSnapshot,
    TIMING_BUCKETS, TIMING_TAIL_BUCKETS,
};
use crate::modbus::map::ServerCounter;
use crate::modbus::RegisterMap;
use crate::settings::Settings;

/// Largest request head accepted [bytes]; a longer one gets 431.
pub const MAX_REQUEST_BYTES: usize = 8192;
/// Time a client has to send its request head, and to take the response.
pub const READ_TIMEOUT: Duration = Duration::from_secs(5);
/// Connections served at once; more are closed without an answer.
pub const MAX_CONNECTIONS: usize = 8;
/// The `Content-Type` of the text exposition format.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// The names of a configuration's units, in process-image order.
#[derive(Debug, Clone, Default)]
pub struct Layout {
    pub gateway: String,
    pub modbus: bool,
    pub buses: Vec<String>,
    pub axes: Vec<AxisLabels>,
    pub groups: Vec<GroupLabels>,
    pub heaters: Vec<HeaterLabels>,
}

#[derive(Debug, Clone, Default)]
pub struct AxisLabels {
    pub bus: String,
    pub name: String,
    /// User units (as in the image) per load-side radian.
    pub user_units_per_rad: f64,
    /// Its friction is monitored (`condition`).
    pub monitored: bool,
}

#[derive(Debug, Clone, Default)]
pub struct GroupLabels {
    pub bus: String,
    pub name: String,
    /// Per joint: its axis' name and user units per radian.
    pub joints: [(String, f64); 2],
}

#[derive(Debug, Clone, Default)]
pub struct HeaterLabels {
    pub bus: String,
    pub name: String,
}

impl Layout {
    pub fn new(settings: &Settings) -> Self {
        let mut l = Layout {
            gateway: settings.gateway_name.clone(),
            modbus: settings.modbus.is_some(),
            ..Default::default()
        };
        for b in &settings.buses {
            l.buses.push(b.name.clone());
            for a in &b.axes {
                l.axes.push(AxisLabels {
                    bus: b.name.clone(),
                    name: a.name.clone(),
                    user_units_per_rad: a.user_units_per_rad(),
                    monitored: a.condition.is_some(),
                });
            }
            for g in &b.groups {
                let joint = |j: usize| {
                    b.axes.get(j).map_or((String::new(), 1.0), |a| {
                        (a.name.clone(), a.user_units_per_rad())
                    })
                };
                l.groups.push(GroupLabels {
                    bus: b.name.clone(),
                    name: g.name.clone(),
                    joints: [joint(g.joints[0]), joint(g.joints[1])],
                });
            }
            for h in &b.heaters {
                l.heaters.push(HeaterLabels {
                    bus: b.name.clone(),
                    name: h.name.clone(),
                });
            }
        }
        l
    }
}

/// What a scrape reads: the image and the Modbus server's counters.
pub struct Exporter {
    pub layout: Layout,
    pub image: Arc<ProcessImage>,
    pub map: Arc<RegisterMap>,
}

impl Exporter {
    /// The current metrics, in the text exposition format.
    pub fn render(&self) -> String {
        let figures = figures(&self.image, &self.map);
        render(&self.layout, &self.image.status(), &figures)
    }
}

/// The figures of the Modbus server and the PLC link now.
pub fn figures(image: &ProcessImage, map: &RegisterMap) -> Figures {
    Figures {
        modbus_clients: map
            .modbus_clients
            .load(std::sync::atomic::Ordering::Relaxed),
        server: ServerCounter::ALL.map(|c| map.modbus_counters.get(c)),
        log_lines_dropped: map.log_lines_dropped(),
        plc_lost: image.controller_lost(),
    }
}

/// The figures that are not in the status snapshot.
#[derive(Debug, Clone, Copy, Default)]
pub struct Figures {
    pub modbus_clients: u16,
    pub server: [u32; ServerCounter::ALL.len()],
    pub log_lines_dropped: u64,
    pub plc_lost: u64,
}

/// A value of a sample.
#[derive(Clone, Copy)]
enum V {
    F(f64),
    U(u64),
}

impl From<f64> for V {
    fn from(v: f64) -> Self {
        V::F(v)
    }
}
impl From<u64> for V {
    fn from(v: u64) -> Self {
        V::U(v)
    }
}
impl From<u32> for V {
    fn from(v: u32) -> Self {
        V::U(v.into())
    }
}
impl From<u16> for V {
    fn from(v: u16) -> Self {
        V::U(v.into())
    }
}
impl From<bool> for V {
    fn from(v: bool) -> Self {
        V::U(v.into())
    }
}

/// The text being written: families one after the other, each with its HELP and TYPE.
struct Out {
    s: String,
    gateway: String,
}

impl Out {
    fn family(&mut self, name: &str, kind: &str, help: &str) {
        let help = help.replace('\\', "\\\\").replace('\n', "\\n");
        let _ = writeln!(self.s, "# HELP {name} {help}");
        let _ = writeln!(self.s, "# TYPE {name} {kind}");
    }

    fn sample(&mut self, name: &str, labels: &[(&str, &str)], v: impl Into<V>) {
        self.s.push_str(name);
        self.s.push_str("{gateway=\"");
        escape_into(&mut self.s, &self.gateway);
        self.s.push('"');
        for (k, val) in labels {
            let _ = write!(self.s, ",{k}=\"");
            escape_into(&mut self.s, val);
            self.s.push('"');
        }
        self.s.push_str("} ");
        match v.into() {
            V::U(u) => {
                let _ = write!(self.s, "{u}");
            }
            V::F(f) => self.s.push_str(&float(f)),
        }
        self.s.push('\n');
    }
}

/// A label value, escaped as the text format requires (backslash, double quote, newline).
fn escape_into(s: &mut String, v: &str) {
    for c in v.chars() {
        match c {
            '\\' => s.push_str("\\\\"),
            '"' => s.push_str("\\\""),
            '\n' => s.push_str("\\n"),
            c => s.push(c),
        }
    }
}

/// A float as Prometheus reads it (`NaN`, `+Inf`, `-Inf`, else Rust's shortest round trip).
fn float(f: f64) -> String {
    if f.is_nan() {
        "NaN".into()
    } else if f == f64::INFINITY {
        "+Inf".into()
    } else if f == f64::NEG_INFINITY {
        "-Inf".into()
    } else {
        format!("{f}")
    }
}

/// The upper edges of the timing histograms [us]: 1, 2, 4, ..., 16384 (the coarse buckets of
/// the process image), then 32768, 65536 and 131072 (its tail buckets); +Inf after them.
pub fn timing_edges_us() -> Vec<u64> {
    (1..TIMING_BUCKETS)
        .map(timing_bucket_low_us)
        .chain((1..=TIMING_TAIL_BUCKETS).map(|k| 16_384u64 << k))
        .collect()
}

/// The cumulative counts of a timing histogram at [`timing_edges_us`], and its total.
pub fn cumulative(
    hist: &[u64; TIMING_BUCKETS],
    tail: &[u64; TIMING_TAIL_BUCKETS],
) -> (Vec<u64>, u64) {
    let mut out = Vec::with_capacity(TIMING_BUCKETS + TIMING_TAIL_BUCKETS);
    let mut acc = 0u64;
    // Coarse bucket k (< 15) holds values below 2^k us: its count is in every edge from 2^k.
    for c in &hist[..TIMING_BUCKETS - 1] {
        acc = acc.saturating_add(*c);
        out.push(acc);
    }
    let total = acc.saturating_add(hist[TIMING_BUCKETS - 1]);
    for c in tail {
        acc = acc.saturating_add(*c);
        // A histogram published between two counts cannot be off, but never let a scrape show
        // a bucket above the total.
        out.push(acc.min(total));
    }
    (out, total)
}

/// A bus' histogram: its coarse buckets, its tail buckets and its sum [us].
type PickTiming = fn(&BusTiming) -> (&[u64; TIMING_BUCKETS], &[u64; TIMING_TAIL_BUCKETS], u64);

fn histogram(
    o: &mut Out,
    name: &str,
    help: &str,
    buses: &[String],
    timing: &[BusTiming],
    pick: PickTiming,
) {
    o.family(name, "histogram", help);
    let edges = timing_edges_us();
    let (bucket, sum, count) = (
        format!("{name}_bucket"),
        format!("{name}_sum"),
        format!("{name}_count"),
    );
    for (bus, t) in buses.iter().zip(timing) {
        let (hist, tail, sum_us) = pick(t);
        let (cum, total) = cumulative(hist, tail);
        for (edge, c) in edges.iter().zip(&cum) {
            let le = float(*edge as f64 / 1e6);
            o.sample(&bucket, &[("bus", bus), ("le", &le)], *c);
        }
        o.sample(&bucket, &[("bus", bus), ("le", "+Inf")], total);
        o.sample(&sum, &[("bus", bus)], sum_us as f64 / 1e6);
        o.sample(&count, &[("bus", bus)], total);
    }
}

/// Renders the metrics of `snap` (the layout names its units) with the server's `figures`.
pub fn render(layout: &Layout, snap: &StatusSnapshot, figures: &Figures) -> String {
    let mut o = Out {
        s: String::with_capacity(32 * 1024),
        gateway: layout.gateway.clone(),
    };
    let g = &snap.gateway;

    o.family(
        "linegate_build_info",
        "gauge",
        "Always 1; the version of the running linegate in its label.",
    );
    o.sample(
        "linegate_build_info",
        &[("version", env!("CARGO_PKG_VERSION"))],
        1u64,
    );

    // ---- Per bus ------------------------------------------------------------------------
    let buses = &layout.buses;
    let timing = &g.bus_timing;
    let health = &g.bus_health;
    type TimingCounter = (&'static str, &'static str, fn(&BusTiming) -> u64);
    let timing_counters: [TimingCounter; 3] = [
        ("linegate_bus_cycles_total", "Cycles the bus has run since the start.", |t| t.cycles),
        ("linegate_bus_late_tpdos_total", "Position TPDOs that missed their cycle, since the start.", |t| t.late_tpdos),
        ("linegate_bus_missed_deadlines_total", "SYNC periods without a cycle on time since the start: a wake-up a period late, a SYNC skipped or not seen, or RPDOs sent after the next SYNC.", |t| t.missed_deadlines),
    ];
    for (name, help, f) in timing_counters {
        o.family(name, "counter", help);
        for (bus, t) in buses.iter().zip(timing) {
            o.sample(name, &[("bus", bus)], f(t));
        }
    }
    histogram(
        &mut o,
        "linegate_bus_cycle_lateness_seconds",
        "Wake-up lateness of the bus' cycle against its absolute deadline, since the start (published every 100 cycles).",
        buses,
        timing,
        |t| (&t.lateness_hist, &t.lateness_tail, t.lateness_sum_us),
    );
    histogram(
        &mut o,
        "linegate_bus_cycle_compute_seconds",
        "Compute time of the bus' cycle (every axis' controller and the RPDOs), since the start (published every 100 cycles).",
        buses,
        timing,
        |t| (&t.compute_hist, &t.compute_tail, t.compute_sum_us),
    );
    type TimingGauge = (&'static str, &'static str, fn(&BusTiming) -> f64);
    let window: [TimingGauge; 2] = [
        ("linegate_bus_cycle_lateness_p99_seconds", "99th percentile of the cycle's wake-up lateness over the last window of up to 1000 cycles.", |t| t.lateness.p99_us / 1e6),
        ("linegate_bus_cycle_lateness_max_seconds", "Largest wake-up lateness of the cycle over the last window of up to 1000 cycles.", |t| t.lateness.max_us / 1e6),
    ];
    for (name, help, f) in window {
        o.family(name, "gauge", help);
        for (bus, t) in buses.iter().zip(timing) {
            o.sample(name, &[("bus", bus)], f(t));
        }
    }
    o.family(
        "linegate_bus_load_planned_ratio",
        "gauge",
        "Worst-case planned load of the bus (fraction of its bit rate).",
    );
    for (bus, load) in buses.iter().zip(&g.bus_load) {
        o.sample("linegate_bus_load_planned_ratio", &[("bus", bus)], *load);
    }
    o.family(
        "linegate_bus_load_measured_ratio",
        "gauge",
        "Load of the bus over the last 100 cycles, from the frames sent and received (fraction of its bit rate; 0 when the bit rate is unknown).",
    );
    for (bus, h) in buses.iter().zip(health) {
        o.sample(
            "linegate_bus_load_measured_ratio",
            &[("bus", bus)],
            h.load_measured,
        );
    }
    o.family(
        "linegate_bus_state",
        "gauge",
        "State of the bus' interface: 1 for the state it is in (ok, faulted, recovering, not_opened), 0 for the others.",
    );
    let states = [
        (bus_state::OK, "ok"),
        (bus_state::FAULTED, "faulted"),
        (bus_state::RECOVERING, "recovering"),
        (bus_state::NOT_OPENED, "not_opened"),
    ];
    for (bus, h) in buses.iter().zip(health) {
        for (code, state) in states {
            o.sample(
                "linegate_bus_state",
                &[("bus", bus), ("state", state)],
                h.state == code,
            );
        }
    }
    o.family(
        "linegate_bus_last_error",
        "gauge",
        "Cause of the bus' last fault (the bus.last_error register: 0 none, 1 interface down, 2 interface gone, 3 transmit queue full, 4 bus-off, 5 error passive, 6 other I/O error).",
    );
    for (bus, h) in buses.iter().zip(health) {
        o.sample("linegate_bus_last_error", &[("bus", bus)], h.last_error);
    }
    type HealthCounter = (
        &'static str,
        &'static str,
        &'static str,
        fn(&crate::image::BusHealth) -> u64,
    );
    let health_figures: [HealthCounter; 9] = [
        ("linegate_bus_faults_total", "counter", "Bus faults since the start.", |h| h.faults),
        ("linegate_bus_reopen_attempts_total", "counter", "Attempts to open the interface again after a fault, since the start.", |h| h.reopen_attempts),
        ("linegate_bus_tx_retries_total", "counter", "Sends that found the transmit queue full and were tried again, since the start.", |h| h.tx_retries),
        ("linegate_bus_tx_dropped_total", "counter", "Frames given up after the cycle's budget for retries was spent, since the start.", |h| h.tx_dropped),
        ("linegate_bus_frames_sent_total", "counter", "CAN frames sent since the start.", |h| h.frames_tx),
        ("linegate_bus_frames_received_total", "counter", "CAN frames received since the start.", |h| h.frames_rx),
        ("linegate_bus_tx_error_level", "gauge", "The CAN controller's transmit error counter (TEC; error passive from 128, bus-off above 255), where its driver reports it (0 on vcan and sim).", |h| h.tx_error_counter.into()),
        ("linegate_bus_rx_error_level", "gauge", "The CAN controller's receive error counter (REC; error passive from 128), where its driver reports it (0 on vcan and sim).", |h| h.rx_error_counter.into()),
        ("linegate_bus_last_fault_timestamp_seconds", "gauge", "When the bus' last fault happened (Unix time; 0 before the first).", |h| h.fault_time_unix_s),
    ];
    for (name, kind, help, f) in health_figures {
        o.family(name, kind, help);
        for (bus, h) in buses.iter().zip(health) {
            o.sample(name, &[("bus", bus)], f(h));
        }
    }

    // ---- Per axis -------------------------------------------------------------------------
    let axes: Vec<_> = layout.axes.iter().zip(&snap.axes).collect();
    let axis_flags = [
        (
            "linegate_axis_enabled",
            "1 while the drive is in Operation enabled and the loop is closed.",
            sb::ENABLED,
        ),
        (
            "linegate_axis_faulted",
            "1 while the axis or its drive is faulted (see linegate_axis_fault_code).",
            sb::FAULT,
        ),
        (
            "linegate_axis_warning",
            "1 while a warning is active (for example a following error above half its limit).",
            sb::WARNING,
        ),
        (
            "linegate_axis_online",
            "1 while the drive is online: booted, configured and its heartbeat seen.",
            sb::BUS_OK,
        ),
        (
            "linegate_axis_moving",
            "1 while a motion generator runs (a move, a jog, a stop ramp or the demo pattern).",
            sb::MOVING,
        ),
        (
            "linegate_axis_in_position",
            "1 while the axis is at its target (the axisN.status in-position bit).",
            sb::IN_POSITION,
        ),
        (
            "linegate_axis_quick_stop_active",
            "1 while a quick stop is active.",
            sb::QUICK_STOP_ACTIVE,
        ),
        (
            "linegate_axis_plc_control",
            "1 once the PLC has taken control of the axis.",
            sb::PLC_CONTROL,
        ),
        (
            "linegate_axis_homed",
            "1 while the axis is homed (the drive reported homing attained since it booted).",
            sb::HOMED,
        ),
    ];
    for (name, help, bit) in axis_flags {
        o.family(name, "gauge", help);
        for (l, s) in &axes {
            o.sample(
                name,
                &[("bus", &l.bus), ("axis", &l.name)],
                s.status & bit != 0,
            );
        }
    }
    o.family(
        "linegate_axis_drive_state",
        "gauge",
        "CiA 402 state of the drive (the axisN.drive_state register's code).",
    );
    for (l, s) in &axes {
        o.sample(
            "linegate_axis_drive_state",
            &[("bus", &l.bus), ("axis", &l.name)],
            s.drive_state,
        );
    }
    o.family(
        "linegate_axis_fault_code",
        "gauge",
        "Last fault of the axis: the drive's EMCY error code or a gateway code (0 none); hexadecimal in the log and the README.",
    );
    for (l, s) in &axes {
        o.sample(
            "linegate_axis_fault_code",
            &[("bus", &l.bus), ("axis", &l.name)],
            s.fault_code,
        );
    }
    type AxisFigure = (
        &'static str,
        &'static str,
        fn(&crate::image::AxisStatus) -> f64,
        bool,
    );
    // (name, help, value, in user units: divided by user units per radian)
    let axis_figures: [AxisFigure; 12] = [
        (
            "linegate_axis_position_radians",
            "Actual position of the axis, load side.",
            |s| s.actual_position,
            true,
        ),
        (
            "linegate_axis_velocity_radians_per_second",
            "Actual velocity of the axis, load side.",
            |s| s.actual_velocity,
            true,
        ),
        (
            "linegate_axis_following_error_radians",
            "Following error of the axis (reference minus actual), load side.",
            |s| s.following_error,
            true,
        ),
        (
            "linegate_axis_friction_sigma0_newton_meters_per_radian",
            "Friction estimate sigma0 (bristle stiffness) of the axis' adaptive compensation.",
            |s| s.sigma0_estimate,
            false,
        ),
        (
            "linegate_axis_friction_sigma1_newton_meter_seconds_per_radian",
            "Friction estimate sigma1 (bristle damping) of the axis' adaptive compensation.",
            |s| s.sigma1_estimate,
            false,
        ),
        (
            "linegate_axis_friction_sigma2_newton_meter_seconds_per_radian",
            "Friction estimate sigma2 (viscous friction) of the axis' adaptive compensation.",
            |s| s.sigma2_estimate,
            false,
        ),
        (
            "linegate_axis_compute_seconds",
            "Time the axis' step (motion, controller, checks) took in the last cycle.",
            |s| s.compute_time_us / 1e6,
            false,
        ),
        (
            "linegate_axis_friction_torque_newton_meters",
            "The friction compensation part of the torque command, load side.",
            |s| s.torque_friction,
            false,
        ),
        (
            "linegate_axis_friction_condition",
            "Condition monitoring of the axis' friction: 0 learning its baseline (or not monitored), 1 normal, 2 warning, 3 alarm.",
            |s| f64::from(s.friction_condition),
            false,
        ),
        (
            "linegate_axis_friction_drift_ratio",
            "Drift of the torque to slide at steady speed from its baseline, (sliding - baseline) / baseline; 0 while learning.",
            |s| s.friction_drift_pct / 100.0,
            false,
        ),
        (
            "linegate_axis_friction_sliding_newton_meters",
            "The torque to slide at steady speed over the last window of condition monitoring, load side.",
            |s| s.friction_sliding_nm,
            false,
        ),
        (
            "linegate_axis_friction_baseline_newton_meters",
            "The baseline the torque to slide is judged against (0 while learning), load side.",
            |s| s.friction_baseline_nm,
            false,
        ),
    ];
    for (name, help, f, user) in axis_figures {
        o.family(name, "gauge", help);
        for (l, s) in &axes {
            let v = if user {
                f(s) / l.user_units_per_rad
            } else {
                f(s)
            };
            o.sample(name, &[("bus", &l.bus), ("axis", &l.name)], v);
        }
    }
    o.family(
        "linegate_axis_torque_newton_meters",
        "gauge",
        "Torque command of the axis (part=\"command\") and its feedback, feedforward and friction compensation parts, load side.",
    );
    for (l, s) in &axes {
        for (part, v) in [
            ("command", s.torque_command),
            ("feedback", s.torque_feedback),
            ("feedforward", s.torque_feedforward),
            ("friction", s.torque_friction),
        ] {
            o.sample(
                "linegate_axis_torque_newton_meters",
                &[("bus", &l.bus), ("axis", &l.name), ("part", part)],
                v,
            );
        }
    }

    // ---- Per arm group --------------------------------------------------------------------
    let groups: Vec<_> = layout.groups.iter().zip(&snap.groups).collect();
    let group_flags = [
        (
            "linegate_group_enabled",
            "1 while both joints are enabled and the group controller commands them.",
            gsb::ENABLED,
        ),
        (
            "linegate_group_faulted",
            "1 while a joint is faulted (see linegate_group_fault_code).",
            gsb::FAULT,
        ),
        (
            "linegate_group_warning",
            "1 while a joint's tracking error is above half its following-error limit.",
            gsb::WARNING,
        ),
        (
            "linegate_group_online",
            "1 while both joints' drives are online.",
            gsb::BUS_OK,
        ),
        (
            "linegate_group_moving",
            "1 while a move, a stop ramp or the reference pattern runs.",
            gsb::MOVING,
        ),
    ];
    for (name, help, bit) in group_flags {
        o.family(name, "gauge", help);
        for (l, s) in &groups {
            o.sample(
                name,
                &[("bus", &l.bus), ("group", &l.name)],
                s.status & bit != 0,
            );
        }
    }
    type GroupFigure = (
        &'static str,
        &'static str,
        fn(&crate::image::GroupStatus) -> f64,
    );
    let group_figures: [GroupFigure; 5] = [
        (
            "linegate_group_fault_code",
            "The first joint fault of the group (the joint's fault code; 0 none).",
            |s| s.fault_code.into(),
        ),
        (
            "linegate_group_fault_joint",
            "Which joint faulted first: 0 none, 1 or 2.",
            |s| s.fault_joint.into(),
        ),
        (
            "linegate_group_rbf_weight_norm",
            "Frobenius norm of the group controller's RBF network weights.",
            |s| s.weight_norm,
        ),
        (
            "linegate_group_motion_seconds",
            "Time since the group's current motion (move, pattern, hold after enabling) started.",
            |s| s.motion_time_s,
        ),
        (
            "linegate_group_compute_seconds",
            "Time the group controller took in the last cycle.",
            |s| s.compute_time_us / 1e6,
        ),
    ];
    for (name, help, f) in group_figures {
        o.family(name, "gauge", help);
        for (l, s) in &groups {
            o.sample(name, &[("bus", &l.bus), ("group", &l.name)], f(s));
        }
    }
    type JointFigure = (
        &'static str,
        &'static str,
        fn(&crate::image::GroupStatus, usize) -> f64,
        bool,
    );
    let joint_figures: [JointFigure; 4] = [
        ("linegate_group_tracking_error_radians", "Reference minus actual of each joint (joint=\"1\" or \"2\", axis its axis), load side.", |s, j| s.tracking_error[j], true),
        ("linegate_group_tracking_rms_radians", "RMS of each joint's tracking error since the current motion started, load side.", |s, j| s.tracking_rms[j], true),
        ("linegate_group_torque_newton_meters", "Torque commanded to each joint.", |s, j| s.torque[j], false),
        ("linegate_group_rbf_torque_newton_meters", "The RBF network's part of each joint's torque.", |s, j| s.torque_rbf[j], false),
    ];
    for (name, help, f, user) in joint_figures {
        o.family(name, "gauge", help);
        for (l, s) in &groups {
            for (j, (axis, per_rad)) in l.joints.iter().enumerate() {
                let v = if user { f(s, j) / per_rad } else { f(s, j) };
                let joint = if j == 0 { "1" } else { "2" };
                o.sample(
                    name,
                    &[
                        ("bus", &l.bus),
                        ("group", &l.name),
                        ("joint", joint),
                        ("axis", axis),
                    ],
                    v,
                );
            }
        }
    }

    // ---- Per heater -----------------------------------------------------------------------
    let heaters: Vec<_> = layout.heaters.iter().zip(&snap.heaters).collect();
    let heater_flags = [
        (
            "linegate_heater_regulating",
            "1 while the heater is enabled and regulating (no alarm).",
            hsb::REGULATING,
        ),
        (
            "linegate_heater_at_setpoint",
            "1 while the temperature is within 2 % of the span from ambient to the setpoint.",
            hsb::AT_SETPOINT,
        ),
        (
            "linegate_heater_online",
            "1 while the heater's node is online.",
            hsb::BUS_OK,
        ),
    ];
    for (name, help, bit) in heater_flags {
        o.family(name, "gauge", help);
        for (l, s) in &heaters {
            o.sample(
                name,
                &[("bus", &l.bus), ("heater", &l.name)],
                s.status & bit != 0,
            );
        }
    }
    o.family(
        "linegate_heater_alarm",
        "gauge",
        "1 while the heater's alarm is latched (alarm=over_temperature, sensor_fault, open_circuit, communication, boot_failed, rebooted, unsupervised); the output is 0 while any is.",
    );
    let alarms = [
        (hab::OVER_TEMPERATURE, "over_temperature"),
        (hab::SENSOR_FAULT, "sensor_fault"),
        (hab::OPEN_CIRCUIT, "open_circuit"),
        (hab::COMMUNICATION, "communication"),
        (hab::BOOT_FAILED, "boot_failed"),
        (hab::REBOOTED, "rebooted"),
        (hab::UNSUPERVISED, "unsupervised"),
    ];
    for (l, s) in &heaters {
        for (bit, alarm) in alarms {
            o.sample(
                "linegate_heater_alarm",
                &[("bus", &l.bus), ("heater", &l.name), ("alarm", alarm)],
                s.alarms & bit != 0,
            );
        }
    }
    type HeaterFigure = (
        &'static str,
        &'static str,
        fn(&crate::image::HeaterStatus) -> f64,
    );
    let heater_figures: [HeaterFigure; 4] = [
        (
            "linegate_heater_temperature_celsius",
            "Temperature of the heater.",
            |s| s.temperature_c,
        ),
        (
            "linegate_heater_setpoint_celsius",
            "Setpoint in use (0 while disabled).",
            |s| s.setpoint_c,
        ),
        (
            "linegate_heater_power_ratio",
            "Output power of the heater (fraction of full power).",
            |s| s.power_pct / 100.0,
        ),
        (
            "linegate_heater_emcy_code",
            "Last EMCY error code of the heater's node (0 after its error reset).",
            |s| s.emcy_code.into(),
        ),
    ];
    for (name, help, f) in heater_figures {
        o.family(name, "gauge", help);
        for (l, s) in &heaters {
            o.sample(name, &[("bus", &l.bus), ("heater", &l.name)], f(s));
        }
    }
    o.family(
        "linegate_heater_gain",
        "gauge",
        "Gains of the heater's controller in use (term=kp [% per K], ki [% per K s], kd [% s per K]).",
    );
    for (l, s) in &heaters {
        for (term, v) in [("kp", s.kp), ("ki", s.ki), ("kd", s.kd)] {
            o.sample(
                "linegate_heater_gain",
                &[("bus", &l.bus), ("heater", &l.name), ("term", term)],
                v,
            );
        }
    }

    // ---- The PLC side and the gateway -----------------------------------------------------
    if layout.modbus {
        o.family(
            "linegate_modbus_clients",
            "gauge",
            "Modbus/TCP clients connected now.",
        );
        o.sample("linegate_modbus_clients", &[], figures.modbus_clients);
        for (c, v) in ServerCounter::ALL.iter().zip(figures.server) {
            let (name, doc) = c.doc();
            let name = format!("linegate_modbus_{name}_total");
            // The registers wrap at 2^32; Prometheus takes a wrap as a counter reset.
            let help = doc.strip_suffix(" (wraps)").unwrap_or(doc);
            o.family(
                &name,
                "counter",
                &format!("{help} (the gateway.* register of that name; wraps at 2^32)."),
            );
            o.sample(&name, &[], v);
        }
        o.family(
            "linegate_plc_watchdog_expired",
            "gauge",
            "1 while the PLC watchdog is expired (motion stopped until the PLC feeds it again).",
        );
        o.sample("linegate_plc_watchdog_expired", &[], g.watchdog_expired);
        o.family(
            "linegate_plc_watchdog_expiries_total",
            "counter",
            "Expiries of the PLC watchdog since the start (gateway.watchdog unchanged too long, or the PLC's connection closed).",
        );
        o.sample(
            "linegate_plc_watchdog_expiries_total",
            &[],
            g.watchdog_expiries,
        );
        o.family(
            "linegate_plc_connections_lost_total",
            "counter",
            "Times the Modbus connection holding control (the PLC's) closed, since the start.",
        );
        o.sample("linegate_plc_connections_lost_total", &[], figures.plc_lost);
    }
    o.family(
        "linegate_log_lines_dropped_total",
        "counter",
        "Log lines dropped since the start because the log's queue was full (stderr not read fast enough).",
    );
    o.sample(
        "linegate_log_lines_dropped_total",
        &[],
        figures.log_lines_dropped,
    );
    o.s
}

/// The answer to one request head (`head` up to its blank line, or all that came).
fn respond(head: &[u8], complete: bool, body: impl FnOnce() -> String) -> Vec<u8> {
    let reply = |status: &str, extra: &str, body: &str| {
        format!(
            "HTTP/1.1 {status}\r\nContent-Type: text/plain; charset=utf-8\r\nContent-Length: {}\r\n{extra}Connection: close\r\n\r\n{body}",
            body.len()
        )
        .into_bytes()
    };
    if !complete {
        return reply(
            "431 Request Header Fields Too Large",
            "",
            "request head too large\n",
        );
    }
    let line = head.split(|b| *b == b'\n').next().unwrap_or_default();
    let line = String::from_utf8_lossy(line);
    let mut parts = line.trim_end_matches('\r').split(' ');
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return reply("400 Bad Request", "", "bad request line\n");
    };
    if !version.starts_with("HTTP/1.") {
        return reply("400 Bad Request", "", "HTTP/1.x only\n");
    }
    let path = target.split('?').next().unwrap_or_default();
    if path != "/metrics" {
        return reply(
            "404 Not Found",
            "",
            "not found: the metrics are at /metrics\n",
        );
    }
    match method {
        "GET" | "HEAD" => {
            let text = body();
            let mut out = format!(
                "HTTP/1.1 200 OK\r\nContent-Type: {CONTENT_TYPE}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                text.len()
            )
            .into_bytes();
            if method == "GET" {
                out.extend_from_slice(text.as_bytes());
            }
            out
        }
        _ => reply(
            "405 Method Not Allowed",
            "Allow: GET, HEAD\r\n",
            "GET or HEAD only\n",
        ),
    }
}

/// Reads a request head (up to the blank line, at most [`MAX_REQUEST_BYTES`]); `complete` is
/// false if it did not fit.
async fn read_head(
    s: &mut (impl tokio::io::AsyncRead + Unpin),
) -> std::io::Result<(Vec<u8>, bool)> {
    let mut buf = vec![0u8; MAX_REQUEST_BYTES];
    let mut n = 0;
    loop {
        if n == buf.len() {
            return Ok((buf, false));
        }
        let got = s.read(&mut buf[n..]).await?;
        if got == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        n += got;
        if buf[..n].windows(4).any(|w| w == b"\r\n\r\n")
            || buf[..n].windows(2).any(|w| w == b"\n\n")
        {
            buf.truncate(n);
            return Ok((buf, true));
        }
    }
}

async fn connection(mut s: tokio::net::TcpStream, exporter: Arc<Exporter>) {
    let Ok(Ok((head, complete))) = tokio::time::timeout(READ_TIMEOUT, read_head(&mut s)).await
    else {
        return; // silent, slow or closed: nothing to answer
    };
    let out = respond(&head, complete, || exporter.render());
    let _ = tokio::time::timeout(READ_TIMEOUT, async {
        s.write_all(&out).await?;
        s.shutdown().await
    })
    .await;
}

/// Serves the metrics on `listener` until the task is dropped; accept() errors are retried
/// after a pause (for example no file descriptor left).
pub async fn serve(listener: tokio::net::TcpListener, exporter: Arc<Exporter>) {
    let slots = Arc::new(tokio::sync::Semaphore::new(MAX_CONNECTIONS));
    loop {
        match listener.accept().await {
            Ok((s, _peer)) => {
                let Ok(permit) = slots.clone().try_acquire_owned() else {
                    drop(s); // every slot busy: closed at once
                    continue;
                };
                let exporter = exporter.clone();
                tokio::spawn(async move {
                    connection(s, exporter).await;
                    drop(permit);
                });
            }
            Err(e) => {
                tracing::warn!("metrics: accept failed: {e}; retrying in 100 ms");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

#[cfg(test)]
#[path = "metrics_tests.rs"]
mod tests;
