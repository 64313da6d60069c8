//! The drive parameters an axis gets at boot (issue 20): objects of the manufacturer area
//! (2000h..5FFFh) and the device profile (6000h..9FFFh) that the commissioning sets, from a
//! `parameters` list in the configuration and from a DCF's `ParameterValue` entries.
//!
//! Pure: a list entry or a DCF's dictionary in, [`Parameter`]s (an object, its type, the bytes
//! the SDO carries) out. The boot ([`crate::boot::plan`]) writes them after its own
//! configuration, reads them back and optionally stores them (1010h); `linegate check` walks
//! the same steps against the drive's EDS.
//!
//! Not written, from either source (see [`boot_owned`]):
//! - the communication profile area 1000h..1FFFh: the gateway owns the bus (COB-IDs, PDOs,
//!   SYNC, heartbeats, supervision) and the boot sets what it needs; a DCF's 1010h/1011h would
//!   store or restore at every boot. `store_parameters` is the way to store;
//! - the CiA 402 objects the boot writes or maps into its PDOs (6040h, 6060h, 6071h, 6007h,
//!   6085h): the gateway's operation depends on their values.
//!
//! A list entry on one of these is refused when the file is loaded; a DCF's is skipped and
//! listed by `linegate check`, as are its read-only, constant and `rww` (process data written
//! by RPDO) entries.
use std::fmt::Write as _;

use drives::od::{AccessType, DataType, ObjectDictionary, Value};
use drives::NodeId;

use crate::settings::file::ParameterFile;

/// One object written at boot.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    pub index: u16,
    pub sub: u8,
    pub data_type: DataType,
    /// The transfer syntax (CiA 301 §7.1.2, little-endian).
    pub data: Vec<u8>,
    /// Read back after the writes and compared byte for byte.
    pub readback: bool,
    /// Where it comes from, for logs and errors: `parameters[2]`, `DCF drives/knife.dcf`.
    pub origin: String,
}

impl Parameter {
    /// `6065h.00 (parameters[2]: UNSIGNED32 65536)`, for logs and errors.
    pub fn describe(&self) -> String {
        format!(
            "{:04X}h.{:02X} ({}: {} {})",
            self.index,
            self.sub,
            self.origin,
            self.data_type.name(),
            format_value(self.data_type, &self.data)
        )
    }
}

/// A DCF entry that is not written, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    pub index: u16,
    pub sub: u8,
    pub reason: &'static str,
}

