//! The master's side of the `shared` PDO layout (see [`crate::plan`]): the torque frames that
//! carry up to four axes each, the controlword sent on change, and the velocity derived from
//! positions. Pure and allocation-free once built: the engine calls it every cycle.
use crate::plan::TorqueSlot;

/// The controlword RPDO of one axis: every new value in order, one per `inhibit` cycles at
/// most, and the last one again after `refresh` cycles without a change.
///
/// Why every value and not the latest: a one-cycle pulse (the fault-reset bit 7, CiA 402
/// §6.3.1.1 acts on its rising edge) that came within the inhibit time would otherwise be
/// merged away. The queue holds [`ControlwordSender::DEPTH`] values; past that the newest
/// replaces the last queued (the state machine waits on the drive's status between its
/// steps, so it never gets there in practice).
#[derive(Debug, Clone)]
pub struct ControlwordSender {
    inhibit: u64,
    refresh: u64,
    queue: [u16; Self::DEPTH],
    queued: usize,
    last: Option<u16>,
    sent_at: u64,
}

impl ControlwordSender {
    pub const DEPTH: usize = 4;

    /// `inhibit` and `refresh` in cycles (at least 1).
    pub fn new(inhibit: u64, refresh: u64) -> Self {
        Self {
            inhibit: inhibit.max(1),
            refresh: refresh.max(1),
            queue: [0; Self::DEPTH],
            queued: 0,
            last: None,
            sent_at: 0,
        }
    }

    /// Whether a controlword went out since the last [`ControlwordSender::reset`].
    pub fn has_sent(&self) -> bool {
        self.last.is_some()
    }

    /// Forgets what was sent (the drive rebooted: the next value goes out at once).
    pub fn reset(&mut self) {
        self.queued = 0;
        self.last = None;
    }

    /// This cycle's controlword in, the value to send at `cycle` out (if any).
    pub fn step(&mut self, cycle: u64, controlword: u16) -> Option<u16> {
        let newest = if self.queued > 0 {
            Some(self.queue[self.queued - 1])
        } else {
            self.last
        };
        if newest != Some(controlword) {
            if self.queued < Self::DEPTH {
                self.queued += 1;
            }
            self.queue[self.queued - 1] = controlword;
        }
        let since = cycle.saturating_sub(self.sent_at);
        let send = match self.last {
            None => self.pop(),
            Some(_) if since >= self.inhibit && self.queued > 0 => self.pop(),
            Some(last) if since >= self.refresh => Some(last),
            Some(_) => None,
        };
        if let Some(v) = send {
            self.last = Some(v);
            self.sent_at = cycle;
        }
        send
    }

    fn pop(&mut self) -> Option<u16> {
        if self.queued == 0 {
            return None;
        }
        let v = self.queue[0];
        self.queue.copy_within(1..self.queued, 0);
        self.queued -= 1;
        Some(v)
    }
}

/// One shared torque RPDO: its COB-ID and the slots filled this cycle.
#[derive(Debug, Clone)]
pub struct SharedTorques {
    pub cob_id: u16,
    data: [u8; 8],
    len: usize,
    /// Some drive of the chunk is online this cycle: the frame goes out.
    wanted: bool,
}

impl SharedTorques {
    /// The frames of a bus' torque slots (one per chunk, in chunk order).
    pub fn for_slots(slots: &[Option<TorqueSlot>]) -> Vec<SharedTorques> {
        let mut out: Vec<SharedTorques> = Vec::new();
        for t in slots.iter().flatten() {
            if t.chunk == out.len() {
                out.push(SharedTorques {
                    cob_id: t.cob_id,
                    data: [0; 8],
                    len: 2 * t.slots,
                    wanted: false,
                });
            }
        }
        out
    }

    /// Puts an online axis' torque into its slot.
    pub fn set(&mut self, slot: usize, torque: i16) {
        self.data[2 * slot..2 * slot + 2].copy_from_slice(&torque.to_le_bytes());
        self.wanted = true;
    }

    /// The frame's data if an axis of it is online, and clears the slots for the next cycle
    /// (an axis that is not online this cycle sends torque 0).
    pub fn take(&mut self) -> Option<([u8; 8], usize)> {
        let out = self.wanted.then_some((self.data, self.len));
        self.data = [0; 8];
        self.wanted = false;
        out
    }
}

