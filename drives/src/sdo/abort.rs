//! SDO abort codes (CiA 301 §7.2.4.3.17, Table 22 "SDO abort codes").

/// An SDO abort code. The discriminant is the 32-bit code on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum SdoAbortCode {
    /// Toggle bit not alternated.
    ToggleBitNotAlternated = 0x0503_0000,
    /// SDO protocol timed out.
    ProtocolTimedOut = 0x0504_0000,
    /// Client/server command specifier not valid or unknown.
    InvalidCommandSpecifier = 0x0504_0001,
    /// Invalid block size (block mode only).
    InvalidBlockSize = 0x0504_0002,
    /// Invalid sequence number (block mode only).
    InvalidSequenceNumber = 0x0504_0003,
    /// CRC error (block mode only).
    CrcError = 0x0504_0004,
    /// Out of memory.
    OutOfMemory = 0x0504_0005,
    /// Unsupported access to an object.
    UnsupportedAccess = 0x0601_0000,
    /// Attempt to read a write only object.
    WriteOnly = 0x0601_0001,
    /// Attempt to write a read only object.
    ReadOnly = 0x0601_0002,
    /// Object does not exist in the object dictionary.
    ObjectDoesNotExist = 0x0602_0000,
    /// Object cannot be mapped to the PDO.
    NotMappable = 0x0604_0041,
    /// The number and length of the objects to be mapped would exceed PDO length.
    PdoLengthExceeded = 0x0604_0042,
    /// General parameter incompatibility reason.
    ParameterIncompatibility = 0x0604_0043,
    /// General internal incompatibility in the device.
    InternalIncompatibility = 0x0604_0047,
    /// Access failed due to a hardware error.
    HardwareError = 0x0606_0000,
    /// Data type does not match, length of service parameter does not match.
    LengthMismatch = 0x0607_0010,
    /// Data type does not match, length of service parameter too high.
    LengthTooHigh = 0x0607_0012,
    /// Data type does not match, length of service parameter too low.
    LengthTooLow = 0x0607_0013,
    /// Sub-index does not exist.
    SubIndexDoesNotExist = 0x0609_0011,
    /// Invalid value for parameter (download only).
    InvalidValue = 0x0609_0030,
    /// Value of parameter written too high (download only).
    ValueTooHigh = 0x0609_0031,
    /// Value of parameter written too low (download only).
    ValueTooLow = 0x0609_0032,
    /// Maximum value is less than minimum value.
    MaxLessThanMin = 0x0609_0036,
    /// Resource not available: SDO connection.
    ResourceNotAvailable = 0x060A_0023,
    /// General error.
    GeneralError = 0x0800_0000,
    /// Data cannot be transferred or stored to the application.
    DataTransfer = 0x0800_0020,
    /// Data cannot be transferred or stored to the application because of local control.
    DataTransferLocalControl = 0x0800_0021,
    /// Data cannot be transferred or stored to the application because of the present device state.
    DataTransferDeviceState = 0x0800_0022,
    /// Object dictionary dynamic generation fails or no object dictionary is present.
    NoObjectDictionary = 0x0800_0023,
    /// No data available.
    NoDataAvailable = 0x0800_0024,
}

impl SdoAbortCode {
    /// Every code of Table 22.
    pub const ALL: [SdoAbortCode; 31] = {
        use SdoAbortCode::*;
        [
            ToggleBitNotAlternated,
            ProtocolTimedOut,
            InvalidCommandSpecifier,
            InvalidBlockSize,
            InvalidSequenceNumber,
            CrcError,
            OutOfMemory,
            UnsupportedAccess,
            WriteOnly,
            ReadOnly,
            ObjectDoesNotExist,
            NotMappable,
            PdoLengthExceeded,
            ParameterIncompatibility,
            InternalIncompatibility,
            HardwareError,
            LengthMismatch,
            LengthTooHigh,
            LengthTooLow,
            SubIndexDoesNotExist,
            InvalidValue,
            ValueTooHigh,
            ValueTooLow,
            MaxLessThanMin,
            ResourceNotAvailable,
            GeneralError,
            DataTransfer,
            DataTransferLocalControl,
            DataTransferDeviceState,
            NoObjectDictionary,
            NoDataAvailable,
        ]
    };

