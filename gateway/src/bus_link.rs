//! The interface of one bus as its runner sees it: a transport that may fail, and the way back.
//!
//! A bus thread never ends on a bus error. A send that finds the transmit queue full (ENOBUFS,
//! EAGAIN) is tried again within the budget the runner gives it (the time left before the
//! frames would be late), then the frame is dropped and counted; a queue that stays full for
//! [`TX_STALL`] means nothing on the bus acknowledges, and the bus is faulted. Any other error
//! (ENETDOWN, ENODEV, ...) and a controller that reports bus-off or error passive fault the bus
//! at once: the transport is closed, the runner takes every node on the bus offline
//! ([`crate::engine::BusEngine::bus_down`]), and the interface is opened again with a backoff
//! from [`REOPEN_FIRST`] to [`REOPEN_MAX`] (a bus that faults again before it was ok, as one
//! whose queue nobody empties does, waits twice as long each time). Once it is open the runner
//! boots the drives again ([`crate::engine::BusEngine::bus_up`]); their faults stay until the
//! PLC resets them.
//!
//! Everything is in [`BusHealth`], which the runner publishes every cycle, and in
//! [`LinkEvent`]s for the log.
use std::collections::VecDeque;
use std::time::Duration;

use drives::CanFrame;

use crate::bus_load::{frame_bits_worst_case, IdKind};
use crate::engine::BusEngine;
use crate::image::{bus_error, bus_state, BusHealth};
use crate::pacer::MonoTime;
use crate::transport::{CanTransport, ControllerState, TransportError, SEND_BATCH};

/// A transmit queue full for this long faults the bus (`bus_error::TX_QUEUE_FULL`).
pub const TX_STALL: Duration = Duration::from_millis(100);
/// The first wait before the interface is opened again after a fault; doubled after every
/// failed attempt up to [`REOPEN_MAX`].
pub const REOPEN_FIRST: Duration = Duration::from_millis(100);
pub const REOPEN_MAX: Duration = Duration::from_secs(5);
/// While the interface stays unusable, a log line every this long (besides the first).
pub const STILL_DOWN_LOG: Duration = Duration::from_secs(60);
/// Retried and dropped sends are summed up in the log at most this often.
pub const TX_TROUBLE_LOG: Duration = Duration::from_secs(1);
/// Pause between two tries of a send that found the queue full.
const TX_RETRY_PAUSE: Duration = Duration::from_micros(20);

/// Opens the bus' interface again (SocketCAN: the same interface name).
pub type Opener = Box<dyn FnMut() -> Result<Box<dyn CanTransport>, TransportError> + Send>;

/// Something the link reports to the log.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkEvent {
    /// The bus is faulted: `code` is a [`bus_error`] value, `error` the cause in words.
    Faulted { code: u16, error: String },
    /// The interface could not be opened again (logged at the first failure, then every
    /// [`STILL_DOWN_LOG`]).
    StillDown { attempts: u64, error: String },
    /// The interface is open again; the drives are being booted.
    Reopened { attempts: u64 },
    /// Every drive has been through its boot again.
    Recovered,
    /// Sends that found the transmit queue full, over the last [`TX_TROUBLE_LOG`] or more.
    TxTrouble { retried: u64, dropped: u64 },
    /// The interface's own timer could not be set up to send the SYNC: the bus thread sends it.
    NoKernelSync { error: String },
    /// No SYNC seen for `cycles` cycles though the kernel should be sending it: set up again.
    SyncSilent { cycles: u64 },
}

/// The bus went down in this call (the runner takes the bus' nodes offline).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BusDown;

/// One bus' interface, its health and its way back after a fault.
pub struct BusLink {
    transport: Option<Box<dyn CanTransport>>,
    opener: Option<Opener>,
    health: BusHealth,
    backoff: Duration,
    next_try: MonoTime,
    /// Since when sends have found the queue full without one getting through.
    stalled_since: Option<MonoTime>,
    /// Attempts since the fault, and when the last "still down" line was logged.
    attempts: u64,
    last_down_log: Option<MonoTime>,
    /// Retried and dropped counts at the last [`LinkEvent::TxTrouble`], and when.
    tx_logged: (u64, u64, MonoTime),
    events: VecDeque<LinkEvent>,
    /// The bus' bit rate (0: unknown, no measured load), and the bits counted at the last
    /// measurement, and when.
    bitrate: u32,
    measured: (u64, MonoTime),
    /// The SYNC frames (in turn) and period to have the interface send by itself, and whether
    /// the open interface does.
    kernel_sync: Option<(Vec<CanFrame>, Duration)>,
    kernel_sync_on: bool,
}

