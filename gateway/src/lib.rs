//! # linegate
//!
//! The linegate service: CANopen master of one or more CAN buses, per-axis position loops, and
//! the Modbus/TCP interface for the line's PLC. This is the only crate of the workspace that owns
//! sockets, timers, the async runtime, configuration loading and logging.
#![deny(unsafe_code)]

pub mod ascii309;
pub mod axis;
pub mod baseline;
pub mod boot;
pub mod bus_link;
pub mod bus_load;
pub mod check;
pub mod cli;
pub mod command_socket;
pub mod cycle_clock;
pub mod drive_access;
pub mod eds_check;
pub mod eds_cmd;
pub mod engine;
pub mod group;
pub mod heater;
pub mod history;
pub mod image;
pub mod line_master;
pub mod logging;
pub mod lss_master;
pub mod metrics;
pub mod modbus;
pub mod pacer;
pub mod parameters;
pub mod plan;
pub mod registration;
pub mod run;
pub mod runner;
pub mod sd_notify;
pub mod sdo_gate;
pub mod settings;
pub mod shared_pdo;
pub mod sim_bus;
pub mod simulate;
pub mod sparkplug;
pub mod status;
pub mod supervision;
pub mod trace;
pub mod transport;
pub mod watchdog;

#[cfg(test)]
mod boot_tests;

#[cfg(test)]
mod axis_tests;

#[cfg(test)]
mod engine_tests;

#[cfg(test)]
mod eds_check_tests;
