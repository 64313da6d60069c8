//! Capacity of the gateway (issue 17): the cost of one steady cycle of a bus engine with 1, 4, 8
//! and 16 axes, and of 8 buses of 4 axes stepped one after another in one process, the drives
//! fed synthetic TPDOs. `cargo bench -p linegate --bench cycle` runs the criterion groups, then
//! prints a Markdown table (per-cycle and per-axis cost, and the fraction of one core that 32
//! axes at 1 kHz take); `CYCLE_TABLE_ONLY=1 cargo bench -p linegate --bench cycle` prints only
//! the table. Nothing here asserts on time: the numbers depend on the machine.
//!
//! Each bus is brought online through the real boot path (the engine's SDO configuration,
//! NMT start and CiA 402 enable against vcan-sim's drives on a virtual clock), then the
//! simulator is dropped and the measured cycle is the engine alone: SYNC, one TPDO1 per axis
//! (position and velocity, the mapping the boot configures), `inputs_complete`, `compute_all`
//! with the PLC's enable and moves, the RPDOs drained, the protocol timeouts checked (and each
//! drive's heartbeat and status TPDO2 every 100 cycles, as the boot configures them). So the
//! simulated plants' cost is not counted as the gateway's.
use std::collections::HashMap;
use std::hint::black_box;
use std::time::{Duration, Instant as WallClock};

use criterion::{BenchmarkId, Criterion};
use drives::{CanFrame, CanNode, Instant};
use linegate::engine::{BusCommands, BusEngine};
use linegate::image::{command_bits as cb, status_bits as sb, AxisCommand};
use linegate::settings::{BusSettings, Settings};
use linegate::sim_bus::sim_config;
use vcan_sim::Simulator;

/// Cycle period of every bus [ms] (the 1 kHz of the issue).
const PERIOD_MS: u64 = 1;
/// Cycles between two PLC moves, alternating between two targets: the moves below take about
/// 0.45 s, so the axes are in motion for most cycles and settle briefly at each end.
const MOVE_EVERY: u64 = 500;
/// The two move targets [rad] (the PLC writes user units: degrees by default).
const TARGETS_RAD: [f64; 2] = [0.0, 6.0];
/// The drives' heartbeat and status TPDO (TPDO2 event timer) period in cycles, as the boot
/// configures them (1017h = 100 ms, 1801h event timer = `plan::STATUS_EVENT_TIMER_MS`).
const SLOW_FRAMES_EVERY: u64 = 100;
/// Cycles allowed for the boot and the enable before the bench gives up.
const BRING_UP_CYCLES: usize = 5_000;

/// The single-bus cases (axes on one bus) and the multi-bus one (buses x axes).
const SINGLE_BUS_AXES: [usize; 4] = [1, 4, 8, 16];
const MULTI_BUS: (usize, usize) = (8, 4);

/// The hand-timed table: cycles per batch, and batches (the median is reported).
const TABLE_CYCLES: usize = 20_000;
const TABLE_BATCHES: usize = 5;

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

/// One bus: its engine, the PLC's commands, the virtual clock and the synthetic drives.
struct Rig {
    engine: BusEngine,
    cmds: BusCommands,
    drives: Vec<SyntheticDrive>,
    now: Instant,
    cycle: u64,
    move_count: u32,
    user_per_rad: f64,
}

