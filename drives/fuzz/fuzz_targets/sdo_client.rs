//! The SDO client in every transfer mode, answered by arbitrary server frames.
#![no_main]
use drives::sdo::SdoClient;
use drives::NodeId;
use drives_fuzz::{inputs, Input};
use libfuzzer_sys::fuzz_target;
use std::time::Duration;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let mut c = SdoClient::new(NodeId::new(1).unwrap(), Duration::from_millis(10));
    let mut now = drives::Instant::ZERO;
    let payload: Vec<u8> = (0..usize::from(mode >> 2) * 3).map(|i| i as u8).collect();
    let start = |c: &mut SdoClient, now| {
        let _ = match mode % 4 {
            0 => c.upload(now, 0x2000, 0),
            1 => c.download(now, 0x2000, 0, payload.clone()),
            2 => c.block_upload(now, 0x2000, 0),
            _ => c.block_download(now, 0x2000, 0, payload.clone()),
        };
    };
    start(&mut c, now);
    for i in inputs(rest, &[0x581, 0x581, 0x581, 0x582]) {
        match i {
            Input::Frame(f) => c.handle_frame(now, &f),
            Input::Advance(us) => {
                now = now + Duration::from_micros(u64::from(us));
                c.handle_timeout(now);
            }
        }
        while c.poll_transmit().is_some() {}
        if c.poll_event().is_some() {
            start(&mut c, now);
        }
    }
});
