//! Touch probe 1 (CiA 402-2 60B8h function, 60B9h status, 60BAh/60BBh the latched positions):
//! the bits a master writes and reads, shared by linegate's registration and vcan-sim's drives.

/// 60B8h bits.
pub mod function {
    /// Bit 0: enable touch probe 1.
    pub const ENABLE: u16 = 1 << 0;
    /// Bit 1: continuous (else single: the first edge after arming).
    pub const CONTINUOUS: u16 = 1 << 1;
    /// Bits 2..3: the trigger source.
    pub const SOURCE: u16 = 0b11 << 2;
    /// Trigger source 01: the encoder's zero impulse.
    pub const SOURCE_INDEX: u16 = 0b01 << 2;
    /// Bit 4: sample at the positive edge.
    pub const POSITIVE: u16 = 1 << 4;
    /// Bit 5: sample at the negative edge.
    pub const NEGATIVE: u16 = 1 << 5;
}

/// 60B9h bits.
pub mod status {
    /// Bit 0: touch probe 1 is enabled.
    pub const ENABLED: u16 = 1 << 0;
    /// Bit 1: a positive-edge value is stored (60BAh).
    pub const POSITIVE_STORED: u16 = 1 << 1;
    /// Bit 2: a negative-edge value is stored (60BBh).
    pub const NEGATIVE_STORED: u16 = 1 << 2;
    /// Bit 6: toggles at each new positive-edge value.
    pub const POSITIVE_TOGGLE: u16 = 1 << 6;
    /// Bit 7: toggles at each new negative-edge value.
    pub const NEGATIVE_TOGGLE: u16 = 1 << 7;
}

/// 60B8h as linegate's registration writes it: touch probe 1 enabled, continuous (every mark,
/// not the first after arming), triggered by the probe input (source 00), on the positive edge
/// (the mark's leading edge).
pub const REGISTRATION_FUNCTION: u16 = function::ENABLE | function::CONTINUOUS | function::POSITIVE;
