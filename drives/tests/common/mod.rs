//! A virtual CAN bus on a virtual clock for in-process master/device pairs (the shape of
//! quinn's test pair): deterministic, no sleeps, and a livelock is a test failure.

#![allow(dead_code)]

use drives::{CanFrame, CanNode, Instant};
use std::time::Duration;

/// The bus: the virtual time, a log of every frame, and nodes that are cut off.
pub struct Bus {
    pub now: Instant,
    pub log: Vec<(Instant, usize, CanFrame)>,
    /// Frames sent by these nodes are lost (a pulled cable).
    pub disconnected: Vec<usize>,
}

impl Default for Bus {
    fn default() -> Self {
        Self::new()
    }
}

impl Bus {
    pub fn new() -> Self {
        Bus {
            now: Instant::ZERO,
            log: Vec::new(),
            disconnected: Vec::new(),
        }
    }

    /// Delivers frames until no node has anything to send.
    pub fn settle(&mut self, nodes: &mut [&mut dyn CanNode]) {
        for _ in 0..100_000 {
            let mut moved = false;
            for i in 0..nodes.len() {
                while let Some(f) = nodes[i].poll_transmit() {
                    moved = true;
                    self.log.push((self.now, i, f));
                    if self.disconnected.contains(&i) {
                        continue;
                    }
                    for (j, n) in nodes.iter_mut().enumerate() {
                        if j != i {
                            n.handle_frame(self.now, &f);
                        }
                    }
                }
            }
            if !moved {
                return;
            }
        }
        panic!("livelock: frames still flowing at {:?}", self.now);
    }

    /// Runs every deadline up to `now + d`, then settles at `now + d`.
    pub fn advance(&mut self, nodes: &mut [&mut dyn CanNode], d: Duration) {
        let end = self.now + d;
        let mut spins = 0;
        loop {
            self.settle(nodes);
            let next = nodes.iter().filter_map(|n| n.poll_timeout()).min();
            match next {
                Some(t) if t <= end => {
                    if t <= self.now {
                        spins += 1;
                        assert!(spins < 10_000, "livelock: deadline {t:?} never clears");
                    } else {
                        spins = 0;
                    }
                    self.now = self.now.max(t);
                    for n in nodes.iter_mut() {
                        if n.poll_timeout().is_some_and(|t| t <= self.now) {
                            n.handle_timeout(self.now);
                        }
                    }
                }
                _ => {
                    self.now = end;
                    self.settle(nodes);
                    return;
                }
            }
        }
    }
}

impl Bus {
    /// The traffic so far in `candump -L` format (one line per frame, sender as `nodeN`).
    pub fn candump(&self) -> Vec<String> {
        self.log
            .iter()
            .map(|(t, i, f)| drives::candump::format_line(*t, &format!("node{i}"), f))
            .collect()
    }
}

pub fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}
