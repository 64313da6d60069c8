//! The drives master and a simulator on a virtual clock and a virtual bus (quinn's test-pair
//! shape): deterministic, no sleeps, a livelock fails the test.
#![allow(dead_code)]

use drives::master::{Master, MasterEvent};
use drives::sdo::SdoClientEvent;
use drives::sync::SyncProducer;
use drives::{CanFrame, CanNode, Instant, NodeId};
use std::time::Duration;
use vcan_sim::{SimConfig, Simulator};

pub struct Pair {
    pub now: Instant,
    pub master: Master,
    pub sim: Simulator,
    /// Every frame with its time and sender (0 master, 1 simulator).
    pub log: Vec<(Instant, u8, CanFrame)>,
    pub events: Vec<MasterEvent>,
}

pub fn node(n: u8) -> NodeId {
    NodeId::new(n).unwrap()
}

impl Pair {
    pub fn new(config: &SimConfig) -> Self {
        let mut sim = Simulator::from_config(config).unwrap();
        sim.boot(Instant::ZERO);
        let mut p = Pair {
            now: Instant::ZERO,
            master: Master::new(Duration::from_millis(100)),
            sim,
            log: Vec::new(),
            events: Vec::new(),
        };
        p.settle();
        p
    }

    pub fn settle(&mut self) {
        for _ in 0..10_000 {
            let mut moved = false;
            while let Some(f) = self.master.poll_transmit() {
                moved = true;
                self.log.push((self.now, 0, f));
                self.sim.handle_frame(self.now, &f);
            }
            while let Some(f) = self.sim.poll_transmit() {
                moved = true;
                self.log.push((self.now, 1, f));
                self.master.handle_frame(self.now, &f);
            }
            while let Some(e) = self.master.poll_event() {
                self.events.push(e);
            }
            if !moved {
                return;
            }
        }
        panic!("livelock at {:?}", self.now);
    }

    /// Runs every deadline up to `now + d`, calling `on_step` after each settled instant.
    pub fn advance_with(&mut self, d: Duration, mut on_step: impl FnMut(&mut Self)) {
        let end = self.now + d;
        loop {
            self.settle();
            on_step(self);
            self.settle();
            let next = [self.master.poll_timeout(), self.sim.poll_timeout()]
                .into_iter()
                .flatten()
                .min();
            match next {
                Some(t) if t <= end => {
                    self.now = self.now.max(t);
                    if self.master.poll_timeout().is_some_and(|t| t <= self.now) {
                        self.master.handle_timeout(self.now);
                    }
                    if self.sim.poll_timeout().is_some_and(|t| t <= self.now) {
                        self.sim.handle_timeout(self.now);
                    }
                }
                _ => {
                    self.now = end;
                    self.settle();
                    return;
                }
            }
        }
    }

    pub fn advance(&mut self, d: Duration) {
        self.advance_with(d, |_| {});
    }

    /// An SDO download that must succeed.
    pub fn write(&mut self, n: u8, index: u16, sub: u8, data: &[u8]) {
        self.events.clear();
        self.master
            .download(self.now, node(n), index, sub, data.to_vec())
            .unwrap();
        self.settle();
        let ok = self.events.iter().any(|e| {
            matches!(
                e,
                MasterEvent::Sdo {
                    event: SdoClientEvent::Downloaded { .. },
                    ..
                }
            )
        });
        assert!(ok, "download {index:04X}:{sub} to {n}: {:?}", self.events);
    }

    /// An SDO upload that must succeed.
    pub fn read(&mut self, n: u8, index: u16, sub: u8) -> Vec<u8> {
        self.events.clear();
        self.master.upload(self.now, node(n), index, sub).unwrap();
        self.settle();
        for e in &self.events {
            if let MasterEvent::Sdo {
                event: SdoClientEvent::Uploaded { data, .. },
                ..
            } = e
            {
                return data.clone();
            }
        }
        panic!("upload {index:04X}:{sub} from {n}: {:?}", self.events);
    }

    pub fn start_sync(&mut self, period_us: u64) {
        let p = SyncProducer::new(0x80, Duration::from_micros(period_us), 0).unwrap();
        self.master.start_sync(self.now, p);
    }

    /// Frames sent by the simulator with this COB-ID, since `from`.
    pub fn sent(&self, cob: u16, from: Instant) -> Vec<(Instant, CanFrame)> {
        self.log
            .iter()
            .filter(|(t, who, f)| *who == 1 && *t >= from && f.std_id() == Some(cob))
            .map(|(t, _, f)| (*t, *f))
            .collect()
    }
}

pub fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}
