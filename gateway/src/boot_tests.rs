//! The boot sequence against a real device-side state machine (drives' `Device` with the CiA
//! 402 objects), on a virtual clock: no sockets, no sleeping.
use std::time::Duration;

use drives::cia402::drive_objects;
use drives::device::{standard_objects, Device};
use drives::master::{Master, MasterEvent};
use drives::od::{AccessType, DataType, Object, ObjectDictionary, SubObject, Value};
use drives::pdo::PdoMapping;
use drives::{CanFrame, CanNode, Instant, NodeId};

use super::boot::*;
use crate::settings::validated::Identity;
use crate::supervision::{
    CommErrorReaction, NodeSupervision, SupervisionObject, ABORT_CONNECTION, CONSUMER_HEARTBEAT,
    ERROR_BEHAVIOUR,
};

fn node() -> NodeId {
    NodeId::new(5).unwrap()
}

fn drive(rated_mnm: u32, tpdos: u16) -> Device {
    let mut od = ObjectDictionary::new();
    standard_objects(&mut od, 4, tpdos);
    drive_objects(&mut od);
    od.insert(Object::var(
        0x6076,
        SubObject::new("Motor rated torque", DataType::Unsigned32, AccessType::Rw)
            .with_default(Value::Unsigned32(rated_mnm)),
    ));
    Device::new(node(), od)
}

fn cfg() -> BootConfig {
    BootConfig {
        node: node(),
        identity: None,
        heartbeat_ms: 100,
        cycle: Duration::from_millis(1),
        rated_torque_nm: 2.0,
        heater_tpdo_every: None,
        boot_timeout: Duration::from_millis(500),
        retries: 2,
        supervision: supervision(),
    }
}

fn supervision() -> NodeSupervision {
    NodeSupervision {
        master_node_id: 127,
        consumer_timeout_ms: Some(300),
        rpdo_deadline_ms: Some(10),
        reaction: Some(CommErrorReaction::QuickStop),
        quick_stop_decel_counts_s2: Some(500_000),
        allow_unsupervised: false,
    }
}

/// The drive of [`drive`] with the CiA 402 supervision objects a real drive has: 6007h, 6085h
/// and 1029h (1016h and 1400h sub 5 are in the standard objects).
fn supervised_drive() -> Device {
    let mut od = ObjectDictionary::new();
    standard_objects(&mut od, 4, 4);
    drive_objects(&mut od);
    od.insert(Object::var(
        0x6076,
        SubObject::new("Motor rated torque", DataType::Unsigned32, AccessType::Rw)
            .with_default(Value::Unsigned32(2000)),
    ));
    od.insert(Object::var(
        0x6007,
        SubObject::new(
            "Abort connection option code",
            DataType::Integer16,
            AccessType::Rw,
        )
        .with_default(Value::Integer16(1)),
    ));
    od.insert(Object::var(
        0x6085,
        SubObject::new(
            "Quick stop deceleration",
            DataType::Unsigned32,
            AccessType::Rw,
        )
        .with_default(Value::Unsigned32(1000)),
    ));
    od.insert(Object::compound(
        0x1029,
        "Error behaviour",
        drives::od::ObjectType::Array,
        [(
            1,
            SubObject::new("Communication error", DataType::Unsigned8, AccessType::Rw)
                .with_default(Value::Unsigned8(0)),
        )],
    ));
    Device::new(node(), od)
}

/// Runs master, boot and (optionally) device until the boot ends or 10 s pass.
fn run(
    dev: Option<&mut Device>,
    cfg: BootConfig,
    lose_first_sdo_answers: usize,
) -> (BootOutcome, Instant) {
    let (o, t, _) = run_noting(dev, cfg, lose_first_sdo_answers);
    (o, t)
}

/// [`run`], also returning the supervision objects the boot found missing.
fn run_noting(
    mut dev: Option<&mut Device>,
    cfg: BootConfig,
    lose_first_sdo_answers: usize,
) -> (BootOutcome, Instant, Vec<SupervisionObject>) {
    let mut master = Master::new(Duration::from_millis(100));
    let mut boot = Boot::new(cfg);
    let mut now = Instant::ZERO;
    let mut dropped = 0;
    boot.start(now, &mut master);
    while now < Instant::from_millis(10_000) {
        // Deliver every queued frame both ways until quiet.
        loop {
            let mut moved = false;
            while let Some(f) = master.poll_transmit() {
                moved = true;
                if let Some(d) = dev.as_deref_mut() {
                    d.handle_frame(now, &f);
                }
            }
            if let Some(d) = dev.as_deref_mut() {
                let out: Vec<CanFrame> = std::iter::from_fn(|| d.poll_transmit()).collect();
                for f in out {
                    moved = true;
                    let is_sdo_answer = f.std_id() == Some(0x580 + 5);
                    if is_sdo_answer && dropped < lose_first_sdo_answers {
                        dropped += 1;
                        continue;
                    }
                    master.handle_frame(now, &f);
                }
                while d.poll_event().is_some() {}
            }
            while let Some(ev) = master.poll_event() {
                boot.handle_event(now, &mut master, &ev);
            }
            if !moved {
                break;
            }
        }
        if let Some(o) = boot.outcome() {
            return (o.clone(), now, boot.missing_supervision().to_vec());
        }
        now = now + Duration::from_millis(1);
        master.handle_timeout(now);
        if let Some(d) = dev.as_deref_mut() {
            d.handle_timeout(now);
        }
        while let Some(ev) = master.poll_event() {
            boot.handle_event(now, &mut master, &ev);
        }
        boot.handle_timeout(now, &mut master);
    }
    panic!(
        "boot did not finish in 10 s of virtual time (step {:?})",
        boot.current_step()
    );
}

