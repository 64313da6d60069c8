//! One bus brought online and then stepped in its steady cycle, for the capacity bench
//! (`benches/cycle.rs`) and the allocation test (`tests/cycle_allocations.rs`).
//!
//! Each bus is brought online through the real boot path (the engine's SDO configuration,
//! NMT start and CiA 402 enable against vcan-sim's drives on a virtual clock), then the
//! simulator is dropped and the steady cycle is the engine alone: SYNC, one TPDO1 per axis
//! (position and velocity, the mapping the boot configures), `inputs_complete`, `compute_all`
//! with the PLC's enable and moves, the RPDOs drained, the protocol timeouts checked (and each
//! drive's heartbeat and status TPDO2 every 100 cycles, as the boot configures them), and the
//! runner's publication (every status gathered, the event history's transitions found). So the
//! simulated plants' cost is not counted as the gateway's.
#![allow(dead_code)] // each user takes what it needs

use std::collections::HashMap;
use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use drives::{CanFrame, CanNode, Instant};
use linegate::bus_link::BusLink;
use linegate::engine::{BusCommands, BusEngine};
use linegate::history::{Entry, Offsets, Transitions};
use linegate::image::{
    command_bits as cb, status_bits as sb, AxisCommand, AxisStatus, CommandImage, GroupStatus,
    HeaterStatus, ProcessImage, StatusSpares,
};
use linegate::pacer::MonoTime;
use linegate::settings::{BusSettings, Settings};
use linegate::sim_bus::sim_config;
use linegate::transport::{CanTransport, TransportError};
use vcan_sim::Simulator;

/// Cycle period of every bus [ms] (the 1 kHz of the issue).
pub const PERIOD_MS: u64 = 1;
/// Cycles between two PLC moves, alternating between two targets: the moves below take about
/// 0.45 s, so the axes are in motion for most cycles and settle briefly at each end.
pub const MOVE_EVERY: u64 = 500;
/// The two move targets [rad] (the PLC writes user units: degrees by default).
const TARGETS_RAD: [f64; 2] = [0.0, 6.0];
/// The drives' heartbeat and status TPDO (TPDO2 event timer) period in cycles, as the boot
/// configures them (1017h = 100 ms, 1801h event timer = `plan::STATUS_EVENT_TIMER_MS`).
const SLOW_FRAMES_EVERY: u64 = 100;
/// Cycles allowed for the boot and the enable before the bench gives up.
const BRING_UP_CYCLES: usize = 5_000;

/// The cycle the configuration is validated at [us]: long enough for the bus-load check to
/// accept 16 axes at 1 Mbit/s (see [`bus_settings`]).
const VALIDATED_CYCLE_US: u32 = 5_000;

/// The configuration of one simulated bus of `axes` axes (node ids 1..=axes, defaults
/// otherwise: ii controller, 2^17 counts per revolution), run at a 1 ms cycle.
///
/// The gateway refuses 4 or more axes at 1 ms on a 1 Mbit/s bus (its worst-case bus load,
/// bit stuffing included, is above 100 %: a CAN bandwidth limit, not a CPU one), so the file
/// is validated at [`VALIDATED_CYCLE_US`] and the validated settings get the 1 ms cycle after.
/// Nothing else validated depends on the cycle for a `sim` bus with these defaults (the
/// RPDO deadline is off on `sim`, and the loop-bandwidth bound only loosens at 1 ms).
fn bus_settings(name: &str, axes: usize) -> BusSettings {
    let mut toml =
        format!("[[bus]]\nname = \"{name}\"\nkind = \"sim\"\ncycle_us = {VALIDATED_CYCLE_US}\n");
    for i in 1..=axes {
        toml.push_str(&format!(
            "[[bus.axis]]\nname = \"{name}_a{i}\"\nnode_id = {i}\n"
        ));
    }
    // A line's virtual master, running: its step is in the cycle too.
    toml.push_str(&format!(
        "[[bus.virtual_master]]\nname = \"{name}_line\"\npitch = 250.0\nacceleration = 500.0\nmax_ppm = 200.0\n"
    ));
    let settings = Settings::from_toml_str(&toml, "bench.toml", Some(HashMap::new()))
        .expect("the bench configuration is valid");
    let mut bus = settings
        .buses
        .into_iter()
        .next()
        .expect("the bench configuration has a bus");
    bus.cycle = Duration::from_millis(PERIOD_MS);
    bus
}

