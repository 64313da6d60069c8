//! Arbitrary text into the candump log parser; what parses must print back to the same frame.
#![no_main]
use drives::candump::{format_line, parse_line};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    for line in String::from_utf8_lossy(data).lines() {
        if let Ok((t, iface, f)) = parse_line(line) {
            let again = parse_line(&format_line(t, &iface, &f));
            assert_eq!(again, Ok((t, iface, f)));
        }
    }
});
