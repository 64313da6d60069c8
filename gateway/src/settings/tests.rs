use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

use super::*;

const MINIMAL: &str = r#"
[[bus]]
name = "line"
interface = "vcan0"

[[bus.axis]]
name = "knife"
node_id = 1
"#;

fn load(text: &str) -> Result<Settings, SettingsError> {
    Settings::from_toml_str(text, "test.toml", Some(HashMap::new()))
}

fn refusal(text: &str) -> (String, String) {
    match load(text) {
        Err(SettingsError::Invalid { key, reason, .. }) => (key, reason),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

#[test]
fn a_minimal_file_yields_every_documented_default() {
    let s = load(MINIMAL).unwrap();
    assert_eq!(s.gateway_name, "linegate");
    assert_eq!(s.status_interval, Some(Duration::from_secs(1)));
    assert_eq!(s.realtime, crate::settings::Realtime::Auto(40));
    let m = s.modbus.as_ref().unwrap();
    assert_eq!(m.listen, "127.0.0.1:5502".parse().unwrap());
    assert_eq!(m.read_only_listen, None);
    assert_eq!(m.max_connections, 8);
    assert!(m.allow.is_empty());
    assert_eq!(m.word_order, WordOrder::HighFirst);
    assert_eq!(m.watchdog_timeout, Some(Duration::from_millis(500)));
    let b = &s.buses[0];
    assert_eq!(
        b.kind,
        BusKind::SocketCan {
            interface: "vcan0".into()
        }
    );
    assert_eq!(b.bitrate, 1_000_000);
    assert_eq!(b.cycle, Duration::from_millis(1));
    assert_eq!(b.sync_counter, None);
    assert!(b.sync_by_kernel, "SocketCAN: the kernel's SYNC by default");
    assert_eq!(b.pdo_layout, crate::settings::PdoLayout::PerAxis);
    assert_eq!(
        b.layout_choice,
        LayoutChoice::Auto("per_axis needs 29.5 %, under the 70 % at which check warns".into()),
        "pdo_layout = \"auto\" by default"
    );
    assert_eq!(b.boot_timeout, Duration::from_secs(2));
    assert_eq!(b.sdo_timeout, Duration::from_millis(100));
    assert_eq!(b.retries, 2);
    assert_eq!(b.heartbeat_period, Duration::from_millis(100));
    assert_eq!(b.heartbeat_timeout, Duration::from_millis(300));
    assert_eq!(b.max_missing_tpdos, 3);
    let m = b.master;
    assert_eq!(m.node_id, 127);
    assert_eq!(m.heartbeat, Some(Duration::from_millis(100)));
    assert_eq!(m.consumer_timeout, Some(Duration::from_millis(300)));
    assert_eq!(
        m.rpdo_deadline,
        Some(Duration::from_millis(10)),
        "10 cycles"
    );
    let a = &b.axes[0];
    assert_eq!(
        a.comm_error_reaction,
        crate::supervision::CommErrorReaction::QuickStop
    );
    assert!(!a.allow_unsupervised);
    assert_eq!(a.eds, None);
    assert_eq!(a.controller, ControllerKind::Ii);
    assert_eq!(a.identity, None);
    assert_eq!(a.encoder_counts_per_rev, 131_072);
    assert_eq!(a.gear_ratio, 1.0);
    assert_eq!(a.rated_torque_nm, 2.0);
    assert_eq!(a.user_units_per_rev, 360.0);
    assert_eq!(a.user_unit, "deg");
    assert_eq!(a.torque_limit_nm, 6.0);
    assert_eq!(a.velocity_limit_rad_s, 20.0);
    assert_eq!(a.acceleration_limit_rad_s2, 200.0);
    assert_eq!(a.jerk_limit_rad_s3, 5000.0);
    assert_eq!((a.soft_min_rad, a.soft_max_rad), (-100.0, 100.0));
    assert_eq!(a.following_error_rad, 0.2);
    assert_eq!(a.inertia_kg_m2, 0.01);
    assert_eq!(a.damping_nm_s_rad, 0.005);
    let f = a.friction;
    assert_eq!(
        (
            f.coulomb_nm,
            f.static_nm,
            f.stribeck_rad_s,
            f.sigma0_nm_rad,
            f.sigma1_nm_s_rad,
            f.sigma2_nm_s_rad
        ),
        (0.30, 0.45, 0.02, 300.0, 1.5, 0.02)
    );
    assert_eq!(a.bandwidth_rad_s, 30.0);
    assert_eq!(a.adaptation_gamma, 0.5);
    assert_eq!(a.adaptation_k1, 3.0e5);
    assert_eq!(a.integral_rate_per_s, 50.0);
    assert_eq!(a.ii_integral_rate_per_s, 10.0);
    assert_eq!(a.position_window_rad, 0.05_f64.to_radians());
    assert_eq!(a.position_window_time, Duration::from_millis(10));
    assert_eq!(a.standstill_velocity_rad_s, 1.0_f64.to_radians());
}

#[test]
fn unknown_keys_are_refused_by_name() {
    let text = MINIMAL.replace("node_id = 1", "node_id = 1\nnode = 2");
    let err = load(&text).unwrap_err().to_string();
    assert!(err.contains("unknown field `node`"), "{err}");
}

#[test]
fn broken_toml_names_the_line() {
    let err = load("[[bus]]\nname = \"x\"\ninterface = \n")
        .unwrap_err()
        .to_string();
    assert!(err.starts_with("test.toml: "), "{err}");
    assert!(err.contains("line 3"), "{err}");
}

#[test]
fn a_wrong_type_names_the_key() {
    let err = load(&MINIMAL.replace("node_id = 1", "node_id = \"one\""))
        .unwrap_err()
        .to_string();
    assert!(err.contains("node_id"), "{err}");
}

#[test]
fn node_ids_must_be_1_to_127_and_unique_per_bus() {
    let (key, reason) = refusal(&MINIMAL.replace("node_id = 1", "node_id = 0"));
    assert_eq!(key, "bus[0].axis[0].node_id");
    assert!(reason.contains("1 to 127"), "{reason}");
    let (key, _) = refusal(&MINIMAL.replace("node_id = 1", "node_id = 128"));
    assert_eq!(key, "bus[0].axis[0].node_id");
    let two = format!("{MINIMAL}\n[[bus.axis]]\nname = \"infeed\"\nnode_id = 1\n");
    let (key, reason) = refusal(&two);
    assert_eq!(key, "bus[0].axis[1].node_id");
    assert!(reason.contains("used by another axis"), "{reason}");
    // The same node id on another bus is fine.
    let other_bus = format!("{MINIMAL}\n[[bus]]\nname = \"line2\"\ninterface = \"vcan1\"\n[[bus.axis]]\nname = \"infeed\"\nnode_id = 1\n");
    assert_eq!(load(&other_bus).unwrap().buses.len(), 2);
}

#[test]
fn out_of_range_values_name_key_and_reason() {
    let cases = [
        (
            "node_id = 1",
            "node_id = 1\ncontroller = \"pd\"",
            "bus[0].axis[0].controller",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.tuning]\nbandwidth_rad_s = 500.0",
            "bus[0].axis[0].tuning.bandwidth_rad_s",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.tuning]\nadaptation_gamma = 0.0",
            "bus[0].axis[0].tuning.adaptation_gamma",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.limits]\ntorque_nm = -1.0",
            "bus[0].axis[0].limits.torque_nm",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.limits]\nsoft_min_rad = 5.0\nsoft_max_rad = 1.0",
            "bus[0].axis[0].limits.soft_max_rad",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.limits]\nendless = true\nsoft_max_rad = 1.0",
            "bus[0].axis[0].limits.soft_max_rad",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.limits]\nmodulo = 360.0\nsoft_min_rad = -1.0",
            "bus[0].axis[0].limits.soft_min_rad",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.limits]\nmodulo = 0.0",
            "bus[0].axis[0].limits.modulo",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.limits]\nmodulo = 3e6",
            "bus[0].axis[0].limits.modulo",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.friction]\nstatic_nm = 0.1",
            "bus[0].axis[0].friction.static_nm",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.model]\ninertia_kg_m2 = 0.0",
            "bus[0].axis[0].model.inertia_kg_m2",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.settling]\nposition_window_rad = 0.0",
            "bus[0].axis[0].settling.position_window_rad",
        ),
        (
            "node_id = 1",
            "node_id = 1\n[bus.axis.settling]\nposition_window_ms = 20000",
            "bus[0].axis[0].settling.position_window_ms",
        ),
        (
            // 6 N m of a 0.1 N m motor is 60000 thousandths: more than 0x6071 carries.
            "node_id = 1",
            "node_id = 1\n[bus.axis.scaling]\nrated_torque_nm = 0.1",
            "bus[0].axis[0].limits.torque_nm",
        ),
        (
            // Below 0x6076's resolution (1 mN m), refused at its own key.
            "node_id = 1",
            "node_id = 1\n[bus.axis.scaling]\nrated_torque_nm = 0.0001",
            "bus[0].axis[0].scaling.rated_torque_nm",
        ),
        (
            "interface = \"vcan0\"",
            "interface = \"vcan0\"\nbitrate = 300000",
            "bus[0].bitrate",
        ),
        (
            "interface = \"vcan0\"",
            "interface = \"vcan0\"\ncycle_us = 100",
            "bus[0].cycle_us",
        ),
        (
            "interface = \"vcan0\"",
            "interface = \"vcan0\"\nsync_counter = 1",
            "bus[0].sync_counter",
        ),
        (
            "interface = \"vcan0\"",
            "interface = \"vcan0\"\nsync_producer = \"bcm\"",
            "bus[0].sync_producer",
        ),
        (
            "interface = \"vcan0\"",
            "interface = \"vcan0\"\nkind = \"sim\"\nsync_producer = \"kernel\"",
            "bus[0].sync_producer",
        ),
        (
            "interface = \"vcan0\"",
            "interface = \"vcan0\"\npdo_layout = \"dummy\"",
            "bus[0].pdo_layout",
        ),
        (
            "interface = \"vcan0\"",
            "interface = \"vcan0\"\nheartbeat_timeout_ms = 50",
            "bus[0].heartbeat_timeout_ms",
        ),
        (
            "interface = \"vcan0\"",
            "interface = \"vcan0\"\nkind = \"ethercat\"",
            "bus[0].kind",
        ),
        (
            "interface = \"vcan0\"",
            "interface = \"vcan0\"\nmax_missing_tpdos = 0",
            "bus[0].max_missing_tpdos",
        ),
        ("interface = \"vcan0\"", "", "bus[0].interface"),
    ];
    for (from, to, want) in cases {
        let (key, reason) = refusal(&MINIMAL.replacen(from, to, 1));
        assert_eq!(key, want, "{to}: {reason}");
        assert!(!reason.is_empty());
    }
}

