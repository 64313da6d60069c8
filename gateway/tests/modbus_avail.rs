//! A Modbus server nobody can lock out (issue 16), on real loopback sockets: idle, slow
//! ("slowloris") and malformed clients give their slot back; reserved slots keep the PLC in;
//! byte-count mismatches are exception 03; refusals are counted. The clients bind source
//! addresses of 127.0.0.0/8 so that "the PLC" (127.0.0.5) and "the others" differ.
//!
//! The last two tests run a real `linegate run` process: accept() failing with EMFILE (its
//! RLIMIT_NOFILE lowered with prlimit) must not end the listener, and refused connections and
//! writes are logged with the peer, rate-limited. `LINEGATE_BIN=PATH` runs them against another
//! build (how they were shown to fail on the code before issue 16).
mod common;
use common::gateway::{run_json, Collected};
use common::pdu;
use std::collections::HashMap;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::time::{Duration, Instant};

use linegate::image::ProcessImage;
use linegate::modbus::map::{ServerCounter, SERVER_COUNTERS_BASE};
use linegate::modbus::server::{serve, Handler, ListenerConfig};
use linegate::modbus::RegisterMap;
use linegate::settings::validated::AllowEntry;
use linegate::settings::Settings;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};

const CONFIG: &str = r#"
[[bus]]
name = "line"
interface = "vcan0"
[[bus.axis]]
name = "knife"
node_id = 1
"#;

const PLC: Ipv4Addr = Ipv4Addr::new(127, 0, 0, 5);

fn only(ip: Ipv4Addr) -> AllowEntry {
    AllowEntry {
        addr: IpAddr::V4(ip),
        prefix: 32,
    }
}

struct Gateway {
    addr: SocketAddr,
    map: Arc<RegisterMap>,
    image: Arc<ProcessImage>,
}

impl Gateway {
    fn count(&self, c: ServerCounter) -> u32 {
        self.map.modbus_counters.get(c)
    }
}

async fn start(cfg: ListenerConfig) -> Gateway {
    let settings = Settings::from_toml_str(CONFIG, "t.toml", Some(HashMap::new())).unwrap();
    let map = Arc::new(RegisterMap::new(&settings));
    let image = ProcessImage::new(1, 1);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(serve(
        listener,
        Handler::new(image.clone(), map.clone(), false),
        cfg,
    ));
    Gateway { addr, map, image }
}

async fn connect_from(src: Ipv4Addr, to: SocketAddr) -> TcpStream {
    let s = TcpSocket::new_v4().unwrap();
    s.bind(SocketAddr::new(IpAddr::V4(src), 0)).unwrap();
    s.connect(to).await.unwrap()
}

struct Client {
    stream: TcpStream,
    tid: u16,
}

impl Client {
    async fn from(src: Ipv4Addr, to: SocketAddr) -> Self {
        Self {
            stream: connect_from(src, to).await,
            tid: 0x4100,
        }
    }

    /// Sends one PDU; the response PDU, or None if the server closed the connection (or gave
    /// no answer within `wait`).
    async fn request_within(&mut self, pdu: &[u8], wait: Duration) -> Option<Vec<u8>> {
        self.tid = self.tid.wrapping_add(1);
        let mut frame = self.tid.to_be_bytes().to_vec();
        frame.extend_from_slice(&[0, 0]);
        frame.extend_from_slice(&(pdu.len() as u16 + 1).to_be_bytes());
        frame.push(0x2A); // unit id, echoed
        frame.extend_from_slice(pdu);
        self.stream.write_all(&frame).await.ok()?;
        let mut header = [0u8; 7];
        tokio::time::timeout(wait, self.stream.read_exact(&mut header))
            .await
            .ok()?
            .ok()?;
        assert_eq!(
            u16::from_be_bytes([header[0], header[1]]),
            self.tid,
            "transaction id echoed"
        );
        assert_eq!(&header[2..4], &[0, 0], "protocol id 0");
        assert_eq!(header[6], 0x2A, "unit id echoed");
        let len = u16::from_be_bytes([header[4], header[5]]) as usize - 1;
        let mut body = vec![0u8; len];
        self.stream.read_exact(&mut body).await.ok()?;
        Some(body)
    }

