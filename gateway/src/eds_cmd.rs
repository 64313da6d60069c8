//! `linegate eds PATH`: formats what `drives::eds` read from a file. No parsing here.

use drives::eds::{pdo_summary, Eds, PdoDirection};
use drives::od::Object;
use std::fmt::Write;

/// The readable summary of a parsed file.
pub fn format_summary(eds: &Eds) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "Device");
    for key in [
        "VendorName",
        "VendorNumber",
        "ProductName",
        "ProductNumber",
        "RevisionNumber",
        "OrderCode",
        "NrOfRXPDO",
        "NrOfTXPDO",
        "LSS_Supported",
    ] {
        if let Some(v) = eds.device_info(key).filter(|v| !v.is_empty()) {
            let _ = writeln!(out, "  {key:<16} {v}");
        }
    }
    if let Some(n) = eds.node_id {
        let _ = writeln!(out, "  {:<16} {n}", "NodeID (DCF)");
    }
    let _ = writeln!(out, "\nObjects ({})", eds.od.len());
    let _ = writeln!(
        out,
        "  {:<9} {:<40} {:<15} {:<6} {:<4} default",
        "index", "name", "type", "access", "map"
    );
    for o in eds.od.objects() {
        format_object(&mut out, o);
    }
    let _ = writeln!(out, "\nPDO mappings");
    for p in pdo_summary(&eds.od) {
        let dir = match p.direction {
            PdoDirection::Receive => "RPDO",
            PdoDirection::Transmit => "TPDO",
        };
        let cob = p.cob_id.map_or_else(|| "-".to_string(), |c| c.to_string());
        let tt = p
            .transmission
            .map_or_else(|| "-".to_string(), |t| format!("{:#04X}", t.to_byte()));
        let _ = writeln!(
            out,
            "  {dir}{:<3} COB-ID {cob:<18} {:<9} transmission {tt}",
            p.number,
            if p.valid { "valid" } else { "not valid" }
        );
        for (e, name) in &p.entries {
            let _ = writeln!(
                out,
                "      {:04X}h.{:02X} {:>2} bit  {}",
                e.index,
                e.sub,
                e.bits,
                name.as_deref().unwrap_or(if e.is_dummy() {
                    "(dummy)"
                } else {
                    "(not in file)"
                })
            );
        }
    }
    out
}

fn format_object(out: &mut String, o: &Object) {
    let single = o.subs.len() == 1 && o.subs.contains_key(&0);
    if !single {
        let _ = writeln!(
            out,
            "  {:04X}h     {:<40} {}",
            o.index,
            o.name,
            o.object_type.name()
        );
    }
    for (n, s) in &o.subs {
        let (id, name) = if single {
            (format!("{:04X}h", o.index), o.name.as_str())
        } else {
            (format!("  .{n:02X}"), s.name.as_str())
        };
        let default = s
            .parameter_value
            .as_ref()
            .or(s.default.as_ref())
            .map_or_else(String::new, |d| d.to_string());
        let _ = writeln!(
            out,
            "  {id:<9} {:<40} {:<15} {:<6} {:<4} {default}",
            truncate(name, 40),
            s.data_type.name(),
            s.access.as_str(),
            if s.pdo_mappable { "yes" } else { "no" },
        );
    }
}

fn truncate(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_string()
    } else {
        s.chars().take(n - 1).chain(['…']).collect()
    }
}
