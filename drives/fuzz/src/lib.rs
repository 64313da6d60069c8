//! Turns fuzzer bytes into a sequence of bus inputs for the drives state machines.

use drives::{CanFrame, CanId, Instant};

/// One input to a state machine.
#[derive(Debug)]
pub enum Input {
    /// A frame at the current time.
    Frame(CanFrame),
    /// Time passes by this many microseconds, then deadlines are handled.
    Advance(u32),
}

/// Splits `data` into inputs: a tag byte, then an identifier choice and up to 8 data bytes.
/// `ids` are the identifiers the machine listens to; other identifiers come from the bytes.
pub fn inputs(mut data: &[u8], ids: &[u16]) -> Vec<Input> {
    let mut out = Vec::new();
    while let Some((&tag, rest)) = data.split_first() {
        data = rest;
        match tag % 8 {
            0 => {
                let (chunk, rest) = data.split_at(data.len().min(3));
                data = rest;
                let mut b = [0u8; 4];
                b[..chunk.len()].copy_from_slice(chunk);
                out.push(Input::Advance(u32::from_le_bytes(b) % 2_000_000));
            }
            t => {
                let len = usize::from(tag >> 4) % 9;
                let Some((&sel, rest)) = data.split_first() else {
                    break;
                };
                data = rest;
                let (payload, rest) = data.split_at(data.len().min(len));
                data = rest;
                let id = if t == 7 {
                    u16::from(sel) << 3 | u16::from(tag & 0x7)
                } else if ids.is_empty() {
                    u16::from(sel)
                } else {
                    ids[usize::from(sel) % ids.len()]
                };
                let frame = if t == 6 {
                    CanFrame::remote(CanId::Standard(id & 0x7FF), len as u8)
                } else {
                    CanFrame::new(id & 0x7FF, payload)
                };
                if let Ok(f) = frame {
                    out.push(Input::Frame(f));
                }
            }
        }
    }
    out
}

/// Feeds inputs to a [`drives::CanNode`], draining its frames, and returns the final time.
pub fn run_node(node: &mut dyn drives::CanNode, inputs: &[Input]) -> Instant {
    let mut now = Instant::ZERO;
    for i in inputs {
        match i {
            Input::Frame(f) => node.handle_frame(now, f),
            Input::Advance(us) => {
                now = now + std::time::Duration::from_micros(u64::from(*us));
                for _ in 0..64 {
                    match node.poll_timeout() {
                        Some(t) if t <= now => node.handle_timeout(now),
                        _ => break,
                    }
                }
            }
        }
        let mut n = 0;
        while node.poll_transmit().is_some() {
            n += 1;
            assert!(n < 100_000, "unbounded output");
        }
    }
    now
}
