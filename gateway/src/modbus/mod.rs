//! The Modbus/TCP interface for the PLC: the register map and the server.
pub mod map;
pub mod server;

pub use map::RegisterMap;

#[cfg(test)]
mod map_tests;
