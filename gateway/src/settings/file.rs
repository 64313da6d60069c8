//! The configuration file as written: every field, its default, nothing validated yet.
//!
//! Defaults are named functions so the README's configuration reference and the code agree;
//! the test `a_minimal_file_yields_every_documented_default` checks them. The axis defaults are
//! the default packaging-axis preset (a geared servo on an indexing or knife axis).
use serde::Deserialize;

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileConfig {
    #[serde(default)]
    pub gateway: GatewayFile,
    #[serde(default)]
    pub modbus: ModbusFile,
    /// `[metrics]`: the Prometheus endpoint (off unless `listen` is set).
    #[serde(default)]
    pub metrics: MetricsFile,
    /// `[sparkplug]`: an MQTT Sparkplug B edge node (off unless `broker` is set).
    #[serde(default)]
    pub sparkplug: SparkplugFile,
    /// The CAN buses, `[[bus]]`.
    #[serde(default)]
    pub bus: Vec<BusFile>,
    /// Cam tables, `[[cam]]`: a slave's position over its master's cycle, for the axes that
    /// name them in `cams`.
    #[serde(default)]
    pub cam: Vec<CamFile>,
}

/// `[[cam]]`: a cam table (see `control::motion::cam`): segments over the master's cycle, in
/// master units, each with a motion law of VDI 2143; slave positions in the user units of the
/// axes that run it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CamFile {
    /// Name the axes' `cams` lists use; unique among the cams.
    pub name: String,
    /// Length of one master cycle [master units], e.g. the master's pitch.
    pub master_period: f64,
    /// Repeats every `master_period` (default); `false`: a single table, run once.
    #[serde(default = "default_true")]
    pub periodic: bool,
    /// `{ master_start, master_end, slave_start, slave_end, law, start_slope, end_slope }`, in
    /// master order; `law`: straight_line, poly5, modified_sine, modified_trapezoid, cycloid,
    /// harmonic; the slopes (slave units per master unit) only with poly5.
    pub segments: Vec<control::motion::cam::SegmentFile>,
}

/// `[gateway]`
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewayFile {
    /// Name shown in logs and in the Modbus identification.
    #[serde(default = "default_gateway_name")]
    pub name: String,
    /// Seconds between status log lines (0 turns them off).
    #[serde(default = "default_status_interval_s")]
    pub status_interval_s: f64,
    /// SCHED_FIFO priority of the bus threads (1 to 99), with locked memory; 0 leaves them at
    /// normal priority; left out: [`AUTO_REALTIME_PRIORITY`] where the process is allowed to
    /// (root, CAP_SYS_NICE, an rtprio limit), normal priority with a warning where not.
    #[serde(default)]
    pub realtime_priority: Option<u8>,
    /// The file the axes' friction baselines are kept in (condition monitoring), relative to
    /// the configuration file's directory; left out: `<config stem>.baseline.toml` beside it.
    #[serde(default)]
    pub friction_baseline: Option<String>,
    /// The command socket (CiA 309-3 command lines, `linegate sdo --socket`): a Unix socket
    /// path, relative to the configuration file's directory; left out: none.
    #[serde(default)]
    pub command_socket: Option<String>,
    /// The same command lines on TCP, on a loopback address (`127.0.0.1:5050`): for a tool
    /// that cannot open a Unix socket. Anyone on the machine can connect; left out: none.
    #[serde(default)]
    pub command_tcp: Option<String>,
}

impl Default for GatewayFile {
    fn default() -> Self {
        Self {
            name: default_gateway_name(),
            status_interval_s: default_status_interval_s(),
            realtime_priority: None,
            friction_baseline: None,
            command_socket: None,
            command_tcp: None,
        }
    }
}

/// `[metrics]`
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsFile {
    /// Address and port of the Prometheus text-format endpoint (`GET /metrics`); none: off.
    #[serde(default)]
    pub listen: Option<String>,
}

/// `[sparkplug]`: the gateway as an MQTT Sparkplug B 3.0 edge node, publishing to a broker
/// the plant runs (a device per bus, axis, arm group and heater).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SparkplugFile {
    /// `mqtt://host:port` or `mqtts://host:port` (TLS; the port defaults to 1883 and 8883);
    /// none: no Sparkplug.
    #[serde(default)]
    pub broker: Option<String>,
    /// The Sparkplug group id (the plant area or line group).
    #[serde(default = "default_sparkplug_group_id")]
    pub group_id: String,
    /// The edge node id; left out: `gateway.name`.
    #[serde(default)]
    pub edge_node_id: Option<String>,
    /// The MQTT client id; left out: `linegate-<group_id>-<edge_node_id>`.
    #[serde(default)]
    pub client_id: Option<String>,
    /// Milliseconds between two data messages of a device at most (the deadbands decide
    /// which metrics are in them).
    #[serde(default = "default_sparkplug_data_interval_ms")]
    pub data_interval_ms: u64,
    /// MQTT keep alive [s]: the broker publishes the death certificate about 1.5 times this
    /// long after the gateway went silent.
    #[serde(default = "default_sparkplug_keep_alive_s")]
    pub keep_alive_s: u64,
    /// Reconnect delays [ms]: the first retry after this, doubling up to `reconnect_max_ms`.
    #[serde(default = "default_sparkplug_reconnect_min_ms")]
    pub reconnect_min_ms: u64,
    #[serde(default = "default_sparkplug_reconnect_max_ms")]
    pub reconnect_max_ms: u64,
    /// MQTT user name; with it, `password_file` (the password is its first line, kept out of
    /// the configuration).
    #[serde(default)]
    pub username: Option<String>,
    #[serde(default)]
    pub password_file: Option<String>,
    /// TLS (with `mqtts://`): PEM files of the CA the broker's certificate must chain to, and
    /// optionally the gateway's client certificate and key.
    #[serde(default)]
    pub tls: SparkplugTlsFile,
    /// How far a figure must move before it is published again.
    #[serde(default)]
    pub deadband: DeadbandFile,
    /// The commands a host may send besides a rebirth (every other one is refused); the only
    /// one there is: "Condition/Relearn baseline" (DCMD to an axis with condition monitoring).
    #[serde(default)]
    pub commands: Vec<String>,
}

