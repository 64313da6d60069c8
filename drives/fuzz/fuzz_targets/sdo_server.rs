//! Arbitrary frame sequences into the SDO server over a dictionary with every kind of entry.
#![no_main]
use drives::od::{AccessType, DataType, Object, ObjectDictionary, SubObject, Value};
use drives::sdo::SdoServer;
use drives::NodeId;
use drives_fuzz::{inputs, Input};
use libfuzzer_sys::fuzz_target;
use std::time::Duration;

fuzz_target!(|data: &[u8]| {
    let mut od = ObjectDictionary::new();
    od.insert(Object::var(
        0x1000,
        SubObject::new("ro", DataType::Unsigned32, AccessType::Ro),
    ));
    od.insert(Object::var(
        0x1008,
        SubObject::new("s", DataType::VisibleString, AccessType::Rw)
            .with_default(Value::VisibleString("0123456789abcdefghij".into())),
    ));
    od.insert(Object::var(
        0x2000,
        SubObject::new("d", DataType::Domain, AccessType::Rw),
    ));
    od.insert(Object::var(
        0x2001,
        SubObject::new("w", DataType::Integer16, AccessType::Wo)
            .with_limits(Value::Integer16(-5), Value::Integer16(5)),
    ));
    let mut server = SdoServer::new(NodeId::new(1).unwrap(), Duration::from_millis(10));
    let mut now = drives::Instant::ZERO;
    for i in inputs(data, &[0x601, 0x601, 0x601, 0x602]) {
        match i {
            Input::Frame(f) => server.handle_frame(now, &f, &mut od),
            Input::Advance(us) => {
                now = now + Duration::from_micros(u64::from(us));
                server.handle_timeout(now);
            }
        }
        while server.poll_transmit().is_some() {}
        while server.poll_event().is_some() {}
    }
});
