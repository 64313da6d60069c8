//! Arbitrary bytes into the EDS/DCF reader; whatever it accepts must survive write and re-read.
#![no_main]
use drives::eds::{pdo_summary, read_eds, write_eds};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(eds) = read_eds(&text) {
        let _ = pdo_summary(&eds.od);
        let written = write_eds(&eds);
        if let Err(e) = read_eds(&written) {
            panic!("written EDS does not read back: {e}\n{written}");
        }
    }
});
