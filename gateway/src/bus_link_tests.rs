use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::*;
use crate::settings::Settings;
use crate::transport::ControllerReport;

/// A transport whose sends answer from a script (`None`: accepted), and whose controller
/// report the test sets.
struct Scripted {
    sends: Arc<Mutex<VecDeque<Option<i32>>>>,
    sent: Arc<Mutex<u32>>,
    controller: Arc<Mutex<ControllerReport>>,
}

impl CanTransport for Scripted {
    fn send(&mut self, _: &CanFrame) -> Result<(), TransportError> {
        match self.sends.lock().unwrap().pop_front().flatten() {
            None => {
                *self.sent.lock().unwrap() += 1;
                Ok(())
            }
            Some(e) => Err(TransportError::Io {
                interface: "t".into(),
                source: std::io::Error::from_raw_os_error(e),
            }),
        }
    }
    fn recv_until(&mut self, _: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        Ok(None)
    }
    fn name(&self) -> &str {
        "scripted"
    }
    fn controller(&self) -> ControllerReport {
        *self.controller.lock().unwrap()
    }
}

struct Fixture {
    link: BusLink,
    engine: BusEngine,
    sends: Arc<Mutex<VecDeque<Option<i32>>>>,
    sent: Arc<Mutex<u32>>,
    controller: Arc<Mutex<ControllerReport>>,
}

fn fixture(opener: Option<Opener>) -> Fixture {
    let cfg =
        "[[bus]]\nname = \"line\"\nkind = \"sim\"\n[[bus.axis]]\nname = \"knife\"\nnode_id = 1\n";
    let settings = Settings::from_toml_str(cfg, "t.toml", Some(HashMap::new())).unwrap();
    let engine = BusEngine::new(&settings.buses[0], false);
    let sends = Arc::new(Mutex::new(VecDeque::new()));
    let sent = Arc::new(Mutex::new(0));
    let controller = Arc::new(Mutex::new(ControllerReport::default()));
    let t = Scripted {
        sends: sends.clone(),
        sent: sent.clone(),
        controller: controller.clone(),
    };
    Fixture {
        link: BusLink::new(Box::new(t), opener),
        engine,
        sends,
        sent,
        controller,
    }
}

/// Gives `f`'s link an opener whose every transport answers from `f`'s script.
fn reopens_on_the_same_script(f: &mut Fixture) {
    let (sends, sent, controller) = (f.sends.clone(), f.sent.clone(), f.controller.clone());
    let opener: Opener = Box::new(move || {
        Ok(Box::new(Scripted {
            sends: sends.clone(),
            sent: sent.clone(),
            controller: controller.clone(),
        }) as Box<dyn CanTransport>)
    });
    f.link.opener = Some(opener);
}

/// Queues one SYNC (and possibly the gateway's heartbeat) in the engine.
fn queue_sync(engine: &mut BusEngine) {
    engine.begin_cycle(MonoTime::now().to_instant());
}

#[test]
fn a_full_queue_is_retried_within_the_budget_and_the_frame_goes_out() {
    let mut f = fixture(None);
    f.sends
        .lock()
        .unwrap()
        .extend([Some(libc::ENOBUFS), Some(libc::EAGAIN), None]);
    queue_sync(&mut f.engine);
    let budget = MonoTime::now().plus(Duration::from_millis(50));
    assert_eq!(f.link.flush(&mut f.engine, budget), Ok(()));
    assert!(*f.sent.lock().unwrap() >= 1);
    let h = f.link.health();
    assert_eq!((h.tx_retries, h.tx_dropped, h.state), (1, 0, bus_state::OK));
}

#[test]
fn past_the_budget_the_frame_is_dropped_and_counted_not_a_fault() {
    let mut f = fixture(None);
    f.sends.lock().unwrap().extend([Some(libc::ENOBUFS); 4]);
    queue_sync(&mut f.engine);
    // A budget already spent: each frame is tried once, then dropped.
    assert_eq!(f.link.flush(&mut f.engine, MonoTime(0)), Ok(()));
    let h = f.link.health();
    assert!(h.tx_dropped >= 1 && h.tx_retries == h.tx_dropped, "{h:?}");
    assert_eq!(h.state, bus_state::OK);
    assert!(f.link.is_up());
}

