//! The PLC link end to end, in-process: the bus runner (real pacing, real clock) on the
//! simulated bus, the Modbus/TCP server on a loopback socket and tokio-modbus clients as the
//! PLC. The PLC watchdog's rules (README, "The PLC watchdog"): a closed connection of the PLC
//! holding control stops the motion at once, and after an expiry a new watchdog value moves
//! nothing until the PLC sets a motion bit anew. The runner's events go through the log of
//! `linegate run` ([`BusLog`]), captured: each expiry is one WARN naming its cause and the PLC,
//! each recovery one INFO.
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use linegate::bus_link::BusLink;
use linegate::engine::BusEngine;
use linegate::image::{command_bits as cb, status_bits as sb, ProcessImage};
use linegate::modbus::server::{serve, Handler, ListenerConfig};
use linegate::modbus::RegisterMap;
use linegate::run::BusLog;
use linegate::runner::{run_bus, RunnerConfig, RunnerExit};
use linegate::settings::Settings;
use linegate::sim_bus::SimTransport;
use tokio_modbus::client::{Context, Writer};

const CONFIG: &str = r#"
[[bus]]
name = "line"
kind = "sim"
[[bus.axis]]
name = "knife"
node_id = 1
"#;

const AXIS0: u16 = 100;

/// The runner and the server of one bus with the PLC watchdog at `timeout`.
struct Link {
    image: Arc<ProcessImage>,
    addr: SocketAddr,
    rt: tokio::runtime::Runtime,
    stop: Arc<AtomicBool>,
    runner: Option<std::thread::JoinHandle<RunnerExit>>,
    /// What the runner thread logged (plain text lines).
    log: Arc<Mutex<Vec<u8>>>,
}

/// A log writer into a shared buffer.
struct Capture(Arc<Mutex<Vec<u8>>>);

impl std::io::Write for Capture {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Link {
    fn start(timeout: Duration) -> Self {
        let settings = Settings::from_toml_str(CONFIG, "t.toml", Some(HashMap::new())).unwrap();
        let bus = settings.buses[0].clone();
        let image = ProcessImage::new(1, 1);
        let map = Arc::new(RegisterMap::new(&settings));
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let listener = rt
            .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
            .unwrap();
        let addr = listener.local_addr().unwrap();
        let cfg = ListenerConfig::default();
        rt.spawn(serve(
            listener,
            Handler::new(image.clone(), map, false),
            cfg,
        ));
        let stop = Arc::new(AtomicBool::new(false));
        let (img, st) = (image.clone(), stop.clone());
        let log = Arc::new(Mutex::new(Vec::new()));
        let sink = log.clone();
        let runner = std::thread::spawn(move || {
            // The runner thread's events, formatted as `linegate run` does.
            let subscriber = tracing_subscriber::fmt()
                .with_ansi(false)
                .with_writer(move || Capture(sink.clone()))
                .finish();
            let _log = tracing::subscriber::set_default(subscriber);
            let bus_log = BusLog::new(&bus, img.clone());
            let transport = BusLink::new(Box::new(SimTransport::new(&bus).unwrap()), None);
            let engine = BusEngine::new(&bus, false);
            let cfg = RunnerConfig {
                bus_index: 0,
                axis_offset: 0,
                group_offset: 0,
                heater_offset: 0,
                master_offset: 0,
                watchdog_timeout: Some(timeout),
                spin: Duration::from_micros(50),
                realtime: linegate::settings::Realtime::Off,
            };
            run_bus(engine, transport, img, cfg, st, None, move |ev| {
                bus_log.event(ev)
            })
        });
        Self {
            image,
            addr,
            rt,
            stop,
            runner: Some(runner),
            log,
        }
    }

    fn connect(&self) -> Context {
        self.connect_from().0
    }

    /// A client and its address (the peer the gateway sees).
    fn connect_from(&self) -> (Context, SocketAddr) {
        let stream = self
            .rt
            .block_on(tokio::net::TcpStream::connect(self.addr))
            .unwrap();
        let local = stream.local_addr().unwrap();
        let _guard = self.rt.enter();
        (tokio_modbus::client::tcp::attach(stream), local)
    }

    /// The log lines containing `what`.
    fn logged(&self, what: &str) -> Vec<String> {
        let text = String::from_utf8(self.log.lock().unwrap().clone()).unwrap();
        text.lines()
            .filter(|l| l.contains(what))
            .map(str::to_string)
            .collect()
    }

