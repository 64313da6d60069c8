//! Modes of operation, objects 6060h (set) and 6061h (display) (CiA 402-2 §8.4.3, Table 34).

/// A mode of operation (INTEGER8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModeOfOperation {
    /// 0: no mode.
    NoMode,
    /// 1: profile position.
    ProfilePosition,
    /// 2: velocity.
    Velocity,
    /// 3: profile velocity.
    ProfileVelocity,
    /// 4: profile torque.
    ProfileTorque,
    /// 6: homing.
    Homing,
    /// 7: interpolated position.
    InterpolatedPosition,
    /// 8: cyclic synchronous position (target 607Ah).
    CyclicSynchronousPosition,
    /// 9: cyclic synchronous velocity (target 60FFh).
    CyclicSynchronousVelocity,
    /// 10: cyclic synchronous torque (target 6071h).
    CyclicSynchronousTorque,
    /// Negative values: manufacturer-specific.
    Manufacturer(i8),
}

impl ModeOfOperation {
    /// From the 6060h/6061h value; `None` for reserved values.
    pub fn from_i8(v: i8) -> Option<Self> {
        use ModeOfOperation::*;
        Some(match v {
            0 => NoMode,
            1 => ProfilePosition,
            2 => Velocity,
            3 => ProfileVelocity,
            4 => ProfileTorque,
            6 => Homing,
            7 => InterpolatedPosition,
            8 => CyclicSynchronousPosition,
            9 => CyclicSynchronousVelocity,
            10 => CyclicSynchronousTorque,
            v if v < 0 => Manufacturer(v),
            _ => return None,
        })
    }

    /// The 6060h value.
    pub fn to_i8(self) -> i8 {
        use ModeOfOperation::*;
        match self {
            NoMode => 0,
            ProfilePosition => 1,
            Velocity => 2,
            ProfileVelocity => 3,
            ProfileTorque => 4,
            Homing => 6,
            InterpolatedPosition => 7,
            CyclicSynchronousPosition => 8,
            CyclicSynchronousVelocity => 9,
            CyclicSynchronousTorque => 10,
            Manufacturer(v) => v,
        }
    }

    /// The bit of "supported drive modes" 6502h (bit n-1 for mode n > 0).
    pub fn supported_bit(self) -> u32 {
        match self.to_i8() {
            m @ 1..=10 => 1 << (m - 1),
            _ => 0,
        }
    }

    /// The target object of a cyclic synchronous mode: 607Ah, 60FFh or 6071h.
    pub fn cyclic_target(self) -> Option<u16> {
        match self {
            ModeOfOperation::CyclicSynchronousPosition => Some(0x607A),
            ModeOfOperation::CyclicSynchronousVelocity => Some(0x60FF),
            ModeOfOperation::CyclicSynchronousTorque => Some(0x6071),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn round_trip(v in any::<i8>()) {
            if let Some(m) = ModeOfOperation::from_i8(v) {
                prop_assert_eq!(m.to_i8(), v);
            } else {
                prop_assert!(v == 5 || v > 10);
            }
        }
    }

    #[test]
    fn supported_bits() {
        assert_eq!(
            ModeOfOperation::CyclicSynchronousPosition.supported_bit(),
            0x80
        );
        assert_eq!(
            ModeOfOperation::CyclicSynchronousTorque.cyclic_target(),
            Some(0x6071)
        );
    }
}