impl Default for SparkplugFile {
    fn default() -> Self {
        Self {
            broker: None,
            group_id: default_sparkplug_group_id(),
            edge_node_id: None,
            client_id: None,
            data_interval_ms: default_sparkplug_data_interval_ms(),
            keep_alive_s: default_sparkplug_keep_alive_s(),
            reconnect_min_ms: default_sparkplug_reconnect_min_ms(),
            reconnect_max_ms: default_sparkplug_reconnect_max_ms(),
            username: None,
            password_file: None,
            tls: SparkplugTlsFile::default(),
            deadband: DeadbandFile::default(),
            commands: Vec::new(),
        }
    }
}

/// `[sparkplug.tls]`
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SparkplugTlsFile {
    /// PEM file: the CA certificates the broker's certificate must chain to.
    #[serde(default)]
    pub ca: Option<String>,
    /// PEM files: the gateway's client certificate (chain) and its key, for brokers that
    /// require client certificates.
    #[serde(default)]
    pub cert: Option<String>,
    #[serde(default)]
    pub key: Option<String>,
}

/// `[sparkplug.deadband]`: per kind of figure, how far it must move from its last published
/// value to be published again (0: any change).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeadbandFile {
    /// Positions and following errors [user units].
    #[serde(default = "default_deadband_position")]
    pub position: f64,
    /// Velocities [user units/s].
    #[serde(default = "default_deadband_velocity")]
    pub velocity: f64,
    /// Torques [N m].
    #[serde(default = "default_deadband_torque")]
    pub torque: f64,
    /// Temperatures [degC].
    #[serde(default = "default_deadband_temperature")]
    pub temperature: f64,
    /// Heater power and friction drift [%].
    #[serde(default = "default_deadband_percent")]
    pub percent: f64,
    /// Friction estimates, RBF weight norms and PID gains: a fraction of the value.
    #[serde(default = "default_deadband_estimate")]
    pub estimate: f64,
    /// Bus loads [ratio].
    #[serde(default = "default_deadband_load")]
    pub load: f64,
    /// Cycle lateness [us].
    #[serde(default = "default_deadband_timing_us")]
    pub timing_us: f64,
}

impl Default for DeadbandFile {
    fn default() -> Self {
        Self {
            position: default_deadband_position(),
            velocity: default_deadband_velocity(),
            torque: default_deadband_torque(),
            temperature: default_deadband_temperature(),
            percent: default_deadband_percent(),
            estimate: default_deadband_estimate(),
            load: default_deadband_load(),
            timing_us: default_deadband_timing_us(),
        }
    }
}

pub fn default_sparkplug_group_id() -> String {
    "linegate".into()
}
pub fn default_sparkplug_data_interval_ms() -> u64 {
    100
}
pub fn default_sparkplug_keep_alive_s() -> u64 {
    10
}
pub fn default_sparkplug_reconnect_min_ms() -> u64 {
    500
}
pub fn default_sparkplug_reconnect_max_ms() -> u64 {
    30_000
}
pub fn default_deadband_position() -> f64 {
    0.01
}
pub fn default_deadband_velocity() -> f64 {
    0.1
}
pub fn default_deadband_torque() -> f64 {
    0.01
}
pub fn default_deadband_temperature() -> f64 {
    0.1
}
pub fn default_deadband_percent() -> f64 {
    0.5
}
pub fn default_deadband_estimate() -> f64 {
    0.01
}
pub fn default_deadband_load() -> f64 {
    0.01
}
pub fn default_deadband_timing_us() -> f64 {
    10.0
}

/// `[modbus]`
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModbusFile {
    /// Serve Modbus/TCP at all.
    #[serde(default = "default_true")]
    pub enabled: bool,
    /// Address and port of the read-write listener.
    #[serde(default = "default_modbus_listen")]
    pub listen: String,
    /// Optional second listener that accepts reads only (for HMIs and historians).
    #[serde(default)]
    pub read_only_listen: Option<String>,
    /// Connections served at once; more are refused.
    #[serde(default = "default_max_connections")]
    pub max_connections: usize,
    /// Client addresses allowed to connect (IP addresses or CIDR blocks); empty allows all.
    #[serde(default)]
    pub allow: Vec<String>,
    /// Order of the two registers of a 32-bit value: `high_first` (default) or `low_first`.
    #[serde(default = "default_word_order")]
    pub word_order: String,
    /// The PLC must change `gateway.watchdog` at least this often, or every axis is stopped
    /// (milliseconds; default 500; 0 turns the watchdog off, logged as a WARN at start).
    #[serde(default = "default_watchdog_timeout_ms")]
    pub watchdog_timeout_ms: u64,
    // Availability (issue 16): nobody can hold every slot, or the listener, away from the PLC.
    /// Seconds a connection may go without beginning a request before it is closed (0 = never).
    #[serde(default = "default_idle_timeout_s")]
    pub idle_timeout_s: u64,
    /// Milliseconds within which a request, once its first byte has arrived, must be complete
    /// (and a response must be taken by the client); the connection is closed otherwise.
    #[serde(default = "default_frame_timeout_ms")]
    pub frame_timeout_ms: u64,
    /// TCP keepalive: seconds of silence before the first probe (0 turns keepalive off).
    #[serde(default = "default_keepalive_idle_s")]
    pub keepalive_idle_s: u64,
    /// TCP keepalive: seconds between probes.
    #[serde(default = "default_keepalive_interval_s")]
    pub keepalive_interval_s: u64,
    /// TCP keepalive: unanswered probes after which the connection is dropped.
    #[serde(default = "default_keepalive_count")]
    pub keepalive_count: u32,
    /// The PLC's addresses (IP addresses or CIDR blocks): `reserved_connections` of the
    /// read-write listener's slots are kept for them. Empty: no slot is reserved.
    #[serde(default)]
    pub reserved_for: Vec<String>,
    /// Slots of `max_connections` that only `reserved_for` addresses may take.
    #[serde(default = "default_reserved_connections")]
    pub reserved_connections: usize,
    /// `[modbus.tls]`: the Modbus/TCP Security listener (off unless the table is there).
    #[serde(default)]
    pub tls: Option<TlsFile>,
    /// `[modbus.sdo]`: the drives' objects from the PLC (CiA 309-2).
    #[serde(default)]
    pub sdo: ModbusSdoFile,
}

/// `[modbus.sdo]`: SDO access to any object of any drive from the PLC (CiA 309-2: function
/// 43, MEI type 13). Every object is readable; none is writable unless listed in `writable`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModbusSdoFile {
    /// Serve the requests at all (off: exception 01).
    #[serde(default = "default_true")]
    pub enabled: bool,
    /// Milliseconds a request may take in all, its wait for the node's SDO client included;
    /// exception 0B after that.
    #[serde(default = "default_plc_sdo_timeout_ms")]
    pub timeout_ms: u64,
    /// The objects the PLC may write: `{ index = 0x6065 }` (every sub-index, every node),
    /// `{ index = 0x2000, sub = 1, node = 4 }`.
    #[serde(default)]
    pub writable: Vec<WritableFile>,
}