/// The bytes of a value of `ty` in words: an integer in decimal (and hexadecimal), a real, a
/// string between quotes, bytes in hexadecimal; bytes that are not a value of `ty` in
/// hexadecimal.
pub fn format_value(ty: DataType, data: &[u8]) -> String {
    let hex = || {
        data.iter()
            .map(|b| format!("{b:02X}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    match Value::from_bytes(ty, data) {
        Some(v) if ty.is_signed() || ty.is_unsigned() => {
            let i = v.as_int().unwrap_or(0);
            if !(-9..=9).contains(&i) {
                format!("{i} ({})", hex())
            } else {
                i.to_string()
            }
        }
        Some(Value::VisibleString(s)) => format!("{s:?}"),
        Some(v @ (Value::Real32(_) | Value::Real64(_))) => v.to_string(),
        Some(_) | None if data.is_empty() => "(no bytes)".into(),
        _ => hex(),
    }
}

/// The CiA 309-3 type names a `parameters` entry takes (those of `linegate sdo`).
const TYPES: &str = "b i8 i16 i32 i64 u8 u16 u32 u64 r32 r64 vs os d";

/// The data type of a CiA 309-3 type name (`x8`..`x64` are the unsigned types).
fn type_by_name(name: &str) -> Option<DataType> {
    use DataType::*;
    Some(match name.to_ascii_lowercase().as_str() {
        "b" => Boolean,
        "i8" => Integer8,
        "i16" => Integer16,
        "i32" => Integer32,
        "i64" => Integer64,
        "u8" | "x8" => Unsigned8,
        "u16" | "x16" => Unsigned16,
        "u32" | "x32" => Unsigned32,
        "u64" | "x64" => Unsigned64,
        "r32" => Real32,
        "r64" => Real64,
        "vs" => VisibleString,
        "os" => OctetString,
        "d" => Domain,
        _ => return None,
    })
}

/// Hexadecimal bytes, optionally separated by spaces (`"01 02 0A"`, `"01020A"`).
fn hex_bytes(text: &str) -> Option<Vec<u8>> {
    let digits: String = text.split_whitespace().collect();
    if !digits.len().is_multiple_of(2) || !digits.bytes().all(|c| c.is_ascii_hexdigit()) {
        return None;
    }
    (0..digits.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&digits[i..i + 2], 16).ok())
        .collect()
}

/// The transfer syntax of `value` as a value of `ty`; the error says what the value must be.
fn encode(ty: DataType, value: &toml::Value) -> Result<Vec<u8>, String> {
    use toml::Value as T;
    let found = match value {
        T::String(s) => format!("the string {s:?}"),
        T::Integer(i) => format!("{i}"),
        T::Float(x) => format!("{x}"),
        T::Boolean(b) => format!("{b}"),
        T::Datetime(d) => format!("the date {d}"),
        T::Array(_) => "an array".into(),
        T::Table(_) => "a table".into(),
    };
    match (ty, value) {
        (DataType::Boolean, T::Boolean(b)) => Ok(vec![u8::from(*b)]),
        (DataType::Boolean, T::Integer(i @ (0 | 1))) => Ok(vec![*i as u8]),
        (DataType::Boolean, _) => Err(format!("is {found}, must be true, false, 0 or 1 (b)")),
        (DataType::Real32, T::Float(_) | T::Integer(_)) => {
            let x = value
                .as_float()
                .unwrap_or_else(|| value.as_integer().unwrap_or(0) as f64);
            let y = x as f32;
            if x.is_finite() && !y.is_finite() {
                return Err(format!("is {found}, out of range for REAL32 (r32)"));
            }
            Ok(y.to_le_bytes().to_vec())
        }
        (DataType::Real64, T::Float(x)) => Ok(x.to_le_bytes().to_vec()),
        (DataType::Real64, T::Integer(i)) => Ok((*i as f64).to_le_bytes().to_vec()),
        (DataType::Real32 | DataType::Real64, _) => Err(format!("is {found}, must be a number")),
        (DataType::VisibleString, T::String(s)) if s.is_ascii() => Ok(s.as_bytes().to_vec()),
        (DataType::VisibleString, _) => Err(format!(
            "is {found}, must be a string of ASCII characters (vs)"
        )),
        (DataType::OctetString | DataType::Domain, T::String(s)) => hex_bytes(s).ok_or_else(|| {
            format!("is {found}, must be hexadecimal bytes, two digits each (\"01 02 0A\")")
        }),
        (DataType::OctetString | DataType::Domain, _) => Err(format!(
            "is {found}, must be a string of hexadecimal bytes (\"01 02 0A\")"
        )),
        (ty, T::Integer(i)) => Value::from_int(ty, i128::from(*i))
            .map(|v| v.to_bytes())
            .ok_or_else(|| {
                let bits = ty.bits().unwrap_or(64);
                let (lo, hi) = if ty.is_signed() {
                    (-(1i128 << (bits - 1)), (1i128 << (bits - 1)) - 1)
                } else {
                    (0, (1i128 << bits) - 1)
                };
                format!("is {i}, out of range for {} ({lo} to {hi})", ty.name())
            }),
        (ty, _) => Err(format!(
            "is {found}, must be an integer ({}; 0x.. for hexadecimal)",
            ty.name()
        )),
    }
}

/// Why the boot does not let a parameter write `index`/`sub`, if it does not.
pub fn boot_owned(index: u16, sub: u8) -> Option<&'static str> {
    let _ = sub;
    match index {
        0x1000..=0x1FFF => Some(
            "is a communication object (1000h..1FFFh): the boot configures the bus itself; use store_parameters to store",
        ),
        0x6040 | 0x6071 => Some("is mapped into the boot's RPDO (controlword, target torque)"),
        0x6060 => Some("is the mode of operation: the gateway runs the drive in CST (10)"),
        0x6007 | 0x6085 => {
            Some("is set by the boot for the drive's reaction to losing the gateway")
        }
        _ => None,
    }
}

