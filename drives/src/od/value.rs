//! Typed values of the object dictionary and their little-endian transfer syntax
//! (CiA 301 §7.1.2: all numeric data types are transferred least significant byte first).

use super::data_type::DataType;

/// A typed value. Integer types narrower than their Rust carrier (24, 40, 48, 56 bits) are
/// kept sign- or zero-extended in the carrier.
#[derive(Debug, Clone, PartialEq)]
#[allow(missing_docs)]
pub enum Value {
    Boolean(bool),
    Integer8(i8),
    Integer16(i16),
    Integer24(i32),
    Integer32(i32),
    Integer40(i64),
    Integer48(i64),
    Integer56(i64),
    Integer64(i64),
    Unsigned8(u8),
    Unsigned16(u16),
    Unsigned24(u32),
    Unsigned32(u32),
    Unsigned40(u64),
    Unsigned48(u64),
    Unsigned56(u64),
    Unsigned64(u64),
    Real32(f32),
    Real64(f64),
    VisibleString(String),
    OctetString(Vec<u8>),
    /// UTF-16 code units.
    UnicodeString(Vec<u16>),
    /// TIME_OF_DAY: milliseconds after midnight (28 bits) and days since 1984-01-01.
    TimeOfDay {
        ms: u32,
        days: u16,
    },
    /// TIME_DIFFERENCE: milliseconds (28 bits) and days.
    TimeDifference {
        ms: u32,
        days: u16,
    },
    Domain(Vec<u8>),
}

fn sign_extend(raw: u64, bits: u32) -> i64 {
    let shift = 64 - bits;
    ((raw << shift) as i64) >> shift
}

fn le_uint(bytes: &[u8]) -> u64 {
    bytes
        .iter()
        .take(8)
        .enumerate()
        .fold(0u64, |acc, (i, b)| acc | (u64::from(*b) << (8 * i)))
}

impl Value {
    /// The data type of this value.
    pub fn data_type(&self) -> DataType {
        use Value::*;
        match self {
            Boolean(_) => DataType::Boolean,
            Integer8(_) => DataType::Integer8,
            Integer16(_) => DataType::Integer16,
            Integer24(_) => DataType::Integer24,
            Integer32(_) => DataType::Integer32,
            Integer40(_) => DataType::Integer40,
            Integer48(_) => DataType::Integer48,
            Integer56(_) => DataType::Integer56,
            Integer64(_) => DataType::Integer64,
            Unsigned8(_) => DataType::Unsigned8,
            Unsigned16(_) => DataType::Unsigned16,
            Unsigned24(_) => DataType::Unsigned24,
            Unsigned32(_) => DataType::Unsigned32,
            Unsigned40(_) => DataType::Unsigned40,
            Unsigned48(_) => DataType::Unsigned48,
            Unsigned56(_) => DataType::Unsigned56,
            Unsigned64(_) => DataType::Unsigned64,
            Real32(_) => DataType::Real32,
            Real64(_) => DataType::Real64,
            VisibleString(_) => DataType::VisibleString,
            OctetString(_) => DataType::OctetString,
            UnicodeString(_) => DataType::UnicodeString,
            TimeOfDay { .. } => DataType::TimeOfDay,
            TimeDifference { .. } => DataType::TimeDifference,
            Domain(_) => DataType::Domain,
        }
    }

    /// The zero / empty value of a type.
    pub fn zero(ty: DataType) -> Value {
        Value::from_int(ty, 0).unwrap_or_else(|| match ty {
            DataType::Real32 => Value::Real32(0.0),
            DataType::Real64 => Value::Real64(0.0),
            DataType::VisibleString => Value::VisibleString(String::new()),
            DataType::OctetString => Value::OctetString(Vec::new()),
            DataType::UnicodeString => Value::UnicodeString(Vec::new()),
            DataType::TimeOfDay => Value::TimeOfDay { ms: 0, days: 0 },
            DataType::TimeDifference => Value::TimeDifference { ms: 0, days: 0 },
            _ => Value::Domain(Vec::new()),
        })
    }

