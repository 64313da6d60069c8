//! The CiA 402 drive profile (CiA 402-2 / IEC 61800-7-201): controlword (6040h), statusword
//! (6041h), the drive state machine ("power drive system", §7.3 / Figure 8), the master-side
//! sequencer that walks a drive through it, and the modes of operation (6060h/6061h).

mod controlword;
mod drive;
mod homing;
mod modes;
mod node;
mod objects;
mod profile_position;
mod sequencer;
mod state;
mod statusword;
pub mod touch_probe;

pub use controlword::{Command, Controlword};
pub use drive::{
    AbortConnectionOption, Cia402Drive, DriveEvent, FaultReactionOption, QuickStopOption, Setpoint,
};
pub use homing::{Homing, HomingCommand, HomingStatus, HOMING_START};
pub use modes::ModeOfOperation;
pub use node::{Cia402Event, Cia402Node};
pub use objects::{drive_objects, index};
pub use profile_position::{
    PositionSetpoint, ProfilePosition, CHANGE_IMMEDIATELY, NEW_SETPOINT, RELATIVE,
};
pub use sequencer::{Goal, Sequencer, SequencerEvent};
pub use state::DriveState;
pub use statusword::Statusword;
