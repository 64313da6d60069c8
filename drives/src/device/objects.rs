//! The CiA 301 communication objects of a device, for building a dictionary in code.

use crate::node_id::{function, CobId};
use crate::od::{AccessType, DataType, Object, ObjectDictionary, ObjectType, SubObject, Value};

/// Adds the CiA 301 communication objects a device needs: 1000h, 1001h, 1005h, 1014h, 1015h,
/// 1016h (one entry), 1017h, 1018h and `rpdos`/`tpdos` PDOs with empty mappings and the
/// pre-defined COB-IDs (§7.3.5; PDOs beyond the fourth are created not valid).
pub fn standard_objects(od: &mut ObjectDictionary, rpdos: u16, tpdos: u16) {
    use AccessType::*;
    use DataType::*;
    let var = |index, name: &str, ty, access, v: Value| {
        Object::var(index, SubObject::new(name, ty, access).with_default(v))
    };
    od.insert(var(
        0x1000,
        "Device type",
        Unsigned32,
        Ro,
        Value::Unsigned32(0),
    ));
    od.insert(var(
        0x1001,
        "Error register",
        Unsigned8,
        Ro,
        Value::Unsigned8(0),
    ));
    od.insert(var(
        0x1005,
        "COB-ID SYNC",
        Unsigned32,
        Rw,
        Value::Unsigned32(0x80),
    ));
    od.insert(Object::var(
        0x1014,
        SubObject::new("COB-ID EMCY", Unsigned32, Rw).with_node_default(Value::Unsigned32(0x80)),
    ));
    od.insert(var(
        0x1015,
        "Inhibit time EMCY",
        Unsigned16,
        Rw,
        Value::Unsigned16(0),
    ));
    od.insert(Object::compound(
        0x1016,
        "Consumer heartbeat time",
        ObjectType::Array,
        [(
            1,
            SubObject::new("Consumer heartbeat time 1", Unsigned32, Rw),
        )],
    ));
    od.insert(var(
        0x1017,
        "Producer heartbeat time",
        Unsigned16,
        Rw,
        Value::Unsigned16(0),
    ));
    od.insert(Object::compound(
        0x1018,
        "Identity object",
        ObjectType::Record,
        [
            (1, SubObject::new("Vendor-ID", Unsigned32, Ro)),
            (2, SubObject::new("Product code", Unsigned32, Ro)),
            (3, SubObject::new("Revision number", Unsigned32, Ro)),
            (4, SubObject::new("Serial number", Unsigned32, Ro)),
        ],
    ));
    for (count, comm_base, map_base, fn_base, name) in [
        (rpdos, 0x1400u16, 0x1600u16, function::RPDO, "RPDO"),
        (tpdos, 0x1800, 0x1A00, function::TPDO, "TPDO"),
    ] {
        for n in 0..count {
            let cob = SubObject::new("COB-ID", Unsigned32, Rw);
            let cob = match fn_base.get(usize::from(n)) {
                Some(base) => cob.with_node_default(Value::Unsigned32(u32::from(*base))),
                None => cob.with_default(Value::Unsigned32(CobId::INVALID)),
            };
            let mut subs = vec![
                (1, cob),
                (
                    2,
                    SubObject::new("Transmission type", Unsigned8, Rw)
                        .with_default(Value::Unsigned8(0xFF)),
                ),
                (3, SubObject::new("Inhibit time", Unsigned16, Rw)),
                (5, SubObject::new("Event timer", Unsigned16, Rw)),
            ];
            if comm_base == 0x1800 {
                subs.push((6, SubObject::new("SYNC start value", Unsigned8, Rw)));
            }
            od.insert(Object::compound(
                comm_base + n,
                format!("{name}{} communication parameter", n + 1),
                ObjectType::Record,
                subs,
            ));
            let mut map = Object::compound(
                map_base + n,
                format!("{name}{} mapping parameter", n + 1),
                ObjectType::Record,
                (1..=8u8).map(|s| {
                    (
                        s,
                        SubObject::new(format!("Mapped object {s}"), Unsigned32, Rw),
                    )
                }),
            );
            if let Some(s0) = map.subs.get_mut(&0) {
                s0.access = Rw;
                s0.value = Value::Unsigned8(0);
                s0.default = Some(crate::od::DefaultValue::fixed(Value::Unsigned8(0)));
                s0.high_limit = Some(Value::Unsigned8(8));
            }
            od.insert(map);
        }
    }
}