    /// An integer (or BOOLEAN) value of type `ty`, `None` if `v` is out of its range or `ty` is
    /// not an integer type.
    pub fn from_int(ty: DataType, v: i128) -> Option<Value> {
        use DataType as T;
        let bits = ty.bits()?;
        if ty.is_signed() {
            let min = -(1i128 << (bits - 1));
            let max = (1i128 << (bits - 1)) - 1;
            if v < min || v > max {
                return None;
            }
        } else if ty.is_unsigned() {
            if v < 0 || v > (1i128 << bits) - 1 {
                return None;
            }
        } else {
            return None;
        }
        Some(match ty {
            T::Boolean => Value::Boolean(v != 0),
            T::Integer8 => Value::Integer8(v as i8),
            T::Integer16 => Value::Integer16(v as i16),
            T::Integer24 => Value::Integer24(v as i32),
            T::Integer32 => Value::Integer32(v as i32),
            T::Integer40 => Value::Integer40(v as i64),
            T::Integer48 => Value::Integer48(v as i64),
            T::Integer56 => Value::Integer56(v as i64),
            T::Integer64 => Value::Integer64(v as i64),
            T::Unsigned8 => Value::Unsigned8(v as u8),
            T::Unsigned16 => Value::Unsigned16(v as u16),
            T::Unsigned24 => Value::Unsigned24(v as u32),
            T::Unsigned32 => Value::Unsigned32(v as u32),
            T::Unsigned40 => Value::Unsigned40(v as u64),
            T::Unsigned48 => Value::Unsigned48(v as u64),
            T::Unsigned56 => Value::Unsigned56(v as u64),
            T::Unsigned64 => Value::Unsigned64(v as u64),
            _ => return None,
        })
    }

    /// The integer value, for integer and BOOLEAN values.
    pub fn as_int(&self) -> Option<i128> {
        use Value::*;
        Some(match *self {
            Boolean(b) => i128::from(b),
            Integer8(v) => v.into(),
            Integer16(v) => v.into(),
            Integer24(v) | Integer32(v) => v.into(),
            Integer40(v) | Integer48(v) | Integer56(v) | Integer64(v) => v.into(),
            Unsigned8(v) => v.into(),
            Unsigned16(v) => v.into(),
            Unsigned24(v) | Unsigned32(v) => v.into(),
            Unsigned40(v) | Unsigned48(v) | Unsigned56(v) | Unsigned64(v) => v.into(),
            _ => return None,
        })
    }

    /// The value as `f64` for every numeric type (used for limit checks of REAL types).
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Real32(v) => Some(f64::from(v)),
            Value::Real64(v) => Some(v),
            _ => self.as_int().map(|v| v as f64),
        }
    }

    /// The transfer syntax: little-endian, a BOOLEAN in one byte, strings without terminator.
    pub fn to_bytes(&self) -> Vec<u8> {
        use Value::*;
        match self {
            Real32(v) => v.to_le_bytes().to_vec(),
            Real64(v) => v.to_le_bytes().to_vec(),
            VisibleString(s) => s.as_bytes().to_vec(),
            OctetString(b) | Domain(b) => b.clone(),
            UnicodeString(u) => u.iter().flat_map(|c| c.to_le_bytes()).collect(),
            TimeOfDay { ms, days } | TimeDifference { ms, days } => {
                let mut v = (ms & 0x0FFF_FFFF).to_le_bytes().to_vec();
                v.extend_from_slice(&days.to_le_bytes());
                v
            }
            other => {
                let n = other.data_type().bytes().unwrap_or(0);
                let raw = other.as_int().unwrap_or(0) as u64;
                raw.to_le_bytes()[..n].to_vec()
            }
        }
    }

    /// Decodes the transfer syntax of `ty`. Fixed-size types need exactly their size, else `None`.
    pub fn from_bytes(ty: DataType, bytes: &[u8]) -> Option<Value> {
        use DataType as T;
        if let Some(n) = ty.bytes() {
            if bytes.len() != n {
                return None;
            }
        }
        Some(match ty {
            T::Real32 => Value::Real32(f32::from_le_bytes(bytes.try_into().ok()?)),
            T::Real64 => Value::Real64(f64::from_le_bytes(bytes.try_into().ok()?)),
            T::VisibleString => Value::VisibleString(String::from_utf8_lossy(bytes).into_owned()),
            T::OctetString => Value::OctetString(bytes.to_vec()),
            T::Domain => Value::Domain(bytes.to_vec()),
            T::UnicodeString => {
                if !bytes.len().is_multiple_of(2) {
                    return None;
                }
                Value::UnicodeString(
                    bytes
                        .chunks_exact(2)
                        .map(|c| u16::from_le_bytes([c[0], c[1]]))
                        .collect(),
                )
            }
            T::TimeOfDay | T::TimeDifference => {
                let ms = (le_uint(&bytes[..4]) as u32) & 0x0FFF_FFFF;
                let days = le_uint(&bytes[4..6]) as u16;
                if ty == T::TimeOfDay {
                    Value::TimeOfDay { ms, days }
                } else {
                    Value::TimeDifference { ms, days }
                }
            }
            T::Boolean => Value::Boolean(bytes[0] != 0),
            _ => {
                let bits = ty.bits()?;
                let raw = le_uint(bytes);
                let v = if ty.is_signed() {
                    i128::from(sign_extend(raw, bits))
                } else {
                    i128::from(raw)
                };
                Value::from_int(ty, v)?
            }
        })
    }
}

