//! CAN bus load of a cycle plan: frame lengths on the wire, with worst-case bit stuffing.
//!
//! A classical CAN data frame with `n` data bytes is `8n + 47` bits for an 11-bit identifier
//! (`8n + 67` for 29 bits), counting start of frame, arbitration, control, CRC, delimiters,
//! acknowledge, end of frame and the 3-bit interframe space. Bit stuffing inserts one bit after
//! five equal bits in the stuffed part (start of frame to the end of the CRC: `34 + 8n` bits, or
//! `54 + 8n`), so the worst case adds `floor((34 + 8n - 1) / 4)` bits (Davis, Burns, Bril and
//! Lukkien, "Controller Area Network (CAN) schedulability analysis: refuted, revisited and
//! revised", Real-Time Systems 35, 2007, eq. 1).

/// The identifier length of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdKind {
    /// 11-bit identifier (CAN 2.0A), what CANopen uses.
    Standard,
    /// 29-bit identifier (CAN 2.0B).
    Extended,
}

/// Worst-case length on the wire, in bits, of a data frame with `data_len` bytes (0 to 8),
/// including the interframe space.
pub fn frame_bits_worst_case(kind: IdKind, data_len: usize) -> u32 {
    let n = data_len.min(8) as u32;
    let (overhead, stuffed) = match kind {
        IdKind::Standard => (47, 34),
        IdKind::Extended => (67, 54),
    };
    8 * n + overhead + (stuffed + 8 * n - 1) / 4
}

/// The load a cycle plan puts on a bus (computed by [`crate::plan::CyclePlan::load`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusLoad {
    /// Frames sent every cycle.
    pub frames: usize,
    /// Worst-case bits per cycle, event and heartbeat frames at their highest rate included.
    pub bits: u32,
    /// Fraction of the bus time used, worst case (1.0 = 100 %).
    pub load: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_frame_lengths() {
        // Textbook figures: 8 data bytes, 11-bit id: 111 bits unstuffed, 135 worst case.
        assert_eq!(frame_bits_worst_case(IdKind::Standard, 8), 135);
        assert_eq!(frame_bits_worst_case(IdKind::Standard, 0), 55);
        // 29-bit id, 8 bytes: 131 unstuffed + 29 stuff bits.
        assert_eq!(frame_bits_worst_case(IdKind::Extended, 8), 160);
    }

    #[test]
    fn lengths_grow_with_data_and_clamp_at_eight() {
        for n in 0..8 {
            assert!(
                frame_bits_worst_case(IdKind::Standard, n + 1)
                    > frame_bits_worst_case(IdKind::Standard, n)
            );
        }
        assert_eq!(
            frame_bits_worst_case(IdKind::Standard, 12),
            frame_bits_worst_case(IdKind::Standard, 8)
        );
    }
}
