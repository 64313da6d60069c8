//! The SocketCAN transport on a real vcan0 (run through scripts/can-runner: the host's vcan0,
//! or User-Mode Linux where the kernel has no CAN).
use std::time::Duration;

use drives::{CanFrame, CanId};
use linegate::pacer::MonoTime;
use linegate::transport::socketcan::SocketCanTransport;
use linegate::transport::{CanTransport, TransportError};

fn open(iface: &str) -> SocketCanTransport {
    SocketCanTransport::open(iface).unwrap_or_else(|e| panic!("{e}"))
}

fn soon(ms: u64) -> MonoTime {
    MonoTime::now().plus(Duration::from_millis(ms))
}

#[test]
fn frames_of_every_kind_cross_vcan0() {
    let mut a = open("vcan0");
    let mut b = open("vcan0");
    let frames = [
        CanFrame::new(0x080, &[]).unwrap(),
        CanFrame::new(0x201, &[0x0F, 0x00, 0xE8, 0x03]).unwrap(),
        CanFrame::with_id(
            CanId::extended(0x18FF_50E5).unwrap(),
            &[1, 2, 3, 4, 5, 6, 7, 8],
        )
        .unwrap(),
        CanFrame::remote(CanId::standard(0x701).unwrap(), 1).unwrap(),
    ];
    for f in &frames {
        a.send(f).unwrap();
    }
    for f in &frames {
        assert_eq!(b.recv_until(soon(2000)).unwrap().as_ref(), Some(f));
    }
    assert_eq!(a.try_recv().unwrap(), None, "no echo to the sender");
}

#[test]
fn recv_until_returns_none_at_the_deadline() {
    let mut a = open("vcan1");
    let deadline = soon(20);
    assert_eq!(a.recv_until(deadline).unwrap(), None);
    assert!(MonoTime::now() >= deadline);
    assert_eq!(a.try_recv().unwrap(), None);
}

#[test]
fn buses_are_separate() {
    let mut on2 = open("vcan2");
    let mut on3 = open("vcan3");
    let mut other3 = open("vcan3");
    on2.send(&CanFrame::new(0x181, &[2]).unwrap()).unwrap();
    on3.send(&CanFrame::new(0x181, &[3]).unwrap()).unwrap();
    assert_eq!(other3.recv_until(soon(2000)).unwrap().unwrap().data(), &[3]);
    assert_eq!(
        other3.recv_until(soon(50)).unwrap(),
        None,
        "nothing from vcan2 on vcan3"
    );
}

#[test]
fn a_missing_interface_is_a_clear_error() {
    match SocketCanTransport::open("vcan9") {
        Err(TransportError::NoSuchInterface { interface }) => assert_eq!(interface, "vcan9"),
        other => panic!("expected NoSuchInterface, got {other:?}"),
    }
}

