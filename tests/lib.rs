//! Helpers shared by the system tests.
//!
//! Tests whose target name starts with `on_vcan_` need a real SocketCAN `vcan0`; the test command
//! (`scripts/test`) runs them on the host's vcan0 where it exists and inside User-Mode Linux
//! otherwise (see `scripts/can-runner`).

use std::path::Path;

pub mod line;

/// Fails the calling test with instructions when the CAN interface `iface` does not exist.
///
/// A vcan test must never pass without having run on a real interface, so this panics (fails
/// the test) rather than skipping.
pub fn require_can_interface(iface: &str) {
    let sys = Path::new("/sys/class/net").join(iface);
    assert!(
        sys.exists(),
        "CAN interface {iface} does not exist on this machine.\n\
         Run the tests through the project's test command, `scripts/test`, which uses the host's \
         vcan interfaces when the kernel has CAN support and boots User-Mode Linux otherwise.\n\
         On a Linux PC with CAN support you can also create it by hand:\n  \
         sudo modprobe vcan && sudo ip link add dev {iface} type vcan && sudo ip link set up {iface}"
    );
}

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A binary of the workspace, next to the test binary (`target/<profile>/NAME`). `scripts/test`
/// builds them all (`cargo test --workspace`); run alone, build them first with
/// `cargo build -p linegate -p vcan-sim`.
pub fn workspace_bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built; run the tests with scripts/test, or first: cargo build -p linegate -p vcan-sim",
        path.display()
    );
    path
}

/// The workspace root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A child process whose stderr lines are collected; killed when dropped.
pub struct Proc {
    pub child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    name: String,
}

