//! In-process master/device pairs on a virtual clock: the scenarios of issue 5.

mod common;

use common::{ms, Bus};
use drives::cia402::{self, Cia402Node, DriveState, Goal, Sequencer, SequencerEvent, Statusword};
use drives::device::{standard_objects, Device};
use drives::emcy::EmcyCode;
use drives::master::{Master, MasterEvent};
use drives::nmt::{HeartbeatEvent, NmtCommand, NmtState};
use drives::od::{AccessType, DataType, Object, ObjectDictionary, SubObject, Value};
use drives::pdo::{MappingEntry, PdoMapping};
use drives::sdo::{AbortOrigin, ReceivedAbort, SdoAbortCode, SdoClientEvent};
use drives::sync::SyncProducer;
use drives::{CanFrame, Instant, NodeId};

const NAME: &str = "linegate simulated servo drive, firmware 1.2.3 (a string of many segments)";

fn node() -> NodeId {
    NodeId::new(5).unwrap()
}

fn drive_od() -> ObjectDictionary {
    let mut od = ObjectDictionary::new();
    standard_objects(&mut od, 4, 4);
    cia402::drive_objects(&mut od);
    od.insert(Object::var(
        0x1008,
        SubObject::new(
            "Manufacturer device name",
            DataType::VisibleString,
            AccessType::Const,
        )
        .with_default(Value::VisibleString(NAME.into())),
    ));
    od
}

fn booted() -> (Bus, Master, Device) {
    let mut bus = Bus::new();
    let mut master = Master::new(ms(100));
    let mut dev = Device::new(node(), drive_od());
    dev.boot(bus.now);
    bus.settle(&mut [&mut master, &mut dev]);
    assert_eq!(
        master.poll_event(),
        Some(MasterEvent::Heartbeat(HeartbeatEvent::BootUp(node())))
    );
    (bus, master, dev)
}

/// Runs the bus in 1 ms steps until the master reports the SDO outcome; returns it and when.
fn sdo_outcome(bus: &mut Bus, master: &mut Master, dev: &mut Device) -> (SdoClientEvent, Instant) {
    for _ in 0..1000 {
        bus.advance(&mut [master, dev], ms(1));
        while let Some(e) = master.poll_event() {
            if let MasterEvent::Sdo { event, .. } = e {
                return (event, bus.now);
            }
        }
    }
    panic!("no SDO outcome");
}

fn write(
    bus: &mut Bus,
    m: &mut Master,
    d: &mut Device,
    index: u16,
    sub: u8,
    data: Vec<u8>,
) -> SdoClientEvent {
    m.download(bus.now, node(), index, sub, data).unwrap();
    sdo_outcome(bus, m, d).0
}

fn aborted(index: u16, sub: u8, code: SdoAbortCode, origin: AbortOrigin) -> SdoClientEvent {
    SdoClientEvent::Aborted {
        index,
        sub,
        code: ReceivedAbort::Known(code),
        origin,
    }
}

#[test]
fn segmented_upload_of_a_long_string() {
    let (mut bus, mut m, mut d) = booted();
    m.upload(bus.now, node(), 0x1008, 0).unwrap();
    let (ev, _) = sdo_outcome(&mut bus, &mut m, &mut d);
    assert_eq!(
        ev,
        SdoClientEvent::Uploaded {
            index: 0x1008,
            sub: 0,
            data: NAME.as_bytes().to_vec()
        }
    );
    // Initiate + one request/response pair per 7 bytes.
    let segments = bus
        .log
        .iter()
        .filter(|(_, _, f)| f.std_id() == Some(0x585))
        .count();
    assert_eq!(segments, 1 + NAME.len().div_ceil(7));
    // The wire, byte for byte (CiA 301 §7.2.4.3.5-7): 74 bytes = 10 full segments + 4 bytes.
    let log: Vec<String> = bus
        .candump()
        .iter()
        .skip(1)
        .map(|l| l.split(' ').nth(2).unwrap().to_string())
        .collect();
    assert_eq!(
        log[..6],
        [
            "605#4008100000000000", // initiate upload 1008h.0
            "585#410810004A000000", // segmented, size 74
            "605#6000000000000000", // segment request, toggle 0
            "585#006C696E65676174", // 7 bytes, toggle 0
            "605#7000000000000000", // toggle 1
            "585#10652073696D756C", // 7 bytes, toggle 1
        ]
    );
    assert_eq!(
        log[log.len() - 2..],
        ["605#6000000000000000", "585#076E747329000000"],
        "last segment: toggle 0, n=3, c=1"
    );
}

