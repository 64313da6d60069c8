//! The thread that runs one bus: paced by absolute deadlines, it sends SYNC, collects the
//! drives' TPDOs, steps the axes, sends the RPDOs and publishes the status. It never waits on
//! the PLC side or on configuration: commands are taken with a `try_lock`, status is published
//! with an atomic swap; its events go to the `log` callback (the service's log writer does not
//! block). A bus fault does not end it (see [`crate::bus_link`]).
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::bus_link::{BusLink, LinkEvent};
use crate::cycle_clock::CycleClock;
use crate::engine::{BusCommands, BusEngine, EngineEvent};
use crate::image::{
    command_bits as cb, group_command_bits as gb, heater_command_bits as hb,
    master_command_bits as mb, timing_bucket, timing_tail_bucket, BusTiming, CommandImage,
    ProcessImage, TimingFigures, TIMING_BUCKETS, TIMING_TAIL_BUCKETS,
};
use crate::pacer::MonoTime;
use crate::trace::{TraceRow, TraceSender};
use crate::watchdog::{Watchdog, WatchdogEvent};

/// Fraction of the period after SYNC to wait for the TPDOs before computing anyway.
pub const TPDO_CUTOFF: f64 = 0.5;

/// Cycles between two publications of the timing figures, and the window they cover (the
/// histograms are cleared at its end, so the figures speak of the last window).
pub const STATS_EVERY: u64 = 100;
pub const STATS_WINDOW: u64 = 1000;

/// At shutdown: time given to the quick stop ramp, then to disabling the drives.
pub const STOP_RAMP: Duration = Duration::from_millis(1000);
pub const STOP_DISABLE: Duration = Duration::from_millis(100);

/// A histogram of durations in microseconds, with fixed buckets up to 100 ms.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    /// Bucket `i` counts values in `[i * width, (i + 1) * width)` us; the last bucket is open.
    pub counts: Vec<u64>,
    pub width_us: u64,
    pub max_us: u64,
    pub total: u64,
}

impl Histogram {
    pub fn new(width_us: u64, buckets: usize) -> Self {
        Self {
            counts: vec![0; buckets],
            width_us,
            max_us: 0,
            total: 0,
        }
    }

    pub fn record(&mut self, d: Duration) {
        let us = d.as_micros() as u64;
        let i = ((us / self.width_us) as usize).min(self.counts.len() - 1);
        self.counts[i] += 1;
        self.max_us = self.max_us.max(us);
        self.total += 1;
    }

    /// The value below which a fraction `q` of the samples lie (bucket upper edge).
    pub fn quantile_us(&self, q: f64) -> u64 {
        let want = (q * self.total as f64).ceil() as u64;
        let mut seen = 0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= want.max(1) {
                return ((i as u64 + 1) * self.width_us).min(self.max_us.max(self.width_us));
            }
        }
        self.max_us
    }

    /// p50, p99 and the maximum, as published in the process image.
    pub fn figures(&self) -> TimingFigures {
        TimingFigures {
            p50_us: self.quantile_us(0.5) as f64,
            p99_us: self.quantile_us(0.99) as f64,
            max_us: self.max_us as f64,
        }
    }

    pub fn clear(&mut self) {
        // Only the buckets up to the largest value recorded can be non-zero.
        let used = ((self.max_us / self.width_us) as usize + 1).min(self.counts.len());
        self.counts[..used].iter_mut().for_each(|c| *c = 0);
        self.max_us = 0;
        self.total = 0;
    }
}

/// How a run of a bus ended: only ever on request, after the controlled stop (a bus fault is
/// handled inside the run, see [`crate::bus_link`]).
#[derive(Debug, PartialEq, Eq)]
pub enum RunnerExit {
    Stopped,
}

/// What a bus reports to the log: its engine's events and its interface's.
#[derive(Debug, Clone, PartialEq)]
pub enum BusEvent {
    Engine(EngineEvent),
    Link(LinkEvent),
    /// The PLC watchdog expired or recovered (once per transition).
    Watchdog(WatchdogEvent),
}

/// Settings of a runner.
#[derive(Debug, Clone)]
pub struct RunnerConfig {
    pub bus_index: usize,
    /// Index of this bus' first axis, group and heater in the process image.
    pub axis_offset: usize,
    pub group_offset: usize,
    pub heater_offset: usize,
    /// Index of this bus' first virtual master in the process image.
    pub master_offset: usize,
    pub watchdog_timeout: Option<Duration>,
    pub spin: Duration,
    pub realtime: crate::settings::Realtime,
}

