//! Reading EDS and DCF files (CiA 306 §4) into an [`ObjectDictionary`].

use super::error::{EdsError, EdsErrorKind};
use super::ini::{Entry, Ini, Section};
use super::value::{parse_default, parse_int, parse_value};
use crate::node_id::NodeId;
use crate::od::{
    AccessType, DataType, DefaultValue, Object, ObjectDictionary, ObjectType, SubObject, Value,
};
use std::collections::BTreeMap;

/// A parsed EDS or DCF.
#[derive(Debug, Clone, PartialEq)]
pub struct Eds {
    /// `[FileInfo]` entries in file order.
    pub file_info: Vec<(String, String)>,
    /// `[DeviceInfo]` entries in file order.
    pub device_info: Vec<(String, String)>,
    /// `[DeviceComissioning]` NodeID of a DCF.
    pub node_id: Option<NodeId>,
    /// `[DummyUsage]`: the data type indices (0001h..0007h) the device accepts as dummy entries
    /// of an RPDO mapping (`DummyNNNN=1`, CiA 306 §4.5.4), in ascending order.
    pub dummy_usage: Vec<u16>,
    /// The objects. With a DCF node-ID, `$NODEID` values are resolved.
    pub od: ObjectDictionary,
}

impl Eds {
    /// A `[DeviceInfo]` value (key case-insensitive).
    pub fn device_info(&self, key: &str) -> Option<&str> {
        self.device_info
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(key))
            .map(|(_, v)| v.as_str())
    }

    /// A `[DeviceInfo]` number.
    pub fn device_number(&self, key: &str) -> Option<i128> {
        self.device_info(key).and_then(parse_int)
    }
}

fn index_of(section: &str) -> Option<(u16, Option<u8>)> {
    let up = section.to_ascii_uppercase();
    if up.len() == 4 {
        return u16::from_str_radix(&up, 16).ok().map(|i| (i, None));
    }
    let (idx, sub) = up.split_at_checked(4)?;
    let sub = sub.strip_prefix("SUB")?;
    if sub.is_empty() || sub.len() > 2 {
        return None;
    }
    Some((
        u16::from_str_radix(idx, 16).ok()?,
        Some(u8::from_str_radix(sub, 16).ok()?),
    ))
}

fn int_of(sec: &Section, e: &Entry) -> Result<i128, EdsError> {
    parse_int(&e.value).ok_or_else(|| sec.error(Some(e), EdsErrorKind::Number(e.value.clone())))
}

fn data_type(sec: &Section, required: Option<DataType>) -> Result<DataType, EdsError> {
    match sec.get("DataType") {
        Some(e) => {
            let v = int_of(sec, e)?;
            u16::try_from(v)
                .ok()
                .and_then(DataType::from_code)
                .ok_or_else(|| sec.error(Some(e), EdsErrorKind::DataType(v as u32)))
        }
        None => required.ok_or_else(|| sec.missing("DataType")),
    }
}

fn access(sec: &Section, fallback: Option<AccessType>) -> Result<AccessType, EdsError> {
    match sec.get("AccessType") {
        Some(e) => AccessType::parse(&e.value)
            .ok_or_else(|| sec.error(Some(e), EdsErrorKind::AccessType(e.value.clone()))),
        None => fallback.ok_or_else(|| sec.missing("AccessType")),
    }
}

fn value_of(sec: &Section, key: &str, ty: DataType) -> Result<Option<DefaultValue>, EdsError> {
    match sec.get(key) {
        Some(e) if !e.value.is_empty() => parse_default(ty, &e.value).map(Some).ok_or_else(|| {
            sec.error(
                Some(e),
                EdsErrorKind::Value {
                    value: e.value.clone(),
                    data_type: ty.name(),
                },
            )
        }),
        _ => Ok(None),
    }
}

fn limit_of(sec: &Section, key: &str, ty: DataType) -> Result<Option<Value>, EdsError> {
    match sec.get(key) {
        Some(e) if !e.value.is_empty() => parse_value(ty, &e.value).map(Some).ok_or_else(|| {
            sec.error(
                Some(e),
                EdsErrorKind::Value {
                    value: e.value.clone(),
                    data_type: ty.name(),
                },
            )
        }),
        _ => Ok(None),
    }
}

fn name_of(sec: &Section) -> Result<String, EdsError> {
    sec.get("ParameterName")
        .map(|e| e.value.clone())
        .ok_or_else(|| sec.missing("ParameterName"))
}

fn mappable(sec: &Section) -> Result<bool, EdsError> {
    match sec.get("PDOMapping") {
        Some(e) => Ok(int_of(sec, e)? != 0),
        None => Ok(false),
    }
}

