//! The checked configuration the service runs on. Built from [`super::file`] by
//! [`Settings::try_from_file`], which refuses anything out of range with the key and the reason.
use std::collections::HashSet;
use std::net::SocketAddr;
use std::time::Duration;

use control::arm::plant::ArmParams;
use control::process::heater::HeaterParams;

use super::file::{
    AxisFile, BusFile, FileConfig, FrictionFile, GroupFile, HeaterFile, IdentityFile, MasterFile,
    MetricsFile, ModbusFile, SparkplugFile, TlsFile, VirtualMasterFile,
};
use crate::plan::CyclePlan;
use crate::supervision::{CommErrorReaction, MasterSettings};

/// CiA 301 bit rates (CiA 301 clause 7.2.1, bit timing table) [bit/s].
pub const STANDARD_BITRATES: [u32; 8] = [
    10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
];

/// Most axes, arm groups and heaters of one gateway (the register map's room for them).
pub const MAX_AXES: usize = 39;
pub const MAX_GROUPS: usize = 10;
pub const MAX_HEATERS: usize = 10;
/// Most virtual masters of one gateway (the register map's room for them).
pub const MAX_VIRTUAL_MASTERS: usize = 10;

/// The whole validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pub gateway_name: String,
    pub status_interval: Option<Duration>,
    /// The bus threads' scheduling.
    pub realtime: Realtime,
    pub modbus: Option<ModbusSettings>,
    /// `metrics.listen`: where the Prometheus endpoint listens (none: off).
    pub metrics_listen: Option<SocketAddr>,
    /// `[sparkplug]`: the MQTT Sparkplug B edge node (none: off).
    pub sparkplug: Option<SparkplugSettings>,
    /// The file the axes' friction baselines are kept in (`gateway.friction_baseline`, resolved
    /// against the configuration file's directory by [`Settings::load`](super::Settings::load),
    /// which also puts `<config stem>.baseline.toml` there when the key is left out); none:
    /// the baselines are learnt again at every start (the embedded demo).
    pub friction_baseline_file: Option<std::path::PathBuf>,
    /// `gateway.command_socket`: the Unix socket of CiA 309-3 command lines (resolved against
    /// the configuration file's directory by [`Settings::load`](super::Settings::load)).
    pub command_socket: Option<std::path::PathBuf>,
    /// `gateway.command_tcp`: the same on TCP, on a loopback address.
    pub command_tcp: Option<std::net::SocketAddr>,
    pub buses: Vec<BusSettings>,
}

/// Order of the two registers of a 32-bit value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WordOrder {
    HighFirst,
    LowFirst,
}

/// A client allowlist entry: an address and a prefix length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AllowEntry {
    pub addr: std::net::IpAddr,
    pub prefix: u8,
}

impl AllowEntry {
    /// Whether `ip` is inside this block.
    pub fn contains(&self, ip: std::net::IpAddr) -> bool {
        use std::net::IpAddr::{V4, V6};
        match (self.addr, ip) {
            (V4(a), V4(b)) => {
                let mask = u32::MAX
                    .checked_shl(32 - u32::from(self.prefix))
                    .unwrap_or(0);
                u32::from(a) & mask == u32::from(b) & mask
            }
            (V6(a), V6(b)) => {
                let mask = u128::MAX
                    .checked_shl(128 - u32::from(self.prefix))
                    .unwrap_or(0);
                u128::from(a) & mask == u128::from(b) & mask
            }
            _ => false,
        }
    }
}

/// `[modbus]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct ModbusSettings {
    pub listen: SocketAddr,
    pub read_only_listen: Option<SocketAddr>,
    pub max_connections: usize,
    pub allow: Vec<AllowEntry>,
    pub word_order: WordOrder,
    pub watchdog_timeout: Option<Duration>,
    // Availability (issue 16).
    /// A connection that begins no request for this long is closed (`None`: never).
    pub idle_timeout: Option<Duration>,
    /// A request, once begun, must be complete within this long, and a response taken by the
    /// client; the connection is closed otherwise.
    pub frame_timeout: Duration,
    /// TCP keepalive of every connection (`None`: off).
    pub keepalive: Option<TcpKeepalive>,
    /// The addresses that `reserved_connections` slots of the read-write listener are kept
    /// for (empty: no slot is reserved).
    pub reserved_for: Vec<AllowEntry>,
    /// Slots of `max_connections` only `reserved_for` may take (0 when it is empty).
    pub reserved_connections: usize,
    /// The Modbus/TCP Security listener, if configured.
    pub tls: Option<TlsSettings>,
    /// SDO access from the PLC (CiA 309-2).
    pub sdo: PlcSdo,
}

/// An axis' mode of operation (CiA 402-2 6060h): who closes the position loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DriveMode {
    /// Cyclic synchronous torque (10): linegate's controller, the paper's.
    #[default]
    Cst,
    /// Cyclic synchronous position (8): the drive's loops, from linegate's interpolated
    /// position (607Ah) every SYNC.
    Csp,
    /// Cyclic synchronous velocity (9): the drive's velocity loop, from linegate's
    /// interpolated velocity plus its position correction (60FFh) every SYNC.
    Csv,
}

/// The position correction of a CSV axis [1/s]: the velocity sent is the reference's plus this
/// times the position error (a 50 ms time constant, well inside a drive's velocity loop).
pub const CSV_POSITION_GAIN: f64 = 20.0;

impl DriveMode {
    /// 6060h's value.
    pub fn code(self) -> i8 {
        match self {
            DriveMode::Cst => 10,
            DriveMode::Csp => 8,
            DriveMode::Csv => 9,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            DriveMode::Cst => "cst",
            DriveMode::Csp => "csp",
            DriveMode::Csv => "csv",
        }
    }

    /// The set-point's RPDO1 mapping entry beside the controlword: 6071h (INTEGER16),
    /// 607Ah or 60FFh (INTEGER32).
    pub fn setpoint_mapping(self) -> u32 {
        match self {
            DriveMode::Cst => 0x6071_0010,
            DriveMode::Csp => 0x607A_0020,
            DriveMode::Csv => 0x60FF_0020,
        }
    }

    /// Bytes of RPDO1: the controlword and the set-point.
    pub fn rpdo1_len(self) -> usize {
        2 + (self.setpoint_mapping() & 0xFF) as usize / 8
    }
}

/// `[modbus.sdo]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct PlcSdo {
    pub enabled: bool,
    pub timeout: Duration,
    pub writable: Vec<WritableObject>,
}

impl Default for PlcSdo {
    fn default() -> Self {
        Self {
            enabled: true,
            timeout: Duration::from_millis(super::file::default_plc_sdo_timeout_ms()),
            writable: Vec::new(),
        }
    }
}

impl PlcSdo {
    /// Whether the PLC may write this object of this node.
    pub fn may_write(&self, node: u8, index: u16, sub: u8) -> bool {
        self.writable.iter().any(|w| {
            w.index == index && w.sub.is_none_or(|s| s == sub) && w.node.is_none_or(|n| n == node)
        })
    }
}

/// An object the PLC may write (`None`: every sub-index, every node).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WritableObject {
    pub index: u16,
    pub sub: Option<u8>,
    pub node: Option<u8>,
}

/// `[modbus.sdo]`: the timeout in range, each writable object an object of a node.
fn validate_plc_sdo(f: &super::file::ModbusSdoFile) -> Result<PlcSdo, Refusal> {
    if !(100..=60_000).contains(&f.timeout_ms) {
        return refuse(
            "modbus.sdo.timeout_ms",
            format!("is {}, must be 100 to 60000 ms", f.timeout_ms),
        );
    }
    let mut writable = Vec::new();
    for (i, w) in f.writable.iter().enumerate() {
        let key = |k: &str| format!("modbus.sdo.writable[{i}].{k}");
        if !(1..=0xFFFF).contains(&w.index) {
            return refuse(
                key("index"),
                format!("is {}, must be 0x0001 to 0xFFFF", w.index),
            );
        }
        let sub = match w.sub {
            Some(s) if !(0..=255).contains(&s) => {
                return refuse(key("sub"), format!("is {s}, must be 0 to 255"))
            }
            s => s.map(|s| s as u8),
        };
        let node = match w.node {
            Some(n) if !(1..=127).contains(&n) => {
                return refuse(key("node"), format!("is {n}, must be a node id, 1 to 127"))
            }
            n => n.map(|n| n as u8),
        };
        writable.push(WritableObject {
            index: w.index as u16,
            sub,
            node,
        });
    }
    Ok(PlcSdo {
        enabled: f.enabled,
        timeout: Duration::from_millis(f.timeout_ms),
        writable,
    })
}

/// What a Modbus role may do (`modbus.tls.roles`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rights {
    /// Read functions only; a write is answered with exception 01 (MB-TCP-Security's answer to
    /// a request the role is not authorized for).
    Read,
    /// Reads and writes (commands).
    ReadWrite,
}

impl Rights {
    pub fn name(self) -> &'static str {
        match self {
            Rights::Read => "read",
            Rights::ReadWrite => "read_write",
        }
    }
}

/// `[modbus.tls]`, validated: the files read and parsed, the key checked against the
/// certificate (by building the TLS configuration once).
#[derive(Debug, Clone, PartialEq)]
pub struct TlsSettings {
    pub listen: SocketAddr,
    /// The server's chain, end-entity certificate first.
    pub cert_chain: Vec<rustls_pki_types::CertificateDer<'static>>,
    pub key: TlsKey,
    /// The key's file, as configured (`run` warns if others than its owner may read it).
    pub key_path: std::path::PathBuf,
    /// The CA certificates client certificates must chain to.
    pub client_ca: Vec<rustls_pki_types::CertificateDer<'static>>,
    pub roles: std::collections::BTreeMap<String, Rights>,
    pub handshake_timeout: Duration,
}

/// The server's private key; its Debug shows no key material.
#[derive(PartialEq)]
pub struct TlsKey(pub rustls_pki_types::PrivateKeyDer<'static>);

impl Clone for TlsKey {
    fn clone(&self) -> Self {
        Self(self.0.clone_key())
    }
}

impl std::fmt::Debug for TlsKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TlsKey(..)")
    }
}

/// TCP keepalive of a Modbus connection: after `idle` of silence a probe every `interval`;
/// a peer that answers none of `count` probes is dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TcpKeepalive {
    pub idle: Duration,
    pub interval: Duration,
    pub count: u32,
}

impl TcpKeepalive {
    /// How long after it last answered a dead peer is dropped.
    pub fn dead_after(&self) -> Duration {
        self.idle + self.interval * self.count
    }
}

/// How the bus threads are scheduled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Realtime {
    /// Normal priority (`realtime_priority = 0`).
    Off,
    /// SCHED_FIFO at this priority, with locked memory; a refusal is logged as a warning.
    Fixed(i32),
    /// The same where the process is allowed to; normal priority otherwise (the key left out).
    Auto(i32),
}

/// How a bus reaches its drives.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusKind {
    /// A Linux SocketCAN interface.
    SocketCan { interface: String },
    /// Simulated drives in-process (the embedded default).
    Sim,
}

/// One CAN bus, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct BusSettings {
    pub name: String,
    pub kind: BusKind,
    pub bitrate: u32,
    pub cycle: Duration,
    pub sync_counter: Option<u8>,
    /// The kernel sends the SYNC (SocketCAN's broadcast manager), not the bus thread.
    pub sync_by_kernel: bool,
    /// How the axes share the bus' PDOs.
    pub pdo_layout: PdoLayout,
    /// Why (`pdo_layout = "auto"` decides from the drives' EDS files).
    pub layout_choice: LayoutChoice,
    pub boot_timeout: Duration,
    pub sdo_timeout: Duration,
    pub retries: u32,
    pub heartbeat_period: Duration,
    pub heartbeat_timeout: Duration,
    pub max_missing_tpdos: u32,
    /// The gateway's heartbeat and the supervision each node is given.
    pub master: MasterSettings,
    pub axes: Vec<AxisSettings>,
    pub groups: Vec<GroupSettings>,
    pub heaters: Vec<HeaterSettings>,
    /// The virtual masters of the lines on this bus, stepped by its cycle.
    pub masters: Vec<VirtualMasterSettings>,
}

/// A line's virtual master, validated (master units: `unit`).
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualMasterSettings {
    pub name: String,
    pub unit: String,
    /// The ramps and limits, in master units (`control::motion::master`).
    pub config: control::motion::master::MasterConfig,
    /// The highest rate the PLC may set [products/min].
    pub max_ppm: f64,
}

/// A virtual master's pitch [master units per product], acceleration and jerk
/// [master units/s^2, /s^3] and top rate [products/min]: from the smallest value that is not
/// a mistake to the largest a packaging line could mean.
pub const MASTER_PITCH: (f64, f64) = (1e-3, 1e6);
pub const MASTER_ACCELERATION: (f64, f64) = (1e-3, 1e9);
pub const MASTER_JERK: (f64, f64) = (1e-3, 1e12);
pub const MASTER_MAX_PPM: (f64, f64) = (1e-3, 100_000.0);

