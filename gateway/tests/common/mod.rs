//! Helpers shared by the gateway's integration tests (each test file that needs them has
//! `mod common;`).
#![allow(dead_code)]

/// Modbus PDUs built and checked by hand, from the specification's layout, for the raw clients
/// of the server tests (not tokio-modbus' codec: the tests judge the server with it).
pub mod pdu {
    /// Read registers: function `fc` (3 holding, 4 input), `qty` from `addr`.
    pub fn read(fc: u8, addr: u16, qty: u16) -> Vec<u8> {
        let mut pdu = vec![fc];
        pdu.extend_from_slice(&addr.to_be_bytes());
        pdu.extend_from_slice(&qty.to_be_bytes());
        pdu
    }

    /// The words of a read's response, or its exception code.
    pub fn read_response(fc: u8, resp: &[u8]) -> Result<Vec<u16>, u8> {
        if resp[0] == fc | 0x80 {
            return Err(resp[1]);
        }
        assert_eq!(resp[0], fc);
        Ok(resp[2..]
            .chunks(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect())
    }

    /// Write multiple registers (function 16) from `addr`.
    pub fn write(addr: u16, words: &[u16]) -> Vec<u8> {
        let mut pdu = vec![16];
        pdu.extend_from_slice(&addr.to_be_bytes());
        pdu.extend_from_slice(&(words.len() as u16).to_be_bytes());
        pdu.push((words.len() * 2) as u8);
        for w in words {
            pdu.extend_from_slice(&w.to_be_bytes());
        }
        pdu
    }

    /// Ok if the response to the write `pdu` echoes its address and count, else its exception.
    pub fn write_response(pdu: &[u8], resp: &[u8]) -> Result<(), u8> {
        if resp[0] == 0x90 {
            return Err(resp[1]);
        }
        assert_eq!(&resp[..5], &pdu[..5]);
        Ok(())
    }
}

/// A `linegate run` of the tests, its stderr lines collected on a thread.
pub mod gateway {
    use std::io::{BufRead, BufReader};
    use std::net::SocketAddr;
    use std::path::Path;
    use std::process::{Child, Command, Stdio};
    use std::sync::mpsc::Receiver;
    use std::sync::{Arc, Mutex};
    use std::time::{Duration, Instant};

    /// The process, its stderr lines as they come, and those seen so far.
    pub struct Running {
        pub child: Child,
        pub lines: Receiver<String>,
        pub log: String,
    }