/// The velocity [counts/s] between two position samples `cycles` SYNCs apart, saturated to
/// the INTEGER32 of 606Ch.
pub fn velocity_counts_s(from: i64, to: i64, cycles: u64, cycle_s: f64) -> i32 {
    if cycles == 0 {
        return 0;
    }
    let v = (to - from) as f64 / (cycles as f64 * cycle_s);
    v.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `words` (one per cycle) through a sender; the cycles at which a value went out.
    fn sent(s: &mut ControlwordSender, words: &[u16]) -> Vec<(u64, u16)> {
        words
            .iter()
            .enumerate()
            .filter_map(|(c, w)| s.step(c as u64, *w).map(|v| (c as u64, v)))
            .collect()
    }

    #[test]
    fn the_first_value_goes_at_once_then_only_changes_and_refreshes() {
        let mut s = ControlwordSender::new(10, 100);
        let words = vec![0x06u16; 250];
        assert_eq!(sent(&mut s, &words), [(0, 6), (100, 6), (200, 6)]);
    }

    #[test]
    fn a_pulse_shorter_than_the_inhibit_time_still_reaches_the_drive() {
        // 0x0F, then at cycle 3 a one-cycle fault reset (0x80), then 0x0F again.
        let mut s = ControlwordSender::new(10, 100);
        let mut words = vec![0x0Fu16; 40];
        words[3] = 0x80;
        assert_eq!(
            sent(&mut s, &words),
            [(0, 0x0F), (10, 0x80), (20, 0x0F)],
            "every value, in order, one per inhibit time"
        );
    }

    #[test]
    fn a_change_after_the_inhibit_time_goes_at_once() {
        let mut s = ControlwordSender::new(10, 100);
        let mut words = vec![0x06u16; 30];
        for w in &mut words[15..] {
            *w = 0x07;
        }
        assert_eq!(sent(&mut s, &words), [(0, 6), (15, 7)]);
    }

    #[test]
    fn a_burst_keeps_the_first_values_and_the_newest() {
        let mut s = ControlwordSender::new(10, 1000);
        // Sent 1 at cycle 0; then 2..=9 in cycles 1..=8: the queue keeps 2, 3, 4 and the newest.
        let mut words: Vec<u16> = (1..=9).collect();
        words.extend(std::iter::repeat_n(9, 60));
        let out: Vec<u16> = sent(&mut s, &words).into_iter().map(|(_, v)| v).collect();
        assert_eq!(out, [1, 2, 3, 4, 9]);
    }

    #[test]
    fn after_a_reset_the_value_goes_at_once() {
        let mut s = ControlwordSender::new(10, 100);
        assert_eq!(s.step(0, 6), Some(6));
        assert_eq!(s.step(1, 6), None);
        s.reset();
        assert_eq!(s.step(2, 6), Some(6));
    }

    #[test]
    fn shared_frames_carry_each_axis_in_its_slot_and_zero_for_the_absent() {
        let slot = |chunk, slot, slots| {
            Some(TorqueSlot {
                cob_id: 0x201 + 4 * chunk as u16,
                chunk,
                slot,
                slots,
            })
        };
        let slots = [
            slot(0, 0, 4),
            slot(0, 1, 4),
            slot(0, 2, 4),
            slot(0, 3, 4),
            slot(1, 0, 1),
        ];
        let mut frames = SharedTorques::for_slots(&slots);
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[1].cob_id, 0x205);
        frames[0].set(1, -2);
        frames[0].set(3, 0x0102);
        assert_eq!(
            frames[0].take(),
            Some(([0, 0, 0xFE, 0xFF, 0, 0, 0x02, 0x01], 8))
        );
        assert_eq!(frames[1].take(), None, "no axis of it online");
        assert_eq!(frames[0].take(), None, "cleared for the next cycle");
    }

    #[test]
    fn velocity_from_positions_spans_the_syncs_between_them() {
        assert_eq!(velocity_counts_s(0, 131, 1, 1e-3), 131_000);
        assert_eq!(velocity_counts_s(0, 262, 2, 1e-3), 131_000, "a missed TPDO");
        assert_eq!(velocity_counts_s(10, 0, 1, 1e-3), -10_000);
        assert_eq!(velocity_counts_s(0, i64::MAX / 2, 1, 1e-3), i32::MAX);
        assert_eq!(velocity_counts_s(0, 5, 0, 1e-3), 0);
    }
}
