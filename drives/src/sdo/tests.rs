//! Client against server over an in-memory link, and servers fed hand-made frames.

use super::*;
use crate::node_id::NodeId;
use crate::od::{AccessType, DataType, Object, ObjectDictionary, SubObject, Value};
use crate::time::Instant;
use proptest::prelude::*;

fn od() -> ObjectDictionary {
    let mut od = ObjectDictionary::new();
    od.insert(Object::var(
        0x1008,
        SubObject::new("Device name", DataType::VisibleString, AccessType::Const).with_default(
            Value::VisibleString("a long device name, longer than 7".into()),
        ),
    ));
    od.insert(Object::var(
        0x1017,
        SubObject::new("Heartbeat", DataType::Unsigned16, AccessType::Rw),
    ));
    od.insert(Object::var(
        0x2000,
        SubObject::new("blob", DataType::Domain, AccessType::Rw),
    ));
    od
}

struct Pair {
    client: SdoClient,
    server: SdoServer,
    od: ObjectDictionary,
    now: Instant,
    /// Drops every n-th server frame when set.
    log: Vec<CanFrame>,
}

impl Pair {
    fn new() -> Self {
        let n = NodeId::new(5).unwrap();
        Pair {
            client: SdoClient::new(n, DEFAULT_TIMEOUT),
            server: SdoServer::new(n, DEFAULT_TIMEOUT),
            od: od(),
            now: Instant::ZERO,
            log: Vec::new(),
        }
    }

    fn run(&mut self) -> SdoClientEvent {
        let mut event = None;
        for _ in 0..10_000 {
            let mut moved = false;
            while let Some(f) = self.client.poll_transmit() {
                self.log.push(f);
                self.server.handle_frame(self.now, &f, &mut self.od);
                moved = true;
            }
            while let Some(f) = self.server.poll_transmit() {
                self.log.push(f);
                self.client.handle_frame(self.now, &f);
                moved = true;
            }
            if event.is_none() {
                event = self.client.poll_event();
            }
            if !moved {
                return event.expect("livelock: no frame and no event");
            }
        }
        panic!("transfer did not finish");
    }
}

#[test]
fn expedited_download_and_upload() {
    let mut p = Pair::new();
    p.client.download(p.now, 0x1017, 0, vec![0x64, 0]).unwrap();
    assert_eq!(
        p.run(),
        SdoClientEvent::Downloaded {
            index: 0x1017,
            sub: 0
        }
    );
    assert_eq!(p.od.u32(0x1017, 0), Some(100));
    assert_eq!(
        p.server.poll_event(),
        Some(SdoServerEvent::Written {
            index: 0x1017,
            sub: 0
        })
    );
    p.client.upload(p.now, 0x1017, 0).unwrap();
    assert_eq!(
        p.run(),
        SdoClientEvent::Uploaded {
            index: 0x1017,
            sub: 0,
            data: vec![0x64, 0]
        }
    );
    // 2 bytes expedited: n = 2 in the command byte (0x4B).
    assert_eq!(p.log.last().unwrap().data()[0], 0x4B);
}

#[test]
fn busy_client_refuses_second_transfer() {
    let mut p = Pair::new();
    p.client.upload(p.now, 0x1017, 0).unwrap();
    assert_eq!(p.client.upload(p.now, 0x1017, 0), Err(SdoClientError::Busy));
}

#[test]
fn toggle_error_aborts() {
    let n = NodeId::new(5).unwrap();
    let mut server = SdoServer::new(n, DEFAULT_TIMEOUT);
    let mut od = od();
    let f = |d: &[u8]| CanFrame::new(0x605, d).unwrap();
    server.handle_frame(Instant::ZERO, &f(&[0x21, 0, 0x20, 0, 14, 0, 0, 0]), &mut od);
    assert_eq!(server.poll_transmit().unwrap().data()[0], 0x60);
    // First segment with toggle 1 instead of 0.
    server.handle_frame(Instant::ZERO, &f(&[0x10, 1, 2, 3, 4, 5, 6, 7]), &mut od);
    let a = server.poll_transmit().unwrap();
    assert_eq!(a.data()[0], 0x80);
    assert_eq!(&a.data()[4..], &0x0503_0000u32.to_le_bytes());
}

#[test]
fn unknown_command_specifier_aborts() {
    let n = NodeId::new(5).unwrap();
    let mut server = SdoServer::new(n, DEFAULT_TIMEOUT);
    let mut od = od();
    server.handle_frame(
        Instant::ZERO,
        &CanFrame::new(0x605, &[0xE0, 0, 0x10, 0, 0, 0, 0, 0]).unwrap(),
        &mut od,
    );
    let a = server.poll_transmit().unwrap();
    assert_eq!(&a.data()[4..], &0x0504_0001u32.to_le_bytes());
}