/// Runs `ip`/`tc` with `args`; panics with its stderr when it fails.
fn sh(cmd: &str, args: &[&str]) {
    let out = std::process::Command::new(cmd)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{cmd}: {e}"));
    assert!(
        out.status.success(),
        "{cmd} {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A vcan interface of the test's own, deleted at the end (the shared ones stay untouched).
struct OwnVcan(&'static str);

impl OwnVcan {
    fn new(name: &'static str) -> Self {
        let _ = std::process::Command::new("ip")
            .args(["link", "del", name])
            .output();
        sh("ip", &["link", "add", "dev", name, "type", "vcan"]);
        sh("ip", &["link", "set", "up", name]);
        Self(name)
    }
}

impl Drop for OwnVcan {
    fn drop(&mut self) {
        let _ = std::process::Command::new("ip")
            .args(["link", "del", self.0])
            .output();
    }
}

fn errno_of(e: &TransportError) -> Option<i32> {
    e.errno()
}

/// Puts the `plug` queueing discipline (sch_plug; scripts/can-runner loads it into
/// User-Mode Linux) on `iface` with room for 64 bytes: 4 frames are held, then ENOBUFS.
fn plug(iface: &str) {
    let plug = ["qdisc", "add", "dev", iface, "root", "plug", "limit", "64"];
    let added = std::process::Command::new("tc")
        .args(plug)
        .status()
        .is_ok_and(|s| s.success());
    if !added {
        sh("modprobe", &["sch_plug"]);
        sh("tc", &plug);
    }
}

/// The TPDO cut-off of a cycle is half a period after SYNC: at 1 ms, 500 us. `poll(2)` counts
/// whole milliseconds, so the receive used to come back a millisecond late; `ppoll` keeps the
/// deadline to the scheduler's precision. The median over many waits, so a descheduled
/// thread under load does not decide it.
#[test]
fn a_sub_millisecond_deadline_is_kept() {
    let mut a = open("vcan0");
    let mut late: Vec<u64> = (0..200)
        .map(|_| {
            let deadline = MonoTime::now().plus(Duration::from_micros(300));
            while let Some(_other_test_frame) = a.recv_until(deadline).unwrap() {}
            MonoTime::now().since(deadline).as_micros() as u64
        })
        .collect();
    late.sort_unstable();
    let (p50, p90) = (late[100], late[180]);
    eprintln!("recv_until 300 us ahead: returned late by p50 {p50} us, p90 {p90} us");
    // Rounded up to whole milliseconds, a 300 us wait comes back at least 700 us late.
    assert!(
        p50 < 600,
        "the deadline overshot by a median of {p50} us (p90 {p90} us): rounded to milliseconds?"
    );
}

#[test]
fn an_interface_taken_down_gives_enetdown_and_works_again_once_up() {
    use linegate::image::bus_error;
    use linegate::transport::socketcan::interface_ready;
    let vcan = OwnVcan::new("vcanlk");
    let mut t = open(vcan.0);
    let f = CanFrame::new(0x080, &[]).unwrap();
    t.send(&f).unwrap();
    assert!(interface_ready(vcan.0));
    sh("ip", &["link", "set", "down", vcan.0]);
    let e = t.send(&f).unwrap_err();
    assert_eq!(errno_of(&e), Some(libc::ENETDOWN), "{e}");
    assert!(!e.is_transient());
    assert_eq!(e.bus_error(), bus_error::INTERFACE_DOWN);
    assert!(!interface_ready(vcan.0), "down is not ready");
    sh("ip", &["link", "set", "up", vcan.0]);
    assert!(interface_ready(vcan.0));
    let mut again = open(vcan.0);
    let mut peer = open(vcan.0);
    again.send(&f).unwrap();
    assert_eq!(peer.recv_until(soon(2000)).unwrap(), Some(f));
    // Deleted under an open socket (a USB adapter unplugged): gone, not down.
    sh("ip", &["link", "del", vcan.0]);
    let e = again.send(&f).unwrap_err();
    assert!(
        matches!(errno_of(&e), Some(libc::ENODEV) | Some(libc::ENXIO)),
        "{e}"
    );
    assert_eq!(e.bus_error(), bus_error::INTERFACE_GONE);
    assert!(!interface_ready(vcan.0));
    assert!(matches!(
        SocketCanTransport::open(vcan.0),
        Err(TransportError::NoSuchInterface { .. })
    ));
}

/// A transmit queue nobody empties, as on a real bus where nothing acknowledges: the `plug`
/// queueing discipline holds every frame, and once its 4 frames (64 bytes) are held a send
/// gives ENOBUFS, which is transient (retried), never the end of the transport; released, the
/// queue drains and sends work again.
#[test]
fn a_full_transmit_queue_gives_enobufs_and_drains_when_released() {
    use linegate::image::bus_error;
    let vcan = OwnVcan::new("vcanq");
    plug(vcan.0);
    let mut t = open(vcan.0);
    let mut peer = open(vcan.0);
    let f = CanFrame::new(0x201, &[1, 2, 3, 4]).unwrap();
    let mut sent = 0;
    let e = loop {
        match t.send(&f) {
            Ok(()) => sent += 1,
            Err(e) => break e,
        }
        assert!(sent < 100, "the queue never filled");
    };
    assert_eq!(errno_of(&e), Some(libc::ENOBUFS), "{e}");
    assert!(e.is_transient());
    assert_eq!(e.bus_error(), bus_error::TX_QUEUE_FULL);
    assert_eq!(sent, 4, "64 bytes of 16-byte frames");
    // Local sockets get a frame when it is queued (vcan loops back in the CAN core), so the
    // peer sees the 4 held frames and none of the refused ones.
    for _ in 0..sent {
        assert_eq!(peer.recv_until(soon(2000)).unwrap(), Some(f));
    }
    assert_eq!(
        peer.recv_until(soon(50)).unwrap(),
        None,
        "a refused frame went out"
    );
    sh(
        "tc",
        &[
            "qdisc",
            "change",
            "dev",
            vcan.0,
            "root",
            "plug",
            "release_indefinite",
        ],
    );
    t.send(&f).unwrap();
    assert_eq!(peer.recv_until(soon(2000)).unwrap(), Some(f));
}

/// A cycle's frames go to the kernel in one `sendmmsg`: every kind of frame, in order, and a
/// batch longer than one call takes is sent whole by the calls after.
#[test]
fn a_batch_of_frames_crosses_in_order() {
    let vcan = OwnVcan::new("vcanmm");
    let mut a = open(vcan.0);
    let mut b = open(vcan.0);
    let mut frames: Vec<CanFrame> = (0..40u16)
        .map(|i| CanFrame::new(0x200 + i, &i.to_le_bytes()).unwrap())
        .collect();
    frames[3] = CanFrame::with_id(CanId::extended(0x18FF_50E5).unwrap(), &[9; 8]).unwrap();
    frames[5] = CanFrame::remote(CanId::standard(0x701).unwrap(), 1).unwrap();
    frames[7] = CanFrame::new(0x080, &[]).unwrap();
    let first = a.send_many(&frames).unwrap();
    assert_eq!(
        first,
        linegate::transport::SEND_BATCH,
        "one call takes a full batch"
    );
    assert_eq!(a.send_many(&frames[first..]).unwrap(), frames.len() - first);
    for f in &frames {
        assert_eq!(b.recv_until(soon(2000)).unwrap().as_ref(), Some(f));
    }
    assert_eq!(b.recv_until(soon(50)).unwrap(), None);
}

/// A batch into a queue with room for 4 frames: the call queues 4 and says so; the next call,
/// on the first refused frame, gives ENOBUFS (transient), as `send` does.
#[test]
fn a_batch_into_a_full_queue_stops_where_the_queue_is_full() {
    let vcan = OwnVcan::new("vcanmq");
    plug(vcan.0);
    let mut t = open(vcan.0);
    let mut peer = open(vcan.0);
    let frames: Vec<CanFrame> = (0..10u8)
        .map(|i| CanFrame::new(0x201, &[i, 2, 3, 4]).unwrap())
        .collect();
    assert_eq!(
        t.send_many(&frames).unwrap(),
        4,
        "64 bytes of 16-byte frames"
    );
    let e = t.send_many(&frames[4..]).unwrap_err();
    assert_eq!(errno_of(&e), Some(libc::ENOBUFS), "{e}");
    assert!(e.is_transient());
    for f in &frames[..4] {
        assert_eq!(peer.recv_until(soon(2000)).unwrap().as_ref(), Some(f));
    }
    assert_eq!(
        peer.recv_until(soon(50)).unwrap(),
        None,
        "a refused frame went out"
    );
}

/// The kernel's cyclic SYNC (CAN_BCM): the frames come in turn, a period apart as the kernel
/// times them, carry the kernel's receive timestamp, and stop when the transport is closed.
#[test]
fn the_kernel_sends_the_cyclic_frames_until_the_transport_is_closed() {
    let vcan = OwnVcan::new("vcanbcm");
    let mut producer = open(vcan.0);
    let mut watcher = open(vcan.0);
    let frames: Vec<CanFrame> = (1..=3u8)
        .map(|c| CanFrame::new(0x080, &[c]).unwrap())
        .collect();
    assert!(producer
        .start_cyclic(&frames, Duration::from_millis(2))
        .unwrap());
    let mut seen = Vec::new();
    while seen.len() < 30 {
        let f = watcher
            .recv_until(soon(2000))
            .unwrap()
            .expect("a SYNC within 2 s");
        let at = watcher.received_at().expect("a kernel timestamp");
        let age = MonoTime::now().since(at);
        assert!(age < Duration::from_secs(1), "received {age:?} ago");
        seen.push(f.data()[0]);
    }
    for w in seen.windows(2) {
        assert_eq!(w[1], w[0] % 3 + 1, "{seen:?}");
    }
    // Closing the transport ends the transmission (the kernel's timer belongs to its socket).
    drop(producer);
    // What was queued before is read first; then 300 ms of silence, within 3 s.
    let t0 = std::time::Instant::now();
    let mut quiet_since = std::time::Instant::now();
    while quiet_since.elapsed() < Duration::from_millis(300) {
        assert!(
            t0.elapsed() < Duration::from_secs(3),
            "still sending after the transport was closed"
        );
        if watcher.recv_until(soon(20)).unwrap().is_some() {
            quiet_since = std::time::Instant::now();
        }
    }
}
