//! The register map as a PLCopen XML file for CODESYS (`linegate regmap --format codesys`).
//!
//! CODESYS V3 (and the tools built on it) import PLCopen XML (TC6 v2.01) with Project >
//! Import PLCopenXML. The file holds one global variable list, `LINEGATE_MAP`, of constants
//! that a PLC program uses against the Modbus/TCP device it configures for linegate:
//!
//! - per register, its 0-based address (`axis0_status : UINT := 100`), the offset a CODESYS
//!   Modbus channel takes; the comment gives the table, the classic reference, the IEC type,
//!   the scale and unit and the description;
//! - per named bit of a bit register, its mask (`axis0_status_in_position : WORD := 16#0002`);
//! - the same under the unit's own name (`infeed_status`), where that name makes an IEC
//!   identifier distinct from every other.
//!
//! 32-bit values are sent high word first unless the config says `modbus.word_order =
//! "low_first"` (the README's "Modbus/TCP register map"); the comment of each 32-bit register
//! says which, since a little-endian PLC that maps two words onto a DINT or REAL gets the
//! halves swapped unless the order matches. CODESYS stores the GVL in its own PLCopen extension (the `addData`
//! element named `http://www.3s-software.com/plcopenxml/globalvars`), which is where its own
//! export puts a GVL; other PLCopen importers skip what they do not know.

use std::fmt::Write as _;

use super::export::{aliases, bits_of, iec_type, reference};
use super::map::{table_name, Register, RegisterMap};
use crate::settings::{Settings, WordOrder};

/// The global variable list's name.
pub const GVL_NAME: &str = "LINEGATE_MAP";

/// `name` as an IEC 61131-3 identifier: letters, digits and single underscores, not starting
/// with a digit nor ending with an underscore (`axis0.status.in_position` ->
/// `axis0_status_in_position`); None if nothing of it is left.
pub fn identifier(name: &str) -> Option<String> {
    let mut out = String::new();
    for c in name.chars() {
        let c = if c.is_ascii_alphanumeric() { c } else { '_' };
        if c == '_' && (out.is_empty() || out.ends_with('_')) {
            continue;
        }
        out.push(c);
    }
    while out.ends_with('_') {
        out.pop();
    }
    if out.is_empty() {
        return None;
    }
    if out.starts_with(|c: char| c.is_ascii_digit()) {
        out.insert_str(0, "n_");
    }
    Some(out)
}

fn xml_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c if c.is_control() => out.push(' '),
            c => out.push(c),
        }
    }
    out
}

/// One constant of the list.
struct Constant {
    name: String,
    ty: &'static str,
    value: String,
    doc: String,
}

/// The comment of a register's address constant.
fn register_doc(r: &Register, order: WordOrder) -> String {
    let n = r.ty.count();
    let mut doc = format!(
        "{} register {} ({}), {} in {n} register{}",
        table_name(r.table),
        r.address,
        reference(r.table, r.address),
        iec_type(r.ty),
        if n == 1 { "" } else { "s" }
    );
    if r.ty.count() == 2 {
        doc.push_str(match order {
            WordOrder::HighFirst => ", high word first",
            WordOrder::LowFirst => ", low word first",
        });
    }
    if let Some(s) = r.scale {
        let _ = write!(doc, ", 1 count = {s} {}", r.unit);
    } else if !r.unit.is_empty() {
        let _ = write!(doc, ", {}", r.unit);
    }
    let _ = write!(doc, ": {}", r.description);
    doc
}

