//! Arbitrary text as a configuration: TOML through the strict loader and its validation
//! (`linegate::settings`), with environment overrides. No input panics; a refused value names
//! its key and a reason; an accepted configuration builds what `linegate check` and
//! `linegate run` build from it (the cycle plan and its load, the check report, the register
//! map, each bus' engine) without panicking.
//!
//! Input: `KEY=VALUE` lines (environment variables), a NUL byte, then the TOML text; with no
//! NUL byte, all of it is the TOML text and the environment is empty.
#![no_main]
use std::collections::HashMap;

use libfuzzer_sys::fuzz_target;
use linegate::engine::BusEngine;
use linegate::modbus::RegisterMap;
use linegate::settings::{Settings, SettingsError};

fuzz_target!(|data: &[u8]| {
    let (env, text) = match data.iter().position(|&b| b == 0) {
        Some(at) => (&data[..at], &data[at + 1..]),
        None => (&[][..], data),
    };
    let Ok(text) = std::str::from_utf8(text) else {
        return; // the loader refuses a file that is not UTF-8 before parsing it
    };
    let vars: HashMap<String, String> = String::from_utf8_lossy(env)
        .lines()
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    match Settings::from_toml_str(text, "fuzz.toml", Some(vars)) {
        Err(SettingsError::Invalid { key, reason, .. }) => {
            assert!(!key.is_empty(), "a refusal without a key: {reason}");
            assert!(!reason.is_empty(), "a refusal of {key} without a reason");
        }
        Err(SettingsError::Load { message, .. }) => {
            assert!(!message.is_empty(), "a load error without a message");
        }
        Ok(settings) => {
            for bus in &settings.buses {
                let _ = bus.plan().load();
                let _ = BusEngine::new(bus, true);
            }
            let _ = linegate::check::report(&settings);
            let _ = RegisterMap::new(&settings).to_markdown();
        }
    }
});
