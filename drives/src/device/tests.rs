//! The device's own services, driven frame by frame.

use super::*;
use crate::cia402;
use crate::nmt::NmtRequest;
use crate::od::{AccessType, DataType, Object, ObjectType, SubObject};

fn node() -> NodeId {
    NodeId::new(3).unwrap()
}

fn device() -> Device {
    let mut od = ObjectDictionary::new();
    standard_objects(&mut od, 2, 2);
    cia402::drive_objects(&mut od);
    od.insert(Object::compound(
        0x1003,
        "Pre-defined error field",
        ObjectType::Array,
        (1..=3).map(|s| {
            (
                s,
                SubObject::new(format!("Error {s}"), DataType::Unsigned32, AccessType::Ro),
            )
        }),
    ));
    if let Ok(s) = od.sub_mut(0x1003, 0) {
        s.access = AccessType::Rw;
        s.default = Some(crate::od::DefaultValue::fixed(Value::Unsigned8(0)));
    }
    // RPDO1 = 607Ah synchronous; TPDO1 = 6064h event-driven, inhibit 5 ms, event timer 20 ms;
    // TPDO2 = 6041h on RTR.
    for (i, v) in [
        (0x1600, 0x607A_0020u32),
        (0x1A00, 0x6064_0020),
        (0x1A01, 0x6041_0010),
    ] {
        od.sub_mut(i, 1).unwrap().default =
            Some(crate::od::DefaultValue::fixed(Value::Unsigned32(v)));
        od.sub_mut(i, 0).unwrap().default =
            Some(crate::od::DefaultValue::fixed(Value::Unsigned8(1)));
    }
    let set = |od: &mut ObjectDictionary, i, s, v| {
        od.sub_mut(i, s).unwrap().default = Some(crate::od::DefaultValue::fixed(v))
    };
    set(&mut od, 0x1400, 2, Value::Unsigned8(1));
    set(&mut od, 0x1800, 3, Value::Unsigned16(50));
    set(&mut od, 0x1800, 5, Value::Unsigned16(20));
    set(&mut od, 0x1801, 2, Value::Unsigned8(0xFD));
    let mut d = Device::new(node(), od);
    d.boot(Instant::ZERO);
    d
}

fn frames(d: &mut Device) -> Vec<CanFrame> {
    core::iter::from_fn(|| d.poll_transmit()).collect()
}

fn nmt(d: &mut Device, now: Instant, command: crate::nmt::NmtCommand) {
    d.handle_frame(
        now,
        &NmtRequest {
            command,
            node: Some(node()),
        }
        .to_frame(),
    );
}

#[test]
fn boot_up_and_reset_communication() {
    let mut d = device();
    assert_eq!(frames(&mut d), [CanFrame::new(0x703, &[0]).unwrap()]);
    assert_eq!(d.nmt_state(), NmtState::PreOperational);
    d.od_mut().set(0x1017, 0, Value::Unsigned16(99)).unwrap();
    d.od_mut().set(0x6060, 0, Value::Integer8(9)).unwrap();
    nmt(
        &mut d,
        Instant::ZERO,
        crate::nmt::NmtCommand::ResetCommunication,
    );
    assert_eq!(frames(&mut d), [CanFrame::new(0x703, &[0]).unwrap()]);
    assert_eq!(
        d.od().u32(0x1017, 0),
        Some(0),
        "communication parameters reset"
    );
    assert_eq!(
        d.od().int(0x6060, 0),
        Some(9),
        "application parameters kept"
    );
    nmt(&mut d, Instant::ZERO, crate::nmt::NmtCommand::ResetNode);
    assert_eq!(
        d.od().int(0x6060, 0),
        Some(8),
        "reset node resets everything"
    );
    assert!(matches!(d.poll_event(), Some(DeviceEvent::Nmt(_))));
}

#[test]
fn synchronous_rpdo_takes_effect_at_the_next_sync() {
    let mut d = device();
    nmt(&mut d, Instant::ZERO, crate::nmt::NmtCommand::Start);
    frames(&mut d);
    d.handle_frame(
        Instant::ZERO,
        &CanFrame::new(0x203, &1000i32.to_le_bytes()).unwrap(),
    );
    assert_eq!(d.od().int(0x607A, 0), Some(0));
    d.handle_frame(Instant::ZERO, &CanFrame::new(0x80, &[]).unwrap());
    assert_eq!(d.od().int(0x607A, 0), Some(1000));
    // A short RPDO is dropped with EMCY 8210h.
    d.handle_frame(Instant::ZERO, &CanFrame::new(0x203, &[1, 2]).unwrap());
    d.handle_frame(Instant::ZERO, &CanFrame::new(0x80, &[]).unwrap());
    let emcy = frames(&mut d)
        .into_iter()
        .find(|f| f.std_id() == Some(0x83))
        .unwrap();
    assert_eq!(&emcy.data()[..2], &[0x10, 0x82]);
    assert_eq!(d.od().int(0x607A, 0), Some(1000));
}