    async fn request(&mut self, pdu: &[u8]) -> Option<Vec<u8>> {
        self.request_within(pdu, Duration::from_secs(5)).await
    }

    async fn read(&mut self, fc: u8, addr: u16, qty: u16) -> Result<Vec<u16>, u8> {
        let resp = self.request(&pdu::read(fc, addr, qty)).await;
        pdu::read_response(fc, &resp.expect("connection open"))
    }

    async fn write(&mut self, addr: u16, words: &[u16]) -> Result<(), u8> {
        let req = pdu::write(addr, words);
        let resp = self.request(&req).await;
        pdu::write_response(&req, &resp.expect("connection open"))
    }

    /// How long until the server closes the connection (None: still open after `limit`).
    async fn closed_within(&mut self, limit: Duration) -> Option<Duration> {
        closed_within(&mut self.stream, limit).await
    }
}

async fn closed_within(stream: &mut TcpStream, limit: Duration) -> Option<Duration> {
    let t0 = Instant::now();
    let mut b = [0u8; 64];
    loop {
        match tokio::time::timeout(limit.saturating_sub(t0.elapsed()), stream.read(&mut b)).await {
            Err(_) => return None,
            Ok(Ok(0)) | Ok(Err(_)) => return Some(t0.elapsed()),
            Ok(Ok(_)) => continue,
        }
    }
}

/// The server counters, read over Modbus (gateway.refused_connections ... accept_errors).
async fn counters(c: &mut Client) -> Vec<u32> {
    let w = c.read(4, SERVER_COUNTERS_BASE, 10).await.unwrap();
    w.chunks(2)
        .map(|p| (u32::from(p[0]) << 16) | u32::from(p[1]))
        .collect()
}

