//! Arbitrary bus traffic into a complete CiA 402 drive node (NMT, SDO, SYNC, PDO, heartbeat,
//! EMCY and the drive state machine behind 6040h/6041h).
#![no_main]
use drives::cia402::Cia402Node;
use drives::{Instant, NodeId};
use drives_fuzz::{inputs, run_node};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut node = Cia402Node::standard(NodeId::new(1).unwrap(), Instant::ZERO);
    let ids = [0x000, 0x080, 0x201, 0x301, 0x181, 0x601, 0x601, 0x601, 0x702];
    run_node(&mut node, &inputs(data, &ids));
    while node.poll_event().is_some() {}
});
