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