#[test]
fn server_times_out_a_stalled_download() {
    let n = NodeId::new(5).unwrap();
    let mut server = SdoServer::new(n, DEFAULT_TIMEOUT);
    let mut od = od();
    server.handle_frame(
        Instant::ZERO,
        &CanFrame::new(0x605, &[0x21, 0, 0x20, 0, 14, 0, 0, 0]).unwrap(),
        &mut od,
    );
    server.poll_transmit();
    let t = server.poll_timeout().unwrap();
    server.handle_timeout(t - core::time::Duration::from_micros(1));
    assert!(server.poll_transmit().is_none());
    server.handle_timeout(t);
    let a = server.poll_transmit().unwrap();
    assert_eq!(&a.data()[4..], &0x0504_0000u32.to_le_bytes());
    assert!(!server.is_busy());
}

#[test]
fn block_crc_error_is_detected() {
    let n = NodeId::new(5).unwrap();
    let mut server = SdoServer::new(n, DEFAULT_TIMEOUT);
    let mut od = od();
    let f = |d: &[u8]| CanFrame::new(0x605, d).unwrap();
    server.handle_frame(Instant::ZERO, &f(&[0xC6, 0, 0x20, 0, 3, 0, 0, 0]), &mut od);
    assert_eq!(server.poll_transmit().unwrap().data()[0], 0xA4);
    server.handle_frame(Instant::ZERO, &f(&[0x81, 1, 2, 3, 0, 0, 0, 0]), &mut od);
    assert_eq!(server.poll_transmit().unwrap().data()[..2], [0xA2, 1]);
    // n = 4 unused bytes, wrong CRC.
    server.handle_frame(
        Instant::ZERO,
        &f(&[0xC1 | (4 << 2), 0xDE, 0xAD, 0, 0, 0, 0, 0]),
        &mut od,
    );
    let a = server.poll_transmit().unwrap();
    assert_eq!(&a.data()[4..], &0x0504_0004u32.to_le_bytes());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Every transfer mode writes and reads back any payload unchanged.
    #[test]
    fn all_modes_round_trip(data in proptest::collection::vec(any::<u8>(), 0..2000), block in any::<bool>()) {
        let mut p = Pair::new();
        if block {
            p.client.block_download(p.now, 0x2000, 0, data.clone()).unwrap();
        } else {
            p.client.download(p.now, 0x2000, 0, data.clone()).unwrap();
        }
        prop_assert_eq!(p.run(), SdoClientEvent::Downloaded { index: 0x2000, sub: 0 });
        prop_assert_eq!(p.od.value(0x2000, 0), Some(&Value::Domain(data.clone())));
        if block {
            p.client.block_upload(p.now, 0x2000, 0).unwrap();
        } else {
            p.client.upload(p.now, 0x2000, 0).unwrap();
        }
        prop_assert_eq!(p.run(), SdoClientEvent::Uploaded { index: 0x2000, sub: 0, data });
        prop_assert!(!p.server.is_busy());
    }
}

#[test]
fn expedited_download_without_size_takes_the_entry_size() {
    let n = NodeId::new(5).unwrap();
    let mut server = SdoServer::new(n, DEFAULT_TIMEOUT);
    let mut od = od();
    // e=1, s=0: 4 data bytes, size not indicated; 1017h is UNSIGNED16.
    server.handle_frame(
        Instant::ZERO,
        &CanFrame::new(0x605, &[0x22, 0x17, 0x10, 0, 0xE8, 0x03, 0xAA, 0xBB]).unwrap(),
        &mut od,
    );
    assert_eq!(server.poll_transmit().unwrap().data()[0], 0x60);
    assert_eq!(od.u32(0x1017, 0), Some(1000));
}

#[test]
fn new_initiate_replaces_a_stalled_transfer() {
    let mut p = Pair::new();
    // A segmented download left hanging (the client's abort was lost).
    p.server.handle_frame(
        p.now,
        &CanFrame::new(0x605, &[0x21, 0, 0x20, 0, 20, 0, 0, 0]).unwrap(),
        &mut p.od,
    );
    p.server.poll_transmit();
    assert!(p.server.is_busy());
    p.client.upload(p.now, 0x1017, 0).unwrap();
    assert_eq!(
        p.run(),
        SdoClientEvent::Uploaded {
            index: 0x1017,
            sub: 0,
            data: vec![0, 0]
        }
    );
}
