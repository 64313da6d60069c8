//! The service manager's side of a `Type=notify` unit (sd_notify(3), the protocol without
//! libsystemd): `READY=1` once every bus thread is cycling and the listeners are bound,
//! `WATCHDOG=1` at half of `WatchdogSec` only while every bus thread is still cycling, and
//! `STOPPING=1` at the controlled stop. A stalled bus thread therefore stops the pings and
//! systemd restarts the service (its drives have stopped by then on their own supervision:
//! the gateway's heartbeat and RPDOs come from that same thread).
//!
//! The protocol: one datagram per message, `KEY=VALUE` lines, to the Unix socket named by
//! `$NOTIFY_SOCKET` (a path, or `@name` for the abstract namespace). `$WATCHDOG_USEC` gives
//! the watchdog period, meant for the process `$WATCHDOG_PID` if set.
use std::os::unix::net::UnixDatagram;
use std::time::Duration;

/// Where systemd listens, and its watchdog period if it wants pings.
#[derive(Debug)]
pub struct Notifier {
    socket: UnixDatagram,
    target: Target,
    watchdog: Option<Duration>,
}

#[derive(Debug)]
enum Target {
    Path(std::path::PathBuf),
    Abstract(Vec<u8>),
}

impl Notifier {
    /// From the environment systemd gives a `Type=notify` service; `None` when it gives none
    /// (not started by systemd, or not a notify unit), or the socket cannot be made.
    pub fn from_env() -> Option<Self> {
        let socket = std::env::var_os("NOTIFY_SOCKET")?;
        let watchdog = std::env::var("WATCHDOG_USEC").ok();
        let pid = std::env::var("WATCHDOG_PID").ok();
        Self::new(
            &socket.to_string_lossy(),
            watchdog.as_deref(),
            pid.as_deref(),
        )
    }

    /// From the values of `NOTIFY_SOCKET`, `WATCHDOG_USEC` and `WATCHDOG_PID`.
    pub fn new(
        socket: &str,
        watchdog_usec: Option<&str>,
        watchdog_pid: Option<&str>,
    ) -> Option<Self> {
        let target = match socket.strip_prefix('@') {
            Some(name) => Target::Abstract(name.as_bytes().to_vec()),
            None if socket.starts_with('/') => Target::Path(socket.into()),
            None => return None,
        };
        let for_us = watchdog_pid
            .map(|p| p.trim().parse::<u32>().ok() == Some(std::process::id()))
            .unwrap_or(true);
        let watchdog = watchdog_usec
            .filter(|_| for_us)
            .and_then(|u| u.trim().parse::<u64>().ok())
            .filter(|&u| u > 0)
            .map(Duration::from_micros);
        Some(Self {
            socket: UnixDatagram::unbound().ok()?,
            target,
            watchdog,
        })
    }

    /// The watchdog period systemd asked for (`WatchdogSec`), if any.
    pub fn watchdog(&self) -> Option<Duration> {
        self.watchdog
    }

    /// Sends one message (`READY=1`, `WATCHDOG=1\nSTATUS=...`); errors are the caller's to
    /// log, the service goes on.
    pub fn send(&self, message: &str) -> std::io::Result<()> {
        match &self.target {
            Target::Path(p) => self.socket.send_to(message.as_bytes(), p).map(|_| ()),
            Target::Abstract(name) => {
                use std::os::linux::net::SocketAddrExt;
                let addr = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
                self.socket
                    .send_to_addr(message.as_bytes(), &addr)
                    .map(|_| ())
            }
        }
    }
}

/// Whether every bus thread has cycled since the last look: fed each bus' cycle count (the
/// image's `bus_cycles`, published every cycle).
#[derive(Debug, Default)]
pub struct CyclingCheck {
    last: Vec<u64>,
}

impl CyclingCheck {
    /// True when every count moved since the previous call (and on the first call, when every
    /// bus has run at least one cycle); the buses that did not, otherwise.
    pub fn check(&mut self, counts: &[u64]) -> Result<(), Vec<usize>> {
        let first = self.last.len() != counts.len();
        let stalled: Vec<usize> = counts
            .iter()
            .enumerate()
            .filter(|&(i, &c)| if first { c == 0 } else { c == self.last[i] })
            .map(|(i, _)| i)
            .collect();
        self.last = counts.to_vec();
        if stalled.is_empty() {
            Ok(())
        } else {
            Err(stalled)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bus_whose_count_stops_stops_the_pings_until_it_cycles_again() {
        let mut c = CyclingCheck::default();
        assert_eq!(c.check(&[0, 5]), Err(vec![0]), "bus 0 has not cycled yet");
        assert_eq!(c.check(&[3, 9]), Ok(()));
        assert_eq!(c.check(&[7, 9]), Err(vec![1]), "bus 1 stalled");
        assert_eq!(c.check(&[9, 9]), Err(vec![1]));
        assert_eq!(c.check(&[12, 10]), Ok(()), "cycling again");
    }

    #[test]
    fn the_watchdog_is_ours_only_when_its_pid_is_ours_or_unset() {
        let me = std::process::id().to_string();
        let n = Notifier::new("/run/x", Some("2000000"), Some(&me)).unwrap();
        assert_eq!(n.watchdog(), Some(Duration::from_secs(2)));
        let other = Notifier::new("/run/x", Some("2000000"), Some("1")).unwrap();
        assert_eq!(other.watchdog(), None, "meant for another process");
        let unset = Notifier::new("/run/x", Some("500000"), None).unwrap();
        assert_eq!(unset.watchdog(), Some(Duration::from_millis(500)));
        assert_eq!(
            Notifier::new("/run/x", Some("0"), None).unwrap().watchdog(),
            None
        );
        assert!(
            Notifier::new("relative", None, None).is_none(),
            "not a socket address"
        );
    }

    #[test]
    fn a_message_reaches_a_path_socket_and_an_abstract_one() {
        let dir = std::env::temp_dir().join(format!("linegate-notify-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let path = dir.join("notify");
        let _ = std::fs::remove_file(&path);
        let rx = UnixDatagram::bind(&path).unwrap();
        let n = Notifier::new(path.to_str().unwrap(), None, None).unwrap();
        n.send("READY=1").unwrap();
        let mut buf = [0u8; 64];
        let k = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"READY=1");
        let _ = std::fs::remove_file(&path);

        use std::os::linux::net::SocketAddrExt;
        let name = format!("linegate-notify-test-{}", std::process::id());
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let rx = UnixDatagram::bind_addr(&addr).unwrap();
        let n = Notifier::new(&format!("@{name}"), None, None).unwrap();
        n.send("WATCHDOG=1").unwrap();
        let k = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"WATCHDOG=1");
    }
}
