//! Every shipped simulator configuration (`config/sim*.toml`) parses and builds a simulator
//! that boots; `config/sim-cell.toml` is the cell the gateway is planned against.

use drives::{CanNode, Instant, NodeId};
use vcan_sim::config::{ArmDisturbance, HeaterModel, NodeKindConfig};
use vcan_sim::{SimConfig, Simulator};

fn config_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

fn load(name: &str) -> SimConfig {
    let path = config_dir().join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    SimConfig::from_toml(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The simulator configurations are the `sim*.toml` files (the others are the gateway's).
#[test]
fn every_shipped_sim_config_builds_a_simulator() {
    let mut names: Vec<String> = std::fs::read_dir(config_dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("sim") && n.ends_with(".toml"))
        .collect();
    names.sort();
    for must in ["sim.toml", "sim-cell.toml"] {
        assert!(names.iter().any(|n| n == must), "{must} in {names:?}");
    }
    for name in &names {
        let cfg = load(name);
        let mut sim = Simulator::from_config(&cfg).unwrap_or_else(|e| panic!("{name}: {e}"));
        sim.boot(Instant::ZERO);
        let boot_ups = std::iter::from_fn(|| sim.poll_transmit())
            .filter(|f| f.std_id().is_some_and(|id| (0x701..=0x77F).contains(&id)))
            .count();
        assert_eq!(boot_ups, cfg.nodes.len(), "{name}: one boot-up per node");
    }
}

#[test]
fn sim_cell_is_the_planned_cell() {
    let cfg = load("sim-cell.toml");
    assert_eq!((cfg.iface.as_str(), cfg.cycle_us), ("vcan0", 1000));
    let nodes: Vec<_> = cfg
        .nodes
        .iter()
        .map(|n| (n.node_id, n.kind, n.name.as_deref()))
        .collect();
    assert_eq!(
        nodes,
        [
            (3, NodeKindConfig::ArmJoint, Some("shoulder")),
            (4, NodeKindConfig::ArmJoint, Some("elbow")),
            (10, NodeKindConfig::Heater, Some("jaw")),
        ]
    );
    assert_eq!(
        (
            cfg.nodes[0].start_position_rad,
            cfg.nodes[1].start_position_rad
        ),
        (0.6, 0.3)
    );
    assert!(cfg.nodes[..2].iter().all(|n| n.rated_torque_nm == 300.0));
    assert_eq!(cfg.arms.len(), 1);
    assert_eq!(cfg.arms[0].joints, [3, 4]);
    assert!(cfg.arms[0].brakes);
    assert_eq!(cfg.arms[0].disturbance, ArmDisturbance::Paper);
    let jaw = &cfg.nodes[2];
    assert_eq!(
        (jaw.time_scale, jaw.heater_model),
        (1.0, HeaterModel::Nominal)
    );
    let sim = Simulator::from_config(&cfg).unwrap();
    let id = |n| NodeId::new(n).unwrap();
    let arm = sim.arm(id(3)).unwrap();
    assert_eq!((arm.state.q_rad[0], arm.state.q_rad[1]), (0.6, 0.3));
    assert!(sim.heater(id(10)).is_some());
    assert_eq!(
        sim.node(id(10)).unwrap().od().value(0x1008, 0),
        Some(&drives::od::Value::VisibleString("jaw".into()))
    );
}
