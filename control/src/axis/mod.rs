//! The friction-loaded servo axis (design note sections 1 and 2, the paper's eq. 37) and the
//! controllers that position it (sections 3 and 4).
//!
//! [`plant::AxisPlant`] is sans-IO: the caller advances it with [`plant::AxisPlant::step`] and
//! reads its sensors, so the same plant runs in the offline scenarios and inside vcan-sim's drives.
//! [`plant::SyncDelay`] models the one-period delay of a SYNC-synchronous drive on the bus.

pub mod controller;
pub mod plant;

pub use controller::{
    AxisController, AxisMeasurement, AxisReference, ControlOutput, FrictionEstimate,
};
pub use plant::{AxisParams, AxisPlant, FrictionDrift, SyncDelay};
