//! The master side of the drive state machine: a sequencer that walks a drive through
//! CiA 402-2 Figure 8 to a goal by choosing controlwords (Table 27) from the statusword it sees.
//!
//! Calling contract: [`Sequencer::request`] a [`Goal`]; feed every statusword received (TPDO or
//! SDO) to [`handle_statusword`](Sequencer::handle_statusword) and send
//! [`controlword`](Sequencer::controlword) to the drive (RPDO or SDO) after each; call
//! `handle_timeout` when `poll_timeout` has passed; drain `poll_event`. The sequencer sends no
//! frames itself so it works with any transport of 6040h/6041h.

use super::{Command, Controlword, DriveState, Statusword};
use crate::time::Instant;
use core::time::Duration;
use std::collections::VecDeque;

/// Where the sequencer should bring the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Goal {
    /// Operation enabled (transitions 2, 3, 4; from Quick stop active via 12).
    OperationEnabled,
    /// Quick stop (transition 11), done in Quick stop active or Switch on disabled.
    QuickStop,
    /// Disable voltage, done in Switch on disabled.
    Disabled,
    /// Fault reset (transition 15, a rising edge of bit 7), done in Switch on disabled.
    FaultReset,
}

/// What the sequencer reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequencerEvent {
    /// The drive state changed.
    StateChanged(DriveState),
    /// The goal was reached.
    Reached(Goal),
    /// The drive entered Fault reaction active or Fault while a goal other than fault reset
    /// was pending; the goal is dropped.
    Faulted(Goal),
    /// The goal was not reached within the timeout; the drive stayed in `state`.
    Timeout {
        /// The goal.
        goal: Goal,
        /// The last state seen.
        state: Option<DriveState>,
    },
    /// The statusword encoded no state of Table 30.
    InvalidStatusword(Statusword),
}

/// The master-side CiA 402 sequencer of one axis.
#[derive(Debug)]
pub struct Sequencer {
    timeout: Duration,
    goal: Option<Goal>,
    deadline: Option<Instant>,
    state: Option<DriveState>,
    cw: Controlword,
    events: VecDeque<SequencerEvent>,
}

impl Sequencer {
    /// A sequencer that gives a goal `timeout` to be reached.
    pub fn new(timeout: Duration) -> Self {
        Sequencer {
            timeout,
            goal: None,
            deadline: None,
            state: None,
            cw: Controlword::of(Command::DisableVoltage),
            events: VecDeque::new(),
        }
    }

    /// The pending goal.
    pub fn goal(&self) -> Option<Goal> {
        self.goal
    }

    /// The last state seen.
    pub fn state(&self) -> Option<DriveState> {
        self.state
    }

    /// Starts a goal, replacing any pending one. The goal is judged against the last
    /// statusword seen, so keep feeding statuswords.
    pub fn request(&mut self, now: Instant, goal: Goal) {
        self.goal = Some(goal);
        self.deadline = Some(now + self.timeout);
        self.step();
    }

    /// The controlword to send now.
    pub fn controlword(&self) -> Controlword {
        self.cw
    }

