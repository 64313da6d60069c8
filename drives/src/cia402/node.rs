//! A CiA 402 drive on the bus: a [`Device`] whose dictionary carries 6040h/6041h and friends,
//! joined to a [`Cia402Drive`]. After every frame and timeout the drive reads its controlword
//! and mode from the dictionary and writes its statusword back, so RPDOs, TPDOs and SDO all
//! see a consistent drive. The motion itself (ramps, plant) is the application's: it reacts
//! to [`Cia402Event::Drive`] events and reports [`Cia402Node::motion_stopped`].
//!
//! Calling contract: that of [`CanNode`], plus `poll_event`.

use super::{drive_objects, Cia402Drive, DriveEvent};
use crate::device::{standard_objects, Device, DeviceEvent};
use crate::emcy::{EmcyCode, ErrorRegister};
use crate::frame::CanFrame;
use crate::node_id::NodeId;
use crate::od::ObjectDictionary;
use crate::time::Instant;
use crate::CanNode;

/// What the node reports.
#[derive(Debug, Clone, PartialEq)]
pub enum Cia402Event {
    /// From the CANopen device.
    Device(DeviceEvent),
    /// From the drive state machine.
    Drive(DriveEvent),
}

/// A CiA 402 servo drive node.
#[derive(Debug)]
pub struct Cia402Node {
    device: Device,
    drive: Cia402Drive,
}

impl Cia402Node {
    /// A drive serving `od` (which must hold the CiA 402 objects, e.g. from an EDS or
    /// [`drive_objects`]); it boots at once (boot-up sent, Switch on disabled).
    pub fn new(node: NodeId, od: ObjectDictionary, now: Instant) -> Self {
        let mut n = Cia402Node {
            device: Device::new(node, od),
            drive: Cia402Drive::new(),
        };
        n.drive.initialised();
        n.glue(now);
        n.device.boot(now);
        n
    }

    /// A drive with the CiA 301 communication objects (4 RPDOs, 4 TPDOs) and the CiA 402
    /// objects of this crate.
    pub fn standard(node: NodeId, now: Instant) -> Self {
        let mut od = ObjectDictionary::new();
        standard_objects(&mut od, 4, 4);
        drive_objects(&mut od);
        Self::new(node, od, now)
    }

    /// The CANopen device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The CANopen device, for the application's dictionary updates (actual values); call
    /// `handle_timeout` afterwards so event-driven TPDOs see them.
    pub fn device_mut(&mut self) -> &mut Device {
        &mut self.device
    }

    /// The drive state machine.
    pub fn drive(&self) -> &Cia402Drive {
        &self.drive
    }

    /// A fault: transition 13, error code 603Fh, EMCY with `code` (error register: generic
    /// and device profile).
    pub fn fault(&mut self, now: Instant, code: EmcyCode) {
        self.drive.fault(code);
        let reg = ErrorRegister(ErrorRegister::GENERIC | ErrorRegister::DEVICE_PROFILE);
        self.device.signal_emcy(now, code, reg, [0; 5]);
        self.glue(now);
    }

    /// The fault condition is gone (a fault reset may now succeed).
    pub fn clear_fault(&mut self, now: Instant) {
        self.drive.clear_fault();
        self.glue(now);
    }

    /// The motor is at rest: ends a quick stop or a fault reaction.
    pub fn motion_stopped(&mut self, now: Instant) {
        self.drive.motion_stopped();
        self.glue(now);
    }

    /// Profile position: the active target is reached.
    pub fn position_reached(&mut self, now: Instant) {
        self.drive.position_reached();
        self.glue(now);
    }

    /// Homing finished.
    pub fn homing_finished(&mut self, now: Instant, ok: bool) {
        self.drive.homing_finished(ok);
        self.glue(now);
    }

    /// Next event: device events first, then drive events.
    pub fn poll_event(&mut self) -> Option<Cia402Event> {
        self.device
            .poll_event()
            .map(Cia402Event::Device)
            .or_else(|| self.drive.poll_event().map(Cia402Event::Drive))
    }

    fn glue(&mut self, now: Instant) {
        self.drive.sync_with_od(self.device.od_mut());
        self.device.handle_timeout(now);
    }
}

impl CanNode for Cia402Node {
    fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        self.device.handle_frame(now, frame);
        self.glue(now);
    }

    fn handle_timeout(&mut self, now: Instant) {
        self.device.handle_timeout(now);
        self.glue(now);
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.device.poll_transmit()
    }

    fn poll_timeout(&self) -> Option<Instant> {
        self.device.poll_timeout()
    }
}