/// The controller of an arm group.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GroupController {
    /// Computed torque compounded with the RBF network.
    CtRbf,
    /// Computed torque with the model alone.
    Ct,
}

/// A two-joint arm, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupSettings {
    pub name: String,
    /// Indices into the bus' `axes` of joint 1 and joint 2.
    pub joints: [usize; 2],
    pub controller: GroupController,
    /// The controller's model.
    pub model: ArmParams,
    pub kp: f64,
    pub kv: f64,
    pub lyapunov_q: f64,
    pub learning_rate: f64,
    pub weight_leak: f64,
}

/// The controller of a heater.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeaterControllerKind {
    /// The fuzzy-neural self-tuning PID.
    FuzzyNnPid,
    /// The fixed SIMC PI with anti-windup.
    Pid,
}

/// A heater, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct HeaterSettings {
    pub name: String,
    pub node_id: u8,
    pub controller: HeaterControllerKind,
    /// Loop period in bus cycles (the node's TPDO transmission type).
    pub period_cycles: u8,
    /// Loop period in plant time (real period times `time_scale`).
    pub plant_period_s: f64,
    pub time_scale: f64,
    pub identity: Option<Identity>,
    pub setpoint_max_c: f64,
    pub over_temperature_c: f64,
    pub sensor_min_c: f64,
    pub sensor_max_c: f64,
    pub model: HeaterParams,
    pub allow_unsupervised: bool,
}

/// Why a bus has its [`PdoLayout`].
#[derive(Debug, Clone, PartialEq)]
pub enum LayoutChoice {
    /// `pdo_layout` names it.
    Configured,
    /// `pdo_layout = "auto"` chose it, for this reason.
    Auto(String),
    /// `pdo_layout = "auto"` on a bus that per_axis would load past the warning and whose
    /// every axis names an EDS: [`Settings::load`] reads the files and decides
    /// ([`BusSettings::choose_layout`]); `per_axis` until then.
    AutoPending,
}

/// The reason a bus whose cycle plan needs more than the whole bus is refused (`None` when it
/// fits). It names the shared layout where that would fit.
pub(crate) fn overload(bus: &BusSettings) -> Option<String> {
    let load = bus.plan().load();
    if load.load <= 1.0 {
        return None;
    }
    let shared = Some(shared_load(bus))
        .filter(|l| bus.pdo_layout == PdoLayout::PerAxis && *l <= 1.0)
        .map_or(String::new(), |l| {
            format!(
                ", pdo_layout = \"shared\" ({:.0} %, drives that accept dummy mapping)",
                l * 100.0
            )
        });
    let auto = match &bus.layout_choice {
        LayoutChoice::Auto(why) => format!(" (pdo_layout = \"auto\": {why})"),
        _ => String::new(),
    };
    Some(format!(
        "the cycle plan needs {:.0} % of the bus ({} frames, {} bits worst case per {} us at {} bit/s): use fewer axes per bus{shared}, a longer cycle_us or a higher bitrate{auto}",
        load.load * 100.0,
        load.frames,
        load.bits,
        bus.cycle.as_micros(),
        bus.bitrate
    ))
}

/// The bus' load (fraction of the bus) in the shared layout.
pub(crate) fn shared_load(bus: &BusSettings) -> f64 {
    let mut s = bus.clone();
    s.pdo_layout = PdoLayout::Shared;
    s.plan().load().load
}

/// How the axes of a bus share its PDOs (the frames of each are in [`crate::plan`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoLayout {
    /// Per drive an RPDO with controlword and torque and a TPDO with position and velocity,
    /// every cycle: what every CiA 402 drive supports, two axes per 1 Mbit/s bus at 1 ms.
    PerAxis,
    /// The torques of up to four axes in one RPDO (dummy mapping), the controlword on change,
    /// position alone every cycle: twice the axes, on drives that support dummy mapping.
    Shared,
}

impl PdoLayout {
    /// Its name in the configuration file.
    pub fn as_str(self) -> &'static str {
        match self {
            PdoLayout::PerAxis => "per_axis",
            PdoLayout::Shared => "shared",
        }
    }
}

impl BusSettings {
    /// Decides an `auto` layout. `obstacle`: why the drives cannot take the shared layout
    /// (`axis "x" names no eds`, or what its EDS lacks), `None` when every drive's EDS allows
    /// it. Shared only where `per_axis` would pass the load warning
    /// ([`crate::plan::WARN_LOAD`]): `per_axis` sends every drive its controlword every cycle
    /// and works with every CiA 402 drive, so it stays wherever the bus has room for it.
    pub fn choose_layout(&mut self, obstacle: Option<&str>) {
        let warn = crate::plan::WARN_LOAD * 100.0;
        self.pdo_layout = PdoLayout::PerAxis;
        let need = self.plan().load().load * 100.0;
        let why = match obstacle {
            _ if need <= warn => {
                format!("per_axis needs {need:.1} %, under the {warn:.0} % at which check warns")
            }
            Some(obstacle) => format!(
                "per_axis would need {need:.1} %, over the {warn:.0} % at which check warns, but {obstacle}"
            ),
            None => {
                self.pdo_layout = PdoLayout::Shared;
                format!(
                    "per_axis would need {need:.1} %, over the {warn:.0} % at which check warns, and every drive's EDS allows the INTEGER16 dummy"
                )
            }
        };
        self.layout_choice = LayoutChoice::Auto(why);
    }

    /// The frames this bus carries each cycle.
    pub fn plan(&self) -> CyclePlan {
        CyclePlan::for_bus(self)
    }
}

/// The position controller of an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerKind {
    /// Immersion-and-invariance adaptive LuGre friction compensation.
    Ii,
    /// PID with static friction feedforward (nominal Coulomb + viscous).
    PidFf,
    /// PID at the same bandwidth.
    Pid,
}

/// Expected identity of a drive (object 0x1018).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    pub vendor_id: u32,
    pub product_code: Option<u32>,
    pub revision: Option<u32>,
}

/// Nominal LuGre parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Friction {
    pub coulomb_nm: f64,
    pub static_nm: f64,
    pub stribeck_rad_s: f64,
    pub sigma0_nm_rad: f64,
    pub sigma1_nm_s_rad: f64,
    pub sigma2_nm_s_rad: f64,
}

/// One axis, validated. Everything is load side, SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisSettings {
    pub name: String,
    pub node_id: u8,
    pub controller: ControllerKind,
    /// Who closes the position loop (`mode`).
    pub mode: DriveMode,
    pub identity: Option<Identity>,
    pub encoder_counts_per_rev: u32,
    pub gear_ratio: f64,
    pub rated_torque_nm: f64,
    pub user_units_per_rev: f64,
    pub user_unit: String,
    pub torque_limit_nm: f64,
    pub velocity_limit_rad_s: f64,
    pub acceleration_limit_rad_s2: f64,
    pub jerk_limit_rad_s3: f64,
    pub soft_min_rad: f64,
    pub soft_max_rad: f64,
    pub following_error_rad: f64,
    pub inertia_kg_m2: f64,
    pub damping_nm_s_rad: f64,
    pub friction: Friction,
    pub bandwidth_rad_s: f64,
    pub adaptation_gamma: f64,
    pub adaptation_k1: f64,
    pub integral_rate_per_s: f64,
    pub ii_integral_rate_per_s: f64,
    /// The drive's reaction to losing the gateway (6007h).
    pub comm_error_reaction: CommErrorReaction,
    pub allow_unsupervised: bool,
    /// In position: |actual - target| within this, for `position_window_time` [rad].
    pub position_window_rad: f64,
    pub position_window_time: Duration,
    /// At standstill: |velocity| within this, for `position_window_time` [rad/s].
    pub standstill_velocity_rad_s: f64,
    /// The drive's EDS/DCF (`eds`), resolved against the configuration file's directory by
    /// [`Settings::load`](super::Settings::load); read by [`crate::eds_check`].
    pub eds: Option<std::path::PathBuf>,
    /// The drive's DCF (`dcf`), resolved as `eds` is; its parameters are in `parameters`.
    pub dcf: Option<std::path::PathBuf>,
    /// The objects the boot writes after its own configuration, in order: the DCF's (read by
    /// [`Settings::load`](super::Settings::load)), then the `parameters` list's.
    pub parameters: Vec<crate::parameters::Parameter>,
    /// The DCF's entries that are not written, and why.
    pub dcf_skipped: Vec<crate::parameters::Skipped>,
    /// Store the parameters in the drive (1010h sub 1) after the readback.
    pub store_parameters: bool,
    /// A modulo axis' period [user units] (`limits.modulo`): the PLC sees its position within
    /// `[0, modulo)` and a turn count, and moves to targets in that range by a direction.
    pub modulo: Option<control::motion::modulo::Modulo>,
    /// Condition monitoring of the axis' friction (`condition`); none: off.
    pub condition: Option<control::condition::MonitorConfig>,
    /// The baseline it is judged against, as read from the baseline file (none: learnt).
    pub friction_baseline: Option<control::condition::FrictionLevels>,
    /// The master the PLC may gear or cam this axis to (on its bus).
    pub master: Option<MasterRef>,
    /// The cam tables the PLC may run this axis on (`cams`, in that order), in the axis' user
    /// units over its master's units.
    pub cams: Vec<AxisCam>,
    /// The drive's homing (`homing`); none: the axis has no homing.
    pub homing: Option<HomingSettings>,
    /// Print-mark registration (`registration`), in its master's units; none: no touch probe.
    pub registration: Option<RegistrationSettings>,
}

/// `[bus.axis.registration]`, validated against the virtual master's pitch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegistrationSettings {
    /// The rule (`control::motion::registration`), its pitch the master's.
    pub config: control::motion::registration::RegistrationConfig,
    /// The master distance each correction is applied over (MC_Phasing's).
    pub phase_distance: f64,
}

/// An axis' master: a virtual master, or another axis of the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MasterRef {
    /// Its index in the bus' `masters`.
    Virtual(usize),
    /// Another axis (its index in the bus' `axes`), in its user units.
    Axis { axis: usize, source: MasterSource },
}

/// What of an axis a slave follows (`master_source`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MasterSource {
    /// The reference linegate gives the master axis.
    Setpoint,
    /// Its measured position and velocity.
    Actual,
}

/// A cam table an axis may run: its `[[cam]]` name and the validated table (shared: a cam
/// in in the cycle copies a pointer, not the segments).
#[derive(Debug, Clone, PartialEq)]
pub struct AxisCam {
    pub name: String,
    pub table: std::sync::Arc<control::motion::cam::CamTable>,
}

/// `[bus.axis.homing]`, validated: what the boot writes (6098h, 6099h, 609Ah, 607Ch, as the
/// first of the axis' `parameters`) and what the axis runtime needs to run it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomingSettings {
    /// 6098h.
    pub method: i8,
    /// 6099h sub 1, sub 2 [rad/s].
    pub search_velocity_rad_s: f64,
    pub zero_velocity_rad_s: f64,
    /// 609Ah [rad/s^2].
    pub acceleration_rad_s2: f64,
    /// 607Ch [rad].
    pub offset_rad: f64,
    /// Moves and gear-ins wait for the axis to be homed.
    pub required: bool,
    /// How long the drive may take to report homing attained.
    pub timeout: Duration,
}

impl AxisSettings {
    /// Load-side radians per encoder count.
    pub fn rad_per_count(&self) -> f64 {
        std::f64::consts::TAU / (f64::from(self.encoder_counts_per_rev) * self.gear_ratio)
    }

    /// User units (as the PLC sees positions) per load-side radian.
    pub fn user_units_per_rad(&self) -> f64 {
        self.user_units_per_rev / std::f64::consts::TAU
    }

    /// The limits of a move the PLC asked for in user units (0: the configured limit; never
    /// above the configured limits).
    pub fn move_limits(
        &self,
        velocity: f64,
        acceleration: f64,
        jerk: f64,
    ) -> control::trajectory::MotionLimits {
        let k = self.user_units_per_rad();
        let pick = |plc: f64, cfg: f64| if plc > 0.0 { (plc / k).min(cfg) } else { cfg };
        control::trajectory::MotionLimits {
            velocity_radps: pick(velocity, self.velocity_limit_rad_s),
            accel_radps2: pick(acceleration, self.acceleration_limit_rad_s2),
            jerk_radps3: pick(jerk, self.jerk_limit_rad_s3),
        }
    }

    /// Target torque 0x6071 (thousandths of rated motor torque) for a load-side torque.
    pub fn torque_to_permille(&self, torque_nm: f64) -> i16 {
        let permille = torque_nm / self.gear_ratio / self.rated_torque_nm * 1000.0;
        permille.round().clamp(-32768.0, 32767.0) as i16
    }
}

/// An error of validation: (key, reason).
pub type Refusal = (String, String);

fn refuse<T>(key: impl Into<String>, reason: impl Into<String>) -> Result<T, Refusal> {
    Err((key.into(), reason.into()))
}

