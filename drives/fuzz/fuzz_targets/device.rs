//! Arbitrary bus traffic into a complete CANopen CiA 402 device (NMT, SDO, SYNC, PDO, heartbeat).
#![no_main]
use drives::device::{standard_objects, Device};
use drives::od::ObjectDictionary;
use drives::{cia402, NodeId};
use drives_fuzz::{inputs, run_node};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut od = ObjectDictionary::new();
    standard_objects(&mut od, 4, 4);
    cia402::drive_objects(&mut od);
    let mut dev = Device::new(NodeId::new(1).unwrap(), od);
    dev.boot(drives::Instant::ZERO);
    let ids = [
        0x000, 0x080, 0x201, 0x301, 0x181, 0x601, 0x601, 0x601, 0x702,
    ];
    run_node(&mut dev, &inputs(data, &ids));
    while dev.poll_event().is_some() {}
});