/// What the bench plays of one drive once it is online: the node id, and the last status TPDO
/// (statusword + error code) the real drive sent, repeated at its event timer.
#[derive(Debug, Clone)]
struct SyntheticDrive {
    node: u8,
    tpdo2: [u8; 4],
    rad_per_count: f64,
}

/// The buffers the runner publishes from.
struct Published {
    axes: Vec<AxisStatus>,
    groups: Vec<GroupStatus>,
    heaters: Vec<HeaterStatus>,
    transitions: Transitions,
    events: Vec<Entry>,
    spares: StatusSpares,
}

/// One bus: its engine, the PLC's commands, the virtual clock and the synthetic drives.
pub struct Rig {
    engine: BusEngine,
    /// The process image the PLC writes its commands to and reads the status from.
    image: Arc<ProcessImage>,
    /// Whether the rig plays the PLC itself (its moves written to the image every
    /// `MOVE_EVERY` cycles); false when a PLC elsewhere writes them ([`Rig::external_plc`]).
    plc_in_rig: bool,
    /// The runner's side of the commands: the last sequence seen, the copy it reads into,
    /// the writes it has seen, and this bus' slice.
    seen_seq: u64,
    commands: CommandImage,
    commands_seen: u64,
    cmds: BusCommands,
    /// The bus link the frames leave through (to a [`Sink`]).
    link: BusLink,
    /// The runner's publication buffers, kept across cycles as the runner keeps them.
    published: Published,
    drives: Vec<SyntheticDrive>,
    now: Instant,
    cycle: u64,
    move_count: u32,
    user_per_rad: f64,
}

impl Rig {
    /// The axes on this bus.
    pub fn axes(&self) -> usize {
        self.drives.len()
    }

    /// A bus of `axes` axes, booted and enabled against simulated drives, its axes holding
    /// still, ready for [`Rig::step`].
    pub fn online(name: &str, axes: usize) -> Self {
        let bus = bus_settings(name, axes);
        let mut sim = Simulator::from_config(&sim_config(&bus)).expect("simulated drives");
        let mut engine = BusEngine::new(&bus, false);
        let now = Instant::ZERO;
        sim.boot(now);
        engine.start(now);
        let enable = AxisCommand {
            command: cb::ENABLE,
            plc: true,
            ..Default::default()
        };
        let image = ProcessImage::with_units(axes, 0, 0, 1);
        image
            .write_commands(|c| {
                c.axes.fill(enable);
                Ok::<(), ()>(())
            })
            .expect("the enable is written");
        let mut rig = Self {
            engine,
            image: image.clone(),
            plc_in_rig: true,
            seen_seq: 0,
            commands: CommandImage::default(),
            commands_seen: 0,
            cmds: BusCommands {
                axes: vec![Some(enable); axes],
                groups: Vec::new(),
                heaters: Vec::new(),
                masters: vec![Some(linegate::image::MasterCommand {
                    command: linegate::image::master_command_bits::START,
                    ppm: 120.0,
                    start_edges: 1,
                    stop_edges: 0,
                    plc: true,
                })],
            },
            drives: bus
                .axes
                .iter()
                .map(|a| SyntheticDrive {
                    node: a.node_id,
                    tpdo2: [0; 4],
                    rad_per_count: a.rad_per_count(),
                })
                .collect(),
            now,
            cycle: 0,
            move_count: 0,
            published: Published {
                spares: StatusSpares::new(&image),
                axes: Vec::new(),
                groups: Vec::new(),
                heaters: Vec::new(),
                transitions: Transitions::default(),
                events: Vec::new(),
            },
            link: BusLink::new(Box::new(Sink), None),
            user_per_rad: bus.axes[0].user_units_per_rad(),
        };
        rig.bring_up(&mut sim);
        rig
    }

    /// Runs cycles with the simulated drives in the loop (as `engine_tests` does) until every
    /// axis is enabled under the PLC's command.
    fn bring_up(&mut self, sim: &mut Simulator) {
        for _ in 0..BRING_UP_CYCLES {
            self.now = self.now + Duration::from_millis(PERIOD_MS);
            if sim.poll_timeout().is_some_and(|t| t <= self.now) {
                sim.handle_timeout(self.now);
            }
            if self.engine.poll_timeout().is_some_and(|t| t <= self.now) {
                self.engine.handle_timeout(self.now);
            }
            self.engine.begin_cycle(self.now);
            self.exchange(sim);
            self.engine.compute_all(self.now, &self.cmds);
            self.exchange(sim);
            while self.engine.poll_event().is_some() {}
            if self.all_enabled() {
                return;
            }
        }
        panic!(
            "bus not enabled after {BRING_UP_CYCLES} cycles: {:?} {:?}",
            self.engine.links(),
            self.engine.statuses()
        );
    }

