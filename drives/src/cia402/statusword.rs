//! The statusword, object 6041h (CiA 402-2 §8.4.2, Table 30).

use super::DriveState;

/// The statusword: bits 0..3, 5, 6 the state (Table 30), 4 voltage enabled, 7 warning,
/// 9 remote, 10 target reached, 11 internal limit active, 12..13 operation-mode specific.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Statusword(pub u16);

impl Statusword {
    /// Bit 4.
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Bit 5 (0 = quick stop active).
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Bit 7.
    pub const WARNING: u16 = 1 << 7;
    /// Bit 9.
    pub const REMOTE: u16 = 1 << 9;
    /// Bit 10.
    pub const TARGET_REACHED: u16 = 1 << 10;
    /// Bit 11.
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
    /// Bit 12 (CSP/CSV/CST: drive follows the command value).
    pub const OP_MODE_12: u16 = 1 << 12;
    /// Bit 13 (CSP: following error).
    pub const OP_MODE_13: u16 = 1 << 13;

    /// The state these bits encode, `None` for a reserved pattern.
    pub fn state(self) -> Option<DriveState> {
        DriveState::from_statusword(self)
    }

    /// Whether `bit` is set.
    pub fn has(self, bit: u16) -> bool {
        self.0 & bit != 0
    }
}
