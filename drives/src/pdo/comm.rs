//! PDO communication parameters (CiA 301 §7.5.2.35 RPDO, §7.5.2.37 TPDO): sub 1 COB-ID
//! (bit 31 not valid, bit 30 RTR not allowed, bit 29 frame), sub 2 transmission type,
//! sub 3 inhibit time (100 µs), sub 5 event timer (ms), sub 6 SYNC start value.

use crate::node_id::CobId;
use crate::od::ObjectDictionary;

/// Transmission type, sub-index 2 (§7.2.2.2.4, Table 71).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TransmissionType {
    /// 00h: synchronous, acyclic (TPDO: on SYNC after an event).
    SynchronousAcyclic,
    /// 01h..F0h: synchronous, every n-th SYNC.
    SynchronousCyclic(u8),
    /// FCh: RTR-only, synchronous.
    RtrSynchronous,
    /// FDh: RTR-only, event-driven.
    RtrEvent,
    /// FEh: event-driven, manufacturer-specific.
    EventManufacturer,
    /// FFh: event-driven, device-profile-specific.
    EventProfile,
}

impl TransmissionType {
    /// From the byte; F1h..FBh are reserved.
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            0x00 => TransmissionType::SynchronousAcyclic,
            0x01..=0xF0 => TransmissionType::SynchronousCyclic(b),
            0xFC => TransmissionType::RtrSynchronous,
            0xFD => TransmissionType::RtrEvent,
            0xFE => TransmissionType::EventManufacturer,
            0xFF => TransmissionType::EventProfile,
            _ => return None,
        })
    }

    /// The byte.
    pub fn to_byte(self) -> u8 {
        match self {
            TransmissionType::SynchronousAcyclic => 0x00,
            TransmissionType::SynchronousCyclic(n) => n,
            TransmissionType::RtrSynchronous => 0xFC,
            TransmissionType::RtrEvent => 0xFD,
            TransmissionType::EventManufacturer => 0xFE,
            TransmissionType::EventProfile => 0xFF,
        }
    }

    /// Whether the PDO is tied to SYNC.
    pub fn is_synchronous(self) -> bool {
        matches!(
            self,
            TransmissionType::SynchronousAcyclic
                | TransmissionType::SynchronousCyclic(_)
                | TransmissionType::RtrSynchronous
        )
    }

    /// Whether the PDO is event-driven.
    pub fn is_event(self) -> bool {
        matches!(
            self,
            TransmissionType::EventManufacturer | TransmissionType::EventProfile
        )
    }
}

/// The communication parameters of one PDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoCommParams {
    /// Sub 1.
    pub cob_id: CobId,
    /// Sub 2.
    pub transmission: TransmissionType,
    /// Sub 3: inhibit time in 100 µs (TPDO).
    pub inhibit_100us: u16,
    /// Sub 5: event timer in ms (TPDO: max period; RPDO: deadline monitoring). 0 = off.
    pub event_timer_ms: u16,
    /// Sub 6: SYNC start value (TPDO); 0 = not used.
    pub sync_start: u8,
}

impl PdoCommParams {
    /// Reads the parameters at `index`; missing sub-indices take their CiA 301 defaults.
    /// `None` when there is no COB-ID entry or the transmission type is reserved.
    pub fn from_od(od: &ObjectDictionary, index: u16) -> Option<Self> {
        let cob_id = CobId(od.u32(index, 1)?);
        let transmission = TransmissionType::from_byte(od.u32(index, 2).unwrap_or(0xFF) as u8)?;
        Some(PdoCommParams {
            cob_id,
            transmission,
            inhibit_100us: od.u32(index, 3).unwrap_or(0) as u16,
            event_timer_ms: od.u32(index, 5).unwrap_or(0) as u16,
            sync_start: od.u32(index, 6).unwrap_or(0) as u8,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transmission_types() {
        for b in 0..=255u8 {
            match TransmissionType::from_byte(b) {
                Some(t) => assert_eq!(t.to_byte(), b),
                None => assert!((0xF1..=0xFB).contains(&b)),
            }
        }
        assert!(TransmissionType::SynchronousCyclic(4).is_synchronous());
        assert!(TransmissionType::EventProfile.is_event());
    }
}