impl Default for ModbusSdoFile {
    fn default() -> Self {
        Self {
            enabled: true,
            timeout_ms: default_plc_sdo_timeout_ms(),
            writable: Vec::new(),
        }
    }
}

/// One `modbus.sdo.writable` entry.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WritableFile {
    pub index: i64,
    /// Left out: every sub-index.
    #[serde(default)]
    pub sub: Option<i64>,
    /// Left out: on every node (of every bus).
    #[serde(default)]
    pub node: Option<i64>,
}

pub fn default_drive_mode() -> String {
    "cst".into()
}

pub fn default_plc_sdo_timeout_ms() -> u64 {
    3000
}

/// `[modbus.tls]`: Modbus/TCP Security (MB-TCP-Security): TLS 1.2 or 1.3 with mutual
/// authentication; the rights of a client come from the Modbus role of its certificate.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsFile {
    /// Address and port of the TLS listener (802 is the port of MB-TCP-Security).
    #[serde(default = "default_tls_listen")]
    pub listen: String,
    /// PEM file: the server's certificate, then the intermediate certificates of its chain.
    pub cert: String,
    /// PEM file: the server certificate's private key (PKCS#8, PKCS#1 or SEC1).
    pub key: String,
    /// PEM file: the CA certificates that client certificates must chain to.
    pub client_ca: String,
    /// Role (the certificate's Modbus role extension) to rights: "read" or "read_write". A
    /// certificate without a role, or with a role not in this table, is refused.
    #[serde(default)]
    pub roles: std::collections::BTreeMap<String, String>,
    /// Milliseconds a client has to complete the TLS handshake; its connection (and slot) is
    /// closed otherwise.
    #[serde(default = "default_tls_handshake_timeout_ms")]
    pub handshake_timeout_ms: u64,
}

impl Default for ModbusFile {
    fn default() -> Self {
        Self {
            enabled: true,
            listen: default_modbus_listen(),
            read_only_listen: None,
            max_connections: default_max_connections(),
            allow: Vec::new(),
            word_order: default_word_order(),
            watchdog_timeout_ms: default_watchdog_timeout_ms(),
            idle_timeout_s: default_idle_timeout_s(),
            frame_timeout_ms: default_frame_timeout_ms(),
            keepalive_idle_s: default_keepalive_idle_s(),
            keepalive_interval_s: default_keepalive_interval_s(),
            keepalive_count: default_keepalive_count(),
            reserved_for: Vec::new(),
            reserved_connections: default_reserved_connections(),
            tls: None,
            sdo: ModbusSdoFile::default(),
        }
    }
}

/// The bus threads' SCHED_FIFO priority when `gateway.realtime_priority` is left out and the
/// process may take it: below the kernel's threaded interrupt handlers (50 on PREEMPT_RT), so
/// the CAN controller's interrupt is never held up by the thread waiting for its frames, above
/// everything at normal priority (the Modbus server, logging, other programs).
pub const AUTO_REALTIME_PRIORITY: u8 = 40;

/// `[[bus]]`
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusFile {
    /// Name used in logs and the register map.
    pub name: String,
    /// `socketcan` (a Linux CAN interface) or `sim` (simulated drives in-process).
    #[serde(default = "default_bus_kind")]
    pub kind: String,
    /// SocketCAN interface, for example `can0` or `vcan0` (required for `socketcan`).
    #[serde(default)]
    pub interface: Option<String>,
    /// Bit rate of the bus [bit/s], used for the bus-load check (the interface itself is set up
    /// with `ip link`).
    #[serde(default = "default_bitrate")]
    pub bitrate: u32,
    /// SYNC and control period [us].
    #[serde(default = "default_cycle_us")]
    pub cycle_us: u32,
    /// SYNC counter overflow value (CiA 301 object 0x1019): 0 for no counter, or 2 to 240.
    #[serde(default)]
    pub sync_counter: u8,
    /// Who times the SYNC: `kernel` (SocketCAN's broadcast manager sends it from a kernel
    /// timer; the cycle follows the SYNC it sees), `gateway` (the bus thread sends it at its
    /// own deadlines), or `auto` (kernel on SocketCAN, gateway on a `sim` bus).
    #[serde(default = "default_sync_producer")]
    pub sync_producer: String,
    /// How the axes share the bus' PDOs: `per_axis` (each drive its own RPDO with controlword
    /// and torque every cycle, position and velocity in its TPDO) or `shared` (the torques of
    /// up to four axes in one RPDO every drive receives, each with its own slot and dummy
    /// entries for the others; the controlword in an RPDO of its own sent on change; position
    /// alone in the TPDO). See the `plan` module.
    #[serde(default = "default_pdo_layout")]
    pub pdo_layout: String,
    /// Time to wait for a drive's boot-up message before sending reset communication [ms].
    #[serde(default = "default_boot_timeout_ms")]
    pub boot_timeout_ms: u64,
    /// Time to wait for each SDO response [ms].
    #[serde(default = "default_sdo_timeout_ms")]
    pub sdo_timeout_ms: u64,
    /// Attempts after the first for a failed boot step.
    #[serde(default = "default_retries")]
    pub retries: u32,
    /// Heartbeat period each drive is configured to produce (object 0x1017) [ms].
    #[serde(default = "default_heartbeat_ms")]
    pub heartbeat_ms: u16,
    /// A drive whose heartbeat is missing this long is reported lost [ms].
    #[serde(default = "default_heartbeat_timeout_ms")]
    pub heartbeat_timeout_ms: u16,
    /// TPDOs missed in a row (a cycle whose position TPDO did not arrive in time) that fault
    /// an axis.
    #[serde(default = "default_max_missing_tpdos")]
    pub max_missing_tpdos: u32,
    /// The gateway as a node the drives supervise, `[bus.master]`.
    #[serde(default)]
    pub master: MasterFile,
    /// The axes on this bus, `[[bus.axis]]`.
    #[serde(default)]
    pub axis: Vec<AxisFile>,
    /// Two-joint arms made of two axes of this bus, `[[bus.group]]`.
    #[serde(default)]
    pub group: Vec<GroupFile>,
    /// Heater nodes (sealing jaws) with their temperature loop, `[[bus.heater]]`.
    #[serde(default)]
    pub heater: Vec<HeaterFile>,
    /// Virtual masters of the lines on this bus, `[[bus.virtual_master]]`: stepped by this
    /// bus' cycle, so a master and the axes geared to it are on one bus thread.
    #[serde(default)]
    pub virtual_master: Vec<VirtualMasterFile>,
}

