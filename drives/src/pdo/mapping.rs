//! PDO mapping parameters (CiA 301 §7.5.2.36 RPDO, §7.5.2.38 TPDO): sub 0 the number of mapped
//! objects, subs 1..=64 entries of index (bits 31..16), sub-index (15..8), length in bits (7..0).

use super::bits::{get_bits, put_bits};
use crate::od::{DataType, ObjectDictionary, Value};
use crate::sdo::SdoAbortCode;
use thiserror::Error;

/// One mapping entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MappingEntry {
    /// Mapped object index (0001h..0007h: dummy entry, RPDO only).
    pub index: u16,
    /// Mapped sub-index.
    pub sub: u8,
    /// Length in bits, 1..=64.
    pub bits: u8,
}

impl MappingEntry {
    /// From the 32-bit entry.
    pub fn from_u32(v: u32) -> Self {
        MappingEntry {
            index: (v >> 16) as u16,
            sub: (v >> 8) as u8,
            bits: v as u8,
        }
    }

    /// The 32-bit entry.
    pub fn to_u32(self) -> u32 {
        u32::from(self.index) << 16 | u32::from(self.sub) << 8 | u32::from(self.bits)
    }

    /// Whether this is a dummy entry (a data-type index, §7.4.7).
    pub fn is_dummy(self) -> bool {
        (0x0001..=0x0007).contains(&self.index)
    }
}

/// A PDO that could not be packed or unpacked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum PdoError {
    /// The received PDO is shorter than its mapping (EMCY 8210h).
    #[error("PDO of {got} bytes is shorter than its mapping ({need} bytes)")]
    TooShort {
        /// Bytes needed.
        need: usize,
        /// Bytes received.
        got: usize,
    },
    /// A mapped object is missing or cannot be mapped.
    #[error("mapped object {index:04X}h.{sub} unusable: {code}")]
    Object {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Why.
        code: SdoAbortCode,
    },
}

/// The mapping of one PDO.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct PdoMapping {
    /// The entries in order.
    pub entries: Vec<MappingEntry>,
}

impl PdoMapping {
    /// A mapping of `entries`.
    pub fn new(entries: impl IntoIterator<Item = MappingEntry>) -> Self {
        PdoMapping {
            entries: entries.into_iter().collect(),
        }
    }

    /// Reads the active mapping at `index` (sub 0 entries).
    pub fn from_od(od: &ObjectDictionary, index: u16) -> Self {
        let n = od.u32(index, 0).unwrap_or(0).min(64) as u8;
        PdoMapping::new(
            (1..=n)
                .filter_map(|s| od.u32(index, s))
                .map(MappingEntry::from_u32),
        )
    }

    /// Sum of the mapped lengths in bits.
    pub fn total_bits(&self) -> usize {
        self.entries.iter().map(|e| usize::from(e.bits)).sum()
    }

    /// Bytes of the PDO.
    pub fn len_bytes(&self) -> usize {
        self.total_bits().div_ceil(8)
    }

    /// Checks the mapping against a dictionary (§7.5.2.36): every object exists (0602 0000h),
    /// is mappable (0604 0041h) with a length not above its own, and the total fits 64 bits
    /// (0604 0042h). `receive` is true for an RPDO (objects must be writable, dummies allowed).
    pub fn validate(&self, od: &ObjectDictionary, receive: bool) -> Result<(), SdoAbortCode> {
        if self.total_bits() > 64 {
            return Err(SdoAbortCode::PdoLengthExceeded);
        }
        for e in &self.entries {
            if e.bits == 0 {
                return Err(SdoAbortCode::NotMappable);
            }
            if e.is_dummy() && receive {
                continue;
            }
            let s = od.sub(e.index, e.sub)?;
            let fits = s
                .data_type
                .bits()
                .map_or(e.bits % 8 == 0, |b| u32::from(e.bits) <= b);
            let dir_ok = if receive {
                s.access.writable()
            } else {
                s.access.readable()
            };
            if !s.pdo_mappable || !fits || !dir_ok {
                return Err(SdoAbortCode::NotMappable);
            }
        }
        Ok(())
    }

