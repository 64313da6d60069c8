//! The controlword, object 6040h (CiA 402-2 §8.4.1, Table 27 device control commands).

/// The controlword: bit 0 switch on, 1 enable voltage, 2 quick stop (active low),
/// 3 enable operation, 4..6 and 9 operation-mode specific, 7 fault reset, 8 halt.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Controlword(pub u16);

/// A device control command decoded from bits 0..3 and 7 (Table 27).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// 0xxx x110: transitions 2, 6, 8.
    Shutdown,
    /// 0xxx 0111: transition 3 (and 5 from Operation enabled, "disable operation").
    SwitchOn,
    /// 0xxx 1111: transitions 3+4, 4 and 16 ("enable operation").
    SwitchOnEnableOperation,
    /// 0xxx xx0x: transitions 7, 9, 10, 12.
    DisableVoltage,
    /// 0xxx x01x: transitions 7, 10, 11.
    QuickStop,
    /// 1xxx xxxx: a rising edge of bit 7 is transition 15.
    FaultReset,
}

impl Controlword {
    /// Bit 0.
    pub const SWITCH_ON: u16 = 1 << 0;
    /// Bit 1.
    pub const ENABLE_VOLTAGE: u16 = 1 << 1;
    /// Bit 2 (0 = quick stop).
    pub const QUICK_STOP: u16 = 1 << 2;
    /// Bit 3.
    pub const ENABLE_OPERATION: u16 = 1 << 3;
    /// Bit 7.
    pub const FAULT_RESET: u16 = 1 << 7;
    /// Bit 8.
    pub const HALT: u16 = 1 << 8;

    /// The controlword of a command (other bits zero).
    pub fn of(cmd: Command) -> Self {
        Controlword(match cmd {
            Command::Shutdown => 0x0006,
            Command::SwitchOn => 0x0007,
            Command::SwitchOnEnableOperation => 0x000F,
            Command::DisableVoltage => 0x0000,
            Command::QuickStop => 0x0002,
            Command::FaultReset => 0x0080,
        })
    }

    /// The command these bits encode. Fault reset wins (bit 7 set), then Table 27 in order.
    pub fn command(self) -> Command {
        let c = self.0;
        if c & Self::FAULT_RESET != 0 {
            Command::FaultReset
        } else if c & Self::ENABLE_VOLTAGE == 0 {
            Command::DisableVoltage
        } else if c & Self::QUICK_STOP == 0 {
            Command::QuickStop
        } else if c & Self::SWITCH_ON == 0 {
            Command::Shutdown
        } else if c & Self::ENABLE_OPERATION == 0 {
            Command::SwitchOn
        } else {
            Command::SwitchOnEnableOperation
        }
    }

    /// Whether `bit` is set.
    pub fn has(self, bit: u16) -> bool {
        self.0 & bit != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn table_27() {
        for cmd in [
            Command::Shutdown,
            Command::SwitchOn,
            Command::SwitchOnEnableOperation,
            Command::DisableVoltage,
            Command::QuickStop,
            Command::FaultReset,
        ] {
            assert_eq!(Controlword::of(cmd).command(), cmd);
        }
        assert_eq!(Controlword(0x0004).command(), Command::DisableVoltage);
        assert_eq!(Controlword(0x000B).command(), Command::QuickStop);
        assert_eq!(
            Controlword(0x010F).command(),
            Command::SwitchOnEnableOperation
        );
    }

    proptest! {
        /// Mode-specific bits (4..6, 8, 9..15) never change the command.
        #[test]
        fn op_mode_bits_are_ignored(base in 0u16..16, high in any::<u16>()) {
            let extra = high & !0x008F;
            prop_assert_eq!(Controlword(base).command(), Controlword(base | extra).command());
        }
    }
}