    impl Running {
        /// `linegate run --config <config> --log-format json --duration-s <secs>`.
        pub fn start(config: &Path, secs: u32) -> Self {
            let mut child = Command::new(env!("CARGO_BIN_EXE_linegate"))
                .args(["run", "--config"])
                .arg(config)
                .args(["--log-format", "json", "--duration-s", &secs.to_string()])
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            let (tx, lines) = std::sync::mpsc::channel();
            let stderr = child.stderr.take().unwrap();
            std::thread::spawn(move || {
                for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
            Self {
                child,
                lines,
                log: String::new(),
            }
        }

        /// Waits for a line containing `what`, within `limit`; fails with the log if the
        /// process ends first or the time runs out.
        pub fn wait_for(&mut self, what: &str, limit: Duration) {
            let t0 = Instant::now();
            while t0.elapsed() < limit {
                if let Ok(Some(status)) = self.child.try_wait() {
                    std::thread::sleep(Duration::from_millis(100));
                    self.take_lines();
                    panic!("linegate ended ({status}) before {what:?}:\n{}", self.log);
                }
                if let Ok(line) = self.lines.recv_timeout(Duration::from_millis(100)) {
                    self.log.push_str(&line);
                    self.log.push('\n');
                    if line.contains(what) {
                        return;
                    }
                }
            }
            panic!("no {what:?} within {limit:?}:\n{}", self.log);
        }

        /// Adds the lines that came since to the log.
        pub fn take_lines(&mut self) {
            while let Ok(line) = self.lines.try_recv() {
                self.log.push_str(&line);
                self.log.push('\n');
            }
        }

        /// The address logged after `prefix` (`"modbus: listening on 127.0.0.1:40123"`).
        pub fn address(&self, prefix: &str) -> String {
            self.log
                .lines()
                .find_map(|l| l.split(prefix).nth(1))
                .and_then(|rest| rest.split('"').next())
                .unwrap_or_else(|| panic!("no {prefix:?} in\n{}", self.log))
                .to_string()
        }
    }

    impl Drop for Running {
        fn drop(&mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }

    /// A tool's path from the environment variable `var`, or a failure naming the script that
    /// provides it (`scripts/test` sets them all): the tests that need one never skip.
    pub fn tool(var: &str, script: &str) -> String {
        match std::env::var(var) {
            Ok(p) if !p.is_empty() => p,
            _ => panic!(
                "{var} is not set: run `export {var}=$({script})` first (scripts/test does), or run scripts/test"
            ),
        }
    }

    /// `linegate run --log-format json --config <config>` (the binary of `LINEGATE_BIN` if set,
    /// else this build's), stdout to null, for [`Collected::spawn`].
    pub fn run_json(config: &Path) -> Command {
        let bin = std::env::var("LINEGATE_BIN").unwrap_or(env!("CARGO_BIN_EXE_linegate").into());
        let mut cmd = Command::new(bin);
        cmd.args(["run", "--log-format", "json", "--config"])
            .arg(config)
            .stdout(Stdio::null());
        cmd
    }

    /// A process whose stderr lines are collected as they come, by a thread of their own, so
    /// that any `&self` can read them (the tests that poll the log while they talk to the
    /// process); killed and reaped when dropped.
    pub struct Collected {
        pub child: Child,
        lines: Arc<Mutex<Vec<String>>>,
    }

    impl Collected {
        /// Spawns `cmd` with its stderr piped to the collector.
        pub fn spawn(mut cmd: Command) -> Self {
            let mut child = cmd
                .stderr(Stdio::piped())
                .spawn()
                .expect("start the process");
            let lines = Arc::new(Mutex::new(Vec::new()));
            let sink = lines.clone();
            let stderr = child.stderr.take().unwrap();
            std::thread::spawn(move || {
                for l in BufReader::new(stderr).lines().map_while(Result::ok) {
                    sink.lock().unwrap().push(l);
                }
            });
            Self { child, lines }
        }

        /// Every line so far.
        pub fn output(&self) -> Vec<String> {
            self.lines.lock().unwrap().clone()
        }

        /// The lines so far that contain every one of `needles`.
        pub fn lines_with(&self, needles: &[&str]) -> Vec<String> {
            self.output()
                .into_iter()
                .filter(|l| needles.iter().all(|n| l.contains(n)))
                .collect()
        }

        /// The first line that contains every one of `needles`, waiting up to `limit`; fails
        /// with the whole output if none comes.
        pub fn wait_for(&self, needles: &[&str], limit: Duration) -> String {
            let t0 = Instant::now();
            loop {
                if let Some(l) = self.lines_with(needles).into_iter().next() {
                    return l;
                }
                assert!(
                    t0.elapsed() < limit,
                    "no line with {needles:?} within {limit:?}; the process printed:\n{}",
                    self.output().join("\n")
                );
                std::thread::sleep(Duration::from_millis(20));
            }
        }

        /// The address in the first line announcing `prefix` (up to the next `"` or `/`),
        /// waiting up to `limit`.
        pub fn address(&self, prefix: &str, limit: Duration) -> SocketAddr {
            let line = self.wait_for(&[prefix], limit);
            let rest = line.split(prefix).nth(1).unwrap();
            let text = rest.split(['"', '/']).next().unwrap();
            text.parse()
                .unwrap_or_else(|e| panic!("{text:?} after {prefix:?}: {e}"))
        }
    }

    impl Drop for Collected {
        fn drop(&mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The simulated bus in the test's own thread: a [`BusEngine`] and vcan-sim's drives behind a
/// [`SimTransport`], frames handed across by hand.
///
/// [`BusEngine`]: linegate::engine::BusEngine
/// [`SimTransport`]: linegate::sim_bus::SimTransport
pub mod sim {
    use drives::Instant;
    use linegate::engine::{BusEngine, DriveLink};
    use linegate::pacer::MonoTime;
    use linegate::sim_bus::SimTransport;
    use linegate::transport::CanTransport;

    pub fn now() -> Instant {
        MonoTime::now().to_instant()
    }

    /// The engine's frames to the drives.
    pub fn flush(engine: &mut BusEngine, t: &mut SimTransport) {
        while let Some(f) = engine.poll_transmit() {
            t.send(&f).unwrap();
        }
    }

    /// The drives' frames to the engine.
    pub fn drain(engine: &mut BusEngine, t: &mut SimTransport) {
        while let Some(f) = t.try_recv().unwrap() {
            engine.handle_frame(now(), &f);
        }
    }

    /// [`flush`], then [`drain`].
    pub fn exchange(engine: &mut BusEngine, t: &mut SimTransport) {
        flush(engine, t);
        drain(engine, t);
    }

    /// Starts the engine and waits until every drive is online, in real time (the boot waits
    /// on SDO answers and boot-up messages), at most 10 s.
    pub fn boot(engine: &mut BusEngine, t: &mut SimTransport) {
        engine.start(now());
        let t0 = std::time::Instant::now();
        while engine.links().iter().any(|(_, l)| *l != DriveLink::Online) {
            assert!(t0.elapsed().as_secs() < 10, "boot: {:?}", engine.links());
            drain(engine, t);
            engine.handle_timeout(now());
            flush(engine, t);
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
}
