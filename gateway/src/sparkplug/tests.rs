//! The edge node's protocol state, deterministically: births, bdSeq, seq, deadbands, commands.
use std::collections::HashSet;

use super::model::{Catalog, Commands, Deadbands, Inputs, BD_SEQ, REBIRTH, RELEARN};
use super::payload::{DataType, Metric, Payload, Value};
use super::session::{CommandOutcome, Outgoing, Session};
use crate::image::{ProcessImage, StatusSnapshot};
use crate::metrics::{AxisLabels, Figures, HeaterLabels, Layout};

fn layout() -> Layout {
    Layout {
        gateway: "line-3".into(),
        modbus: true,
        buses: vec!["can0".into()],
        axes: vec![
            AxisLabels {
                bus: "can0".into(),
                name: "film".into(),
                user_units_per_rad: 1.0,
                monitored: true,
            },
            AxisLabels {
                bus: "can0".into(),
                name: "jaw".into(),
                user_units_per_rad: 1.0,
                monitored: false,
            },
        ],
        groups: vec![],
        heaters: vec![HeaterLabels {
            bus: "can0".into(),
            name: "sealer".into(),
        }],
    }
}

fn session() -> Session {
    Session::new(
        "plant",
        "line-3",
        Catalog::new(&layout(), Deadbands::default()),
    )
}

fn snapshot() -> StatusSnapshot {
    (*ProcessImage::with_units(2, 0, 1, 1).status()).clone()
}

fn births(s: &mut Session, snap: &StatusSnapshot) -> Vec<Outgoing> {
    let figures = Figures::default();
    s.births(
        &Inputs {
            snap,
            figures: &figures,
            commands_refused: 0,
        },
        1000,
    )
}

fn data(s: &mut Session, snap: &StatusSnapshot) -> Vec<Outgoing> {
    let figures = Figures::default();
    s.data(
        &Inputs {
            snap,
            figures: &figures,
            commands_refused: 0,
        },
        2000,
    )
}

fn decode(o: &Outgoing) -> Payload {
    Payload::from_bytes(&o.payload).expect("a payload the edge node wrote decodes")
}

fn bd_seq_of(p: &Payload) -> u64 {
    let m = p
        .metrics
        .iter()
        .find(|m| m.name.as_deref() == Some(BD_SEQ))
        .expect("bdSeq");
    match m.value {
        Some(Value::LongValue(v)) => v,
        ref v => panic!("bdSeq is {v:?}"),
    }
}

#[test]
fn births_name_alias_and_type_every_metric_with_aliases_unique_across_the_node() {
    let mut s = session();
    let will = s.connect(0);
    assert_eq!(will.topic, "spBv1.0/plant/NDEATH/line-3");
    assert!(will.at_least_once, "the will is QoS 1");
    let out = births(&mut s, &snapshot());
    let topics: Vec<&str> = out.iter().map(|o| o.topic.as_str()).collect();
    assert_eq!(
        topics,
        [
            "spBv1.0/plant/NBIRTH/line-3",
            "spBv1.0/plant/DBIRTH/line-3/bus_can0",
            "spBv1.0/plant/DBIRTH/line-3/film",
            "spBv1.0/plant/DBIRTH/line-3/jaw",
            "spBv1.0/plant/DBIRTH/line-3/sealer",
        ]
    );
    let mut aliases = HashSet::new();
    for (k, o) in out.iter().enumerate() {
        assert!(!o.at_least_once, "births are QoS 0");
        let p = decode(o);
        assert_eq!(p.seq, Some(k as u64), "NBIRTH is seq 0, the DBIRTHs follow");
        assert_eq!(p.timestamp, Some(1000));
        assert!(!p.metrics.is_empty());
        for m in &p.metrics {
            assert!(m.name.is_some() && m.datatype.is_some(), "{m:?}");
            assert!(aliases.insert(m.alias.expect("an alias")), "{m:?}");
        }
    }
    let nbirth = decode(&out[0]);
    assert_eq!(bd_seq_of(&nbirth), bd_seq_of(&decode(&will)));
    let rebirth = nbirth
        .metrics
        .iter()
        .find(|m| m.name.as_deref() == Some(REBIRTH))
        .expect("the rebirth metric");
    assert_eq!(rebirth.value, Some(Value::BooleanValue(false)));
    assert_eq!(rebirth.datatype, Some(DataType::Boolean as u32));
    let film = decode(&out[2]);
    for name in [
        "Position",
        "Following error",
        "Torque/Command",
        "Friction/Sigma0",
        "Condition/State",
        "Fault code",
    ] {
        assert!(
            film.metrics.iter().any(|m| m.name.as_deref() == Some(name)),
            "{name}"
        );
    }
}