#[test]
fn a_queue_full_for_the_stall_time_faults_the_bus() {
    let mut f = fixture(None);
    f.sends
        .lock()
        .unwrap()
        .extend(std::iter::repeat_n(Some(libc::ENOBUFS), 1_000_000));
    let t0 = MonoTime::now();
    let mut down = false;
    while !down {
        queue_sync(&mut f.engine);
        down = f
            .link
            .flush(
                &mut f.engine,
                MonoTime::now().plus(Duration::from_millis(1)),
            )
            .is_err();
        assert!(MonoTime::now().since(t0) < TX_STALL * 20, "never faulted");
    }
    assert!(MonoTime::now().since(t0) >= TX_STALL);
    let h = f.link.health();
    assert_eq!(
        (h.state, h.last_error, h.last_errno, h.faults),
        (
            bus_state::FAULTED,
            bus_error::TX_QUEUE_FULL,
            libc::ENOBUFS as u16,
            1
        )
    );
    assert!(!f.link.is_up());
    assert!(matches!(
        f.link.poll_event(),
        Some(LinkEvent::Faulted { code, .. }) if code == bus_error::TX_QUEUE_FULL
    ));
}

#[test]
fn an_interface_error_faults_at_once_and_the_reopen_backs_off() {
    let attempts = Arc::new(Mutex::new(0u32));
    let a = attempts.clone();
    let opener: Opener = Box::new(move || {
        *a.lock().unwrap() += 1;
        Err(TransportError::Io {
            interface: "t".into(),
            source: std::io::Error::from_raw_os_error(libc::ENETDOWN),
        })
    });
    let mut f = fixture(Some(opener));
    f.sends.lock().unwrap().push_back(Some(libc::ENETDOWN));
    queue_sync(&mut f.engine);
    assert_eq!(
        f.link
            .flush(&mut f.engine, MonoTime::now().plus(Duration::from_secs(1))),
        Err(BusDown)
    );
    let t0 = MonoTime::now(); // just after the fault
    let h = f.link.health();
    assert_eq!(
        (h.state, h.last_error),
        (bus_state::FAULTED, bus_error::INTERFACE_DOWN)
    );
    assert!(h.fault_time_unix_s > 1_600_000_000, "{h:?}");
    // On a bus that is down, frames are discarded and nothing is received.
    queue_sync(&mut f.engine);
    assert_eq!(f.link.flush(&mut f.engine, t0), Ok(()));
    assert_eq!(f.engine.poll_transmit(), None);
    assert_eq!(f.link.try_recv(), Ok(None));
    // Reopen attempts at 100 ms, then 200 ms later, then 400 ms later...
    assert!(!f.link.try_reopen(t0.plus(Duration::from_millis(99))));
    assert_eq!(*attempts.lock().unwrap(), 0);
    let mut at = t0.plus(REOPEN_FIRST);
    let mut gap = REOPEN_FIRST;
    for n in 1..=8 {
        assert!(!f.link.try_reopen(at));
        assert_eq!(*attempts.lock().unwrap(), n);
        gap = (gap * 2).min(REOPEN_MAX);
        assert!(!f.link.try_reopen(at.plus(gap - Duration::from_millis(1))));
        assert_eq!(*attempts.lock().unwrap(), n, "tried before the backoff");
        at = at.plus(gap);
    }
    assert_eq!(gap, REOPEN_MAX);
    // One "still down" line for all these attempts (the next after STILL_DOWN_LOG).
    let still: Vec<_> = std::iter::from_fn(|| f.link.poll_event())
        .filter(|e| matches!(e, LinkEvent::StillDown { .. }))
        .collect();
    assert_eq!(still.len(), 0, "the fault itself was logged: {still:?}");
}

#[test]
fn a_reopened_bus_recovers_once_nothing_boots() {
    let mut f = fixture(None);
    reopens_on_the_same_script(&mut f);
    f.sends.lock().unwrap().push_back(Some(libc::ENODEV));
    queue_sync(&mut f.engine);
    assert!(f.link.flush(&mut f.engine, MonoTime::now()).is_err());
    let t0 = MonoTime::now();
    assert_eq!(f.link.health().last_error, bus_error::INTERFACE_GONE);
    assert!(f.link.try_reopen(t0.plus(REOPEN_FIRST)));
    assert_eq!(f.link.health().state, bus_state::RECOVERING);
    f.link.note_boot_progress(true);
    assert_eq!(f.link.health().state, bus_state::RECOVERING);
    f.link.note_boot_progress(false);
    assert_eq!(f.link.health().state, bus_state::OK);
    let ev: Vec<_> = std::iter::from_fn(|| f.link.poll_event()).collect();
    assert!(
        matches!(
            ev[..],
            [
                LinkEvent::Faulted { .. },
                LinkEvent::Reopened { attempts: 1 },
                LinkEvent::Recovered
            ]
        ),
        "{ev:?}"
    );
}

