//! # drives
//!
//! The CANopen protocol layer of linegate: CiA 301 communication services and the CiA 402 drive
//! profile, written as state machines that are fed frames and the current time and hand back the
//! frames to send, the next deadline and events. Both sides are here: the master side used by the
//! gateway and the device side used by `vcan-sim`.
//!
//! What this crate is not: it owns no socket, no timer and no thread, and reads no clock.
#![forbid(unsafe_code)]