#[test]
fn every_connection_gets_the_next_bd_seq_in_its_will_and_its_birth() {
    let mut s = session();
    let mut seen = Vec::new();
    for _ in 0..258 {
        let will = s.connect(0);
        let birth = births(&mut s, &snapshot());
        let (w, b) = (bd_seq_of(&decode(&will)), bd_seq_of(&decode(&birth[0])));
        assert_eq!(w, b);
        assert_eq!(s.death(5).payload, s.death(5).payload);
        seen.push(w);
    }
    assert_eq!(&seen[..3], &[0, 1, 2]);
    assert_eq!(&seen[255..], &[255, 0, 1], "bdSeq runs 0 to 255");
    let death = decode(&s.death(7));
    assert_eq!(death.seq, None, "NDEATH has no seq");
    assert_eq!(death.metrics.len(), 1);
}

#[test]
fn data_carries_only_what_moved_beyond_its_deadband_by_alias() {
    let mut s = session();
    s.connect(0);
    let mut snap = snapshot();
    let b = births(&mut s, &snap);
    let film_birth = decode(&b[2]);
    let alias = |name: &str| {
        film_birth
            .metrics
            .iter()
            .find(|m| m.name.as_deref() == Some(name))
            .and_then(|m| m.alias)
            .unwrap()
    };
    assert!(data(&mut s, &snap).is_empty(), "nothing changed");
    snap.axes[0].actual_position = 0.004; // below the 0.01 deadband
    assert!(data(&mut s, &snap).is_empty());
    snap.axes[0].actual_position = 0.012;
    snap.axes[0].torque_command = 0.5;
    let out = data(&mut s, &snap);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].topic, "spBv1.0/plant/DDATA/line-3/film");
    let p = decode(&out[0]);
    assert_eq!(p.seq, Some(5), "after NBIRTH 0 and four DBIRTHs");
    let mut got: Vec<(Option<u64>, Option<Value>)> = p
        .metrics
        .iter()
        .map(|m| {
            assert!(
                m.name.is_none() && m.datatype.is_none(),
                "data by alias: {m:?}"
            );
            (m.alias, m.value.clone())
        })
        .collect();
    got.sort_by_key(|(a, _)| *a);
    let mut want = vec![
        (Some(alias("Position")), Some(Value::DoubleValue(0.012))),
        (Some(alias("Torque/Command")), Some(Value::DoubleValue(0.5))),
    ];
    want.sort_by_key(|(a, _)| *a);
    assert_eq!(got, want);
    // Compared with what was published: 0.012 + 0.009 is still inside the deadband.
    snap.axes[0].actual_position = 0.021;
    assert!(data(&mut s, &snap).is_empty());
    // A flag and a NaN: any change; the NaN is published as null.
    snap.axes[1].status = crate::image::status_bits::FAULT;
    snap.heaters[0].temperature_c = f64::NAN;
    let out = data(&mut s, &snap);
    let topics: Vec<&str> = out.iter().map(|o| o.topic.as_str()).collect();
    assert_eq!(
        topics,
        [
            "spBv1.0/plant/DDATA/line-3/jaw",
            "spBv1.0/plant/DDATA/line-3/sealer"
        ]
    );
    let sealer = decode(&out[1]);
    assert_eq!(sealer.metrics.len(), 1);
    assert_eq!(sealer.metrics[0].is_null, Some(true));
    assert_eq!(sealer.metrics[0].value, None);
    // Condition monitoring: the friction alarm reaches the plant's systems in words.
    snap.axes[0].friction_condition = 3;
    let out = data(&mut s, &snap);
    assert_eq!(out.len(), 1);
    let p = decode(&out[0]);
    assert_eq!(p.metrics[0].alias, Some(alias("Condition/State")));
    assert_eq!(p.metrics[0].value, Some(Value::StringValue("alarm".into())));
}

#[test]
fn seq_wraps_after_255_and_a_rebirth_starts_it_again() {
    let mut s = session();
    s.connect(0);
    let mut snap = snapshot();
    births(&mut s, &snap);
    let mut last = 4;
    for k in 0..300 {
        snap.axes[0].actual_position = f64::from(k + 1);
        let out = data(&mut s, &snap);
        assert_eq!(out.len(), 1);
        let seq = decode(&out[0]).seq.unwrap();
        assert_eq!(seq, (last + 1) % 256);
        last = seq;
    }
    let again = births(&mut s, &snap);
    assert_eq!(decode(&again[0]).seq, Some(0));
    assert_eq!(decode(&again[4]).seq, Some(4));
}

fn command(name: Option<&str>, alias: Option<u64>, value: Value) -> Vec<u8> {
    Payload {
        timestamp: Some(1),
        metrics: vec![Metric {
            name: name.map(str::to_string),
            alias,
            datatype: Some(DataType::Boolean as u32),
            value: Some(value),
            ..Default::default()
        }],
        ..Default::default()
    }
    .to_bytes()
}

