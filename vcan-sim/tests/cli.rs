//! The binary's command line without a bus: `vcan-sim eds`, and refusals.

use std::process::Command;

fn vcan_sim(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vcan-sim"))
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap()
}

#[test]
fn eds_subcommand_writes_the_built_in_dictionary() {
    let out = vcan_sim(&["eds", "--node-id", "3"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let eds = drives::eds::read_eds(&text).unwrap();
    assert_eq!(eds.node_id.map(|n| n.raw()), Some(3));
    let built_in = vcan_sim::objects::drive_od(
        &vcan_sim::objects::DriveUnits::default(),
        &vcan_sim::objects::Identity::servo(),
        1000,
    );
    let ours: Vec<u16> = built_in.objects().map(|o| o.index).collect();
    let theirs: Vec<u16> = eds.od.objects().map(|o| o.index).collect();
    assert_eq!(ours, theirs, "every object, in order");
    for (i, s) in [
        (0x1A00u16, 1u8),
        (0x1600, 2),
        (0x1801, 3),
        (0x6076, 0),
        (0x2003, 0),
    ] {
        assert_eq!(
            eds.od.sub(i, s).unwrap().default,
            built_in.sub(i, s).unwrap().default,
            "{i:04X}:{s}"
        );
    }
    assert_eq!(eds.device_info("NrOfTXPDO"), Some("4"));
}

#[test]
fn bad_command_lines_are_refused_with_a_reason() {
    let out = vcan_sim(&[]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--config"));
    let out = vcan_sim(&["eds", "--node-id", "0"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("1..=127"));
    let out = vcan_sim(&["--config", "/nonexistent.toml"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent.toml"));
    let cfg = format!("{}/../config/sim.toml", env!("CARGO_MANIFEST_DIR"));
    let out = vcan_sim(&["--config", &cfg, "--iface", "nosuchcan9"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nosuchcan9"));
}

#[test]
fn shipped_config_matches_the_gateways_axes() {
    let root = format!("{}/..", env!("CARGO_MANIFEST_DIR"));
    let sim = vcan_sim::SimConfig::from_toml(
        &std::fs::read_to_string(format!("{root}/config/sim.toml")).unwrap(),
    )
    .unwrap();
    let gw: toml::Value =
        toml::from_str(&std::fs::read_to_string(format!("{root}/config/gateway.toml")).unwrap())
            .unwrap();
    let bus = &gw["bus"][0];
    assert_eq!(bus["interface"].as_str(), Some(sim.iface.as_str()));
    assert_eq!(bus["cycle_us"].as_integer(), Some(i64::from(sim.cycle_us)));
    let ids: Vec<i64> = bus["axis"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["node_id"].as_integer().unwrap())
        .collect();
    let ours: Vec<i64> = sim.nodes.iter().map(|n| i64::from(n.node_id)).collect();
    assert_eq!(ids, ours);
    vcan_sim::Simulator::from_config(&sim).unwrap();
}