    /// Waits for a log line containing `what`.
    fn wait_logged(&self, what: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        loop {
            if let Some(l) = self.logged(what).pop() {
                eprintln!("logged: {l}");
                return l;
            }
            assert!(
                t0.elapsed() < timeout,
                "no log line with {what:?} within {timeout:?}; the log:\n{}",
                String::from_utf8_lossy(&self.log.lock().unwrap())
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn write(&self, plc: &mut Context, addr: u16, words: &[u16]) {
        self.rt
            .block_on(plc.write_multiple_registers(addr, words))
            .unwrap()
            .unwrap();
    }

    /// Axis 0's status bits, position [deg] and velocity [deg/s], and gateway.status bit 0.
    fn axis(&self) -> (u16, f64, f64, bool) {
        let s = self.image.status();
        let a = s.axes[0];
        (
            a.status,
            a.actual_position,
            a.actual_velocity,
            s.gateway.watchdog_expired,
        )
    }

    /// Waits until `pred` holds of [`Link::axis`]; returns the time it took.
    fn wait(
        &self,
        what: &str,
        timeout: Duration,
        pred: impl Fn((u16, f64, f64, bool)) -> bool,
    ) -> Duration {
        let t0 = Instant::now();
        loop {
            let a = self.axis();
            if pred(a) {
                return t0.elapsed();
            }
            assert!(
                t0.elapsed() < timeout,
                "{what}: not within {timeout:?}: {a:?}"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.runner.take() {
            let _ = h.join();
        }
    }
}

fn f32_words(v: f32) -> [u16; 2] {
    let b = v.to_bits();
    [(b >> 16) as u16, b as u16]
}

/// Enabled and jogging positive at 90 deg/s, the watchdog fed for a while by `plc`.
fn jogging(link: &Link, plc: &mut Context) {
    link.wait("bus ok", Duration::from_secs(5), |a| a.0 & sb::BUS_OK != 0);
    link.write(plc, 0, &[1]);
    link.write(plc, AXIS0 + 10, &f32_words(90.0));
    link.write(plc, AXIS0, &[cb::ENABLE | cb::JOG_POSITIVE]);
    for wd in 2..40u16 {
        link.write(plc, 0, &[wd]);
        std::thread::sleep(Duration::from_millis(20));
    }
    link.wait("jogging at 90 deg/s", Duration::from_secs(2), |a| {
        (a.2 - 90.0).abs() < 5.0
    });
}

/// After an expiry `plc` feeds the watchdog again: it recovers, and the jog bit still set in
/// the command image moves nothing for a second; the PLC releases it and sets it again, and
/// the axis jogs.
fn recovered_but_nothing_moves_until_a_fresh_edge(link: &Link, plc: &mut Context) {
    link.wait("stopped", Duration::from_secs(3), |a| a.2.abs() < 0.5);
    let (_, held, _, _) = link.axis();
    for wd in 1000..1050u16 {
        link.write(plc, 0, &[wd]);
        std::thread::sleep(Duration::from_millis(20));
        let (status, p, v, expired) = link.axis();
        assert!(!expired || wd < 1005, "recovered: {:?}", link.axis());
        assert!(
            (p - held).abs() < 0.5 && v.abs() < 5.0 && status & sb::MOVING == 0,
            "moved after the watchdog alone was written again: from {held} to {p} deg, {v} deg/s, status {status:#06x}"
        );
    }
    // Released for a few cycles (a PLC's scan at least: the cycle must see the bit clear),
    // then set again.
    link.write(plc, AXIS0, &[cb::ENABLE]);
    std::thread::sleep(Duration::from_millis(20));
    link.write(plc, AXIS0, &[cb::ENABLE | cb::JOG_POSITIVE]);
    for wd in 2000..2100u16 {
        link.write(plc, 0, &[wd]);
        std::thread::sleep(Duration::from_millis(20));
        if (link.axis().2 - 90.0).abs() < 5.0 {
            return;
        }
    }
    panic!("no jog after a fresh edge: {:?}", link.axis());
}

/// The PLC jogging the axis closes its connection (a PLC restarted, a cable pulled at the
/// PLC's end, its process killed): the axis quick-stops at once, long before the watchdog's
/// 10 s timeout, and holds enabled. A reader (an HMI) that never wrote does not count.
#[test]
fn the_plc_closing_its_connection_stops_the_motion_at_once() {
    let link = Link::start(Duration::from_secs(10));
    let hmi = link.connect();
    let (mut plc, plc_addr) = link.connect_from();
    jogging(&link, &mut plc);
    drop(hmi);
    std::thread::sleep(Duration::from_millis(100));
    assert!(
        !link.axis().3,
        "a connection that never wrote closed: nothing happens"
    );
    let at_close = link.axis().1;
    let t0 = Instant::now();
    drop(plc);
    link.wait("quick stop on the close", Duration::from_secs(2), |a| {
        a.0 & sb::QUICK_STOP_ACTIVE != 0 && a.3
    });
    let took = t0.elapsed();
    eprintln!("quick stop {took:?} after the PLC's connection closed");
    assert!(took < Duration::from_millis(500), "{took:?}");
    link.wait("at rest", Duration::from_secs(2), |a| a.2.abs() < 0.5);
    let (status, at_rest, ..) = link.axis();
    eprintln!(
        "from 90 deg/s: at rest {:.3} deg after the close",
        at_rest - at_close
    );
    assert_ne!(status & sb::ENABLED, 0, "holds enabled: {status:#06x}");
    // One WARN: the cause, the PLC's address, what was stopped.
    let line = link.wait_logged("PLC watchdog expired", Duration::from_secs(1));
    assert!(line.contains("WARN"), "{line}");
    assert!(
        line.contains(&format!(
            "the connection holding control ({plc_addr}) closed"
        )),
        "{line}"
    );
    assert!(line.contains("cause=\"connection_closed\""), "{line}");
    assert!(line.contains("quick-stopped: axes knife"), "{line}");
    // Another PLC connects and feeds the watchdog: still nothing moves until a fresh edge.
    let (mut next, next_addr) = link.connect_from();
    recovered_but_nothing_moves_until_a_fresh_edge(&link, &mut next);
    let line = link.wait_logged("PLC watchdog fed again", Duration::from_secs(1));
    assert!(line.contains("INFO"), "{line}");
    assert!(line.contains(&format!("peer={next_addr}")), "{line}");
    // Once per transition, not per cycle (the test ran for seconds of 1 ms cycles).
    assert_eq!(link.logged("PLC watchdog expired").len(), 1);
    assert_eq!(link.logged("PLC watchdog fed again").len(), 1);
}

/// Issue 16's measured fault: with a 200 ms watchdog, after an expiry any client writing a new
/// watchdog value resumed the latched jog.
#[test]
fn after_a_watchdog_expiry_a_new_watchdog_value_moves_nothing() {
    let link = Link::start(Duration::from_millis(200));
    let (mut plc, plc_addr) = link.connect_from();
    jogging(&link, &mut plc);
    // The PLC hangs: no more writes.
    let took = link.wait("watchdog expired", Duration::from_secs(2), |a| {
        a.3 && a.0 & sb::QUICK_STOP_ACTIVE != 0
    });
    assert!(
        took >= Duration::from_millis(150),
        "expired early: {took:?}"
    );
    let line = link.wait_logged("PLC watchdog expired", Duration::from_secs(1));
    assert!(
        line.contains("WARN") && line.contains("cause=\"timeout\""),
        "{line}"
    );
    assert!(
        line.contains("longer than modbus.watchdog_timeout_ms = 200"),
        "{line}"
    );
    assert!(line.contains(&format!("peer={plc_addr}")), "{line}");
    recovered_but_nothing_moves_until_a_fresh_edge(&link, &mut plc);
    link.wait_logged("PLC watchdog fed again", Duration::from_secs(1));
    assert_eq!(link.logged("PLC watchdog expired").len(), 1);
    assert_eq!(link.logged("PLC watchdog fed again").len(), 1);
}

/// `linegate run` on the shipped demo (watchdog on) logs no warning about the watchdog; the
/// same configuration with `watchdog_timeout_ms = 0` logs the explicit choice as a WARN at
/// start. (The demo runs with no PLC either way.)
#[test]
fn turning_the_watchdog_off_is_logged_as_a_warn_at_start() {
    let demo = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/demo.toml"))
        .unwrap();
    let off = demo.replace("watchdog_timeout_ms = 500", "watchdog_timeout_ms = 0");
    assert_ne!(off, demo, "config/demo.toml sets the watchdog");
    let dir = std::env::temp_dir().join(format!("linegate-wd-off-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (text, warns) in [(demo, false), (off, true)] {
        let path = dir.join("demo.toml");
        std::fs::write(&path, text).unwrap();
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_linegate"))
            .args([
                "run",
                "--log-format",
                "json",
                "--duration-s",
                "0.3",
                "--config",
            ])
            .arg(&path)
            .env("LINEGATE__MODBUS__LISTEN", "127.0.0.1:0")
            .output()
            .expect("run linegate");
        let log = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{log}");
        let warned = log
            .lines()
            .any(|l| l.contains("\"WARN\"") && l.contains("PLC watchdog off"));
        assert_eq!(warned, warns, "{log}");
        assert!(log.contains("demo"), "the demo runs with no PLC: {log}");
    }
}