impl std::fmt::Debug for BusLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BusLink")
            .field("up", &self.transport.is_some())
            .field("health", &self.health)
            .finish()
    }
}

impl BusLink {
    /// A link on an open `transport`, reopened with `opener` after a fault (without one, a
    /// faulted bus stays down).
    pub fn new(transport: Box<dyn CanTransport>, opener: Option<Opener>) -> Self {
        Self::with(Some(transport), opener, bus_state::OK)
    }

    /// A link whose interface could not be opened at start (`error`): it is tried with the
    /// same backoff as after a fault, so a CAN adapter plugged in later is picked up.
    pub fn not_opened(opener: Opener, error: &TransportError) -> Self {
        let mut link = Self::with(None, Some(opener), bus_state::NOT_OPENED);
        link.health.last_error = error.bus_error();
        link.health.last_errno = error.errno().unwrap_or(0) as u16;
        link.last_down_log = Some(MonoTime::now());
        link
    }

    fn with(transport: Option<Box<dyn CanTransport>>, opener: Option<Opener>, state: u16) -> Self {
        let now = MonoTime::now();
        Self {
            transport,
            opener,
            health: BusHealth {
                state,
                ..Default::default()
            },
            backoff: REOPEN_FIRST,
            next_try: now.plus(REOPEN_FIRST),
            stalled_since: None,
            attempts: 0,
            last_down_log: None,
            tx_logged: (0, 0, now),
            events: VecDeque::new(),
            bitrate: 0,
            measured: (0, now),
            kernel_sync: None,
            kernel_sync_on: false,
        }
    }

    /// Has the interface send the SYNC `frames` (in turn) every `period` by itself, now and
    /// every time it is opened again (SocketCAN: the kernel's broadcast manager). Where it
    /// cannot, a [`LinkEvent::NoKernelSync`] says so and [`BusLink::kernel_sync`] stays false.
    pub fn with_kernel_sync(mut self, frames: Vec<CanFrame>, period: Duration) -> Self {
        self.kernel_sync = Some((frames, period));
        self.start_kernel_sync();
        self
    }

    /// Whether the interface is open and sending the SYNC by itself: the cycle then follows the
    /// SYNC it sees, and the engine sends none.
    pub fn kernel_sync(&self) -> bool {
        self.kernel_sync_on && self.transport.is_some()
    }

    /// The kernel's arrival time of the frame last received, where the transport knows it.
    pub fn received_at(&self) -> Option<MonoTime> {
        self.transport.as_ref().and_then(|t| t.received_at())
    }

    /// The kernel's SYNC has not been seen for `silent` cycles: sets it up again (and says so
    /// in the log the first time).
    pub fn restart_kernel_sync(&mut self, silent: u64) {
        if silent == crate::cycle_clock::SILENT_RESTART {
            self.events
                .push_back(LinkEvent::SyncSilent { cycles: silent });
        }
        self.start_kernel_sync();
    }

    fn start_kernel_sync(&mut self) {
        self.kernel_sync_on = false;
        let (Some((frames, period)), Some(t)) = (&self.kernel_sync, self.transport.as_mut()) else {
            return;
        };
        match t.start_cyclic(frames, *period) {
            Ok(on) => self.kernel_sync_on = on,
            Err(e) => self.events.push_back(LinkEvent::NoKernelSync {
                error: e.to_string(),
            }),
        }
    }

    /// Measures the bus load against `bitrate` bit/s (see [`BusLink::measure_load`]).
    pub fn with_bitrate(mut self, bitrate: u32) -> Self {
        self.bitrate = bitrate;
        self
    }

    /// The load since the last call, from the frames sent and received: what the gateway sees
    /// is everything on the bus (a babbling node included).
    pub fn measure_load(&mut self, now: MonoTime) {
        let (bits, at) = self.measured;
        let dt = now.since(at).as_secs_f64();
        if self.bitrate > 0 && dt > 0.0 {
            self.health.load_measured =
                (self.health.bits - bits) as f64 / (f64::from(self.bitrate) * dt);
        }
        self.measured = (self.health.bits, now);
    }

    /// Whether the interface is open.
    pub fn is_up(&self) -> bool {
        self.transport.is_some()
    }

    /// The health figures, for the process image.
    pub fn health(&self) -> BusHealth {
        self.health
    }

    /// The next event for the log.
    pub fn poll_event(&mut self) -> Option<LinkEvent> {
        self.events.pop_front()
    }