/// `[[bus.virtual_master]]`: a line's virtual master, a position the gateway advances every
/// cycle at the rate the PLC sets in products per minute (see `control::motion::master`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VirtualMasterFile {
    /// Name used in logs and the register map; unique among the axes, groups and heaters.
    pub name: String,
    /// The master's unit (as the PLC reads its position within the product).
    #[serde(default = "default_master_unit")]
    pub unit: String,
    /// Master units per product, e.g. 250 (mm of film per bag).
    pub pitch: f64,
    /// Acceleration and deceleration limit [master units/s^2].
    pub acceleration: f64,
    /// Jerk limit [master units/s^3]; left out: acceleration-limited ramps.
    #[serde(default)]
    pub jerk: Option<f64>,
    /// Deceleration of a quick stop [master units/s^2]; default: `acceleration`.
    #[serde(default)]
    pub quick_stop_deceleration: Option<f64>,
    /// The highest rate the PLC may set [products/min].
    pub max_ppm: f64,
}

/// `[bus.master]`: the gateway's own heartbeat on the bus, and how each node is told to watch it
/// (see the `supervision` module: 1016h, the RPDO deadline 1400h sub 5, 6007h).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MasterFile {
    /// The gateway's node id on this bus (heartbeat COB-ID 700h + it); no node may use it.
    #[serde(default = "default_master_node_id")]
    pub node_id: u8,
    /// Period of the gateway's heartbeat [ms]; 0: none (and no 1016h entry in the nodes).
    #[serde(default = "default_master_heartbeat_ms")]
    pub heartbeat_ms: u16,
    /// Consumer time written into each node's 1016h [ms]; default 3 heartbeat periods.
    #[serde(default)]
    pub consumer_timeout_ms: Option<u16>,
    /// Deadline of each drive's torque RPDO (1400h sub 5) [ms]; 0: not monitored. Default: 10
    /// cycles (at least 1 ms) on a `socketcan` bus, 0 on a `sim` bus (its in-process drives
    /// stop with the gateway).
    #[serde(default)]
    pub rpdo_deadline_ms: Option<u16>,
}

impl Default for MasterFile {
    fn default() -> Self {
        Self {
            node_id: default_master_node_id(),
            heartbeat_ms: default_master_heartbeat_ms(),
            consumer_timeout_ms: None,
            rpdo_deadline_ms: None,
        }
    }
}

/// `[[bus.group]]`: two axes of the bus that are the joints of one arm, controlled together.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupFile {
    /// Name used in logs and the register map.
    pub name: String,
    /// Names of the two `[[bus.axis]]` of this bus that are joint 1 (shoulder) and joint 2
    /// (elbow). Their positions are joint angles (gear and encoder as for any axis).
    pub joints: Vec<String>,
    /// `ct_rbf` (computed torque plus the RBF network) or `ct` (computed torque alone).
    #[serde(default = "default_group_controller")]
    pub controller: String,
    #[serde(default)]
    pub model: ArmModelFile,
    #[serde(default)]
    pub tuning: ArmTuningFile,
}

/// `[bus.group.model]`: the controller's model of the arm (M0, C0, G0), as identified.
/// `M = [v + q01 + 2 q02 cos q2, q01 + q02 cos q2; q01 + q02 cos q2, q01]`,
/// `G = [g1 g cos q1 + g2 g cos(q1 + q2); g2 g cos(q1 + q2)]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmModelFile {
    #[serde(default = "default_arm_v")]
    pub v_kg_m2: f64,
    #[serde(default = "default_arm_q01")]
    pub q01_kg_m2: f64,
    #[serde(default = "default_arm_q02")]
    pub q02_kg_m2: f64,
    #[serde(default = "default_arm_g1")]
    pub g1_kg_m: f64,
    #[serde(default = "default_arm_g2")]
    pub g2_kg_m: f64,
    #[serde(default = "default_arm_gravity")]
    pub gravity_m_s2: f64,
}

impl Default for ArmModelFile {
    fn default() -> Self {
        Self {
            v_kg_m2: default_arm_v(),
            q01_kg_m2: default_arm_q01(),
            q02_kg_m2: default_arm_q02(),
            g1_kg_m: default_arm_g1(),
            g2_kg_m: default_arm_g2(),
            gravity_m_s2: default_arm_gravity(),
        }
    }
}

/// `[bus.group.tuning]`
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmTuningFile {
    /// Position gain kp of the error dynamics `e'' + kv e' + kp e = 0` [1/s^2].
    #[serde(default = "default_arm_kp")]
    pub kp_per_s2: f64,
    /// Velocity gain kv [1/s].
    #[serde(default = "default_arm_kv")]
    pub kv_per_s: f64,
    /// Q of the Lyapunov equation `A^T P + P A = -Q I` that shapes the weight law.
    #[serde(default = "default_arm_q_lyap")]
    pub lyapunov_q: f64,
    /// Learning rate gamma_w of the RBF weights.
    #[serde(default = "default_arm_gamma_w")]
    pub learning_rate: f64,
    /// Leak sigma of the weights (sigma-modification) [1/s].
    #[serde(default = "default_arm_sigma")]
    pub weight_leak_per_s: f64,
}

impl Default for ArmTuningFile {
    fn default() -> Self {
        Self {
            kp_per_s2: default_arm_kp(),
            kv_per_s: default_arm_kv(),
            lyapunov_q: default_arm_q_lyap(),
            learning_rate: default_arm_gamma_w(),
            weight_leak_per_s: default_arm_sigma(),
        }
    }
}