#[test]
fn a_drive_boots_configured_and_operational() {
    let mut d = drive(2000, 4);
    d.boot(Instant::ZERO);
    let (outcome, _) = run(Some(&mut d), cfg(), 0);
    assert_eq!(outcome, BootOutcome::Operational);
    assert_eq!(d.nmt_state(), drives::nmt::NmtState::Operational);
    let od = d.od();
    assert_eq!(od.int(0x6060, 0), Some(10), "CST");
    assert_eq!(od.u32(0x1017, 0), Some(100), "heartbeat");
    assert_eq!(od.u32(0x1400, 1), Some(0x205), "RPDO1 valid at 200h + node");
    assert_eq!(od.u32(0x1800, 1), Some(0x185));
    assert_eq!(od.u32(0x1801, 1), Some(0x285));
    assert_eq!(od.u32(0x1801, 2), Some(255));
    assert_eq!(
        od.u32(0x1801, 3),
        Some(100),
        "inhibit 10 ms in 100 us units"
    );
    assert_eq!(od.u32(0x1A00, 0), Some(2));
    assert_eq!(PdoMapping::from_od(od, 0x1600).len_bytes(), 4);
    assert_eq!(PdoMapping::from_od(od, 0x1A00).len_bytes(), 8);
    assert_eq!(PdoMapping::from_od(od, 0x1A01).len_bytes(), 4);
    assert_eq!(
        od.u32(0x1401, 1).map(|v| v >> 31),
        Some(1),
        "RPDO2 disabled"
    );
}

#[test]
fn missing_optional_objects_are_tolerated() {
    // Two TPDOs only and no 1006h: the disabling of TPDO3/4 and the cycle period are skipped.
    let mut d = drive(2000, 2);
    d.boot(Instant::ZERO);
    assert_eq!(run(Some(&mut d), cfg(), 0).0, BootOutcome::Operational);
}

#[test]
fn no_boot_up_is_reported_after_the_retries() {
    let (outcome, t) = run(None, cfg(), 0);
    match outcome {
        BootOutcome::Failed(BootError::NoBootUp {
            node: 5,
            tries: 3,
            timeout_ms: 500,
        }) => {}
        other => panic!("{other:?}"),
    }
    assert_eq!(t, Instant::from_millis(1500), "three tries of 500 ms");
    let text = BootOutcome::Failed(BootError::NoBootUp {
        node: 5,
        tries: 3,
        timeout_ms: 500,
    });
    assert!(format!("{text:?}").contains("NoBootUp"));
}