    /// Sends every frame the engine has queued, in batches of up to [`SEND_BATCH`] in one call
    /// each (one `sendmmsg` on SocketCAN). A full queue is retried until `budget`, then the
    /// frame is dropped (counted); on a bus that is down the frames are discarded.
    pub fn flush(&mut self, engine: &mut BusEngine, budget: MonoTime) -> Result<(), BusDown> {
        if self.transport.is_none() {
            while engine.poll_transmit().is_some() {}
            return Ok(());
        }
        let mut batch = [CanFrame::new(0, &[]).expect("an empty frame"); SEND_BATCH];
        loop {
            let mut n = 0;
            while n < SEND_BATCH {
                let Some(f) = engine.poll_transmit() else {
                    break;
                };
                batch[n] = f;
                n += 1;
            }
            if n == 0 {
                return Ok(());
            }
            self.send_batch(engine, &batch[..n], budget)?;
        }
    }

    /// Sends `frames` (taken off `engine`, whose queue is emptied on a fault), retrying the
    /// first unsent one while the queue is full.
    fn send_batch(
        &mut self,
        engine: &mut BusEngine,
        frames: &[CanFrame],
        budget: MonoTime,
    ) -> Result<(), BusDown> {
        let mut sent = 0;
        let mut retried = false;
        while sent < frames.len() {
            let Some(t) = self.transport.as_mut() else {
                return Ok(());
            };
            match t.send_many(&frames[sent..]) {
                Ok(k) if k > 0 => {
                    self.stalled_since = None;
                    for f in &frames[sent..sent + k] {
                        self.health.bits += wire_bits(f);
                    }
                    self.health.frames_tx += k as u64;
                    sent += k;
                    retried = false;
                }
                Ok(_) => {
                    if self.full_queue(engine, "no frame taken", None, &mut retried, budget)? {
                        sent += 1;
                    }
                }
                Err(e) if e.is_transient() => {
                    let errno = e.errno();
                    if self.full_queue(engine, &e.to_string(), errno, &mut retried, budget)? {
                        sent += 1;
                    }
                }
                Err(e) => {
                    while engine.poll_transmit().is_some() {}
                    return Err(self.fault(e.bus_error(), e.to_string(), e.errno()));
                }
            }
        }
        Ok(())
    }

    /// The transmit queue is full for the next frame: counts the retry, faults the bus after
    /// [`TX_STALL`], and says whether the frame is dropped (its cycle's budget is spent; true)
    /// or is to be tried again after a short pause (false).
    fn full_queue(
        &mut self,
        engine: &mut BusEngine,
        error: &str,
        errno: Option<i32>,
        retried: &mut bool,
        budget: MonoTime,
    ) -> Result<bool, BusDown> {
        let now = MonoTime::now();
        if !*retried {
            *retried = true;
            self.health.tx_retries += 1;
        }
        let since = *self.stalled_since.get_or_insert(now);
        if now.since(since) >= TX_STALL {
            while engine.poll_transmit().is_some() {}
            return Err(self.fault(
                bus_error::TX_QUEUE_FULL,
                format!(
                    "transmit queue full for {} ms ({error}): nothing acknowledges (cable, termination, drives unpowered?)",
                    TX_STALL.as_millis()
                ),
                errno,
            ));
        }
        if now >= budget {
            self.health.tx_dropped += 1;
            *retried = false;
            return Ok(true);
        }
        std::thread::sleep(TX_RETRY_PAUSE);
        Ok(false)
    }

