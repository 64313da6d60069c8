//! Bit-level copy into and out of a PDO payload. CANopen packs mapped objects in mapping order,
//! least significant bit first (CiA 301 §7.2.2.2 with the transfer syntax of §7.1.2).

/// Copies the low `len` bits of `src` (little-endian) into `dst` starting at bit `offset`.
/// Bits beyond `dst` or `src` are ignored.
pub fn put_bits(dst: &mut [u8], offset: usize, len: usize, src: &[u8]) {
    for i in 0..len {
        let Some(byte) = src.get(i / 8) else { return };
        let bit = (byte >> (i % 8)) & 1;
        let at = offset + i;
        let Some(d) = dst.get_mut(at / 8) else { return };
        if bit != 0 {
            *d |= 1 << (at % 8);
        } else {
            *d &= !(1 << (at % 8));
        }
    }
}

/// Reads `len` bits (at most 64) of `src` starting at bit `offset` as a little-endian
/// number; bits beyond `src` read as 0.
pub fn get_bits(src: &[u8], offset: usize, len: usize) -> u64 {
    let mut v = 0u64;
    for i in 0..len.min(64) {
        let at = offset + i;
        let bit = src.get(at / 8).map_or(0, |b| (b >> (at % 8)) & 1);
        v |= u64::from(bit) << i;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn unaligned() {
        let mut b = [0u8; 2];
        put_bits(&mut b, 3, 5, &[0b10110]);
        assert_eq!(b, [0b1011_0000, 0]);
        assert_eq!(get_bits(&b, 3, 5), 0b10110);
    }

    proptest! {
        #[test]
        fn round_trip(offset in 0usize..64, len in 1usize..=64, v in any::<u64>()) {
            let len = len.min(64 - offset);
            prop_assume!(len > 0);
            let mut b = [0u8; 8];
            put_bits(&mut b, offset, len, &v.to_le_bytes());
            let mask = if len == 64 { u64::MAX } else { (1u64 << len) - 1 };
            prop_assert_eq!(get_bits(&b, offset, len), v & mask);
        }
    }
}