#[test]
fn modbus_settings_are_checked() {
    let with = |extra: &str| format!("[modbus]\n{extra}\n{MINIMAL}");
    assert_eq!(refusal(&with("listen = \"localhost\"")).0, "modbus.listen");
    assert_eq!(
        refusal(&with("word_order = \"middle\"")).0,
        "modbus.word_order"
    );
    assert_eq!(
        refusal(&with("allow = [\"10.0.0.0/40\"]")).0,
        "modbus.allow[0]"
    );
    assert_eq!(
        refusal(&with("max_connections = 0")).0,
        "modbus.max_connections"
    );
    let s = load(&with(
        "allow = [\"10.1.0.0/16\", \"127.0.0.1\"]\nword_order = \"low_first\"",
    ))
    .unwrap();
    let m = s.modbus.unwrap();
    assert_eq!(m.word_order, WordOrder::LowFirst);
    assert!(m.allow[0].contains("10.1.200.3".parse().unwrap()));
    assert!(!m.allow[0].contains("10.2.0.1".parse().unwrap()));
    assert!(m.allow[1].contains("127.0.0.1".parse().unwrap()));
    assert!(load(&with("enabled = false")).unwrap().modbus.is_none());
}

#[test]
fn the_metrics_endpoint_is_off_unless_listen_is_set_and_is_checked() {
    assert_eq!(load(MINIMAL).unwrap().metrics_listen, None);
    assert_eq!(
        load(&format!("[metrics]\n{MINIMAL}"))
            .unwrap()
            .metrics_listen,
        None
    );
    let with = |extra: &str| format!("[metrics]\n{extra}\n{MINIMAL}");
    let s = load(&with("listen = \"127.0.0.1:9464\"")).unwrap();
    assert_eq!(s.metrics_listen, Some("127.0.0.1:9464".parse().unwrap()));
    let (key, reason) = refusal(&with("listen = \"localhost:9464\""));
    assert_eq!(key, "metrics.listen");
    assert!(reason.contains("not an address:port"), "{reason}");
    // The Modbus listener's port (default 127.0.0.1:5502), also through the wildcard address.
    for clash in ["127.0.0.1:5502", "0.0.0.0:5502"] {
        let (key, reason) = refusal(&with(&format!("listen = \"{clash}\"")));
        assert_eq!(key, "metrics.listen", "{clash}");
        assert!(reason.contains("Modbus"), "{reason}");
    }
    // Ephemeral ports never clash; nor does Modbus' port once Modbus is off.
    assert!(load(&with("listen = \"127.0.0.1:0\"")).is_ok());
    let off =
        format!("[modbus]\nenabled = false\n[metrics]\nlisten = \"127.0.0.1:5502\"\n{MINIMAL}");
    assert!(load(&off).unwrap().metrics_listen.is_some());
    // Strict typing, unknown keys refused by name, and the environment override.
    match load(&with("listen = 9464")) {
        Err(SettingsError::Load { message, .. }) => {
            assert!(message.contains("metrics.listen"), "{message}")
        }
        other => panic!("{other:?}"),
    }
    match load(&with("port = 9464")) {
        Err(SettingsError::Load { message, .. }) => assert!(message.contains("port"), "{message}"),
        other => panic!("{other:?}"),
    }
    let env = HashMap::from([(
        "LINEGATE__METRICS__LISTEN".to_string(),
        "0.0.0.0:9464".to_string(),
    )]);
    let s = Settings::from_toml_str(MINIMAL, "test.toml", Some(env)).unwrap();
    assert_eq!(s.metrics_listen, Some("0.0.0.0:9464".parse().unwrap()));
}

