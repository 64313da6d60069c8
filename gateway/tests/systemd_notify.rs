//! `linegate run` as a `Type=notify` systemd service (issue 19), against a real notification
//! socket: a Unix datagram socket of the test's own, named by `NOTIFY_SOCKET` as systemd does
//! (sd_notify(3)). READY=1 comes after the Modbus listener is bound and the bus is cycling,
//! WATCHDOG=1 comes at half of `WATCHDOG_USEC` while it cycles, STOPPING=1 at the controlled
//! stop on SIGTERM. (That a stalled bus thread stops the pings is the `sd_notify` unit test:
//! stalling one thread of a real process from outside is not possible.)
use std::io::{BufRead, BufReader};
use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const CONFIG: &str = r#"
[gateway]
name = "notify"
status_interval_s = 0

[modbus]
listen = "127.0.0.1:0"

[[bus]]
name = "line"
kind = "sim"
[[bus.axis]]
name = "knife"
node_id = 1
"#;

/// The next datagram, or a panic naming `what` after `limit`.
fn next(rx: &UnixDatagram, what: &str, limit: Duration, log: &Mutex<Vec<String>>) -> String {
    rx.set_read_timeout(Some(limit)).unwrap();
    let mut buf = [0u8; 512];
    match rx.recv(&mut buf) {
        Ok(n) => String::from_utf8_lossy(&buf[..n]).into_owned(),
        Err(e) => panic!(
            "no {what} within {limit:?} ({e}); linegate printed:\n{}",
            log.lock().unwrap().join("\n")
        ),
    }
}

#[test]
fn ready_after_the_listener_watchdog_pings_while_cycling_and_stopping_at_the_stop() {
    let dir = std::env::temp_dir().join(format!("linegate-notify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("gateway.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let socket = dir.join("notify");
    let _ = std::fs::remove_file(&socket);
    let rx = UnixDatagram::bind(&socket).unwrap();

    let bin = std::env::var("LINEGATE_BIN").unwrap_or(env!("CARGO_BIN_EXE_linegate").into());
    let mut child = Command::new(bin)
        .args(["run", "--config"])
        .arg(&config)
        .env("NOTIFY_SOCKET", &socket)
        .env("WATCHDOG_USEC", "400000")
        .env("LINEGATE__GATEWAY__REALTIME_PRIORITY", "0")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start linegate");
    let log = Arc::new(Mutex::new(Vec::new()));
    {
        let (sink, stderr) = (log.clone(), child.stderr.take().unwrap());
        std::thread::spawn(move || {
            for l in BufReader::new(stderr).lines().map_while(Result::ok) {
                sink.lock().unwrap().push(l);
            }
        });
    }

    let ready = next(&rx, "READY=1", Duration::from_secs(30), &log);
    assert!(ready.lines().any(|l| l == "READY=1"), "{ready:?}");
    // The stderr reader may lag the datagram: the listener's line is there once read.
    let t0 = Instant::now();
    while !log
        .lock()
        .unwrap()
        .iter()
        .any(|l| l.contains("modbus: listening on"))
    {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "READY=1 without the listener bound: {:?}",
            log.lock().unwrap()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Pings every 200 ms (half of 400 ms); three in a row, each well within the period.
    for k in 0..3 {
        let m = next(
            &rx,
            &format!("watchdog ping {k}"),
            Duration::from_secs(10),
            &log,
        );
        assert_eq!(m, "WATCHDOG=1");
    }
    // SAFETY: a signal to the child we started.
    #[allow(unsafe_code)]
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let stopping = loop {
        let m = next(&rx, "STOPPING=1", Duration::from_secs(10), &log);
        if m != "WATCHDOG=1" {
            break m;
        }
    };
    assert_eq!(stopping, "STOPPING=1");
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}");
    let _ = std::fs::remove_dir_all(&dir);
}
