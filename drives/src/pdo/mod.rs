//! Process data objects (CiA 301 §7.2.2): communication parameters (1400h.., 1800h..) and
//! mapping parameters (1600h.., 1A00h..), with packing and unpacking of mapped objects of any
//! bit length. The device-side PDO runtime lives in [`crate::device`]; the master uses
//! [`PdoMapping`] directly to build RPDOs and read TPDOs of its drives.

mod bits;
mod comm;
mod mapping;

pub use bits::{get_bits, put_bits};
pub use comm::{PdoCommParams, TransmissionType};
pub use mapping::{MappingEntry, PdoError, PdoMapping};

/// Communication parameter index of RPDO `n` (0-based): 1400h + n.
pub fn rpdo_comm_index(n: u16) -> u16 {
    0x1400 + n
}
/// Mapping parameter index of RPDO `n`: 1600h + n.
pub fn rpdo_map_index(n: u16) -> u16 {
    0x1600 + n
}
/// Communication parameter index of TPDO `n`: 1800h + n.
pub fn tpdo_comm_index(n: u16) -> u16 {
    0x1800 + n
}
/// Mapping parameter index of TPDO `n`: 1A00h + n.
pub fn tpdo_map_index(n: u16) -> u16 {
    0x1A00 + n
}