#[test]
fn the_sparkplug_edge_node_is_off_unless_a_broker_is_set_and_is_checked() {
    assert_eq!(load(MINIMAL).unwrap().sparkplug, None);
    let with = |extra: &str| format!("[sparkplug]\n{extra}\n{MINIMAL}");
    assert_eq!(load(&with("group_id = \"hall\"")).unwrap().sparkplug, None);
    let s = load(&with("broker = \"mqtt://10.1.2.3\"")).unwrap();
    let sp = s.sparkplug.unwrap();
    assert_eq!((sp.host.as_str(), sp.port), ("10.1.2.3", 1883));
    assert_eq!(
        (sp.group_id.as_str(), sp.edge_node_id.as_str()),
        ("linegate", "linegate"),
        "the edge node is the gateway's name by default"
    );
    assert_eq!(sp.client_id, "linegate-linegate-linegate");
    assert_eq!(sp.data_interval, Duration::from_millis(100));
    assert_eq!(sp.keep_alive, Duration::from_secs(10));
    assert_eq!(
        (sp.reconnect_min, sp.reconnect_max),
        (Duration::from_millis(500), Duration::from_secs(30))
    );
    assert_eq!(sp.deadbands, crate::sparkplug::Deadbands::default());
    assert!(sp.tls.is_none() && sp.credentials.is_none());
    for (url, host, port) in [
        ("mqtt://broker.plant:1884", "broker.plant", 1884),
        ("mqtt://[::1]:1885/", "::1", 1885),
        ("mqtt://[fd00::7]", "fd00::7", 1883),
    ] {
        let sp = load(&with(&format!("broker = \"{url}\"")))
            .unwrap()
            .sparkplug
            .unwrap();
        assert_eq!((sp.host.as_str(), sp.port), (host, port), "{url}");
    }
    let refused = [
        ("broker = \"tcp://10.1.2.3\"", "sparkplug.broker", "mqtt://"),
        ("broker = \"mqtt://10.1.2.3:0\"", "sparkplug.broker", "port"),
        (
            "broker = \"mqtt://10.1.2.3:99999\"",
            "sparkplug.broker",
            "port",
        ),
        ("broker = \"mqtt://:1883\"", "sparkplug.broker", "no host"),
        // mqtts:// needs the CA; TLS keys without mqtts:// are a mistake.
        ("broker = \"mqtts://10.1.2.3\"", "sparkplug.tls.ca", "PEM"),
        (
            "broker = \"mqtt://h\"\n[sparkplug.tls]\nca = \"ca.pem\"",
            "sparkplug.tls",
            "mqtts://",
        ),
        (
            "broker = \"mqtt://h\"\ngroup_id = \"hall/2\"",
            "sparkplug.group_id",
            "'/'",
        ),
        (
            "broker = \"mqtt://h\"\nedge_node_id = \"w#3\"",
            "sparkplug.edge_node_id",
            "'#'",
        ),
        (
            "broker = \"mqtt://h\"\ndata_interval_ms = 5",
            "sparkplug.data_interval_ms",
            "10 to 60000",
        ),
        (
            "broker = \"mqtt://h\"\nkeep_alive_s = 0",
            "sparkplug.keep_alive_s",
            "1 to 65535",
        ),
        (
            "broker = \"mqtt://h\"\nreconnect_min_ms = 2000\nreconnect_max_ms = 1000",
            "sparkplug.reconnect_max_ms",
            "2000 to",
        ),
        (
            "broker = \"mqtt://h\"\npassword_file = \"pw\"",
            "sparkplug.password_file",
            "username",
        ),
        (
            "broker = \"mqtt://h\"\nusername = \"u\"\npassword_file = \"/nonexistent/pw\"",
            "sparkplug.password_file",
            "/nonexistent/pw",
        ),
        (
            "broker = \"mqtt://h\"\n[sparkplug.deadband]\ntorque = -1.0",
            "sparkplug.deadband.torque",
            "0 (any change) or more",
        ),
        (
            "broker = \"mqtt://h\"\ncommands = [\"Condition/Relearn baseline\", \"Enabled\"]",
            "sparkplug.commands[1]",
            "not a command linegate takes",
        ),
    ];
    let sp = load(&with(
        "broker = \"mqtt://h\"\ncommands = [\"Condition/Relearn baseline\"]",
    ))
    .unwrap()
    .sparkplug
    .unwrap();
    assert!(sp.commands.relearn);
    for (extra, want_key, want) in refused {
        let (key, reason) = refusal(&with(extra));
        assert_eq!(key, want_key, "{extra}: {reason}");
        assert!(reason.contains(want), "{extra}: {reason}");
    }
    // The device ids: a unit's name that cannot be one, or two units with one id.
    let bad_name = MINIMAL.replace("name = \"knife\"", "name = \"knife/1\"");
    let (key, reason) = refusal(&format!("[sparkplug]\nbroker = \"mqtt://h\"\n{bad_name}"));
    assert_eq!(key, "bus[0].axis[0].name");
    assert!(reason.contains("Sparkplug device id"), "{reason}");
    let clash = MINIMAL.replace("name = \"knife\"", "name = \"bus_line\"");
    let (key, reason) = refusal(&format!("[sparkplug]\nbroker = \"mqtt://h\"\n{clash}"));
    assert_eq!(key, "bus[0].axis[0].name");
    assert!(reason.contains("another bus"), "{reason}");
    // Without Sparkplug such names are fine.
    assert!(load(&bad_name).is_ok());
    // The password is the file's first line.
    let dir = std::env::temp_dir().join(format!("linegate-sp-settings-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let pw = dir.join("pw");
    std::fs::write(&pw, "s3cret\nignored\n").unwrap();
    let sp = load(&with(&format!(
        "broker = \"mqtt://h\"\nusername = \"wrapper-3\"\npassword_file = \"{}\"",
        pw.display()
    )))
    .unwrap()
    .sparkplug
    .unwrap();
    assert_eq!(
        sp.credentials,
        Some(("wrapper-3".to_string(), "s3cret".to_string()))
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bus_plan_over_capacity_is_refused() {
    // 12 axes at 1 ms on a 1 Mbit/s bus need about 3 times what the bus has.
    let mut text = String::from("[[bus]]\nname = \"big\"\ninterface = \"vcan0\"\n");
    for i in 1..=12 {
        text.push_str(&format!("[[bus.axis]]\nname = \"a{i}\"\nnode_id = {i}\n"));
    }
    let (key, reason) = refusal(&text);
    assert_eq!(key, "bus[0].axis");
    assert!(reason.contains("of the bus"), "{reason}");
    // At a 5 ms cycle the same axes fit (about 69 %).
    let relaxed = text.replace(
        "interface = \"vcan0\"\n",
        "interface = \"vcan0\"\ncycle_us = 5000\n",
    );
    assert!(load(&relaxed).is_ok());
}

#[test]
fn environment_overrides_scalar_keys() {
    let env = HashMap::from([
        (
            "LINEGATE__MODBUS__LISTEN".to_string(),
            "0.0.0.0:502".to_string(),
        ),
        (
            "LINEGATE__GATEWAY__NAME".to_string(),
            "wrapper-3".to_string(),
        ),
    ]);
    let s = Settings::from_toml_str(MINIMAL, "test.toml", Some(env)).unwrap();
    assert_eq!(s.modbus.unwrap().listen, "0.0.0.0:502".parse().unwrap());
    assert_eq!(s.gateway_name, "wrapper-3");
}

#[test]
fn scaling_helpers() {
    let s = load(&MINIMAL.replace(
        "node_id = 1",
        "node_id = 1\n[bus.axis.scaling]\ngear_ratio = 10.0\nrated_torque_nm = 0.64",
    ))
    .unwrap();
    let a = &s.buses[0].axes[0];
    // 6.4 N m at the load is 0.64 N m at the motor: the rated torque, 1000 thousandths.
    assert_eq!(a.torque_to_permille(6.4), 1000);
    assert_eq!(a.torque_to_permille(-3.2), -500);
    assert!((a.rad_per_count() - std::f64::consts::TAU / 1_310_720.0).abs() < 1e-18);
}

const CELL: &str = r#"
[[bus]]
name = "cell"
interface = "vcan0"
[[bus.axis]]
name = "shoulder"
node_id = 3
[[bus.axis]]
name = "elbow"
node_id = 4
[[bus.group]]
name = "arm"
joints = ["shoulder", "elbow"]
[[bus.heater]]
name = "jaw"
node_id = 10
"#;

#[test]
fn groups_and_heaters_get_their_documented_defaults() {
    let s = load(CELL).unwrap();
    let b = &s.buses[0];
    let g = &b.groups[0];
    assert_eq!(g.joints, [0, 1]);
    // A joint's torque is the group's computed torque, not the torque to slide.
    assert!(b.axes.iter().all(|a| a.condition.is_none()));
    assert_eq!(g.controller, GroupController::CtRbf);
    assert_eq!(g.model, control::arm::plant::ArmParams::default());
    assert_eq!((g.kp, g.kv, g.lyapunov_q), (9.0, 6.0, 50.0));
    assert_eq!((g.learning_rate, g.weight_leak), (20.0, 0.002));
    let h = &b.heaters[0];
    assert_eq!(h.controller, HeaterControllerKind::FuzzyNnPid);
    assert_eq!(h.period_cycles, 100);
    assert!((h.plant_period_s - 0.1).abs() < 1e-12);
    assert_eq!(h.time_scale, 1.0);
    assert_eq!((h.setpoint_max_c, h.over_temperature_c), (220.0, 240.0));
    assert_eq!((h.sensor_min_c, h.sensor_max_c), (-40.0, 500.0));
    assert_eq!(h.model, control::process::heater::HeaterParams::nominal());
}

#[test]
fn bad_groups_and_heaters_are_refused_with_their_key() {
    let cases = [
        (
            CELL.replace(
                r#"joints = ["shoulder", "elbow"]"#,
                r#"joints = ["shoulder", "wrist"]"#,
            ),
            "bus[0].group[0].joints",
            "\"wrist\" is not an axis of this bus",
        ),
        (
            CELL.replace(
                r#"joints = ["shoulder", "elbow"]"#,
                r#"joints = ["shoulder"]"#,
            ),
            "bus[0].group[0].joints",
            "exactly two",
        ),
        (
            CELL.replace(
                r#"joints = ["shoulder", "elbow"]"#,
                r#"joints = ["elbow", "elbow"]"#,
            ),
            "bus[0].group[0].joints",
            "already a joint",
        ),
        (
            CELL.replace("name = \"arm\"", "name = \"arm\"\ncontroller = \"pid\""),
            "bus[0].group[0].controller",
            "\"ct_rbf\" or \"ct\"",
        ),
        (
            CELL.replace("node_id = 10", "node_id = 4"),
            "bus[0].heater[0].node_id",
            "4 is used by another node",
        ),
        (
            CELL.replace("node_id = 10", "node_id = 10\nperiod_ms = 250"),
            "bus[0].heater[0].period_ms",
            "1 to 240",
        ),
        (
            CELL.replace("node_id = 10", "node_id = 10\ntime_scale = 0.5"),
            "bus[0].heater[0].time_scale",
            "between 1 and 1000",
        ),
        (
            CELL.replace("node_id = 10", "node_id = 10\nsetpoint_max_c = 260.0"),
            "bus[0].heater[0].setpoint_max_c",
            "below over_temperature_c",
        ),
        (
            CELL.replace(
                "node_id = 10",
                "node_id = 10\n[bus.heater.model]\ntime_constant_s = 0.0",
            ),
            "bus[0].heater[0].model.time_constant_s",
            "positive",
        ),
    ];
    for (text, key, reason) in cases {
        let (k, r) = refusal(&text);
        assert_eq!(k, key, "{r}");
        assert!(r.contains(reason), "{key}: {r}");
    }
}

#[test]
fn the_gateway_supervision_keys_are_checked() {
    let with_master = |m: &str| format!("{MINIMAL}\n[bus.master]\n{m}\n");
    for (m, want) in [
        ("node_id = 0", "bus[0].master.node_id"),
        ("node_id = 1", "bus[0].master.node_id"),
        ("heartbeat_ms = 20000", "bus[0].master.heartbeat_ms"),
        (
            "consumer_timeout_ms = 100",
            "bus[0].master.consumer_timeout_ms",
        ),
        (
            "heartbeat_ms = 0\nconsumer_timeout_ms = 300",
            "bus[0].master.consumer_timeout_ms",
        ),
        ("rpdo_deadline_ms = 1", "bus[0].master.rpdo_deadline_ms"),
        ("heartbeat_ms = 0\nrpdo_deadline_ms = 0", "bus[0].master"),
    ] {
        let (key, reason) = refusal(&with_master(m));
        assert_eq!(key, want, "{m}: {reason}");
    }
    let (key, reason) = refusal(&format!("{MINIMAL}comm_error_reaction = \"coast\"\n"));
    assert_eq!(key, "bus[0].axis[0].comm_error_reaction", "{reason}");
    // Off, as a visible choice on every node.
    let s = load(&format!(
        "{MINIMAL}allow_unsupervised = true\n[bus.master]\nheartbeat_ms = 0\nrpdo_deadline_ms = 0\n"
    ))
    .unwrap();
    let m = s.buses[0].master;
    assert_eq!(
        (m.heartbeat, m.consumer_timeout, m.rpdo_deadline),
        (None, None, None)
    );
    let s = load(&with_master("heartbeat_ms = 50\nrpdo_deadline_ms = 0")).unwrap();
    let m = s.buses[0].master;
    assert_eq!(m.consumer_timeout, Some(Duration::from_millis(150)));
    assert_eq!(m.rpdo_deadline, None);
    // An in-process bus gets no RPDO deadline by default (its drives stop with the gateway).
    let s =
        load("[[bus]]\nname = \"s\"\nkind = \"sim\"\n[[bus.axis]]\nname = \"a\"\nnode_id = 1\n")
            .unwrap();
    assert_eq!(s.buses[0].master.rpdo_deadline, None);
}

fn load_env(text: &str, env: &[(&str, &str)]) -> Result<Settings, SettingsError> {
    let env = env
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    Settings::from_toml_str(text, "test.toml", Some(env))
}

fn load_error(text: &str) -> String {
    load(text).unwrap_err().to_string()
}

#[test]
fn no_value_is_coerced_to_the_type_of_its_key() {
    let two = format!("{MINIMAL}\n[[bus.axis]]\nname = \"infeed\"\nnode_id = 2\n");
    for (value, found) in [
        ("1.5", "a float (1.5)"),
        ("true", "a boolean (true)"),
        ("\"7\"", "a string (\"7\")"),
        ("[2]", "an array"),
        ("{ id = 2 }", "a table"),
    ] {
        let err = load_error(&two.replace("node_id = 2", &format!("node_id = {value}")));
        assert_eq!(
            err,
            format!("test.toml: bus[0].axis[1].node_id: expected an integer, found {found}")
        );
    }
    let err = load_error(&MINIMAL.replace("node_id = 1", "node_id = 300"));
    assert_eq!(
        err,
        "test.toml: bus[0].axis[0].node_id: expected an integer from 0 to 255, found 300"
    );
    let err = load_error(&MINIMAL.replace("interface", "cycle_us = \"1000\"\ninterface"));
    assert_eq!(
        err,
        "test.toml: bus[0].cycle_us: expected an integer, found a string (\"1000\")"
    );
    let err = load_error(&format!("[modbus]\nenabled = \"yes\"\n{MINIMAL}"));
    assert_eq!(
        err,
        "test.toml: modbus.enabled: expected true or false, found a string (\"yes\")"
    );
    let err = load_error(&format!("[gateway]\nname = 7\n{MINIMAL}"));
    assert_eq!(
        err,
        "test.toml: gateway.name: expected a string, found an integer (7)"
    );
    let err = load_error(&format!("[gateway]\nstatus_interval_s = \"1\"\n{MINIMAL}"));
    assert_eq!(
        err,
        "test.toml: gateway.status_interval_s: expected a number, found a string (\"1\")"
    );
    let err = load_error(&MINIMAL.replace("node_id = 1", "node_id = 1\nlimits = \"fast\""));
    assert_eq!(
        err,
        "test.toml: bus[0].axis[0].limits: expected a table, found a string (\"fast\")"
    );
    let err = load_error(&format!("[modbus]\nallow = \"127.0.0.1\"\n{MINIMAL}"));
    assert!(
        err.starts_with("test.toml: modbus.allow: expected an array"),
        "{err}"
    );
    let err = load_error("[[bus]]\ninterface = \"vcan0\"\n");
    assert_eq!(err, "test.toml: bus[0]: missing field `name`");
    // An integer where a float belongs is that number.
    let s = load(&MINIMAL.replace(
        "node_id = 1",
        "node_id = 1\n[bus.axis.limits]\ntorque_nm = 5",
    ))
    .unwrap();
    assert_eq!(s.buses[0].axes[0].torque_limit_nm, 5.0);
}

#[test]
fn environment_values_are_parsed_by_the_type_of_their_key() {
    let s = load_env(
        MINIMAL,
        &[
            ("LINEGATE__GATEWAY__NAME", "123"),
            ("LINEGATE__GATEWAY__STATUS_INTERVAL_S", "2"),
            ("LINEGATE__MODBUS__MAX_CONNECTIONS", "4"),
            ("LINEGATE__MODBUS__ALLOW", "[\"10.0.0.0/8\"]"),
            ("LINEGATE__MODBUS__READ_ONLY_LISTEN", "127.0.0.1:5503"),
            ("LINEGATE__BUS__0__CYCLE_US", "2000"),
            ("LINEGATE__BUS__0__AXIS__0__LIMITS__TORQUE_NM", "3.5"),
            ("LINEGATE_LOG", "debug"),
        ],
    )
    .unwrap();
    assert_eq!(s.gateway_name, "123");
    assert_eq!(s.status_interval, Some(Duration::from_secs(2)));
    let m = s.modbus.as_ref().unwrap();
    assert_eq!(m.max_connections, 4);
    assert_eq!(m.allow.len(), 1);
    assert_eq!(m.read_only_listen, Some("127.0.0.1:5503".parse().unwrap()));
    assert_eq!(s.buses[0].cycle, Duration::from_millis(2));
    assert_eq!(s.buses[0].axes[0].torque_limit_nm, 3.5);
    let off = load_env(MINIMAL, &[("LINEGATE__MODBUS__ENABLED", "false")]).unwrap();
    assert!(off.modbus.is_none());

    let err = |env: &[(&str, &str)]| load_env(MINIMAL, env).unwrap_err().to_string();
    assert_eq!(
        err(&[("LINEGATE__MODBUS__MAX_CONNECTIONS", "4.0")]),
        "test.toml: modbus.max_connections: expected an integer, found a float (4) (from the environment: LINEGATE__MODBUS__MAX_CONNECTIONS)"
    );
    assert_eq!(
        err(&[("LINEGATE__BUS__0__AXIS__0__NODE_ID", "1.5")]),
        "test.toml: bus[0].axis[0].node_id: expected an integer, found a float (1.5) (from the environment: LINEGATE__BUS__0__AXIS__0__NODE_ID)"
    );
    assert_eq!(
        err(&[("LINEGATE__MODBUS__ENABLED", "yes")]),
        "test.toml: modbus.enabled: expected true or false, found a string (\"yes\") (from the environment: LINEGATE__MODBUS__ENABLED)"
    );
    assert_eq!(
        err(&[("LINEGATE__GATEWAY__STATUS_INTERVAL_S", "")]),
        "test.toml: gateway.status_interval_s: expected a number, found an empty string (from the environment: LINEGATE__GATEWAY__STATUS_INTERVAL_S)"
    );
    // An unknown key, from the environment as from the file.
    let e = err(&[("LINEGATE__GATEWAY__NAEM", "x")]);
    assert!(
        e.starts_with("test.toml: gateway.naem: unknown field `naem`")
            && e.ends_with("(from the environment: LINEGATE__GATEWAY__NAEM)"),
        "{e}"
    );
    let e = err(&[("LINEGATE__BUS__1__NAME", "x")]);
    assert!(
        e.starts_with("test.toml: bus: has 1 element(s) in the file"),
        "{e}"
    );
    let e = err(&[("LINEGATE__GATEWAY__NAME__FIRST", "x")]);
    assert!(
        e.contains("gateway.name: expected a string, found a table"),
        "{e}"
    );
    assert!(e.contains("LINEGATE__GATEWAY__NAME__FIRST"), "{e}");
    let e = err(&[("LINEGATE__", "x")]);
    assert!(e.contains("names no key"), "{e}");
    // A refused value names the variable that set it.
    let e = err(&[("LINEGATE__GATEWAY__STATUS_INTERVAL_S", "1e20")]);
    assert_eq!(
        e,
        "test.toml: `gateway.status_interval_s` is 100000000000000000000, must be 0 (off) or 0.1 to 86400 s (from the environment: LINEGATE__GATEWAY__STATUS_INTERVAL_S)"
    );
}

#[test]
fn the_status_interval_is_off_or_between_a_tenth_of_a_second_and_a_day() {
    let with = |v: &str| format!("[gateway]\nstatus_interval_s = {v}\n{MINIMAL}");
    assert_eq!(load(&with("0")).unwrap().status_interval, None);
    assert_eq!(
        load(&with("0.1")).unwrap().status_interval,
        Some(Duration::from_millis(100))
    );
    assert_eq!(
        load(&with("86400")).unwrap().status_interval,
        Some(Duration::from_secs(86_400))
    );
    for v in [
        "1e20", "1e-10", "0.09", "86401", "-1", "nan", "inf", "-inf", "5e-324",
    ] {
        let (key, reason) = refusal(&with(v));
        assert_eq!(key, "gateway.status_interval_s", "{v}");
        assert!(
            reason.contains("0 (off) or 0.1 to 86400 s"),
            "{v}: {reason}"
        );
    }
}

/// Every limit of an axis that must be positive refuses zero, a negative number, a subnormal,
/// a tiny number, infinity and NaN, naming its key.
#[test]
fn positive_limits_refuse_zero_subnormal_tiny_and_non_finite_values() {
    let keys = [
        ("scaling", "gear_ratio"),
        ("scaling", "rated_torque_nm"),
        ("scaling", "user_units_per_rev"),
        ("limits", "torque_nm"),
        ("limits", "velocity_rad_s"),
        ("limits", "acceleration_rad_s2"),
        ("limits", "jerk_rad_s3"),
        ("limits", "following_error_rad"),
        ("model", "inertia_kg_m2"),
        ("friction", "stribeck_rad_s"),
        ("friction", "sigma0_nm_rad"),
        ("tuning", "bandwidth_rad_s"),
        ("tuning", "adaptation_gamma"),
        ("tuning", "adaptation_k1"),
        ("settling", "position_window_rad"),
        ("settling", "standstill_velocity_rad_s"),
    ];
    for (section, key) in keys {
        for v in [
            "0.0", "-1.0", "5e-324", "1e-45", "1e-12", "inf", "nan", "-inf",
        ] {
            let text = MINIMAL.replace(
                "node_id = 1",
                &format!("node_id = 1\n[bus.axis.{section}]\n{key} = {v}"),
            );
            let (k, reason) = refusal(&text);
            assert_eq!(
                k,
                format!("bus[0].axis[0].{section}.{key}"),
                "{v}: {reason}"
            );
        }
    }
    // Heater and arm model quantities too.
    for (section, key) in [
        ("model", "gain_k_per_pct"),
        ("model", "time_constant_s"),
        ("model", "dead_time_s"),
    ] {
        for v in ["0.0", "-1.0", "5e-324", "1e-12", "inf", "nan", "1e12"] {
            let text = CELL.replace(
                "node_id = 10",
                &format!("node_id = 10\n[bus.heater.{section}]\n{key} = {v}"),
            );
            let (k, reason) = refusal(&text);
            assert_eq!(
                k,
                format!("bus[0].heater[0].{section}.{key}"),
                "{v}: {reason}"
            );
        }
    }
    for key in ["v_kg_m2", "q01_kg_m2"] {
        for v in ["0.0", "5e-324", "1e-12", "inf", "nan", "1e12"] {
            let text = CELL.replace(
                "joints = [\"shoulder\", \"elbow\"]",
                &format!("joints = [\"shoulder\", \"elbow\"]\n[bus.group.model]\n{key} = {v}"),
            );
            let (k, _) = refusal(&text);
            assert_eq!(k, format!("bus[0].group[0].model.{key}"), "{v}");
        }
    }
}

#[test]
fn limits_beyond_the_drive_objects_are_refused() {
    let axis = |section: &str, line: &str| {
        MINIMAL.replace(
            "node_id = 1",
            &format!("node_id = 1\n[bus.axis.{section}]\n{line}"),
        )
    };
    // 6064h is INTEGER32 counts: with 2^17 counts per rev and a 100:1 gear, 2^31 counts are
    // 1029 rad at the load.
    let (k, _) = refusal(&axis(
        "scaling",
        "gear_ratio = 100.0\n[bus.axis.limits]\nsoft_max_rad = 2000.0",
    ));
    assert_eq!(k, "bus[0].axis[0].limits.soft_max_rad");
    assert!(load(&axis(
        "scaling",
        "gear_ratio = 100.0\n[bus.axis.limits]\nsoft_max_rad = 1000.0\nsoft_min_rad = -1000.0"
    ))
    .is_ok());
    // One encoder count is the smallest following error and position window.
    let (k, _) = refusal(&axis("limits", "following_error_rad = 1e-5"));
    assert_eq!(k, "bus[0].axis[0].limits.following_error_rad");
    let (k, _) = refusal(&axis("settling", "position_window_rad = 1e-5"));
    assert_eq!(k, "bus[0].axis[0].settling.position_window_rad");
    // A torque limit below one thousandth of the rated torque commands nothing.
    let (k, reason) = refusal(&axis("limits", "torque_nm = 0.001"));
    assert_eq!(k, "bus[0].axis[0].limits.torque_nm");
    assert!(reason.contains("0x6071"), "{reason}");
    let (k, _) = refusal(&format!(
        "[modbus]\nwatchdog_timeout_ms = 9223372036854775807\n{MINIMAL}"
    ));
    assert_eq!(k, "modbus.watchdog_timeout_ms");
}

#[test]
fn a_sim_bus_refuses_what_the_simulator_refuses() {
    let sim = "[[bus]]\nname = \"s\"\nkind = \"sim\"\n[[bus.axis]]\nname = \"a\"\nnode_id = 1\n[bus.axis.scaling]\n";
    // A real drive may have a 1:10000 gear; the simulated one stops at 1000.
    let (k, reason) = refusal(&format!("{sim}gear_ratio = 1e4\n"));
    assert_eq!(k, "bus[0].axis[0].scaling.gear_ratio");
    assert!(reason.contains("simulated"), "{reason}");
    assert!(load(&format!(
        "{MINIMAL}[bus.axis.scaling]\ngear_ratio = 1e4\n[bus.axis.limits]\ntorque_nm = 100.0\nsoft_min_rad = -10.0\nsoft_max_rad = 10.0\nvelocity_rad_s = 5.0\n"
    ))
    .is_ok());
    let (k, _) = refusal(&format!("{sim}rated_torque_nm = 2000.0\n"));
    assert_eq!(k, "bus[0].axis[0].scaling.rated_torque_nm");
    assert!(load(&format!("{sim}gear_ratio = 1000.0\nrated_torque_nm = 1000.0\n[bus.axis.limits]\ntorque_nm = 1000.0\nsoft_min_rad = -10.0\nsoft_max_rad = 10.0\n")).is_ok());
}

#[test]
fn every_group_that_validates_has_a_controller() {
    for (kp, kv, q) in [
        (0.01, 0.01, 1e-3),
        (1e6, 0.01, 1e-3),
        (0.01, 1e4, 1e6),
        (1e6, 1e4, 1e6),
        (1e6, 0.01, 1e6),
    ] {
        let text = CELL.replace(
            "joints = [\"shoulder\", \"elbow\"]",
            &format!("joints = [\"shoulder\", \"elbow\"]\n[bus.group.tuning]\nkp_per_s2 = {kp}\nkv_per_s = {kv}\nlyapunov_q = {q}"),
        );
        match load(&text) {
            Ok(s) => assert!(crate::group::try_controller(&s.buses[0].groups[0]).is_ok()),
            Err(SettingsError::Invalid { key, .. }) => assert_eq!(key, "bus[0].group[0].tuning"),
            Err(e) => panic!("{e}"),
        }
    }
}

#[test]
fn a_file_is_read_with_a_bound() {
    let dir = std::env::temp_dir().join(format!("linegate-settings-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let big = dir.join("big.toml");
    let mut text = String::from(MINIMAL);
    while text.len() as u64 <= MAX_CONFIG_BYTES {
        text.push_str("# a comment line to make the file long, long, long, long, long\n");
    }
    std::fs::write(&big, &text).unwrap();
    let err = Settings::load_with_env(&big, Some(HashMap::new()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("more than the 1048576 allowed"), "{err}");
    let err = Settings::load_with_env(Path::new("/dev/zero"), Some(HashMap::new()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("more than the 1048576 bytes allowed"), "{err}");
    let err = Settings::load_with_env(&dir, Some(HashMap::new()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("is a directory"), "{err}");
    let bin = dir.join("garbage.toml");
    std::fs::write(&bin, [0xff, 0xfe, 0x00, 0x41]).unwrap();
    let err = Settings::load_with_env(&bin, Some(HashMap::new()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("not UTF-8"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `[modbus.tls]` (Modbus/TCP Security): PEM files made here with rcgen.
mod tls {
    use super::*;

    struct Files {
        dir: std::path::PathBuf,
    }

    impl Drop for Files {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }

    impl Files {
        /// A CA, a server certificate with its key, and a second key, in a new directory.
        fn new(tag: &str) -> Self {
            let dir = std::env::temp_dir().join(format!(
                "linegate-settings-tls-{tag}-{}",
                std::process::id()
            ));
            std::fs::create_dir_all(&dir).unwrap();
            let mut ca = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
            ca.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
            let ca = rcgen::CertifiedIssuer::self_signed(ca, rcgen::KeyPair::generate().unwrap())
                .unwrap();
            let key = rcgen::KeyPair::generate().unwrap();
            let cert = rcgen::CertificateParams::new(vec!["localhost".to_string()])
                .unwrap()
                .signed_by(&key, &ca)
                .unwrap();
            let write = |name: &str, text: String| std::fs::write(dir.join(name), text).unwrap();
            write("ca.pem", ca.pem());
            write("server.pem", cert.pem());
            write("server.key", key.serialize_pem());
            write(
                "other.key",
                rcgen::KeyPair::generate().unwrap().serialize_pem(),
            );
            write("garbage.pem", "not PEM at all\n".to_string());
            Self { dir }
        }

        fn path(&self, name: &str) -> String {
            self.dir.join(name).display().to_string()
        }

        /// A configuration whose `[modbus.tls]` has `cert`, `key`, `client_ca` (file names in
        /// the directory) and `extra`, with the roles after it.
        fn config(&self, cert: &str, key: &str, ca: &str, extra: &str, roles: &str) -> String {
            format!(
                "[modbus.tls]\ncert = {:?}\nkey = {:?}\nclient_ca = {:?}\n{extra}\n[modbus.tls.roles]\n{roles}\n{MINIMAL}",
                self.path(cert),
                self.path(key),
                self.path(ca)
            )
        }

        fn good(&self, extra: &str) -> String {
            self.config(
                "server.pem",
                "server.key",
                "ca.pem",
                extra,
                "operator = \"read_write\"\nmonitor = \"read\"",
            )
        }
    }

    #[test]
    fn the_tls_listener_is_off_unless_configured() {
        assert!(load(MINIMAL).unwrap().modbus.unwrap().tls.is_none());
    }

    #[test]
    fn defaults_and_roles() {
        let f = Files::new("defaults");
        let s = load(&f.good("")).unwrap();
        let t = s.modbus.unwrap().tls.unwrap();
        assert_eq!(t.listen, "0.0.0.0:802".parse().unwrap());
        assert_eq!(t.handshake_timeout, Duration::from_millis(3000));
        assert_eq!(t.cert_chain.len(), 1);
        assert_eq!(t.client_ca.len(), 1);
        assert_eq!(t.roles["operator"], validated::Rights::ReadWrite);
        assert_eq!(t.roles["monitor"], validated::Rights::Read);
        assert_eq!(t.roles.len(), 2);
        assert_eq!(
            format!("{:?}", t.key),
            "TlsKey(..)",
            "no key material in logs"
        );
    }

    #[test]
    fn every_file_and_value_is_checked_with_its_key_named() {
        let f = Files::new("refusals");
        let both = "operator = \"read_write\"";
        let cases = [
            (
                f.config("missing.pem", "server.key", "ca.pem", "", both),
                "modbus.tls.cert",
                "No such file",
            ),
            (
                f.config("garbage.pem", "server.key", "ca.pem", "", both),
                "modbus.tls.cert",
                "no certificate",
            ),
            (
                f.config("server.pem", "garbage.pem", "ca.pem", "", both),
                "modbus.tls.key",
                "no private key",
            ),
            (
                f.config("server.pem", "server.pem", "ca.pem", "", both),
                "modbus.tls.key",
                "no private key",
            ),
            (
                f.config("server.pem", "other.key", "ca.pem", "", both),
                "modbus.tls.key",
                "cannot serve the certificate",
            ),
            (
                f.config("server.pem", "server.key", "server.key", "", both),
                "modbus.tls.client_ca",
                "no certificate",
            ),
            (
                f.config("server.pem", "server.key", "missing.pem", "", both),
                "modbus.tls.client_ca",
                "No such file",
            ),
            (
                f.config(
                    "server.pem",
                    "server.key",
                    "ca.pem",
                    "",
                    "operator = \"write\"",
                ),
                "modbus.tls.roles.operator",
                "must be \"read\" or \"read_write\"",
            ),
            (
                f.config("server.pem", "server.key", "ca.pem", "", ""),
                "modbus.tls.roles",
                "is empty",
            ),
            (
                f.config(
                    "server.pem",
                    "server.key",
                    "ca.pem",
                    "",
                    "\" x\" = \"read\"",
                ),
                "modbus.tls.roles. x",
                "must not be empty",
            ),
            (
                f.good("handshake_timeout_ms = 0"),
                "modbus.tls.handshake_timeout_ms",
                "must be 100 to 60000 ms",
            ),
            (
                f.good("listen = \"127.0.0.1:5502\""),
                "modbus.tls.listen",
                "must differ",
            ),
            (
                f.good("listen = \"0.0.0.0:5502\""),
                "modbus.tls.listen",
                "must differ",
            ),
            (
                f.good("listen = \"port 802\""),
                "modbus.tls.listen",
                "is not an address:port",
            ),
        ];
        for (text, key, reason) in cases {
            let (k, r) = refusal(&text);
            assert_eq!(k, key, "{r}");
            assert!(r.contains(reason), "{key}: {r:?} lacks {reason:?}");
        }
    }

    #[test]
    fn tls_keys_are_strictly_typed() {
        let f = Files::new("typed");
        let err = load_error(&f.good("handshake_timeout_ms = \"3000\""));
        assert!(
            err.contains("modbus.tls.handshake_timeout_ms: expected an integer"),
            "{err}"
        );
        let err = load_error(&f.good("ciphers = \"ALL\""));
        assert!(err.contains("ciphers"), "unknown keys are refused: {err}");
        let err = load_error(&format!(
            "[modbus.tls]\nkey = \"k\"\nclient_ca = \"c\"\n{MINIMAL}"
        ));
        assert!(err.contains("cert"), "cert is required: {err}");
    }
}

#[test]
fn an_endless_axis_has_no_soft_limits() {
    let s = load(&format!("{MINIMAL}[bus.axis.limits]\nendless = true\n")).unwrap();
    let a = &s.buses[0].axes[0];
    assert_eq!(
        (a.soft_min_rad, a.soft_max_rad),
        (f64::NEG_INFINITY, f64::INFINITY)
    );
}

/// `limits.modulo` makes the axis endless: no soft limits, the period kept for the register
/// map and the moves; an arm's joint cannot be one.
#[test]
fn a_modulo_axis_is_endless_with_its_period() {
    let s = load(&format!("{MINIMAL}[bus.axis.limits]\nmodulo = 360.0\n")).unwrap();
    let a = &s.buses[0].axes[0];
    assert_eq!(
        (a.soft_min_rad, a.soft_max_rad),
        (f64::NEG_INFINITY, f64::INFINITY)
    );
    assert_eq!(a.modulo.map(|m| m.period()), Some(360.0));
    assert_eq!(load(MINIMAL).unwrap().buses[0].axes[0].modulo, None);
    let cell = CELL.replace(
        "name = \"elbow\"\nnode_id = 4",
        "name = \"elbow\"\nnode_id = 4\nlimits = { modulo = 360.0 }",
    );
    let (key, reason) = refusal(&cell);
    assert_eq!(key, "bus[0].group[0].joints");
    assert!(reason.contains("\"elbow\" is a modulo axis"), "{reason}");
}

#[test]
fn an_axis_eds_is_relative_to_the_configuration_file_and_never_empty() {
    let (key, reason) = refusal(&format!("{MINIMAL}eds = \" \"\n"));
    assert_eq!(key, "bus[0].axis[0].eds");
    assert!(reason.contains("is empty"), "{reason}");
    let dir = std::env::temp_dir().join(format!("linegate-eds-key-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("g.toml");
    std::fs::write(
        &path,
        format!("{MINIMAL}eds = \"drives/x.eds\"\n[[bus.axis]]\nname = \"b\"\nnode_id = 2\neds = \"/abs/y.dcf\"\n"),
    )
    .unwrap();
    let s = Settings::load_with_env(&path, Some(HashMap::new())).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(s.buses[0].axes[0].eds, Some(dir.join("drives/x.eds")));
    assert_eq!(
        s.buses[0].axes[1].eds,
        Some(Path::new("/abs/y.dcf").to_path_buf())
    );
}

#[test]
fn parameters_are_checked_against_their_type_when_the_file_is_loaded() {
    let p = |entries: &str| format!("{MINIMAL}parameters = [{entries}]\n");
    let s = load(&p(
        r#"{ index = 0x6065, type = "u32", value = 200000 }, { index = 0x607D, sub = 1, type = "i32", value = -5, readback = false }"#,
    ))
    .unwrap();
    let a = &s.buses[0].axes[0];
    assert_eq!(a.parameters.len(), 2);
    assert_eq!((a.parameters[0].index, a.parameters[0].sub), (0x6065, 0));
    assert_eq!(a.parameters[0].data, 200_000u32.to_le_bytes());
    assert_eq!(a.parameters[1].data, (-5i32).to_le_bytes());
    assert!(!a.parameters[1].readback);
    assert_eq!(a.parameters[1].origin, "parameters[1]");
    assert!(!a.store_parameters);
    let (key, reason) = refusal(&p(
        r#"{ index = 0x6065, type = "u32", value = 1 }, { index = 0x6066, type = "u16", value = 70000 }"#,
    ));
    assert_eq!(key, "bus[0].axis[0].parameters[1].value");
    assert!(
        reason.contains("70000, out of range for UNSIGNED16 (0 to 65535)"),
        "{reason}"
    );
    let (key, reason) = refusal(&p(r#"{ index = 0x6066, type = "u17", value = 7 }"#));
    assert_eq!(key, "bus[0].axis[0].parameters[0].type");
    assert!(reason.contains("must be one of"), "{reason}");
    let (key, reason) = refusal(&p(r#"{ index = 0x1017, type = "u16", value = 7 }"#));
    assert_eq!(key, "bus[0].axis[0].parameters[0].index");
    assert!(reason.contains("communication object"), "{reason}");
    let (key, _) = refusal(&p(r#"{ index = 0x6066, type = "u16", value = "7" }"#));
    assert_eq!(key, "bus[0].axis[0].parameters[0].value");
    // An unknown field and a missing one are refused by name, as everywhere in the file.
    let e = load(&p(
        r#"{ index = 0x6066, type = "u16", value = 7, vaule = 8 }"#,
    ))
    .unwrap_err();
    assert!(e.to_string().contains("vaule"), "{e}");
    let e = load(&p(r#"{ index = 0x6066, type = "u16" }"#)).unwrap_err();
    assert!(e.to_string().contains("value"), "{e}");
    let (key, _) = refusal(&format!("{MINIMAL}dcf = \"\"\n"));
    assert_eq!(key, "bus[0].axis[0].dcf");
}

/// The fixture DCF: what is written (in index order, before the list, which wins over the
/// DCF's entry of the same object) and what is skipped, and why.
#[test]
fn a_dcf_gives_its_parameter_values_before_the_list_and_skips_what_the_boot_owns() {
    let dir = std::env::temp_dir().join(format!("linegate-dcf-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("drives")).unwrap();
    let fixture = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/knife-parameters.dcf"
    );
    std::fs::copy(fixture, dir.join("drives/knife.dcf")).unwrap();
    let path = dir.join("g.toml");
    std::fs::write(
        &path,
        format!(
            "{MINIMAL}dcf = \"drives/knife.dcf\"\nstore_parameters = true\n\
             parameters = [{{ index = 0x6066, type = \"u16\", value = 30 }}]\n\
             [[bus.axis]]\nname = \"b\"\nnode_id = 2\ndcf = \"drives/missing.dcf\"\n"
        ),
    )
    .unwrap();
    let e = Settings::load_with_env(&path, Some(HashMap::new())).unwrap_err();
    match &e {
        SettingsError::Invalid { key, reason, .. } => {
            assert_eq!(key, "bus[0].axis[1].dcf");
            assert!(
                reason.contains("missing.dcf") && reason.contains("cannot read"),
                "{reason}"
            );
        }
        other => panic!("{other:?}"),
    }
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(
        &path,
        &text[..text.find("[[bus.axis]]\nname = \"b\"").unwrap()],
    )
    .unwrap();
    let s = Settings::load_with_env(&path, Some(HashMap::new())).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let a = &s.buses[0].axes[0];
    assert_eq!(a.dcf, Some(dir.join("drives/knife.dcf")));
    assert!(a.store_parameters);
    let written: Vec<String> = a.parameters.iter().map(|p| p.describe()).collect();
    let dcf = format!("DCF {}", dir.join("drives/knife.dcf").display());
    assert_eq!(
        written,
        [
            format!("6065h.00 ({dcf}: UNSIGNED32 200000 (40 0D 03 00))"),
            format!("607Dh.01 ({dcf}: INTEGER32 -2000000000 (00 6C CA 88))"),
            format!("607Dh.02 ({dcf}: INTEGER32 2000000000 (00 94 35 77))"),
            "6066h.00 (parameters[0]: UNSIGNED16 30 (1E 00))".to_string(),
        ]
    );
    let skipped: Vec<(u16, u8)> = a.dcf_skipped.iter().map(|k| (k.index, k.sub)).collect();
    assert_eq!(
        skipped,
        [
            (0x1010, 1),
            (0x1017, 0),
            (0x6041, 0),
            (0x6060, 0),
            (0x6072, 0)
        ]
    );
    assert!(a.dcf_skipped[0].reason.contains("communication object"));
    assert!(a.dcf_skipped[2].reason.contains("read-only"));
    assert!(a.dcf_skipped[4].reason.contains("rww"));
}

/// A bus of `n` axes with `pdo_layout = "auto"` (the default), axis i naming the fixture
/// `eds[i]` (`None`: no eds), loaded from a file as `linegate run` loads it.
fn auto_bus(eds: &[Option<&str>]) -> Result<Settings, SettingsError> {
    let fixtures = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/eds");
    let mut text = "[[bus]]\nname = \"line\"\ninterface = \"vcan0\"\n".to_string();
    for (i, e) in eds.iter().enumerate() {
        text += &format!("[[bus.axis]]\nname = \"a{i}\"\nnode_id = {}\n", i + 1);
        if let Some(e) = e {
            text += &format!("eds = \"{fixtures}/{e}\"\n");
        }
    }
    let dir = std::env::temp_dir().join(format!(
        "linegate-auto-layout-{}-{}",
        std::process::id(),
        eds.len()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("g.toml");
    std::fs::write(&path, text).unwrap();
    let s = Settings::load_with_env(&path, Some(HashMap::new()));
    let _ = std::fs::remove_dir_all(&dir);
    s
}

/// `pdo_layout = "auto"` shares the torque RPDO only where per_axis would pass the 70 %
/// warning and every drive's EDS allows the INTEGER16 dummy (the Pilz DCF does; the
/// Technosoft EDS and the virtual CiA 402 drive do not), and says why it chose what it chose.
#[test]
fn the_auto_layout_shares_only_where_per_axis_passes_the_warning_and_every_eds_allows_dummies() {
    const PILZ: Option<&str> = Some("ros2_canopen-pilz_prbt.dcf");
    const TECHNOSOFT: Option<&str> = Some("ros2_canopen-technosoft_ipos.eds");
    let chosen = |s: &Settings| match &s.buses[0].layout_choice {
        LayoutChoice::Auto(why) => (s.buses[0].pdo_layout, why.clone()),
        other => panic!("not chosen by auto: {other:?}"),
    };
    // Room for per_axis: the files are not even needed.
    let (layout, why) = chosen(&auto_bus(&[PILZ, PILZ]).unwrap());
    assert_eq!(layout, PdoLayout::PerAxis);
    assert!(
        why.contains("53.5 %, under the 70 % at which check warns"),
        "{why}"
    );
    // Three axes: per_axis would need 77.5 %.
    let (layout, why) = chosen(&auto_bus(&[PILZ, PILZ, PILZ]).unwrap());
    assert_eq!(layout, PdoLayout::Shared, "{why}");
    assert!(
        why.contains("77.5 %, over the 70 % at which check warns"),
        "{why}"
    );
    let (layout, why) = chosen(&auto_bus(&[PILZ, TECHNOSOFT, PILZ]).unwrap());
    assert_eq!(layout, PdoLayout::PerAxis);
    assert!(
        why.contains("the EDS of axis \"a1\" does not allow the INTEGER16 dummy"),
        "{why}"
    );
    let (layout, why) = chosen(&auto_bus(&[PILZ, PILZ, None]).unwrap());
    assert_eq!(layout, PdoLayout::PerAxis);
    assert!(why.contains("axis \"a2\" names no eds"), "{why}");
    // Five axes: shared (82.8 %) or nothing (per_axis needs 126 %).
    let (layout, _) = chosen(&auto_bus(&[PILZ; 5]).unwrap());
    assert_eq!(layout, PdoLayout::Shared);
    assert_eq!(
        auto_bus(&[PILZ; 5]).unwrap().buses[0].plan().load().load,
        shared_of(5)
    );
    for (refused, because) in [
        (
            auto_bus(&[PILZ, PILZ, PILZ, PILZ, TECHNOSOFT]),
            "axis \"a4\" does not allow",
        ),
        (
            auto_bus(&[PILZ, PILZ, None, PILZ, PILZ]),
            "\"a2\" names no eds",
        ),
    ] {
        match refused {
            Err(SettingsError::Invalid { key, reason, .. }) => {
                assert_eq!(key, "bus[0].axis");
                assert!(reason.contains("needs 126 %"), "{reason}");
                assert!(reason.contains(because), "{reason}");
            }
            other => panic!("five per_axis drives accepted: {other:?}"),
        }
    }
    // A file that cannot be read is named by its key.
    match auto_bus(&[PILZ, PILZ, Some("missing.eds")]) {
        Err(SettingsError::Invalid { key, .. }) => assert_eq!(key, "bus[0].axis[2].eds"),
        other => panic!("a missing EDS accepted: {other:?}"),
    }
}

/// The load of `n` axes in the shared layout, from a bus written in the configuration.
fn shared_of(n: usize) -> f64 {
    let mut text =
        "[[bus]]\nname = \"line\"\ninterface = \"vcan0\"\npdo_layout = \"shared\"\n".to_string();
    for i in 0..n {
        text += &format!("[[bus.axis]]\nname = \"a{i}\"\nnode_id = {}\n", i + 1);
    }
    load(&text).unwrap().buses[0].plan().load().load
}

#[test]
fn condition_monitoring_is_on_by_default_and_its_keys_are_checked_by_name() {
    let s = load(MINIMAL).unwrap();
    let a = &s.buses[0].axes[0];
    assert_eq!(
        a.condition,
        Some(control::condition::MonitorConfig::default())
    );
    assert_eq!(
        (a.friction_baseline, s.friction_baseline_file),
        (None, None)
    );
    let off = load(&format!("{MINIMAL}condition = {{ enabled = false }}\n")).unwrap();
    assert_eq!(off.buses[0].axes[0].condition, None);
    for (text, key, says) in [
        (
            "condition = { alarm_pct = 20.0 }",
            "bus[0].axis[0].condition.alarm_pct",
            "above warn_pct (25)",
        ),
        (
            "condition = { hysteresis_pct = 30.0 }",
            "bus[0].axis[0].condition.hysteresis_pct",
            "never clear",
        ),
        (
            "condition = { window_s = 0.1 }",
            "bus[0].axis[0].condition.window_s",
            "from 1 to",
        ),
        (
            "condition = { learn_s = -1.0 }",
            "bus[0].axis[0].condition.learn_s",
            "from 1 to",
        ),
    ] {
        let (k, reason) = refusal(&format!("{MINIMAL}{text}\n"));
        assert_eq!(k, key, "{text}: {reason}");
        assert!(reason.contains(says), "{text}: {reason}");
    }
    let (k, _) = refusal(&format!("[gateway]\nfriction_baseline = \" \"\n{MINIMAL}"));
    assert_eq!(k, "gateway.friction_baseline");
}

#[test]
fn the_baseline_file_beside_the_configuration_gives_each_axis_its_baseline() {
    let dir =
        std::env::temp_dir().join(format!("linegate-settings-baseline-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("line.toml");
    let two = format!("{MINIMAL}\n[[bus.axis]]\nname = \"infeed\"\nnode_id = 2\ncondition = {{ enabled = false }}\n");
    std::fs::write(&config, &two).unwrap();
    // No file yet: nothing to judge against, and where it will be written.
    let s = Settings::load(&config).unwrap();
    assert_eq!(
        s.friction_baseline_file,
        Some(dir.join("line.baseline.toml"))
    );
    assert_eq!(s.buses[0].axes[0].friction_baseline, None);
    std::fs::write(
        dir.join("line.baseline.toml"),
        "[axis.knife]\nsliding_nm = 0.35\nviscous_nm_s_rad = 0.02\n[axis.infeed]\nsliding_nm = 1.0\nviscous_nm_s_rad = 0.0\n",
    )
    .unwrap();
    let s = Settings::load(&config).unwrap();
    let axes = &s.buses[0].axes;
    assert_eq!(
        axes[0].friction_baseline,
        Some(control::condition::FrictionLevels {
            sliding_nm: 0.35,
            viscous_nm_s_rad: 0.02
        })
    );
    assert_eq!(axes[1].friction_baseline, None, "not monitored: not given");
    // A broken file is refused, named.
    std::fs::write(
        dir.join("line.baseline.toml"),
        "[axis.knife]\nsliding_nm = \"x\"\n",
    )
    .unwrap();
    match Settings::load(&config) {
        Err(SettingsError::Invalid { path, key, .. }) => {
            assert!(path.ends_with("line.baseline.toml"), "{path}");
            assert_eq!(key, "gateway.friction_baseline");
        }
        other => panic!("{other:?}"),
    }
    // Given elsewhere, relative to the configuration's directory.
    std::fs::write(
        &config,
        format!("[gateway]\nfriction_baseline = \"state/b.toml\"\n{two}"),
    )
    .unwrap();
    let s = Settings::load(&config).unwrap();
    assert_eq!(s.friction_baseline_file, Some(dir.join("state/b.toml")));
    let _ = std::fs::remove_dir_all(&dir);
}

/// [`MINIMAL`] with a line's virtual master.
const WITH_MASTER: &str = r#"
[[bus]]
name = "line"
interface = "vcan0"

[[bus.axis]]
name = "knife"
node_id = 1

[[bus.virtual_master]]
name = "wrapper"
pitch = 250.0
acceleration = 500.0
max_ppm = 200.0
"#;

#[test]
fn a_virtual_master_is_validated_with_its_defaults() {
    let s = load(WITH_MASTER).unwrap();
    let m = &s.buses[0].masters[0];
    assert_eq!(m.name, "wrapper");
    assert_eq!(m.unit, "mm");
    assert_eq!(m.max_ppm, 200.0);
    assert_eq!(m.config.pitch_mu, 250.0);
    // 200 products/min of 250 mm: 833.3 mm/s.
    assert!((m.config.velocity_max_mu_per_s - 200.0 * 250.0 / 60.0).abs() < 1e-9);
    assert_eq!(m.config.ramp.accel_mu_per_s2, 500.0);
    assert_eq!(m.config.ramp.jerk_mu_per_s3, None);
    // Quick stop defaults to the normal deceleration.
    assert_eq!(m.config.quick_stop.accel_mu_per_s2, 500.0);
}

#[test]
fn bad_virtual_masters_are_refused_with_their_key() {
    let cases = [
        (
            WITH_MASTER.replace("pitch = 250.0", "pitch = 0.0"),
            "bus[0].virtual_master[0].pitch",
            "positive",
        ),
        (
            WITH_MASTER.replace("acceleration = 500.0", "acceleration = -1.0"),
            "bus[0].virtual_master[0].acceleration",
            "positive",
        ),
        (
            WITH_MASTER.replace("max_ppm = 200.0", "max_ppm = inf"),
            "bus[0].virtual_master[0].max_ppm",
            "positive",
        ),
        (
            WITH_MASTER.replace(
                "max_ppm = 200.0",
                "max_ppm = 200.0\nquick_stop_deceleration = 100.0",
            ),
            "bus[0].virtual_master[0].quick_stop_deceleration",
            "at least acceleration",
        ),
        (
            WITH_MASTER.replace("max_ppm = 200.0", "max_ppm = 200.0\njerk = 0.0"),
            "bus[0].virtual_master[0].jerk",
            "positive",
        ),
        (
            WITH_MASTER.replace("name = \"wrapper\"", "name = \"knife\""),
            "bus[0].virtual_master[0].name",
            "used by another",
        ),
        (
            WITH_MASTER.replace("name = \"wrapper\"", "name = \" \""),
            "bus[0].virtual_master[0].name",
            "must not be empty",
        ),
    ];
    for (text, key, reason) in cases {
        let (k, r) = refusal(&text);
        assert_eq!(k, key, "{r}");
        assert!(r.contains(reason), "{key}: {r}");
    }
    // An unknown key in the table is refused by name.
    let err = load_error(&WITH_MASTER.replace("max_ppm = 200.0", "max_ppm = 200.0\nspeed = 3"));
    assert!(err.contains("speed"), "{err}");
}

#[test]
fn a_geared_axis_names_a_master_of_its_own_bus_and_is_endless() {
    let geared = WITH_MASTER.replace("node_id = 1\n", "node_id = 1\nmaster = \"wrapper\"\n");
    // Within soft limits: refused.
    let (k, r) = refusal(&geared);
    assert_eq!(k, "bus[0].axis[0].master");
    assert!(r.contains("endless"), "{r}");
    let endless = geared.replace(
        "\n[[bus.virtual_master]]",
        "[bus.axis.limits]\nendless = true\n\n[[bus.virtual_master]]",
    );
    assert_eq!(
        load(&endless).unwrap().buses[0].axes[0].master,
        Some(crate::settings::MasterRef::Virtual(0))
    );
    // A master of another bus: refused, one bus thread per line.
    let other_bus = format!(
        "{}\n[[bus]]\nname = \"second\"\ninterface = \"vcan1\"\n[[bus.axis]]\nname = \"feed\"\nnode_id = 2\nmaster = \"wrapper\"\n[bus.axis.limits]\nendless = true\n",
        WITH_MASTER
    );
    let (k, r) = refusal(&other_bus);
    assert_eq!(k, "bus[1].axis[0].master");
    assert!(r.contains("one bus"), "{r}");
}

/// Issue 20: `mode` per axis: `cst` by default; `csp` and `csv` give up condition monitoring
/// (no torque of linegate's to judge), are refused as a group's joint and on a bus whose
/// torques share an RPDO, and make `auto` keep `per_axis`.
#[test]
fn an_axis_mode_is_cst_by_default_and_csp_csv_are_checked() {
    use crate::settings::{DriveMode, PdoLayout};
    let two = |mode: &str, extra: &str| {
        format!(
            "[[bus]]\nname = \"line\"\ninterface = \"vcan0\"\n{extra}\n[[bus.axis]]\nname = \"a\"\nnode_id = 1\n[[bus.axis]]\nname = \"b\"\nnode_id = 2\nmode = \"{mode}\"\n"
        )
    };
    let s = load(&two("csp", "")).unwrap();
    let axes = &s.buses[0].axes;
    assert_eq!(
        (axes[0].mode, axes[1].mode),
        (DriveMode::Cst, DriveMode::Csp)
    );
    assert!(axes[0].condition.is_some() && axes[1].condition.is_none());
    assert_eq!(
        load(&two("csv", "")).unwrap().buses[0].axes[1].mode,
        DriveMode::Csv
    );
    assert_eq!(
        load(&two("csp", "pdo_layout = \"auto\"")).unwrap().buses[0].pdo_layout,
        PdoLayout::PerAxis
    );
    let (key, reason) = refusal(&two("cyclic", ""));
    assert_eq!(key, "bus[0].axis[1].mode");
    assert!(reason.contains("\"cyclic\""), "{reason}");
    let (key, reason) = refusal(&two("csv", "pdo_layout = \"shared\""));
    assert_eq!(key, "bus[0].axis[1].mode");
    assert!(reason.contains("shared"), "{reason}");
    let (key, reason) = refusal(&CELL.replace("node_id = 4\n", "node_id = 4\nmode = \"csp\"\n"));
    assert_eq!(key, "bus[0].axis[1].mode");
    assert!(reason.contains("joint"), "{reason}");
}

#[test]
fn homing_is_written_at_boot_in_counts_before_the_parameters_and_checked_by_key() {
    let text = format!(
        "{MINIMAL}parameters = [{{ index = 0x6065, type = \"u32\", value = 1000 }}]\n\
         [bus.axis.homing]\nmethod = 1\nsearch_velocity_rad_s = 2.0\noffset_rad = -0.5\n"
    );
    let s = load(&text).unwrap();
    let a = &s.buses[0].axes[0];
    let h = a.homing.unwrap();
    assert_eq!((h.method, h.required), (1, true), "required unless said");
    assert_eq!(h.timeout, Duration::from_secs(60));
    let objects: Vec<(u16, u8)> = a.parameters.iter().map(|p| (p.index, p.sub)).collect();
    assert_eq!(
        objects,
        [
            (0x6098, 0),
            (0x6099, 1),
            (0x6099, 2),
            (0x609A, 0),
            (0x607C, 0),
            (0x6065, 0)
        ]
    );
    let counts = |rad: f64| (rad / a.rad_per_count()).round();
    assert_eq!(a.parameters[0].data, [1]);
    assert_eq!(
        a.parameters[1].data,
        (counts(2.0) as u32).to_le_bytes(),
        "search speed in counts/s"
    );
    assert_eq!(a.parameters[4].data, (counts(-0.5) as i32).to_le_bytes());
    assert_eq!(a.parameters[4].origin, "homing.offset_rad");
    assert!(a.parameters.iter().all(|p| p.readback));

    for (extra, key, why) in [
        ("method = 0", "method", "1..=37"),
        ("method = 38", "method", "1..=37"),
        (
            "method = 1\nzero_velocity_rad_s = 0.0",
            "zero_velocity_rad_s",
            "one encoder count",
        ),
        ("method = 1\ntimeout_s = 0.0", "timeout_s", "from 0.1"),
        ("method = 1\noffset_rad = 1e12", "offset_rad", "INTEGER32"),
    ] {
        let (k, reason) = refusal(&format!("{MINIMAL}[bus.axis.homing]\n{extra}\n"));
        assert_eq!(k, format!("bus[0].axis[0].homing.{key}"), "{extra}");
        assert!(reason.contains(why), "{extra}: {reason}");
    }
    let e = load(&format!(
        "{MINIMAL}[bus.axis.homing]\nmethod = 1\nspeed = 2\n"
    ))
    .unwrap_err();
    assert!(e.to_string().contains("speed"), "{e}");
    let (k, reason) = refusal(&CELL.replace(
        "node_id = 4\n",
        "node_id = 4\n[bus.axis.homing]\nmethod = 37\n",
    ));
    assert_eq!(k, "bus[0].axis[1].homing");
    assert!(reason.contains("joint of an arm group"), "{reason}");
}

#[test]
fn the_command_lines_on_tcp_stay_on_loopback() {
    let with = |v: &str| format!("[gateway]\ncommand_tcp = \"{v}\"\n{MINIMAL}");
    let s = load(&with("127.0.0.1:5050")).unwrap();
    assert_eq!(s.command_tcp, Some("127.0.0.1:5050".parse().unwrap()));
    let (key, reason) = refusal(&with("0.0.0.0:5050"));
    assert_eq!(key, "gateway.command_tcp");
    assert!(reason.contains("loopback"), "{reason}");
    let (key, reason) = refusal(&with("localhost"));
    assert_eq!(key, "gateway.command_tcp");
    assert!(reason.contains("address and port"), "{reason}");
    assert_eq!(load(MINIMAL).unwrap().command_tcp, None);
}

/// The knife on the wrapper, endless, with the cam `index`.
fn with_cam(cams: &str, table: &str) -> String {
    format!(
        "{}\n{table}",
        WITH_MASTER.replace(
            "node_id = 1\n",
            &format!("node_id = 1\nmaster = \"wrapper\"\ncams = {cams}\n[bus.axis.limits]\nendless = true\n"),
        )
    )
}

const INDEX_CAM: &str = r#"
[[cam]]
name = "index"
master_period = 250.0
periodic = false
segments = [{ master_start = 0.0, master_end = 250.0, slave_start = 0.0, slave_end = 90.0, law = "modified_sine" }]
"#;

#[test]
fn cams_are_validated_and_given_to_the_axes_that_name_them() {
    let s = load(&with_cam("[\"index\"]", INDEX_CAM)).unwrap();
    let cams = &s.buses[0].axes[0].cams;
    assert_eq!(cams.len(), 1);
    assert_eq!(cams[0].name, "index");
    assert!(!cams[0].table.is_periodic());
    assert_eq!(cams[0].table.master_period(), 250.0);
    // Default: periodic; and a table no axis names is still checked.
    let periodic = INDEX_CAM
        .replace("periodic = false\n", "")
        .replace("law = \"modified_sine\"", "law = \"straight_line\"");
    let s = load(&with_cam("[]", &periodic)).unwrap();
    assert!(s.buses[0].axes[0].cams.is_empty());
    let cases = [
        (
            with_cam("[\"jaw\"]", INDEX_CAM),
            "bus[0].axis[0].cams[0]",
            "\"jaw\" is not a [[cam]] table (known: [\"index\"])",
        ),
        (
            with_cam("[\"index\", \"index\"]", INDEX_CAM),
            "bus[0].axis[0].cams[1]",
            "listed twice",
        ),
        (
            with_cam("[\"index\"]", INDEX_CAM).replace("master = \"wrapper\"\n", ""),
            "bus[0].axis[0].cams[0]",
            "set master",
        ),
        // A straight line from rest, run once: its velocity jumps at the start.
        (
            with_cam(
                "[\"index\"]",
                &INDEX_CAM.replace("modified_sine", "straight_line"),
            ),
            "cam[0]",
            "\"index\": cam table: the velocity jumps from 0 to 0.36",
        ),
        (
            with_cam(
                "[\"index\"]",
                &INDEX_CAM.replace("master_period = 250.0", "master_period = 300.0"),
            ),
            "cam[0]",
            "\"index\"",
        ),
        (
            with_cam("[\"index\"]", &format!("{INDEX_CAM}{INDEX_CAM}")),
            "cam[1].name",
            "used by another cam",
        ),
    ];
    for (text, key, reason) in cases {
        let (k, r) = refusal(&text);
        assert_eq!(k, key, "{r}");
        assert!(r.contains(reason), "{key}: {r}");
    }
    // An unknown law is refused by name.
    let err = load_error(&with_cam(
        "[\"index\"]",
        &INDEX_CAM.replace("modified_sine", "spline"),
    ));
    assert!(err.contains("spline"), "{err}");
}

#[test]
fn an_axis_may_be_the_master_of_another_on_its_bus_without_a_cycle() {
    use crate::settings::{MasterRef, MasterSource};
    let two = r#"
[[bus]]
name = "line"
interface = "vcan0"
[[bus.axis]]
name = "knife"
node_id = 1
master = "infeed"
[bus.axis.limits]
endless = true
[[bus.axis]]
name = "infeed"
node_id = 2
"#;
    let s = load(two).unwrap();
    assert_eq!(
        s.buses[0].axes[0].master,
        Some(MasterRef::Axis {
            axis: 1,
            source: MasterSource::Setpoint
        })
    );
    let actual = two.replace(
        "master = \"infeed\"\n",
        "master = \"infeed\"\nmaster_source = \"actual\"\n",
    );
    assert_eq!(
        load(&actual).unwrap().buses[0].axes[0].master,
        Some(MasterRef::Axis {
            axis: 1,
            source: MasterSource::Actual
        })
    );
    let cycle = two.replace(
        "name = \"infeed\"\nnode_id = 2\n",
        "name = \"infeed\"\nnode_id = 2\nmaster = \"knife\"\n[bus.axis.limits]\nendless = true\n",
    );
    let cases = [
        (
            two.replace("master = \"infeed\"", "master = \"knife\""),
            "bus[0].axis[0].master",
            "its own master",
        ),
        (
            two.replace("master = \"infeed\"", "master = \"outfeed\""),
            "bus[0].axis[0].master",
            "neither a virtual master nor an axis",
        ),
        (
            two.replace(
                "master = \"infeed\"\n",
                "master = \"infeed\"\nmaster_source = \"encoder\"\n",
            ),
            "bus[0].axis[0].master_source",
            "\"setpoint\" or \"actual\"",
        ),
        (
            two.replace("master = \"infeed\"\n", "master_source = \"actual\"\n"),
            "bus[0].axis[0].master_source",
            "set master",
        ),
        (cycle, "bus[0].axis[0].master", "lead back to it"),
    ];
    for (text, key, reason) in cases {
        let (k, r) = refusal(&text);
        assert_eq!(k, key, "{r}");
        assert!(r.contains(reason), "{key}: {r}");
    }
    // With a virtual master, master_source means nothing: refused.
    let virt = WITH_MASTER.replace(
        "node_id = 1\n",
        "node_id = 1\nmaster = \"wrapper\"\nmaster_source = \"actual\"\n[bus.axis.limits]\nendless = true\n",
    );
    let (k, r) = refusal(&virt);
    assert_eq!(k, "bus[0].axis[0].master_source");
    assert!(r.contains("is a virtual master"), "{r}");
}

/// `[bus.axis.registration]`: its defaults, the master's pitch as its product, and each bad
/// value refused by its key.
#[test]
fn registration_is_validated_against_the_masters_pitch() {
    let film = |reg: &str| {
        WITH_MASTER.replace(
            "node_id = 1\n",
            &format!("node_id = 1\nmaster = \"wrapper\"\n[bus.axis.limits]\nendless = true\n[bus.axis.registration]\n{reg}"),
        )
    };
    let s = load(&film("correct_from = 160.0\ncorrect_to = 240.0\n")).unwrap();
    let r = s.buses[0].axes[0].registration.expect("registration");
    assert_eq!(r.config.pitch, 250.0);
    assert_eq!(
        (r.config.expected, r.config.window, r.config.gain),
        (0.0, 20.0, 1.0)
    );
    assert_eq!((r.config.missed_alarm, r.phase_distance), (3, 40.0));
    // The touch probe is booted and its TPDO3 counted: one a product at 200 ppm.
    let boot = crate::boot::BootConfig::for_axis(&s.buses[0], &s.buses[0].axes[0]);
    assert!(boot.touch_probe);
    let plan = crate::plan::CyclePlan::for_bus(&s.buses[0]);
    let tpdo3 = plan
        .frames
        .iter()
        .find(|f| f.name == "knife TPDO3")
        .unwrap();
    assert!((tpdo3.per_cycle - 200.0 / 60.0 * 1e-3).abs() < 1e-12);
    let zone = "correct_from = 160.0\ncorrect_to = 240.0\n";
    let cases = [
        (
            format!("{zone}expected = 250.0\n"),
            "expected",
            "within the product",
        ),
        (format!("{zone}window = 125.0\n"), "window", "half"),
        (format!("{zone}gain = 0.0\n"), "gain", "above 0"),
        (
            format!("{zone}missed_alarm = 0\n"),
            "missed_alarm",
            "at least 1",
        ),
        (
            format!("{zone}phase_distance = 300.0\n"),
            "phase_distance",
            "250",
        ),
        (
            "correct_from = 160.0\ncorrect_to = 160.0\n".into(),
            "correct_to",
            "empty",
        ),
        (
            "correct_from = -1.0\ncorrect_to = 160.0\n".into(),
            "correct_from",
            "within",
        ),
    ];
    for (text, key, reason) in cases {
        let (k, r) = refusal(&film(&text));
        assert_eq!(k, format!("bus[0].axis[0].registration.{key}"), "{r}");
        assert!(r.contains(reason), "{key}: {r}");
    }
    // A zone is needed, and a virtual master.
    assert!(load(&film("")).is_err());
    let no_master = WITH_MASTER.replace(
        "node_id = 1\n",
        "node_id = 1\n[bus.axis.registration]\ncorrect_from = 1.0\ncorrect_to = 2.0\n",
    );
    let (k, r) = refusal(&no_master);
    assert_eq!(k, "bus[0].axis[0].registration");
    assert!(r.contains("set master"), "{r}");
}