    /// Packs the mapped objects with their transfer syntax given by `value_of`.
    pub fn pack_with(
        &self,
        mut value_of: impl FnMut(MappingEntry) -> Result<Vec<u8>, SdoAbortCode>,
    ) -> Result<Vec<u8>, PdoError> {
        let mut buf = [0u8; 8];
        let mut off = 0usize;
        for e in &self.entries {
            let bits = usize::from(e.bits);
            if off + bits > 64 {
                return Err(PdoError::Object {
                    index: e.index,
                    sub: e.sub,
                    code: SdoAbortCode::PdoLengthExceeded,
                });
            }
            if !e.is_dummy() {
                let bytes = value_of(*e).map_err(|code| PdoError::Object {
                    index: e.index,
                    sub: e.sub,
                    code,
                })?;
                put_bits(&mut buf, off, bits, &bytes);
            }
            off += bits;
        }
        Ok(buf[..off.div_ceil(8)].to_vec())
    }

    /// Packs the mapped objects' current values in `od`.
    pub fn pack(&self, od: &ObjectDictionary) -> Result<Vec<u8>, PdoError> {
        self.pack_with(|e| od.sub(e.index, e.sub).map(|s| s.value.to_bytes()))
    }

    /// Splits a received PDO into the raw bits of each non-dummy entry.
    pub fn unpack_with(
        &self,
        data: &[u8],
        mut each: impl FnMut(MappingEntry, u64),
    ) -> Result<(), PdoError> {
        let need = self.len_bytes();
        if data.len() < need || need > 8 {
            return Err(PdoError::TooShort {
                need,
                got: data.len(),
            });
        }
        let mut off = 0usize;
        for e in &self.entries {
            let bits = usize::from(e.bits);
            if !e.is_dummy() {
                each(*e, get_bits(data, off, bits));
            }
            off += bits;
        }
        Ok(())
    }

    /// Writes a received PDO into `od` (sign-extending entries shorter than a signed type).
    /// Nothing is written unless every entry is usable.
    pub fn unpack(&self, data: &[u8], od: &mut ObjectDictionary) -> Result<(), PdoError> {
        let mut values = Vec::with_capacity(self.entries.len());
        let mut err = None;
        self.unpack_with(data, |e, raw| {
            if err.is_some() {
                return;
            }
            match od.sub(e.index, e.sub) {
                Ok(s) => match value_from_bits(s.data_type, raw, e.bits) {
                    Some(v) => values.push((e, v)),
                    None => err = Some((e, SdoAbortCode::NotMappable)),
                },
                Err(code) => err = Some((e, code)),
            }
        })?;
        if let Some((e, code)) = err {
            return Err(PdoError::Object {
                index: e.index,
                sub: e.sub,
                code,
            });
        }
        for (e, v) in values {
            let _ = od.set(e.index, e.sub, v);
        }
        Ok(())
    }
}