#[test]
fn event_tpdo_honours_inhibit_time_and_event_timer() {
    let mut d = device();
    nmt(&mut d, Instant::ZERO, crate::nmt::NmtCommand::Start);
    let tpdo = |fs: Vec<CanFrame>| fs.into_iter().filter(|f| f.std_id() == Some(0x183)).count();
    assert_eq!(tpdo(frames(&mut d)), 1, "sent on entering operational");
    d.od_mut().set(0x6064, 0, Value::Integer32(1)).unwrap();
    d.handle_timeout(Instant::from_millis(1));
    assert_eq!(tpdo(frames(&mut d)), 0, "inhibit time 5 ms");
    assert_eq!(d.poll_timeout(), Some(Instant::from_millis(5)));
    d.handle_timeout(Instant::from_millis(5));
    assert_eq!(tpdo(frames(&mut d)), 1);
    assert_eq!(
        d.poll_timeout(),
        Some(Instant::from_millis(25)),
        "event timer 20 ms"
    );
    d.handle_timeout(Instant::from_millis(25));
    assert_eq!(
        tpdo(frames(&mut d)),
        1,
        "unchanged data resent by the event timer"
    );
}

#[test]
fn rtr_requests_a_tpdo() {
    let mut d = device();
    nmt(&mut d, Instant::ZERO, crate::nmt::NmtCommand::Start);
    frames(&mut d);
    d.od_mut()
        .set(0x6041, 0, Value::Unsigned16(0x0237))
        .unwrap();
    d.handle_frame(
        Instant::ZERO,
        &CanFrame::remote(CanId::Standard(0x283), 2).unwrap(),
    );
    assert_eq!(
        frames(&mut d),
        [CanFrame::new(0x283, &[0x37, 0x02]).unwrap()]
    );
}

#[test]
fn stopped_device_serves_no_sdo_and_no_pdo() {
    let mut d = device();
    nmt(&mut d, Instant::ZERO, crate::nmt::NmtCommand::Stop);
    frames(&mut d);
    d.handle_frame(
        Instant::ZERO,
        &CanFrame::new(0x603, &[0x40, 0, 0x10, 0, 0, 0, 0, 0]).unwrap(),
    );
    d.handle_frame(Instant::ZERO, &CanFrame::new(0x80, &[]).unwrap());
    assert!(frames(&mut d).is_empty());
}

#[test]
fn emcy_is_recorded_in_the_error_history() {
    let mut d = device();
    frames(&mut d);
    let reg = ErrorRegister(ErrorRegister::GENERIC);
    d.signal_emcy(Instant::ZERO, EmcyCode::MOTOR_BLOCKED, reg, [0; 5]);
    d.signal_emcy(
        Instant::ZERO,
        EmcyCode::FOLLOWING_ERROR,
        reg,
        [0x34, 0x12, 0, 0, 0],
    );
    assert_eq!(d.od().u32(0x1003, 0), Some(2));
    assert_eq!(d.od().u32(0x1003, 1), Some(0x1234_8611));
    assert_eq!(d.od().u32(0x1003, 2), Some(0x7121));
    assert_eq!(d.od().u32(0x1001, 0), Some(1));
    assert_eq!(frames(&mut d).len(), 2);
}

#[test]
fn rpdo_deadline_monitoring() {
    let mut d = device();
    d.od_mut().set(0x1400, 5, Value::Unsigned16(10)).unwrap();
    d.od_mut().set(0x1400, 2, Value::Unsigned8(0xFF)).unwrap();
    d.reload(Instant::ZERO);
    nmt(&mut d, Instant::ZERO, crate::nmt::NmtCommand::Start);
    frames(&mut d);
    assert_eq!(
        d.poll_timeout().filter(|t| *t < Instant::from_millis(20)),
        None,
        "monitoring starts with the first RPDO"
    );
    d.handle_frame(
        Instant::from_millis(1),
        &CanFrame::new(0x203, &7i32.to_le_bytes()).unwrap(),
    );
    assert_eq!(d.poll_timeout(), Some(Instant::from_millis(11)));
    d.handle_timeout(Instant::from_millis(11));
    let emcy = frames(&mut d)
        .into_iter()
        .find(|f| f.std_id() == Some(0x83))
        .unwrap();
    assert_eq!(&emcy.data()[..2], &[0x50, 0x82]);
    assert!(core::iter::from_fn(|| d.poll_event()).any(|e| e == DeviceEvent::RpdoTimeout(0)));
}

#[test]
fn heartbeat_loss_of_the_master_leaves_operational() {
    let mut d = device();
    d.od_mut()
        .set(0x1016, 1, Value::Unsigned32(0x007F_0032))
        .unwrap(); // node 127, 50 ms
    d.reload(Instant::ZERO);
    nmt(&mut d, Instant::ZERO, crate::nmt::NmtCommand::Start);
    d.handle_frame(
        Instant::from_millis(5),
        &CanFrame::new(0x77F, &[0x05]).unwrap(),
    );
    frames(&mut d);
    d.handle_timeout(Instant::from_millis(54));
    assert_eq!(d.nmt_state(), NmtState::Operational);
    d.handle_timeout(Instant::from_millis(55));
    assert_eq!(
        d.nmt_state(),
        NmtState::PreOperational,
        "error behaviour 0 (1029h absent)"
    );
    let emcy = frames(&mut d)
        .into_iter()
        .find(|f| f.std_id() == Some(0x83))
        .unwrap();
    assert_eq!(&emcy.data()[..3], &[0x30, 0x81, 0x11]);
}