#[test]
fn only_a_rebirth_is_carried_out_every_other_command_is_refused_and_counted() {
    let mut s = session();
    let ncmd = "spBv1.0/plant/NCMD/line-3";
    assert_eq!(
        s.command(
            ncmd,
            &command(Some(REBIRTH), None, Value::BooleanValue(true))
        ),
        CommandOutcome::Rebirth
    );
    // By alias, as a host that took it from the NBIRTH may send it.
    let alias = s.catalog().devices[0]
        .metrics
        .iter()
        .find(|m| m.name == REBIRTH)
        .unwrap()
        .alias;
    assert_eq!(
        s.command(ncmd, &command(None, Some(alias), Value::BooleanValue(true))),
        CommandOutcome::Rebirth
    );
    assert_eq!(s.refused, 0);
    let refused = [
        (
            ncmd,
            command(Some(REBIRTH), None, Value::BooleanValue(false)),
        ),
        (
            ncmd,
            command(Some("Node Control/Reboot"), None, Value::BooleanValue(true)),
        ),
        (
            "spBv1.0/plant/DCMD/line-3/film",
            command(Some("Enabled"), None, Value::BooleanValue(true)),
        ),
        (ncmd, vec![0x12, 0xFF, 0x01]),
        (ncmd, Payload::default().to_bytes()),
    ];
    for (k, (topic, raw)) in refused.iter().enumerate() {
        match s.command(topic, raw) {
            CommandOutcome::Refused(why) => assert!(!why.is_empty()),
            other => panic!("{topic} {k}: {other:?}"),
        }
        assert_eq!(s.refused, k as u64 + 1);
    }
    for topic in [
        "spBv1.0/plant/NCMD/line-4",
        "spBv1.0/other/NCMD/line-3",
        "spBv1.0/plant/NDATA/line-3",
    ] {
        assert_eq!(
            s.command(
                topic,
                &command(Some(REBIRTH), None, Value::BooleanValue(true))
            ),
            CommandOutcome::NotOurs
        );
    }
    assert_eq!(s.refused, 5, "another node's messages are not refusals");
}

#[test]
fn every_shipped_configuration_is_a_valid_set_of_sparkplug_devices() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let mut checked = 0;
    // The gateway's configurations (sim*.toml are vcan-sim's).
    for name in ["demo", "gateway", "gateway-cell", "flow-wrapper"] {
        let path = dir.join(format!("{name}.toml"));
        let settings = crate::settings::Settings::load(&path).expect("a shipped config loads");
        let catalog = Catalog::new(&Layout::new(&settings), Deadbands::default());
        let ids: Vec<&str> = catalog.device_ids().collect();
        let unique: HashSet<&str> = ids.iter().copied().collect();
        assert_eq!(ids.len(), unique.len(), "{}: {ids:?}", path.display());
        assert!(ids
            .iter()
            .all(|i| crate::settings::validated::sparkplug_id_problem(i).is_none()));
        checked += 1;
    }
    assert_eq!(checked, 4);
}

#[test]
fn a_relearn_is_taken_by_a_monitored_axis_only_where_the_configuration_allows_it() {
    let dcmd = |device: &str| format!("spBv1.0/plant/DCMD/line-3/{device}");
    let relearn = command(Some(RELEARN), None, Value::BooleanValue(true));
    // Not allowed: refused like any device command, and not in the births.
    let mut s = session();
    assert!(matches!(
        s.command(&dcmd("film"), &relearn),
        CommandOutcome::Refused(_)
    ));
    assert!(s.catalog().devices[2]
        .metrics
        .iter()
        .all(|m| m.name != RELEARN));
    // Allowed: in the monitored axis' birth (false), carried out by name and by alias.
    let catalog =
        Catalog::with_commands(&layout(), Deadbands::default(), Commands { relearn: true });
    let mut s = Session::new("plant", "line-3", catalog);
    s.connect(0);
    let b = births(&mut s, &snapshot());
    let film = decode(&b[2]);
    let m = film
        .metrics
        .iter()
        .find(|m| m.name.as_deref() == Some(RELEARN))
        .expect("the command is in the film's birth");
    assert_eq!(m.value, Some(Value::BooleanValue(false)));
    let alias = m.alias;
    let want = CommandOutcome::Relearn {
        axis: 0,
        device: "film".into(),
    };
    assert_eq!(s.command(&dcmd("film"), &relearn), want);
    assert_eq!(
        s.command(
            &dcmd("film"),
            &command(None, alias, Value::BooleanValue(true))
        ),
        want
    );
    assert!(
        decode(&b[3])
            .metrics
            .iter()
            .all(|m| m.name.as_deref() != Some(RELEARN)),
        "the jaw has no condition monitoring"
    );
    assert_eq!(s.refused, 0);
    for (device, raw) in [
        ("jaw", relearn.clone()),
        (
            "film",
            command(Some(RELEARN), None, Value::BooleanValue(false)),
        ),
        (
            "film",
            command(Some("Enabled"), None, Value::BooleanValue(true)),
        ),
        ("sealer", relearn.clone()),
        ("nobody", relearn.clone()),
    ] {
        assert!(
            matches!(s.command(&dcmd(device), &raw), CommandOutcome::Refused(_)),
            "{device}"
        );
    }
    assert_eq!(s.refused, 5);
}