/// The value of type `ty` from `bits` raw bits.
pub(crate) fn value_from_bits(ty: DataType, raw: u64, bits: u8) -> Option<Value> {
    let bits = u32::from(bits).min(64);
    let raw = if bits == 64 {
        raw
    } else {
        raw & ((1u64 << bits) - 1)
    };
    if ty.is_signed() || ty.is_unsigned() {
        let v = if ty.is_signed() && bits < 64 && bits > 0 && (raw >> (bits - 1)) & 1 == 1 {
            i128::from(raw) - (1i128 << bits)
        } else {
            i128::from(raw)
        };
        return Value::from_int(ty, v);
    }
    let n = ty.bytes().unwrap_or(bits.div_ceil(8) as usize);
    let bytes = &raw.to_le_bytes()[..n.min(8)];
    Value::from_bytes(ty, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::od::{AccessType, Object, SubObject};
    use proptest::prelude::*;

    fn od() -> ObjectDictionary {
        let mut od = ObjectDictionary::new();
        od.insert(Object::var(
            0x6040,
            SubObject::new("cw", DataType::Unsigned16, AccessType::Rww).mappable(),
        ));
        od.insert(Object::var(
            0x607A,
            SubObject::new("target", DataType::Integer32, AccessType::Rww).mappable(),
        ));
        od.insert(Object::var(
            0x2001,
            SubObject::new("flag", DataType::Boolean, AccessType::Rww).mappable(),
        ));
        od.insert(Object::var(
            0x2002,
            SubObject::new("i8", DataType::Integer8, AccessType::Rww).mappable(),
        ));
        od.insert(Object::var(
            0x2003,
            SubObject::new("no", DataType::Unsigned8, AccessType::Rw),
        ));
        od
    }

    #[test]
    fn validation_codes() {
        let od = od();
        let m = |v: &[u32]| PdoMapping::new(v.iter().map(|x| MappingEntry::from_u32(*x)));
        assert_eq!(m(&[0x6040_0010, 0x607A_0020]).validate(&od, true), Ok(()));
        assert_eq!(
            m(&[0x6041_0010]).validate(&od, true),
            Err(SdoAbortCode::ObjectDoesNotExist)
        );
        assert_eq!(
            m(&[0x2003_0008]).validate(&od, true),
            Err(SdoAbortCode::NotMappable)
        );
        assert_eq!(
            m(&[0x607A_0020, 0x607A_0020, 0x6040_0010]).validate(&od, true),
            Err(SdoAbortCode::PdoLengthExceeded)
        );
        assert_eq!(m(&[0x0005_0008, 0x6040_0010]).validate(&od, true), Ok(()));
        assert_eq!(
            m(&[0x0005_0008]).validate(&od, false),
            Err(SdoAbortCode::ObjectDoesNotExist)
        );
    }

    #[test]
    fn odd_bit_lengths_sign_extend() {
        let mut od = od();
        // 1-bit flag, 8-bit dummy, 5-bit signed value -3.
        let m = PdoMapping::new([
            MappingEntry {
                index: 0x2001,
                sub: 0,
                bits: 1,
            },
            MappingEntry {
                index: 0x0005,
                sub: 0,
                bits: 8,
            },
            MappingEntry {
                index: 0x2002,
                sub: 0,
                bits: 5,
            },
        ]);
        let data = [0b1111_1011, 0b0011_1010];
        m.unpack(&data, &mut od).unwrap();
        assert_eq!(od.value(0x2001, 0), Some(&Value::Boolean(true)));
        assert_eq!(od.value(0x2002, 0), Some(&Value::Integer8(-3)));
        assert_eq!(
            m.unpack(&data[..1], &mut od),
            Err(PdoError::TooShort { need: 2, got: 1 })
        );
    }

    proptest! {
        #[test]
        fn pack_unpack_round_trip(cw in any::<u16>(), t in any::<i32>(), flag in any::<bool>(), v in -16i8..16) {
            let mut a = od();
            a.set(0x6040, 0, Value::Unsigned16(cw)).unwrap();
            a.set(0x607A, 0, Value::Integer32(t)).unwrap();
            a.set(0x2001, 0, Value::Boolean(flag)).unwrap();
            a.set(0x2002, 0, Value::Integer8(v)).unwrap();
            let m = PdoMapping::new([
                MappingEntry { index: 0x2001, sub: 0, bits: 1 },
                MappingEntry { index: 0x6040, sub: 0, bits: 16 },
                MappingEntry { index: 0x2002, sub: 0, bits: 5 },
                MappingEntry { index: 0x607A, sub: 0, bits: 32 },
            ]);
            let data = m.pack(&a).unwrap();
            prop_assert_eq!(data.len(), 7);
            let mut b = od();
            m.unpack(&data, &mut b).unwrap();
            prop_assert_eq!(a, b);
        }

        #[test]
        fn entry_round_trip(v in any::<u32>()) {
            prop_assert_eq!(MappingEntry::from_u32(v).to_u32(), v);
        }
    }
}