/// `[[bus.heater]]`: an analog I/O node on a heater (CiA 401 style: temperature in 6401h sub 1,
/// 0.1 degC; power in 6411h sub 1, 0.01 %), with its temperature loop run by the gateway.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeaterFile {
    /// Name used in logs and the register map.
    pub name: String,
    /// CANopen node id, 1 to 127, unique on its bus.
    pub node_id: u8,
    /// `fuzzy_nn_pid` (the self-tuning fuzzy-neural PID) or `pid` (the fixed SIMC PI).
    #[serde(default = "default_heater_controller")]
    pub controller: String,
    /// Loop period [ms]: a whole number of bus cycles, at most 240 (the node's TPDO is sent
    /// every that many SYNCs, CiA 301 transmission type 1 to 240).
    #[serde(default = "default_heater_period_ms")]
    pub period_ms: u32,
    /// Plant seconds per real second: 1 on a real line; a simulator may run the jaw faster
    /// (vcan-sim's heater `time_scale` must then be the same).
    #[serde(default = "default_time_scale")]
    pub time_scale: f64,
    /// Expected identity (object 0x1018); checked at boot when given.
    #[serde(default)]
    pub identity: Option<IdentityFile>,
    /// Highest setpoint the PLC may write [degC].
    #[serde(default = "default_setpoint_max_c")]
    pub setpoint_max_c: f64,
    /// Above this the heater is switched off and the over-temperature alarm is raised [degC].
    #[serde(default = "default_over_temperature_c")]
    pub over_temperature_c: f64,
    /// Readings outside this range are a sensor fault [degC].
    #[serde(default = "default_sensor_min_c")]
    pub sensor_min_c: f64,
    #[serde(default = "default_sensor_max_c")]
    pub sensor_max_c: f64,
    #[serde(default)]
    pub model: HeaterModelFile,
    /// Run the node even if it lacks the objects that switch its output off when the gateway
    /// stops (1016h, 6443h, 6444h): a visible choice, logged at every boot.
    #[serde(default)]
    pub allow_unsupervised: bool,
}

/// `[bus.heater.model]`: the jaw's first-order-plus-dead-time model, which both controllers
/// are tuned from (SIMC) and the self-tuning PID uses as its sensitivity model.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeaterModelFile {
    /// Static gain [K per % power].
    #[serde(default = "default_heater_gain")]
    pub gain_k_per_pct: f64,
    /// Time constant [s].
    #[serde(default = "default_heater_tau")]
    pub time_constant_s: f64,
    /// Dead time [s].
    #[serde(default = "default_heater_dead_time")]
    pub dead_time_s: f64,
    /// Ambient temperature [degC].
    #[serde(default = "default_ambient_c")]
    pub ambient_c: f64,
}

impl Default for HeaterModelFile {
    fn default() -> Self {
        Self {
            gain_k_per_pct: default_heater_gain(),
            time_constant_s: default_heater_tau(),
            dead_time_s: default_heater_dead_time(),
            ambient_c: default_ambient_c(),
        }
    }
}

/// `[[bus.axis]]`
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisFile {
    /// Name used in logs and the register map.
    pub name: String,
    /// CANopen node id, 1 to 127, unique on its bus.
    pub node_id: u8,
    /// Position controller: `ii` (adaptive friction compensation), `pid_ff` (PID plus static
    /// friction feedforward) or `pid`.
    #[serde(default = "default_controller")]
    pub controller: String,
    /// Who closes the position loop: `cst` (linegate's controller, cyclic synchronous
    /// torque), `csp` (the drive, from the interpolated position) or `csv` (the drive's
    /// velocity loop, from the interpolated velocity and linegate's position correction).
    #[serde(default = "default_drive_mode")]
    pub mode: String,
    /// Expected identity (object 0x1018); checked at boot when given.
    #[serde(default)]
    pub identity: Option<IdentityFile>,
    #[serde(default)]
    pub scaling: ScalingFile,
    /// The master the PLC may gear or cam this axis to: a `[[bus.virtual_master]]` of this
    /// bus, or another axis of it (its user units are then the master units); the axis must
    /// then be endless or modulo. None: no gearing.
    #[serde(default)]
    pub master: Option<String>,
    /// With an axis as `master`: follow its `setpoint` (the reference linegate gives it:
    /// smooth, no encoder noise; its actual position while it is disabled) or its `actual`
    /// position and velocity (a master moved by the process, the drive's own loop or a hand).
    #[serde(default)]
    pub master_source: Option<String>,
    /// The cam tables (`[[cam]]` names) the PLC may run this axis on against its master, by
    /// their index in this list (`cam_table`); needs `master`.
    #[serde(default)]
    pub cams: Vec<String>,
    #[serde(default)]
    pub limits: LimitsFile,
    #[serde(default)]
    pub model: ModelFile,
    #[serde(default)]
    pub friction: FrictionFile,
    #[serde(default)]
    pub tuning: TuningFile,
    /// What the drive does when it loses the gateway (6007h): `quick_stop` (3), `fault` (1) or
    /// `disable_voltage` (2).
    #[serde(default = "default_comm_error_reaction")]
    pub comm_error_reaction: String,
    /// Run the drive even if it lacks the objects that stop it when the gateway stops (1016h or
    /// the RPDO deadline, and 6007h): a visible choice, logged at every boot.
    #[serde(default)]
    pub allow_unsupervised: bool,
    #[serde(default)]
    pub settling: SettlingFile,
    #[serde(default)]
    pub condition: ConditionFile,
    /// The drive's EDS or DCF (relative to the configuration file's directory): `linegate
    /// check` and `linegate run` verify against it that the drive can take the boot's writes
    /// and PDO mappings. No file: nothing is checked before the bus.
    #[serde(default)]
    pub eds: Option<String>,
    /// Objects written to the drive at boot, in this order, after the DCF's (see
    /// [`crate::parameters`]): `{ index = 0x6065, sub = 0, type = "u32", value = 65536 }`.
    #[serde(default)]
    pub parameters: Vec<ParameterFile>,
    /// A DCF (relative to the configuration file's directory) whose `ParameterValue` entries
    /// are written at boot, before `parameters` (see [`crate::parameters`] for what is skipped).
    #[serde(default)]
    pub dcf: Option<String>,
    /// After the parameters are read back, store them in the drive (1010h sub 1 = "save").
    #[serde(default)]
    pub store_parameters: bool,
    /// The drive's homing (CiA 402 homing mode 6), started by the PLC's `home` bit; none:
    /// the axis has no homing and its position is the drive's from power-up.
    #[serde(default)]
    pub homing: Option<HomingFile>,
    /// Print-mark registration of a film axis (`[bus.axis.registration]`): the drive's touch
    /// probe 1 (60B8h) latches the axis' position at each print mark and the gateway shifts
    /// the axis' phase against its master so that the marks stay where the product expects
    /// them. Needs a `[[bus.virtual_master]]` as `master` (its pitch is the product).
    #[serde(default)]
    pub registration: Option<RegistrationFile>,
}