/// The `parameters` list of an axis; `key` names an entry's field in a refusal
/// (`key(2, "value")` is `bus[0].axis[1].parameters[2].value`).
pub fn from_list(
    list: &[ParameterFile],
    key: impl Fn(usize, &str) -> String,
) -> Result<Vec<Parameter>, (String, String)> {
    let mut out: Vec<Parameter> = Vec::new();
    for (i, p) in list.iter().enumerate() {
        if let Some(why) = boot_owned(p.index, p.sub) {
            return Err((key(i, "index"), format!("{:#06X} {why}", p.index)));
        }
        let data_type = type_by_name(&p.data_type).ok_or_else(|| {
            (
                key(i, "type"),
                format!("is {:?}, must be one of {TYPES}", p.data_type),
            )
        })?;
        let data = encode(data_type, &p.value).map_err(|e| (key(i, "value"), e))?;
        if data.is_empty() {
            return Err((key(i, "value"), "is empty: nothing to write".into()));
        }
        if let Some(j) = out
            .iter()
            .position(|q| (q.index, q.sub) == (p.index, p.sub))
        {
            return Err((
                key(i, "index"),
                format!(
                    "{:04X}h sub {} is already written by parameters[{j}]",
                    p.index, p.sub
                ),
            ));
        }
        out.push(Parameter {
            index: p.index,
            sub: p.sub,
            data_type,
            data,
            readback: p.readback,
            origin: format!("parameters[{i}]"),
        });
    }
    Ok(out)
}

/// The entries of a DCF's dictionary that have a `ParameterValue`, in index order, as written
/// for the drive at `node` (`$NODEID` resolved with it, not with the DCF's own NodeID, so that
/// one DCF serves identical drives); the entries not written, with the reason. `file` names
/// the DCF in [`Parameter::origin`]. A write-only entry is written without a readback.
pub fn from_dcf(od: &ObjectDictionary, node: NodeId, file: &str) -> (Vec<Parameter>, Vec<Skipped>) {
    let mut params = Vec::new();
    let mut skipped = Vec::new();
    for o in od.objects() {
        for (&sub, s) in &o.subs {
            let Some(pv) = &s.parameter_value else {
                continue;
            };
            let skip = |reason| Skipped {
                index: o.index,
                sub,
                reason,
            };
            if let Some(why) = boot_owned(o.index, sub) {
                skipped.push(skip(why));
            } else if !s.access.writable() {
                skipped.push(skip("is read-only or constant"));
            } else if s.access == AccessType::Rww {
                skipped.push(skip("is process data written by RPDO (rww)"));
            } else {
                let data = pv.resolve(Some(node)).to_bytes();
                if data.is_empty() {
                    skipped.push(skip("has an empty ParameterValue"));
                    continue;
                }
                params.push(Parameter {
                    index: o.index,
                    sub,
                    data_type: s.data_type,
                    data,
                    readback: s.access.readable(),
                    origin: format!("DCF {file}"),
                });
            }
        }
    }
    (params, skipped)
}