#[test]
fn cob_id_of_a_valid_pdo_cannot_change() {
    let mut d = device();
    frames(&mut d);
    let sdo = |d: &mut Device, data: [u8; 8]| {
        d.handle_frame(Instant::ZERO, &CanFrame::new(0x603, &data).unwrap());
        frames(d).pop().unwrap().data().to_vec()
    };
    // Write 1800h.1 = 0x191 while valid: 0609 0030h.
    let r = sdo(&mut d, [0x23, 0x00, 0x18, 0x01, 0x91, 0x01, 0, 0]);
    assert_eq!(r, [0x80, 0x00, 0x18, 0x01, 0x30, 0x00, 0x09, 0x06]);
    // Invalidate, change, validate.
    assert_eq!(
        sdo(&mut d, [0x23, 0x00, 0x18, 0x01, 0x83, 0x01, 0, 0x80])[0],
        0x60
    );
    assert_eq!(
        sdo(&mut d, [0x23, 0x00, 0x18, 0x01, 0x91, 0x01, 0, 0x80])[0],
        0x60
    );
    assert_eq!(
        sdo(&mut d, [0x23, 0x00, 0x18, 0x01, 0x91, 0x01, 0, 0])[0],
        0x60
    );
    assert_eq!(d.od().u32(0x1800, 1), Some(0x191));
}

#[test]
fn sync_start_value_and_cyclic_transmission() {
    let mut d = device();
    // TPDO1 every 2nd SYNC, first at counter 3.
    d.od_mut().set(0x1800, 2, Value::Unsigned8(2)).unwrap();
    d.od_mut().set(0x1800, 6, Value::Unsigned8(3)).unwrap();
    d.reload(Instant::ZERO);
    nmt(&mut d, Instant::ZERO, crate::nmt::NmtCommand::Start);
    frames(&mut d);
    let mut sent = vec![];
    for c in 1..=8u8 {
        d.handle_frame(Instant::ZERO, &CanFrame::new(0x80, &[c]).unwrap());
        if frames(&mut d).iter().any(|f| f.std_id() == Some(0x183)) {
            sent.push(c);
        }
    }
    assert_eq!(sent, [3, 5, 7]);
    d.handle_frame(Instant::ZERO, &CanFrame::new(0x80, &[1, 2]).unwrap());
    let emcy = frames(&mut d)
        .into_iter()
        .find(|f| f.std_id() == Some(0x83))
        .unwrap();
    assert_eq!(
        &emcy.data()[..2],
        &[0x40, 0x82],
        "8240h unexpected SYNC length"
    );
}

#[test]
fn store_parameters_takes_only_the_save_signature_and_keeps_the_values_over_a_reset() {
    let mut d = device();
    d.od_mut().insert(Object::compound(
        STORE_PARAMETERS,
        "Store parameters",
        ObjectType::Array,
        [(
            1,
            SubObject::new("Save all parameters", DataType::Unsigned32, AccessType::Rw)
                .with_default(Value::Unsigned32(1)),
        )],
    ));
    frames(&mut d);
    let sdo = |d: &mut Device, data: [u8; 8]| {
        d.handle_frame(Instant::ZERO, &CanFrame::new(0x603, &data).unwrap());
        frames(d).pop().unwrap().data().to_vec()
    };
    // 1017h = 250 ms, then 1010h.1 = "savf": 0800 0020h (CiA 301 §7.5.2.13), nothing stored.
    assert_eq!(sdo(&mut d, [0x2B, 0x17, 0x10, 0x00, 250, 0, 0, 0])[0], 0x60);
    let r = sdo(&mut d, [0x23, 0x10, 0x10, 0x01, b's', b'a', b'v', b'f']);
    assert_eq!(r, [0x80, 0x10, 0x10, 0x01, 0x20, 0x00, 0x00, 0x08]);
    assert_eq!(d.od().sub(0x1017, 0).unwrap().parameter_value, None);
    // "save": stored; 1010h still reads 1 (saves on command); a reset keeps 250 ms.
    let r = sdo(&mut d, [0x23, 0x10, 0x10, 0x01, b's', b'a', b'v', b'e']);
    assert_eq!(r[0], 0x60);
    assert_eq!(d.od().u32(STORE_PARAMETERS, 1), Some(1));
    nmt(
        &mut d,
        Instant::ZERO,
        crate::nmt::NmtCommand::ResetCommunication,
    );
    assert_eq!(d.od().u32(0x1017, 0), Some(250));
}