/// `[bus.axis.registration]`, in master units (the virtual master's `unit`), each within the
/// product (`0` to below the master's `pitch`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegistrationFile {
    /// Where in the product the photo eye should see the mark (default 0).
    #[serde(default)]
    pub expected: f64,
    /// Marks farther than this from `expected` are ignored (a speck, a splice); above 0 and
    /// below half the pitch (default 20).
    #[serde(default = "default_registration_window")]
    pub window: f64,
    /// Where in the product a correction may start: the zone outside the seal, from
    /// `correct_from` to `correct_to` (wrapping past the pitch if `correct_to` is the smaller).
    pub correct_from: f64,
    pub correct_to: f64,
    /// The master distance over which a correction is applied as a phase shift (default 40,
    /// above 0 and at most the pitch).
    #[serde(default = "default_registration_distance")]
    pub phase_distance: f64,
    /// Fraction of each mark's error corrected (above 0, at most 1; default 1).
    #[serde(default = "default_registration_gain")]
    pub gain: f64,
    /// Marks missed in a row that raise the alarm (at least 1; default 3).
    #[serde(default = "default_registration_missed")]
    pub missed_alarm: u32,
}

fn default_registration_window() -> f64 {
    20.0
}
fn default_registration_distance() -> f64 {
    40.0
}
fn default_registration_gain() -> f64 {
    1.0
}
fn default_registration_missed() -> u32 {
    3
}

/// `[bus.axis.homing]`: the drive's own homing method, load side.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomingFile {
    /// The CiA 402 homing method (6098h): 1..=37 (for example 1 negative limit switch and
    /// index pulse, 17 negative limit switch, 33/34 index pulse, 37 the current position), or
    /// a negative manufacturer method.
    pub method: i8,
    /// Speed while searching for the switch (6099h sub 1) [rad/s].
    #[serde(default = "default_homing_search")]
    pub search_velocity_rad_s: f64,
    /// Speed while searching for the zero: the switch edge or the index pulse (6099h sub 2)
    /// [rad/s].
    #[serde(default = "default_homing_zero")]
    pub zero_velocity_rad_s: f64,
    /// Homing acceleration (609Ah) [rad/s^2].
    #[serde(default = "default_homing_acceleration")]
    pub acceleration_rad_s2: f64,
    /// Home offset (607Ch) [rad]: the position the drive reports at the home it found.
    #[serde(default)]
    pub offset_rad: f64,
    /// Moves and gear-ins the PLC starts are ignored until the axis is homed (jog is not).
    #[serde(default = "default_true")]
    pub required: bool,
    /// The drive must report homing attained within this [s], or the axis faults (0xFF0B).
    #[serde(default = "default_homing_timeout")]
    pub timeout_s: f64,
}

fn default_homing_search() -> f64 {
    1.0
}
fn default_homing_zero() -> f64 {
    0.2
}
fn default_homing_acceleration() -> f64 {
    10.0
}
fn default_homing_timeout() -> f64 {
    60.0
}

/// One `parameters` entry: an object, its CiA 309-3 type name and its value.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParameterFile {
    pub index: u16,
    #[serde(default)]
    pub sub: u8,
    /// `b`, `i8` `i16` `i32` `i64`, `u8` `u16` `u32` `u64`, `r32` `r64`, `vs`, `os`, `d`.
    #[serde(rename = "type")]
    pub data_type: String,
    /// An integer, a float (r32, r64), `true`/`false` (b) or a string (vs; hexadecimal bytes
    /// for os and d); checked against the type when the file is loaded.
    pub value: toml::Value,
    /// Read the object back after the writes and compare (off for a write-only object).
    #[serde(default = "default_true")]
    pub readback: bool,
}

/// `identity = { vendor_id = ..., product_code = ... }`
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentityFile {
    pub vendor_id: u32,
    #[serde(default)]
    pub product_code: Option<u32>,
    #[serde(default)]
    pub revision: Option<u32>,
}

/// `[bus.axis.scaling]`: how drive units map to the load.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScalingFile {
    /// Encoder counts per motor revolution (object 0x6064 counts).
    #[serde(default = "default_counts_per_rev")]
    pub encoder_counts_per_rev: u32,
    /// Motor revolutions per load revolution.
    #[serde(default = "default_gear_ratio")]
    pub gear_ratio: f64,
    /// Motor rated torque [N m] (object 0x6076; target torque 0x6071 is in thousandths of it).
    #[serde(default = "default_rated_torque_nm")]
    pub rated_torque_nm: f64,
    /// User units per load revolution, as the PLC sees positions (360 for degrees, the belt
    /// pitch length in mm for a conveyor...).
    #[serde(default = "default_user_units_per_rev")]
    pub user_units_per_rev: f64,
    /// Name of the user unit, for the register map.
    #[serde(default = "default_user_unit")]
    pub user_unit: String,
}

impl Default for ScalingFile {
    fn default() -> Self {
        Self {
            encoder_counts_per_rev: default_counts_per_rev(),
            gear_ratio: default_gear_ratio(),
            rated_torque_nm: default_rated_torque_nm(),
            user_units_per_rev: default_user_units_per_rev(),
            user_unit: default_user_unit(),
        }
    }
}

/// `[bus.axis.limits]`, load side.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsFile {
    /// Largest torque the controller commands [N m].
    #[serde(default = "default_torque_limit_nm")]
    pub torque_nm: f64,
    /// Largest velocity a move may ask for [rad/s].
    #[serde(default = "default_velocity_limit")]
    pub velocity_rad_s: f64,
    /// Largest acceleration a move may ask for [rad/s^2].
    #[serde(default = "default_acceleration_limit")]
    pub acceleration_rad_s2: f64,
    /// Largest jerk a move may ask for [rad/s^3].
    #[serde(default = "default_jerk_limit")]
    pub jerk_rad_s3: f64,
    /// Software position limits [rad] (default -100 and 100; not given on an endless axis).
    #[serde(default)]
    pub soft_min_rad: Option<f64>,
    #[serde(default)]
    pub soft_max_rad: Option<f64>,
    /// An endless axis (a rotary knife or jaw that turns one way for hours): no software
    /// position limits. Its drive's 32-bit position wraps after 2^31 counts; the gateway
    /// unwraps it.
    #[serde(default)]
    pub endless: bool,
    /// A modulo axis (PLCopen's term): endless, and its position is seen by the PLC within
    /// `[0, modulo)` user units with a turn count; a move's target is in that range and goes
    /// the shortest way, forwards or backwards (the axis' `move_direction`).
    #[serde(default)]
    pub modulo: Option<f64>,
    /// Following error that faults the axis [rad].
    #[serde(default = "default_following_error_rad")]
    pub following_error_rad: f64,
}

