//! The candump log format of can-utils (`candump -L`): `(seconds.micros) iface ID#DATA`,
//! with `ID` 3 hex digits (11-bit) or 8 (29-bit), and `R` plus an optional length for a remote
//! frame. A log of our own bus traffic is a fixture and a debugging aid; the virtual-clock
//! tests can print one, and logs from vcan0 can be replayed frame by frame.

use crate::frame::{CanFrame, CanId};
use crate::time::Instant;
use thiserror::Error;

/// A line that is not a candump record.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("not a candump record: {0:?}")]
pub struct CandumpError(pub String);

/// `ID#DATA` of a frame.
pub fn format_frame(f: &CanFrame) -> String {
    let mut s = match f.id() {
        CanId::Standard(id) => format!("{id:03X}#"),
        CanId::Extended(id) => format!("{id:08X}#"),
    };
    if f.is_remote() {
        s.push('R');
        if f.dlc() > 0 {
            s.push_str(&f.dlc().to_string());
        }
    } else {
        for b in f.data() {
            s.push_str(&format!("{b:02X}"));
        }
    }
    s
}

/// A full `candump -L` line.
pub fn format_line(at: Instant, iface: &str, f: &CanFrame) -> String {
    let us = at.as_micros();
    format!(
        "({}.{:06}) {iface} {}",
        us / 1_000_000,
        us % 1_000_000,
        format_frame(f)
    )
}

/// Parses `ID#DATA`.
pub fn parse_frame(s: &str) -> Result<CanFrame, CandumpError> {
    let err = || CandumpError(s.to_string());
    let (id, data) = s.trim().split_once('#').ok_or_else(err)?;
    let raw = u32::from_str_radix(id, 16).map_err(|_| err())?;
    let id = match id.len() {
        3 => CanId::standard(raw as u16).filter(|_| raw <= 0x7FF),
        8 => CanId::extended(raw),
        _ => None,
    }
    .ok_or_else(err)?;
    if let Some(len) = data.strip_prefix('R') {
        let len = if len.is_empty() {
            0
        } else {
            len.parse::<u8>().map_err(|_| err())?
        };
        return CanFrame::remote(id, len).map_err(|_| err());
    }
    if data.len() % 2 != 0 || !data.is_ascii() {
        return Err(err());
    }
    let bytes = (0..data.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&data[i..i + 2], 16).map_err(|_| err()))
        .collect::<Result<Vec<u8>, _>>()?;
    CanFrame::with_id(id, &bytes).map_err(|_| err())
}

/// Parses a `candump -L` line into time, interface and frame.
pub fn parse_line(line: &str) -> Result<(Instant, String, CanFrame), CandumpError> {
    let err = || CandumpError(line.to_string());
    let mut parts = line.split_whitespace();
    let ts = parts.next().ok_or_else(err)?;
    let ts = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(err)?;
    let (sec, frac) = ts.split_once('.').ok_or_else(err)?;
    let sec: u64 = sec.parse().map_err(|_| err())?;
    if frac.len() != 6 {
        return Err(err());
    }
    let us: u64 = frac.parse().map_err(|_| err())?;
    let iface = parts.next().ok_or_else(err)?.to_string();
    let frame = parse_frame(parts.next().ok_or_else(err)?)?;
    let at = Instant(
        sec.checked_mul(1_000_000)
            .and_then(|s| s.checked_add(us))
            .ok_or_else(err)?,
    );
    Ok((at, iface, frame))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn examples() {
        let (t, i, f) = parse_line("(1700000000.000123) vcan0 605#4000100000000000").unwrap();
        assert_eq!(t, Instant(1_700_000_000_000_123));
        assert_eq!(i, "vcan0");
        assert_eq!(
            f,
            CanFrame::new(0x605, &[0x40, 0, 0x10, 0, 0, 0, 0, 0]).unwrap()
        );
        assert_eq!(
            parse_frame("181#R8").unwrap(),
            CanFrame::remote(CanId::Standard(0x181), 8).unwrap()
        );
        assert!(parse_frame("800#").is_err());
        assert!(parse_frame("123#ABC").is_err());
        assert!(parse_frame("123#é0").is_err());
        assert!(parse_frame("123#000000000000000000").is_err());
    }

    proptest! {
        #[test]
        fn round_trip(ext in any::<bool>(), id in 0u32..0x1FFF_FFFF, data in proptest::collection::vec(any::<u8>(), 0..=8),
                      rtr in any::<bool>(), us in any::<u32>()) {
            let id = if ext { CanId::Extended(id) } else { CanId::Standard((id & 0x7FF) as u16) };
            let f = if rtr { CanFrame::remote(id, data.len() as u8).unwrap() } else { CanFrame::with_id(id, &data).unwrap() };
            let line = format_line(Instant(u64::from(us)), "vcan0", &f);
            prop_assert_eq!(parse_line(&line), Ok((Instant(u64::from(us)), "vcan0".to_string(), f)));
        }
    }
}
