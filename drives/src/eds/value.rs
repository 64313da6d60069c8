//! Value syntax of CiA 306 §4.6: integers in decimal, hexadecimal (`0x`) or octal (leading `0`),
//! `$NODEID` expressions, reals, strings, octet strings as hex digits.

use crate::od::{DataType, DefaultValue, Value};

/// Parses an integer in CiA 306 notation.
pub(crate) fn parse_int(s: &str) -> Option<i128> {
    let s = s.trim();
    let (neg, body) = match s.strip_prefix('-') {
        Some(r) => (true, r.trim_start()),
        None => (false, s.strip_prefix('+').unwrap_or(s)),
    };
    let v = if let Some(h) = body.strip_prefix("0x").or_else(|| body.strip_prefix("0X")) {
        i128::from_str_radix(h, 16).ok()?
    } else if body.len() > 1 && body.starts_with('0') && body.bytes().all(|b| b.is_ascii_digit()) {
        i128::from_str_radix(&body[1..], 8).ok()?
    } else {
        body.parse::<i128>().ok()?
    };
    Some(if neg { -v } else { v })
}

/// Whether the text is written in hexadecimal.
fn is_hex(s: &str) -> bool {
    let s = s.trim().trim_start_matches('-');
    s.starts_with("0x") || s.starts_with("0X")
}

/// Parses a value of `ty`, `None` if it does not fit. Signed types accept a hexadecimal
/// two's-complement spelling (`0xFFFF` for INTEGER16 -1), as vendor files use it.
pub(crate) fn parse_value(ty: DataType, s: &str) -> Option<Value> {
    let s = s.trim();
    match ty {
        DataType::VisibleString => Some(Value::VisibleString(s.to_string())),
        DataType::UnicodeString => Some(Value::UnicodeString(s.encode_utf16().collect())),
        DataType::OctetString | DataType::Domain => {
            let t = s.trim_start_matches("0x");
            let bytes = if !t.is_empty()
                && t.len().is_multiple_of(2)
                && t.bytes().all(|b| b.is_ascii_hexdigit())
            {
                (0..t.len())
                    .step_by(2)
                    .map(|i| u8::from_str_radix(&t[i..i + 2], 16).ok())
                    .collect::<Option<Vec<u8>>>()?
            } else {
                s.as_bytes().to_vec()
            };
            Some(if ty == DataType::Domain {
                Value::Domain(bytes)
            } else {
                Value::OctetString(bytes)
            })
        }
        DataType::Real32 => s
            .parse::<f32>()
            .ok()
            .or_else(|| parse_int(s).map(|v| f32::from_bits(v as u32)))
            .map(Value::Real32),
        DataType::Real64 => s
            .parse::<f64>()
            .ok()
            .or_else(|| parse_int(s).map(|v| f64::from_bits(v as u64)))
            .map(Value::Real64),
        DataType::TimeOfDay | DataType::TimeDifference => {
            let v = parse_int(s)?;
            let ms = (v & 0x0FFF_FFFF) as u32;
            let days = ((v >> 32) & 0xFFFF) as u16;
            Some(if ty == DataType::TimeOfDay {
                Value::TimeOfDay { ms, days }
            } else {
                Value::TimeDifference { ms, days }
            })
        }
        _ => {
            let v = parse_int(s)?;
            Value::from_int(ty, v).or_else(|| {
                let bits = ty.bits()?;
                if ty.is_signed() && is_hex(s) && v >= 0 && v < (1i128 << bits) {
                    Value::from_int(
                        ty,
                        v - (1i128 << bits) * i128::from(v >= 1i128 << (bits - 1)),
                    )
                } else {
                    None
                }
            })
        }
    }
}