#[test]
fn block_upload_of_the_same_string() {
    let (mut bus, mut m, mut d) = booted();
    m.block_upload(bus.now, node(), 0x1008, 0).unwrap();
    let (ev, _) = sdo_outcome(&mut bus, &mut m, &mut d);
    assert_eq!(
        ev,
        SdoClientEvent::Uploaded {
            index: 0x1008,
            sub: 0,
            data: NAME.as_bytes().to_vec()
        }
    );
    // CiA 301 §7.2.4.3.13-15: initiate (crc, blksize 127), size, start, 11 segments, ack of
    // seq 11, end with n=3 and the CRC, end response.
    let crc = drives::sdo::crc::crc16(0, NAME.as_bytes()).to_le_bytes();
    let log: Vec<String> = bus
        .candump()
        .iter()
        .skip(1)
        .map(|l| l.split(' ').nth(2).unwrap().to_string())
        .collect();
    assert_eq!(log[0], "605#A40810007F000000");
    assert_eq!(log[1], "585#C60810004A000000");
    assert_eq!(log[2], "605#A300000000000000");
    assert_eq!(log[3], "585#016C696E65676174");
    assert_eq!(log[13], "585#8B6E747329000000");
    assert_eq!(log[14], "605#A20B7F0000000000");
    assert_eq!(
        log[15],
        format!("585#CD{:02X}{:02X}0000000000", crc[0], crc[1])
    );
    assert_eq!(log[16], "605#A100000000000000");
    assert_eq!(log.len(), 17);
}

#[test]
fn abort_for_an_unknown_object() {
    let (mut bus, mut m, mut d) = booted();
    m.upload(bus.now, node(), 0x2FFF, 0).unwrap();
    let ev = sdo_outcome(&mut bus, &mut m, &mut d).0;
    assert_eq!(
        ev,
        aborted(
            0x2FFF,
            0,
            SdoAbortCode::ObjectDoesNotExist,
            AbortOrigin::Remote
        )
    );
    assert_eq!(
        ReceivedAbort::Known(SdoAbortCode::ObjectDoesNotExist).code(),
        0x0602_0000
    );
}

#[test]
fn abort_for_a_write_to_a_read_only_object() {
    let (mut bus, mut m, mut d) = booted();
    let ev = write(&mut bus, &mut m, &mut d, 0x1000, 0, vec![1, 2, 3, 4]);
    assert_eq!(
        ev,
        aborted(0x1000, 0, SdoAbortCode::ReadOnly, AbortOrigin::Remote)
    );
    assert_eq!(d.od().u32(0x1000, 0), Some(0));
}

#[test]
fn abort_for_a_wrong_length() {
    let (mut bus, mut m, mut d) = booted();
    let ev = write(&mut bus, &mut m, &mut d, 0x1014, 0, vec![0x85, 0]);
    assert_eq!(
        ev,
        aborted(0x1014, 0, SdoAbortCode::LengthMismatch, AbortOrigin::Remote)
    );
    // Segmented with a wrong size: refused at initiate, before any segment.
    let ev = write(&mut bus, &mut m, &mut d, 0x1014, 0, vec![0; 9]);
    assert_eq!(
        ev,
        aborted(0x1014, 0, SdoAbortCode::LengthMismatch, AbortOrigin::Remote)
    );
    assert_eq!(d.od().u32(0x1014, 0), Some(0x85));
}