fn check_range(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<f64, Refusal> {
    if !v.is_finite() || v < lo || v > hi {
        return refuse(key, format!("is {v}, must be between {lo} and {hi} {unit}"));
    }
    Ok(v)
}

/// A positive quantity from `lo` (above zero: a documented smallest value, so that zero, a
/// subnormal or an absurdly small number is refused) to `hi`.
fn check_positive(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<f64, Refusal> {
    debug_assert!(lo > 0.0);
    if !v.is_finite() || v < lo || v > hi {
        return refuse(
            key,
            format!("is {v}, must be a positive number of {unit}, from {lo} to {hi}"),
        );
    }
    Ok(v)
}

/// A quantity from 0 to `hi`.
fn check_nonnegative(key: &str, v: f64, hi: f64, unit: &str) -> Result<f64, Refusal> {
    if !v.is_finite() || !(0.0..=hi).contains(&v) {
        return refuse(
            key,
            format!("is {v}, must be zero or a positive number of {unit}, at most {hi}"),
        );
    }
    Ok(v)
}

/// `gateway.status_interval_s`: 0 (off) or this range [s]. Below 0.1 s the status lines are a
/// flood (and below 1 ns the interval is zero, which the timer refuses); above a day they tell
/// nothing.
pub const STATUS_INTERVAL_S: (f64, f64) = (0.1, 86_400.0);

/// `modbus.watchdog_timeout_ms`: 0 (off) or this range [ms].
pub const WATCHDOG_TIMEOUT_MS: (u64, u64) = (10, 3_600_000);

/// The simulator's ranges of gear ratio and rated torque (`vcan_sim`'s node configuration): a
/// `sim` bus refuses a drive outside them.
pub const SIM_GEAR_RATIO: (f64, f64) = (0.001, 1000.0);
pub const SIM_RATED_TORQUE_NM: (f64, f64) = (0.001, 1000.0);

/// Longest heater dead time, in loop periods (the self-tuning PID's delay line holds one sample
/// per period).
pub const MAX_DEAD_TIME_PERIODS: f64 = 10_000.0;

fn parse_allow(key: &str, s: &str) -> Result<AllowEntry, Refusal> {
    let (addr, prefix) = match s.split_once('/') {
        Some((a, p)) => (a, Some(p)),
        None => (s, None),
    };
    let addr: std::net::IpAddr = addr.trim().parse().map_err(|_| {
        (
            key.to_string(),
            format!("{s:?} is not an IP address or CIDR block"),
        )
    })?;
    let max = if addr.is_ipv4() { 32 } else { 128 };
    let prefix = match prefix {
        None => max,
        Some(p) => match p.trim().parse::<u8>() {
            Ok(p) if p <= max => p,
            _ => return refuse(key, format!("{s:?}: prefix length must be 0 to {max}")),
        },
    };
    Ok(AllowEntry { addr, prefix })
}

fn parse_addr(key: &str, s: &str) -> Result<SocketAddr, Refusal> {
    s.parse().map_err(|_| {
        (
            key.to_string(),
            format!("{s:?} is not an address:port such as 127.0.0.1:5502"),
        )
    })
}

impl Settings {
    /// Validates a file configuration.
    pub fn try_from_file(f: FileConfig) -> Result<Self, Refusal> {
        let status_interval = match f.gateway.status_interval_s {
            0.0 => None,
            s if s.is_finite() && (STATUS_INTERVAL_S.0..=STATUS_INTERVAL_S.1).contains(&s) => {
                Some(Duration::from_secs_f64(s))
            }
            s => {
                return refuse(
                    "gateway.status_interval_s",
                    format!(
                        "is {s}, must be 0 (off) or {} to {} s",
                        STATUS_INTERVAL_S.0, STATUS_INTERVAL_S.1
                    ),
                )
            }
        };
        let modbus = validate_modbus(&f.modbus)?;
        let metrics_listen = validate_metrics(&f.metrics, modbus.as_ref())?;
        let sparkplug = validate_sparkplug(&f.sparkplug, &f.gateway.name)?;
        if f.bus.is_empty() {
            return refuse("bus", "no bus configured: add at least one [[bus]] table");
        }
        let cams = validate_cams(&f.cam)?;
        let mut buses = Vec::new();
        let mut bus_names = HashSet::new();
        let mut axis_names = HashSet::new();
        for (i, b) in f.bus.iter().enumerate() {
            let bus = validate_bus(&format!("bus[{i}]"), b, &mut axis_names, &cams)?;
            if !bus_names.insert(bus.name.clone()) {
                return refuse(
                    format!("bus[{i}].name"),
                    format!("{:?} is used by another bus", bus.name),
                );
            }
            buses.push(bus);
        }
        // The register map has room for this many of each (see `modbus::map`).
        let count = |f: fn(&BusSettings) -> usize| buses.iter().map(f).sum::<usize>();
        for (what, n, max) in [
            ("axis", count(|b| b.axes.len()), MAX_AXES),
            ("group", count(|b| b.groups.len()), MAX_GROUPS),
            ("heater", count(|b| b.heaters.len()), MAX_HEATERS),
            (
                "virtual_master",
                count(|b| b.masters.len()),
                MAX_VIRTUAL_MASTERS,
            ),
        ] {
            if n > max {
                return refuse(
                    format!("bus.{what}"),
                    format!("{n} configured, the register map has room for {max}"),
                );
            }
        }
        if sparkplug.is_some() {
            check_sparkplug_devices(&buses)?;
        }
        let realtime = match f.gateway.realtime_priority {
            None => Realtime::Auto(i32::from(super::file::AUTO_REALTIME_PRIORITY)),
            Some(0) => Realtime::Off,
            Some(p @ 1..=99) => Realtime::Fixed(i32::from(p)),
            Some(p) => {
                return refuse(
                    "gateway.realtime_priority",
                    format!(
                        "is {p}, must be 0 (off) or 1 to 99 (left out: {} where allowed)",
                        super::file::AUTO_REALTIME_PRIORITY
                    ),
                )
            }
        };
        let friction_baseline_file = match f.gateway.friction_baseline.as_deref() {
            Some(p) if p.trim().is_empty() => {
                return refuse(
                    "gateway.friction_baseline",
                    "is empty, must be the path of the baseline file (left out: <config>.baseline.toml)",
                )
            }
            p => p.map(std::path::PathBuf::from),
        };
        let command_socket = match f.gateway.command_socket.as_deref() {
            Some(p) if p.trim().is_empty() => {
                return refuse(
                    "gateway.command_socket",
                    "is empty, must be the path of a Unix socket (left out: no command socket)",
                )
            }
            // sun_path holds 108 bytes with its NUL.
            Some(p) if p.len() > 100 => {
                return refuse(
                    "gateway.command_socket",
                    format!(
                        "is {} bytes long, a Unix socket's path must be at most 100",
                        p.len()
                    ),
                )
            }
            p => p.map(std::path::PathBuf::from),
        };
        let command_tcp = match f.gateway.command_tcp.as_deref() {
            None => None,
            Some(a) => match a.parse::<std::net::SocketAddr>() {
                Ok(addr) if addr.ip().is_loopback() => Some(addr),
                Ok(_) => {
                    return refuse(
                        "gateway.command_tcp",
                        format!("is {a:?}, must be a loopback address (127.0.0.1:PORT or [::1]:PORT): the command lines have no authentication, so they stay on this machine"),
                    )
                }
                Err(_) => {
                    return refuse(
                        "gateway.command_tcp",
                        format!("is {a:?}, must be an address and port such as \"127.0.0.1:5050\""),
                    )
                }
            },
        };
        Ok(Settings {
            gateway_name: f.gateway.name,
            status_interval,
            realtime,
            modbus,
            metrics_listen,
            sparkplug,
            friction_baseline_file,
            command_socket,
            command_tcp,
            buses,
        })
    }
}

/// Whether two listen addresses could not both be bound: the same port on the same address, or
/// on the wildcard address (port 0 is an ephemeral port of each).
fn clashes(a: &SocketAddr, b: &SocketAddr) -> bool {
    a.port() == b.port()
        && a.port() != 0
        && (a.ip() == b.ip() || a.ip().is_unspecified() || b.ip().is_unspecified())
}

fn validate_metrics(
    m: &MetricsFile,
    modbus: Option<&ModbusSettings>,
) -> Result<Option<SocketAddr>, Refusal> {
    let Some(text) = &m.listen else {
        return Ok(None);
    };
    let listen = parse_addr("metrics.listen", text)?;
    let others = modbus.map_or(Vec::new(), |m| {
        [
            Some(m.listen),
            m.read_only_listen,
            m.tls.as_ref().map(|t| t.listen),
        ]
        .into_iter()
        .flatten()
        .collect()
    });
    if others.iter().any(|o| clashes(o, &listen)) {
        return refuse(
            "metrics.listen",
            "must differ from the Modbus listeners (the same port on the same or the wildcard address)",
        );
    }
    Ok(Some(listen))
}

/// `[sparkplug]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct SparkplugSettings {
    pub host: String,
    pub port: u16,
    pub group_id: String,
    pub edge_node_id: String,
    pub client_id: String,
    pub data_interval: Duration,
    pub keep_alive: Duration,
    pub reconnect_min: Duration,
    pub reconnect_max: Duration,
    /// User name and password.
    pub credentials: Option<(String, String)>,
    /// With `mqtts://`.
    pub tls: Option<SparkplugTls>,
    pub deadbands: crate::sparkplug::Deadbands,
    /// `sparkplug.commands`: what a host may ask besides a rebirth.
    pub commands: crate::sparkplug::Commands,
}

/// `[sparkplug.tls]`, read.
#[derive(Debug, Clone, PartialEq)]
pub struct SparkplugTls {
    /// Trust anchors for the broker's certificate.
    pub ca: Vec<rustls_pki_types::CertificateDer<'static>>,
    /// The gateway's client certificate chain and key, if the broker asks for one.
    pub client: Option<(Vec<rustls_pki_types::CertificateDer<'static>>, TlsKey)>,
}

/// `sparkplug.data_interval_ms`: this range [ms].
pub const SPARKPLUG_DATA_INTERVAL_MS: (u64, u64) = (10, 60_000);
/// `sparkplug.keep_alive_s`: this range [s] (MQTT's keep alive is 16 bits of seconds).
pub const SPARKPLUG_KEEP_ALIVE_S: (u64, u64) = (1, 65_535);

/// A Sparkplug id (group, edge node, device): not empty, none of MQTT's `/ + #`.
pub fn sparkplug_id_problem(id: &str) -> Option<&'static str> {
    if id.is_empty() {
        Some("is empty")
    } else if id.contains(['/', '+', '#']) {
        Some("contains '/', '+' or '#', which a Sparkplug id cannot")
    } else {
        None
    }
}

/// Every bus, axis, arm group and heater is a Sparkplug device: its id must be one, and
/// unique in the edge node.
fn check_sparkplug_devices(buses: &[BusSettings]) -> Result<(), Refusal> {
    let mut seen = HashSet::new();
    for (i, b) in buses.iter().enumerate() {
        let mut ids = vec![(
            format!("bus[{i}].name"),
            crate::sparkplug::bus_device(&b.name),
        )];
        ids.extend(
            b.axes
                .iter()
                .enumerate()
                .map(|(k, a)| (format!("bus[{i}].axis[{k}].name"), a.name.clone())),
        );
        ids.extend(
            b.groups
                .iter()
                .enumerate()
                .map(|(k, g)| (format!("bus[{i}].group[{k}].name"), g.name.clone())),
        );
        ids.extend(
            b.heaters
                .iter()
                .enumerate()
                .map(|(k, h)| (format!("bus[{i}].heater[{k}].name"), h.name.clone())),
        );
        for (key, id) in ids {
            if let Some(p) = sparkplug_id_problem(&id) {
                return refuse(key, format!("{id:?} {p} (it is a Sparkplug device id)"));
            }
            if !seen.insert(id.clone()) {
                return refuse(
                    key,
                    format!("{id:?} is the Sparkplug device id of another bus, axis, group or heater: each needs its own (the buses' are bus_<name>)"),
                );
            }
        }
    }
    Ok(())
}

fn validate_sparkplug(
    f: &SparkplugFile,
    gateway_name: &str,
) -> Result<Option<SparkplugSettings>, Refusal> {
    let Some(url) = &f.broker else {
        return Ok(None);
    };
    let key = "sparkplug.broker";
    let (tls, rest) = if let Some(r) = url.strip_prefix("mqtt://") {
        (false, r)
    } else if let Some(r) = url.strip_prefix("mqtts://") {
        (true, r)
    } else {
        return refuse(
            key,
            format!("is {url:?}, must be mqtt://HOST[:PORT] or mqtts://HOST[:PORT] (TLS)"),
        );
    };
    let rest = rest.strip_suffix('/').unwrap_or(rest);
    let (host, port) = match rest.rsplit_once(':') {
        // An IPv6 literal is bracketed: [::1]:1883.
        Some((h, p)) if !h.ends_with(':') && (!h.contains(':') || h.starts_with('[')) => {
            let port = p.parse::<u16>().ok().filter(|p| *p != 0).ok_or_else(|| {
                (
                    key.to_string(),
                    format!("is {url:?}: the port {p:?} is not 1 to 65535"),
                )
            })?;
            (h, port)
        }
        _ => (rest, if tls { 8883 } else { 1883 }),
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() || host.contains(['/', '@', '?', ' ']) {
        return refuse(key, format!("is {url:?}: no host name or address in it"));
    }
    let group_id = f.group_id.clone();
    if let Some(p) = sparkplug_id_problem(&group_id) {
        return refuse("sparkplug.group_id", format!("{group_id:?} {p}"));
    }
    let edge_node_id = f
        .edge_node_id
        .clone()
        .unwrap_or_else(|| gateway_name.to_string());
    if let Some(p) = sparkplug_id_problem(&edge_node_id) {
        let key = if f.edge_node_id.is_some() {
            "sparkplug.edge_node_id"
        } else {
            "gateway.name"
        };
        return refuse(
            key,
            format!("{edge_node_id:?} {p} (it is the Sparkplug edge node id)"),
        );
    }
    let client_id = f
        .client_id
        .clone()
        .unwrap_or_else(|| format!("linegate-{group_id}-{edge_node_id}"));
    if client_id.is_empty() || client_id.len() > 65_535 {
        return refuse("sparkplug.client_id", "must be 1 to 65535 bytes");
    }
    let ms = |key: &str, v: u64, (lo, hi): (u64, u64)| -> Result<Duration, Refusal> {
        if (lo..=hi).contains(&v) {
            Ok(Duration::from_millis(v))
        } else {
            refuse(key, format!("is {v}, must be {lo} to {hi}"))
        }
    };
    let data_interval = ms(
        "sparkplug.data_interval_ms",
        f.data_interval_ms,
        SPARKPLUG_DATA_INTERVAL_MS,
    )?;
    let keep_alive = ms(
        "sparkplug.keep_alive_s",
        f.keep_alive_s,
        SPARKPLUG_KEEP_ALIVE_S,
    )? * 1000;
    let reconnect_min = ms(
        "sparkplug.reconnect_min_ms",
        f.reconnect_min_ms,
        (10, 600_000),
    )?;
    let reconnect_max = ms(
        "sparkplug.reconnect_max_ms",
        f.reconnect_max_ms,
        (f.reconnect_min_ms.max(10), 600_000),
    )?;
    let credentials = match (&f.username, &f.password_file) {
        (None, None) => None,
        (None, Some(_)) => return refuse("sparkplug.password_file", "needs sparkplug.username"),
        (Some(u), p) => {
            let password = match p {
                None => String::new(),
                Some(path) => {
                    let raw =
                        super::read_bounded(std::path::Path::new(path), 4096).map_err(|e| {
                            (
                                "sparkplug.password_file".to_string(),
                                format!("{path:?}: {e}"),
                            )
                        })?;
                    let text = String::from_utf8(raw).map_err(|_| {
                        (
                            "sparkplug.password_file".to_string(),
                            format!("{path:?}: not UTF-8 text"),
                        )
                    })?;
                    text.lines().next().unwrap_or("").to_string()
                }
            };
            Some((u.clone(), password))
        }
    };
    let t = &f.tls;
    let tls = if tls {
        let Some(ca) = &t.ca else {
            return refuse(
                "sparkplug.tls.ca",
                "must name the PEM file of the CA the broker's certificate chains to (mqtts://)",
            );
        };
        let ca = read_certs("sparkplug.tls.ca", ca)?;
        let client = match (&t.cert, &t.key) {
            (None, None) => None,
            (Some(cert), Some(key)) => {
                use rustls_pki_types::pem::PemObject as _;
                let chain = read_certs("sparkplug.tls.cert", cert)?;
                let pem = read_pem("sparkplug.tls.key", key)?;
                let k = rustls_pki_types::PrivateKeyDer::from_pem_slice(&pem).map_err(|e| {
                    (
                        "sparkplug.tls.key".to_string(),
                        format!("{key:?}: no private key (PKCS#8, PKCS#1 or SEC1 PEM) in it: {e}"),
                    )
                })?;
                Some((chain, TlsKey(k)))
            }
            (Some(_), None) => {
                return refuse("sparkplug.tls.key", "is needed with sparkplug.tls.cert")
            }
            (None, Some(_)) => {
                return refuse("sparkplug.tls.cert", "is needed with sparkplug.tls.key")
            }
        };
        Some(SparkplugTls { ca, client })
    } else {
        if t.ca.is_some() || t.cert.is_some() || t.key.is_some() {
            return refuse(
                "sparkplug.tls",
                format!("is set but the broker {url:?} is mqtt://: use mqtts:// for TLS"),
            );
        }
        None
    };
    let d = &f.deadband;
    let mut deadbands = crate::sparkplug::Deadbands::default();
    for (name, v, slot) in [
        ("position", d.position, &mut deadbands.position),
        ("velocity", d.velocity, &mut deadbands.velocity),
        ("torque", d.torque, &mut deadbands.torque),
        ("temperature", d.temperature, &mut deadbands.temperature),
        ("percent", d.percent, &mut deadbands.percent),
        ("estimate", d.estimate, &mut deadbands.estimate),
        ("load", d.load, &mut deadbands.load),
        ("timing_us", d.timing_us, &mut deadbands.timing_us),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return refuse(
                format!("sparkplug.deadband.{name}"),
                format!("is {v}, must be 0 (any change) or more"),
            );
        }
        *slot = v;
    }
    let mut commands = crate::sparkplug::Commands::default();
    for (i, c) in f.commands.iter().enumerate() {
        match c.as_str() {
            crate::sparkplug::RELEARN => commands.relearn = true,
            other => {
                return refuse(
                    format!("sparkplug.commands[{i}]"),
                    format!(
                        "{other:?} is not a command linegate takes from a host; the one there is: {:?} (a rebirth is always obeyed)",
                        crate::sparkplug::RELEARN
                    ),
                )
            }
        }
    }
    Ok(Some(SparkplugSettings {
        commands,
        host: host.to_string(),
        port,
        group_id,
        edge_node_id,
        client_id,
        data_interval,
        keep_alive,
        reconnect_min,
        reconnect_max,
        credentials,
        tls,
        deadbands,
    }))
}

fn validate_modbus(m: &ModbusFile) -> Result<Option<ModbusSettings>, Refusal> {
    if !m.enabled {
        return Ok(None);
    }
    let listen = parse_addr("modbus.listen", &m.listen)?;
    let read_only_listen = match &m.read_only_listen {
        Some(s) => Some(parse_addr("modbus.read_only_listen", s)?),
        None => None,
    };
    if read_only_listen == Some(listen) {
        return refuse("modbus.read_only_listen", "must differ from modbus.listen");
    }
    if m.max_connections == 0 || m.max_connections > 256 {
        return refuse(
            "modbus.max_connections",
            format!("is {}, must be 1 to 256", m.max_connections),
        );
    }
    let allow = m
        .allow
        .iter()
        .enumerate()
        .map(|(i, s)| parse_allow(&format!("modbus.allow[{i}]"), s))
        .collect::<Result<Vec<_>, _>>()?;
    let word_order = match m.word_order.as_str() {
        "high_first" => WordOrder::HighFirst,
        "low_first" => WordOrder::LowFirst,
        other => {
            return refuse(
                "modbus.word_order",
                format!("is {other:?}, must be \"high_first\" or \"low_first\""),
            )
        }
    };
    let watchdog_timeout = match m.watchdog_timeout_ms {
        0 => None,
        ms if !(WATCHDOG_TIMEOUT_MS.0..=WATCHDOG_TIMEOUT_MS.1).contains(&ms) => {
            return refuse(
                "modbus.watchdog_timeout_ms",
                format!(
                    "is {ms}, must be 0 (off) or {} to {} ms",
                    WATCHDOG_TIMEOUT_MS.0, WATCHDOG_TIMEOUT_MS.1
                ),
            )
        }
        ms => Some(Duration::from_millis(ms)),
    };
    // Availability (issue 16).
    let idle_timeout = match m.idle_timeout_s {
        0 => None,
        s if s > 86_400 => {
            return refuse(
                "modbus.idle_timeout_s",
                format!("is {s}, must be 0 (never) or 1 to 86400 s"),
            )
        }
        s => Some(Duration::from_secs(s)),
    };
    if !(100..=60_000).contains(&m.frame_timeout_ms) {
        return refuse(
            "modbus.frame_timeout_ms",
            format!("is {}, must be 100 to 60000 ms", m.frame_timeout_ms),
        );
    }
    let keepalive = match m.keepalive_idle_s {
        0 => None,
        idle => {
            for (key, v, max) in [
                ("modbus.keepalive_idle_s", idle, 7200),
                ("modbus.keepalive_interval_s", m.keepalive_interval_s, 600),
                ("modbus.keepalive_count", u64::from(m.keepalive_count), 100),
            ] {
                if v == 0 || v > max {
                    return refuse(key, format!("is {v}, must be 1 to {max}"));
                }
            }
            Some(TcpKeepalive {
                idle: Duration::from_secs(idle),
                interval: Duration::from_secs(m.keepalive_interval_s),
                count: m.keepalive_count,
            })
        }
    };
    let mut reserved_for = Vec::new();
    for (i, s) in m.reserved_for.iter().enumerate() {
        let key = format!("modbus.reserved_for[{i}]");
        let e = parse_allow(&key, s)?;
        let allowed = allow.is_empty()
            || allow
                .iter()
                .any(|a| a.prefix <= e.prefix && a.contains(e.addr));
        if !allowed {
            return refuse(key, format!("{s:?} is not inside modbus.allow"));
        }
        reserved_for.push(e);
    }
    let reserved_connections = if reserved_for.is_empty() {
        0
    } else if (1..=m.max_connections).contains(&m.reserved_connections) {
        m.reserved_connections
    } else {
        return refuse(
            "modbus.reserved_connections",
            format!(
                "is {}, must be 1 to modbus.max_connections ({})",
                m.reserved_connections, m.max_connections
            ),
        );
    };
    let tls = match &m.tls {
        None => None,
        Some(t) => Some(validate_tls(t, &[Some(listen), read_only_listen])?),
    };
    Ok(Some(ModbusSettings {
        listen,
        read_only_listen,
        max_connections: m.max_connections,
        allow,
        word_order,
        watchdog_timeout,
        idle_timeout,
        frame_timeout: Duration::from_millis(m.frame_timeout_ms),
        keepalive,
        reserved_for,
        reserved_connections,
        tls,
        sdo: validate_plc_sdo(&m.sdo)?,
    }))
}

/// `modbus.tls.handshake_timeout_ms`: this range [ms].
pub const TLS_HANDSHAKE_TIMEOUT_MS: (u64, u64) = (100, 60_000);
/// Largest PEM file [bytes] (a chain or a CA bundle is a few kilobytes).
pub const MAX_PEM_BYTES: u64 = 1 << 20;

/// The text of a PEM file named by `key`.
fn read_pem(key: &str, path: &str) -> Result<Vec<u8>, Refusal> {
    if path.trim().is_empty() {
        return refuse(key, "must name a PEM file");
    }
    super::read_bounded(std::path::Path::new(path), MAX_PEM_BYTES)
        .map_err(|e| (key.to_string(), format!("{path:?}: {e}")))
}

/// The certificates of a PEM file; at least one.
fn read_certs(
    key: &str,
    path: &str,
) -> Result<Vec<rustls_pki_types::CertificateDer<'static>>, Refusal> {
    use rustls_pki_types::pem::PemObject as _;
    let pem = read_pem(key, path)?;
    let certs = rustls_pki_types::CertificateDer::pem_slice_iter(&pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| {
            (
                key.to_string(),
                format!("{path:?}: not PEM certificates: {e}"),
            )
        })?;
    if certs.is_empty() {
        return refuse(
            key,
            format!("{path:?}: no certificate (BEGIN CERTIFICATE) in it"),
        );
    }
    for (i, c) in certs.iter().enumerate() {
        if let Err(e) = x509_parser::parse_x509_certificate(c) {
            return refuse(
                key,
                format!("{path:?}: certificate {i} does not parse: {e}"),
            );
        }
    }
    Ok(certs)
}

