//! linegate and vcan-sim as real processes on a real vcan bus, a PLC's view over Modbus/TCP on
//! loopback. Each test takes its own interface (vcan0..vcan3), so they run side by side.
use std::net::SocketAddr;
use std::process::Command;
use std::time::{Duration, Instant};

use drives::master::{Master, MasterEvent};
use drives::{CanNode, NodeId};
use linegate::pacer::MonoTime;
use linegate::transport::socketcan::SocketCanTransport;
use linegate::transport::CanTransport;
use system_tests::{require_can_interface, root, workspace_bin, Proc};
use tokio_modbus::client::{Context, Reader, Writer};

// Register addresses of the map (README, "Modbus/TCP register map").
const AXIS0: u16 = 100;
const AXIS1: u16 = 200;
const ENABLE: u16 = 1;
const FAULT_RESET: u16 = 2;
const START_MOVE: u16 = 8;
const JOG_POSITIVE: u16 = 32;
const ST_ENABLED: u16 = 1;
const ST_IN_POSITION: u16 = 2;
const ST_MOVING: u16 = 4;
const ST_FAULT: u16 = 8;
const ST_BUS_OK: u16 = 32;
const ST_QUICK_STOP: u16 = 128;

struct Line {
    sim: Option<Proc>,
    gateway: Proc,
    iface: String,
    plc: Plc,
}

fn start_sim(iface: &str) -> Proc {
    let mut cmd = Command::new(workspace_bin("vcan-sim"));
    cmd.arg("--config")
        .arg(root().join("config/sim.toml"))
        .arg("--iface")
        .arg(iface);
    Proc::spawn("vcan-sim", cmd)
}

