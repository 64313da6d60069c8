//! The four third-party EDS/DCF files in tests/fixtures/eds (Apache-2.0, see the README there)
//! load, resolve `$NODEID`, expose their PDO mappings, and survive a write/read round trip.

use drives::eds::{pdo_summary, read_eds, write_eds, PdoDirection};
use drives::od::{AccessType, DataType, Value};
use drives::pdo::TransmissionType;
use drives::NodeId;

fn fixture(name: &str) -> String {
    let path = format!(
        "{}/../tests/fixtures/eds/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    String::from_utf8_lossy(&std::fs::read(&path).unwrap()).into_owned()
}

const ALL: [&str; 4] = [
    "ros2_canopen-cia402_slave.eds",
    "ros2_canopen-simple_slave.eds",
    "ros2_canopen-technosoft_ipos.eds",
    "ros2_canopen-pilz_prbt.dcf",
];

#[test]
fn cia402_slave() {
    let eds = read_eds(&fixture(ALL[0])).unwrap();
    assert_eq!(eds.device_info("ProductName"), Some("CIA402VTD"));
    assert_eq!(eds.od.u32(0x1000, 0), Some(0xFFFF_0192));
    let cw = eds.od.sub(0x6040, 0).unwrap();
    assert_eq!(cw.data_type, DataType::Unsigned16);
    assert!(cw.pdo_mappable);
    let mut od = eds.od.clone();
    od.set_node_id(NodeId::new(2).unwrap());
    assert_eq!(od.u32(0x1014, 0), Some(0x82));
    let pdos = pdo_summary(&eds.od);
    assert_eq!(
        pdos.iter()
            .filter(|p| p.direction == PdoDirection::Receive)
            .count(),
        4
    );
    assert_eq!(
        pdos.iter()
            .filter(|p| p.direction == PdoDirection::Transmit)
            .count(),
        4
    );
}

#[test]
fn simple_slave_compact_objects() {
    let eds = read_eds(&fixture(ALL[1])).unwrap();
    // [1600] CompactSubObj=1 with [1600Value] 1=0x40000020.
    assert_eq!(eds.od.u32(0x1600, 0), Some(1));
    assert_eq!(eds.od.u32(0x1600, 1), Some(0x4000_0020));
    assert_eq!(eds.od.sub(0x4000, 0).unwrap().access, AccessType::Rww);
    assert_eq!(eds.od.object(0x1003).unwrap().subs.len(), 255);
    let rpdo = &pdo_summary(&eds.od)[0];
    assert_eq!(rpdo.entries.len(), 1);
    assert_eq!(
        rpdo.entries[0].1.as_deref(),
        Some("UNSIGNED32 received by slave")
    );
}

#[test]
fn technosoft_limits_and_vendor_objects() {
    let eds = read_eds(&fixture(ALL[2])).unwrap();
    assert_eq!(eds.device_info("ProductName"), Some("iPOS"));
    assert!(
        eds.od
            .objects()
            .filter(|o| (0x2000..0x6000).contains(&o.index))
            .count()
            > 10
    );
    assert!(eds
        .od
        .objects()
        .flat_map(|o| o.subs.values())
        .any(|s| s.high_limit.is_some()));
}

#[test]
fn pilz_dcf_parameter_values() {
    let eds = read_eds(&fixture(ALL[3])).unwrap();
    let configured = eds
        .od
        .objects()
        .flat_map(|o| o.subs.values())
        .filter(|s| s.parameter_value.is_some())
        .count();
    assert!(configured > 0);
    let tpdo1 = pdo_summary(&eds.od)
        .into_iter()
        .find(|p| p.direction == PdoDirection::Transmit && p.number == 1)
        .unwrap();
    assert!(tpdo1
        .transmission
        .is_some_and(|t| t != TransmissionType::RtrEvent));
    assert_eq!(eds.od.u32(0x1600, 1), Some(0x6040_0010));
}

#[test]
fn write_then_read_gives_the_same_dictionary() {
    for name in ALL {
        let eds = read_eds(&fixture(name)).unwrap();
        let text = write_eds(&eds);
        let back = read_eds(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        for o in eds.od.objects() {
            let b = back.od.object(o.index).unwrap();
            assert_eq!(o.subs, b.subs, "{name} {:04X}", o.index);
        }
        assert_eq!(back.od.len(), eds.od.len(), "{name}");
        assert_eq!(back.device_info, eds.device_info);
    }
}

#[test]
fn values_are_typed() {
    let eds = read_eds(&fixture(ALL[0])).unwrap();
    assert_eq!(eds.od.value(0x1018, 1), Some(&Value::Unsigned32(0x555)));
}