#[test]
fn a_wrong_identity_is_refused_by_name() {
    let mut d = drive(2000, 4);
    d.od_mut()
        .set(0x1018, 1, Value::Unsigned32(0x0000_0360))
        .unwrap();
    d.boot(Instant::ZERO);
    let mut c = cfg();
    c.identity = Some(Identity {
        vendor_id: 0x0000_0195,
        product_code: None,
        revision: None,
    });
    match run(Some(&mut d), c, 0).0 {
        BootOutcome::Failed(e @ BootError::Mismatch { .. }) => {
            let text = e.to_string();
            assert!(
                text.contains("vendor id is 864 (0x360), the configuration expects 405 (0x195)"),
                "{text}"
            );
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_rated_torque_that_disagrees_with_the_config_fails_the_boot() {
    let mut d = drive(1270, 4);
    d.boot(Instant::ZERO);
    match run(Some(&mut d), cfg(), 0).0 {
        BootOutcome::Failed(e @ BootError::Mismatch { .. }) => {
            assert!(
                e.to_string().contains("motor rated torque [mN m] is 1270"),
                "{e}"
            );
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn an_sdo_abort_is_reported_in_words() {
    // 6060h read-only: the mode write is refused with 06010002h.
    let mut d = drive(2000, 4);
    d.od_mut().sub_mut(0x6060, 0).unwrap().access = AccessType::Ro;
    d.boot(Instant::ZERO);
    match run(Some(&mut d), cfg(), 0).0 {
        BootOutcome::Failed(e @ BootError::Abort { .. }) => {
            let text = e.to_string();
            assert!(
                text.contains("write 6060h.00: SDO abort 0x06010002"),
                "{text}"
            );
            assert!(text.to_lowercase().contains("read only"), "{text}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn lost_sdo_answers_are_retried() {
    let mut d = drive(2000, 4);
    d.boot(Instant::ZERO);
    assert_eq!(run(Some(&mut d), cfg(), 2).0, BootOutcome::Operational);
    // More losses in a row than retries: the step fails with a timeout.
    let mut d = drive(2000, 4);
    d.boot(Instant::ZERO);
    match run(Some(&mut d), cfg(), 3).0 {
        BootOutcome::Failed(BootError::Timeout { tries: 3, .. }) => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn events_of_other_nodes_are_ignored() {
    let mut master = Master::new(Duration::from_millis(100));
    let mut boot = Boot::new(cfg());
    boot.start(Instant::ZERO, &mut master);
    let other = NodeId::new(6).unwrap();
    boot.handle_event(
        Instant::ZERO,
        &mut master,
        &MasterEvent::Heartbeat(drives::nmt::HeartbeatEvent::BootUp(other)),
    );
    assert_eq!(boot.current_step(), Some(&Step::ResetCommunication));
}

#[test]
fn a_heater_node_boots_with_its_temperature_tpdo_every_n_syncs() {
    let od = vcan_sim::objects::heater_od(&vcan_sim::objects::Identity::heater(), 1000);
    let mut d = Device::new(node(), od);
    d.boot(Instant::ZERO);
    let cfg = BootConfig {
        heater_tpdo_every: Some(7),
        ..cfg()
    };
    let (outcome, _) = run(Some(&mut d), cfg.clone(), 0);
    assert_eq!(outcome, BootOutcome::Operational);
    let od = d.od();
    assert_eq!(od.u32(0x1800, 1), Some(0x185), "TPDO1 valid at 180h + node");
    assert_eq!(od.u32(0x1800, 2), Some(7), "sent every 7th SYNC");
    assert_eq!(od.u32(0x1A00, 1), Some(0x6401_0110), "temperature");
    assert_eq!(od.u32(0x1600, 1), Some(0x6411_0110), "power");
    assert_eq!(od.u32(0x1400, 2), Some(1), "power applied at the next SYNC");
    assert_eq!(od.u32(0x1017, 0), Some(100));
    assert_eq!(d.nmt_state(), drives::nmt::NmtState::Operational);
    // A drive's objects are neither checked nor written.
    assert!(!plan(&cfg).iter().any(|s| matches!(
        s,
        Step::Check { index: 0x6076, .. } | Step::Write { index: 0x6060, .. }
    )));
}

#[test]
fn a_drive_is_told_to_watch_the_gateway_and_how_to_react() {
    let mut d = supervised_drive();
    d.boot(Instant::ZERO);
    let (outcome, _, missing) = run_noting(Some(&mut d), cfg(), 0);
    assert_eq!(outcome, BootOutcome::Operational);
    assert!(missing.is_empty(), "{missing:?}");
    let od = d.od();
    assert_eq!(
        od.u32(0x1016, 1),
        Some((127 << 16) | 300),
        "the gateway's heartbeat (node 127) watched with 300 ms"
    );
    assert_eq!(od.u32(0x1400, 5), Some(10), "torque RPDO deadline");
    assert_eq!(
        od.int(0x6007, 0),
        Some(3),
        "quick stop on a lost connection"
    );
    assert_eq!(od.u32(0x1029, 1), Some(1), "no NMT state change");
    assert_eq!(od.u32(0x6085, 0), Some(500_000), "quick stop deceleration");
    assert!(supervision().is_supervised(&missing));
}

#[test]
fn a_drive_without_the_supervision_objects_boots_and_names_them() {
    // drive() has 1016h and 1400h but neither 6007h nor 1029h (nor 6085h, which is optional).
    let mut d = drive(2000, 4);
    d.boot(Instant::ZERO);
    let (outcome, _, missing) = run_noting(Some(&mut d), cfg(), 0);
    assert_eq!(outcome, BootOutcome::Operational);
    assert_eq!(missing, vec![ABORT_CONNECTION, ERROR_BEHAVIOUR]);
    assert!(
        !supervision().is_supervised(&missing),
        "it would keep its torque: it must be refused"
    );
    assert!(!missing.contains(&CONSUMER_HEARTBEAT));
}