    /// The code on the wire.
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The named code for `code`, `None` for codes outside Table 22.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.iter().copied().find(|c| c.code() == code)
    }

    /// The description of Table 22.
    pub fn description(self) -> &'static str {
        use SdoAbortCode::*;
        match self {
            ToggleBitNotAlternated => "Toggle bit not alternated",
            ProtocolTimedOut => "SDO protocol timed out",
            InvalidCommandSpecifier => "Client/server command specifier not valid or unknown",
            InvalidBlockSize => "Invalid block size (block mode only)",
            InvalidSequenceNumber => "Invalid sequence number (block mode only)",
            CrcError => "CRC error (block mode only)",
            OutOfMemory => "Out of memory",
            UnsupportedAccess => "Unsupported access to an object",
            WriteOnly => "Attempt to read a write only object",
            ReadOnly => "Attempt to write a read only object",
            ObjectDoesNotExist => "Object does not exist in the object dictionary",
            NotMappable => "Object cannot be mapped to the PDO",
            PdoLengthExceeded => {
                "The number and length of the objects to be mapped would exceed PDO length"
            }
            ParameterIncompatibility => "General parameter incompatibility reason",
            InternalIncompatibility => "General internal incompatibility in the device",
            HardwareError => "Access failed due to a hardware error",
            LengthMismatch => "Data type does not match, length of service parameter does not match",
            LengthTooHigh => "Data type does not match, length of service parameter too high",
            LengthTooLow => "Data type does not match, length of service parameter too low",
            SubIndexDoesNotExist => "Sub-index does not exist",
            InvalidValue => "Invalid value for parameter (download only)",
            ValueTooHigh => "Value of parameter written too high (download only)",
            ValueTooLow => "Value of parameter written too low (download only)",
            MaxLessThanMin => "Maximum value is less than minimum value",
            ResourceNotAvailable => "Resource not available: SDO connection",
            GeneralError => "General error",
            DataTransfer => "Data cannot be transferred or stored to the application",
            DataTransferLocalControl => {
                "Data cannot be transferred or stored to the application because of local control"
            }
            DataTransferDeviceState => {
                "Data cannot be transferred or stored to the application because of the present device state"
            }
            NoObjectDictionary => {
                "Object dictionary dynamic generation fails or no object dictionary is present"
            }
            NoDataAvailable => "No data available",
        }
    }
}

impl core::fmt::Display for SdoAbortCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:#010X} ({})", self.code(), self.description())
    }
}

/// An abort code as received: either one of Table 22 or a code unknown to this crate
/// (manufacturer-specific or newer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReceivedAbort {
    /// A code of Table 22.
    Known(SdoAbortCode),
    /// Any other 32-bit code.
    Unknown(u32),
}

impl ReceivedAbort {
    /// Classifies a raw code.
    pub fn from_code(code: u32) -> Self {
        SdoAbortCode::from_code(code).map_or(ReceivedAbort::Unknown(code), ReceivedAbort::Known)
    }

    /// The raw code.
    pub fn code(self) -> u32 {
        match self {
            ReceivedAbort::Known(c) => c.code(),
            ReceivedAbort::Unknown(c) => c,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_unique_and_round_trips() {
        for (i, c) in SdoAbortCode::ALL.iter().enumerate() {
            assert_eq!(SdoAbortCode::from_code(c.code()), Some(*c));
            assert!(SdoAbortCode::ALL[i + 1..]
                .iter()
                .all(|d| d.code() != c.code()));
        }
        assert_eq!(SdoAbortCode::ReadOnly.code(), 0x0601_0002);
        assert_eq!(
            ReceivedAbort::from_code(0x1234),
            ReceivedAbort::Unknown(0x1234)
        );
    }
}
