//! A real CAN interface for the on_vcan tests: the drives master on a SocketCAN socket with
//! the wall clock, and the vcan-sim binary as a child process killed on drop.
#![allow(dead_code)]

use drives::master::{Master, MasterEvent};
use drives::sdo::SdoClientEvent;
use drives::socketcan::{from_socketcan, to_socketcan};
use drives::{CanFrame, CanNode, Instant, NodeId};
use socketcan::{CanSocket, Socket};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

pub fn require_can_interface(iface: &str) {
    assert!(
        Path::new("/sys/class/net").join(iface).exists(),
        "CAN interface {iface} does not exist: run the tests with scripts/test, which provides \
         vcan0..vcan3 (on the host or inside User-Mode Linux); or, as root: modprobe vcan && \
         ip link add dev {iface} type vcan && ip link set up {iface}"
    );
}

/// The vcan-sim binary, killed when dropped.
pub struct SimProcess(pub Child);

impl SimProcess {
    pub fn spawn(args: &[&str]) -> Self {
        let child = Command::new(env!("CARGO_BIN_EXE_vcan-sim"))
            .args(args)
            .stdin(Stdio::null())
            .spawn()
            .expect("spawn vcan-sim");
        SimProcess(child)
    }
}

impl Drop for SimProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn node(n: u8) -> NodeId {
    NodeId::new(n).unwrap()
}

pub fn repo_path(rel: &str) -> String {
    format!("{}/../{rel}", env!("CARGO_MANIFEST_DIR"))
}

/// A socket and a clock.
pub struct Wire {
    pub sock: CanSocket,
    start: std::time::Instant,
    syncs: std::cell::Cell<u32>,
}

impl Wire {
    pub fn open(iface: &str) -> Self {
        require_can_interface(iface);
        Wire {
            sock: CanSocket::open(iface).expect("open CAN socket"),
            start: std::time::Instant::now(),
            syncs: std::cell::Cell::new(0),
        }
    }

    /// SYNC frames (80h) written so far.
    pub fn syncs(&self) -> u32 {
        self.syncs.get()
    }

    fn send(&self, f: &CanFrame) {
        if f.std_id() == Some(0x80) {
            self.syncs.set(self.syncs.get() + 1);
        }
        self.sock
            .write_frame_insist(&to_socketcan(f))
            .expect("write");
    }

    pub fn now(&self) -> Instant {
        Instant::from_micros(self.start.elapsed().as_micros() as u64)
    }

    /// Runs `master` for up to `d`: its deadlines, its frames out, every received frame in,
    /// and `on` for each master event. `on` returns true to stop early.
    pub fn run(
        &self,
        master: &mut Master,
        d: Duration,
        mut on: impl FnMut(&mut Master, Instant, MasterEvent) -> bool,
    ) -> bool {
        let end = self.now() + d;
        loop {
            let now = self.now();
            if now >= end {
                return false;
            }
            if master.poll_timeout().is_some_and(|t| t <= now) {
                master.handle_timeout(now);
            }
            while let Some(f) = master.poll_transmit() {
                self.send(&f);
            }
            let mut stop = false;
            while let Some(e) = master.poll_event() {
                stop |= on(master, now, e);
            }
            while let Some(f) = master.poll_transmit() {
                self.send(&f);
            }
            if stop {
                return true;
            }
            let now = self.now();
            let wait = master
                .poll_timeout()
                .map_or(end, |t| t.min(end))
                .saturating_since(now)
                .clamp(Duration::from_micros(50), Duration::from_millis(20));
            self.sock.set_read_timeout(wait).expect("timeout");
            if let Ok(f) = self.sock.read_frame() {
                if let Some(f) = from_socketcan(&f) {
                    let now = self.now();
                    master.handle_frame(now, &f);
                    // The master turns NMT error control frames into heartbeat events (and
                    // none for unmonitored nodes): the tests see them raw as well.
                    if f.std_id().is_some_and(|id| (0x701..=0x77F).contains(&id))
                        && on(master, now, MasterEvent::Frame(f))
                    {
                        return true;
                    }
                }
            }
        }
    }

    /// Waits up to `d` for a frame with COB-ID `cob`.
    pub fn wait_for(&self, master: &mut Master, cob: u16, d: Duration) -> Option<CanFrame> {
        let mut got = None;
        self.run(master, d, |_, _, e| match e {
            MasterEvent::Frame(f) if f.std_id() == Some(cob) => {
                got = Some(f);
                true
            }
            MasterEvent::Emcy { node, emcy } if cob == 0x80 + u16::from(node.raw()) => {
                got = Some(CanFrame::new(cob, &emcy.to_bytes()).unwrap());
                true
            }
            _ => false,
        });
        got
    }

    pub fn sdo(
        &self,
        master: &mut Master,
        n: u8,
        index: u16,
        sub: u8,
        write: Option<&[u8]>,
    ) -> Result<Vec<u8>, String> {
        let now = self.now();
        match write {
            Some(d) => master.download(now, node(n), index, sub, d.to_vec()),
            None => master.upload(now, node(n), index, sub),
        }
        .map_err(|e| e.to_string())?;
        let mut out = None;
        self.run(master, Duration::from_secs(2), |_, _, e| {
            if let MasterEvent::Sdo { event, .. } = e {
                out = Some(match event {
                    SdoClientEvent::Uploaded { data, .. } => Ok(data),
                    SdoClientEvent::Downloaded { .. } => Ok(Vec::new()),
                    other => Err(format!("{other:?}")),
                });
                return true;
            }
            false
        });
        out.unwrap_or_else(|| Err("no SDO answer".into()))
    }

    pub fn read(&self, master: &mut Master, n: u8, index: u16, sub: u8) -> Vec<u8> {
        self.sdo(master, n, index, sub, None)
            .unwrap_or_else(|e| panic!("upload {index:04X}:{sub} from {n}: {e}"))
    }

    pub fn write(&self, master: &mut Master, n: u8, index: u16, sub: u8, data: &[u8]) {
        self.sdo(master, n, index, sub, Some(data))
            .unwrap_or_else(|e| panic!("download {index:04X}:{sub} to {n}: {e}"));
    }
}
