//! The bus runner thread (real pacing, real clock) on the in-process simulated bus, with the
//! bus cut like a pulled cable: the axes must see the heartbeat loss.
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use drives::CanFrame;
use linegate::engine::BusEngine;
use linegate::image::{status_bits as sb, ProcessImage};
use linegate::pacer::MonoTime;
use linegate::runner::{run_bus, RunnerConfig, RunnerExit};
use linegate::settings::Settings;
use linegate::sim_bus::SimTransport;
use linegate::transport::{CanTransport, TransportError};

struct Cuttable {
    inner: SimTransport,
    cut: Arc<AtomicBool>,
}

impl CanTransport for Cuttable {
    fn send(&mut self, f: &CanFrame) -> Result<(), TransportError> {
        if self.cut.load(Ordering::Relaxed) {
            return Ok(());
        }
        self.inner.send(f)
    }
    fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        if self.cut.load(Ordering::Relaxed) {
            linegate::pacer::sleep_until(deadline);
            return Ok(None);
        }
        self.inner.recv_until(deadline)
    }
    fn name(&self) -> &str {
        "cuttable"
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

fn wait(image: &ProcessImage, what: &str, secs: u64, pred: impl Fn(u16, u16) -> bool) {
    let t0 = Instant::now();
    loop {
        let s = image.status().axes[0];
        if pred(s.status, s.fault_code) {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(secs),
            "{what}: status {:#06x} fault {:#06x}",
            s.status,
            s.fault_code
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_cut_bus_ends_in_heartbeat_lost_and_the_runner_stops_cleanly() {
    let settings = Settings::from_toml_str(CONFIG, "t.toml", Some(HashMap::new())).unwrap();
    let bus = &settings.buses[0];
    let image = ProcessImage::new(1, 1);
    let cut = Arc::new(AtomicBool::new(false));
    let stop = Arc::new(AtomicBool::new(false));
    let transport = Box::new(Cuttable {
        inner: SimTransport::new(bus).unwrap(),
        cut: cut.clone(),
    });
    let engine = BusEngine::new(bus, true);
    let cfg = RunnerConfig {
        bus_index: 0,
        axis_offset: 0,
        group_offset: 0,
        heater_offset: 0,
        watchdog_timeout: None,
        spin: Duration::ZERO,
        realtime_priority: None,
    };
    let (img, st) = (image.clone(), stop.clone());
    let h = std::thread::spawn(move || run_bus(engine, transport, img, cfg, st, None, |_| {}));
    wait(&image, "demo running", 5, |s, _| s & sb::ENABLED != 0);
    cut.store(true, Ordering::Relaxed);
    wait(&image, "heartbeat lost", 2, |s, f| {
        f == 0xFF01 && s & sb::BUS_OK == 0
    });
    stop.store(true, Ordering::Relaxed);
    assert!(matches!(h.join().unwrap(), RunnerExit::Stopped));
}