/// A pulled cable: the interface opens every time, and every time the queue is full again
/// before the drives have booted. Each such fault waits twice as long as the last (on the old
/// code the bus went faulted, recovering, faulted every 200 ms, two log lines each, for ever);
/// a bus that was ok again starts over at the first wait.
#[test]
fn a_bus_that_faults_again_while_recovering_waits_longer_each_time() {
    let mut f = fixture(None);
    reopens_on_the_same_script(&mut f);
    fn fault_again(f: &mut Fixture) -> MonoTime {
        f.sends.lock().unwrap().push_back(Some(libc::ENODEV));
        queue_sync(&mut f.engine);
        assert!(f.link.flush(&mut f.engine, MonoTime::now()).is_err());
        MonoTime::now()
    }
    let mut gaps = Vec::new();
    let mut t = fault_again(&mut f);
    for _ in 0..8 {
        let mut gap = Duration::from_millis(100);
        while !f.link.try_reopen(t.plus(gap)) {
            gap += Duration::from_millis(100);
            assert!(gap <= REOPEN_MAX * 2, "never reopened");
        }
        gaps.push(gap.as_millis());
        assert_eq!(f.link.health().state, bus_state::RECOVERING);
        t = fault_again(&mut f);
    }
    assert_eq!(gaps, [100, 200, 400, 800, 1600, 3200, 5000, 5000]);
    // Back to ok: the next fault waits the first backoff again.
    assert!(f.link.try_reopen(t.plus(REOPEN_MAX)));
    f.link.note_boot_progress(false);
    assert_eq!(f.link.health().state, bus_state::OK);
    let t = fault_again(&mut f);
    assert!(!f
        .link
        .try_reopen(t.plus(REOPEN_FIRST - Duration::from_millis(1))));
    assert!(f.link.try_reopen(t.plus(REOPEN_FIRST)));
}

#[test]
fn bus_off_and_error_passive_fault_the_bus_and_the_counters_are_published() {
    for (state, code) in [
        (ControllerState::BusOff, bus_error::BUS_OFF),
        (ControllerState::ErrorPassive, bus_error::ERROR_PASSIVE),
    ] {
        let mut f = fixture(None);
        *f.controller.lock().unwrap() = ControllerReport {
            state: ControllerState::ErrorWarning,
            tx_errors: Some(100),
            rx_errors: Some(3),
            error_frames: 1,
        };
        assert_eq!(f.link.check(MonoTime::now()), Ok(()));
        let h = f.link.health();
        assert_eq!((h.tx_error_counter, h.rx_error_counter), (100, 3));
        f.controller.lock().unwrap().state = state;
        assert_eq!(f.link.check(MonoTime::now()), Err(BusDown));
        assert_eq!(f.link.health().last_error, code);
        assert_eq!(f.link.health().state, bus_state::FAULTED);
    }
}

#[test]
fn error_frames_are_read_after_linux_can_error_h() {
    let mut r = ControllerReport::default();
    // CAN_ERR_CRTL | CAN_ERR_CNT, data[1] = CAN_ERR_CRTL_TX_WARNING, counters 97/0.
    r.note_error_frame(0x2000_0204, &[0, 0x08, 0, 0, 0, 0, 97, 0]);
    assert_eq!(
        (r.state, r.tx_errors, r.rx_errors),
        (ControllerState::ErrorWarning, Some(97), Some(0))
    );
    r.note_error_frame(0x2000_0204, &[0, 0x20, 0, 0, 0, 0, 128, 0]);
    assert_eq!(r.state, ControllerState::ErrorPassive);
    r.note_error_frame(0x2000_0040, &[0; 8]);
    assert_eq!(r.state, ControllerState::BusOff);
    r.note_error_frame(0x2000_0100, &[0; 8]);
    assert_eq!(r.state, ControllerState::ErrorActive);
    r.note_error_frame(0x2000_0204, &[0, 0x40, 0, 0, 0, 0, 0, 0]);
    assert_eq!((r.state, r.error_frames), (ControllerState::ErrorActive, 5));
}

