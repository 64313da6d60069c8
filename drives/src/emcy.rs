//! Emergency objects (CiA 301 §7.2.7): COB-ID 080h + node-ID (1014h), 8 bytes: emergency error
//! code (UNSIGNED16), error register (1001h), 5 manufacturer-specific bytes. The error codes of
//! CiA 301 Table 21 and of CiA 402 (IEC 61800-7-201, annex) are given by name.

use crate::frame::CanFrame;
use crate::node_id::{function, NodeId};
use crate::time::Instant;
use core::time::Duration;
use std::collections::VecDeque;
use thiserror::Error;

/// The error register, object 1001h (CiA 301 §7.5.2.2, Table 47).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ErrorRegister(pub u8);

impl ErrorRegister {
    /// Bit 0: generic error.
    pub const GENERIC: u8 = 1 << 0;
    /// Bit 1: current.
    pub const CURRENT: u8 = 1 << 1;
    /// Bit 2: voltage.
    pub const VOLTAGE: u8 = 1 << 2;
    /// Bit 3: temperature.
    pub const TEMPERATURE: u8 = 1 << 3;
    /// Bit 4: communication error (overrun, error state).
    pub const COMMUNICATION: u8 = 1 << 4;
    /// Bit 5: device profile specific.
    pub const DEVICE_PROFILE: u8 = 1 << 5;
    /// Bit 7: manufacturer-specific.
    pub const MANUFACTURER: u8 = 1 << 7;

    /// Whether any of `bits` is set.
    pub fn has(self, bits: u8) -> bool {
        self.0 & bits != 0
    }
}

/// An emergency error code (CiA 301 §7.2.7.1, Table 21; CiA 402 error codes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct EmcyCode(pub u16);

macro_rules! codes {
    ($($name:ident = $v:expr, $text:expr;)*) => {
        impl EmcyCode {
            $(#[doc = $text] pub const $name: EmcyCode = EmcyCode($v);)*
            const TABLE: &'static [(u16, &'static str)] = &[$(($v, $text)),*];
        }
    };
}

codes! {
    // CiA 301 Table 21.
    NO_ERROR = 0x0000, "Error reset or no error";
    GENERIC = 0x1000, "Generic error";
    CURRENT = 0x2000, "Current";
    CURRENT_INPUT = 0x2100, "Current, CANopen device input side";
    CURRENT_INSIDE = 0x2200, "Current inside the CANopen device";
    CURRENT_OUTPUT = 0x2300, "Current, CANopen device output side";
    VOLTAGE = 0x3000, "Voltage";
    MAINS_VOLTAGE = 0x3100, "Mains voltage";
    VOLTAGE_INSIDE = 0x3200, "Voltage inside the CANopen device";
    OUTPUT_VOLTAGE = 0x3300, "Output voltage";
    TEMPERATURE = 0x4000, "Temperature";
    AMBIENT_TEMPERATURE = 0x4100, "Ambient temperature";
    DEVICE_TEMPERATURE = 0x4200, "Device temperature";
    DEVICE_HARDWARE = 0x5000, "CANopen device hardware";
    DEVICE_SOFTWARE = 0x6000, "CANopen device software";
    INTERNAL_SOFTWARE = 0x6100, "Internal software";
    USER_SOFTWARE = 0x6200, "User software";
    DATA_SET = 0x6300, "Data set";
    ADDITIONAL_MODULES = 0x7000, "Additional modules";
    MONITORING = 0x8000, "Monitoring";
    COMMUNICATION = 0x8100, "Communication";
    CAN_OVERRUN = 0x8110, "CAN overrun (objects lost)";
    CAN_ERROR_PASSIVE = 0x8120, "CAN in error passive mode";
    LIFE_GUARD_OR_HEARTBEAT = 0x8130, "Life guard error or heartbeat error";
    RECOVERED_FROM_BUS_OFF = 0x8140, "Recovered from bus off";
    CAN_ID_COLLISION = 0x8150, "CAN-ID collision";
    PROTOCOL_ERROR = 0x8200, "Protocol error";
    PDO_LENGTH_ERROR = 0x8210, "PDO not processed due to length error";
    PDO_LENGTH_EXCEEDED = 0x8220, "PDO length exceeded";
    DAM_MPDO_NOT_PROCESSED = 0x8230, "DAM MPDO not processed, destination object not available";
    UNEXPECTED_SYNC_LENGTH = 0x8240, "Unexpected SYNC data length";
    RPDO_TIMEOUT = 0x8250, "RPDO timeout";
    EXTERNAL_ERROR = 0x9000, "External error";
    ADDITIONAL_FUNCTIONS = 0xF000, "Additional functions";
    DEVICE_SPECIFIC = 0xFF00, "Device specific";
    // CiA 402 (IEC 61800-7-201) drive error codes.
    CONTINUOUS_OVER_CURRENT = 0x2310, "Continuous over current";
    SHORT_CIRCUIT_EARTH_LEAKAGE = 0x2320, "Short circuit / earth leakage";
    EARTH_LEAKAGE = 0x2330, "Earth leakage";
    MAINS_OVER_VOLTAGE = 0x3110, "Mains over-voltage";
    MAINS_UNDER_VOLTAGE = 0x3120, "Mains under-voltage";
    PHASE_FAILURE = 0x3130, "Phase failure";
    DC_LINK_OVER_VOLTAGE = 0x3210, "DC link over-voltage";
    DC_LINK_UNDER_VOLTAGE = 0x3220, "DC link under-voltage";
    EXCESS_AMBIENT_TEMPERATURE = 0x4110, "Excess ambient temperature";
    EXCESS_DEVICE_TEMPERATURE = 0x4210, "Excess temperature device";
    EXCESS_DRIVE_TEMPERATURE = 0x4310, "Excess temperature drive";
    SUPPLY_LOW_VOLTAGE = 0x5112, "Supply low voltage (U2 = supply +24 V)";
    BRAKE_CHOPPER = 0x7110, "Brake chopper";
    MOTOR_BLOCKED = 0x7121, "Motor blocked";
    SENSOR = 0x7300, "Sensor";
    INCREMENTAL_SENSOR_1 = 0x7305, "Incremental sensor 1 fault";
    RESOLVER_1 = 0x7310, "Speed / resolver 1 fault";
    POSITION_SENSOR = 0x7320, "Position sensor fault";
    EXCESS_TORQUE = 0x8311, "Excess torque";
    FOLLOWING_ERROR = 0x8611, "Following error";
    REFERENCE_LIMIT = 0x8612, "Reference limit";
    POSITIONING_CONTROLLER = 0x8600, "Positioning controller";
    VELOCITY_SPEED_CONTROLLER = 0x8400, "Velocity speed controller";
}