    /// Delivers frames both ways until the bus is quiet, keeping each drive's last status TPDO.
    fn exchange(&mut self, sim: &mut Simulator) {
        loop {
            let mut quiet = true;
            while let Some(f) = self.engine.poll_transmit() {
                sim.handle_frame(self.now, &f);
                quiet = false;
            }
            while let Some(f) = sim.poll_transmit() {
                self.note_status_tpdo(&f);
                self.engine.handle_frame(self.now, &f);
                quiet = false;
            }
            if quiet {
                return;
            }
        }
    }

    fn note_status_tpdo(&mut self, f: &CanFrame) {
        let Some(id) = f.std_id() else { return };
        if let Some(d) = self
            .drives
            .iter_mut()
            .find(|d| 0x280 + u16::from(d.node) == id)
        {
            let n = f.data().len().min(4);
            d.tpdo2[..n].copy_from_slice(&f.data()[..n]);
        }
    }

    pub fn all_enabled(&self) -> bool {
        self.engine
            .statuses()
            .iter()
            .all(|s| s.status & sb::ENABLED != 0 && s.status & sb::FAULT == 0)
    }

    /// Panics unless every axis is still enabled and unfaulted: a bench that faulted its axes
    /// would measure the cheap path of a stopped loop.
    pub fn expect_healthy(&self, case: &str) {
        assert!(
            self.all_enabled(),
            "{case}: an axis left Operation enabled during the measurement: {:?}",
            self.engine.statuses()
        );
    }

    /// Every `MOVE_EVERY` cycles the PLC starts a move to the other target (a new
    /// `start_edges` count is a rising edge of START_MOVE), written to the process image.
    fn plc_commands(&mut self) {
        if !self.plc_in_rig || !self.cycle.is_multiple_of(MOVE_EVERY) {
            return;
        }
        self.move_count += 1;
        let target = TARGETS_RAD[(self.move_count % 2) as usize] * self.user_per_rad;
        plc_move(&self.image, target, self.move_count);
    }

    /// From now on the PLC is elsewhere (another thread, with [`plc_move`]): the rig stops
    /// writing moves. Returns the image it writes to.
    pub fn external_plc(&mut self) -> Arc<ProcessImage> {
        self.plc_in_rig = false;
        self.image.clone()
    }

    /// The PLC target of move `n` (user units), alternating between the two targets.
    pub fn move_target(&self, n: u32) -> f64 {
        TARGETS_RAD[(n % 2) as usize] * self.user_per_rad
    }

    /// Snapshots the publication had to allocate (no spare free).
    pub fn snapshots_allocated(&self) -> u64 {
        self.published.spares.allocated()
    }

    /// Cycles run since the bus came online.
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    /// How many PLC writes the cycle has taken in.
    pub fn commands_seen(&self) -> u64 {
        self.commands_seen
    }

    /// What the runner does before computing: the PLC's commands, if they changed, without
    /// waiting (into the buffer it keeps), and this bus' slice of them.
    fn read_commands(&mut self) {
        if self
            .image
            .try_commands_into(&mut self.seen_seq, &mut self.commands)
        {
            self.commands_seen += 1;
        }
        for (i, o) in self.cmds.axes.iter_mut().enumerate() {
            *o = self.commands.axes.get(i).filter(|c| c.plc).copied();
        }
    }

    /// The TPDO1 drive `i` sends at this SYNC: position 6064h and velocity 606Ch (32 bit each,
    /// counts and counts/s), a drive that tracks the last reference with a small ripple, so
    /// the values change every cycle and the following error stays far below its limit.
    fn tpdo1(&self, i: usize) -> CanFrame {
        let d = &self.drives[i];
        let (reference, _, _) = self
            .engine
            .runtime(i)
            .expect("every configured axis has a runtime")
            .last();
        let ripple = 1e-4 * ((self.cycle + i as u64) % 7) as f64;
        let pos = ((reference.position_rad + ripple) / d.rad_per_count).round() as i32;
        let vel = (reference.velocity_radps / d.rad_per_count).round() as i32;
        let mut data = [0u8; 8];
        data[..4].copy_from_slice(&pos.to_le_bytes());
        data[4..].copy_from_slice(&vel.to_le_bytes());
        CanFrame::new(0x180 + u16::from(d.node), &data).expect("valid TPDO1")
    }

