//! Traffic logs in the format of can-utils' `candump -L`: `(seconds.micros) iface ID#DATA`,
//! with `R` for remote frames, 3 hex digits for 11-bit and 8 for 29-bit identifiers. The same
//! format is read back by [`parse_line`], so a log is a replayable fixture.
use std::io::Write;

use drives::{CanFrame, CanId};

use super::{CanTransport, TransportError};
use crate::pacer::MonoTime;

/// One line of a candump log.
pub fn format_line(t: MonoTime, iface: &str, frame: &CanFrame) -> String {
    let id = match frame.id() {
        CanId::Standard(raw) => format!("{raw:03X}"),
        CanId::Extended(raw) => format!("{raw:08X}"),
    };
    let body = if frame.is_remote() {
        format!("R{}", frame.dlc())
    } else {
        frame.data().iter().map(|b| format!("{b:02X}")).collect()
    };
    format!(
        "({}.{:06}) {iface} {id}#{body}",
        t.0 / 1_000_000_000,
        (t.0 / 1000) % 1_000_000
    )
}

/// Why a log line could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("candump line {line}: {reason}")]
pub struct ParseError {
    pub line: usize,
    pub reason: String,
}

/// Parses one line (`line_no` for the error message): time [us], interface, frame.
pub fn parse_line(text: &str, line_no: usize) -> Result<(u64, String, CanFrame), ParseError> {
    let err = |reason: &str| ParseError {
        line: line_no,
        reason: reason.to_string(),
    };
    let mut parts = text.split_whitespace();
    let stamp = parts.next().ok_or_else(|| err("empty line"))?;
    let iface = parts.next().ok_or_else(|| err("no interface"))?;
    let frame = parts.next().ok_or_else(|| err("no frame"))?;
    let stamp = stamp
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .ok_or_else(|| err("time stamp not in parentheses"))?;
    let (secs, micros) = stamp
        .split_once('.')
        .ok_or_else(|| err("time stamp without a dot"))?;
    let secs: u64 = secs.parse().map_err(|_| err("bad seconds"))?;
    if micros.len() != 6 {
        return Err(err("time stamp needs 6 digits of microseconds"));
    }
    let micros: u64 = micros.parse().map_err(|_| err("bad microseconds"))?;
    let (id, body) = frame
        .split_once('#')
        .ok_or_else(|| err("frame without '#'"))?;
    let raw = u32::from_str_radix(id, 16).map_err(|_| err("bad identifier"))?;
    let id = match id.len() {
        3 => CanId::standard(raw as u16)
            .filter(|_| raw <= 0x7FF)
            .ok_or_else(|| err("11-bit identifier out of range"))?,
        8 => CanId::extended(raw).ok_or_else(|| err("29-bit identifier out of range"))?,
        _ => return Err(err("identifier must have 3 or 8 hex digits")),
    };
    let frame = if let Some(dlc) = body.strip_prefix('R') {
        let dlc = if dlc.is_empty() {
            0
        } else {
            dlc.parse().map_err(|_| err("bad remote length"))?
        };
        CanFrame::remote(id, dlc).map_err(|e| err(&e.to_string()))?
    } else {
        if body.len() % 2 != 0 {
            return Err(err("odd number of data digits"));
        }
        let data = (0..body.len())
            .step_by(2)
            .map(|i| {
                body.get(i..i + 2)
                    .and_then(|h| u8::from_str_radix(h, 16).ok())
            })
            .collect::<Option<Vec<u8>>>()
            .ok_or_else(|| err("bad data digits"))?;
        CanFrame::with_id(id, &data).map_err(|e| err(&e.to_string()))?
    };
    Ok((secs * 1_000_000 + micros, iface.to_string(), frame))
}

/// A wrapper that writes every frame sent and received to a candump log.
#[derive(Debug)]
pub struct Recorder<T, W> {
    inner: T,
    log: W,
}

impl<T: CanTransport, W: Write + Send> Recorder<T, W> {
    pub fn new(inner: T, log: W) -> Self {
        Self { inner, log }
    }

    /// The log writer (for example to flush it).
    pub fn log_mut(&mut self) -> &mut W {
        &mut self.log
    }

    fn record(&mut self, frame: &CanFrame) {
        let line = format_line(MonoTime::now(), self.inner.name(), frame);
        // Logging is a debugging aid: a full disk must not stop the bus.
        let _ = writeln!(self.log, "{line}");
    }
}

impl<T: CanTransport, W: Write + Send> CanTransport for Recorder<T, W> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        self.inner.send(frame)?;
        self.record(frame);
        Ok(())
    }

    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        let got = self.inner.recv_until(deadline)?;
        if let Some(f) = &got {
            self.record(f);
        }
        Ok(got)
    }

    fn name(&self) -> &str {
        self.inner.name()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_round_trip() {
        let frames = [
            CanFrame::new(0x080, &[]).unwrap(),
            CanFrame::new(0x601, &[0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]).unwrap(),
            CanFrame::with_id(CanId::extended(0x1ABCDEF0).unwrap(), &[0xCA, 0xFE]).unwrap(),
            CanFrame::remote(CanId::standard(0x701).unwrap(), 1).unwrap(),
        ];
        for (i, f) in frames.iter().enumerate() {
            let line = format_line(MonoTime(1_700_000_000_123_456_789), "vcan0", f);
            let (t, iface, back) = parse_line(&line, i + 1).unwrap();
            assert_eq!(
                (t, iface.as_str(), back),
                (1_700_000_000_123_456, "vcan0", *f),
                "{line}"
            );
        }
        assert_eq!(
            format_line(MonoTime(2_000_001_000), "can0", &frames[1]),
            "(2.000001) can0 601#4018100100000000"
        );
    }

    #[test]
    fn bad_lines_name_the_line_and_never_panic() {
        for bad in [
            "",
            "(1.000000)",
            "(1.000000) vcan0",
            "1.000000 vcan0 123#00",
            "(1.0) vcan0 123#00",
            "(1.000000) vcan0 1234#00",
            "(1.000000) vcan0 800#00",
            "(1.000000) vcan0 123#0",
            "(1.000000) vcan0 123#zz",
            "(1.000000) vcan0 123#000102030405060708",
            "(1.000000) vcan0 123",
            "(x.000000) vcan0 123#00",
            "(1.000000) vcan0 123#Rx",
        ] {
            let e = parse_line(bad, 42).unwrap_err();
            assert_eq!(e.line, 42, "{bad}");
        }
    }
}