impl Default for LimitsFile {
    fn default() -> Self {
        Self {
            torque_nm: default_torque_limit_nm(),
            velocity_rad_s: default_velocity_limit(),
            acceleration_rad_s2: default_acceleration_limit(),
            jerk_rad_s3: default_jerk_limit(),
            soft_min_rad: None,
            soft_max_rad: None,
            endless: false,
            modulo: None,
            following_error_rad: default_following_error_rad(),
        }
    }
}

/// `[bus.axis.model]`: the nominal rigid-body model, load side.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    /// Inertia seen at the load [kg m^2].
    #[serde(default = "default_inertia")]
    pub inertia_kg_m2: f64,
    /// Viscous damping [N m s/rad].
    #[serde(default = "default_damping")]
    pub damping_nm_s_rad: f64,
}

impl Default for ModelFile {
    fn default() -> Self {
        Self {
            inertia_kg_m2: default_inertia(),
            damping_nm_s_rad: default_damping(),
        }
    }
}

/// `[bus.axis.friction]`: nominal LuGre parameters (the controller's starting point; the
/// adaptive law estimates sigma0, sigma1, sigma2 online).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionFile {
    /// Coulomb friction Fc [N m].
    #[serde(default = "default_coulomb")]
    pub coulomb_nm: f64,
    /// Static (breakaway) friction Fs [N m], at least Fc.
    #[serde(default = "default_static")]
    pub static_nm: f64,
    /// Stribeck velocity vs [rad/s].
    #[serde(default = "default_stribeck")]
    pub stribeck_rad_s: f64,
    /// Bristle stiffness sigma0 [N m/rad].
    #[serde(default = "default_sigma0")]
    pub sigma0_nm_rad: f64,
    /// Bristle damping sigma1 [N m s/rad].
    #[serde(default = "default_sigma1")]
    pub sigma1_nm_s_rad: f64,
    /// Viscous friction sigma2 [N m s/rad].
    #[serde(default = "default_sigma2")]
    pub sigma2_nm_s_rad: f64,
}

impl Default for FrictionFile {
    fn default() -> Self {
        Self {
            coulomb_nm: default_coulomb(),
            static_nm: default_static(),
            stribeck_rad_s: default_stribeck(),
            sigma0_nm_rad: default_sigma0(),
            sigma1_nm_s_rad: default_sigma1(),
            sigma2_nm_s_rad: default_sigma2(),
        }
    }
}

/// `[bus.axis.tuning]`
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TuningFile {
    /// Closed-loop bandwidth wn [rad/s] (lambda = c = wn for `ii`; kp = J wn^2, kd = 2 J wn for PID).
    #[serde(default = "default_bandwidth")]
    pub bandwidth_rad_s: f64,
    /// Adaptation gain gamma of `ii` (gamma / J = 50/s at the default inertia: the tuned rate).
    #[serde(default = "default_gamma")]
    pub adaptation_gamma: f64,
    /// Weight k1 of the bristle-stiffness estimate in `ii` (Gamma = diag(k1, 1, 1)).
    #[serde(default = "default_k1")]
    pub adaptation_k1: f64,
    /// Integral rate of `pid` and `pid_ff` [1/s].
    #[serde(default = "default_integral_rate")]
    pub integral_rate_per_s: f64,
    /// Integral rate of `ii` [1/s]: removes the offset a sticking axis leaves in a dwell.
    #[serde(default = "default_ii_integral_rate")]
    pub ii_integral_rate_per_s: f64,
}

impl Default for TuningFile {
    fn default() -> Self {
        Self {
            bandwidth_rad_s: default_bandwidth(),
            adaptation_gamma: default_gamma(),
            adaptation_k1: default_k1(),
            integral_rate_per_s: default_integral_rate(),
            ii_integral_rate_per_s: default_ii_integral_rate(),
        }
    }
}

/// `[bus.axis.settling]`: when the axis is "in position" and "at standstill" (CiA 402 position
/// window 6067h and its time 6068h; PLCopen standstill), load side.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SettlingFile {
    /// Largest |actual - target| that is "in position" [rad].
    #[serde(default = "default_position_window_rad")]
    pub position_window_rad: f64,
    /// How long the axis must stay in the window (and below the standstill velocity) before
    /// the status says so [ms].
    #[serde(default = "default_position_window_ms")]
    pub position_window_ms: u32,
    /// Largest |velocity actual| that is "at standstill" [rad/s].
    #[serde(default = "default_standstill_velocity_rad_s")]
    pub standstill_velocity_rad_s: f64,
}

impl Default for SettlingFile {
    fn default() -> Self {
        Self {
            position_window_rad: default_position_window_rad(),
            position_window_ms: default_position_window_ms(),
            standstill_velocity_rad_s: default_standstill_velocity_rad_s(),
        }
    }
}

/// `[bus.axis.condition]`: condition monitoring from the torque the axis needs to slide (see
/// `control::condition`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConditionFile {
    /// Watch this axis' friction at all.
    #[serde(default = "default_true")]
    pub enabled: bool,
    /// Steady sliding time each comparison is made over [s].
    #[serde(default = "default_condition_window_s")]
    pub window_s: f64,
    /// Steady sliding time a baseline is learnt over [s].
    #[serde(default = "default_condition_window_s")]
    pub learn_s: f64,
    /// Drift of the sliding level (either way) that raises the warning [% of the baseline].
    #[serde(default = "default_condition_warn_pct")]
    pub warn_pct: f64,
    /// Drift that raises the alarm [%].
    #[serde(default = "default_condition_alarm_pct")]
    pub alarm_pct: f64,
    /// How far below its threshold the drift must fall to clear it [% points].
    #[serde(default = "default_condition_hysteresis_pct")]
    pub hysteresis_pct: f64,
    /// Slowest reference speed counted as sliding [rad/s].
    #[serde(default = "default_condition_min_speed")]
    pub min_speed_rad_s: f64,
    /// Largest reference acceleration counted as steady [rad/s^2].
    #[serde(default = "default_condition_steady_accel")]
    pub steady_accel_rad_s2: f64,
}

impl Default for ConditionFile {
    fn default() -> Self {
        Self {
            enabled: true,
            window_s: default_condition_window_s(),
            learn_s: default_condition_window_s(),
            warn_pct: default_condition_warn_pct(),
            alarm_pct: default_condition_alarm_pct(),
            hysteresis_pct: default_condition_hysteresis_pct(),
            min_speed_rad_s: default_condition_min_speed(),
            steady_accel_rad_s2: default_condition_steady_accel(),
        }
    }
}

