//! # linegate
//!
//! The linegate service: CANopen master of one or more CAN buses, per-axis position loops, and
//! the Modbus/TCP interface for the line's PLC. This is the only crate of the workspace that owns
//! sockets, timers, the async runtime, configuration loading and logging.
#![forbid(unsafe_code)]

pub mod cli;
pub mod eds_cmd;