#[test]
fn sdo_timeout_when_the_device_is_stopped() {
    let (mut bus, mut m, mut d) = booted();
    m.nmt(NmtCommand::Stop, Some(node()));
    bus.settle(&mut [&mut m, &mut d]);
    assert_eq!(d.nmt_state(), NmtState::Stopped);
    let start = bus.now;
    m.upload(bus.now, node(), 0x1000, 0).unwrap();
    let (ev, at) = sdo_outcome(&mut bus, &mut m, &mut d);
    assert_eq!(
        ev,
        aborted(
            0x1000,
            0,
            SdoAbortCode::ProtocolTimedOut,
            AbortOrigin::Local
        )
    );
    assert_eq!(
        at.saturating_since(start),
        ms(100),
        "times out at exactly the SDO timeout"
    );
    let abort = bus.log.last().unwrap().2;
    assert_eq!(abort.std_id(), Some(0x605));
    assert_eq!(
        abort.data(),
        &[0x80, 0x00, 0x10, 0x00, 0x00, 0x00, 0x04, 0x05]
    );
}

#[test]
fn heartbeat_loss_is_detected_within_its_time() {
    let (mut bus, mut m, mut d) = booted();
    let ev = write(
        &mut bus,
        &mut m,
        &mut d,
        0x1017,
        0,
        50u16.to_le_bytes().to_vec(),
    );
    assert_eq!(
        ev,
        SdoClientEvent::Downloaded {
            index: 0x1017,
            sub: 0
        }
    );
    m.monitor(node(), ms(75));
    bus.advance(&mut [&mut m, &mut d], ms(1000));
    let beats = bus
        .log
        .iter()
        .filter(|(_, _, f)| f.std_id() == Some(0x705))
        .count();
    assert!(
        (19..=21).contains(&beats),
        "{beats} heartbeats in 1 s at 50 ms"
    );
    while let Some(e) = m.poll_event() {
        assert!(
            !matches!(e, MasterEvent::Heartbeat(HeartbeatEvent::Timeout(_))),
            "no loss while alive"
        );
    }
    let last_beat = bus
        .log
        .iter()
        .rev()
        .find(|(_, _, f)| f.std_id() == Some(0x705))
        .unwrap()
        .0;
    bus.disconnected.push(1);
    let mut lost_at = None;
    for _ in 0..200 {
        bus.advance(&mut [&mut m, &mut d], ms(1));
        while let Some(e) = m.poll_event() {
            if e == MasterEvent::Heartbeat(HeartbeatEvent::Timeout(node())) {
                lost_at.get_or_insert(bus.now);
            }
        }
    }
    let lost_at = lost_at.expect("heartbeat loss detected");
    assert!(
        lost_at <= last_beat + ms(75),
        "lost at {lost_at:?}, last beat {last_beat:?}"
    );
    assert!(lost_at > last_beat + ms(50), "not before a beat was missed");
    assert!(m.heartbeat_lost(node()));
}

fn entries(list: &[u32]) -> PdoMapping {
    PdoMapping::new(list.iter().map(|v| MappingEntry::from_u32(*v)))
}