/// Parses a `DefaultValue`/`ParameterValue`, with `$NODEID` (any case, either side of `+`).
pub(crate) fn parse_default(ty: DataType, s: &str) -> Option<DefaultValue> {
    let compact: String = s.chars().filter(|c| !c.is_whitespace()).collect();
    let upper = compact.to_ascii_uppercase();
    if let Some(pos) = upper.find("$NODEID") {
        if !(ty.is_signed() || ty.is_unsigned()) {
            return None;
        }
        let rest = format!("{}{}", &compact[..pos], &compact[pos + 7..]);
        let rest = rest.trim_matches('+');
        let offset = if rest.is_empty() {
            Value::zero(ty)
        } else {
            parse_value(ty, rest)?
        };
        return Some(DefaultValue {
            value: offset,
            plus_node_id: true,
        });
    }
    parse_value(ty, s).map(DefaultValue::fixed)
}

/// The CiA 306 spelling of a value (hexadecimal for unsigned integers).
pub(crate) fn format_value(v: &Value) -> String {
    match v {
        Value::VisibleString(s) => s.clone(),
        Value::UnicodeString(u) => String::from_utf16_lossy(u),
        Value::OctetString(b) | Value::Domain(b) => b.iter().map(|x| format!("{x:02X}")).collect(),
        Value::Real32(f) => format!("{f:?}"),
        Value::Real64(f) => format!("{f:?}"),
        Value::TimeOfDay { ms, days } | Value::TimeDifference { ms, days } => {
            format!("0x{:X}", (u64::from(*days) << 32) | u64::from(*ms))
        }
        other => {
            let i = other.as_int().unwrap_or(0);
            if other.data_type().is_signed() {
                i.to_string()
            } else {
                format!("0x{i:X}")
            }
        }
    }
}

/// The CiA 306 spelling of a default.
pub(crate) fn format_default(d: &DefaultValue) -> String {
    if d.plus_node_id {
        format!("$NODEID+{}", format_value(&d.value))
    } else {
        format_value(&d.value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// What the writer spells, the reader reads back (every data type).
        #[test]
        fn format_parse_round_trip(i in proptest::sample::select(DataType::ALL.to_vec()), raw in any::<u64>(),
                                   s in "[!-~][ -~]{0,20}[!-~]", f in any::<f32>(), g in any::<f64>(), node in any::<bool>()) {
            let v = match i {
                DataType::VisibleString => Value::VisibleString(s),
                DataType::UnicodeString => Value::UnicodeString(s.encode_utf16().collect()),
                DataType::OctetString => Value::OctetString(raw.to_le_bytes().to_vec()),
                DataType::Domain => Value::Domain(raw.to_le_bytes().to_vec()),
                DataType::Real32 => Value::Real32(f),
                DataType::Real64 => Value::Real64(g),
                ty => Value::from_bytes(ty, &raw.to_le_bytes()[..ty.bytes().unwrap()]).unwrap(),
            };
            let ty = v.data_type();
            let d = DefaultValue { value: v, plus_node_id: node && (ty.is_signed() || ty.is_unsigned()) };
            let back = parse_default(ty, &format_default(&d)).unwrap();
            // Compare through the transfer syntax so NaN payloads count as equal.
            prop_assert_eq!(back.value.to_bytes(), d.value.to_bytes());
            prop_assert_eq!(back.plus_node_id, d.plus_node_id);
        }
    }

    #[test]
    fn notations() {
        assert_eq!(parse_int("0x1A"), Some(26));
        assert_eq!(parse_int("017"), Some(15));
        assert_eq!(parse_int("0"), Some(0));
        assert_eq!(parse_int("-128"), Some(-128));
        assert_eq!(parse_int("12a"), None);
        assert_eq!(
            parse_value(DataType::Integer16, "0xFFFF"),
            Some(Value::Integer16(-1))
        );
        assert_eq!(parse_value(DataType::Unsigned8, "256"), None);
        let d = parse_default(DataType::Unsigned32, "$NodeID + 0x180").unwrap();
        assert!(d.plus_node_id);
        assert_eq!(d.value, Value::Unsigned32(0x180));
        assert_eq!(
            parse_default(DataType::Unsigned32, "0x200+$NODEID")
                .unwrap()
                .value,
            Value::Unsigned32(0x200)
        );
        assert_eq!(format_default(&d), "$NODEID+0x180");
    }
}
