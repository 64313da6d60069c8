//! The states of the drive state machine (CiA 402-2 §7.3.2, Table 30 statusword patterns).

use super::Statusword;

/// A state of the power drive system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DriveState {
    /// xxxx xxxx x0xx 0000.
    NotReadyToSwitchOn,
    /// xxxx xxxx x1xx 0000.
    SwitchOnDisabled,
    /// xxxx xxxx x01x 0001.
    ReadyToSwitchOn,
    /// xxxx xxxx x01x 0011.
    SwitchedOn,
    /// xxxx xxxx x01x 0111.
    OperationEnabled,
    /// xxxx xxxx x00x 0111.
    QuickStopActive,
    /// xxxx xxxx x0xx 1111.
    FaultReactionActive,
    /// xxxx xxxx x0xx 1000.
    Fault,
}

impl DriveState {
    /// Decodes the state bits (0..3, 5, 6).
    pub fn from_statusword(sw: Statusword) -> Option<Self> {
        let s = sw.0;
        Some(match (s & 0x4F, s & 0x6F) {
            (0x00, _) => DriveState::NotReadyToSwitchOn,
            (0x40, _) => DriveState::SwitchOnDisabled,
            (_, 0x21) => DriveState::ReadyToSwitchOn,
            (_, 0x23) => DriveState::SwitchedOn,
            (_, 0x27) => DriveState::OperationEnabled,
            (_, 0x07) => DriveState::QuickStopActive,
            (0x0F, _) => DriveState::FaultReactionActive,
            (0x08, _) => DriveState::Fault,
            _ => return None,
        })
    }

    /// The state bits of the statusword (bit 5 set where the pattern leaves it free and the
    /// drive is not quick-stopping).
    pub fn status_bits(self) -> u16 {
        match self {
            DriveState::NotReadyToSwitchOn => 0x0000,
            DriveState::SwitchOnDisabled => 0x0040,
            DriveState::ReadyToSwitchOn => 0x0021,
            DriveState::SwitchedOn => 0x0023,
            DriveState::OperationEnabled => 0x0027,
            DriveState::QuickStopActive => 0x0007,
            DriveState::FaultReactionActive => 0x000F,
            DriveState::Fault => 0x0008,
        }
    }

    /// Whether the drive applies power to the motor (high voltage and a controlled motor).
    pub fn is_powered(self) -> bool {
        matches!(
            self,
            DriveState::OperationEnabled
                | DriveState::QuickStopActive
                | DriveState::FaultReactionActive
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const ALL: [DriveState; 8] = [
        DriveState::NotReadyToSwitchOn,
        DriveState::SwitchOnDisabled,
        DriveState::ReadyToSwitchOn,
        DriveState::SwitchedOn,
        DriveState::OperationEnabled,
        DriveState::QuickStopActive,
        DriveState::FaultReactionActive,
        DriveState::Fault,
    ];

    proptest! {
        /// Encoding a state with any other statusword bits decodes to the same state.
        #[test]
        fn round_trip(i in 0usize..8, other in any::<u16>()) {
            let s = ALL[i];
            let free = !0x6F & other;
            prop_assert_eq!(DriveState::from_statusword(Statusword(s.status_bits() | (free & !0x0010))), Some(s));
        }
    }
}