/// The constants of `map`: each register's address and each named bit's mask, under the map's
/// name and, where it makes a distinct identifier, the unit's own name.
fn constants(map: &RegisterMap, settings: &Settings) -> Vec<Constant> {
    let aliases = aliases(settings);
    let order = settings
        .modbus
        .as_ref()
        .map_or(WordOrder::HighFirst, |m| m.word_order);
    let mut generic = Vec::new();
    let mut named = Vec::new();
    for r in map.registers() {
        let doc = register_doc(r, order);
        let alias = super::export::alias_of(&r.name, &aliases);
        let mut add = |suffix: Option<&str>, ty: &'static str, value: String, doc: &str| {
            let with = |base: &str| match suffix {
                Some(s) => format!("{base}.{s}"),
                None => base.to_string(),
            };
            if let Some(name) = identifier(&with(&r.name)) {
                generic.push(Constant {
                    name,
                    ty,
                    value: value.clone(),
                    doc: doc.to_string(),
                });
            }
            if !alias.is_empty() {
                if let Some(name) = identifier(&with(&alias)) {
                    named.push(Constant {
                        name,
                        ty,
                        value,
                        doc: format!("{} (= {})", doc, with(&r.name)),
                    });
                }
            }
        };
        add(None, "UINT", r.address.to_string(), &doc);
        for (mask, bit) in bits_of(r.field).unwrap_or_default() {
            add(
                Some(bit),
                "WORD",
                format!("16#{mask:04X}"),
                &format!("bit {} of {}", mask.trailing_zeros(), r.name),
            );
        }
    }
    // IEC identifiers are case-insensitive: a unit's own name that collides with any other
    // identifier (an axis named "axis1" that is axis0, two names that differ in case only) is
    // left out, and the map's name stays.
    let mut seen: std::collections::HashSet<String> = generic
        .iter()
        .map(|c| c.name.to_ascii_lowercase())
        .collect();
    let mut twice = std::collections::HashSet::new();
    for c in &named {
        if !seen.insert(c.name.to_ascii_lowercase()) {
            twice.insert(c.name.to_ascii_lowercase());
        }
    }
    generic.extend(
        named
            .into_iter()
            .filter(|c| !twice.contains(&c.name.to_ascii_lowercase())),
    );
    generic
}

/// `YYYY-MM-DDThh:mm:ss` (UTC) of `secs` since the Unix epoch.
fn datetime(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// The map of `settings` as PLCopen XML for CODESYS (see the module's documentation), dated
/// `now_unix_s`.
pub fn to_plcopen(map: &RegisterMap, settings: &Settings, now_unix_s: u64) -> String {
    let when = datetime(now_unix_s);
    let gateway = xml_escape(&settings.gateway_name);
    let mut out = String::new();
    let _ = write!(
        out,
        r#"<?xml version="1.0" encoding="utf-8"?>
<project xmlns="http://www.plcopen.org/xml/tc6_0200">
  <fileHeader companyName="linegate" productName="linegate" productVersion="{version}" creationDateTime="{when}" />
  <contentHeader name="linegate register map of {gateway}" modificationDateTime="{when}">
    <coordinateInfo>
      <fbd><scaling x="1" y="1" /></fbd>
      <ld><scaling x="1" y="1" /></ld>
      <sfc><scaling x="1" y="1" /></sfc>
    </coordinateInfo>
  </contentHeader>
  <types>
    <dataTypes />
    <pous />
  </types>
  <instances>
    <configurations />
  </instances>
  <addData>
    <data name="http://www.3s-software.com/plcopenxml/globalvars" handleUnknown="implementation">
      <globalVars name="{GVL_NAME}" constant="true">
"#,
        version = env!("CARGO_PKG_VERSION"),
    );
    for c in constants(map, settings) {
        let _ = write!(
            out,
            r#"        <variable name="{}">
          <type><{} /></type>
          <initialValue><simpleValue value="{}" /></initialValue>
          <documentation><xhtml xmlns="http://www.w3.org/1999/xhtml">{}</xhtml></documentation>
        </variable>
"#,
            c.name,
            c.ty,
            c.value,
            xml_escape(&c.doc)
        );
    }
    out.push_str(
        r#"      </globalVars>
    </data>
  </addData>
</project>
"#,
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identifiers_are_iec() {
        assert_eq!(
            identifier("axis0.status.in_position").as_deref(),
            Some("axis0_status_in_position")
        );
        assert_eq!(
            identifier("film-feed .status").as_deref(),
            Some("film_feed_status")
        );
        assert_eq!(identifier("2nd__axis_").as_deref(), Some("n_2nd_axis"));
        assert_eq!(identifier("Förderband").as_deref(), Some("F_rderband"));
        assert_eq!(identifier("..."), None);
    }

    #[test]
    fn dates_are_civil() {
        assert_eq!(datetime(0), "1970-01-01T00:00:00");
        assert_eq!(datetime(951_782_400), "2000-02-29T00:00:00");
        assert_eq!(datetime(1_797_292_800 + 3661), "2026-12-15T01:01:01");
    }

    #[test]
    fn xml_special_characters_are_escaped() {
        assert_eq!(xml_escape("a<b & \"c\"\n"), "a&lt;b &amp; &quot;c&quot; ");
    }
}
