//! The bus runner thread (real pacing, real clock) on the in-process simulated bus, behind a
//! transport that fails the way SocketCAN does: a pulled cable fills the transmit queue until
//! every send gives ENOBUFS, an interface taken down gives ENETDOWN and cannot be opened again
//! until it is up. The runner must never end, must publish the bus fault, and must bring the
//! drives back after the interface returns and the PLC resets.
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use drives::CanFrame;
use linegate::bus_link::{BusLink, LinkEvent, Opener};
use linegate::engine::BusEngine;
use linegate::image::{
    bus_error, bus_state, command_bits as cb, status_bits as sb, AxisCommand, ProcessImage,
    StatusSnapshot,
};
use linegate::pacer::MonoTime;
use linegate::runner::{run_bus, BusEvent, RunnerConfig, RunnerExit};
use linegate::settings::Settings;
use linegate::sim_bus::SimTransport;
use linegate::transport::{CanTransport, TransportError};

/// What the wire does.
const WORKING: u8 = 0;
/// A pulled cable: nothing is acknowledged, so the transmit queue fills, then ENOBUFS.
const PULLED: u8 = 1;
/// `ip link set ... down`: ENETDOWN on every call.
const DOWN: u8 = 2;

/// Frames a pulled cable's transmit queue takes before ENOBUFS.
const QUEUE: usize = 10;

struct Wire {
    sim: Arc<Mutex<SimTransport>>,
    mode: Arc<AtomicU8>,
    queued: usize,
}

fn errno(e: i32) -> TransportError {
    TransportError::Io {
        interface: "wire".into(),
        source: std::io::Error::from_raw_os_error(e),
    }
}

impl CanTransport for Wire {
    fn send(&mut self, f: &CanFrame) -> Result<(), TransportError> {
        match self.mode.load(Ordering::Relaxed) {
            WORKING => self.sim.lock().unwrap().send(f),
            PULLED if self.queued < QUEUE => {
                self.queued += 1;
                Ok(())
            }
            PULLED => Err(errno(libc::ENOBUFS)),
            _ => Err(errno(libc::ENETDOWN)),
        }
    }
    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        // The simulated drives keep running whatever the wire does: a plant does not stop
        // because its SYNC did.
        let got = self.sim.lock().unwrap().recv_until(deadline)?;
        match self.mode.load(Ordering::Relaxed) {
            WORKING => Ok(got),
            PULLED => Ok(None),
            _ => Err(errno(libc::ENETDOWN)),
        }
    }
    fn name(&self) -> &str {
        "wire"
    }
}

const CONFIG: &str = r#"
[[bus]]
name = "line"
kind = "sim"
[[bus.axis]]
name = "knife"
node_id = 1
"#;

struct Line {
    image: Arc<ProcessImage>,
    mode: Arc<AtomicU8>,
    stop: Arc<AtomicBool>,
    events: Arc<Mutex<Vec<BusEvent>>>,
    runner: std::thread::JoinHandle<RunnerExit>,
}

impl Line {
    fn start() -> Self {
        let settings = Settings::from_toml_str(CONFIG, "t.toml", Some(HashMap::new())).unwrap();
        let bus = &settings.buses[0];
        let image = ProcessImage::new(1, 1);
        let mode = Arc::new(AtomicU8::new(WORKING));
        let stop = Arc::new(AtomicBool::new(false));
        let sim = Arc::new(Mutex::new(SimTransport::new(bus).unwrap()));
        let wire = |sim: &Arc<Mutex<SimTransport>>, mode: &Arc<AtomicU8>| Wire {
            sim: sim.clone(),
            mode: mode.clone(),
            queued: 0,
        };
        let first = Box::new(wire(&sim, &mode));
        let (s2, m2) = (sim.clone(), mode.clone());
        // Like the SocketCAN opener: an interface that is down cannot be opened.
        let opener: Opener = Box::new(move || match m2.load(Ordering::Relaxed) {
            DOWN => Err(errno(libc::ENETDOWN)),
            _ => Ok(Box::new(wire(&s2, &m2)) as Box<dyn CanTransport>),
        });
        let link = BusLink::new(first, Some(opener));
        // No demo: the axis moves only on the commands of the test's PLC.
        let engine = BusEngine::new(bus, false);
        let cfg = RunnerConfig {
            bus_index: 0,
            axis_offset: 0,
            group_offset: 0,
            heater_offset: 0,
            master_offset: 0,
            watchdog_timeout: None,
            spin: Duration::ZERO,
            realtime: linegate::settings::Realtime::Off,
        };
        let events = Arc::new(Mutex::new(Vec::new()));
        let (img, st, ev) = (image.clone(), stop.clone(), events.clone());
        let runner = std::thread::spawn(move || {
            run_bus(engine, link, img, cfg, st, None, move |e| {
                ev.lock().unwrap().push(e)
            })
        });
        Self {
            image,
            mode,
            stop,
            events,
            runner,
        }
    }