#[test]
fn pdo_remapped_in_pre_operational_then_used_in_operational() {
    let (mut bus, mut m, mut d) = booted();
    let w = |bus: &mut Bus, m: &mut Master, d: &mut Device, i, s, v: Vec<u8>| {
        let ev = write(bus, m, d, i, s, v);
        assert_eq!(
            ev,
            SdoClientEvent::Downloaded { index: i, sub: s },
            "{i:04X}.{s}"
        );
    };
    // Changing a mapping of a valid PDO is refused.
    let ev = write(&mut bus, &mut m, &mut d, 0x1600, 0, vec![0]);
    assert_eq!(
        ev,
        aborted(
            0x1600,
            0,
            SdoAbortCode::DataTransferDeviceState,
            AbortOrigin::Remote
        )
    );
    // RPDO1: controlword + target velocity (CiA 301 §7.5.2.36 procedure).
    w(
        &mut bus,
        &mut m,
        &mut d,
        0x1400,
        1,
        (0x8000_0205u32).to_le_bytes().to_vec(),
    );
    w(&mut bus, &mut m, &mut d, 0x1600, 0, vec![0]);
    w(
        &mut bus,
        &mut m,
        &mut d,
        0x1600,
        1,
        0x6040_0010u32.to_le_bytes().to_vec(),
    );
    w(
        &mut bus,
        &mut m,
        &mut d,
        0x1600,
        2,
        0x60FF_0020u32.to_le_bytes().to_vec(),
    );
    // A non-mappable object is refused when the mapping is enabled.
    w(
        &mut bus,
        &mut m,
        &mut d,
        0x1600,
        3,
        0x6502_0008u32.to_le_bytes().to_vec(),
    );
    let ev = write(&mut bus, &mut m, &mut d, 0x1600, 0, vec![3]);
    assert_eq!(
        ev,
        aborted(0x1600, 0, SdoAbortCode::NotMappable, AbortOrigin::Remote)
    );
    w(&mut bus, &mut m, &mut d, 0x1600, 0, vec![2]);
    w(
        &mut bus,
        &mut m,
        &mut d,
        0x1400,
        1,
        0x0000_0205u32.to_le_bytes().to_vec(),
    );
    // TPDO1: statusword + velocity actual, on every SYNC.
    w(
        &mut bus,
        &mut m,
        &mut d,
        0x1800,
        1,
        0x8000_0185u32.to_le_bytes().to_vec(),
    );
    w(&mut bus, &mut m, &mut d, 0x1800, 2, vec![1]);
    w(&mut bus, &mut m, &mut d, 0x1A00, 0, vec![0]);
    w(
        &mut bus,
        &mut m,
        &mut d,
        0x1A00,
        1,
        0x6041_0010u32.to_le_bytes().to_vec(),
    );
    w(
        &mut bus,
        &mut m,
        &mut d,
        0x1A00,
        2,
        0x606C_0020u32.to_le_bytes().to_vec(),
    );
    w(&mut bus, &mut m, &mut d, 0x1A00, 0, vec![2]);
    w(
        &mut bus,
        &mut m,
        &mut d,
        0x1800,
        1,
        0x0000_0185u32.to_le_bytes().to_vec(),
    );

    let rpdo_map = entries(&[0x6040_0010, 0x60FF_0020]);
    let tpdo_map = entries(&[0x6041_0010, 0x606C_0020]);
    let rpdo = |cw: u16, v: i32| {
        let data = rpdo_map
            .pack_with(|e| {
                Ok(if e.index == 0x6040 {
                    cw.to_le_bytes().to_vec()
                } else {
                    v.to_le_bytes().to_vec()
                })
            })
            .unwrap();
        CanFrame::new(0x205, &data).unwrap()
    };
    // Still pre-operational: the RPDO is ignored.
    m.send(rpdo(0x000F, 1234));
    bus.settle(&mut [&mut m, &mut d]);
    assert_eq!(d.od().value(0x60FF, 0), Some(&Value::Integer32(0)));

    m.nmt(NmtCommand::Start, Some(node()));
    m.send(rpdo(0x000F, -4321));
    bus.settle(&mut [&mut m, &mut d]);
    assert_eq!(d.nmt_state(), NmtState::Operational);
    assert_eq!(d.od().value(0x60FF, 0), Some(&Value::Integer32(-4321)));
    assert_eq!(d.od().value(0x6040, 0), Some(&Value::Unsigned16(0x000F)));
    while d.poll_event().is_some() {}

    d.od_mut()
        .set(0x6041, 0, Value::Unsigned16(0x0237))
        .unwrap();
    d.od_mut().set(0x606C, 0, Value::Integer32(-77)).unwrap();
    m.start_sync(bus.now, SyncProducer::new(0x80, ms(10), 0).unwrap());
    bus.advance(&mut [&mut m, &mut d], ms(25));
    let mut tpdos = Vec::new();
    while let Some(e) = m.poll_event() {
        if let MasterEvent::Frame(f) = e {
            if f.std_id() == Some(0x185) {
                let mut got = (0u64, 0u64);
                tpdo_map
                    .unpack_with(f.data(), |e, raw| {
                        if e.index == 0x6041 {
                            got.0 = raw
                        } else {
                            got.1 = raw
                        }
                    })
                    .unwrap();
                tpdos.push((got.0 as u16, got.1 as u32 as i32));
            }
        }
    }
    assert_eq!(
        tpdos,
        vec![(0x0237, -77); 3],
        "one TPDO per SYNC at 0, 10, 20 ms"
    );
}

