//! The log never blocks the service: a real `linegate run` whose stderr is a pipe nobody reads
//! keeps answering Modbus and keeps cycling once the pipe is full; the lines it cannot write are
//! dropped, counted, and reported when stderr is read again.
//!
//! Before the non-blocking log (measured on the code before it): as soon as the pipe was full,
//! the tokio threads blocked writing the status lines and Modbus answered nothing.
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::os::fd::AsRawFd;
use std::process::{Child, ChildStderr, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Six simulated axes, status lines every 0.1 s (the shortest interval).
fn config() -> String {
    let mut c = String::from(
        "[gateway]\nstatus_interval_s = 0.1\n[modbus]\nlisten = \"127.0.0.1:0\"\nmax_connections = 256\n[[bus]]\nname = \"line\"\nkind = \"sim\"\ncycle_us = 4000\n",
    );
    for i in 1..=6 {
        c.push_str(&format!("[[bus.axis]]\nname = \"a{i}\"\nnode_id = {i}\n"));
    }
    c
}

struct Gateway(Child);

impl Drop for Gateway {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Reads input registers `addr..addr + count` (function 04); None when there is no answer
/// within the socket's read timeout.
fn read_input(s: &mut TcpStream, tid: u16, addr: u16, count: u16) -> Option<Vec<u16>> {
    let mut req = Vec::new();
    req.extend_from_slice(&tid.to_be_bytes());
    req.extend_from_slice(&[0, 0, 0, 6, 1, 4]);
    req.extend_from_slice(&addr.to_be_bytes());
    req.extend_from_slice(&count.to_be_bytes());
    s.write_all(&req).ok()?;
    let mut head = [0u8; 9];
    s.read_exact(&mut head).ok()?;
    assert_eq!(&head[0..2], &tid.to_be_bytes(), "transaction id");
    assert_eq!(head[7], 4, "function code (an exception?) {head:?}");
    let mut data = vec![0u8; usize::from(head[8])];
    s.read_exact(&mut data).ok()?;
    Some(
        data.chunks(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect(),
    )
}

fn connect(addr: SocketAddr, timeout: Duration) -> Option<TcpStream> {
    let s = TcpStream::connect_timeout(&addr, timeout).ok()?;
    s.set_read_timeout(Some(timeout)).ok()?;
    s.set_write_timeout(Some(timeout)).ok()?;
    Some(s)
}

/// `gateway.cycle_counter`: input 8, two registers, high word first.
fn cycle_counter(s: &mut TcpStream, tid: u16) -> Option<u32> {
    let r = read_input(s, tid, 8, 2)?;
    Some(u32::from(r[0]) << 16 | u32::from(r[1]))
}

/// `gateway.log_lines_dropped`: input 36, two registers, high word first.
fn log_lines_dropped(s: &mut TcpStream, tid: u16) -> Option<u32> {
    let r = read_input(s, tid, 36, 2)?;
    Some(u32::from(r[0]) << 16 | u32::from(r[1]))
}

/// The count of a "N log lines dropped" line.
fn reported(line: &str) -> u64 {
    line.split(" log lines dropped")
        .next()
        .and_then(|h| h.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count in {line:?}"))
}

/// Bytes waiting in the pipe, and its capacity.
fn pipe_fill(stderr: &ChildStderr) -> (usize, usize) {
    let fd = stderr.as_raw_fd();
    let mut queued: libc::c_int = 0;
    // SAFETY: FIONREAD writes one int; F_GETPIPE_SZ takes no pointer. The fd is ours.
    #[allow(unsafe_code)]
    let (r, cap) = unsafe {
        (
            libc::ioctl(fd, libc::FIONREAD, &mut queued),
            libc::fcntl(fd, libc::F_GETPIPE_SZ),
        )
    };
    assert!(r == 0 && cap > 0, "ioctl/fcntl on the pipe");
    (queued as usize, cap as usize)
}

/// A connection from the loopback address `from` (127.0.0.0/8 is all loopback).
fn connect_from(
    from: std::net::Ipv4Addr,
    addr: SocketAddr,
    timeout: Duration,
) -> Option<TcpStream> {
    use socket2::{Domain, Socket, Type};
    let sock = Socket::new(Domain::IPV4, Type::STREAM, None).ok()?;
    sock.bind(&SocketAddr::from((from, 0)).into()).ok()?;
    sock.connect_timeout(&addr.into(), timeout).ok()?;
    let s: TcpStream = sock.into();
    s.set_read_timeout(Some(timeout)).ok()?;
    s.set_write_timeout(Some(timeout)).ok()?;
    Some(s)
}

/// Opens, uses and closes connections (each logs its connected and closed lines) until
/// `stop`, each from another loopback address: the server logs at most one line of a kind per
/// peer address every 10 s, so the same address would soon log nothing.
fn churn(addr: SocketAddr, stop: Arc<AtomicBool>, k: u64) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let mut n: u64 = k * 1_000_000;
        while !stop.load(Ordering::Relaxed) {
            let from = std::net::Ipv4Addr::new(
                127,
                1 + (n / 62_500 % 200) as u8,
                (n / 250 % 250) as u8,
                1 + (n % 250) as u8,
            );
            if let Some(mut s) = connect_from(from, addr, Duration::from_millis(500)) {
                let _ = read_input(&mut s, 1, 0, 1);
                n += 1;
            }
            // No pause: each source address has its own ports, so TIME_WAIT does not run out.
        }
        n
    })
}

#[test]
fn a_full_stderr_pipe_stops_neither_modbus_nor_the_cycle() {
    let dir = std::env::temp_dir().join(format!("linegate-logpipe-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("gateway.toml");
    std::fs::write(&path, config()).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_linegate"))
        .args([
            "run",
            "--config",
            path.to_str().unwrap(),
            "--duration-s",
            "120",
        ])
        .env("LINEGATE_LOG", "debug")
        // A short queue: the server's own lines are rate-limited per peer (at most 1024 peers
        // a window), so the default 8192 lines would take minutes to overflow.
        .env("LINEGATE_LOG_QUEUE", "64")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start linegate");
    let stderr = child.stderr.take().unwrap();
    let mut gw = Gateway(child);

    // The listening address, from the first lines; then nobody reads stderr.
    let mut reader = BufReader::new(stderr);
    let mut seen = String::new();
    let addr: SocketAddr = loop {
        let mut line = String::new();
        let n = reader.read_line(&mut line).unwrap();
        assert!(n > 0, "linegate ended before listening:\n{seen}");
        seen.push_str(&line);
        if let Some(rest) = line.split("modbus: listening on ").nth(1) {
            break rest.trim().parse().unwrap();
        }
    };

    // 1. Fill the pipe: the status lines and the log lines of many short connections.
    let t0 = Instant::now();
    let stop = Arc::new(AtomicBool::new(false));
    let churners: Vec<_> = (0..2u64).map(|k| churn(addr, stop.clone(), k)).collect();
    loop {
        let (queued, cap) = pipe_fill(reader.get_ref());
        if queued + 4096 >= cap {
            eprintln!(
                "pipe full after {:.1} s ({queued} of {cap} bytes)",
                t0.elapsed().as_secs_f64()
            );
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the pipe did not fill in 60 s ({queued} of {cap} bytes)"
        );
        assert!(gw.0.try_wait().unwrap().is_none(), "linegate exited");
        std::thread::sleep(Duration::from_millis(50));
    }

    // 2. With the pipe full (and the churn going on, so that the gateway keeps logging), a PLC
    // keeps getting answers within 1 s and the cycle keeps counting.
    let mut plc = connect(addr, Duration::from_secs(1)).expect("connect");
    let mut counts = Vec::new();
    let t1 = Instant::now();
    let mut tid = 1u16;
    while t1.elapsed() < Duration::from_secs(6) {
        tid = tid.wrapping_add(1);
        let asked = Instant::now();
        let c = cycle_counter(&mut plc, tid);
        assert!(
            c.is_some(),
            "no Modbus answer within 1 s, {:.1} s after the pipe filled (counts so far {counts:?})",
            t1.elapsed().as_secs_f64()
        );
        assert!(asked.elapsed() < Duration::from_secs(1));
        counts.push(c.unwrap());
        std::thread::sleep(Duration::from_millis(200));
    }
    stop.store(true, Ordering::Relaxed);
    let connections: u64 = churners
        .into_iter()
        .map(|c| c.join().unwrap() % 1_000_000)
        .sum();
    // 6 s at 4 ms: about 1500 cycles; each 200 ms sample at least one cycle on.
    assert!(
        counts.windows(2).all(|w| w[1] > w[0]),
        "the cycle counter stalled: {counts:?}"
    );
    let cycles = counts.last().unwrap() - counts[0];
    assert!(cycles > 500, "{cycles} cycles in 6 s: {counts:?}");
    // The register counts the lines the log has dropped so far.
    tid = tid.wrapping_add(1);
    let dropped_while_full = log_lines_dropped(&mut plc, tid).expect("log_lines_dropped");
    assert!(
        dropped_while_full > 0,
        "no line dropped counted with the pipe full"
    );
    let (queued, cap) = pipe_fill(reader.get_ref());
    assert!(
        queued + 4096 >= cap,
        "the pipe stayed full: {queued} of {cap}"
    );
    eprintln!(
        "{connections} connections, {cycles} cycles in {} samples",
        counts.len()
    );

    // 3. Reading stderr again, the writer catches up and says how many lines it dropped; a
    // SIGTERM still stops the gateway cleanly.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in reader.lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + Duration::from_secs(20);
    let report = loop {
        let line = rx
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .expect("a 'log lines dropped' line within 20 s");
        if line.contains("log lines dropped") {
            break line;
        }
    };
    assert!(report.contains("WARN"), "{report}");
    let dropped = reported(&report);
    eprintln!("{dropped} log lines dropped: {report}");
    assert!(dropped > 0, "{report}");
    // With stderr read, nothing more is dropped: the register settles on the sum of the
    // reports (each counts the lines dropped since the one before), which includes the count
    // read while the pipe was full.
    let mut total = dropped;
    let t3 = Instant::now();
    let register = loop {
        while let Ok(line) = rx.try_recv() {
            if line.contains("log lines dropped") {
                total += reported(&line);
            }
        }
        tid = tid.wrapping_add(1);
        let r = u64::from(log_lines_dropped(&mut plc, tid).expect("log_lines_dropped"));
        if r == total {
            break r;
        }
        assert!(
            t3.elapsed() < Duration::from_secs(10),
            "gateway.log_lines_dropped = {r}, the log reported {total} dropped"
        );
        // Polling pace, not a synchronisation: the loop waits for the register to match.
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        register >= u64::from(dropped_while_full),
        "{register} < {dropped_while_full}"
    );
    eprintln!("gateway.log_lines_dropped = {register}, reported {total}");
    // SAFETY: kill(2) on our own child.
    #[allow(unsafe_code)]
    let r = unsafe { libc::kill(gw.0.id() as libc::pid_t, libc::SIGTERM) };
    assert_eq!(r, 0);
    let t2 = Instant::now();
    let status = loop {
        if let Some(s) = gw.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            t2.elapsed() < Duration::from_secs(20),
            "no exit after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status:?}");
    // Until stderr closes: the lines written at exit.
    let rest: Vec<String> = rx.iter().collect();
    assert!(
        rest.iter()
            .any(|l| l.contains("bus stopped, drives disabled")),
        "the last lines are written at exit:\n{}",
        rest.join("\n")
    );
    let _ = std::fs::remove_dir_all(&dir);
}