fn validate_tls(t: &TlsFile, others: &[Option<SocketAddr>]) -> Result<TlsSettings, Refusal> {
    use rustls_pki_types::pem::PemObject as _;
    let listen = parse_addr("modbus.tls.listen", &t.listen)?;
    // The same port on the same address, or on the wildcard address, could not be bound
    // twice (port 0 is an ephemeral port of each).
    let clash = |o: &SocketAddr| {
        o.port() == listen.port()
            && listen.port() != 0
            && (o.ip() == listen.ip() || o.ip().is_unspecified() || listen.ip().is_unspecified())
    };
    if others.iter().flatten().any(clash) {
        return refuse(
            "modbus.tls.listen",
            "must differ from modbus.listen and modbus.read_only_listen (the same port on the same or the wildcard address)",
        );
    }
    let cert_chain = read_certs("modbus.tls.cert", &t.cert)?;
    let pem = read_pem("modbus.tls.key", &t.key)?;
    let key = rustls_pki_types::PrivateKeyDer::from_pem_slice(&pem).map_err(|e| {
        (
            "modbus.tls.key".to_string(),
            format!(
                "{:?}: no private key (PKCS#8, PKCS#1 or SEC1 PEM) in it: {e}",
                t.key
            ),
        )
    })?;
    let client_ca = read_certs("modbus.tls.client_ca", &t.client_ca)?;
    if t.roles.is_empty() {
        return refuse(
            "modbus.tls.roles",
            "is empty: name at least one role, for example operator = \"read_write\"",
        );
    }
    let mut roles = std::collections::BTreeMap::new();
    for (name, rights) in &t.roles {
        let key = format!("modbus.tls.roles.{name}");
        if name.trim().is_empty() || name.trim() != name {
            return refuse(
                key,
                "a role name must not be empty nor begin or end with a space",
            );
        }
        let rights = match rights.as_str() {
            "read" => Rights::Read,
            "read_write" => Rights::ReadWrite,
            other => {
                return refuse(
                    key,
                    format!("is {other:?}, must be \"read\" or \"read_write\""),
                )
            }
        };
        roles.insert(name.clone(), rights);
    }
    let ms = t.handshake_timeout_ms;
    if !(TLS_HANDSHAKE_TIMEOUT_MS.0..=TLS_HANDSHAKE_TIMEOUT_MS.1).contains(&ms) {
        return refuse(
            "modbus.tls.handshake_timeout_ms",
            format!(
                "is {ms}, must be {} to {} ms",
                TLS_HANDSHAKE_TIMEOUT_MS.0, TLS_HANDSHAKE_TIMEOUT_MS.1
            ),
        );
    }
    let tls = TlsSettings {
        listen,
        cert_chain,
        key: TlsKey(key),
        key_path: std::path::PathBuf::from(&t.key),
        client_ca,
        roles,
        handshake_timeout: Duration::from_millis(ms),
    };
    // The key must match the certificate, and the CAs must be usable as trust anchors: the
    // configuration `run` will build, built once here so `check` refuses what `run` would.
    crate::modbus::tls::server_config(&tls)?;
    Ok(tls)
}