    fn wait(&self, what: &str, secs: u64, pred: impl Fn(&StatusSnapshot) -> bool) {
        let t0 = Instant::now();
        loop {
            let s = self.image.status();
            if pred(&s) {
                return;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(secs),
                "{what}: axis {:?}\nbus {:?}\nevents {:?}",
                s.axes[0],
                s.gateway.bus_health[0],
                self.events.lock().unwrap()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn command(&self, bits: u16, reset: bool) {
        self.image
            .write_commands(|c| {
                if c.axes.is_empty() {
                    c.axes.push(AxisCommand::default());
                }
                c.axes[0].command = bits;
                c.axes[0].plc = true; // as a write through the register map does
                if reset {
                    c.axes[0].reset_edges += 1;
                }
                Ok::<(), ()>(())
            })
            .unwrap();
    }

    fn enable(&self) {
        self.wait("bus ok", 10, |s| s.axes[0].status & sb::BUS_OK != 0);
        self.command(cb::ENABLE | cb::FAULT_RESET, true);
        self.wait("enabled", 5, |s| {
            s.axes[0].status & sb::ENABLED != 0 && s.axes[0].fault_code == 0
        });
    }

    fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        assert_eq!(self.runner.join().unwrap(), RunnerExit::Stopped);
    }
}

#[test]
fn a_pulled_cable_fills_the_queue_and_faults_the_bus_without_ending_the_runner() {
    let line = Line::start();
    line.enable();
    line.mode.store(PULLED, Ordering::Relaxed);
    line.wait("bus fault, transmit queue full", 5, |s| {
        let h = s.gateway.bus_health[0];
        h.state == bus_state::FAULTED
            && h.last_error == bus_error::TX_QUEUE_FULL
            && h.last_errno == libc::ENOBUFS as u16
            && s.axes[0].fault_code == 0xFF09
            && s.axes[0].status & sb::BUS_OK == 0
    });
    let h = line.image.status().gateway.bus_health[0];
    assert!(h.tx_retries > 0 && h.faults == 1, "{h:?}");
    // The cable is plugged back: the interface is opened again, the drive booted again, and
    // the axis waits for the PLC's reset.
    line.mode.store(WORKING, Ordering::Relaxed);
    line.wait("recovered", 10, |s| {
        s.gateway.bus_health[0].state == bus_state::OK && s.axes[0].status & sb::BUS_OK != 0
    });
    assert_eq!(
        line.image.status().axes[0].fault_code,
        0xFF09,
        "kept until reset"
    );
    line.enable();
    line.stop();
}

#[test]
fn an_interface_taken_down_faults_the_bus_at_once_and_comes_back_after_a_reset() {
    let line = Line::start();
    line.enable();
    let cycles = || line.image.status().gateway.bus_timing[0].cycles;
    line.mode.store(DOWN, Ordering::Relaxed);
    let t0 = Instant::now();
    line.wait("bus fault, interface down", 5, |s| {
        s.gateway.bus_health[0].state == bus_state::FAULTED
            && s.gateway.bus_health[0].last_error == bus_error::INTERFACE_DOWN
            && s.axes[0].fault_code == 0xFF09
            && s.axes[0].status & (sb::BUS_OK | sb::ENABLED) == 0
    });
    let detected = t0.elapsed();
    // The thread goes on cycling while the interface is down, and keeps trying to open it.
    let c0 = cycles();
    line.wait("cycles go on", 5, |s| {
        s.gateway.bus_timing[0].cycles > c0 + 200 && s.gateway.bus_health[0].reopen_attempts >= 2
    });
    assert_eq!(
        line.image.status().gateway.bus_health[0].state,
        bus_state::FAULTED
    );
    line.mode.store(WORKING, Ordering::Relaxed);
    line.wait("recovered", 10, |s| {
        s.gateway.bus_health[0].state == bus_state::OK && s.axes[0].status & sb::BUS_OK != 0
    });
    // Nothing enables by itself: the PLC's enable is still set, but the fault holds.
    std::thread::sleep(Duration::from_millis(100));
    let s = line.image.status().axes[0];
    assert!(
        s.status & sb::ENABLED == 0 && s.fault_code == 0xFF09,
        "{s:?}"
    );
    line.enable();
    let ev = line.events.lock().unwrap().clone();
    let link: Vec<_> = ev
        .iter()
        .filter_map(|e| match e {
            BusEvent::Link(l) => Some(l.clone()),
            _ => None,
        })
        .collect();
    assert!(
        matches!(link.first(), Some(LinkEvent::Faulted { code, .. }) if *code == bus_error::INTERFACE_DOWN),
        "{link:?}"
    );
    assert!(
        link.iter().any(|e| matches!(e, LinkEvent::Reopened { .. })),
        "{link:?}"
    );
    assert!(link.contains(&LinkEvent::Recovered), "{link:?}");
    eprintln!("interface down seen by the PLC after {detected:?}");
    line.stop();
}