/// The parameters of an axis: the DCF's first, then the list's, which win over a DCF entry of
/// the same object (that entry is dropped): a value changed on the laptop without editing the
/// DCF.
pub fn merge(dcf: Vec<Parameter>, list: &[Parameter]) -> Vec<Parameter> {
    let mut out: Vec<Parameter> = dcf
        .into_iter()
        .filter(|d| !list.iter().any(|p| (p.index, p.sub) == (d.index, d.sub)))
        .collect();
    out.extend(list.iter().cloned());
    out
}

/// One line per skipped DCF entry, for `linegate check`.
pub fn format_skipped(skipped: &[Skipped]) -> String {
    let mut out = String::new();
    for s in skipped {
        let _ = writeln!(
            out,
            "      not written: {:04X}h:{:02X} {}",
            s.index, s.sub, s.reason
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(index: u16, ty: &str, value: toml::Value) -> ParameterFile {
        ParameterFile {
            index,
            sub: 0,
            data_type: ty.into(),
            value,
            readback: true,
        }
    }

    fn key(i: usize, f: &str) -> String {
        format!("p[{i}].{f}")
    }

    #[test]
    fn values_are_encoded_by_their_type() {
        use toml::Value as T;
        let cases: &[(&str, T, &[u8])] = &[
            ("u16", T::Integer(250), &[250, 0]),
            ("i8", T::Integer(-2), &[0xFE]),
            ("x32", T::Integer(0x6576_6173), b"save"),
            ("b", T::Boolean(true), &[1]),
            ("r32", T::Integer(2), &2f32.to_le_bytes()),
            ("r64", T::Float(0.5), &0.5f64.to_le_bytes()),
            ("vs", T::String("ab".into()), b"ab"),
            ("d", T::String("01 02 0a".into()), &[1, 2, 10]),
        ];
        for (ty, v, bytes) in cases {
            let p = from_list(&[entry(0x2000, ty, v.clone())], key).unwrap();
            assert_eq!(p[0].data, *bytes, "{ty}");
        }
    }

    #[test]
    fn refusals_name_the_field_and_say_why() {
        use toml::Value as T;
        let refuse = |l: &[ParameterFile]| from_list(l, key).unwrap_err();
        let (k, why) = refuse(&[entry(0x2000, "u8", T::Integer(256))]);
        assert_eq!(k, "p[0].value");
        assert!(
            why.contains("256, out of range for UNSIGNED8 (0 to 255)"),
            "{why}"
        );
        let (k, why) = refuse(&[entry(0x2000, "u16", T::Float(2.5))]);
        assert_eq!(k, "p[0].value");
        assert!(why.contains("must be an integer"), "{why}");
        let (k, why) = refuse(&[entry(0x2000, "int", T::Integer(1))]);
        assert_eq!(k, "p[0].type");
        assert!(why.contains("must be one of b i8"), "{why}");
        let (k, why) = refuse(&[entry(0x1017, "u16", T::Integer(1))]);
        assert_eq!(k, "p[0].index");
        assert!(why.contains("communication object"), "{why}");
        let (k, _) = refuse(&[entry(0x6060, "i8", T::Integer(8))]);
        assert_eq!(k, "p[0].index");
        let (k, why) = refuse(&[
            entry(0x2000, "u8", T::Integer(1)),
            entry(0x2000, "u8", T::Integer(2)),
        ]);
        assert_eq!(k, "p[1].index");
        assert!(why.contains("already written by parameters[0]"), "{why}");
        let (k, _) = refuse(&[entry(0x2000, "d", T::String("0g".into()))]);
        assert_eq!(k, "p[0].value");
    }

    #[test]
    fn values_are_shown_in_words() {
        assert_eq!(format_value(DataType::Unsigned16, &[250, 0]), "250 (FA 00)");
        assert_eq!(format_value(DataType::Integer8, &[0xFE]), "-2");
        assert_eq!(format_value(DataType::VisibleString, b"ab"), "\"ab\"");
        assert_eq!(format_value(DataType::Unsigned16, &[1]), "01");
        assert_eq!(format_value(DataType::Domain, &[]), "(no bytes)");
    }
}