impl EmcyCode {
    /// The standard name of the code, `None` for codes not in the tables (manufacturer codes).
    pub fn name(self) -> Option<&'static str> {
        Self::TABLE
            .iter()
            .find(|(c, _)| *c == self.0)
            .map(|(_, n)| *n)
    }

    /// The name of the code's class (the high byte, e.g. 0x23xx -> "Current, ... output side").
    pub fn class_name(self) -> Option<&'static str> {
        EmcyCode(self.0 & 0xFF00)
            .name()
            .or_else(|| EmcyCode(self.0 & 0xF000).name())
    }
}

impl core::fmt::Display for EmcyCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.name().or_else(|| self.class_name()) {
            Some(n) => write!(f, "{:#06X} ({n})", self.0),
            None => write!(f, "{:#06X}", self.0),
        }
    }
}

/// An emergency message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Emcy {
    /// Emergency error code.
    pub code: EmcyCode,
    /// The error register at the time.
    pub register: ErrorRegister,
    /// Manufacturer-specific error field.
    pub data: [u8; 5],
}

/// A frame that is not a valid EMCY.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum EmcyError {
    /// Not in 081h..0FFh.
    #[error("not an EMCY COB-ID")]
    NotEmcy,
    /// Not 8 data bytes.
    #[error("EMCY must have 8 data bytes, got {0}")]
    Length(usize),
}

impl Emcy {
    /// An EMCY with an empty manufacturer field.
    pub fn new(code: EmcyCode, register: ErrorRegister) -> Self {
        Emcy {
            code,
            register,
            data: [0; 5],
        }
    }

    /// The 8 data bytes.
    pub fn to_bytes(&self) -> [u8; 8] {
        let c = self.code.0.to_le_bytes();
        let d = self.data;
        [c[0], c[1], self.register.0, d[0], d[1], d[2], d[3], d[4]]
    }

    /// From the 8 data bytes.
    pub fn from_bytes(b: &[u8]) -> Result<Self, EmcyError> {
        if b.len() != 8 {
            return Err(EmcyError::Length(b.len()));
        }
        Ok(Emcy {
            code: EmcyCode(u16::from_le_bytes([b[0], b[1]])),
            register: ErrorRegister(b[2]),
            data: [b[3], b[4], b[5], b[6], b[7]],
        })
    }