impl Rig {
    /// A bus of `axes` axes, booted and enabled against simulated drives, its axes holding
    /// still, ready for [`Rig::step`].
    fn online(name: &str, axes: usize) -> Self {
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
        let mut rig = Self {
            engine,
            cmds: BusCommands {
                axes: vec![Some(enable); axes],
                groups: Vec::new(),
                heaters: Vec::new(),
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

    fn all_enabled(&self) -> bool {
        self.engine
            .statuses()
            .iter()
            .all(|s| s.status & sb::ENABLED != 0 && s.status & sb::FAULT == 0)
    }

    /// Panics unless every axis is still enabled and unfaulted: a bench that faulted its axes
    /// would measure the cheap path of a stopped loop.
    fn expect_healthy(&self, case: &str) {
        assert!(
            self.all_enabled(),
            "{case}: an axis left Operation enabled during the measurement: {:?}",
            self.engine.statuses()
        );
    }

    /// Every `MOVE_EVERY` cycles the PLC starts a move to the other target (a new
    /// `start_edges` count is a rising edge of START_MOVE).
    fn plc_commands(&mut self) {
        if !self.cycle.is_multiple_of(MOVE_EVERY) {
            return;
        }
        self.move_count += 1;
        let target = TARGETS_RAD[(self.move_count % 2) as usize] * self.user_per_rad;
        for c in self.cmds.axes.iter_mut().flatten() {
            c.command = cb::ENABLE;
            c.target_position = target;
            c.start_edges = self.move_count;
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

    /// One steady cycle, as the runner drives it (without the pacer, the transport and the
    /// publication): SYNC, the drives' TPDOs, the inputs check, the computation with the PLC's
    /// commands, the RPDOs drained, the protocol timeouts checked. Returns the frames sent.
    fn step(&mut self) -> usize {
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
        self.engine.compute_all(self.now, &self.cmds);
        sent += self.drain();
        if self.engine.poll_timeout().is_some_and(|t| t <= self.now) {
            self.engine.handle_timeout(self.now);
            sent += self.drain();
        }
        while let Some(ev) = self.engine.poll_event() {
            black_box(ev);
        }
        sent
    }

    /// Takes every queued frame off the engine (what the transport would send).
    fn drain(&mut self) -> usize {
        let mut n = 0;
        while let Some(f) = self.engine.poll_transmit() {
            black_box(f);
            n += 1;
        }
        n
    }
}

/// Several buses of one process, stepped one after another (what one core would do if the
/// gateway's bus threads shared it).
struct Line {
    buses: Vec<Rig>,
}

impl Line {
    fn new(buses: usize, axes: usize) -> Self {
        Self {
            buses: (0..buses)
                .map(|b| Rig::online(&format!("bus{b}"), axes))
                .collect(),
        }
    }

    fn axes(&self) -> usize {
        self.buses.iter().map(|r| r.drives.len()).sum()
    }

    fn step(&mut self) -> usize {
        self.buses.iter_mut().map(Rig::step).sum()
    }

    fn expect_healthy(&self, case: &str) {
        for r in &self.buses {
            r.expect_healthy(case);
        }
    }
}

/// The case's name in criterion's ids and in the table.
fn case_name(buses: usize, axes: usize) -> String {
    if buses == 1 {
        format!("1 bus x {axes}")
    } else {
        format!("{buses} buses x {axes}")
    }
}

/// Every case: (buses, axes per bus).
fn cases() -> Vec<(usize, usize)> {
    SINGLE_BUS_AXES
        .iter()
        .map(|&a| (1, a))
        .chain(std::iter::once(MULTI_BUS))
        .collect()
}

fn engine_cycle(c: &mut Criterion) {
    let mut g = c.benchmark_group("engine_cycle");
    for (buses, axes) in cases() {
        let mut line = Line::new(buses, axes);
        g.bench_function(BenchmarkId::from_parameter(case_name(buses, axes)), |b| {
            b.iter(|| black_box(line.step()))
        });
        line.expect_healthy(&case_name(buses, axes));
    }
    g.finish();
}

/// Median of `TABLE_BATCHES` batches of `TABLE_CYCLES` cycles, in ns per cycle.
fn hand_timed_ns(line: &mut Line) -> f64 {
    for _ in 0..TABLE_CYCLES / 10 {
        black_box(line.step());
    }
    let mut batches: Vec<f64> = (0..TABLE_BATCHES)
        .map(|_| {
            let t0 = WallClock::now();
            for _ in 0..TABLE_CYCLES {
                black_box(line.step());
            }
            t0.elapsed().as_secs_f64() * 1e9 / TABLE_CYCLES as f64
        })
        .collect();
    batches.sort_by(f64::total_cmp);
    batches[batches.len() / 2]
}

/// The capacity table: per case the median cost of a cycle and per axis; for the 8 x 4 case
/// (32 axes) the fraction of one core at 1 kHz (cost of a cycle x 1000 cycles per second).
fn print_table() {
    println!();
    println!(
        "Capacity ({TABLE_BATCHES} batches of {TABLE_CYCLES} cycles, median; 1 kHz = 1 000 000 ns per second):"
    );
    println!();
    println!("| case | axes | ns per cycle | ns per axis | one core at 1 kHz |");
    println!("|---|---:|---:|---:|---:|");
    for (buses, axes) in cases() {
        let mut line = Line::new(buses, axes);
        let ns = hand_timed_ns(&mut line);
        line.expect_healthy(&case_name(buses, axes));
        let n = line.axes();
        let core = ns * (1000 / PERIOD_MS) as f64 / 1e9;
        println!(
            "| {} | {n} | {ns:.0} | {:.0} | {:.2} % |",
            case_name(buses, axes),
            ns / n as f64,
            core * 100.0
        );
    }
    println!();
    println!("(the last column is the fraction of one core the case's axes take at 1 kHz; the issue's target: 32 axes, the 8 buses x 4 row, under 10 %)");
}

/// The table is a measurement: printed under `cargo bench` (which passes `--bench`) or with
/// `CYCLE_TABLE_ONLY`, not when `cargo test --benches` runs each case once or on `--list`.
fn table_wanted(table_only: bool) -> bool {
    let args: Vec<String> = std::env::args().collect();
    let listing = args.iter().any(|a| a == "--list" || a == "--test");
    table_only || (args.iter().any(|a| a == "--bench") && !listing)
}

fn main() {
    let table_only = std::env::var_os("CYCLE_TABLE_ONLY").is_some();
    if !table_only {
        let mut c = Criterion::default().configure_from_args();
        engine_cycle(&mut c);
        c.final_summary();
    }
    if table_wanted(table_only) {
        print_table();
    }
}