fn default_condition_window_s() -> f64 {
    control::condition::MonitorConfig::default().window_s
}
fn default_condition_warn_pct() -> f64 {
    control::condition::MonitorConfig::default().warn_pct
}
fn default_condition_alarm_pct() -> f64 {
    control::condition::MonitorConfig::default().alarm_pct
}
fn default_condition_hysteresis_pct() -> f64 {
    control::condition::MonitorConfig::default().hysteresis_pct
}
fn default_condition_min_speed() -> f64 {
    control::condition::MonitorConfig::default().min_speed_rad_s
}
fn default_condition_steady_accel() -> f64 {
    control::condition::MonitorConfig::default().steady_accel_radps2
}

/// 0.05 deg: about 18 counts of the default 2^17-count encoder.
pub fn default_position_window_rad() -> f64 {
    0.05_f64.to_radians()
}
pub fn default_position_window_ms() -> u32 {
    10
}
/// 1 deg/s.
pub fn default_standstill_velocity_rad_s() -> f64 {
    1.0_f64.to_radians()
}

fn default_true() -> bool {
    true
}
pub fn default_gateway_name() -> String {
    "linegate".into()
}
pub fn default_status_interval_s() -> f64 {
    1.0
}
pub fn default_modbus_listen() -> String {
    "127.0.0.1:5502".into()
}
pub fn default_max_connections() -> usize {
    8
}
pub fn default_watchdog_timeout_ms() -> u64 {
    crate::watchdog::DEFAULT_TIMEOUT_MS
}
pub fn default_word_order() -> String {
    "high_first".into()
}
pub fn default_idle_timeout_s() -> u64 {
    60
}
pub fn default_frame_timeout_ms() -> u64 {
    2000
}
pub fn default_keepalive_idle_s() -> u64 {
    10
}
pub fn default_keepalive_interval_s() -> u64 {
    5
}
pub fn default_keepalive_count() -> u32 {
    3
}
pub fn default_reserved_connections() -> usize {
    2
}
pub fn default_tls_listen() -> String {
    "0.0.0.0:802".into()
}
pub fn default_tls_handshake_timeout_ms() -> u64 {
    3000
}

pub fn default_sync_producer() -> String {
    "auto".into()
}

pub fn default_pdo_layout() -> String {
    "auto".into()
}

pub fn default_bus_kind() -> String {
    "socketcan".into()
}
pub fn default_bitrate() -> u32 {
    1_000_000
}
pub fn default_cycle_us() -> u32 {
    1000
}
pub fn default_boot_timeout_ms() -> u64 {
    2000
}
pub fn default_sdo_timeout_ms() -> u64 {
    100
}
pub fn default_retries() -> u32 {
    2
}
pub fn default_heartbeat_ms() -> u16 {
    100
}
pub fn default_heartbeat_timeout_ms() -> u16 {
    300
}
pub fn default_master_node_id() -> u8 {
    127
}
pub fn default_master_heartbeat_ms() -> u16 {
    100
}
pub fn default_comm_error_reaction() -> String {
    "quick_stop".into()
}
pub fn default_max_missing_tpdos() -> u32 {
    3
}
pub fn default_controller() -> String {
    "ii".into()
}
pub fn default_counts_per_rev() -> u32 {
    1 << 17
}
pub fn default_gear_ratio() -> f64 {
    1.0
}
pub fn default_rated_torque_nm() -> f64 {
    2.0
}
pub fn default_user_units_per_rev() -> f64 {
    360.0
}
pub fn default_user_unit() -> String {
    "deg".into()
}
pub fn default_torque_limit_nm() -> f64 {
    6.0
}
pub fn default_velocity_limit() -> f64 {
    20.0
}
pub fn default_acceleration_limit() -> f64 {
    200.0
}
pub fn default_jerk_limit() -> f64 {
    5000.0
}
pub fn default_soft_min_rad() -> f64 {
    -100.0
}
pub fn default_soft_max_rad() -> f64 {
    100.0
}
pub fn default_following_error_rad() -> f64 {
    0.2
}
pub fn default_inertia() -> f64 {
    0.01
}
pub fn default_damping() -> f64 {
    0.005
}
pub fn default_coulomb() -> f64 {
    0.30
}
pub fn default_static() -> f64 {
    0.45
}
pub fn default_stribeck() -> f64 {
    0.02
}
pub fn default_sigma0() -> f64 {
    300.0
}
pub fn default_sigma1() -> f64 {
    1.5
}
pub fn default_sigma2() -> f64 {
    0.02
}
pub fn default_bandwidth() -> f64 {
    30.0
}
pub fn default_gamma() -> f64 {
    0.5
}
pub fn default_k1() -> f64 {
    3.0e5
}
pub fn default_integral_rate() -> f64 {
    50.0
}
pub fn default_ii_integral_rate() -> f64 {
    10.0
}
pub fn default_group_controller() -> String {
    "ct_rbf".into()
}
pub fn default_arm_v() -> f64 {
    13.33
}
pub fn default_arm_q01() -> f64 {
    8.98
}
pub fn default_arm_q02() -> f64 {
    8.75
}
pub fn default_arm_g1() -> f64 {
    15.0
}
pub fn default_arm_g2() -> f64 {
    8.75
}
pub fn default_arm_gravity() -> f64 {
    9.8
}
pub fn default_arm_kp() -> f64 {
    9.0
}
pub fn default_arm_kv() -> f64 {
    6.0
}
pub fn default_arm_q_lyap() -> f64 {
    50.0
}
pub fn default_arm_gamma_w() -> f64 {
    20.0
}
pub fn default_arm_sigma() -> f64 {
    0.002
}
pub fn default_master_unit() -> String {
    "mm".into()
}
pub fn default_heater_controller() -> String {
    "fuzzy_nn_pid".into()
}
pub fn default_heater_period_ms() -> u32 {
    100
}
pub fn default_time_scale() -> f64 {
    1.0
}
pub fn default_setpoint_max_c() -> f64 {
    220.0
}
pub fn default_over_temperature_c() -> f64 {
    240.0
}
pub fn default_sensor_min_c() -> f64 {
    -40.0
}
pub fn default_sensor_max_c() -> f64 {
    500.0
}
pub fn default_heater_gain() -> f64 {
    3.0
}
pub fn default_heater_tau() -> f64 {
    40.0
}
pub fn default_heater_dead_time() -> f64 {
    2.0
}
pub fn default_ambient_c() -> f64 {
    25.0
}
