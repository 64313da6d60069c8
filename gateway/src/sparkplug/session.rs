//! The edge node's side of Sparkplug B 3.0, without I/O: the death certificate of each MQTT
//! connection (bdSeq), the births, data on change, the message sequence and the commands.
//! [`super::run`] carries what it returns to and from the broker.
//!
//! - Every MQTT connection gets the next bdSeq (0 for the first, modulo 256); its NDEATH will
//!   and the NBIRTH sent on it carry the same value, so a host can tell whose death it is.
//! - NBIRTH has seq 0; every later message (DBIRTH, NDATA, DDATA) the next, modulo 256. A
//!   rebirth (the host's `Node Control/Rebirth` command) starts again at 0 with the same bdSeq.
//! - Births carry every metric with its name, alias and data type; data messages carry only
//!   the aliases and values of the metrics that changed beyond their deadband since they were
//!   last published, one message per device at most per call.
//! - Commands: `Node Control/Rebirth` (true) is carried out, and `Condition/Relearn baseline`
//!   (true) to an axis whose device takes it (`sparkplug.commands`). Any other NCMD metric and
//!   every other DCMD is refused and counted: the PLC stays in charge of the line.
use super::model::{Catalog, Inputs, Sample, Unit, BD_SEQ, REBIRTH, RELEARN};
use super::payload::{DataType, Metric, Payload, Value};

/// The Sparkplug B topic namespace.
pub const NAMESPACE: &str = "spBv1.0";

/// A message for the broker.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    pub topic: String,
    pub payload: Vec<u8>,
    /// QoS 1 (the death certificate); QoS 0 otherwise, as Sparkplug prescribes.
    pub at_least_once: bool,
}

/// What a received command asks for.
#[derive(Debug, Clone, PartialEq)]
pub enum CommandOutcome {
    /// `Node Control/Rebirth`: publish every birth again.
    Rebirth,
    /// `Condition/Relearn baseline` to an axis that takes it: `axis` in the process image,
    /// `device` its id.
    Relearn { axis: usize, device: String },
    /// Not carried out, for this reason.
    Refused(String),
    /// Not a command of this edge node (another node's, or not a command topic).
    NotOurs,
}

/// The session state of one edge node.
pub struct Session {
    group: String,
    edge: String,
    catalog: Catalog,
    /// bdSeq of the current (or last) connection.
    bd_seq: u64,
    connected_once: bool,
    /// The next message's seq.
    seq: u8,
    /// Per device and metric: the value last published (`None` before the first birth).
    last: Vec<Vec<Option<Sample>>>,
    /// Commands refused since the start.
    pub refused: u64,
}

impl Session {
    pub fn new(group: &str, edge: &str, catalog: Catalog) -> Self {
        let last = catalog
            .devices
            .iter()
            .map(|d| vec![None; d.metrics.len()])
            .collect();
        Self {
            group: group.to_string(),
            edge: edge.to_string(),
            catalog,
            bd_seq: 0,
            connected_once: false,
            seq: 0,
            last,
            refused: 0,
        }
    }

    pub fn catalog(&self) -> &Catalog {
        &self.catalog
    }

    /// The bdSeq of the current (or last) connection.
    pub fn bd_seq(&self) -> u64 {
        self.bd_seq
    }

    fn topic(&self, kind: &str, device: Option<&str>) -> String {
        match device {
            None => format!("{NAMESPACE}/{}/{kind}/{}", self.group, self.edge),
            Some(d) => format!("{NAMESPACE}/{}/{kind}/{}/{d}", self.group, self.edge),
        }
    }

    /// The topics to subscribe to before the births: this node's NCMD and its devices' DCMD.
    pub fn command_topics(&self) -> [String; 2] {
        [self.topic("NCMD", None), self.topic("DCMD", Some("+"))]
    }

    /// A new MQTT connection: the next bdSeq, and the NDEATH to register as its will.
    pub fn connect(&mut self, now_ms: u64) -> Outgoing {
        if self.connected_once {
            self.bd_seq = (self.bd_seq + 1) % 256;
        }
        self.connected_once = true;
        self.death(now_ms)
    }

