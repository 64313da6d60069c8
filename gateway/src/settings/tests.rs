use std::collections::HashMap;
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
    assert_eq!(s.realtime_priority, None);
    let m = s.modbus.as_ref().unwrap();
    assert_eq!(m.listen, "127.0.0.1:5502".parse().unwrap());
    assert_eq!(m.read_only_listen, None);
    assert_eq!(m.max_connections, 8);
    assert!(m.allow.is_empty());
    assert_eq!(m.word_order, WordOrder::HighFirst);
    assert_eq!(m.watchdog_timeout, None);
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
            "node_id = 1",
            "node_id = 1\n[bus.axis.scaling]\nrated_torque_nm = 0.0001",
            "bus[0].axis[0].limits.torque_nm",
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