/// `[[cam]]`: each table validated (a refusal names the table and what is wrong, in the
/// words of `control::motion::cam::CamError`), the names unique.
fn validate_cams(cams: &[super::file::CamFile]) -> Result<Vec<AxisCam>, Refusal> {
    let mut out: Vec<AxisCam> = Vec::new();
    for (i, c) in cams.iter().enumerate() {
        let key = format!("cam[{i}]");
        if c.name.trim().is_empty() {
            return refuse(format!("{key}.name"), "must not be empty");
        }
        if out.iter().any(|o| o.name == c.name) {
            return refuse(
                format!("{key}.name"),
                format!("{:?} is used by another cam", c.name),
            );
        }
        let file = control::motion::cam::CamTableFile {
            master_period: c.master_period,
            periodic: c.periodic,
            segments: c.segments.clone(),
        };
        let table = control::motion::cam::CamTable::new(&file)
            .or_else(|e| refuse(key.clone(), format!("{:?}: {e}", c.name)))?;
        out.push(AxisCam {
            name: c.name.clone(),
            table: std::sync::Arc::new(table),
        });
    }
    Ok(out)
}

fn validate_bus(
    key: &str,
    b: &BusFile,
    axis_names: &mut HashSet<String>,
    cams: &[AxisCam],
) -> Result<BusSettings, Refusal> {
    if b.name.trim().is_empty() {
        return refuse(format!("{key}.name"), "must not be empty");
    }
    let kind =
        match (b.kind.as_str(), &b.interface) {
            ("socketcan", Some(iface)) if !iface.trim().is_empty() && iface.len() < 16 => {
                BusKind::SocketCan {
                    interface: iface.clone(),
                }
            }
            ("socketcan", Some(iface)) => {
                return refuse(
                    format!("{key}.interface"),
                    format!("{iface:?} is not a network interface name (1 to 15 characters)"),
                )
            }
            ("socketcan", None) => return refuse(
                format!("{key}.interface"),
                "is required for a bus of kind \"socketcan\" (for example \"can0\" or \"vcan0\")",
            ),
            ("sim", _) => BusKind::Sim,
            (other, _) => {
                return refuse(
                    format!("{key}.kind"),
                    format!("is {other:?}, must be \"socketcan\" or \"sim\""),
                )
            }
        };
    if !STANDARD_BITRATES.contains(&b.bitrate) {
        return refuse(
            format!("{key}.bitrate"),
            format!(
                "is {}, must be a CiA 301 bit rate: {STANDARD_BITRATES:?}",
                b.bitrate
            ),
        );
    }
    if !(250..=100_000).contains(&b.cycle_us) {
        return refuse(
            format!("{key}.cycle_us"),
            format!("is {}, must be 250 to 100000 us", b.cycle_us),
        );
    }
    let sync_counter = match b.sync_counter {
        0 => None,
        1 | 241..=255 => {
            return refuse(
                format!("{key}.sync_counter"),
                format!(
                    "is {}, must be 0 (no counter) or 2 to 240 (CiA 301 object 0x1019)",
                    b.sync_counter
                ),
            )
        }
        n => Some(n),
    };
    let sync_by_kernel = match (b.sync_producer.as_str(), &kind) {
        ("auto", BusKind::SocketCan { .. }) | ("kernel", BusKind::SocketCan { .. }) => true,
        ("auto", BusKind::Sim) | ("gateway", _) => false,
        ("kernel", BusKind::Sim) => {
            return refuse(
                format!("{key}.sync_producer"),
                "is \"kernel\", but a sim bus has no kernel timer: use \"gateway\" or \"auto\"",
            )
        }
        (other, _) => {
            return refuse(
                format!("{key}.sync_producer"),
                format!("is {other:?}, must be \"auto\", \"kernel\" or \"gateway\""),
            )
        }
    };
    let auto_layout = match b.pdo_layout.as_str() {
        "per_axis" => Some(PdoLayout::PerAxis),
        "shared" => Some(PdoLayout::Shared),
        "auto" => None,
        other => {
            return refuse(
                format!("{key}.pdo_layout"),
                format!("is {other:?}, must be \"auto\", \"per_axis\" or \"shared\""),
            )
        }
    };
    if b.sdo_timeout_ms == 0 || b.sdo_timeout_ms > 10_000 {
        return refuse(
            format!("{key}.sdo_timeout_ms"),
            format!("is {}, must be 1 to 10000 ms", b.sdo_timeout_ms),
        );
    }
    if b.boot_timeout_ms == 0 || b.boot_timeout_ms > 60_000 {
        return refuse(
            format!("{key}.boot_timeout_ms"),
            format!("is {}, must be 1 to 60000 ms", b.boot_timeout_ms),
        );
    }
    if b.retries > 10 {
        return refuse(
            format!("{key}.retries"),
            format!("is {}, must be 0 to 10", b.retries),
        );
    }
    if b.heartbeat_ms == 0 {
        return refuse(
            format!("{key}.heartbeat_ms"),
            "must be at least 1 ms: linegate watches every drive's heartbeat",
        );
    }
    if b.heartbeat_timeout_ms <= b.heartbeat_ms {
        return refuse(
            format!("{key}.heartbeat_timeout_ms"),
            format!(
                "is {}, must be longer than heartbeat_ms ({}); 2 to 3 times it is usual",
                b.heartbeat_timeout_ms, b.heartbeat_ms
            ),
        );
    }
    if !(1..=100).contains(&b.max_missing_tpdos) {
        return refuse(
            format!("{key}.max_missing_tpdos"),
            format!("is {}, must be 1 to 100", b.max_missing_tpdos),
        );
    }
    let cycle = Duration::from_micros(u64::from(b.cycle_us));
    let mut axes = Vec::new();
    let mut node_ids = HashSet::new();
    for (i, a) in b.axis.iter().enumerate() {
        let akey = format!("{key}.axis[{i}]");
        let axis = validate_axis(&akey, a, cycle, &kind)?;
        if !node_ids.insert(axis.node_id) {
            return refuse(
                format!("{akey}.node_id"),
                format!(
                    "{} is used by another axis on bus {:?}",
                    axis.node_id, b.name
                ),
            );
        }
        if !axis_names.insert(axis.name.clone()) {
            return refuse(
                format!("{akey}.name"),
                format!("{:?} is used by another axis", axis.name),
            );
        }
        axes.push(axis);
    }
    let mut joint_of = HashSet::new();
    let mut groups = Vec::new();
    for (i, g) in b.group.iter().enumerate() {
        let gkey = format!("{key}.group[{i}]");
        let group = validate_group(&gkey, g, &axes, &mut joint_of)?;
        if !axis_names.insert(group.name.clone()) {
            return refuse(
                format!("{gkey}.name"),
                format!("{:?} is used by another axis, group or heater", group.name),
            );
        }
        groups.push(group);
    }
    // A joint's torque is its group's computed torque (inertia, gravity, the coupling of the
    // other joint): not the torque to slide, so its friction is not monitored.
    for &j in &joint_of {
        axes[j].condition = None;
        if axes[j].homing.is_some() {
            return refuse(
                format!("{key}.axis[{j}].homing"),
                format!(
                    "is set, but axis {:?} is a joint of an arm group: one joint homing on its own would leave its group's computed torque wrong",
                    axes[j].name
                ),
            );
        }
        if axes[j].mode != DriveMode::Cst {
            return refuse(
                format!("{key}.axis[{j}].mode"),
                format!(
                    "is {:?}, but axis {:?} is a joint of an arm group, whose computed torque needs \"cst\"",
                    axes[j].mode.name(),
                    axes[j].name
                ),
            );
        }
    }
    let mut heaters = Vec::new();
    for (i, h) in b.heater.iter().enumerate() {
        let hkey = format!("{key}.heater[{i}]");
        let heater = validate_heater(&hkey, h, cycle)?;
        if !node_ids.insert(heater.node_id) {
            return refuse(
                format!("{hkey}.node_id"),
                format!(
                    "{} is used by another node on bus {:?}",
                    heater.node_id, b.name
                ),
            );
        }
        if !axis_names.insert(heater.name.clone()) {
            return refuse(
                format!("{hkey}.name"),
                format!("{:?} is used by another axis, group or heater", heater.name),
            );
        }
        heaters.push(heater);
    }
    let mut masters = Vec::new();
    for (i, m) in b.virtual_master.iter().enumerate() {
        let mkey = format!("{key}.virtual_master[{i}]");
        let vm = validate_virtual_master(&mkey, m)?;
        if !axis_names.insert(vm.name.clone()) {
            return refuse(
                format!("{mkey}.name"),
                format!(
                    "{:?} is used by another axis, group, heater or master",
                    vm.name
                ),
            );
        }
        masters.push(vm);
    }
    // A master and its slaves are on one bus thread (no cross-thread coupling: see the
    // line_master module); a geared axis turns for hours, so it has no software limits.
    for (i, a) in b.axis.iter().enumerate() {
        for (c, name) in a.cams.iter().enumerate() {
            let ckey = format!("{key}.axis[{i}].cams[{c}]");
            let Some(cam) = cams.iter().find(|k| &k.name == name) else {
                let known: Vec<&str> = cams.iter().map(|k| k.name.as_str()).collect();
                return refuse(
                    ckey,
                    format!("{name:?} is not a [[cam]] table (known: {known:?})"),
                );
            };
            if a.master.is_none() {
                return refuse(
                    ckey,
                    "a cam runs against the axis' master: set master (a [[bus.virtual_master]] of this bus)",
                );
            }
            if a.cams[..c].contains(name) {
                return refuse(ckey, format!("{name:?} is listed twice"));
            }
            axes[i].cams.push(cam.clone());
        }
        let skey = format!("{key}.axis[{i}].master_source");
        let rkey = format!("{key}.axis[{i}].registration");
        let Some(name) = &a.master else {
            if a.master_source.is_some() {
                return refuse(skey, "applies to an axis as master: set master");
            }
            if a.registration.is_some() {
                return refuse(
                    rkey,
                    "corrects the axis' phase against its master: set master (a [[bus.virtual_master]] of this bus, whose pitch is the product)",
                );
            }
            continue;
        };
        let mkey = format!("{key}.axis[{i}].master");
        let master = if let Some(m) = masters.iter().position(|m| &m.name == name) {
            if a.master_source.is_some() {
                return refuse(
                    skey,
                    format!("applies to an axis as master; {name:?} is a virtual master"),
                );
            }
            MasterRef::Virtual(m)
        } else if let Some(j) = b.axis.iter().position(|x| &x.name == name) {
            if j == i {
                return refuse(mkey, "an axis cannot be its own master");
            }
            if groups.iter().any(|g| g.joints.contains(&j)) {
                return refuse(mkey, format!("{name:?} is a joint of a group: its motion is the group's, so it cannot be a master"));
            }
            let source = match a.master_source.as_deref() {
                None | Some("setpoint") => MasterSource::Setpoint,
                Some("actual") => MasterSource::Actual,
                Some(other) => {
                    return refuse(
                        skey,
                        format!("is {other:?}, must be \"setpoint\" or \"actual\""),
                    )
                }
            };
            MasterRef::Axis { axis: j, source }
        } else {
            return refuse(mkey, format!("{name:?} is neither a virtual master nor an axis of bus {:?}: a master and the axes geared to it run on one bus (one bus thread)", b.name));
        };
        if axes[i].soft_max_rad.is_finite() || axes[i].soft_min_rad.is_finite() {
            return refuse(mkey, "a geared axis follows its master for hours: it must be endless (limits.endless = true) or modulo (limits.modulo)");
        }
        axes[i].master = Some(master);
        if let Some(r) = &a.registration {
            let MasterRef::Virtual(m) = master else {
                return refuse(
                    rkey,
                    format!("needs a [[bus.virtual_master]] as master (its pitch is the product); {name:?} is an axis"),
                );
            };
            axes[i].registration =
                Some(validate_registration(&rkey, r, masters[m].config.pitch_mu)?);
        }
    }
    // An axis master is stepped before its slaves, so a chain of them must end: no cycle.
    for start in 0..axes.len() {
        let mut at = start;
        for _ in 0..=axes.len() {
            match axes[at].master {
                Some(MasterRef::Axis { axis, .. }) if axis == start => {
                    return refuse(
                        format!("{key}.axis[{start}].master"),
                        "its masters lead back to it: a chain of axis masters must end at an axis or a virtual master that follows none",
                    );
                }
                Some(MasterRef::Axis { axis, .. }) => at = axis,
                _ => break,
            }
        }
    }
    let master = validate_master(key, &b.master, &kind, cycle)?;
    if node_ids.contains(&master.node_id) {
        return refuse(
            format!("{key}.master.node_id"),
            format!(
                "{} is the node id of a drive or heater on bus {:?}; the gateway needs its own",
                master.node_id, b.name
            ),
        );
    }
    if !master.detects_a_stop() {
        let unsupervised = axes
            .iter()
            .map(|a| (&a.name, a.allow_unsupervised))
            .chain(heaters.iter().map(|h| (&h.name, h.allow_unsupervised)))
            .find(|(_, allowed)| !allowed);
        if let Some((name, _)) = unsupervised {
            return refuse(
                format!("{key}.master"),
                format!(
                    "with neither a heartbeat nor an RPDO deadline no node can notice that the gateway stopped: {name:?} would keep its last torque or power; set allow_unsupervised = true on every node of the bus to accept that"
                ),
            );
        }
    }
    let (pdo_layout, layout_choice) = match auto_layout {
        Some(l) => (l, LayoutChoice::Configured),
        // Settled below, once the bus' plan can be costed.
        None => (PdoLayout::PerAxis, LayoutChoice::AutoPending),
    };
    let mut bus = BusSettings {
        name: b.name.clone(),
        kind,
        bitrate: b.bitrate,
        cycle,
        sync_counter,
        sync_by_kernel,
        pdo_layout,
        layout_choice,
        boot_timeout: Duration::from_millis(b.boot_timeout_ms),
        sdo_timeout: Duration::from_millis(b.sdo_timeout_ms),
        retries: b.retries,
        heartbeat_period: Duration::from_millis(u64::from(b.heartbeat_ms)),
        heartbeat_timeout: Duration::from_millis(u64::from(b.heartbeat_timeout_ms)),
        max_missing_tpdos: b.max_missing_tpdos,
        master,
        axes,
        groups,
        heaters,
        masters,
    };
    // A csp or csv axis' set-point is 32 bits: it has no slot in a shared torque RPDO.
    let own_loop = bus.axes.iter().position(|a| a.mode != DriveMode::Cst);
    if let Some(j) = own_loop {
        if bus.pdo_layout == PdoLayout::Shared && bus.layout_choice == LayoutChoice::Configured {
            return refuse(
                format!("{key}.axis[{j}].mode"),
                format!(
                    "is {:?}: its 32-bit set-point cannot share the torque RPDO of pdo_layout = \"shared\" (use \"per_axis\", or \"cst\")",
                    bus.axes[j].mode.name()
                ),
            );
        }
    }
    // `auto`: decided here unless it takes the drives' EDS files (every axis names one and
    // per_axis would pass the warning); `Settings::load` reads them and decides.
    if bus.layout_choice == LayoutChoice::AutoPending {
        let per_axis = bus.plan().load().load;
        match bus.axes.iter().find(|a| a.eds.is_none()) {
            _ if per_axis <= crate::plan::WARN_LOAD => bus.choose_layout(None),
            _ if own_loop.is_some() => bus.choose_layout(Some(&format!(
                "axis {:?} runs mode {:?}, whose 32-bit set-point cannot share the torque RPDO",
                bus.axes[own_loop.unwrap_or_default()].name,
                bus.axes[own_loop.unwrap_or_default()].mode.name()
            ))),
            Some(a) => bus.choose_layout(Some(&format!(
                "axis {:?} names no eds, and only the drives' EDS files can show that they accept the shared layout's dummy mapping",
                a.name
            ))),
            None => {}
        }
    }
    let pending = bus.layout_choice == LayoutChoice::AutoPending;
    if let Some(reason) = overload(&bus).filter(|_| !pending || shared_load(&bus) > 1.0) {
        return refuse(format!("{key}.axis"), reason);
    }
    if bus.kind == BusKind::Sim {
        // The simulator checks its nodes when the bus starts: refuse here what it would refuse
        // then (the explicit checks above name the key; this is the backstop).
        if let Err(e) = vcan_sim::Simulator::from_config(&crate::sim_bus::sim_config(&bus)) {
            return refuse(
                key.to_string(),
                format!("the simulated bus cannot be built: {e}"),
            );
        }
    }
    Ok(bus)
}

