//! The service's log (`linegate run`): tracing events to stderr through a bounded queue that
//! never makes a thread wait.
//!
//! Each event is formatted on the thread that logs it and handed to a writer thread through a
//! queue of [`QUEUE_LINES`] lines. When the queue is full (stderr goes to a pipe or a terminal
//! that is not read fast enough, or not at all) the line is dropped and counted: the bus threads
//! and the tokio threads that serve Modbus go on, where a blocking write to a full pipe would
//! stop them (measured: Modbus answered nothing after about 25 s with stderr a pipe nobody
//! read). When the writer has caught up (its queue is empty) it logs a WARN with the number of
//! lines dropped since the last such WARN; [`dropped_lines`] is the total since the start (for
//! the status registers to publish).
//!
//! [`init`] installs the subscriber and returns a [`LogGuard`]: keep it until the process
//! exits; dropping it (or [`LogGuard::finish`]) writes out what is queued, waiting at most
//! [`FLUSH_TIMEOUT`] (a writer stuck on a full pipe would otherwise hold the exit).
//!
//! For journald: colours only on a terminal, and when stderr is the journal's stream (systemd
//! says which in `JOURNAL_STREAM`, systemd.exec(5); see [`stderr_is_journal`]) each line
//! starts with its syslog priority as sd-daemon(3) prefixes it (`<3>` ERROR, `<4>` WARN, `<6>`
//! INFO, `<7>` DEBUG and TRACE), which journald takes off and keeps as the entry's PRIORITY
//! (`journalctl -p warning` then shows the WARN and ERROR lines only).
use std::io::Write;
use std::os::fd::AsFd as _;
use std::os::unix::fs::MetadataExt as _;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TryRecvError};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use crate::cli::LogFormat;

/// Lines the queue holds (a few MB at most).
pub const QUEUE_LINES: usize = 8192;

/// Longest wait at exit for the queued lines to be written.
pub const FLUSH_TIMEOUT: Duration = Duration::from_secs(1);

/// The writer of the installed subscriber, for [`dropped_lines`].
static INSTALLED: OnceLock<Arc<Shared>> = OnceLock::new();

/// Log lines dropped since the start because the log's queue was full (or stderr failed), as
/// far as the installed log knows; 0 when none is installed.
pub fn dropped_lines() -> u64 {
    INSTALLED
        .get()
        .map_or(0, |s| s.dropped.load(Ordering::Relaxed))
}

/// What the logging threads and the writer thread share.
#[derive(Debug)]
struct Shared {
    tx: SyncSender<Vec<u8>>,
    dropped: AtomicU64,
    /// Set by [`LogGuard::finish`]: write out what is queued, then stop.
    stopping: AtomicBool,
    /// A line the writer writes last, after the queue (the error of a failed run).
    last_line: Mutex<Option<String>>,
}

/// The writer the subscriber formats into: each `write` is one event, queued or dropped.
#[derive(Debug, Clone)]
pub struct NonBlocking {
    shared: Arc<Shared>,
    /// JSON lines: fields put first in every line (`{"gateway":..,"host":..,`), see
    /// [`NonBlocking::with_json_fields`].
    prefix: Option<Arc<[u8]>>,
    /// Whether lines start with their syslog priority ([`NonBlocking::with_priorities`]).
    priorities: bool,
    /// The priority of the event this writer was made for ([`MakeWriter::make_writer_for`]).
    ///
    /// [`MakeWriter::make_writer_for`]: tracing_subscriber::fmt::MakeWriter::make_writer_for
    level: Option<tracing::Level>,
}

/// The syslog priority (RFC 5424, as sd-daemon(3)'s `SD_ERR`...) journald gives a line of
/// `level`: ERROR 3 (err), WARN 4 (warning), INFO 6 (info), DEBUG and TRACE 7 (debug).
pub fn syslog_priority(level: tracing::Level) -> u8 {
    match level {
        tracing::Level::ERROR => 3,
        tracing::Level::WARN => 4,
        tracing::Level::INFO => 6,
        _ => 7,
    }
}