    /// The goal deadline.
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.deadline
    }

    /// Reports a timeout and drops the goal once the deadline has passed.
    pub fn handle_timeout(&mut self, now: Instant) {
        if let (Some(goal), Some(d)) = (self.goal, self.deadline) {
            if now >= d {
                self.events.push_back(SequencerEvent::Timeout {
                    goal,
                    state: self.state,
                });
                self.goal = None;
                self.deadline = None;
            }
        }
    }

    /// Next event.
    pub fn poll_event(&mut self) -> Option<SequencerEvent> {
        self.events.pop_front()
    }

    /// Handles a statusword received from the drive.
    pub fn handle_statusword(&mut self, _now: Instant, sw: Statusword) {
        let Some(state) = sw.state() else {
            self.events.push_back(SequencerEvent::InvalidStatusword(sw));
            return;
        };
        if self.state != Some(state) {
            self.state = Some(state);
            self.events.push_back(SequencerEvent::StateChanged(state));
        }
        self.step();
    }

    fn finish(&mut self, ev: SequencerEvent) {
        self.events.push_back(ev);
        self.goal = None;
        self.deadline = None;
    }

    fn step(&mut self) {
        use DriveState::*;
        let (Some(goal), Some(state)) = (self.goal, self.state) else {
            return;
        };
        let faulted = matches!(state, Fault | FaultReactionActive);
        if faulted && goal != Goal::FaultReset {
            self.cw = Controlword::of(Command::DisableVoltage);
            self.finish(SequencerEvent::Faulted(goal));
            return;
        }
        let cmd = match goal {
            Goal::OperationEnabled => match state {
                OperationEnabled => {
                    self.cw = Controlword::of(Command::SwitchOnEnableOperation);
                    self.finish(SequencerEvent::Reached(goal));
                    return;
                }
                SwitchOnDisabled | NotReadyToSwitchOn => Command::Shutdown,
                ReadyToSwitchOn => Command::SwitchOn,
                SwitchedOn => Command::SwitchOnEnableOperation,
                QuickStopActive => Command::DisableVoltage,
                Fault | FaultReactionActive => Command::DisableVoltage,
            },
            Goal::QuickStop => match state {
                QuickStopActive | SwitchOnDisabled | NotReadyToSwitchOn => {
                    self.cw = Controlword::of(Command::QuickStop);
                    self.finish(SequencerEvent::Reached(goal));
                    return;
                }
                _ => Command::QuickStop,
            },
            Goal::Disabled => match state {
                SwitchOnDisabled | NotReadyToSwitchOn => {
                    self.cw = Controlword::of(Command::DisableVoltage);
                    self.finish(SequencerEvent::Reached(goal));
                    return;
                }
                _ => Command::DisableVoltage,
            },
            Goal::FaultReset => match state {
                Fault => {
                    // Alternate bit 7 so every other controlword is a rising edge.
                    self.cw = if self.cw.has(Controlword::FAULT_RESET) {
                        Controlword::of(Command::DisableVoltage)
                    } else {
                        Controlword::of(Command::FaultReset)
                    };
                    return;
                }
                FaultReactionActive => Command::DisableVoltage,
                _ => {
                    self.cw = Controlword::of(Command::DisableVoltage);
                    self.finish(SequencerEvent::Reached(goal));
                    return;
                }
            },
        };
        self.cw = Controlword::of(cmd);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cia402::Cia402Drive;

    /// Runs the sequencer against the device-side machine until the goal is settled.
    fn drive_to(seq: &mut Sequencer, d: &mut Cia402Drive, goal: Goal) -> SequencerEvent {
        seq.handle_statusword(Instant::ZERO, d.statusword());
        seq.request(Instant::ZERO, goal);
        for _ in 0..20 {
            seq.handle_statusword(Instant::ZERO, d.statusword());
            d.handle_controlword(seq.controlword());
            while let Some(e) = seq.poll_event() {
                if !matches!(e, SequencerEvent::StateChanged(_)) {
                    return e;
                }
            }
        }
        panic!("goal {goal:?} not settled");
    }

    #[test]
    fn walks_the_state_machine() {
        let mut d = Cia402Drive::new();
        d.initialised();
        let mut s = Sequencer::new(Duration::from_millis(100));
        assert_eq!(
            drive_to(&mut s, &mut d, Goal::OperationEnabled),
            SequencerEvent::Reached(Goal::OperationEnabled)
        );
        assert_eq!(d.state(), DriveState::OperationEnabled);
        assert_eq!(
            drive_to(&mut s, &mut d, Goal::QuickStop),
            SequencerEvent::Reached(Goal::QuickStop)
        );
        assert_eq!(d.state(), DriveState::QuickStopActive);
        d.motion_stopped();
        assert_eq!(
            drive_to(&mut s, &mut d, Goal::OperationEnabled),
            SequencerEvent::Reached(Goal::OperationEnabled)
        );
        d.fault(crate::emcy::EmcyCode::MOTOR_BLOCKED);
        d.motion_stopped();
        d.clear_fault();
        assert_eq!(
            drive_to(&mut s, &mut d, Goal::OperationEnabled),
            SequencerEvent::Faulted(Goal::OperationEnabled)
        );
        assert_eq!(
            drive_to(&mut s, &mut d, Goal::FaultReset),
            SequencerEvent::Reached(Goal::FaultReset)
        );
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
        assert_eq!(
            drive_to(&mut s, &mut d, Goal::OperationEnabled),
            SequencerEvent::Reached(Goal::OperationEnabled)
        );
        assert_eq!(
            drive_to(&mut s, &mut d, Goal::Disabled),
            SequencerEvent::Reached(Goal::Disabled)
        );
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
    }

    #[test]
    fn times_out_on_a_stuck_drive() {
        let mut s = Sequencer::new(Duration::from_millis(100));
        s.request(Instant::ZERO, Goal::OperationEnabled);
        s.handle_statusword(Instant::ZERO, Statusword(0x0040));
        s.handle_timeout(Instant::from_millis(99));
        assert_eq!(
            s.poll_event(),
            Some(SequencerEvent::StateChanged(DriveState::SwitchOnDisabled))
        );
        assert_eq!(s.poll_event(), None);
        s.handle_timeout(Instant::from_millis(100));
        assert_eq!(
            s.poll_event(),
            Some(SequencerEvent::Timeout {
                goal: Goal::OperationEnabled,
                state: Some(DriveState::SwitchOnDisabled)
            })
        );
        assert_eq!(s.goal(), None);
    }
}
