//! Arbitrary bus traffic into the master while it runs SDO transfers, heartbeat and SYNC.
#![no_main]
use drives::master::Master;
use drives::sync::SyncProducer;
use drives::{Instant, NodeId};
use drives_fuzz::{inputs, run_node};
use libfuzzer_sys::fuzz_target;
use std::time::Duration;

fuzz_target!(|data: &[u8]| {
    let mut m = Master::new(Duration::from_millis(20));
    let a = NodeId::new(1).unwrap();
    let b = NodeId::new(2).unwrap();
    m.monitor(a, Duration::from_millis(50));
    m.start_sync(
        Instant::ZERO,
        SyncProducer::new(0x80, Duration::from_millis(1), 16).unwrap(),
    );
    let _ = m.upload(Instant::ZERO, a, 0x1008, 0);
    let _ = m.block_download(Instant::ZERO, b, 0x2000, 0, vec![7; 30]);
    let ids = [0x581, 0x582, 0x701, 0x702, 0x081, 0x181];
    run_node(&mut m, &inputs(data, &ids));
    while m.poll_event().is_some() {}
});