    /// The NDEATH of the current connection (its will, and what a controlled stop publishes).
    pub fn death(&self, now_ms: u64) -> Outgoing {
        let payload = Payload {
            timestamp: Some(now_ms),
            metrics: vec![Metric {
                name: Some(BD_SEQ.into()),
                datatype: Some(DataType::UInt64 as u32),
                value: Some(Value::LongValue(self.bd_seq)),
                ..Default::default()
            }],
            ..Default::default()
        };
        Outgoing {
            topic: self.topic("NDEATH", None),
            payload: payload.to_bytes(),
            at_least_once: true,
        }
    }

    fn next_seq(&mut self) -> u64 {
        let s = self.seq;
        self.seq = self.seq.wrapping_add(1);
        u64::from(s)
    }

    /// The value of metric `m` of device `d` now (bdSeq is the session's).
    fn value(&self, d: usize, m: usize, inputs: &Inputs) -> Sample {
        let def = &self.catalog.devices[d].metrics[m];
        if d == 0 && def.name == BD_SEQ {
            Sample::U64(self.bd_seq)
        } else {
            def.read(inputs)
        }
    }

    /// NBIRTH (seq 0), then a DBIRTH per device: every metric with name, alias and type.
    pub fn births(&mut self, inputs: &Inputs, now_ms: u64) -> Vec<Outgoing> {
        self.seq = 0;
        let mut out = Vec::with_capacity(self.catalog.devices.len());
        for d in 0..self.catalog.devices.len() {
            let n = self.catalog.devices[d].metrics.len();
            let mut metrics = Vec::with_capacity(n);
            for m in 0..n {
                let v = self.value(d, m, inputs);
                let def = &self.catalog.devices[d].metrics[m];
                metrics.push(metric(Some(&def.name), def.alias, def.datatype, &v));
                self.last[d][m] = Some(v);
            }
            out.push(self.message(d, ("NBIRTH", "DBIRTH"), metrics, now_ms));
        }
        out
    }

    /// Device `d`'s next message (the node's `kinds.0`, a device's `kinds.1`), with the next
    /// seq.
    fn message(
        &mut self,
        d: usize,
        kinds: (&str, &str),
        metrics: Vec<Metric>,
        now_ms: u64,
    ) -> Outgoing {
        let payload = Payload {
            timestamp: Some(now_ms),
            metrics,
            seq: Some(self.next_seq()),
            ..Default::default()
        };
        let topic = match &self.catalog.devices[d].id {
            None => self.topic(kinds.0, None),
            Some(id) => self.topic(kinds.1, Some(id)),
        };
        Outgoing {
            topic,
            payload: payload.to_bytes(),
            at_least_once: false,
        }
    }

    /// NDATA/DDATA with the metrics that changed beyond their deadband since last published
    /// (none before the births). A device with no change sends nothing.
    pub fn data(&mut self, inputs: &Inputs, now_ms: u64) -> Vec<Outgoing> {
        let mut out = Vec::new();
        for d in 0..self.catalog.devices.len() {
            let mut metrics = Vec::new();
            for m in 0..self.catalog.devices[d].metrics.len() {
                let Some(last) = &self.last[d][m] else {
                    continue;
                };
                let v = self.value(d, m, inputs);
                let def = &self.catalog.devices[d].metrics[m];
                if v.changed_from(last, def.deadband) {
                    metrics.push(metric(None, def.alias, def.datatype, &v));
                    self.last[d][m] = Some(v);
                }
            }
            if !metrics.is_empty() {
                out.push(self.message(d, ("NDATA", "DDATA"), metrics, now_ms));
            }
        }
        out
    }

    /// A message received on `topic`: a command to this node or one of its devices.
    pub fn command(&mut self, topic: &str, raw: &[u8]) -> CommandOutcome {
        let outcome = self.judge(topic, raw);
        if matches!(outcome, CommandOutcome::Refused(_)) {
            self.refused += 1;
        }
        outcome
    }