/// A sub-object from its section; `ty`/`acc` are fallbacks from the parent (compact storage).
fn sub_object(
    sec: &Section,
    ty: Option<DataType>,
    acc: Option<AccessType>,
) -> Result<SubObject, EdsError> {
    let data_type = data_type(sec, ty)?;
    let mut s = SubObject::new(name_of(sec)?, data_type, access(sec, acc)?);
    s.pdo_mappable = mappable(sec)?;
    s.default = value_of(sec, "DefaultValue", data_type)?;
    s.parameter_value = value_of(sec, "ParameterValue", data_type)?;
    s.low_limit = limit_of(sec, "LowLimit", data_type)?;
    s.high_limit = limit_of(sec, "HighLimit", data_type)?;
    Ok(s)
}

fn compact_object(
    ini: &Ini,
    sec: &Section,
    index: u16,
    n: u8,
    ot: ObjectType,
) -> Result<Object, EdsError> {
    let ty = data_type(sec, None)?;
    let acc = access(sec, None)?;
    let map = mappable(sec)?;
    let name = name_of(sec)?;
    let names = ini.get(&format!("{index:04X}Name"));
    let values = ini.get(&format!("{index:04X}Value"));
    let mut subs = BTreeMap::new();
    for i in 1..=n {
        let key = i.to_string();
        let sub_name = names
            .and_then(|s| s.get(&key))
            .map_or_else(|| format!("{name}{i}"), |e| e.value.clone());
        let mut s = SubObject::new(sub_name, ty, acc);
        s.pdo_mappable = map;
        s.default = value_of(sec, "DefaultValue", ty)?;
        if let Some(vs) = values {
            if let Some(e) = vs.get(&key) {
                s.default = Some(parse_default(ty, &e.value).ok_or_else(|| {
                    vs.error(
                        Some(e),
                        EdsErrorKind::Value {
                            value: e.value.clone(),
                            data_type: ty.name(),
                        },
                    )
                })?);
            }
        }
        subs.insert(i, s);
    }
    let is_mapping = (0x1600..=0x17FF).contains(&index) || (0x1A00..=0x1BFF).contains(&index);
    let count = match values.and_then(|v| v.get("NrOfEntries").map(|e| (v, e))) {
        Some((v, e)) => int_of(v, e)?,
        None if index == 0x1003 => 0,
        None => i128::from(n),
    };
    let mut s0 = SubObject::new(
        "Highest sub-index supported",
        DataType::Unsigned8,
        if is_mapping || index == 0x1003 {
            AccessType::Rw
        } else {
            AccessType::Ro
        },
    );
    s0.default = Some(DefaultValue::fixed(Value::Unsigned8(
        count.clamp(0, 255) as u8
    )));
    subs.insert(0, s0);
    Ok(Object {
        index,
        name,
        object_type: ot,
        subs,
    })
}