impl core::fmt::Display for Value {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use Value::*;
        match self {
            Boolean(b) => write!(f, "{}", u8::from(*b)),
            Real32(v) => write!(f, "{v}"),
            Real64(v) => write!(f, "{v}"),
            VisibleString(s) => write!(f, "{s:?}"),
            OctetString(b) | Domain(b) => {
                for x in b {
                    write!(f, "{x:02X}")?;
                }
                Ok(())
            }
            UnicodeString(u) => write!(f, "{:?}", String::from_utf16_lossy(u)),
            TimeOfDay { ms, days } | TimeDifference { ms, days } => write!(f, "{days}d {ms}ms"),
            other => {
                let v = other.as_int().unwrap_or(0);
                if other.data_type().is_unsigned() && v > 9 {
                    write!(f, "0x{v:X}")
                } else {
                    write!(f, "{v}")
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn narrow_integers_sign_extend() {
        let v = Value::from_bytes(DataType::Integer24, &[0xFF, 0xFF, 0xFF]).unwrap();
        assert_eq!(v, Value::Integer24(-1));
        assert_eq!(v.to_bytes(), vec![0xFF, 0xFF, 0xFF]);
        assert_eq!(Value::from_int(DataType::Unsigned8, 256), None);
        assert_eq!(Value::from_int(DataType::Integer8, -129), None);
        assert_eq!(Value::from_bytes(DataType::Unsigned16, &[1]), None);
    }

    fn any_int_value() -> impl Strategy<Value = Value> {
        (
            proptest::sample::select(DataType::ALL.to_vec()),
            any::<u64>(),
        )
            .prop_filter_map("integer types", |(ty, raw)| {
                let bits = ty.bits()?;
                if !(ty.is_signed() || ty.is_unsigned()) {
                    return None;
                }
                let masked = if bits == 64 {
                    raw
                } else {
                    raw & ((1u64 << bits) - 1)
                };
                let v = if ty.is_signed() {
                    i128::from(sign_extend(masked, bits))
                } else {
                    i128::from(masked)
                };
                Value::from_int(ty, v)
            })
    }

    proptest! {
        #[test]
        fn integer_round_trip(v in any_int_value()) {
            let ty = v.data_type();
            prop_assert_eq!(Value::from_bytes(ty, &v.to_bytes()), Some(v));
        }

        #[test]
        fn other_round_trip(f in any::<f32>(), d in any::<f64>(), s in "[ -~]{0,40}",
                            o in proptest::collection::vec(any::<u8>(), 0..50),
                            u in proptest::collection::vec(any::<u16>(), 0..20),
                            ms in 0u32..0x0FFF_FFFF, days in any::<u16>()) {
            let r32 = Value::from_bytes(DataType::Real32, &Value::Real32(f).to_bytes()).unwrap();
            prop_assert_eq!(r32.to_bytes(), f.to_le_bytes().to_vec());
            let r64 = Value::from_bytes(DataType::Real64, &Value::Real64(d).to_bytes()).unwrap();
            prop_assert_eq!(r64.to_bytes(), d.to_le_bytes().to_vec());
            for v in [Value::VisibleString(s), Value::OctetString(o.clone()), Value::Domain(o),
                      Value::UnicodeString(u), Value::TimeOfDay { ms, days },
                      Value::TimeDifference { ms, days }] {
                prop_assert_eq!(Value::from_bytes(v.data_type(), &v.to_bytes()), Some(v));
            }
        }
    }
}