/// A "slowloris": a valid read request, one byte every `every`, until the server closes it.
fn slowloris(mut s: TcpStream, every: Duration) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        for b in [0u8, 1, 0, 0, 0, 6, 1, 4, 0, 0, 0, 1].iter().cycle() {
            if s.write_all(&[*b]).await.is_err() {
                return;
            }
            tokio::time::sleep(every).await;
        }
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eight_slowloris_and_eight_idle_clients_cannot_lock_the_plc_out() {
    let gw = start(ListenerConfig {
        max_connections: 8,
        reserved_for: vec![only(PLC)],
        reserved_connections: 2,
        // Long enough that the slowloris keep their slots through the test: the reserved
        // slots alone let the PLC in (the timeouts have a test of their own).
        frame_timeout: Duration::from_secs(20),
        ..ListenerConfig::default()
    })
    .await;
    let mut idle = Vec::new();
    let mut slow = Vec::new();
    for k in 0..8 {
        let s = connect_from(Ipv4Addr::new(127, 0, 0, 2), gw.addr).await;
        slow.push(slowloris(s, Duration::from_secs(1)));
        idle.push(connect_from(Ipv4Addr::new(127, 0, 0, 3 + k % 2), gw.addr).await);
    }
    let t0 = Instant::now();
    while gw.count(ServerCounter::RefusedConnections) < 10 {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the server is not accepting"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(
        gw.map
            .modbus_clients
            .load(std::sync::atomic::Ordering::Relaxed),
        6,
        "the six unreserved slots are held, the ten others refused"
    );
    // The PLC still gets in, twice (the two reserved slots), and reads.
    let mut plc = Client::from(PLC, gw.addr).await;
    let mut plc2 = Client::from(PLC, gw.addr).await;
    assert!(plc.read(4, 0, 8).await.is_ok(), "the PLC reads");
    assert!(
        plc2.read(3, 0, 1).await.is_ok(),
        "its second connection too"
    );
    // Anyone else is refused: every unreserved slot is held.
    let mut other = Client::from(Ipv4Addr::new(127, 0, 0, 6), gw.addr).await;
    assert!(other.closed_within(Duration::from_secs(2)).await.is_some());
    assert_eq!(
        counters(&mut plc).await[0],
        11,
        "10 of the 16 and the other"
    );
    // The PLC goes on reading while the others hold on.
    for _ in 0..6 {
        assert!(plc.read(4, 0, 8).await.is_ok());
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    for t in slow {
        t.abort();
    }
}

#[tokio::test]
async fn idle_and_slow_clients_are_closed_after_their_timeouts() {
    let gw = start(ListenerConfig {
        idle_timeout: Some(Duration::from_secs(1)),
        frame_timeout: Duration::from_millis(300),
        ..ListenerConfig::default()
    })
    .await;
    let src = Ipv4Addr::LOCALHOST;
    let mut idle = Client::from(src, gw.addr).await;
    let mut poller = Client::from(src, gw.addr).await;
    let mut slow = connect_from(src, gw.addr).await;
    // A byte every 100 ms: the frame is not complete 300 ms after its first byte.
    let t_slow = tokio::spawn(async move {
        let frame = [0u8, 1, 0, 0, 0, 6, 1, 4, 0, 0, 0, 1];
        slow.write_all(&frame[..1]).await.unwrap();
        let t0 = Instant::now();
        let mut sent = 1;
        let mut b = [0u8; 16];
        loop {
            tokio::select! {
                r = slow.read(&mut b) => match r {
                    Ok(0) | Err(_) => return Some(t0.elapsed()),
                    Ok(_) => return None, // answered: not closed
                },
                _ = tokio::time::sleep(Duration::from_millis(100)) => {
                    if sent < frame.len() && slow.write_all(&frame[sent..=sent]).await.is_err() {
                        return Some(t0.elapsed());
                    }
                    sent += 1;
                }
            }
        }
    });
    let t_idle = tokio::spawn(async move { idle.closed_within(Duration::from_secs(5)).await });
    // The poller asks every 200 ms for 3 s: it is never idle for 1 s.
    let mut last = Instant::now();
    for _ in 0..15 {
        tokio::time::sleep(Duration::from_millis(200)).await;
        assert!(poller.read(4, 0, 1).await.is_ok(), "a polling client stays");
        last = Instant::now();
    }
    let slow_closed = t_slow.await.unwrap().expect("the slow client was closed");
    assert!(
        slow_closed >= Duration::from_millis(250) && slow_closed < Duration::from_millis(1500),
        "frame timeout 300 ms: closed after {slow_closed:?}"
    );
    let idle_closed = t_idle.await.unwrap().expect("the idle client was closed");
    assert!(
        idle_closed >= Duration::from_millis(900) && idle_closed < Duration::from_millis(3000),
        "idle timeout 1 s: closed after {idle_closed:?}"
    );
    assert_eq!(gw.count(ServerCounter::IdleClosed), 2);
    // Once silent, the poller goes the same way.
    assert!(poller.closed_within(Duration::from_secs(5)).await.is_some());
    let t = last.elapsed();
    assert!(
        t >= Duration::from_millis(900),
        "closed {t:?} after its last request"
    );
    assert_eq!(gw.count(ServerCounter::IdleClosed), 3);
}

#[tokio::test]
async fn an_mbap_length_of_65535_closes_the_connection_at_once() {
    let gw = start(ListenerConfig {
        frame_timeout: Duration::from_secs(10),
        ..ListenerConfig::default()
    })
    .await;
    let src = Ipv4Addr::LOCALHOST;
    let mut good = Client::from(src, gw.addr).await;
    for (header, what) in [
        ([0u8, 1, 0, 0, 0xFF, 0xFF, 1], "length 65535"),
        ([0, 1, 0, 0, 0, 255, 1], "length 255 (an ADU of 261 bytes)"),
        ([0, 1, 0, 0, 0, 1, 1], "length 1 (no function code)"),
        ([0, 1, 0, 0, 0, 0, 1], "length 0"),
        ([0, 1, 0, 1, 0, 6, 1], "protocol identifier 1"),
    ] {
        let mut bad = connect_from(src, gw.addr).await;
        bad.write_all(&header).await.unwrap();
        bad.write_all(&[3, 0, 0, 0, 1]).await.unwrap();
        let t = closed_within(&mut bad, Duration::from_secs(3)).await;
        assert!(
            t.is_some_and(|t| t < Duration::from_millis(500)),
            "{what}: closed after {t:?}"
        );
        assert!(good.read(4, 0, 1).await.is_ok(), "the others go on");
    }
    assert_eq!(gw.count(ServerCounter::BadFrames), 5);
    assert_eq!(gw.count(ServerCounter::IdleClosed), 0);
    // The largest legal frame is served: 123 registers, MBAP length 254.
    let mut pdu = vec![16, 0, 0, 0, 123, 246];
    pdu.extend(std::iter::repeat_n(0u8, 246));
    assert_eq!(
        good.request(&pdu).await,
        Some(vec![0x90, 2]),
        "a legal frame of 260 bytes is answered (02: the range is unmapped)"
    );
}

#[tokio::test]
async fn a_byte_count_that_does_not_match_the_quantity_is_exception_03() {
    let gw = start(ListenerConfig::default()).await;
    let mut c = Client::from(Ipv4Addr::LOCALHOST, gw.addr).await;
    // FC16, 1 register at gateway.watchdog, byte count 4 with 4 bytes of data.
    assert_eq!(
        c.request(&[16, 0, 0, 0, 1, 4, 0x12, 0x34, 0x56, 0x78])
            .await,
        Some(vec![0x90, 3])
    );
    // FC16, 2 registers, byte count 2.
    assert_eq!(
        c.request(&[16, 0, 0, 0, 2, 2, 0x12, 0x34]).await,
        Some(vec![0x90, 3])
    );
    // FC16, byte count 2 for 1 register but 4 bytes follow.
    assert_eq!(
        c.request(&[16, 0, 0, 0, 1, 2, 0x12, 0x34, 0, 0]).await,
        Some(vec![0x90, 3])
    );
    // FC23, 1 register written, byte count 4.
    assert_eq!(
        c.request(&[23, 0, 0, 0, 1, 0, 0, 0, 1, 4, 0xAB, 0xCD, 0, 0])
            .await,
        Some(vec![0x97, 3])
    );
    // FC3 with a byte too many.
    assert_eq!(c.request(&[3, 0, 0, 0, 1, 0]).await, Some(vec![0x83, 3]));
    assert_eq!(gw.image.commands().watchdog, 0, "nothing written");
    // The connection stays open and serves the next request.
    assert_eq!(c.read(3, 0, 1).await, Ok(vec![0]));
    assert_eq!(c.write(0, &[0x1234]).await, Ok(()));
    assert_eq!(gw.image.commands().watchdog, 0x1234);
    assert_eq!(gw.count(ServerCounter::RefusedWrites), 4);
}

#[tokio::test]
async fn refused_writes_are_counted() {
    let gw = start(ListenerConfig::default()).await;
    let mut c = Client::from(Ipv4Addr::LOCALHOST, gw.addr).await;
    let raw = 6_000_000u32; // outside the soft limits
    assert_eq!(
        c.write(102, &[(raw >> 16) as u16, raw as u16]).await,
        Err(3)
    );
    assert_eq!(c.write(103, &[0]).await, Err(2), "half of a 32-bit value");
    assert_eq!(c.write(100, &[1]).await, Err(0x0B), "drive offline");
    assert_eq!(
        c.request(&[6, 0, 100, 0, 0x80]).await,
        Some(vec![0x86, 3]),
        "unknown command bit"
    );
    assert_eq!(
        c.request(&[5, 0, 0, 0xFF, 0]).await,
        Some(vec![0x85, 1]),
        "no coils"
    );
    assert_eq!(c.read(3, 5000, 1).await, Err(2), "a refused read");
    assert_eq!(c.write(0, &[1]).await, Ok(()));
    let n = counters(&mut c).await;
    assert_eq!(n[1], 5, "gateway.refused_writes: the five refused writes");
    assert_eq!(n[0], 0);
}

#[tokio::test]
async fn reserved_slots_go_only_to_their_addresses() {
    let gw = start(ListenerConfig {
        max_connections: 3,
        reserved_for: vec![only(PLC)],
        reserved_connections: 2,
        ..ListenerConfig::default()
    })
    .await;
    let other = Ipv4Addr::new(127, 0, 0, 2);
    let mut a = Client::from(other, gw.addr).await;
    assert!(a.read(4, 0, 1).await.is_ok());
    let mut b = Client::from(other, gw.addr).await;
    assert!(
        b.closed_within(Duration::from_secs(2)).await.is_some(),
        "one unreserved slot"
    );
    drop(a);
    tokio::time::sleep(Duration::from_millis(100)).await;
    // A reserved address may take every slot, the unreserved one too.
    let mut plc = Vec::new();
    for _ in 0..3 {
        let mut c = Client::from(PLC, gw.addr).await;
        assert!(c.read(4, 0, 1).await.is_ok());
        plc.push(c);
    }
    let mut fourth = Client::from(PLC, gw.addr).await;
    assert!(fourth.closed_within(Duration::from_secs(2)).await.is_some());
    assert_eq!(counters(&mut plc[0]).await[0], 2);
}

// ---- A real `linegate run` process --------------------------------------------------------

/// `linegate run` with a sim bus; its stderr (JSON lines) collected.
struct Linegate {
    process: Collected,
    addr: SocketAddr,
    dir: std::path::PathBuf,
}

impl Linegate {
    fn start(tag: &str, modbus: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("linegate-avail-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("gateway.toml");
        std::fs::write(
            &path,
            format!(
                "[gateway]\nstatus_interval_s = 0\n[modbus]\nlisten = \"127.0.0.1:0\"\n{modbus}\n\
                 [[bus]]\nname = \"line\"\nkind = \"sim\"\n[[bus.axis]]\nname = \"knife\"\nnode_id = 1\n"
            ),
        )
        .unwrap();
        let process = Collected::spawn(run_json(&path));
        let addr = process.address("modbus: listening on ", Duration::from_secs(20));
        Self { process, addr, dir }
    }

    fn output(&self) -> Vec<String> {
        self.process.output()
    }

    /// The first line containing every one of `needles`.
    fn wait_for(&self, needles: &[&str], limit: Duration) -> String {
        self.process.wait_for(needles, limit)
    }

    fn lines_with(&self, needles: &[&str]) -> Vec<String> {
        self.process.lines_with(needles)
    }
}

impl Drop for Linegate {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Sets the soft RLIMIT_NOFILE of process `pid`; returns the limit it had.
#[allow(unsafe_code)]
fn set_nofile(pid: u32, soft: libc::rlim_t) -> libc::rlim_t {
    let mut old = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `old` is a valid rlimit to write to; the new limit is read only.
    let r = unsafe {
        libc::prlimit(
            pid as libc::pid_t,
            libc::RLIMIT_NOFILE,
            std::ptr::null(),
            &mut old,
        )
    };
    assert_eq!(r, 0, "prlimit read: {}", std::io::Error::last_os_error());
    let new = libc::rlimit {
        rlim_cur: soft,
        rlim_max: old.rlim_max,
    };
    // SAFETY: as above.
    let r = unsafe {
        libc::prlimit(
            pid as libc::pid_t,
            libc::RLIMIT_NOFILE,
            &new,
            std::ptr::null_mut(),
        )
    };
    assert_eq!(r, 0, "prlimit set: {}", std::io::Error::last_os_error());
    old.rlim_cur
}

/// The lowest file descriptor number `pid` does not use: the next one it would get. With
/// RLIMIT_NOFILE at that number, it can open none (descriptors inherited high up, such as
/// cargo's jobserver pipe, do not matter).
fn lowest_free_fd(pid: u32) -> libc::rlim_t {
    let used: std::collections::HashSet<libc::rlim_t> =
        std::fs::read_dir(format!("/proc/{pid}/fd"))
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
            .collect();
    (0..).find(|n| !used.contains(n)).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_listener_survives_accept_failing_for_lack_of_file_descriptors() {
    let gw = Linegate::start("emfile", "max_connections = 256");
    let pid = gw.process.child.id();
    let mut first = Client::from(Ipv4Addr::LOCALHOST, gw.addr).await;
    assert!(first.read(4, 0, 1).await.is_ok());
    // No descriptor left: the next connection completes its handshake in the kernel's
    // backlog, but accept() fails with EMFILE.
    let before = set_nofile(pid, lowest_free_fd(pid));
    let mut waiting = Client::from(Ipv4Addr::LOCALHOST, gw.addr).await;
    assert!(
        waiting
            .request_within(&[4, 0, 0, 0, 1], Duration::from_millis(500))
            .await
            .is_none(),
        "accept() did not fail"
    );
    gw.wait_for(&["accept() failed", "file"], Duration::from_secs(5));
    tokio::time::sleep(Duration::from_millis(1500)).await; // failing for a while
    set_nofile(pid, before);
    // The connection that waited in the backlog is served, and new ones are.
    let mut resp = [0u8; 11];
    let got =
        tokio::time::timeout(Duration::from_secs(5), waiting.stream.read_exact(&mut resp)).await;
    assert!(
        matches!(got, Ok(Ok(_))),
        "the waiting connection was not served: {got:?}\n{}",
        gw.output().join("\n")
    );
    let mut fresh = Client::from(Ipv4Addr::LOCALHOST, gw.addr).await;
    let n = counters(&mut fresh).await;
    assert!(n[4] >= 1, "gateway.accept_errors: {n:?}");
    gw.wait_for(&["accept() works again"], Duration::from_secs(5));
    assert!(
        first.read(4, 0, 1).await.is_ok(),
        "the first client was not disturbed"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_connections_and_writes_are_logged_with_the_peer_rate_limited() {
    let gw = Linegate::start("refusals", "max_connections = 1");
    let mut holder = Client::from(Ipv4Addr::LOCALHOST, gw.addr).await;
    assert!(holder.read(4, 0, 1).await.is_ok());
    let pest = Ipv4Addr::new(127, 0, 0, 9);
    for _ in 0..200 {
        let mut c = connect_from(pest, gw.addr).await;
        closed_within(&mut c, Duration::from_secs(2))
            .await
            .expect("refused");
    }
    for _ in 0..50 {
        assert_eq!(holder.write(102, &[0x7FFF, 0xFFFF]).await, Err(3));
    }
    let n = counters(&mut holder).await;
    assert_eq!((n[0], n[1]), (200, 50), "refused connections and writes");
    gw.wait_for(&["write refused", "127.0.0.1:"], Duration::from_secs(2));
    let refused = gw.lines_with(&["connection refused", "127.0.0.9:"]);
    assert_eq!(refused.len(), 1, "one line in the window: {refused:#?}");
    let writes = gw.lines_with(&["write refused"]);
    assert_eq!(writes.len(), 1, "{writes:#?}");
    assert!(writes[0].contains("exception 03"), "{}", writes[0]);
    assert!(gw.lines_with(&["client connected", "127.0.0.1:"]).len() == 1);
    // The lines held back are reported once their window is over (by the sweep that comes
    // every 10 s: at most 20 s after the window's first line).
    gw.wait_for(
        &["199 more 'connection refused' lines from 127.0.0.9"],
        Duration::from_secs(25),
    );
    gw.wait_for(&["49 more 'write refused' lines"], Duration::from_secs(25));
    let all: usize = gw.output().iter().map(|l| l.len() + 1).sum();
    assert!(all < 8000, "{all} bytes of log");
}