#[test]
fn cia402_sequence_through_a_fault_and_back() {
    let mut bus = Bus::new();
    let mut m = Master::new(ms(100));
    let mut od = drive_od();
    // Default PDOs: RPDO1 = controlword (event), TPDO1 = statusword (event, inhibit 1 ms).
    for (i, v) in [(0x1600, 0x6040_0010u32), (0x1A00, 0x6041_0010)] {
        od.set(i, 1, Value::Unsigned32(v)).unwrap();
        od.set(i, 0, Value::Unsigned8(1)).unwrap();
        let s = od.sub_mut(i, 1).unwrap();
        s.default = Some(drives::od::DefaultValue::fixed(Value::Unsigned32(v)));
        od.sub_mut(i, 0).unwrap().default =
            Some(drives::od::DefaultValue::fixed(Value::Unsigned8(1)));
    }
    od.sub_mut(0x1800, 3).unwrap().default =
        Some(drives::od::DefaultValue::fixed(Value::Unsigned16(10)));
    let mut drive = Cia402Node::new(node(), od, bus.now);
    m.nmt(NmtCommand::Start, Some(node()));
    bus.settle(&mut [&mut m, &mut drive]);
    assert_eq!(drive.device().nmt_state(), NmtState::Operational);

    let mut seq = Sequencer::new(ms(200));
    let mut seen = Vec::new();
    // The master's loop: read statuswords from TPDO1, answer with the sequencer's controlword.
    let mut run = |bus: &mut Bus,
                   m: &mut Master,
                   drive: &mut Cia402Node,
                   seq: &mut Sequencer,
                   steps: usize| {
        let mut events = Vec::new();
        for _ in 0..steps {
            bus.advance(&mut [m, drive], ms(1));
            let before = seq.controlword();
            while let Some(e) = m.poll_event() {
                match e {
                    MasterEvent::Frame(f) if f.std_id() == Some(0x185) => {
                        seq.handle_statusword(
                            bus.now,
                            Statusword(u16::from_le_bytes([f.data()[0], f.data()[1]])),
                        );
                    }
                    MasterEvent::Emcy { emcy, .. } => {
                        events.push(format!("emcy {:#06X}", emcy.code.0))
                    }
                    _ => {}
                }
            }
            seq.handle_timeout(bus.now);
            while let Some(e) = seq.poll_event() {
                match e {
                    SequencerEvent::StateChanged(s) => seen.push(s),
                    other => events.push(format!("{other:?}")),
                }
            }
            if seq.controlword() != before || bus.now == Instant::from_millis(1) {
                m.send(CanFrame::new(0x205, &seq.controlword().0.to_le_bytes()).unwrap());
            }
        }
        events
    };
    // The drive sends its statusword when entering operational; the sequencer needs one.
    seq.handle_statusword(bus.now, drive.drive().statusword());
    seq.request(bus.now, Goal::OperationEnabled);
    m.send(CanFrame::new(0x205, &seq.controlword().0.to_le_bytes()).unwrap());
    let ev = run(&mut bus, &mut m, &mut drive, &mut seq, 50);
    assert_eq!(ev, vec!["Reached(OperationEnabled)"]);
    assert_eq!(drive.drive().state(), DriveState::OperationEnabled);

    // A following error: the drive reacts, signals EMCY, and ends in Fault.
    drive.fault(bus.now, EmcyCode::FOLLOWING_ERROR);
    let ev = run(&mut bus, &mut m, &mut drive, &mut seq, 5);
    assert_eq!(ev, vec!["emcy 0x8611"]);
    drive.motion_stopped(bus.now);
    drive.clear_fault(bus.now);
    run(&mut bus, &mut m, &mut drive, &mut seq, 5);
    assert_eq!(seq.state(), Some(DriveState::Fault));
    assert_eq!(drive.device().od().u32(0x603F, 0), Some(0x8611));

    seq.request(bus.now, Goal::FaultReset);
    m.send(CanFrame::new(0x205, &seq.controlword().0.to_le_bytes()).unwrap());
    let ev = run(&mut bus, &mut m, &mut drive, &mut seq, 50);
    assert_eq!(ev, vec!["Reached(FaultReset)"]);
    seq.request(bus.now, Goal::OperationEnabled);
    m.send(CanFrame::new(0x205, &seq.controlword().0.to_le_bytes()).unwrap());
    let ev = run(&mut bus, &mut m, &mut drive, &mut seq, 50);
    assert_eq!(ev, vec!["Reached(OperationEnabled)"]);
    use DriveState::*;
    assert_eq!(
        seen,
        [
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            FaultReactionActive,
            Fault,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled
        ]
    );
}