/// `[[bus.virtual_master]]`: a line's virtual master.
fn validate_virtual_master(
    key: &str,
    m: &VirtualMasterFile,
) -> Result<VirtualMasterSettings, Refusal> {
    use control::motion::master::{velocity_from_ppm, MasterConfig, Ramp};
    if m.name.trim().is_empty() {
        return refuse(format!("{key}.name"), "must not be empty");
    }
    let u = &m.unit;
    let (lo, hi) = MASTER_PITCH;
    let pitch = check_positive(
        &format!("{key}.pitch"),
        m.pitch,
        lo,
        hi,
        &format!("{u} per product"),
    )?;
    let (lo, hi) = MASTER_ACCELERATION;
    let accel = check_positive(
        &format!("{key}.acceleration"),
        m.acceleration,
        lo,
        hi,
        &format!("{u}/s^2"),
    )?;
    let quick = match m.quick_stop_deceleration {
        None => accel,
        Some(d) => {
            let k = format!("{key}.quick_stop_deceleration");
            let d = check_positive(&k, d, lo, hi, &format!("{u}/s^2"))?;
            if d < accel {
                return refuse(k, format!("is {d}, must be at least acceleration ({accel} {u}/s^2): a quick stop is not slower than a stop"));
            }
            d
        }
    };
    let jerk = match m.jerk {
        None => None,
        Some(j) => {
            let (lo, hi) = MASTER_JERK;
            Some(check_positive(
                &format!("{key}.jerk"),
                j,
                lo,
                hi,
                &format!("{u}/s^3"),
            )?)
        }
    };
    let (lo, hi) = MASTER_MAX_PPM;
    let max_ppm = check_positive(&format!("{key}.max_ppm"), m.max_ppm, lo, hi, "products/min")?;
    let config = MasterConfig {
        pitch_mu: pitch,
        velocity_max_mu_per_s: velocity_from_ppm(max_ppm, pitch),
        ramp: Ramp {
            accel_mu_per_s2: accel,
            jerk_mu_per_s3: jerk,
        },
        quick_stop: Ramp {
            accel_mu_per_s2: quick,
            jerk_mu_per_s3: jerk,
        },
    };
    // The backstop: what the master itself refuses is named with the table's key.
    if let Err(e) = config.validate() {
        return refuse(key.to_string(), e.to_string());
    }
    Ok(VirtualMasterSettings {
        name: m.name.clone(),
        unit: m.unit.clone(),
        config,
        max_ppm,
    })
}

/// `[bus.master]`: the gateway's heartbeat and the supervision every node gets.
fn validate_master(
    key: &str,
    m: &MasterFile,
    kind: &BusKind,
    cycle: Duration,
) -> Result<MasterSettings, Refusal> {
    let mk = |f: &str| format!("{key}.master.{f}");
    if !(1..=127).contains(&m.node_id) {
        return refuse(mk("node_id"), format!("is {}, must be 1 to 127", m.node_id));
    }
    if m.heartbeat_ms > 10_000 {
        return refuse(
            mk("heartbeat_ms"),
            format!("is {}, must be 0 (none) to 10000 ms", m.heartbeat_ms),
        );
    }
    let heartbeat = (m.heartbeat_ms > 0).then(|| Duration::from_millis(u64::from(m.heartbeat_ms)));
    let consumer_timeout = match (heartbeat, m.consumer_timeout_ms) {
        (None, None | Some(0)) => None,
        (None, Some(t)) => {
            return refuse(
                mk("consumer_timeout_ms"),
                format!("is {t}, but heartbeat_ms is 0: the gateway sends no heartbeat to watch"),
            )
        }
        (Some(_), None) => Some(Duration::from_millis(
            (3 * u64::from(m.heartbeat_ms)).min(65_535),
        )),
        (Some(_), Some(t)) if t <= m.heartbeat_ms => {
            return refuse(
                mk("consumer_timeout_ms"),
                format!(
                    "is {t}, must be longer than heartbeat_ms ({}); 2 to 3 times it is usual",
                    m.heartbeat_ms
                ),
            )
        }
        (Some(_), Some(t)) => Some(Duration::from_millis(u64::from(t))),
    };
    let cycle_ms = cycle.as_secs_f64() * 1e3;
    let rpdo_deadline = match m.rpdo_deadline_ms {
        None if *kind == BusKind::Sim => None,
        None => Some(Duration::from_millis(((10.0 * cycle_ms).ceil() as u64).max(1))),
        Some(0) => None,
        Some(ms) if f64::from(ms) < 2.0 * cycle_ms => {
            return refuse(
                mk("rpdo_deadline_ms"),
                format!(
                    "is {ms}, must be 0 (off) or at least two cycles ({:.1} ms): shorter trips on every late cycle",
                    2.0 * cycle_ms
                ),
            )
        }
        Some(ms) => Some(Duration::from_millis(u64::from(ms))),
    };
    Ok(MasterSettings {
        node_id: m.node_id,
        heartbeat,
        consumer_timeout,
        rpdo_deadline,
    })
}

fn validate_identity(i: &Option<IdentityFile>) -> Option<Identity> {
    i.as_ref().map(|i| Identity {
        vendor_id: i.vendor_id,
        product_code: i.product_code,
        revision: i.revision,
    })
}

fn validate_group(
    key: &str,
    g: &GroupFile,
    axes: &[AxisSettings],
    joint_of: &mut HashSet<usize>,
) -> Result<GroupSettings, Refusal> {
    if g.name.trim().is_empty() {
        return refuse(format!("{key}.name"), "must not be empty");
    }
    if g.joints.len() != 2 {
        return refuse(
            format!("{key}.joints"),
            format!(
                "names {} axes, an arm group has exactly two: [joint 1, joint 2]",
                g.joints.len()
            ),
        );
    }
    let mut joints = [0usize; 2];
    for (k, name) in g.joints.iter().enumerate() {
        let Some(i) = axes.iter().position(|a| &a.name == name) else {
            return refuse(
                format!("{key}.joints"),
                format!("{name:?} is not an axis of this bus"),
            );
        };
        if !joint_of.insert(i) {
            return refuse(
                format!("{key}.joints"),
                format!("axis {name:?} is already a joint of a group"),
            );
        }
        if axes[i].modulo.is_some() {
            return refuse(
                format!("{key}.joints"),
                format!("axis {name:?} is a modulo axis (limits.modulo): an arm's joints move within soft limits"),
            );
        }
        joints[k] = i;
    }
    let controller = match g.controller.as_str() {
        "ct_rbf" => GroupController::CtRbf,
        "ct" => GroupController::Ct,
        other => {
            return refuse(
                format!("{key}.controller"),
                format!("is {other:?}, must be \"ct_rbf\" or \"ct\""),
            )
        }
    };
    let m = &g.model;
    let mk = |f: &str| format!("{key}.model.{f}");
    let model = ArmParams {
        v_kgm2: check_positive(&mk("v_kg_m2"), m.v_kg_m2, 1e-6, 1e6, "kg m^2")?,
        q01_kgm2: check_positive(&mk("q01_kg_m2"), m.q01_kg_m2, 1e-6, 1e6, "kg m^2")?,
        q02_kgm2: check_nonnegative(&mk("q02_kg_m2"), m.q02_kg_m2, 1e6, "kg m^2")?,
        g1_kgm: check_nonnegative(&mk("g1_kg_m"), m.g1_kg_m, 1e6, "kg m")?,
        g2_kgm: check_nonnegative(&mk("g2_kg_m"), m.g2_kg_m, 1e6, "kg m")?,
        g_m_s2: check_range(&mk("gravity_m_s2"), m.gravity_m_s2, 0.0, 20.0, "m/s^2")?,
    };
    // M0 must be positive definite everywhere: v + q01 + 2 q02 cos q2 - (q01 + q02 cos q2)^2 / q01
    // > 0 for all q2, i.e. v > q02^2 / q01.
    if model.v_kgm2 * model.q01_kgm2 <= model.q02_kgm2 * model.q02_kgm2 {
        return refuse(
            mk("v_kg_m2"),
            "with q01 and q02 gives an inertia matrix that is not positive definite (v q01 must exceed q02^2)",
        );
    }
    let t = &g.tuning;
    let tk = |f: &str| format!("{key}.tuning.{f}");
    let group = GroupSettings {
        name: g.name.clone(),
        joints,
        controller,
        model,
        kp: check_range(&tk("kp_per_s2"), t.kp_per_s2, 0.01, 1e6, "1/s^2")?,
        kv: check_range(&tk("kv_per_s"), t.kv_per_s, 0.01, 1e4, "1/s")?,
        lyapunov_q: check_range(&tk("lyapunov_q"), t.lyapunov_q, 1e-3, 1e6, "")?,
        learning_rate: check_range(&tk("learning_rate"), t.learning_rate, 0.0, 1e4, "")?,
        weight_leak: check_range(
            &tk("weight_leak_per_s"),
            t.weight_leak_per_s,
            0.0,
            100.0,
            "1/s",
        )?,
    };
    // The run builds the controller from these (solving a Lyapunov equation); one that cannot
    // be built is refused here, not when the bus starts.
    if let Err(e) = crate::group::try_controller(&group) {
        return refuse(
            format!("{key}.tuning"),
            format!("kp, kv and lyapunov_q give no controller: {e:?}"),
        );
    }
    Ok(group)
}