/// Reads an EDS or DCF. Every object section becomes an object; compact storage
/// (`CompactSubObj`, `[xxxxName]`, `[xxxxValue]`) is expanded.
pub fn read_eds(text: &str) -> Result<Eds, EdsError> {
    let ini = Ini::parse(text)?;
    let pairs = |name: &str| {
        ini.get(name)
            .map(|s| {
                s.entries
                    .iter()
                    .map(|e| (e.key.clone(), e.value.clone()))
                    .collect()
            })
            .unwrap_or_default()
    };
    let mut node_id = None;
    if let Some(sec) = ini.get("DeviceComissioning") {
        if let Some(e) = sec.get("NodeID") {
            let v = int_of(sec, e)?;
            node_id = Some(
                u8::try_from(v)
                    .ok()
                    .and_then(|v| NodeId::new(v).ok())
                    .ok_or_else(|| sec.error(Some(e), EdsErrorKind::Number(e.value.clone())))?,
            );
        }
    }
    let mut od = ObjectDictionary::new();
    let mut objects: BTreeMap<u16, (Object, &Section)> = BTreeMap::new();
    for sec in ini.sections.values() {
        let Some((index, None)) = index_of(&sec.name) else {
            continue;
        };
        let ot_code = match sec.get("ObjectType") {
            Some(e) => int_of(sec, e)?,
            None => 7,
        };
        let ot = u8::try_from(ot_code)
            .ok()
            .and_then(ObjectType::from_code)
            .ok_or_else(|| {
                sec.error(
                    sec.get("ObjectType"),
                    EdsErrorKind::ObjectType(ot_code as u32),
                )
            })?;
        let compact = match sec.get("CompactSubObj") {
            Some(e) => int_of(sec, e)?,
            None => 0,
        };
        let obj = match ot {
            ObjectType::Array | ObjectType::Record if compact > 0 => {
                let n = u8::try_from(compact).map_err(|_| {
                    sec.error(
                        sec.get("CompactSubObj"),
                        EdsErrorKind::Number(compact.to_string()),
                    )
                })?;
                compact_object(&ini, sec, index, n, ot)?
            }
            ObjectType::Array | ObjectType::Record => Object {
                index,
                name: name_of(sec)?,
                object_type: ot,
                subs: BTreeMap::new(),
            },
            ObjectType::Domain => Object {
                object_type: ot,
                ..Object::var(
                    index,
                    sub_object(sec, Some(DataType::Domain), Some(AccessType::Rw))?,
                )
            },
            _ => Object::var(index, sub_object(sec, None, None)?),
        };
        objects.insert(index, (obj, sec));
    }
    for sec in ini.sections.values() {
        let Some((index, Some(sub))) = index_of(&sec.name) else {
            continue;
        };
        let Some((obj, _)) = objects.get_mut(&index) else {
            return Err(sec.error(None, EdsErrorKind::OrphanSub));
        };
        if matches!(obj.object_type, ObjectType::Array | ObjectType::Record) {
            obj.subs.insert(sub, sub_object(sec, None, None)?);
        }
    }
    for (_, (mut obj, _)) in objects {
        for s in obj.subs.values_mut() {
            if let Some(d) = s.parameter_value.as_ref().or(s.default.as_ref()) {
                let v = d.resolve(None);
                if v.data_type() == s.data_type {
                    s.value = v;
                }
            }
        }
        od.insert(obj);
    }
    if let Some(n) = node_id {
        od.set_node_id(n);
    }
    let mut dummy_usage: Vec<u16> = ini
        .get("DummyUsage")
        .map(|s| {
            s.entries
                .iter()
                .filter(|e| e.value.trim() == "1")
                .filter_map(|e| {
                    let hex = e
                        .key
                        .get(..5)?
                        .eq_ignore_ascii_case("dummy")
                        .then_some(&e.key[5..])?;
                    u16::from_str_radix(hex, 16).ok()
                })
                .collect()
        })
        .unwrap_or_default();
    dummy_usage.sort_unstable();
    dummy_usage.dedup();
    Ok(Eds {
        file_info: pairs("FileInfo"),
        device_info: pairs("DeviceInfo"),
        node_id,
        dummy_usage,
        od,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINI: &str = "[DeviceInfo]\r\nVendorName=ACME\r\n\r\n[1000]\r\nParameterName=Device type\r\nDataType=0x0007\r\nAccessType=ro\r\nDefaultValue=0x00020192\r\n\r\n[1400]\r\nParameterName=RPDO1\r\nObjectType=0x09\r\nSubNumber=2\r\n\r\n[1400sub0]\r\nParameterName=n\r\nDataType=5\r\nAccessType=const\r\nDefaultValue=1\r\n\r\n[1400Sub1]\r\nParameterName=COB-ID\r\nDataType=0x0007\r\nAccessType=rw\r\nDefaultValue=$NODEID+0x200\r\n";

    #[test]
    fn reads_a_minimal_file() {
        let eds = read_eds(MINI).unwrap();
        assert_eq!(eds.device_info("vendorname"), Some("ACME"));
        assert_eq!(eds.od.u32(0x1000, 0), Some(0x0002_0192));
        assert_eq!(eds.od.u32(0x1400, 1), Some(0x200));
        let mut od = eds.od.clone();
        od.set_node_id(NodeId::new(3).unwrap());
        assert_eq!(od.u32(0x1400, 1), Some(0x203));
    }

    fn err(text: &str) -> EdsError {
        read_eds(text).unwrap_err()
    }

    #[test]
    fn errors_name_line_and_key() {
        let e = err("[1000]\nParameterName=x\nDataType=0x0042\nAccessType=ro\n");
        assert_eq!((e.line, e.key.as_deref()), (3, Some("DataType")));
        assert_eq!(e.kind, EdsErrorKind::DataType(0x42));
        assert_eq!(
            e.to_string(),
            "line 3: [1000] DataType: unknown data type 0x0042"
        );
        let e = err("[1000]\nParameterName=x\nDataType=7\nAccessType=rx\n");
        assert_eq!((e.line, e.kind), (4, EdsErrorKind::AccessType("rx".into())));
        let e = err("[1000]\nParameterName=x\nDataType=5\nAccessType=ro\nDefaultValue=300\n");
        assert_eq!((e.line, e.key.as_deref()), (5, Some("DefaultValue")));
        let e = err("\n\n[1000]\nDataType=5\n");
        assert_eq!(
            (e.line, e.kind, e.key.as_deref()),
            (3, EdsErrorKind::MissingKey, Some("ParameterName"))
        );
        assert_eq!(
            err("[A]\nx=1\n[a]\n").kind,
            EdsErrorKind::DuplicateSection(1)
        );
        assert_eq!(err("x=1\n").kind, EdsErrorKind::OutsideSection);
        assert_eq!(err("[A]\nnonsense\n").line, 2);
        assert_eq!(
            err("[1000sub1]\nParameterName=x\n").kind,
            EdsErrorKind::OrphanSub
        );
    }
}
