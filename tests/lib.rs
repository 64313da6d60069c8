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

    /// Sends signal `sig` (`libc::SIGKILL`, `libc::SIGSTOP`...) at once, with kill(2): no
    /// process is started (in UML starting `kill` takes tens of milliseconds).
    pub fn send_signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid; no memory is shared.
        #[allow(unsafe_code)]
        let r = unsafe { libc::kill(self.child.id() as libc::pid_t, sig) };
        assert_eq!(r, 0, "kill({sig}) {}", self.name);
    }

    /// Whether it is still running.
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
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