/// Runs `engine` on `link` until `stop` is set, then makes a controlled stop. A bus fault never
/// ends it: the nodes go offline, the interface is opened again, the drives are booted again.
pub fn run_bus(
    mut engine: BusEngine,
    mut link: BusLink,
    image: Arc<ProcessImage>,
    cfg: RunnerConfig,
    stop: Arc<AtomicBool>,
    mut trace: Option<(usize, TraceSender)>,
    log: impl Fn(BusEvent) + Send,
) -> RunnerExit {
    take_realtime(cfg.bus_index, cfg.realtime);
    let period = engine.cycle();
    let mut clock = CycleClock::new(period, cfg.spin);
    // 1 us buckets up to 20 ms (the last one open; the maximum is kept exactly): the
    // percentiles resolve the few-us differences the isolation measurement looks for.
    let mut jitter = Histogram::new(1, 20_000);
    let mut compute = Histogram::new(1, 20_000);
    // Over the whole run, for the summary logged at the end.
    let mut jitter_run = Histogram::new(1, 20_000);
    let mut compute_run = Histogram::new(1, 20_000);
    // The coarse histograms and counters of the process image, since the start.
    let mut lateness_hist = [0u64; TIMING_BUCKETS];
    let mut compute_hist = [0u64; TIMING_BUCKETS];
    let (mut lateness_tail, mut compute_tail) =
        ([0u64; TIMING_TAIL_BUCKETS], [0u64; TIMING_TAIL_BUCKETS]);
    let (mut lateness_sum_us, mut compute_sum_us) = (0u64, 0u64);
    let mut watchdog_expiries = 0u64;
    let mut missed_deadlines = 0u64;
    let mut seen_seq = 0u64;
    // The PLC's commands, in a buffer kept across cycles; none until the PLC has written.
    let mut commands = CommandImage::default();
    let mut have_commands = false;
    let mut watchdog = Watchdog::new(cfg.watchdog_timeout);
    let mut stopping: Option<u64> = None;
    let mut cmds = BusCommands {
        axes: vec![None; engine.statuses().len()],
        groups: vec![None; engine.group_statuses().len()],
        heaters: vec![None; engine.heater_statuses().len()],
        masters: vec![None; engine.master_statuses().len()],
    };
    if link.is_up() {
        engine.start(MonoTime::now().to_instant());
    } else {
        // The interface could not be opened: the nodes stay offline until it can.
        engine.bus_down(MonoTime::now().to_instant());
    }
    // The event history (crate::history): this bus' transitions, found from its statuses.
    let mut transitions = crate::history::Transitions::default();
    let mut events = Vec::new();
    // The statuses published every cycle, in buffers kept across cycles (no allocation).
    let (mut statuses, mut groups, mut heaters) = (Vec::new(), Vec::new(), Vec::new());
    let mut masters = Vec::new();
    let mut spares = crate::image::StatusSpares::new(&image);
    let history_at = crate::history::Offsets {
        axis: cfg.axis_offset,
        group: cfg.group_offset,
        heater: cfg.heater_offset,
        bus: cfg.bus_index,
    };
    loop {
        let cycle = clock.wait(&mut link, &mut engine);
        let tick = cycle.tick;
        // When this cycle's SYNC went out (the kernel's) or goes out (the thread's own).
        let t0 = cycle.start;
        jitter.record(tick.lateness);
        jitter_run.record(tick.lateness);
        let late_us = tick.lateness.as_micros() as u64;
        lateness_hist[timing_bucket(late_us)] += 1;
        if let Some(k) = timing_tail_bucket(late_us) {
            lateness_tail[k] += 1;
        }
        lateness_sum_us = lateness_sum_us.wrapping_add(late_us);
        missed_deadlines += tick.missed;
        let now = t0.to_instant();
        if link.try_reopen(MonoTime::now()) {
            engine.bus_up(now);
        }
        if link.kernel_sync() {
            engine.begin_cycle_on_sync(now);
            if let Some(silent) = clock.sync_restart_due() {
                link.restart_kernel_sync(silent);
            }
        } else {
            engine.begin_cycle(now);
        }
        // Collect this cycle's TPDOs, until complete or the cut-off (counted from when SYNC
        // actually went out: after a late wake-up the drives still get their half period).
        // A full transmit queue is retried until the cut-off too.
        let cutoff = t0.plus(period.mul_f64(TPDO_CUTOFF));
        if link.flush(&mut engine, cutoff).is_err() {
            engine.bus_down(now);
        }
        clock.collect_inputs(&mut link, &mut engine, cutoff, now);
        // The PLC's commands, without waiting.
        have_commands |= image.try_commands_into(&mut seen_seq, &mut commands);
        let commands = have_commands.then_some(&commands);
        // PLC watchdog: the counter must keep changing, the PLC's connection stay open.
        let wd = watchdog.observe(commands, image.controller_lost(), now);
        if let Some(ev) = watchdog.take_event() {
            if matches!(ev, WatchdogEvent::Expired { .. }) {
                watchdog_expiries += 1;
            }
            log(BusEvent::Watchdog(ev)); // a transition: not every cycle
        }
        // This bus' slice of the PLC's commands, into buffers kept across cycles.
        let c = commands;
        pick(&mut cmds.axes, c.map(|c| &c.axes), cfg.axis_offset, |c| {
            c.plc
        });
        pick(
            &mut cmds.groups,
            c.map(|c| &c.groups),
            cfg.group_offset,
            |c| c.plc,
        );
        pick(
            &mut cmds.heaters,
            c.map(|c| &c.heaters),
            cfg.heater_offset,
            |c| c.plc,
        );
        pick(
            &mut cmds.masters,
            c.map(|c| &c.masters),
            cfg.master_offset,
            |c| c.plc,
        );
        // Motion stops; heaters keep their temperature (see the heater module).
        watchdog.gate(&mut cmds.axes, &mut cmds.groups);
        watchdog.gate_masters(&mut cmds.masters);
        // Controlled stop on request: quick stop for a second, then disable.
        if stop.load(Ordering::Relaxed) && stopping.is_none() {
            stopping = Some(tick.cycle);
        }
        if let Some(since) = stopping {
            let elapsed = period.mul_f64((tick.cycle - since) as f64);
            let ramping = elapsed < STOP_RAMP;
            for c in &mut cmds.axes {
                let mut a = c.unwrap_or_default();
                a.command = if ramping {
                    cb::ENABLE | cb::QUICK_STOP
                } else {
                    0
                };
                *c = Some(a);
            }
            for c in &mut cmds.groups {
                let mut g = c.unwrap_or_default();
                g.command = if ramping {
                    gb::ENABLE | gb::QUICK_STOP
                } else {
                    0
                };
                *c = Some(g);
            }
            for c in &mut cmds.masters {
                let mut m = c.unwrap_or_default();
                m.command |= mb::QUICK_STOP;
                *c = Some(m);
            }
            for c in &mut cmds.heaters {
                let mut h = c.unwrap_or_default();
                h.command &= !hb::ENABLE;
                *c = Some(h);
            }
            if elapsed >= STOP_RAMP + STOP_DISABLE {
                let (cycles, late) = engine.counters();
                tracing::info!(
                    bus = cfg.bus_index,
                    cycles,
                    late_tpdos = late,
                    lateness_p50_us = jitter_run.quantile_us(0.5),
                    lateness_p99_us = jitter_run.quantile_us(0.99),
                    lateness_max_us = jitter_run.max_us,
                    compute_p50_us = compute_run.quantile_us(0.5),
                    compute_p99_us = compute_run.quantile_us(0.99),
                    compute_max_us = compute_run.max_us,
                    missed_deadlines,
                    "cycle summary over the run (wake-up lateness against the absolute deadline; compute = all axes' controllers and RPDOs)"
                );
                engine.stop_all();
                let _ = link.flush(&mut engine, MonoTime::now().plus(period));
                return RunnerExit::Stopped;
            }
        }
        let c0 = MonoTime::now();
        engine.maintenance_relearns(|i| image.relearn_requests(cfg.axis_offset + i));
        engine.compute_all(now, &cmds);
        // The RPDOs must be out before the next SYNC: retries of a full queue stop short of it.
        if link
            .flush(&mut engine, t0.plus(period.mul_f64(0.9)))
            .is_err()
        {
            engine.bus_down(now);
        }
        let took = MonoTime::now().since(c0);
        compute.record(took);
        compute_run.record(took);
        let took_us = took.as_micros() as u64;
        compute_hist[timing_bucket(took_us)] += 1;
        if let Some(k) = timing_tail_bucket(took_us) {
            compute_tail[k] += 1;
        }
        compute_sum_us = compute_sum_us.wrapping_add(took_us);
        if let Some((axis, tx)) = trace.as_mut() {
            if let Some(rt) = engine.runtime(*axis) {
                let (r, out, actual) = rt.last();
                let est = out.estimate.unwrap_or_default();
                tx.send(TraceRow {
                    t_s: period.as_secs_f64() * tick.cycle as f64,
                    reference_rad: r.position_rad,
                    actual_rad: actual,
                    velocity_ref_rad_s: r.velocity_radps,
                    torque_nm: out.command,
                    feedback_nm: out.feedback,
                    feedforward_nm: out.feedforward,
                    friction_nm: out.friction_comp,
                    sigma: [est.sigma0, est.sigma1, est.sigma2],
                    late_us,
                });
            }
        }
        // Everything else that arrived (heartbeats, SDO answers), and protocol timeouts.
        clock.take_arrived(&mut link, &mut engine, now);
        if link.check(MonoTime::now()).is_err() {
            engine.bus_down(now);
        }
        if engine
            .poll_timeout()
            .is_some_and(|t| t <= MonoTime::now().to_instant())
        {
            engine.handle_timeout(MonoTime::now().to_instant());
        }
        // The service's SDO requests (the PLC's CiA 309-2): taken without waiting, started
        // when their node's SDO client is free, their frames out with this flush.
        engine.serve_access(MonoTime::now().to_instant());
        if link
            .flush(&mut engine, t0.plus(period.mul_f64(0.9)))
            .is_err()
        {
            engine.bus_down(now);
        }
        // A cycle whose RPDOs went out after the next SYNC was due is a missed one too.
        if MonoTime::now() > t0.plus(period) {
            missed_deadlines += 1;
        }
        link.note_boot_progress(engine.booting());
        while let Some(ev) = link.poll_event() {
            log(BusEvent::Link(ev));
        }
        let mut drive_errors = None;
        while let Some(ev) = engine.poll_event() {
            if let EngineEvent::DriveErrorHistory {
                index,
                reported,
                entries,
                aborted,
                ..
            } = &ev
            {
                let mut d = crate::image::DriveErrors {
                    time_s: crate::history::unix_now(),
                    source: crate::history::kind::AXIS << 8
                        | (cfg.axis_offset + index).min(255) as u16,
                    reported: u16::from(*reported),
                    abort_code: aborted.unwrap_or(0),
                    ..Default::default()
                };
                for (slot, e) in d.entries.iter_mut().zip(entries) {
                    *slot = *e;
                }
                drive_errors = Some(d);
            }
            log(BusEvent::Engine(ev));
        }
        // Publish: axis status every cycle; the timing figures (a scan of the histograms)
        // every STATS_EVERY cycles, not on every cycle's hot path.
        engine.statuses_into(&mut statuses);
        engine.group_statuses_into(&mut groups);
        engine.heater_statuses_into(&mut heaters);
        engine.master_statuses_into(&mut masters);
        let (cycles, late_tpdos) = engine.counters();
        if tick.cycle % STATS_EVERY == STATS_EVERY - 1 {
            link.measure_load(MonoTime::now());
        }
        let health = link.health();
        let timing = (tick.cycle % STATS_EVERY == STATS_EVERY - 1).then(|| BusTiming {
            cycles,
            late_tpdos,
            missed_deadlines,
            window_cycles: jitter.total,
            lateness: jitter.figures(),
            compute: compute.figures(),
            lateness_hist,
            compute_hist,
            lateness_tail,
            compute_tail,
            lateness_sum_us,
            compute_sum_us,
        });
        let window_end = tick.cycle % STATS_WINDOW == STATS_WINDOW - 1;
        events.clear();
        transitions.observe(
            crate::history::unix_now,
            history_at,
            &statuses,
            &groups,
            &heaters,
            &health,
            (cfg.bus_index == 0).then_some(wd.expired),
            &mut events,
        );
        image.update_status_into(&mut spares, |s| {
            for e in &events {
                s.gateway.history.push(*e);
            }
            if let Some(d) = drive_errors {
                s.gateway.drive_errors = d;
            }
            for (i, st) in statuses.iter().enumerate() {
                if let Some(slot) = s.axes.get_mut(cfg.axis_offset + i) {
                    *slot = *st;
                }
            }
            for (i, st) in groups.iter().enumerate() {
                if let Some(slot) = s.groups.get_mut(cfg.group_offset + i) {
                    *slot = *st;
                }
            }
            for (i, st) in heaters.iter().enumerate() {
                if let Some(slot) = s.heaters.get_mut(cfg.heater_offset + i) {
                    *slot = *st;
                }
            }
            for (i, st) in masters.iter().enumerate() {
                if let Some(slot) = s.masters.get_mut(cfg.master_offset + i) {
                    *slot = *st;
                }
            }
            if cfg.bus_index == 0 {
                s.gateway.cycle_counter = cycles as u32;
                s.gateway.watchdog_expired = wd.expired;
                s.gateway.watchdog_echo = wd.echo;
                s.gateway.watchdog_expiries = watchdog_expiries;
            }
            if let Some(slot) = s.gateway.bus_health.get_mut(cfg.bus_index) {
                *slot = health;
            }
            // The count every cycle (the service watchdog reads it); the timing figures, with
            // the count they cover, every STATS_EVERY.
            if let Some(slot) = s.gateway.bus_cycles.get_mut(cfg.bus_index) {
                *slot = cycles;
            }
            if let Some(t) = &timing {
                if cfg.bus_index == 0 {
                    s.gateway.cycle_jitter_us = t.lateness.p99_us;
                    s.gateway.compute_time_us = t.compute.p50_us;
                }
                if let Some(slot) = s.gateway.bus_timing.get_mut(cfg.bus_index) {
                    *slot = *t;
                }
            }
        });
        if window_end {
            jitter.clear();
            compute.clear();
        }
    }
}

