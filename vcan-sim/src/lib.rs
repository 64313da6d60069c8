//! # vcan-sim
//!
//! Simulated CANopen servo drives: the device-side state machines of the `drives` crate joined to
//! the physical plants of the `control` crate. The library is sans-IO so tests and the gateway's
//! embedded default can run drives in-process; the `vcan-sim` binary puts them on a CAN bus.
#![forbid(unsafe_code)]