    /// Decodes an EMCY on the default COB-IDs 081h..0FFh and names its producer.
    pub fn from_frame(frame: &CanFrame) -> Result<(NodeId, Emcy), EmcyError> {
        let id = frame.std_id().ok_or(EmcyError::NotEmcy)?;
        if !(0x81..=0xFF).contains(&id) || frame.is_remote() {
            return Err(EmcyError::NotEmcy);
        }
        let node = NodeId::new((id - function::EMCY) as u8).map_err(|_| EmcyError::NotEmcy)?;
        Ok((node, Emcy::from_bytes(frame.data())?))
    }
}

/// The EMCY producer of a device, honouring the inhibit time (1015h, multiples of 100 µs).
/// Calling contract: `signal`, then `handle_timeout(now)` when `poll_timeout` has passed, then
/// `poll_transmit`.
#[derive(Debug)]
pub struct EmcyProducer {
    cob: u16,
    enabled: bool,
    inhibit: Duration,
    last: Option<Instant>,
    queue: VecDeque<Emcy>,
    tx: VecDeque<CanFrame>,
}

impl EmcyProducer {
    /// A producer on the default COB-ID of `node`.
    pub fn new(node: NodeId) -> Self {
        EmcyProducer {
            cob: function::EMCY + u16::from(node.raw()),
            enabled: true,
            inhibit: Duration::ZERO,
            last: None,
            queue: VecDeque::new(),
            tx: VecDeque::new(),
        }
    }

    /// Applies 1014h (bit 31 = not valid) and 1015h (inhibit time in 100 µs).
    pub fn configure(&mut self, cob_id: u32, inhibit_100us: u16) {
        self.enabled = cob_id & (1 << 31) == 0;
        self.cob = (cob_id & 0x7FF) as u16;
        self.inhibit = Duration::from_micros(u64::from(inhibit_100us) * 100);
    }

    /// Queues an EMCY; it is sent at once or when the inhibit time has elapsed.
    pub fn signal(&mut self, now: Instant, emcy: Emcy) {
        if self.enabled && self.queue.len() < 16 {
            self.queue.push_back(emcy);
            self.handle_timeout(now);
        }
    }

    /// When the next queued EMCY may be sent.
    pub fn poll_timeout(&self) -> Option<Instant> {
        if self.queue.is_empty() {
            None
        } else {
            Some(self.last.map_or(Instant::ZERO, |l| l + self.inhibit))
        }
    }

    /// Sends what the inhibit time allows.
    pub fn handle_timeout(&mut self, now: Instant) {
        while !self.queue.is_empty() {
            if self.last.is_some_and(|l| now < l + self.inhibit) && !self.inhibit.is_zero() {
                return;
            }
            if let Some(e) = self.queue.pop_front() {
                self.tx.push_back(CanFrame::std(self.cob, &e.to_bytes()));
                self.last = Some(now);
            }
        }
    }

    /// Next frame to send.
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.tx.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn names() {
        assert_eq!(EmcyCode::FOLLOWING_ERROR.name(), Some("Following error"));
        assert_eq!(EmcyCode(0x2311).name(), None);
        assert_eq!(
            EmcyCode(0x2311).class_name(),
            Some("Current, CANopen device output side")
        );
        assert_eq!(
            EmcyCode(0x8130).to_string(),
            "0x8130 (Life guard error or heartbeat error)"
        );
    }

    #[test]
    fn inhibit_time_delays_the_second_emcy() {
        let n = NodeId::new(4).unwrap();
        let mut p = EmcyProducer::new(n);
        p.configure(0x84, 100); // 10 ms
        let e = Emcy::new(EmcyCode::GENERIC, ErrorRegister(ErrorRegister::GENERIC));
        p.signal(Instant::ZERO, e);
        p.signal(Instant::from_millis(1), e);
        assert!(p.poll_transmit().is_some());
        assert!(p.poll_transmit().is_none());
        assert_eq!(p.poll_timeout(), Some(Instant::from_millis(10)));
        p.handle_timeout(Instant::from_millis(10));
        let f = p.poll_transmit().unwrap();
        assert_eq!(Emcy::from_frame(&f), Ok((n, e)));
    }

    proptest! {
        #[test]
        fn round_trip(code in any::<u16>(), reg in any::<u8>(), data in any::<[u8; 5]>(), node in 1u8..=127) {
            let e = Emcy { code: EmcyCode(code), register: ErrorRegister(reg), data };
            let f = CanFrame::new(0x80 + u16::from(node), &e.to_bytes()).unwrap();
            prop_assert_eq!(Emcy::from_frame(&f), Ok((NodeId::new(node).unwrap(), e)));
        }
    }
}
