//! Process loops: the sealing-jaw heater (note section 6).

use crate::scenario::ScenarioDef;

/// The process-loop scenarios, for [`crate::scenarios`].
pub fn scenarios() -> Vec<ScenarioDef> {
    Vec::new()
}