    /// The next frame received before `deadline`; `Ok(None)` at the deadline, or at once on a
    /// bus that is down.
    pub fn recv_until(&mut self, deadline: MonoTime) -> Result<Option<CanFrame>, BusDown> {
        let Some(t) = self.transport.as_mut() else {
            return Ok(None);
        };
        match t.recv_until(deadline) {
            Ok(Some(f)) => {
                self.health.bits += wire_bits(&f);
                self.health.frames_rx += 1;
                Ok(Some(f))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(self.fault(e.bus_error(), e.to_string(), e.errno())),
        }
    }

    /// A received frame if one is waiting.
    pub fn try_recv(&mut self) -> Result<Option<CanFrame>, BusDown> {
        self.recv_until(MonoTime(0))
    }

    /// Once a cycle: the controller's state (bus-off and error passive fault the bus), its
    /// error counters, and the summary of retried sends for the log.
    pub fn check(&mut self, now: MonoTime) -> Result<(), BusDown> {
        let Some(t) = self.transport.as_ref() else {
            return Ok(());
        };
        let c = t.controller();
        self.health.tx_error_counter = c.tx_errors.map_or(0, u16::from);
        self.health.rx_error_counter = c.rx_errors.map_or(0, u16::from);
        let (retried, dropped, at) = self.tx_logged;
        if now.since(at) >= TX_TROUBLE_LOG
            && (self.health.tx_retries, self.health.tx_dropped) != (retried, dropped)
        {
            self.events.push_back(LinkEvent::TxTrouble {
                retried: self.health.tx_retries - retried,
                dropped: self.health.tx_dropped - dropped,
            });
            self.tx_logged = (self.health.tx_retries, self.health.tx_dropped, now);
        }
        // Formatted only for a fault: this runs every cycle, which allocates nothing.
        let counters = || {
            format!(
                "transmit error counter {}, receive {}",
                c.tx_errors.map_or("?".into(), |v| v.to_string()),
                c.rx_errors.map_or("?".into(), |v| v.to_string())
            )
        };
        match c.state {
            ControllerState::BusOff => Err(self.fault(
                bus_error::BUS_OFF,
                format!("the CAN controller is bus-off ({})", counters()),
                None,
            )),
            ControllerState::ErrorPassive => Err(self.fault(
                bus_error::ERROR_PASSIVE,
                format!("the CAN controller is error passive ({})", counters()),
                None,
            )),
            _ => Ok(()),
        }
    }

    /// On a bus that is down, opens the interface again when the backoff has passed; true
    /// when it is open again now (the runner then boots the drives).
    pub fn try_reopen(&mut self, now: MonoTime) -> bool {
        if self.transport.is_some() || now < self.next_try {
            return false;
        }
        let Some(open) = self.opener.as_mut() else {
            return false;
        };
        self.attempts += 1;
        self.health.reopen_attempts += 1;
        match open() {
            Ok(t) => {
                self.transport = Some(t);
                self.stalled_since = None;
                self.health.state = bus_state::RECOVERING;
                self.events.push_back(LinkEvent::Reopened {
                    attempts: self.attempts,
                });
                self.attempts = 0;
                self.last_down_log = None;
                // The backoff stays as it is until the bus is ok again: a bus that faults again
                // while its drives boot (a queue nobody empties) waits longer each time.
                self.start_kernel_sync();
                true
            }
            Err(e) => {
                self.health.last_errno = e.errno().unwrap_or(0) as u16;
                self.backoff = (self.backoff * 2).min(REOPEN_MAX);
                self.next_try = now.plus(self.backoff);
                if self
                    .last_down_log
                    .is_none_or(|t| now.since(t) >= STILL_DOWN_LOG)
                {
                    self.last_down_log = Some(now);
                    self.events.push_back(LinkEvent::StillDown {
                        attempts: self.attempts,
                        error: e.to_string(),
                    });
                }
                false
            }
        }
    }

    /// After a reopen: the bus is ok again once no drive is booting any more (`booting`).
    pub fn note_boot_progress(&mut self, booting: bool) {
        if self.health.state == bus_state::RECOVERING && !booting {
            self.health.state = bus_state::OK;
            self.backoff = REOPEN_FIRST;
            self.events.push_back(LinkEvent::Recovered);
        }
    }

    fn fault(&mut self, code: u16, error: String, errno: Option<i32>) -> BusDown {
        let now = MonoTime::now();
        // A fault before the bus was ok again doubles the wait; a bus that was ok starts over.
        self.backoff = if self.health.state == bus_state::RECOVERING {
            (self.backoff * 2).min(REOPEN_MAX)
        } else {
            REOPEN_FIRST
        };
        self.transport = None;
        self.health.state = bus_state::FAULTED;
        self.health.last_error = code;
        self.health.last_errno = errno.unwrap_or(0) as u16;
        self.health.faults += 1;
        self.health.fault_time_unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        self.stalled_since = None;
        self.attempts = 0;
        self.next_try = now.plus(self.backoff);
        self.last_down_log = Some(now);
        self.events.push_back(LinkEvent::Faulted { code, error });
        BusDown
    }
}

/// Bits of `frame` on the wire, with worst-case bit stuffing (a remote frame carries no data).
fn wire_bits(frame: &CanFrame) -> u64 {
    let kind = match frame.id() {
        drives::CanId::Standard(_) => IdKind::Standard,
        drives::CanId::Extended(_) => IdKind::Extended,
    };
    let len = if frame.is_remote() {
        0
    } else {
        frame.data().len()
    };
    u64::from(frame_bits_worst_case(kind, len))
}

#[cfg(test)]
#[path = "bus_link_tests.rs"]
mod tests;
