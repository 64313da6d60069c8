//! Arbitrary controlwords, faults and stops into the drive state machine, its statuswords into
//! the sequencer; the sequencer's own controlwords go back to the drive.
#![no_main]
use drives::cia402::{
    Cia402Drive, Controlword, FaultReactionOption, Goal, QuickStopOption, Sequencer, Statusword,
};
use drives::emcy::EmcyCode;
use drives::Instant;
use libfuzzer_sys::fuzz_target;
use std::time::Duration;

fuzz_target!(|data: &[u8]| {
    let mut d = Cia402Drive::new();
    let mut s = Sequencer::new(Duration::from_millis(5));
    let mut now = Instant::ZERO;
    let mut od = drives::od::ObjectDictionary::new();
    drives::cia402::drive_objects(&mut od);
    for pair in data.chunks(3) {
        let op = pair[0];
        let w = u16::from_le_bytes([*pair.get(1).unwrap_or(&0), *pair.get(2).unwrap_or(&0)]);
        match op % 14 {
            10 => {
                let _ = od.set(0x6040, 0, drives::od::Value::Unsigned16(w));
                d.sync_with_od(&mut od);
            }
            11 => {
                let _ = od.set(0x6060, 0, drives::od::Value::Integer8(w as i8));
                let _ = od.set(0x607A, 0, drives::od::Value::Integer32(i32::from(w)));
                d.sync_with_od(&mut od);
            }
            12 => d.position_reached(),
            13 => d.homing_finished(w & 1 == 0),
            0 => d.initialised(),
            1 => d.handle_controlword(Controlword(w)),
            2 => d.fault(EmcyCode(w)),
            3 => d.motion_stopped(),
            4 => d.clear_fault(),
            5 => d.set_options(
                QuickStopOption::from_i16(w as i16),
                FaultReactionOption::from_i16((w >> 8) as i16),
            ),
            6 => s.request(
                now,
                [
                    Goal::OperationEnabled,
                    Goal::QuickStop,
                    Goal::Disabled,
                    Goal::FaultReset,
                ][usize::from(w % 4)],
            ),
            7 => s.handle_statusword(now, Statusword(w)),
            8 => {
                now = now + Duration::from_micros(u64::from(w));
                s.handle_timeout(now);
            }
            _ => {
                s.handle_statusword(now, d.statusword());
                d.handle_controlword(s.controlword());
            }
        }
        assert!(
            d.statusword().state().is_some(),
            "the drive always reports a valid state"
        );
        while d.poll_event().is_some() {}
        while s.poll_event().is_some() {}
    }
});