fn validate_heater(key: &str, h: &HeaterFile, cycle: Duration) -> Result<HeaterSettings, Refusal> {
    if h.name.trim().is_empty() {
        return refuse(format!("{key}.name"), "must not be empty");
    }
    if !(1..=127).contains(&h.node_id) {
        return refuse(
            format!("{key}.node_id"),
            format!("is {}, must be 1 to 127", h.node_id),
        );
    }
    let controller = match h.controller.as_str() {
        "fuzzy_nn_pid" => HeaterControllerKind::FuzzyNnPid,
        "pid" => HeaterControllerKind::Pid,
        other => {
            return refuse(
                format!("{key}.controller"),
                format!("is {other:?}, must be \"fuzzy_nn_pid\" or \"pid\""),
            )
        }
    };
    let cycle_us = cycle.as_micros() as u64;
    let period_us = u64::from(h.period_ms) * 1000;
    if period_us == 0 || period_us % cycle_us != 0 || period_us / cycle_us > 240 {
        return refuse(
            format!("{key}.period_ms"),
            format!(
                "is {}, must be a whole number of bus cycles ({} us), 1 to 240 of them",
                h.period_ms, cycle_us
            ),
        );
    }
    let time_scale = check_range(&format!("{key}.time_scale"), h.time_scale, 1.0, 1000.0, "")?;
    let plant_period_s = period_us as f64 * 1e-6 * time_scale;
    let m = &h.model;
    let mk = |f: &str| format!("{key}.model.{f}");
    // The self-tuning PID models the dead time as a delay line of one sample per loop period:
    // at most MAX_DEAD_TIME_PERIODS of them. Below 1 ms SIMC's gain tau / (K 2 theta) runs away
    // (it is infinite at 0).
    let dead_time_max_s = period_us as f64 * MAX_DEAD_TIME_PERIODS * time_scale / 1e6;
    let model = HeaterParams {
        gain_k_per_pct: check_positive(
            &mk("gain_k_per_pct"),
            m.gain_k_per_pct,
            1e-6,
            1e3,
            "K per %",
        )?,
        tau_s: check_positive(&mk("time_constant_s"), m.time_constant_s, 1e-3, 1e6, "s")?,
        dead_time_s: check_positive(
            &mk("dead_time_s"),
            m.dead_time_s,
            1e-3,
            dead_time_max_s,
            "s (at most 10000 loop periods of plant time)",
        )?,
        ambient_c: check_range(&mk("ambient_c"), m.ambient_c, -40.0, 80.0, "degC")?,
        power_min_pct: 0.0,
        power_max_pct: 100.0,
    };
    let sensor_min_c = check_range(
        &format!("{key}.sensor_min_c"),
        h.sensor_min_c,
        -273.0,
        3000.0,
        "degC",
    )?;
    if !h.sensor_max_c.is_finite() || h.sensor_max_c <= sensor_min_c || h.sensor_max_c > 3276.0 {
        return refuse(
            format!("{key}.sensor_max_c"),
            format!("is {}, must be above sensor_min_c and at most 3276 degC (the 0.1 degC INTEGER16 range)", h.sensor_max_c),
        );
    }
    if !h.over_temperature_c.is_finite()
        || h.over_temperature_c <= model.ambient_c
        || h.over_temperature_c >= h.sensor_max_c
    {
        return refuse(
            format!("{key}.over_temperature_c"),
            format!(
                "is {}, must be above the ambient ({}) and below sensor_max_c ({})",
                h.over_temperature_c, model.ambient_c, h.sensor_max_c
            ),
        );
    }
    if !h.setpoint_max_c.is_finite()
        || h.setpoint_max_c <= model.ambient_c
        || h.setpoint_max_c >= h.over_temperature_c
    {
        return refuse(
            format!("{key}.setpoint_max_c"),
            format!(
                "is {}, must be above the ambient ({}) and below over_temperature_c ({})",
                h.setpoint_max_c, model.ambient_c, h.over_temperature_c
            ),
        );
    }
    let period_cycles = (period_us / cycle_us) as u8;
    Ok(HeaterSettings {
        name: h.name.clone(),
        node_id: h.node_id,
        controller,
        period_cycles,
        plant_period_s,
        time_scale,
        identity: validate_identity(&h.identity),
        setpoint_max_c: h.setpoint_max_c,
        over_temperature_c: h.over_temperature_c,
        sensor_min_c,
        sensor_max_c: h.sensor_max_c,
        model,
        allow_unsupervised: h.allow_unsupervised,
    })
}

fn validate_friction(key: &str, f: &FrictionFile) -> Result<Friction, Refusal> {
    let coulomb_nm = check_nonnegative(&format!("{key}.coulomb_nm"), f.coulomb_nm, 1e6, "N m")?;
    let static_nm = check_nonnegative(&format!("{key}.static_nm"), f.static_nm, 1e6, "N m")?;
    if static_nm < coulomb_nm {
        return refuse(
            format!("{key}.static_nm"),
            format!("is {static_nm}, must be at least coulomb_nm ({coulomb_nm})"),
        );
    }
    Ok(Friction {
        coulomb_nm,
        static_nm,
        stribeck_rad_s: check_positive(
            &format!("{key}.stribeck_rad_s"),
            f.stribeck_rad_s,
            1e-6,
            1e3,
            "rad/s",
        )?,
        sigma0_nm_rad: check_positive(
            &format!("{key}.sigma0_nm_rad"),
            f.sigma0_nm_rad,
            1e-3,
            1e9,
            "N m/rad",
        )?,
        sigma1_nm_s_rad: check_nonnegative(
            &format!("{key}.sigma1_nm_s_rad"),
            f.sigma1_nm_s_rad,
            1e6,
            "N m s/rad",
        )?,
        sigma2_nm_s_rad: check_nonnegative(
            &format!("{key}.sigma2_nm_s_rad"),
            f.sigma2_nm_s_rad,
            1e6,
            "N m s/rad",
        )?,
    })
}