impl Line {
    /// vcan-sim with config/sim.toml and linegate with config/gateway.toml (with the
    /// `(from, to)` text replacements of `edits`), both on `iface`.
    fn start(iface: &str, edits: &[(&str, &str)]) -> Self {
        require_can_interface(iface);
        let sim = start_sim(iface);
        let text = std::fs::read_to_string(root().join("config/gateway.toml")).unwrap();
        let text = text.replace("interface = \"vcan0\"", &format!("interface = \"{iface}\""));
        // UML's timing is coarse (one CPU shared by the guest's processes, descheduled for
        // milliseconds at a time): these functional tests allow 50 late TPDOs in a row; the
        // missing-TPDO fault itself is tested in-process.
        let text = text.replace(
            "heartbeat_timeout_ms = 300",
            "heartbeat_timeout_ms = 300\nmax_missing_tpdos = 50",
        );
        let text = edits.iter().fold(text, |t, (from, to)| {
            assert!(t.contains(from), "config/gateway.toml has no {from:?}");
            t.replace(from, to)
        });
        let dir = std::env::temp_dir().join(format!("linegate-e2e-{iface}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("gateway.toml");
        std::fs::write(&path, text).unwrap();
        let mut cmd = Command::new(workspace_bin("linegate"));
        cmd.args(["run", "--log-format", "json", "--config"])
            .arg(&path);
        cmd.env("LINEGATE__MODBUS__LISTEN", "127.0.0.1:0");
        let gateway = Proc::spawn("linegate", cmd);
        let line = gateway.wait_for("modbus: listening on ", Duration::from_secs(10));
        let addr = line
            .split("modbus: listening on ")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap();
        let addr: SocketAddr = addr.parse().unwrap();
        let plc = Plc::connect(addr);
        Self {
            sim: Some(sim),
            gateway,
            iface: iface.to_string(),
            plc,
        }
    }

    /// Polls the PLC view until `pred(status)`; on timeout fails with the gateway's log.
    fn wait_status(
        &mut self,
        axis: u16,
        what: &str,
        timeout: Duration,
        pred: impl Fn(u16) -> bool,
    ) -> u16 {
        match self.plc.poll_status(axis, timeout, pred) {
            Ok(s) => s,
            Err(e) => panic!(
                "axis at {axis}: {what} not reached within {timeout:?}: {e}\nlinegate printed:\n{}",
                self.gateway.output().join("\n")
            ),
        }
    }

    fn booted(&self) {
        for axis in ["\"infeed\"", "\"knife\""] {
            let t0 = Instant::now();
            while !self
                .gateway
                .output()
                .iter()
                .any(|l| l.contains("drive booted") && l.contains(axis))
            {
                assert!(
                    t0.elapsed() < Duration::from_secs(10),
                    "{axis} did not boot:\n{}",
                    self.gateway.output().join("\n")
                );
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

/// A PLC: a Modbus/TCP client (tokio-modbus) with a blocking face.
struct Plc {
    rt: tokio::runtime::Runtime,
    ctx: Context,
}

impl Plc {
    fn connect(addr: SocketAddr) -> Self {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let ctx = rt
            .block_on(tokio_modbus::client::tcp::connect(addr))
            .unwrap();
        Self { rt, ctx }
    }
    fn input(&mut self, addr: u16, n: u16) -> Vec<u16> {
        self.rt
            .block_on(self.ctx.read_input_registers(addr, n))
            .unwrap()
            .unwrap()
    }
    fn write(&mut self, addr: u16, words: &[u16]) -> Result<(), tokio_modbus::ExceptionCode> {
        self.rt
            .block_on(self.ctx.write_multiple_registers(addr, words))
            .unwrap()
    }
    fn status(&mut self, axis: u16) -> u16 {
        self.input(axis, 1)[0]
    }
    fn fault(&mut self, axis: u16) -> u16 {
        self.input(axis + 2, 1)[0]
    }
    fn position(&mut self, axis: u16) -> f64 {
        let w = self.input(axis + 4, 2);
        f64::from(((u32::from(w[0]) << 16) | u32::from(w[1])) as i32) * 0.001
    }
    fn velocity(&mut self, axis: u16) -> f64 {
        let w = self.input(axis + 6, 2);
        f64::from(f32::from_bits((u32::from(w[0]) << 16) | u32::from(w[1])))
    }
    fn command(&mut self, axis: u16, bits: u16) {
        self.write(axis, &[bits]).unwrap();
    }
    /// Polls until `pred(status)`; `None` after `timeout` (the caller reports).
    fn poll_status(
        &mut self,
        axis: u16,
        timeout: Duration,
        pred: impl Fn(u16) -> bool,
    ) -> Result<u16, String> {
        let t0 = Instant::now();
        loop {
            let s = self.status(axis);
            if pred(s) {
                return Ok(s);
            }
            if t0.elapsed() > timeout {
                return Err(format!("status {s:#06x}, fault {:#06x}", self.fault(axis)));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

fn f32_words(v: f32) -> [u16; 2] {
    let b = v.to_bits();
    [(b >> 16) as u16, b as u16]
}

fn i32_words(v: i32) -> [u16; 2] {
    let b = v as u32;
    [(b >> 16) as u16, b as u16]
}

#[test]
fn drives_boot_a_plc_enables_and_moves_an_axis_and_sigterm_stops_cleanly() {
    let mut line = Line::start("vcan0", &[]);
    line.booted();
    line.wait_status(AXIS0, "bus ok", Duration::from_secs(5), |s| {
        s & ST_BUS_OK != 0
    });
    line.plc.command(AXIS0, ENABLE);
    line.wait_status(AXIS0, "enabled", Duration::from_secs(5), |s| {
        s & ST_ENABLED != 0
    });
    // Target 90 deg at 180 deg/s, then a rising edge of start move.
    let mut words = i32_words(90_000).to_vec();
    words.extend_from_slice(&f32_words(180.0));
    line.plc.write(AXIS0 + 2, &words).unwrap();
    line.plc.command(AXIS0, ENABLE | START_MOVE);
    line.plc.command(AXIS0, ENABLE);
    line.wait_status(AXIS0, "moving", Duration::from_secs(2), |s| {
        s & ST_MOVING != 0
    });
    line.wait_status(AXIS0, "in position", Duration::from_secs(10), |s| {
        s & ST_IN_POSITION != 0 && s & ST_MOVING == 0
    });
    let pos = line.plc.position(AXIS0);
    // 0.1 deg (36 encoder counts): UML's coarse timing delays TPDOs now and then, and a
    // holding axis settles slowly against static friction; in-process tests hold 0.02 deg.
    assert!((pos - 90.0).abs() < 0.1, "arrived at {pos} deg");
    assert!(
        line.plc.position(AXIS1).abs() < 0.05,
        "the other axis did not move"
    );
    // SIGTERM: controlled stop, drives disabled, exit 0.
    line.gateway.signal("TERM");
    let status = line.gateway.wait_exit(Duration::from_secs(10));
    assert!(status.success(), "exit status {status:?}");
    line.gateway
        .wait_for("SIGTERM: controlled stop", Duration::from_secs(1));
    line.gateway
        .wait_for("bus stopped, drives disabled", Duration::from_secs(1));
}

#[test]
fn a_lost_heartbeat_faults_the_axis_and_a_rebooted_drive_waits_for_a_reset() {
    let mut line = Line::start("vcan1", &[]);
    line.booted();
    line.plc.command(AXIS0, ENABLE);
    line.wait_status(AXIS0, "enabled", Duration::from_secs(5), |s| {
        s & ST_ENABLED != 0
    });
    // The drives crash.
    line.sim.take().unwrap().signal("KILL");
    line.wait_status(AXIS0, "fault, bus not ok", Duration::from_secs(3), |s| {
        s & ST_FAULT != 0 && s & ST_BUS_OK == 0
    });
    assert_eq!(line.plc.fault(AXIS0), 0xFF01, "heartbeat lost");
    line.gateway
        .wait_for("heartbeat lost", Duration::from_secs(1));
    // They come back (power cycle): boot-up messages, reconfigured, waiting for a reset.
    line.sim = Some(start_sim(&line.iface));
    line.wait_status(AXIS0, "bus ok again", Duration::from_secs(10), |s| {
        s & ST_BUS_OK != 0
    });
    line.gateway
        .wait_for("drive rebooted", Duration::from_secs(1));
    assert_eq!(
        line.plc.fault(AXIS0),
        0xFF07,
        "rebooted: waits for a fault reset"
    );
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        line.plc.status(AXIS0) & ST_ENABLED,
        0,
        "not enabled before the reset, although enable is set"
    );
    line.plc.command(AXIS0, FAULT_RESET);
    line.plc.command(AXIS0, ENABLE);
    line.wait_status(
        AXIS0,
        "enabled after the reset",
        Duration::from_secs(5),
        |s| s & ST_ENABLED != 0,
    );
    assert_eq!(line.plc.fault(AXIS0), 0);
}

#[test]
fn the_plc_watchdog_stops_the_axes_when_the_plc_stops_writing() {
    let mut line = Line::start(
        "vcan2",
        &[("watchdog_timeout_ms = 0", "watchdog_timeout_ms = 300")],
    );
    line.booted();
    let mut wd = 0u16;
    line.plc.write(0, &[wd]).unwrap();
    line.plc.write(AXIS0 + 10, &f32_words(90.0)).unwrap(); // jog at 90 deg/s
    line.plc.command(AXIS0, ENABLE | JOG_POSITIVE);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(1500) {
        wd = wd.wrapping_add(1);
        line.plc.write(0, &[wd]).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        line.plc.velocity(AXIS0) > 45.0,
        "jogging: {} deg/s",
        line.plc.velocity(AXIS0)
    );
    assert_eq!(
        line.plc.input(5, 1)[0] & 1,
        0,
        "watchdog not expired while written"
    );
    // The PLC hangs: no more watchdog writes.
    line.wait_status(AXIS0, "quick stop", Duration::from_secs(2), |s| {
        s & ST_QUICK_STOP != 0
    });
    assert_eq!(
        line.plc.input(5, 1)[0] & 1,
        1,
        "gateway.status: watchdog expired"
    );
    std::thread::sleep(Duration::from_millis(1500));
    // Stopped and holding: the position no longer moves (the velocity reading of a holding
    // axis dithers around zero by a few counts).
    let p1 = line.plc.position(AXIS0);
    std::thread::sleep(Duration::from_millis(300));
    let p2 = line.plc.position(AXIS0);
    assert!((p2 - p1).abs() < 0.5, "still moving: {p1} then {p2} deg");
}

#[test]
fn an_emcy_from_a_drive_faults_its_axis_with_the_drive_code() {
    let mut line = Line::start("vcan3", &[]);
    line.booted();
    line.plc.command(AXIS1, ENABLE);
    line.wait_status(AXIS1, "enabled", Duration::from_secs(5), |s| {
        s & ST_ENABLED != 0
    });
    // A service tool on the same bus raises over-temperature (4310h) in drive 2 by writing
    // vcan-sim's fault object 2003h.
    let mut tool = SocketCanTransport::open(&line.iface).unwrap();
    let mut master = Master::new(Duration::from_millis(500));
    let node = NodeId::new(2).unwrap();
    let now = || MonoTime::now().to_instant();
    master
        .download(now(), node, 0x2003, 0, 0x4310u16.to_le_bytes().to_vec())
        .unwrap();
    let t0 = Instant::now();
    let mut done = false;
    while !done && t0.elapsed() < Duration::from_secs(3) {
        while let Some(f) = master.poll_transmit() {
            tool.send(&f).unwrap();
        }
        if let Some(f) = tool
            .recv_until(MonoTime::now().plus(Duration::from_millis(10)))
            .unwrap()
        {
            master.handle_frame(now(), &f);
        }
        master.handle_timeout(now());
        while let Some(ev) = master.poll_event() {
            if let MasterEvent::Sdo { event, .. } = ev {
                assert!(
                    matches!(event, drives::sdo::SdoClientEvent::Downloaded { .. }),
                    "{event:?}"
                );
                done = true;
            }
        }
    }
    assert!(done, "the SDO write to 2003h was answered");
    line.wait_status(AXIS1, "fault", Duration::from_secs(3), |s| {
        s & ST_FAULT != 0
    });
    assert_eq!(line.plc.fault(AXIS1), 0x4310, "the drive's EMCY code");
    line.gateway.wait_for("EMCY 0x4310", Duration::from_secs(1));
    assert_eq!(
        line.plc.status(AXIS0) & ST_FAULT,
        0,
        "the other axis is fine"
    );
    // Fault reset: the drive clears its fault and the axis can be enabled again.
    line.plc.command(AXIS1, FAULT_RESET);
    line.plc.command(AXIS1, ENABLE);
    line.wait_status(
        AXIS1,
        "enabled after the reset",
        Duration::from_secs(5),
        |s| s & ST_ENABLED != 0,
    );
}
