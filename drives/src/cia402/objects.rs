//! The CiA 402 objects a drive of this crate serves (CiA 402-2 §8), as dictionary entries.

use crate::od::{AccessType, DataType, Object, ObjectDictionary, SubObject, Value};

/// Object indices of CiA 402-2.
pub mod index {
    /// Error code (UNSIGNED16, ro).
    pub const ERROR_CODE: u16 = 0x603F;
    /// Controlword.
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword.
    pub const STATUSWORD: u16 = 0x6041;
    /// Quick stop option code.
    pub const QUICK_STOP_OPTION: u16 = 0x605A;
    /// Fault reaction option code.
    pub const FAULT_REACTION_OPTION: u16 = 0x605E;
    /// Modes of operation.
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    /// Modes of operation display.
    pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
    /// Position actual value (inc).
    pub const POSITION_ACTUAL: u16 = 0x6064;
    /// Velocity actual value (inc/s).
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    /// Target torque (per mille of rated torque).
    pub const TARGET_TORQUE: u16 = 0x6071;
    /// Torque actual value (per mille of rated torque).
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    /// Target position (inc).
    pub const TARGET_POSITION: u16 = 0x607A;
    /// Target velocity (inc/s).
    pub const TARGET_VELOCITY: u16 = 0x60FF;
    /// Profile velocity (PP).
    pub const PROFILE_VELOCITY: u16 = 0x6081;
    /// Profile acceleration (PP).
    pub const PROFILE_ACCELERATION: u16 = 0x6083;
    /// Homing method.
    pub const HOMING_METHOD: u16 = 0x6098;
    /// Supported drive modes.
    pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;
}

/// Adds the CiA 402 objects of a CSP/CSV/CST drive with profile position and homing to `od`.
pub fn drive_objects(od: &mut ObjectDictionary) {
    use AccessType::*;
    use DataType::*;
    let v = |i, name: &str, ty, acc, map: bool, d: Value| {
        let s = SubObject::new(name, ty, acc).with_default(d);
        Object::var(i, if map { s.mappable() } else { s })
    };
    od.insert(v(
        index::ERROR_CODE,
        "Error code",
        Unsigned16,
        Ro,
        true,
        Value::Unsigned16(0),
    ));
    od.insert(v(
        index::CONTROLWORD,
        "Controlword",
        Unsigned16,
        Rww,
        true,
        Value::Unsigned16(0),
    ));
    od.insert(v(
        index::STATUSWORD,
        "Statusword",
        Unsigned16,
        Ro,
        true,
        Value::Unsigned16(0),
    ));
    od.insert(v(
        index::QUICK_STOP_OPTION,
        "Quick stop option code",
        Integer16,
        Rw,
        false,
        Value::Integer16(2),
    ));
    od.insert(v(
        index::FAULT_REACTION_OPTION,
        "Fault reaction option code",
        Integer16,
        Rw,
        false,
        Value::Integer16(2),
    ));
    od.insert(v(
        index::MODES_OF_OPERATION,
        "Modes of operation",
        Integer8,
        Rww,
        true,
        Value::Integer8(8),
    ));
    od.insert(v(
        index::MODES_OF_OPERATION_DISPLAY,
        "Modes of operation display",
        Integer8,
        Ro,
        true,
        Value::Integer8(0),
    ));
    od.insert(v(
        index::POSITION_ACTUAL,
        "Position actual value",
        Integer32,
        Ro,
        true,
        Value::Integer32(0),
    ));
    od.insert(v(
        index::VELOCITY_ACTUAL,
        "Velocity actual value",
        Integer32,
        Ro,
        true,
        Value::Integer32(0),
    ));
    od.insert(v(
        index::TARGET_TORQUE,
        "Target torque",
        Integer16,
        Rww,
        true,
        Value::Integer16(0),
    ));
    od.insert(v(
        index::TORQUE_ACTUAL,
        "Torque actual value",
        Integer16,
        Ro,
        true,
        Value::Integer16(0),
    ));
    od.insert(v(
        index::TARGET_POSITION,
        "Target position",
        Integer32,
        Rww,
        true,
        Value::Integer32(0),
    ));
    od.insert(v(
        index::TARGET_VELOCITY,
        "Target velocity",
        Integer32,
        Rww,
        true,
        Value::Integer32(0),
    ));
    od.insert(v(
        index::PROFILE_VELOCITY,
        "Profile velocity",
        Unsigned32,
        Rww,
        true,
        Value::Unsigned32(0),
    ));
    od.insert(v(
        index::PROFILE_ACCELERATION,
        "Profile acceleration",
        Unsigned32,
        Rww,
        true,
        Value::Unsigned32(0),
    ));
    od.insert(v(
        index::HOMING_METHOD,
        "Homing method",
        Integer8,
        Rw,
        false,
        Value::Integer8(0),
    ));
    od.insert(v(
        index::SUPPORTED_DRIVE_MODES,
        "Supported drive modes",
        Unsigned32,
        Ro,
        false,
        Value::Unsigned32(0x3A1),
    ));
}
