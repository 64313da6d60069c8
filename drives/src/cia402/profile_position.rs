//! Profile position mode (1): the set-point handshake of CiA 402-2 §12 (controlword bits 4
//! new set-point, 5 change set immediately, 6 relative; statusword bit 12 set-point
//! acknowledge, bit 10 target reached). One set-point is buffered behind the active one.

use super::{Controlword, Statusword};

/// Controlword bit 4 in profile position: new set-point.
pub const NEW_SETPOINT: u16 = 1 << 4;
/// Controlword bit 5: change set immediately.
pub const CHANGE_IMMEDIATELY: u16 = 1 << 5;
/// Controlword bit 6: the target is relative.
pub const RELATIVE: u16 = 1 << 6;

/// A position set-point taken by the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PositionSetpoint {
    /// Target position 607Ah (position units).
    pub target: i32,
    /// Bit 6: relative to the previous target.
    pub relative: bool,
    /// Bit 5: replaces the active set-point at once.
    pub immediate: bool,
}

/// The device side of the handshake.
#[derive(Debug, Default, Clone)]
pub struct ProfilePosition {
    last_bit4: bool,
    acknowledged: bool,
    active: Option<PositionSetpoint>,
    buffered: Option<PositionSetpoint>,
}

impl ProfilePosition {
    /// Applies a controlword with the current 607Ah; returns the set-point that became
    /// active, if any. A rising edge of bit 4 is taken when the buffer is free (bit 12 rises);
    /// bit 4 falling clears bit 12.
    pub fn handle_controlword(&mut self, cw: Controlword, target: i32) -> Option<PositionSetpoint> {
        let bit4 = cw.has(NEW_SETPOINT);
        let rising = bit4 && !self.last_bit4;
        self.last_bit4 = bit4;
        if !bit4 {
            self.acknowledged = false;
            return None;
        }
        if !rising || self.acknowledged || self.buffered.is_some() {
            return None;
        }
        let sp = PositionSetpoint {
            target,
            relative: cw.has(RELATIVE),
            immediate: cw.has(CHANGE_IMMEDIATELY),
        };
        self.acknowledged = true;
        if self.active.is_none() || sp.immediate {
            self.active = Some(sp);
            Some(sp)
        } else {
            self.buffered = Some(sp);
            None
        }
    }

    /// The application reached the active target; returns the buffered set-point now active.
    pub fn target_reached(&mut self) -> Option<PositionSetpoint> {
        self.active = self.buffered.take();
        self.active
    }

    /// The active set-point.
    pub fn active(&self) -> Option<PositionSetpoint> {
        self.active
    }

    /// Statusword bits 10 and 12.
    pub fn status_bits(&self) -> u16 {
        let mut b = 0;
        if self.acknowledged {
            b |= Statusword::OP_MODE_12;
        }
        if self.active.is_none() {
            b |= Statusword::TARGET_REACHED;
        }
        b
    }

    /// Leaves the mode or operation enabled: drops the set-points.
    pub fn reset(&mut self) {
        *self = ProfilePosition {
            last_bit4: self.last_bit4,
            ..Default::default()
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn handshake_and_buffer() {
        let mut pp = ProfilePosition::default();
        let cw = |bits| Controlword(0x000F | bits);
        assert_eq!(pp.status_bits(), Statusword::TARGET_REACHED);
        let sp = pp.handle_controlword(cw(NEW_SETPOINT), 100).unwrap();
        assert_eq!(sp.target, 100);
        assert_eq!(pp.status_bits(), Statusword::OP_MODE_12);
        assert_eq!(
            pp.handle_controlword(cw(NEW_SETPOINT), 200),
            None,
            "no edge"
        );
        assert_eq!(pp.handle_controlword(cw(0), 200), None);
        assert_eq!(pp.status_bits(), 0, "acknowledge falls with bit 4");
        assert_eq!(
            pp.handle_controlword(cw(NEW_SETPOINT | RELATIVE), 200),
            None,
            "buffered"
        );
        assert_eq!(pp.handle_controlword(cw(0), 300), None);
        assert_eq!(
            pp.handle_controlword(cw(NEW_SETPOINT), 300),
            None,
            "buffer full"
        );
        assert_eq!(pp.status_bits(), 0);
        let next = pp.target_reached().unwrap();
        assert_eq!((next.target, next.relative), (200, true));
        pp.handle_controlword(cw(0), 0);
        let imm = pp
            .handle_controlword(cw(NEW_SETPOINT | CHANGE_IMMEDIATELY), -5)
            .unwrap();
        assert_eq!(imm.target, -5);
        assert_eq!(pp.target_reached(), None);
        assert_eq!(
            pp.status_bits() & Statusword::TARGET_REACHED,
            Statusword::TARGET_REACHED
        );
    }
}