#[test]
fn a_device_built_from_a_real_eds_serves_its_dictionary() {
    let path = format!(
        "{}/../tests/fixtures/eds/ros2_canopen-cia402_slave.eds",
        env!("CARGO_MANIFEST_DIR")
    );
    let eds =
        drives::eds::read_eds(&String::from_utf8_lossy(&std::fs::read(path).unwrap())).unwrap();
    let mut bus = Bus::new();
    let mut m = Master::new(ms(100));
    let mut d = Device::new(node(), eds.od);
    d.boot(bus.now);
    m.upload(bus.now, node(), 0x1018, 1).unwrap();
    let (ev, _) = sdo_outcome(&mut bus, &mut m, &mut d);
    assert_eq!(
        ev,
        SdoClientEvent::Uploaded {
            index: 0x1018,
            sub: 1,
            data: vec![0x55, 0x05, 0, 0]
        }
    );
    m.upload(bus.now, node(), 0x1014, 0).unwrap();
    let (ev, _) = sdo_outcome(&mut bus, &mut m, &mut d);
    assert_eq!(
        ev,
        SdoClientEvent::Uploaded {
            index: 0x1014,
            sub: 0,
            data: vec![0x85, 0, 0, 0]
        },
        "$NODEID+0x80"
    );
    // TPDO1 of the file: 6041h on every SYNC, COB-ID $NODEID+0x40000180.
    m.nmt(NmtCommand::Start, Some(node()));
    bus.settle(&mut [&mut m, &mut d]);
    d.od_mut()
        .set(0x6041, 0, Value::Unsigned16(0x0640))
        .unwrap();
    while m.poll_event().is_some() {}
    m.start_sync(bus.now, SyncProducer::new(0x80, ms(10), 0).unwrap());
    bus.advance(&mut [&mut m, &mut d], ms(5));
    let tpdo1 = core::iter::from_fn(|| m.poll_event())
        .find_map(|e| match e {
            MasterEvent::Frame(f) if f.std_id() == Some(0x185) => Some(f),
            _ => None,
        })
        .expect("TPDO1 on SYNC");
    assert_eq!(tpdo1.data(), &[0x40, 0x06]);
}