impl Proc {
    /// Starts `cmd` with its stderr captured (stdout is inherited).
    pub fn spawn(name: &str, mut cmd: Command) -> Self {
        let mut child = cmd
            .stderr(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("start {name}: {e}"));
        let lines = Arc::new(Mutex::new(Vec::new()));
        let stderr = child.stderr.take().unwrap();
        let sink = lines.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                sink.lock().unwrap().push(line);
            }
        });
        Self {
            child,
            lines,
            name: name.to_string(),
        }
    }

    /// Everything it printed so far.
    pub fn output(&self) -> Vec<String> {
        self.lines.lock().unwrap().clone()
    }

    /// Waits until a line contains `needle`; returns that line.
    pub fn wait_for(&self, needle: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        loop {
            if let Some(l) = self
                .lines
                .lock()
                .unwrap()
                .iter()
                .find(|l| l.contains(needle))
            {
                return l.clone();
            }
            if t0.elapsed() > timeout {
                panic!(
                    "{}: no line with {needle:?} within {timeout:?}; it printed:\n{}",
                    self.name,
                    self.output().join("\n")
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Sends a signal (`libc` numbers: 15 TERM, 9 KILL).
    pub fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(self.child.id().to_string())
            .status()
            .map(|s| s.success());
        assert_eq!(ok.ok(), Some(true), "kill -{sig} {}", self.name);
    }

    /// Waits for the exit status.
    pub fn wait_exit(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            if t0.elapsed() > timeout {
                panic!(
                    "{} did not exit within {timeout:?}; it printed:\n{}",
                    self.name,
                    self.output().join("\n")
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// linegate as a process with the configuration `text` (written to a temporary file named after
/// `tag`), its Modbus server on a free loopback port; returns it with that address.
pub fn start_linegate(text: &str, tag: &str) -> (Proc, std::net::SocketAddr) {
    let dir = std::env::temp_dir().join(format!("linegate-{tag}-{}", std::process::id()));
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
        .and_then(|s| s.split('"').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    (gateway, addr)
}

/// vcan-sim as a process with the configuration `text` on `iface`.
pub fn start_vcan_sim(text: &str, iface: &str, tag: &str) -> Proc {
    let dir = std::env::temp_dir().join(format!("linegate-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("sim.toml");
    std::fs::write(&path, text).unwrap();
    let mut cmd = Command::new(workspace_bin("vcan-sim"));
    cmd.arg("--config").arg(&path).arg("--iface").arg(iface);
    Proc::spawn("vcan-sim", cmd)
}

/// Writes `data` to `index`.`sub` of node `node` on `iface` by SDO, as a service tool on the
/// same bus would; panics unless the node confirms within 3 s.
pub fn sdo_download(iface: &str, node: u8, index: u16, sub: u8, data: &[u8]) {
    use drives::master::{Master, MasterEvent};
    use drives::{CanNode, NodeId};
    use linegate::pacer::MonoTime;
    use linegate::transport::socketcan::SocketCanTransport;
    use linegate::transport::CanTransport;
    let mut tool = SocketCanTransport::open(iface).unwrap();
    let mut master = Master::new(Duration::from_millis(500));
    let node = NodeId::new(node).unwrap();
    let now = || MonoTime::now().to_instant();
    master
        .download(now(), node, index, sub, data.to_vec())
        .unwrap();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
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
                    "SDO write {index:04X}h.{sub}: {event:?}"
                );
                return;
            }
        }
    }
    panic!("SDO write {index:04X}h.{sub} to node {node:?}: no answer within 3 s");
}

/// A PLC: a Modbus/TCP client (tokio-modbus) with a blocking face; 32-bit values high word
/// first (the default `word_order`).
pub struct Plc {
    rt: tokio::runtime::Runtime,
    ctx: tokio_modbus::client::Context,
}

impl Plc {
    pub fn connect(addr: std::net::SocketAddr) -> Self {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let ctx = rt
            .block_on(tokio_modbus::client::tcp::connect(addr))
            .unwrap();
        Self { rt, ctx }
    }

    /// Input registers `addr..addr + n`.
    pub fn input(&mut self, addr: u16, n: u16) -> Vec<u16> {
        use tokio_modbus::client::Reader;
        self.rt
            .block_on(self.ctx.read_input_registers(addr, n))
            .unwrap()
            .unwrap()
    }

    /// Writes holding registers from `addr`; the Modbus exception if refused.
    pub fn write(&mut self, addr: u16, words: &[u16]) -> Result<(), tokio_modbus::ExceptionCode> {
        use tokio_modbus::client::Writer;
        self.rt
            .block_on(self.ctx.write_multiple_registers(addr, words))
            .unwrap()
    }

    pub fn input_u16(&mut self, addr: u16) -> u16 {
        self.input(addr, 1)[0]
    }

    pub fn input_f32(&mut self, addr: u16) -> f64 {
        let w = self.input(addr, 2);
        f64::from(f32::from_bits((u32::from(w[0]) << 16) | u32::from(w[1])))
    }

    pub fn input_i32(&mut self, addr: u16) -> i32 {
        let w = self.input(addr, 2);
        ((u32::from(w[0]) << 16) | u32::from(w[1])) as i32
    }

    pub fn write_f32(&mut self, addr: u16, v: f32) -> Result<(), tokio_modbus::ExceptionCode> {
        let b = v.to_bits();
        self.write(addr, &[(b >> 16) as u16, b as u16])
    }

    pub fn write_i32(&mut self, addr: u16, v: i32) -> Result<(), tokio_modbus::ExceptionCode> {
        let b = v as u32;
        self.write(addr, &[(b >> 16) as u16, b as u16])
    }

    /// Polls the input register `addr` until `pred` holds; the last value on timeout.
    pub fn poll(
        &mut self,
        addr: u16,
        timeout: Duration,
        pred: impl Fn(u16) -> bool,
    ) -> Result<u16, u16> {
        let t0 = Instant::now();
        loop {
            let v = self.input_u16(addr);
            if pred(v) {
                return Ok(v);
            }
            if t0.elapsed() > timeout {
                return Err(v);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}