fn validate_axis(
    key: &str,
    a: &AxisFile,
    cycle: Duration,
    kind: &BusKind,
) -> Result<AxisSettings, Refusal> {
    if a.name.trim().is_empty() {
        return refuse(format!("{key}.name"), "must not be empty");
    }
    if !(1..=127).contains(&a.node_id) {
        return refuse(
            format!("{key}.node_id"),
            format!("is {}, must be 1 to 127", a.node_id),
        );
    }
    let controller = match a.controller.as_str() {
        "ii" => ControllerKind::Ii,
        "pid_ff" => ControllerKind::PidFf,
        "pid" => ControllerKind::Pid,
        other => {
            return refuse(
                format!("{key}.controller"),
                format!("is {other:?}, must be \"ii\", \"pid_ff\" or \"pid\""),
            )
        }
    };
    let mode = match a.mode.as_str() {
        "cst" => DriveMode::Cst,
        "csp" => DriveMode::Csp,
        "csv" => DriveMode::Csv,
        other => {
            return refuse(
                format!("{key}.mode"),
                format!(
                "is {other:?}, must be \"cst\" (linegate's loop), \"csp\" or \"csv\" (the drive's)"
            ),
            )
        }
    };
    let k = |f: &str| format!("{key}.{f}");
    let s = &a.scaling;
    if s.encoder_counts_per_rev < 4 {
        return refuse(
            k("scaling.encoder_counts_per_rev"),
            format!("is {}, must be at least 4", s.encoder_counts_per_rev),
        );
    }
    // A simulated drive (vcan-sim) takes a narrower range than a real one: the same values are
    // refused here as when the bus starts.
    let sim = *kind == BusKind::Sim;
    let (gear_max, gear_why) = if sim {
        (SIM_GEAR_RATIO.1, "(the simulated drive's range)")
    } else {
        (1e4, "")
    };
    let gear_ratio = check_range(
        &k("scaling.gear_ratio"),
        s.gear_ratio,
        1e-3,
        gear_max,
        gear_why,
    )?;
    // 0x6076 is an UNSIGNED32 in thousandths of a N m.
    let (rated_max, rated_why) = if sim {
        (SIM_RATED_TORQUE_NM.1, "N m (the simulated drive's range)")
    } else {
        (
            f64::from(u32::MAX) / 1000.0,
            "N m (0x6076, UNSIGNED32 mN m)",
        )
    };
    let rated_torque_nm = check_positive(
        &k("scaling.rated_torque_nm"),
        s.rated_torque_nm,
        1e-3,
        rated_max,
        rated_why,
    )?;
    let user_units_per_rev = check_positive(
        &k("scaling.user_units_per_rev"),
        s.user_units_per_rev,
        1e-6,
        1e9,
        "units",
    )?;
    // Load-side radians of one encoder count (6064h's resolution).
    let rad_per_count = std::f64::consts::TAU / (f64::from(s.encoder_counts_per_rev) * gear_ratio);
    // Positions (6064h) and velocities (606Ch) are INTEGER32 counts: a limit beyond them cannot
    // be reported by the drive.
    let counts_max = f64::from(i32::MAX) * rad_per_count;
    let l = &a.limits;
    // Target torque 0x6071 is an INTEGER16 of thousandths of the rated motor torque: a limit
    // below one thousandth commands nothing, above 32767 cannot be sent.
    let torque_unit = gear_ratio * rated_torque_nm / 1000.0;
    let torque_limit_nm = l.torque_nm;
    if !torque_limit_nm.is_finite() || torque_limit_nm < torque_unit {
        return refuse(
            k("limits.torque_nm"),
            format!("is {torque_limit_nm}, must be a positive number of N m, at least {torque_unit} (1 thousandth of the rated motor torque at the load, the resolution of 0x6071)"),
        );
    }
    let permille = torque_limit_nm / torque_unit;
    if permille > 32767.0 {
        return refuse(
            k("limits.torque_nm"),
            format!("is {torque_limit_nm} N m, {permille:.0} thousandths of the rated motor torque: more than target torque 0x6071 can carry (32767)"),
        );
    }
    // The drive reports its position as an INTEGER32 from where it started: limits beyond
    // that are not positions it can tell apart across a restart of the gateway. An endless
    // axis has none.
    // A modulo axis is endless; its period is given in user units, at least 10 register counts
    // and at most what the INTEGER32 position registers (0.001 units a count) can hold.
    let modulo = match l.modulo {
        None => None,
        Some(p) => {
            let unit = format!(
                "{} (one period in user units, e.g. 360 for a turn in degrees)",
                s.user_unit
            );
            let p = check_positive(&k("limits.modulo"), p, 0.01, 2_000_000.0, &unit)?;
            match control::motion::modulo::Modulo::new(p) {
                Ok(m) => Some(m),
                Err(e) => return refuse(k("limits.modulo"), e.to_string()),
            }
        }
    };
    let (soft_min_rad, soft_max_rad) = if l.endless || modulo.is_some() {
        let why = if l.endless {
            "the axis is endless (limits.endless = true)"
        } else {
            "the axis is a modulo axis (limits.modulo)"
        };
        for (key, given) in [
            ("limits.soft_min_rad", l.soft_min_rad),
            ("limits.soft_max_rad", l.soft_max_rad),
        ] {
            if let Some(v) = given {
                return refuse(
                    k(key),
                    format!("is {v}, but {why}: an endless axis has no software limits"),
                );
            }
        }
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        let soft_max = 1e6_f64.min(counts_max);
        let soft_min_rad = check_range(
            &k("limits.soft_min_rad"),
            l.soft_min_rad
                .unwrap_or_else(super::file::default_soft_min_rad),
            -soft_max,
            soft_max,
            "rad (within 1e6 rad and the INTEGER32 counts of 6064h)",
        )?;
        let soft_max_rad = check_range(
            &k("limits.soft_max_rad"),
            l.soft_max_rad
                .unwrap_or_else(super::file::default_soft_max_rad),
            -soft_max,
            soft_max,
            "rad (within 1e6 rad and the INTEGER32 counts of 6064h)",
        )?;
        if soft_min_rad >= soft_max_rad {
            return refuse(
                k("limits.soft_max_rad"),
                format!("is {soft_max_rad}, must be above soft_min_rad ({soft_min_rad})"),
            );
        }
        (soft_min_rad, soft_max_rad)
    };
    let t = &a.tuning;
    // The loop runs with one cycle of bus delay; keep wn well below the cycle rate.
    let wn_max = 0.2 / cycle.as_secs_f64();
    let bandwidth_rad_s = check_range(
        &k("tuning.bandwidth_rad_s"),
        t.bandwidth_rad_s,
        1.0,
        wn_max,
        "rad/s (at most 0.2 / cycle)",
    )?;
    let homing = match &a.homing {
        Some(h) => Some(validate_homing(&k("homing"), h, rad_per_count)?),
        None => None,
    };
    let Some(comm_error_reaction) = CommErrorReaction::parse(&a.comm_error_reaction) else {
        return refuse(
            k("comm_error_reaction"),
            format!(
                "is {:?}, must be \"quick_stop\", \"fault\" or \"disable_voltage\" (6007h 3, 1, 2)",
                a.comm_error_reaction
            ),
        );
    };
    Ok(AxisSettings {
        master: None,     // resolved by the bus, once its masters are known
        cams: Vec::new(), // resolved by the bus, with the master
        name: a.name.clone(),
        node_id: a.node_id,
        controller,
        identity: validate_identity(&a.identity),
        encoder_counts_per_rev: s.encoder_counts_per_rev,
        gear_ratio,
        rated_torque_nm,
        user_units_per_rev,
        user_unit: s.user_unit.clone(),
        torque_limit_nm,
        // A move at less than 1 mrad/s never ends in practice (the axis reports moving for
        // ever); the counts must fit 606Ch's INTEGER32.
        velocity_limit_rad_s: check_positive(
            &k("limits.velocity_rad_s"),
            l.velocity_rad_s,
            1e-3,
            1e4_f64.min(counts_max),
            "rad/s (within 606Ch's INTEGER32 counts/s)",
        )?,
        acceleration_limit_rad_s2: check_positive(
            &k("limits.acceleration_rad_s2"),
            l.acceleration_rad_s2,
            1e-3,
            1e7,
            "rad/s^2",
        )?,
        jerk_limit_rad_s3: check_positive(
            &k("limits.jerk_rad_s3"),
            l.jerk_rad_s3,
            1e-3,
            1e9,
            "rad/s^3",
        )?,
        soft_min_rad,
        soft_max_rad,
        // Below one encoder count the quantisation of 6064h alone trips it.
        following_error_rad: check_positive(
            &k("limits.following_error_rad"),
            l.following_error_rad,
            rad_per_count,
            1e6,
            "rad (at least one encoder count)",
        )?,
        inertia_kg_m2: check_positive(
            &k("model.inertia_kg_m2"),
            a.model.inertia_kg_m2,
            1e-7,
            1e6,
            "kg m^2",
        )?,
        damping_nm_s_rad: check_nonnegative(
            &k("model.damping_nm_s_rad"),
            a.model.damping_nm_s_rad,
            1e6,
            "N m s/rad",
        )?,
        friction: validate_friction(&k("friction"), &a.friction)?,
        bandwidth_rad_s,
        adaptation_gamma: check_positive(
            &k("tuning.adaptation_gamma"),
            t.adaptation_gamma,
            1e-9,
            1e3,
            "",
        )?,
        adaptation_k1: check_range(&k("tuning.adaptation_k1"), t.adaptation_k1, 1.0, 1e9, "")?,
        integral_rate_per_s: check_range(
            &k("tuning.integral_rate_per_s"),
            t.integral_rate_per_s,
            0.0,
            1000.0,
            "1/s",
        )?,
        ii_integral_rate_per_s: check_range(
            &k("tuning.ii_integral_rate_per_s"),
            t.ii_integral_rate_per_s,
            0.0,
            1000.0,
            "1/s",
        )?,
        comm_error_reaction,
        allow_unsupervised: a.allow_unsupervised,
        // Below one encoder count the axis is never in position (6064h cannot show it).
        position_window_rad: check_positive(
            &k("settling.position_window_rad"),
            a.settling.position_window_rad,
            rad_per_count,
            1e6,
            "rad (at least one encoder count)",
        )?,
        position_window_time: Duration::from_millis(check_range(
            &k("settling.position_window_ms"),
            f64::from(a.settling.position_window_ms),
            0.0,
            10_000.0,
            "ms",
        )? as u64),
        standstill_velocity_rad_s: check_positive(
            &k("settling.standstill_velocity_rad_s"),
            a.settling.standstill_velocity_rad_s,
            1e-6,
            1e4,
            "rad/s",
        )?,
        eds: match a.eds.as_deref() {
            Some(p) if p.trim().is_empty() => {
                return refuse(k("eds"), "is empty, must be the path of an EDS or DCF file")
            }
            p => p.map(std::path::PathBuf::from),
        },
        dcf: match a.dcf.as_deref() {
            Some(p) if p.trim().is_empty() => {
                return refuse(k("dcf"), "is empty, must be the path of a DCF file")
            }
            p => p.map(std::path::PathBuf::from),
        },
        parameters: {
            let mut p = homing.map_or_else(Vec::new, |h| h.parameters(rad_per_count));
            p.extend(crate::parameters::from_list(&a.parameters, |i, f| {
                k(&format!("parameters[{i}].{f}"))
            })?);
            p
        },
        dcf_skipped: Vec::new(),
        store_parameters: a.store_parameters,
        modulo,
        // The friction is judged from the torque linegate commands: a drive that closes its
        // own loop (csp, csv) does not say it.
        condition: match mode {
            DriveMode::Cst => validate_condition(&k("condition"), &a.condition)?,
            DriveMode::Csp | DriveMode::Csv => None,
        },
        mode,
        friction_baseline: None,
        homing,
        registration: None, // resolved by the bus, with the master (its pitch)
    })
}

/// `[bus.axis.registration]` against the master's pitch: each setting within the product,
/// named by its key where it is wrong.
fn validate_registration(
    key: &str,
    r: &super::file::RegistrationFile,
    pitch: f64,
) -> Result<RegistrationSettings, Refusal> {
    use control::motion::registration::RegistrationConfig;
    let k = |f: &str| format!("{key}.{f}");
    // The rules are the controller's (`RegistrationConfig::validate`); its error names the field.
    let config = RegistrationConfig {
        pitch,
        expected: r.expected,
        window: r.window,
        correct_from: r.correct_from,
        correct_to: r.correct_to,
        gain: r.gain,
        missed_alarm: r.missed_alarm,
    };
    if let Err(e) = config.validate() {
        let value = match e.field {
            "expected" => r.expected.to_string(),
            "window" => r.window.to_string(),
            "correct_from" => r.correct_from.to_string(),
            "correct_to" => r.correct_to.to_string(),
            "gain" => r.gain.to_string(),
            "missed_alarm" => r.missed_alarm.to_string(),
            _ => pitch.to_string(),
        };
        return refuse(
            k(e.field),
            format!("is {value}, {} (the master's pitch is {pitch})", e.reason),
        );
    }
    Ok(RegistrationSettings {
        config,
        phase_distance: check_positive(
            &k("phase_distance"),
            r.phase_distance,
            1e-9,
            pitch,
            "master units (at most the pitch)",
        )?,
    })
}

/// `[bus.axis.homing]`: the speeds and acceleration in counts that fit 6099h/609Ah's
/// UNSIGNED32 (at least one count/s), the offset in 607Ch's INTEGER32.
fn validate_homing(
    key: &str,
    h: &super::file::HomingFile,
    rad_per_count: f64,
) -> Result<HomingSettings, Refusal> {
    let k = |f: &str| format!("{key}.{f}");
    if h.method == 0 || h.method > 37 {
        return refuse(
            k("method"),
            format!(
                "is {}, must be a CiA 402 homing method 1..=37 or a manufacturer's (negative)",
                h.method
            ),
        );
    }
    let u32_max = f64::from(u32::MAX) * rad_per_count;
    let speed = |f: &str, v: f64| {
        check_positive(
            &k(f),
            v,
            rad_per_count,
            u32_max,
            "rad/s (at least one encoder count a second, within 6099h's UNSIGNED32)",
        )
    };
    let i32_max = f64::from(i32::MAX) * rad_per_count;
    Ok(HomingSettings {
        method: h.method,
        search_velocity_rad_s: speed("search_velocity_rad_s", h.search_velocity_rad_s)?,
        zero_velocity_rad_s: speed("zero_velocity_rad_s", h.zero_velocity_rad_s)?,
        acceleration_rad_s2: check_positive(
            &k("acceleration_rad_s2"),
            h.acceleration_rad_s2,
            rad_per_count,
            u32_max,
            "rad/s^2 (at least one encoder count a second squared, within 609Ah's UNSIGNED32)",
        )?,
        offset_rad: check_range(
            &k("offset_rad"),
            h.offset_rad,
            -i32_max,
            i32_max,
            "rad (607Ch's INTEGER32 counts)",
        )?,
        required: h.required,
        timeout: Duration::from_secs_f64(check_positive(
            &k("timeout_s"),
            h.timeout_s,
            0.1,
            3600.0,
            "s",
        )?),
    })
}

impl HomingSettings {
    /// The objects the boot writes for it, in counts (`rad_per_count` load-side radians a
    /// count), before the axis' other parameters.
    pub fn parameters(&self, rad_per_count: f64) -> Vec<crate::parameters::Parameter> {
        use drives::od::DataType;
        let counts = |v: f64| (v / rad_per_count).round();
        let p = |index, sub, data_type, data: Vec<u8>, what: &str| crate::parameters::Parameter {
            index,
            sub,
            data_type,
            data,
            readback: true,
            origin: format!("homing.{what}"),
        };
        let u32_of = |v: f64| (counts(v) as u32).to_le_bytes().to_vec();
        vec![
            p(
                0x6098,
                0,
                DataType::Integer8,
                self.method.to_le_bytes().to_vec(),
                "method",
            ),
            p(
                0x6099,
                1,
                DataType::Unsigned32,
                u32_of(self.search_velocity_rad_s),
                "search_velocity_rad_s",
            ),
            p(
                0x6099,
                2,
                DataType::Unsigned32,
                u32_of(self.zero_velocity_rad_s),
                "zero_velocity_rad_s",
            ),
            p(
                0x609A,
                0,
                DataType::Unsigned32,
                u32_of(self.acceleration_rad_s2),
                "acceleration_rad_s2",
            ),
            p(
                0x607C,
                0,
                DataType::Integer32,
                (counts(self.offset_rad) as i32).to_le_bytes().to_vec(),
                "offset_rad",
            ),
        ]
    }
}

/// `[bus.axis.condition]`: the thresholds in order (a warning below the alarm, a hysteresis
/// below the warning), windows of at least a second.
fn validate_condition(
    key: &str,
    c: &super::file::ConditionFile,
) -> Result<Option<control::condition::MonitorConfig>, Refusal> {
    if !c.enabled {
        return Ok(None);
    }
    let k = |f: &str| format!("{key}.{f}");
    let window_s = check_positive(&k("window_s"), c.window_s, 1.0, 86_400.0, "s")?;
    let learn_s = check_positive(&k("learn_s"), c.learn_s, 1.0, 86_400.0, "s")?;
    let warn_pct = check_positive(&k("warn_pct"), c.warn_pct, 1.0, 1000.0, "%")?;
    let alarm_pct = check_positive(&k("alarm_pct"), c.alarm_pct, 1.0, 1000.0, "%")?;
    if alarm_pct <= warn_pct {
        return refuse(
            k("alarm_pct"),
            format!("is {alarm_pct}, must be above warn_pct ({warn_pct})"),
        );
    }
    let hysteresis_pct = check_range(&k("hysteresis_pct"), c.hysteresis_pct, 0.0, 1000.0, "%")?;
    if hysteresis_pct >= warn_pct {
        return refuse(
            k("hysteresis_pct"),
            format!("is {hysteresis_pct}, must be below warn_pct ({warn_pct}): the warning would never clear"),
        );
    }
    Ok(Some(control::condition::MonitorConfig {
        min_speed_rad_s: check_positive(
            &k("min_speed_rad_s"),
            c.min_speed_rad_s,
            1e-4,
            1e4,
            "rad/s",
        )?,
        steady_accel_radps2: check_positive(
            &k("steady_accel_rad_s2"),
            c.steady_accel_rad_s2,
            1e-4,
            1e6,
            "rad/s^2",
        )?,
        window_s,
        learn_s,
        warn_pct,
        alarm_pct,
        hysteresis_pct,
    }))
}