/// `JOURNAL_STREAM`'s `DEVICE:INODE` (both decimal), as systemd.exec(5) sets it.
pub fn parse_journal_stream(value: &str) -> Option<(u64, u64)> {
    let (dev, ino) = value.trim().split_once(':')?;
    Some((dev.parse().ok()?, ino.parse().ok()?))
}

/// Whether stderr is the stream systemd connected to the journal: `JOURNAL_STREAM` names its
/// device and inode, and stderr's are those (systemd.exec(5): a process whose stderr was
/// redirected elsewhere, `2>file` in the unit's command, inherits the variable but not the
/// stream, and must not prefix).
pub fn stderr_is_journal() -> bool {
    let Some((dev, ino)) = std::env::var("JOURNAL_STREAM")
        .ok()
        .and_then(|v| parse_journal_stream(&v))
    else {
        return false;
    };
    let Ok(fd) = std::io::stderr().as_fd().try_clone_to_owned() else {
        return false;
    };
    std::fs::File::from(fd)
        .metadata()
        .is_ok_and(|m| (m.dev(), m.ino()) == (dev, ino))
}

impl NonBlocking {
    /// Every line that is a JSON object gets these string fields first: the gateway's name and
    /// host on every line, so a log collector can tell lines of several gateways apart.
    pub fn with_json_fields(mut self, fields: &[(&str, &str)]) -> Self {
        let mut p = String::from("{");
        for (k, v) in fields {
            let q = |x: &str| serde_json::Value::from(x).to_string();
            p.push_str(&format!("{}:{},", q(k), q(v)));
        }
        self.prefix = Some(p.into_bytes().into());
        self
    }

    /// Every event's line starts with its syslog priority, `<3>` to `<7>` ([`syslog_priority`]),
    /// for journald.
    pub fn with_priorities(mut self) -> Self {
        self.priorities = true;
        self
    }

    /// Lines dropped so far by this writer.
    pub fn dropped_lines(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }
}