    fn judge(&self, topic: &str, raw: &[u8]) -> CommandOutcome {
        let parts: Vec<&str> = topic.split('/').collect();
        let ours = parts.len() >= 4
            && parts[0] == NAMESPACE
            && parts[1] == self.group
            && parts[3] == self.edge;
        if !ours {
            return CommandOutcome::NotOurs;
        }
        let payload = match Payload::from_bytes(raw) {
            Ok(p) => p,
            Err(e) => {
                return CommandOutcome::Refused(format!(
                    "the payload is not a Sparkplug B payload ({e})"
                ))
            }
        };
        match (parts[2], parts.len()) {
            ("NCMD", 4) => {}
            ("DCMD", 5) => return self.device_command(parts[4], &payload),
            _ => return CommandOutcome::NotOurs,
        }
        let rebirth_alias = self.catalog.devices[0]
            .metrics
            .iter()
            .find(|m| m.name == REBIRTH)
            .map(|m| m.alias);
        let mut rebirth = false;
        let mut others = Vec::new();
        for m in &payload.metrics {
            let is_rebirth = m.name.as_deref() == Some(REBIRTH)
                || (m.name.is_none() && m.alias.is_some() && m.alias == rebirth_alias);
            match (is_rebirth, &m.value) {
                (true, Some(Value::BooleanValue(true))) => rebirth = true,
                (true, _) => others.push(format!("{REBIRTH} with a value other than true")),
                (false, _) => others.push(metric_name(m, &self.catalog, Some(0))),
            }
        }
        if !others.is_empty() {
            return CommandOutcome::Refused(format!(
                "only {REBIRTH} = true is accepted; refused: {}",
                others.join(", ")
            ));
        }
        if rebirth {
            CommandOutcome::Rebirth
        } else {
            CommandOutcome::Refused("an NCMD without metrics".into())
        }
    }
}

impl Session {
    /// A DCMD: a relearn to an axis that takes it; anything else is refused.
    fn device_command(&self, id: &str, payload: &Payload) -> CommandOutcome {
        let found = self.catalog.find(Some(id));
        let refuse = |what: &str| {
            CommandOutcome::Refused(format!(
                "{what} (DCMD to {id} for {}): the PLC is in charge of the line",
                names(payload, &self.catalog, found)
            ))
        };
        let Some(d) = found else {
            return refuse("no such device");
        };
        let device = &self.catalog.devices[d];
        let (Unit::Axis(axis), true) = (device.unit, device.takes_relearn) else {
            return refuse("device commands are not accepted here");
        };
        let alias = device
            .metrics
            .iter()
            .find(|m| m.name == RELEARN)
            .map(|m| m.alias);
        let all_relearn = !payload.metrics.is_empty()
            && payload.metrics.iter().all(|m| {
                let named = m.name.as_deref() == Some(RELEARN)
                    || (m.name.is_none() && m.alias.is_some() && m.alias == alias);
                named && m.value == Some(Value::BooleanValue(true))
            });
        if all_relearn {
            CommandOutcome::Relearn {
                axis,
                device: id.to_string(),
            }
        } else {
            refuse(&format!("only {RELEARN} = true is accepted"))
        }
    }
}

/// A command metric's name, or its alias' name in the device, for a log line.
fn metric_name(m: &Metric, catalog: &Catalog, device: Option<usize>) -> String {
    if let Some(n) = &m.name {
        return format!("{n:?}");
    }
    let known = device.and_then(|d| {
        catalog.devices[d]
            .metrics
            .iter()
            .find(|def| Some(def.alias) == m.alias)
    });
    match (known, m.alias) {
        (Some(def), _) => format!("{:?}", def.name),
        (None, Some(a)) => format!("alias {a}"),
        (None, None) => "a metric without name or alias".into(),
    }
}

fn names(p: &Payload, catalog: &Catalog, device: Option<usize>) -> String {
    if p.metrics.is_empty() {
        return "no metric".into();
    }
    p.metrics
        .iter()
        .map(|m| metric_name(m, catalog, device))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A metric of a payload: with its name and type in births, the alias alone in data.
fn metric(name: Option<&str>, alias: u64, datatype: DataType, v: &Sample) -> Metric {
    let value = match v {
        Sample::Bool(b) => Some(Value::BooleanValue(*b)),
        Sample::U16(u) => Some(Value::IntValue((*u).into())),
        Sample::U32(u) => Some(Value::IntValue(*u)),
        Sample::U64(u) => Some(Value::LongValue(*u)),
        Sample::I32(i) => Some(Value::IntValue(*i as u32)),
        // A figure that is not a number has no value: published as null.
        Sample::F64(f) if f.is_nan() => None,
        Sample::F64(f) => Some(Value::DoubleValue(*f)),
        Sample::Text(s) => Some(Value::StringValue((*s).to_string())),
        Sample::String(s) => Some(Value::StringValue(s.clone())),
    };
    Metric {
        name: name.map(str::to_string),
        alias: Some(alias),
        datatype: name.is_some().then_some(datatype as u32),
        is_null: value.is_none().then_some(true),
        value,
        ..Default::default()
    }
}
