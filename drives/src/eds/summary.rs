//! A description of the PDOs of a dictionary (communication and mapping parameters,
//! CiA 301 §7.5.2.35..38), as a tool shows them.

use crate::node_id::CobId;
use crate::od::{DefaultValue, ObjectDictionary};
use crate::pdo::{MappingEntry, TransmissionType};

/// Receive or transmit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoDirection {
    /// RPDO (1400h/1600h).
    Receive,
    /// TPDO (1800h/1A00h).
    Transmit,
}

/// One PDO as described by a dictionary.
#[derive(Debug, Clone, PartialEq)]
pub struct PdoSummary {
    /// Direction.
    pub direction: PdoDirection,
    /// 1-based PDO number.
    pub number: u16,
    /// The configured or default COB-ID, possibly `$NODEID`-relative.
    pub cob_id: Option<DefaultValue>,
    /// Whether the COB-ID's valid bit (31) is clear.
    pub valid: bool,
    /// Transmission type.
    pub transmission: Option<TransmissionType>,
    /// Mapped entries with the mapped object's name when the dictionary has it.
    pub entries: Vec<(MappingEntry, Option<String>)>,
}

/// The PDOs described by `od`, RPDOs then TPDOs.
pub fn pdo_summary(od: &ObjectDictionary) -> Vec<PdoSummary> {
    let mut out = Vec::new();
    for (direction, comm, map) in [
        (PdoDirection::Receive, 0x1400u16, 0x1600u16),
        (PdoDirection::Transmit, 0x1800, 0x1A00),
    ] {
        for n in 0..512u16 {
            let (Some(_), m) = (od.object(comm + n), od.object(map + n)) else {
                if od.object(map + n).is_none() {
                    continue;
                }
                continue;
            };
            let cfg = |s: u8| {
                od.sub(comm + n, s)
                    .ok()
                    .and_then(|s| s.parameter_value.clone().or_else(|| s.default.clone()))
            };
            let cob_id = cfg(1);
            let valid = cob_id
                .as_ref()
                .and_then(|c| c.value.as_int())
                .is_some_and(|v| CobId(v as u32).is_valid());
            let transmission = cfg(2)
                .and_then(|t| t.value.as_int())
                .and_then(|t| TransmissionType::from_byte(t as u8));
            let mut entries = Vec::new();
            if m.is_some() {
                let count = od.int(map + n, 0).unwrap_or(0).clamp(0, 64) as u8;
                for s in 1..=count {
                    if let Some(v) = od.u32(map + n, s) {
                        let e = MappingEntry::from_u32(v);
                        let name = od.sub(e.index, e.sub).ok().map(|s| {
                            let obj = od.object(e.index).map(|o| o.name.as_str()).unwrap_or("");
                            if e.sub == 0 || obj.is_empty() {
                                s.name.clone()
                            } else {
                                format!("{obj}: {}", s.name)
                            }
                        });
                        entries.push((e, name));
                    }
                }
            }
            out.push(PdoSummary {
                direction,
                number: n + 1,
                cob_id,
                valid,
                transmission,
                entries,
            });
        }
    }
    out
}
