//! Static data types of the object dictionary (CiA 301 §7.4.7, Table 44: indices 0001h..001Bh).

/// A CiA 301 basic data type, numbered as its object index in the dictionary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u16)]
#[allow(missing_docs)]
pub enum DataType {
    Boolean = 0x0001,
    Integer8 = 0x0002,
    Integer16 = 0x0003,
    Integer32 = 0x0004,
    Unsigned8 = 0x0005,
    Unsigned16 = 0x0006,
    Unsigned32 = 0x0007,
    Real32 = 0x0008,
    VisibleString = 0x0009,
    OctetString = 0x000A,
    UnicodeString = 0x000B,
    TimeOfDay = 0x000C,
    TimeDifference = 0x000D,
    Domain = 0x000F,
    Integer24 = 0x0010,
    Real64 = 0x0011,
    Integer40 = 0x0012,
    Integer48 = 0x0013,
    Integer56 = 0x0014,
    Integer64 = 0x0015,
    Unsigned24 = 0x0016,
    Unsigned40 = 0x0018,
    Unsigned48 = 0x0019,
    Unsigned56 = 0x001A,
    Unsigned64 = 0x001B,
}

impl DataType {
    /// Every data type, in index order.
    pub const ALL: [DataType; 25] = [
        DataType::Boolean,
        DataType::Integer8,
        DataType::Integer16,
        DataType::Integer32,
        DataType::Unsigned8,
        DataType::Unsigned16,
        DataType::Unsigned32,
        DataType::Real32,
        DataType::VisibleString,
        DataType::OctetString,
        DataType::UnicodeString,
        DataType::TimeOfDay,
        DataType::TimeDifference,
        DataType::Domain,
        DataType::Integer24,
        DataType::Real64,
        DataType::Integer40,
        DataType::Integer48,
        DataType::Integer56,
        DataType::Integer64,
        DataType::Unsigned24,
        DataType::Unsigned40,
        DataType::Unsigned48,
        DataType::Unsigned56,
        DataType::Unsigned64,
    ];

    /// The data type with index `code`.
    pub fn from_code(code: u16) -> Option<Self> {
        Self::ALL.iter().copied().find(|t| *t as u16 == code)
    }

    /// The index of this type.
    pub fn code(self) -> u16 {
        self as u16
    }

    /// Size in bits for fixed-size types, `None` for strings and domains.
    pub fn bits(self) -> Option<u32> {
        use DataType::*;
        Some(match self {
            Boolean => 1,
            Integer8 | Unsigned8 => 8,
            Integer16 | Unsigned16 => 16,
            Integer24 | Unsigned24 => 24,
            Integer32 | Unsigned32 | Real32 => 32,
            Integer40 | Unsigned40 => 40,
            Integer48 | Unsigned48 | TimeOfDay | TimeDifference => 48,
            Integer56 | Unsigned56 => 56,
            Integer64 | Unsigned64 | Real64 => 64,
            VisibleString | OctetString | UnicodeString | Domain => return None,
        })
    }

    /// Size in bytes on the wire (SDO) for fixed-size types: a BOOLEAN takes one byte.
    pub fn bytes(self) -> Option<usize> {
        self.bits().map(|b| b.div_ceil(8) as usize)
    }

    /// Whether this is a signed integer type.
    pub fn is_signed(self) -> bool {
        use DataType::*;
        matches!(
            self,
            Integer8
                | Integer16
                | Integer24
                | Integer32
                | Integer40
                | Integer48
                | Integer56
                | Integer64
        )
    }

    /// Whether this is an unsigned integer type (BOOLEAN counts as one).
    pub fn is_unsigned(self) -> bool {
        use DataType::*;
        matches!(
            self,
            Boolean
                | Unsigned8
                | Unsigned16
                | Unsigned24
                | Unsigned32
                | Unsigned40
                | Unsigned48
                | Unsigned56
                | Unsigned64
        )
    }

    /// The CiA 301 name, e.g. `UNSIGNED32`.
    pub fn name(self) -> &'static str {
        use DataType::*;
        match self {
            Boolean => "BOOLEAN",
            Integer8 => "INTEGER8",
            Integer16 => "INTEGER16",
            Integer24 => "INTEGER24",
            Integer32 => "INTEGER32",
            Integer40 => "INTEGER40",
            Integer48 => "INTEGER48",
            Integer56 => "INTEGER56",
            Integer64 => "INTEGER64",
            Unsigned8 => "UNSIGNED8",
            Unsigned16 => "UNSIGNED16",
            Unsigned24 => "UNSIGNED24",
            Unsigned32 => "UNSIGNED32",
            Unsigned40 => "UNSIGNED40",
            Unsigned48 => "UNSIGNED48",
            Unsigned56 => "UNSIGNED56",
            Unsigned64 => "UNSIGNED64",
            Real32 => "REAL32",
            Real64 => "REAL64",
            VisibleString => "VISIBLE_STRING",
            OctetString => "OCTET_STRING",
            UnicodeString => "UNICODE_STRING",
            TimeOfDay => "TIME_OF_DAY",
            TimeDifference => "TIME_DIFFERENCE",
            Domain => "DOMAIN",
        }
    }
}

impl core::fmt::Display for DataType {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip() {
        for t in DataType::ALL {
            assert_eq!(DataType::from_code(t.code()), Some(t));
        }
        assert_eq!(DataType::from_code(0x0E), None);
        assert_eq!(DataType::Integer24.bytes(), Some(3));
        assert_eq!(DataType::Boolean.bytes(), Some(1));
        assert_eq!(DataType::Domain.bits(), None);
    }
}