    /// The frames a drive sends every `SLOW_FRAMES_EVERY` cycles (staggered by axis): its
    /// heartbeat (operational) and its status TPDO2 on the event timer.
    fn slow_frames(&mut self, i: usize) {
        if !(self.cycle + i as u64).is_multiple_of(SLOW_FRAMES_EVERY) {
            return;
        }
        let d = &self.drives[i];
        let hb = CanFrame::new(0x700 + u16::from(d.node), &[0x05]).expect("valid heartbeat");
        let status = CanFrame::new(0x280 + u16::from(d.node), &d.tpdo2).expect("valid TPDO2");
        self.engine.handle_frame(self.now, &hb);
        self.engine.handle_frame(self.now, &status);
    }

    /// One steady cycle, as the runner drives it (without the pacer and with a transport that
    /// only counts): SYNC, the drives' TPDOs, the inputs check, the computation with the PLC's
    /// commands, the RPDOs sent through the bus link, the protocol timeouts checked, the link's
    /// controller check, the publication. Returns the frames sent.
    pub fn step(&mut self) -> usize {
        self.cycle += 1;
        self.now = self.now + Duration::from_millis(PERIOD_MS);
        self.engine.begin_cycle(self.now);
        let mut sent = self.drain();
        for i in 0..self.drives.len() {
            let f = self.tpdo1(i);
            self.engine.handle_frame(self.now, &f);
            self.slow_frames(i);
        }
        debug_assert!(self.engine.inputs_complete());
        black_box(self.engine.inputs_complete());
        self.plc_commands();
        self.read_commands();
        self.engine.compute_all(self.now, &self.cmds);
        sent += self.drain();
        if self.engine.poll_timeout().is_some_and(|t| t <= self.now) {
            self.engine.handle_timeout(self.now);
            sent += self.drain();
        }
        while let Some(ev) = self.engine.poll_event() {
            black_box(ev);
        }
        self.link
            .check(MonoTime::now())
            .expect("the sink's controller is fine");
        self.publish();
        sent
    }

    /// What the runner does after the cycle to publish it: every status gathered, the cycle's
    /// transitions found for the event history.
    fn publish(&mut self) {
        let p = &mut self.published;
        self.engine.statuses_into(&mut p.axes);
        self.engine.group_statuses_into(&mut p.groups);
        self.engine.heater_statuses_into(&mut p.heaters);
        p.events.clear();
        p.transitions.observe(
            || 0,
            Offsets {
                axis: 0,
                group: 0,
                heater: 0,
                bus: 0,
            },
            &p.axes,
            &p.groups,
            &p.heaters,
            &self.link.health(),
            Some(false),
            &mut p.events,
        );
        black_box(&p.events);
        let cycle = self.cycle as u32;
        self.image.update_status_into(&mut p.spares, |s| {
            s.axes.copy_from_slice(&p.axes);
            s.gateway.cycle_counter = cycle;
        });
    }

    /// Sends every queued frame through the bus link, as the runner does, to a transport that
    /// counts them; returns how many went out.
    fn drain(&mut self) -> usize {
        let before = self.link.health().frames_tx;
        self.link
            .flush(&mut self.engine, MonoTime::now())
            .expect("the sink accepts every frame");
        (self.link.health().frames_tx - before) as usize
    }
}

/// The PLC's move `n` to `target` (user units) on every axis, written to `image` as the Modbus
/// server writes it.
pub fn plc_move(image: &ProcessImage, target: f64, n: u32) {
    image
        .write_commands(|c| {
            for a in &mut c.axes {
                a.command = cb::ENABLE;
                a.target_position = target;
                a.start_edges = n;
            }
            Ok::<(), ()>(())
        })
        .expect("the move is written");
}

/// A transport that takes every frame and receives none: the bench's and the allocation
/// test's stand-in for the CAN interface, so the bus link's own work is in the cycle.
struct Sink;

impl CanTransport for Sink {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        black_box(frame);
        Ok(())
    }

    fn recv_until(&mut self, _deadline: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        Ok(None)
    }

    fn name(&self) -> &str {
        "sink"
    }
}