/// Gives the calling bus thread the scheduling `realtime` asks for, and says what it got.
fn take_realtime(bus: usize, realtime: crate::settings::Realtime) {
    use crate::settings::Realtime;
    let (priority, auto) = match realtime {
        Realtime::Off => return,
        Realtime::Fixed(p) => (p, false),
        Realtime::Auto(p) => (p, true),
    };
    match crate::pacer::request_realtime(priority) {
        Ok(()) => tracing::info!(
            bus,
            priority,
            auto,
            "bus thread at SCHED_FIFO, memory locked"
        ),
        Err(e) if auto => tracing::warn!(
            bus,
            "bus thread at normal priority: {e}; grant the service CAP_SYS_NICE and CAP_IPC_LOCK (README, \"On real hardware\") or set gateway.realtime_priority = 0 to ask for nothing"
        ),
        Err(e) => tracing::warn!(bus, "no real-time scheduling: {e}"),
    }
}

/// Fills `out` with this bus' slice of the PLC's commands (from `offset` in `v`): a block the
/// PLC has not written (`taken` false) is `None`, so it runs as it did before the PLC came (the
/// demo pattern, or disabled).
fn pick<T: Copy>(out: &mut [Option<T>], v: Option<&Vec<T>>, offset: usize, taken: fn(&T) -> bool) {
    for (i, o) in out.iter_mut().enumerate() {
        *o = v
            .and_then(|v| v.get(offset + i))
            .filter(|c| taken(c))
            .copied();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    use crate::settings::Settings;
    use crate::sim_bus::SimTransport;
    use crate::transport::{CanTransport, TransportError};
    use drives::CanFrame;

    #[test]
    fn histogram_figures_and_a_partial_clear() {
        let mut h = Histogram::new(1, 100);
        for us in [3, 3, 4, 5, 250] {
            h.record(Duration::from_micros(us));
        }
        let f = h.figures();
        // The upper edge of the 1 us bucket holding the median (4 us): 5 us.
        assert_eq!((f.p50_us, f.max_us), (5.0, 250.0));
        assert_eq!(f.p99_us, 100.0, "in the open last bucket: its upper edge");
        h.clear();
        assert!(h.counts.iter().all(|&c| c == 0));
        assert_eq!((h.total, h.max_us), (0, 0));
    }

    /// A runner on one simulated knife axis, `transport` made from its bus; its thread, the
    /// image it publishes and its stop flag.
    fn start_runner(
        transport: impl FnOnce(&crate::settings::BusSettings) -> Box<dyn CanTransport>,
    ) -> (
        std::thread::JoinHandle<RunnerExit>,
        Arc<ProcessImage>,
        Arc<AtomicBool>,
    ) {
        let cfg = "[[bus]]\nname = \"line\"\nkind = \"sim\"\n[[bus.axis]]\nname = \"knife\"\nnode_id = 1\n";
        let settings = Settings::from_toml_str(cfg, "t.toml", Some(HashMap::new())).unwrap();
        let bus = &settings.buses[0];
        let image = ProcessImage::new(1, 1);
        let stop = Arc::new(AtomicBool::new(false));
        let (img, st) = (image.clone(), stop.clone());
        let link = BusLink::new(transport(bus), None);
        let engine = BusEngine::new(bus, true);
        let runner = std::thread::spawn(move || {
            let cfg = RunnerConfig {
                bus_index: 0,
                axis_offset: 0,
                group_offset: 0,
                heater_offset: 0,
                master_offset: 0,
                watchdog_timeout: None,
                spin: Duration::from_micros(50),
                realtime: crate::settings::Realtime::Off,
            };
            run_bus(engine, link, img, cfg, st, None, |_| {})
        });
        (runner, image, stop)
    }

    /// Waits until the runner has published `cycles` cycles; fails after 10 s saying `what`.
    fn wait_cycles(image: &ProcessImage, cycles: u64, what: &str) {
        let t0 = std::time::Instant::now();
        while image.status().gateway.bus_timing[0].cycles < cycles {
            assert!(t0.elapsed() < Duration::from_secs(10), "{what}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The simulated bus with a babbling node: once `on`, a frame of id 001h is always waiting,
    /// between the drives' own, as a socket's queue looks to a thread slower than the flood.
    struct Babbling {
        bus: SimTransport,
        on: Arc<AtomicBool>,
    }

    impl CanTransport for Babbling {
        fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
            self.bus.send(frame)
        }
        fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError> {
            if !self.on.load(Ordering::Relaxed) {
                return self.bus.recv_until(deadline);
            }
            Ok(Some(match self.bus.try_recv()? {
                Some(f) => f,
                None => CanFrame::new(0x001, &[0xAA; 8]).unwrap(),
            }))
        }
        fn name(&self) -> &str {
            "babbling"
        }
    }

    /// Found in User-Mode Linux with a babbling node on vcan0: the bus thread read a queue
    /// that never emptied and ran no cycle for the whole flood, so the drives lost its
    /// heartbeat. Every read of the cycle now ends a period after it began.
    #[test]
    fn a_babbling_node_slows_the_cycle_but_does_not_stop_it() {
        let on = Arc::new(AtomicBool::new(false));
        let flood = on.clone();
        let (runner, image, stop) = start_runner(move |bus| {
            Box::new(Babbling {
                bus: SimTransport::new(bus).unwrap(),
                on: flood,
            })
        });
        wait_cycles(&image, 300, "no cycles before the flood");
        on.store(true, Ordering::Relaxed);
        let before = image.status().gateway.bus_timing[0].cycles;
        wait_cycles(&image, before + 300, "the cycle stopped in the flood");
        stop.store(true, Ordering::Relaxed);
        assert!(matches!(runner.join().unwrap(), RunnerExit::Stopped));
    }

    #[test]
    fn the_runner_publishes_per_bus_timing_every_stats_period() {
        let (runner, image, stop) = start_runner(|bus| Box::new(SimTransport::new(bus).unwrap()));
        let t0 = std::time::Instant::now();
        while image.status().gateway.bus_timing[0].cycles < 300 {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "no timing published"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        stop.store(true, Ordering::Relaxed);
        assert!(matches!(runner.join().unwrap(), RunnerExit::Stopped));
        let t = image.status().gateway.bus_timing[0];
        // Published at the end of every STATS_EVERY-th cycle: every cycle of the run so far is
        // in both histograms, once.
        assert_eq!(t.cycles % STATS_EVERY, 0, "{t:?}");
        assert_eq!(t.lateness_hist.iter().sum::<u64>(), t.cycles, "{t:?}");
        assert_eq!(t.compute_hist.iter().sum::<u64>(), t.cycles, "{t:?}");
        // The tail buckets are part of the top coarse bucket; the sums cover every cycle.
        assert!(
            t.lateness_tail.iter().sum::<u64>() <= t.lateness_hist[15],
            "{t:?}"
        );
        assert!(
            t.compute_tail.iter().sum::<u64>() <= t.compute_hist[15],
            "{t:?}"
        );
        assert!(
            t.compute_sum_us >= t.compute_hist[1..].iter().sum::<u64>(),
            "{t:?}"
        );
        assert!(
            t.window_cycles >= 1 && t.window_cycles <= STATS_WINDOW,
            "{t:?}"
        );
        for f in [t.lateness, t.compute] {
            assert!(
                f.p50_us <= f.p99_us && f.p99_us <= f.max_us.max(1.0),
                "{f:?}"
            );
        }
        assert_eq!(
            image.status().gateway.cycle_jitter_us,
            t.lateness.p99_us,
            "gateway.cycle_jitter is bus 0's p99"
        );
    }
}
