//! Writing an EDS (CiA 306 §4) for a dictionary: `[FileInfo]`, `[DeviceInfo]`, the three object
//! lists, and one section per object and sub-object. [`read_eds`](super::read_eds) reads the
//! result back into an equal dictionary.

use super::reader::Eds;
use super::value::{format_default, format_value};
use crate::od::{Object, ObjectType, SubObject};
use core::fmt::Write;

fn write_sub(out: &mut String, s: &SubObject, with_object_type: bool) {
    let _ = writeln!(out, "ParameterName={}", s.name);
    if with_object_type {
        let _ = writeln!(out, "ObjectType=0x7");
    }
    let _ = writeln!(out, "DataType=0x{:04X}", s.data_type.code());
    let _ = writeln!(out, "AccessType={}", s.access.as_str());
    if let Some(d) = &s.default {
        let _ = writeln!(out, "DefaultValue={}", format_default(d));
    }
    if let Some(d) = &s.parameter_value {
        let _ = writeln!(out, "ParameterValue={}", format_default(d));
    }
    if let Some(l) = &s.low_limit {
        let _ = writeln!(out, "LowLimit={}", format_value(l));
    }
    if let Some(h) = &s.high_limit {
        let _ = writeln!(out, "HighLimit={}", format_value(h));
    }
    let _ = writeln!(out, "PDOMapping={}", u8::from(s.pdo_mappable));
}

fn write_object(out: &mut String, o: &Object) {
    let _ = writeln!(out, "[{:04X}]", o.index);
    match o.object_type {
        ObjectType::Array | ObjectType::Record => {
            let _ = writeln!(out, "ParameterName={}", o.name);
            let _ = writeln!(out, "ObjectType=0x{:X}", o.object_type as u8);
            let _ = writeln!(out, "SubNumber={}", o.subs.len());
            let _ = writeln!(out);
            for (n, s) in &o.subs {
                let _ = writeln!(out, "[{:04X}sub{:X}]", o.index, n);
                write_sub(out, s, true);
                let _ = writeln!(out);
            }
        }
        ot => {
            if let Some(s) = o.subs.get(&0) {
                let mut s = s.clone();
                s.name = o.name.clone();
                let _ = writeln!(out, "ParameterName={}", s.name);
                let _ = writeln!(out, "ObjectType=0x{:X}", ot as u8);
                let mut body = String::new();
                write_sub(&mut body, &s, false);
                out.push_str(body.split_once('\n').map_or("", |(_, rest)| rest));
            }
            let _ = writeln!(out);
        }
    }
}

/// An object list section and the indices it holds.
type ObjectList = (&'static str, fn(u16) -> bool);

/// The EDS text of `eds` (its file and device info, and every object of its dictionary).
pub fn write_eds(eds: &Eds) -> String {
    let mut out = String::new();
    for (name, pairs) in [
        ("FileInfo", &eds.file_info),
        ("DeviceInfo", &eds.device_info),
    ] {
        let _ = writeln!(out, "[{name}]");
        for (k, v) in pairs {
            let _ = writeln!(out, "{k}={v}");
        }
        let _ = writeln!(out);
    }
    if let Some(n) = eds.node_id {
        let _ = writeln!(out, "[DeviceComissioning]\nNodeID={}\n", n.raw());
    }
    if !eds.dummy_usage.is_empty() {
        let _ = writeln!(out, "[DummyUsage]");
        for i in 1..=7u16 {
            let _ = writeln!(
                out,
                "Dummy{i:04X}={}",
                u8::from(eds.dummy_usage.contains(&i))
            );
        }
        let _ = writeln!(out);
    }
    let objects: Vec<&Object> = eds.od.objects().collect();
    fn mandatory(i: u16) -> bool {
        matches!(i, 0x1000 | 0x1001 | 0x1018)
    }
    fn manufacturer(i: u16) -> bool {
        (0x2000..=0x5FFF).contains(&i)
    }
    fn optional(i: u16) -> bool {
        !mandatory(i) && !manufacturer(i)
    }
    let lists: [ObjectList; 3] = [
        ("MandatoryObjects", mandatory),
        ("OptionalObjects", optional),
        ("ManufacturerObjects", manufacturer),
    ];
    for (name, pick) in lists.iter() {
        let list: Vec<u16> = objects
            .iter()
            .map(|o| o.index)
            .filter(|i| pick(*i))
            .collect();
        let _ = writeln!(out, "[{name}]\nSupportedObjects={}", list.len());
        for (n, i) in list.iter().enumerate() {
            let _ = writeln!(out, "{}=0x{i:04X}", n + 1);
        }
        let _ = writeln!(out);
    }
    for o in objects {
        write_object(&mut out, o);
    }
    out
}
