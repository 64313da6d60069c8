//! SDO access to a device's dictionary: the plain dictionary rules plus those of the PDO
//! communication and mapping parameters and of the store command (1010h).

use crate::node_id::CobId;
use crate::od::{AccessType, DefaultValue, ObjectAccess, ObjectDictionary};
use crate::pdo::{MappingEntry, PdoMapping, TransmissionType};
use crate::sdo::SdoAbortCode;

/// SDO access to a device's dictionary with the PDO re-mapping rules of CiA 301 §7.5.2.36/38:
/// a mapping may only change while its PDO is not valid (COB-ID bit 31 set), entries only
/// while sub-index 0 is 0, and writing sub-index 0 validates the entries. Both refusals use
/// 0800 0022h ("because of the present device state"), which the standard leaves open.
pub(super) struct DeviceAccess<'a> {
    pub(super) od: &'a mut ObjectDictionary,
}

/// Store parameters (CiA 301 §7.5.2.13).
pub const STORE_PARAMETERS: u16 = 0x1010;
/// The signature that stores: "save", ASCII in the transfer syntax (65766173h).
pub const SAVE_SIGNATURE: [u8; 4] = *b"save";

/// Stores the values of the parameters sub-index `sub` of 1010h covers (1 all, 2 communication
/// 1000h..1FFFh, 3 application 6000h..9FFFh, 4 manufacturer 2000h..5FFFh) as the values a
/// reset restores: each writable entry's value becomes its configured value. Process data
/// (`rww`, `rwr`) and 1010h/1011h themselves are not parameters.
fn store(od: &mut ObjectDictionary, sub: u8) -> Result<(), SdoAbortCode> {
    let covers = |i: u16| match sub {
        1 => true,
        2 => (0x1000..=0x1FFF).contains(&i),
        3 => (0x6000..=0x9FFF).contains(&i),
        4 => (0x2000..=0x5FFF).contains(&i),
        _ => false,
    };
    if !(1..=4).contains(&sub) {
        return Err(SdoAbortCode::SubIndexDoesNotExist);
    }
    let indices: Vec<u16> = od
        .objects()
        .map(|o| o.index)
        .filter(|&i| covers(i) && i != 0x1010 && i != 0x1011)
        .collect();
    for i in indices {
        let Some(o) = od.object_mut(i) else { continue };
        for s in o.subs.values_mut() {
            let parameter =
                s.access.writable() && !matches!(s.access, AccessType::Rww | AccessType::Rwr);
            if parameter {
                s.parameter_value = Some(DefaultValue::fixed(s.value.clone()));
            }
        }
    }
    Ok(())
}

impl DeviceAccess<'_> {
    fn check_mapping_write(&self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbortCode> {
        let receive = (0x1600..=0x17FF).contains(&index);
        let comm = index - 0x0200;
        let valid = self.od.u32(comm, 1).is_some_and(|c| CobId(c).is_valid());
        if valid {
            return Err(SdoAbortCode::DataTransferDeviceState);
        }
        if sub == 0 {
            let n = *data.first().ok_or(SdoAbortCode::LengthMismatch)?;
            if data.len() != 1 {
                return Err(SdoAbortCode::LengthMismatch);
            }
            if n > 64 {
                return Err(SdoAbortCode::ValueTooHigh);
            }
            let mut entries = Vec::new();
            for s in 1..=n {
                entries.push(MappingEntry::from_u32(
                    self.od.u32(index, s).ok_or(SdoAbortCode::InvalidValue)?,
                ));
            }
            PdoMapping::new(entries).validate(self.od, receive)
        } else if self.od.u32(index, 0).unwrap_or(0) != 0 {
            Err(SdoAbortCode::DataTransferDeviceState)
        } else {
            Ok(())
        }
    }
}

impl ObjectAccess for DeviceAccess<'_> {
    fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoAbortCode> {
        self.od.read(index, sub)
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbortCode> {
        let s = self.od.sub(index, sub)?;
        if !s.access.writable() {
            return Err(SdoAbortCode::ReadOnly);
        }
        if index == STORE_PARAMETERS && sub >= 1 {
            // Only the signature stores; the entry keeps reading the device's capability.
            if data != SAVE_SIGNATURE.as_slice() {
                return Err(SdoAbortCode::DataTransfer);
            }
            return store(self.od, sub);
        }
        if (0x1600..=0x17FF).contains(&index) || (0x1A00..=0x1BFF).contains(&index) {
            self.check_mapping_write(index, sub, data)?;
        }
        let comm = (0x1400..=0x15FF).contains(&index) || (0x1800..=0x19FF).contains(&index);
        if comm && sub == 1 {
            // Bits 0..29 may not change while the PDO exists (bit 31 clear), §7.5.2.35.
            let new =
                u32::from_le_bytes(data.try_into().map_err(|_| SdoAbortCode::LengthMismatch)?);
            if let Some(old) = self.od.u32(index, 1) {
                let ids_differ = (old ^ new) & 0x3FFF_FFFF != 0;
                if CobId(old).is_valid() && CobId(new).is_valid() && ids_differ {
                    return Err(SdoAbortCode::InvalidValue);
                }
            }
        }
        if comm && sub == 2 {
            let b = *data.first().ok_or(SdoAbortCode::LengthMismatch)?;
            if TransmissionType::from_byte(b).is_none() {
                return Err(SdoAbortCode::InvalidValue);
            }
        }
        self.od.write(index, sub, data)
    }

    fn prepare_write(
        &mut self,
        index: u16,
        sub: u8,
        size: Option<usize>,
    ) -> Result<(), SdoAbortCode> {
        self.od.prepare_write(index, sub, size)
    }

    fn data_size(&self, index: u16, sub: u8) -> Option<usize> {
        self.od.data_size(index, sub)
    }
}
