//! Rate limiting of the Modbus server's per-peer log lines: at most one line per peer address
//! and kind in a window ([`WINDOW`]); the lines held back are counted and reported when the
//! window is over ("N more suppressed"), either with the peer's next line of that kind or by
//! [`LogLimiter::sweep`]. A client that reconnects, or is refused, thousands of times a second
//! writes a few lines every window, not megabytes.
use std::collections::HashMap;
use std::net::{IpAddr, Ipv4Addr};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The window of the rate limit.
pub const WINDOW: Duration = Duration::from_secs(10);
/// Peers tracked at once; beyond them every new peer shares one entry (address 0.0.0.0).
pub const MAX_PEERS: usize = 1024;

/// The kinds of per-peer line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kind {
    Connected,
    Closed,
    RefusedConnection,
    RefusedWrite,
    /// A TLS connection refused at the handshake or for its certificate's role.
    RefusedTls,
    /// A write refused for the role's rights.
    Unauthorized,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Connected => "connected",
            Kind::Closed => "connection closed",
            Kind::RefusedConnection => "connection refused",
            Kind::RefusedWrite => "write refused",
            Kind::RefusedTls => "TLS connection refused",
            Kind::Unauthorized => "write refused for the role",
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    start: Instant,
    suppressed: u64,
}

/// The limiter; shared by a listener and its connections.
#[derive(Debug)]
pub struct LogLimiter {
    window: Duration,
    max_peers: usize,
    entries: Mutex<HashMap<(IpAddr, Kind), Entry>>,
}

impl Default for LogLimiter {
    fn default() -> Self {
        Self::new(WINDOW, MAX_PEERS)
    }
}

impl LogLimiter {
    pub fn new(window: Duration, max_peers: usize) -> Self {
        Self {
            window,
            max_peers,
            entries: Mutex::new(HashMap::new()),
        }
    }

    /// Whether to write a line of `kind` for `peer` now: `Some(n)` to write it, `n` being the
    /// lines of that kind and peer held back in the window before; `None` to hold it back.
    pub fn check(&self, peer: IpAddr, kind: Kind, now: Instant) -> Option<u64> {
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        let key = if entries.len() >= self.max_peers && !entries.contains_key(&(peer, kind)) {
            (IpAddr::V4(Ipv4Addr::UNSPECIFIED), kind)
        } else {
            (peer, kind)
        };
        match entries.get_mut(&key) {
            Some(e) if now.saturating_duration_since(e.start) < self.window => {
                e.suppressed += 1;
                None
            }
            Some(e) => {
                let held = e.suppressed;
                *e = Entry {
                    start: now,
                    suppressed: 0,
                };
                Some(held)
            }
            None => {
                entries.insert(
                    key,
                    Entry {
                        start: now,
                        suppressed: 0,
                    },
                );
                Some(0)
            }
        }
    }

    /// Ends the windows that are over: forgets them, and returns those that held lines back
    /// (peer, kind, lines held back), for a summary line each.
    pub fn sweep(&self, now: Instant) -> Vec<(IpAddr, Kind, u64)> {
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        let mut held = Vec::new();
        entries.retain(|(peer, kind), e| {
            let over = now.saturating_duration_since(e.start) >= self.window;
            if over && e.suppressed > 0 {
                held.push((*peer, *kind, e.suppressed));
            }
            !over
        });
        held
    }

    /// Peers and kinds tracked now.
    pub fn len(&self) -> usize {
        self.entries.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(last: u8) -> IpAddr {
        IpAddr::V4(Ipv4Addr::new(10, 0, 0, last))
    }

    #[test]
    fn one_line_per_peer_and_kind_per_window() {
        let l = LogLimiter::new(Duration::from_secs(10), 16);
        let t0 = Instant::now();
        let at = |ms| t0 + Duration::from_millis(ms);
        assert_eq!(l.check(ip(1), Kind::RefusedConnection, at(0)), Some(0));
        for k in 1..=99 {
            assert_eq!(l.check(ip(1), Kind::RefusedConnection, at(k * 10)), None);
        }
        // Another kind, another peer: their own windows.
        assert_eq!(l.check(ip(1), Kind::RefusedWrite, at(500)), Some(0));
        assert_eq!(l.check(ip(2), Kind::RefusedConnection, at(500)), Some(0));
        // The next window's first line carries the count held back.
        assert_eq!(
            l.check(ip(1), Kind::RefusedConnection, at(10_000)),
            Some(99)
        );
        assert_eq!(l.check(ip(1), Kind::RefusedConnection, at(10_001)), None);
    }

    #[test]
    fn sweep_reports_and_forgets_windows_that_are_over() {
        let l = LogLimiter::new(Duration::from_secs(10), 16);
        let t0 = Instant::now();
        let at = |s| t0 + Duration::from_secs(s);
        l.check(ip(1), Kind::Closed, at(0));
        l.check(ip(1), Kind::Closed, at(1));
        l.check(ip(1), Kind::Closed, at(2));
        l.check(ip(2), Kind::Closed, at(0));
        l.check(ip(3), Kind::Closed, at(5));
        assert!(l.sweep(at(9)).is_empty());
        assert_eq!(l.len(), 3);
        assert_eq!(l.sweep(at(10)), vec![(ip(1), Kind::Closed, 2)]);
        assert_eq!(l.len(), 1, "ip 3's window is still open");
        assert_eq!(l.check(ip(1), Kind::Closed, at(11)), Some(0));
    }

    #[test]
    fn many_peers_share_one_entry_beyond_the_bound() {
        let l = LogLimiter::new(Duration::from_secs(10), 4);
        let t0 = Instant::now();
        for k in 0..4 {
            assert_eq!(l.check(ip(k), Kind::RefusedConnection, t0), Some(0));
        }
        // The fifth peer takes the shared entry, the sixth finds it taken.
        assert_eq!(l.check(ip(4), Kind::RefusedConnection, t0), Some(0));
        assert_eq!(l.check(ip(5), Kind::RefusedConnection, t0), None);
        assert_eq!(l.len(), 5);
        for k in 6..200 {
            l.check(ip(k), Kind::RefusedConnection, t0);
        }
        assert_eq!(l.len(), 5, "bounded");
    }
}