impl Write for NonBlocking {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let mut line = match (self.priorities, self.level) {
            (true, Some(level)) => format!("<{}>", syslog_priority(level)).into_bytes(),
            _ => Vec::with_capacity(buf.len()),
        };
        match (&self.prefix, buf.split_first()) {
            (Some(p), Some((b'{', rest))) => {
                line.extend_from_slice(p);
                line.extend_from_slice(rest);
            }
            _ => line.extend_from_slice(buf),
        }
        if self.shared.tx.try_send(line).is_err() {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for NonBlocking {
    type Writer = NonBlocking;

    fn make_writer(&'a self) -> Self::Writer {
        self.clone()
    }

    fn make_writer_for(&'a self, meta: &tracing::Metadata<'_>) -> Self::Writer {
        NonBlocking {
            level: Some(*meta.level()),
            ..self.clone()
        }
    }
}

/// Keeps the writer thread; see [`LogGuard::finish`].
#[derive(Debug)]
pub struct LogGuard {
    shared: Arc<Shared>,
    done: Option<Receiver<()>>,
    /// The last line gets the ERROR priority, `<3>` (see [`NonBlocking::with_priorities`]).
    priorities: bool,
}

impl LogGuard {
    /// Writes what is queued, then `last_line` (if any: the error of a failed run, which must
    /// come after the log lines), waiting at most [`FLUSH_TIMEOUT`]; then stops the writer.
    pub fn finish(mut self, last_line: Option<String>) {
        let last_line = match last_line {
            Some(l) if self.priorities => {
                Some(format!("<{}>{l}", syslog_priority(tracing::Level::ERROR)))
            }
            l => l,
        };
        *self
            .shared
            .last_line
            .lock()
            .unwrap_or_else(|e| e.into_inner()) = last_line;
        self.stop();
    }

    fn stop(&mut self) {
        let Some(done) = self.done.take() else {
            return;
        };
        self.shared.stopping.store(true, Ordering::SeqCst);
        // Wakes a writer waiting on an empty queue; a full queue needs no waking.
        let _ = self.shared.tx.try_send(Vec::new());
        // Ok (finished), Disconnected (the thread ended) or Timeout (stuck on stderr): go on.
        let _ = done.recv_timeout(FLUSH_TIMEOUT);
    }
}

impl Drop for LogGuard {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A non-blocking writer into `out` (written by a thread of its own) holding `capacity` lines.
/// `notify(n)` is called on the writer thread when it has caught up after dropping `n` lines
/// (it may log: its line goes through the queue like any other).
pub fn non_blocking<W: Write + Send + 'static>(
    out: W,
    capacity: usize,
    notify: impl Fn(u64) + Send + 'static,
) -> (NonBlocking, LogGuard) {
    let (tx, rx) = mpsc::sync_channel(capacity);
    let shared = Arc::new(Shared {
        tx,
        dropped: AtomicU64::new(0),
        stopping: AtomicBool::new(false),
        last_line: Mutex::new(None),
    });
    let (done_tx, done_rx) = mpsc::channel();
    let worker = shared.clone();
    let spawned = std::thread::Builder::new()
        .name("log-writer".into())
        .spawn(move || {
            write_lines(rx, out, &worker, notify);
            let _ = done_tx.send(());
        });
    if spawned.is_err() {
        // No thread: every line is dropped (and counted) rather than blocking anyone.
        shared.stopping.store(true, Ordering::SeqCst);
    }
    (
        NonBlocking {
            shared: shared.clone(),
            prefix: None,
            priorities: false,
            level: None,
        },
        LogGuard {
            shared,
            done: Some(done_rx),
            priorities: false,
        },
    )
}

/// The writer thread: lines in queue order; a drop report when the queue is empty.
fn write_lines<W: Write>(rx: Receiver<Vec<u8>>, mut out: W, shared: &Shared, notify: impl Fn(u64)) {
    let mut reported = 0u64;
    // Whether the last write succeeded: a failing stderr gets no drop reports (each would fail
    // and count again).
    let mut healthy = true;
    loop {
        match rx.try_recv() {
            Ok(line) => {
                if line.is_empty() {
                    continue;
                }
                healthy = out.write_all(&line).is_ok();
                if !healthy {
                    shared.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            Err(TryRecvError::Empty) => {
                let _ = out.flush();
                let dropped = shared.dropped.load(Ordering::Relaxed);
                if dropped > reported && healthy {
                    notify(dropped - reported);
                    reported = dropped;
                    continue;
                }
                if shared.stopping.load(Ordering::SeqCst) {
                    break;
                }
                // Waits for the next line; the timeout only re-checks `stopping`.
                match rx.recv_timeout(Duration::from_millis(500)) {
                    Ok(line) if !line.is_empty() => {
                        healthy = out.write_all(&line).is_ok();
                        if !healthy {
                            shared.dropped.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Ok(_) | Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            }
            Err(TryRecvError::Disconnected) => break,
        }
    }
    let last = shared
        .last_line
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .take();
    if let Some(line) = last {
        let _ = out.write_all(line.as_bytes());
    }
    let _ = out.flush();
}

/// The queue's length: `LINEGATE_LOG_QUEUE` (lines, 16 to 1 000 000) or [`QUEUE_LINES`]. A
/// longer queue rides out a longer stall of whatever reads stderr, at up to a few hundred
/// bytes of memory per line.
fn queue_lines() -> usize {
    std::env::var("LINEGATE_LOG_QUEUE")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|n| (16..=1_000_000).contains(n))
        .unwrap_or(QUEUE_LINES)
}

/// Installs the log of `linegate run`: `LINEGATE_LOG` as the filter (default `info`), ANSI
/// colours only when stderr is a terminal, human or JSON lines (each with `gateway`, the
/// configured name, and `host`), each with its syslog priority first when stderr is the
/// journal ([`stderr_is_journal`]), through [`non_blocking`].
pub fn init(format: LogFormat, gateway: &str) -> LogGuard {
    let (writer, mut guard) = non_blocking(std::io::stderr(), queue_lines(), |n| {
        tracing::warn!(
            dropped = n,
            "{n} log lines dropped: stderr was not read fast enough"
        )
    });
    let _ = INSTALLED.set(writer.shared.clone());
    let writer = match format {
        LogFormat::Json => writer.with_json_fields(&[("gateway", gateway), ("host", &host_name())]),
        LogFormat::Human => writer,
    };
    let writer = if stderr_is_journal() {
        guard.priorities = true;
        writer.with_priorities()
    } else {
        writer
    };
    let filter = tracing_subscriber::EnvFilter::try_from_env("LINEGATE_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // Colour only on a terminal: a file, a pipe or journald gets plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi)
        .with_writer(writer);
    // A subscriber already installed (not in `linegate run`) keeps its place.
    let _ = match format {
        LogFormat::Human => builder.try_init(),
        LogFormat::Json => builder.json().try_init(),
    };
    guard
}

/// This machine's host name ("" if it has none).
#[allow(unsafe_code)]
pub fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: a valid buffer and its length; the name is NUL-terminated when it fits.
    let r = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if r != 0 {
        return String::new();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Condvar;

    /// Whether the gate is open, and what was written through it.
    type GateState = Mutex<(bool, Vec<u8>)>;

    /// A sink that blocks every write until opened, then collects.
    #[derive(Clone, Default)]
    struct Gate {
        state: Arc<(GateState, Condvar)>,
    }

    impl Gate {
        fn open(&self) {
            self.state.0.lock().unwrap().0 = true;
            self.state.1.notify_all();
        }
        fn text(&self) -> String {
            String::from_utf8(self.state.0.lock().unwrap().1.clone()).unwrap()
        }
    }

    impl Write for Gate {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let (lock, cv) = &*self.state;
            let mut g = cv.wait_while(lock.lock().unwrap(), |s| !s.0).unwrap();
            g.1.extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_stuck_sink_blocks_no_writer_and_the_drops_are_counted_then_reported() {
        let gate = Gate::default();
        let reports = Arc::new(Mutex::new(Vec::new()));
        let r = reports.clone();
        let (mut w, guard) = non_blocking(gate.clone(), 4, move |n| r.lock().unwrap().push(n));
        let t0 = std::time::Instant::now();
        for i in 0..100 {
            w.write_all(format!("line {i}\n").as_bytes()).unwrap();
        }
        assert!(
            t0.elapsed() < Duration::from_millis(500),
            "writes must not wait for the sink: {:?}",
            t0.elapsed()
        );
        // The writer holds one line (blocked in the sink), the queue 4: the rest are dropped.
        let dropped = w.dropped_lines();
        assert!((95..=96).contains(&dropped), "{dropped}");
        gate.open();
        guard.finish(Some("last\n".into()));
        let text = gate.text();
        assert!(text.starts_with("line 0\n"), "{text}");
        assert!(text.ends_with("last\n"), "{text}");
        assert_eq!(reports.lock().unwrap().as_slice(), &[dropped]);
    }

    /// `gateway.log_lines_dropped` reads a writer's count (`linegate run` reads the installed
    /// one's, which is this same counter).
    #[test]
    fn the_register_map_publishes_the_count_of_dropped_lines() {
        use crate::image::{CommandImage, StatusSnapshot};
        use crate::modbus::map::{RegisterMap, Table, LOG_LINES_DROPPED};
        let gate = Gate::default();
        let (mut w, guard) = non_blocking(gate.clone(), 4, |_| {});
        let counter = w.clone();
        let settings = crate::settings::Settings::from_toml_str(
            "[[bus]]\nname = \"line\"\nkind = \"sim\"\n[[bus.axis]]\nname = \"a\"\nnode_id = 1\n",
            "t.toml",
            Some(std::collections::HashMap::new()),
        )
        .unwrap();
        let map = RegisterMap::new(&settings).with_log_dropped(move || counter.dropped_lines());
        let read = || {
            let (s, c) = (StatusSnapshot::default(), CommandImage::default());
            let w = map
                .read(Table::Input, LOG_LINES_DROPPED, 2, &s, &c)
                .unwrap();
            u64::from(w[0]) << 16 | u64::from(w[1])
        };
        assert_eq!(read(), 0);
        for i in 0..50 {
            w.write_all(format!("line {i}\n").as_bytes()).unwrap();
        }
        let dropped = read();
        assert!(dropped >= 45, "{dropped}");
        assert_eq!(dropped, w.dropped_lines());
        gate.open();
        guard.finish(None);
    }

    /// With priorities, each event's line starts with its syslog priority, before the JSON
    /// fields; without, nothing is added. The last line of a failed run is an error.
    #[test]
    fn each_line_starts_with_its_syslog_priority_for_journald() {
        for (priorities, json) in [(true, false), (true, true), (false, false)] {
            let gate = Gate::default();
            gate.open();
            let (w, mut guard) = non_blocking(gate.clone(), 64, |_| {});
            let w = if json {
                w.with_json_fields(&[("gateway", "g")])
            } else {
                w
            };
            let w = if priorities {
                guard.priorities = true;
                w.with_priorities()
            } else {
                w
            };
            let builder = tracing_subscriber::fmt()
                .with_ansi(false)
                .with_max_level(tracing::Level::TRACE)
                .with_writer(w);
            let subscriber: Box<dyn tracing::Subscriber + Send + Sync> = if json {
                Box::new(builder.json().finish())
            } else {
                Box::new(builder.finish())
            };
            tracing::subscriber::with_default(subscriber, || {
                tracing::error!("e");
                tracing::warn!("w");
                tracing::info!("i");
                tracing::debug!("d");
                tracing::trace!("t");
            });
            guard.finish(Some("error: failed\n".into()));
            let text = gate.text();
            let heads: Vec<&str> = text.lines().map(|l| l.get(..3).unwrap_or(l)).collect();
            if priorities {
                assert_eq!(heads, ["<3>", "<4>", "<6>", "<7>", "<7>", "<3>"], "{text}");
                assert!(text.ends_with("<3>error: failed\n"), "{text}");
                if json {
                    assert!(text.starts_with("<3>{\"gateway\":\"g\","), "{text}");
                }
            } else {
                assert!(!text.contains('<'), "{text}");
                assert_eq!(text.lines().count(), 6, "{text}");
            }
        }
    }

    #[test]
    fn journal_stream_is_the_device_and_inode_of_the_stream() {
        assert_eq!(parse_journal_stream("8:12345"), Some((8, 12345)));
        assert_eq!(parse_journal_stream(" 0:1\n"), Some((0, 1)));
        for bad in ["", "8", "8:", ":1", "a:1", "8:-1", "8:1:2"] {
            assert_eq!(parse_journal_stream(bad), None, "{bad:?}");
        }
        let priorities: Vec<u8> = [
            tracing::Level::ERROR,
            tracing::Level::WARN,
            tracing::Level::INFO,
            tracing::Level::DEBUG,
            tracing::Level::TRACE,
        ]
        .map(syslog_priority)
        .to_vec();
        assert_eq!(priorities, [3, 4, 6, 7, 7]);
    }

    #[test]
    fn the_guard_gives_up_on_a_sink_that_never_opens() {
        let gate = Gate::default();
        let (mut w, guard) = non_blocking(gate.clone(), 4, |_| {});
        w.write_all(b"stuck\n").unwrap();
        std::thread::sleep(Duration::from_millis(50));
        let t0 = std::time::Instant::now();
        drop(guard);
        let waited = t0.elapsed();
        assert!(
            waited >= FLUSH_TIMEOUT && waited < FLUSH_TIMEOUT * 3,
            "{waited:?}"
        );
        gate.open();
    }
}