#[test]
fn transport_errors_are_classified_by_errno() {
    let io = |e| TransportError::Io {
        interface: "t".into(),
        source: std::io::Error::from_raw_os_error(e),
    };
    for e in [libc::ENOBUFS, libc::EAGAIN, libc::EINTR] {
        assert!(io(e).is_transient(), "{e}");
    }
    for (e, code) in [
        (libc::ENETDOWN, bus_error::INTERFACE_DOWN),
        (libc::ENODEV, bus_error::INTERFACE_GONE),
        (libc::ENXIO, bus_error::INTERFACE_GONE),
        (libc::EIO, bus_error::IO_ERROR),
    ] {
        assert!(!io(e).is_transient(), "{e}");
        assert_eq!(io(e).bus_error(), code, "{e}");
    }
}

#[test]
fn the_load_is_measured_from_the_frames_sent_and_received() {
    let mut f = fixture(None);
    f.link = BusLink::new(
        Box::new(Scripted {
            sends: f.sends.clone(),
            sent: f.sent.clone(),
            controller: f.controller.clone(),
        }),
        None,
    )
    .with_bitrate(1_000_000);
    let t0 = MonoTime::now();
    f.link.measure_load(t0);
    // 100 cycles in the same instant: 100 SYNCs (no data: 47 + floor(33 / 4) = 55 bits each,
    // worst case) and the gateway's heartbeat once (1 byte: 55 + 8 + 2 = 65 bits).
    for _ in 0..100 {
        f.engine.begin_cycle(t0.to_instant());
        f.link.flush(&mut f.engine, t0).unwrap();
    }
    f.link.measure_load(t0.plus(Duration::from_millis(100)));
    let h = f.link.health();
    assert_eq!((h.frames_tx, h.bits), (101, 100 * 55 + 65), "{h:?}");
    assert!((h.load_measured - 5565.0 / 100_000.0).abs() < 1e-9, "{h:?}");
}

/// A transport that takes at most `per_call` frames a call (as `sendmmsg` may), and records
/// them and the calls.
struct Takes {
    per_call: usize,
    got: Arc<Mutex<Vec<CanFrame>>>,
    calls: Arc<Mutex<usize>>,
}

impl CanTransport for Takes {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        self.send_many(std::slice::from_ref(frame)).map(|_| ())
    }
    fn send_many(&mut self, frames: &[CanFrame]) -> Result<usize, TransportError> {
        *self.calls.lock().unwrap() += 1;
        let n = frames.len().min(self.per_call);
        self.got.lock().unwrap().extend_from_slice(&frames[..n]);
        Ok(n)
    }
    fn recv_until(&mut self, _: MonoTime) -> Result<Option<CanFrame>, TransportError> {
        Ok(None)
    }
    fn name(&self) -> &str {
        "takes"
    }
}

/// An engine with `cycles` cycles' worth of frames queued, and those frames in order (from a
/// twin engine fed the same).
fn queued(cycles: usize) -> (BusEngine, Vec<CanFrame>) {
    let mut engines = [fixture(None).engine, fixture(None).engine];
    let now = MonoTime::now().to_instant();
    for e in &mut engines {
        e.start(now);
        for _ in 0..cycles {
            e.begin_cycle(now);
        }
    }
    let [engine, mut twin] = engines;
    let mut frames = Vec::new();
    while let Some(f) = twin.poll_transmit() {
        frames.push(f);
    }
    (engine, frames)
}

#[test]
fn a_flush_hands_the_frames_over_in_batches_each_once_in_order() {
    for per_call in [1, 3, SEND_BATCH] {
        let (mut engine, want) = queued(40);
        assert!(want.len() > SEND_BATCH, "{} frames queued", want.len());
        let (got, calls) = (Arc::new(Mutex::new(Vec::new())), Arc::new(Mutex::new(0)));
        let t = Takes {
            per_call,
            got: got.clone(),
            calls: calls.clone(),
        };
        let mut link = BusLink::new(Box::new(t), None);
        let budget = MonoTime::now().plus(Duration::from_millis(50));
        assert_eq!(link.flush(&mut engine, budget), Ok(()));
        assert_eq!(*got.lock().unwrap(), want, "{per_call} a call");
        // The link takes up to SEND_BATCH frames off the engine at a time.
        let expected: usize = want
            .chunks(SEND_BATCH)
            .map(|c| c.len().div_ceil(per_call))
            .sum();
        assert_eq!(*calls.lock().unwrap(), expected, "{per_call} a call");
        let h = link.health();
        assert_eq!(h.frames_tx, want.len() as u64);
        assert_eq!((h.tx_retries, h.tx_dropped), (0, 0));
    }
}
