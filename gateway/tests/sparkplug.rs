//! The Sparkplug B edge node of a real `linegate run` (the shipped demo, `[sparkplug]` set by
//! the environment) against a real broker (Debian's mosquitto, started here on a loopback
//! port) and a third-party host application (pysparkplug on paho-mqtt, `tests/py/
//! sparkplug_host.py`), which decodes every payload and resolves every alias against the
//! births it has seen:
//!
//! - NBIRTH (seq 0, bdSeq, `Node Control/Rebirth`) and a DBIRTH per bus, axis, group and
//!   heater; DDATA by alias, decodable against the births; seq without a gap, modulo 256;
//! - a rebirth asked for by the host; a device command refused (log, counter) and not carried
//!   out;
//! - the broker killed and started again: the PLC is served meanwhile and the bus cycles, and
//!   the node comes back with the next bdSeq;
//! - the gateway killed (SIGKILL): the broker publishes its NDEATH, with the bdSeq of its last
//!   birth; a controlled stop (SIGTERM) publishes its own.
//!
//! The tools come from the project's scripts, through the environment `scripts/test` sets:
//! `LINEGATE_MOSQUITTO` (scripts/mqtt-deps) and `LINEGATE_PYTHON` (scripts/python-deps).
//! Without them this test fails; it never skips.
use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use common::gateway::{run_json, tool, Collected};
use serde_json::Value;

mod common;

const GROUP: &str = "plant";
const EDGE: &str = "line-7";
const LIMIT: Duration = Duration::from_secs(60);

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("linegate-sparkplug-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A mosquitto on a loopback port of its own, which can be killed and started again there.
struct Broker {
    bin: String,
    port: u16,
    conf: PathBuf,
    child: Option<Child>,
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

impl Broker {
    /// A broker with a plain listener on `port`, and `more` configuration after it.
    fn start(bin: String, dir: &Path) -> Self {
        Self::with(bin, dir, "")
    }

    fn with(bin: String, dir: &Path, more: &str) -> Self {
        let port = free_port();
        let conf = dir.join("mosquitto.conf");
        std::fs::write(
            &conf,
            format!("per_listener_settings false\nallow_anonymous true\npersistence false\nlistener {port} 127.0.0.1\n{more}"),
        )
        .unwrap();
        let mut b = Self {
            bin,
            port,
            conf,
            child: None,
        };
        b.up();
        b
    }

    fn up(&mut self) {
        let child = Command::new(&self.bin)
            .arg("-c")
            .arg(&self.conf)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start mosquitto");
        self.child = Some(child);
        let t0 = Instant::now();
        while TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            if let Some(Ok(Some(status))) = self.child.as_mut().map(Child::try_wait) {
                panic!("mosquitto ended ({status}) on port {}", self.port);
            }
            assert!(
                t0.elapsed() < LIMIT,
                "mosquitto does not listen on {}",
                self.port
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Broker {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The third-party host application: its JSON lines, and its stdin for commands.
struct Host {
    child: Child,
    stdin: ChildStdin,
    lines: Receiver<Value>,
    /// Every line received so far.
    seen: Vec<Value>,
}

impl Host {
    fn start(python: &str, port: u16) -> Self {
        let mut child = Command::new(python)
            .arg(root().join("tests/py/sparkplug_host.py"))
            .args([
                "--host",
                "127.0.0.1",
                "--port",
                &port.to_string(),
                "--group",
                GROUP,
            ])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start the Sparkplug host");
        let stdin = child.stdin.take().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(stdout).lines().map_while(Result::ok) {
                let v: Value = serde_json::from_str(&l)
                    .unwrap_or_else(|e| panic!("the host printed {l:?}, not JSON: {e}"));
                if tx.send(v).is_err() {
                    break;
                }
            }
        });
        Self {
            child,
            stdin,
            lines,
            seen: Vec::new(),
        }
    }

    /// Sends a command and waits for the host to say it was published.
    fn send(&mut self, line: &str) {
        self.write(line);
        let l = line.to_string();
        self.wait(&format!("sent {line:?}"), |v| {
            v["event"] == "sent" && v["line"] == l.as_str()
        });
    }

    /// Sends a command without waiting: what the host prints next is left for `wait`.
    fn write(&mut self, line: &str) {
        writeln!(self.stdin, "{line}").unwrap();
        self.stdin.flush().unwrap();
    }

    /// The next line satisfying `want` (lines before it are kept in `seen`).
    fn wait(&mut self, what: &str, want: impl Fn(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            let left = LIMIT.saturating_sub(t0.elapsed());
            match self.lines.recv_timeout(left) {
                Ok(v) => {
                    assert_ne!(v["type"], "error", "the host could not decode: {v}");
                    self.seen.push(v.clone());
                    if want(&v) {
                        return v;
                    }
                }
                Err(RecvTimeoutError::Timeout) => panic!(
                    "the host saw no {what} within {LIMIT:?}; the last it saw:\n{}",
                    tail(&self.seen)
                ),
                Err(RecvTimeoutError::Disconnected) => {
                    panic!("the host ended before {what}:\n{}", tail(&self.seen))
                }
            }
        }
    }

    /// The next message of `kind` from our edge node (and `device`, if given).
    fn message(&mut self, kind: &str, device: Option<&str>) -> Value {
        let what = format!("{kind} of {EDGE}/{device:?}");
        self.wait(&what, |v| {
            v["type"] == kind && v["edge"] == EDGE && device.is_none_or(|d| v["device"] == d)
        })
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn tail(seen: &[Value]) -> String {
    let from = seen.len().saturating_sub(15);
    seen[from..]
        .iter()
        .map(|v| {
            let mut s = v.to_string();
            s.truncate(300);
            s
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// `linegate run` on the demo with the edge node set by environment; its stderr collected.
struct Linegate {
    process: Collected,
}

impl Linegate {
    fn start(dir: &Path, port: u16) -> Self {
        Self::with(dir, &format!("mqtt://127.0.0.1:{port}"), &[])
    }

    fn with(dir: &Path, broker: &str, env: &[(&str, &str)]) -> Self {
        let config = dir.join("demo.toml");
        std::fs::copy(root().join("config/demo.toml"), &config).unwrap();
        let mut cmd = run_json(&config);
        cmd.envs([
            ("LINEGATE__MODBUS__LISTEN", "127.0.0.1:0"),
            ("LINEGATE__SPARKPLUG__BROKER", broker),
            ("LINEGATE__SPARKPLUG__GROUP_ID", GROUP),
            ("LINEGATE__SPARKPLUG__EDGE_NODE_ID", EDGE),
            ("LINEGATE__SPARKPLUG__RECONNECT_MIN_MS", "100"),
            ("LINEGATE__SPARKPLUG__RECONNECT_MAX_MS", "400"),
        ])
        .envs(env.iter().copied());
        Self {
            process: Collected::spawn(cmd),
        }
    }

    fn wait_for(&self, needle: &str) -> String {
        self.process.wait_for(&[needle], LIMIT)
    }

    fn modbus(&self) -> SocketAddr {
        self.process.address("modbus: listening on ", LIMIT)
    }

    fn signal(&self, sig: i32) {
        // SAFETY: a plain kill(2) of our own child, which has not been waited for.
        assert_eq!(
            unsafe { libc::kill(self.process.child.id() as i32, sig) },
            0
        );
    }
}

/// `gateway.cycle_counter` (input registers 8-9) over a raw Modbus/TCP request.
fn cycle_counter(plc: SocketAddr) -> u32 {
    let mut s = TcpStream::connect(plc).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s.write_all(&[0, 1, 0, 0, 0, 6, 1, 4, 0, 8, 0, 2]).unwrap();
    let mut r = [0u8; 13];
    s.read_exact(&mut r).unwrap();
    assert_eq!(r[7], 4, "an answer, not an exception: {r:?}");
    u32::from_be_bytes([r[9], r[10], r[11], r[12]])
}

fn metric<'a>(msg: &'a Value, name: &str) -> Option<&'a Value> {
    msg["metrics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == name)
}

fn bd_seq(msg: &Value) -> u64 {
    metric(msg, "bdSeq").unwrap_or_else(|| panic!("no bdSeq in {msg}"))["value"]
        .as_u64()
        .unwrap()
}

/// The device ids the demo's edge node has: a bus_<name> per bus, then its units' names.
fn demo_devices() -> Vec<String> {
    let settings = linegate::settings::Settings::load(&root().join("config/demo.toml")).unwrap();
    let catalog = linegate::sparkplug::model::Catalog::new(
        &linegate::metrics::Layout::new(&settings),
        linegate::sparkplug::Deadbands::default(),
    );
    catalog.device_ids().map(str::to_string).collect()
}

/// The births after an NBIRTH: one DBIRTH per device, seq 1, 2, ... in order.
fn expect_dbirths(host: &mut Host, devices: &[String]) {
    for (k, d) in devices.iter().enumerate() {
        let b = host.message("DBIRTH", Some(d));
        assert_eq!(b["seq"], k as u64 + 1, "{b}");
        for m in b["metrics"].as_array().unwrap() {
            assert!(m["alias"].is_u64() && m["datatype"].is_string(), "{m}");
        }
    }
}

/// The seq of every message of our edge node in `seen` since its last NBIRTH before `from`:
/// no gap, modulo 256.
fn assert_seq_without_gap(seen: &[Value]) {
    let mut last: Option<u64> = None;
    for v in seen {
        if v["edge"] != EDGE || !v["seq"].is_u64() {
            continue;
        }
        let kind = v["type"].as_str().unwrap();
        if !["NBIRTH", "DBIRTH", "NDATA", "DDATA"].contains(&kind) {
            continue;
        }
        let seq = v["seq"].as_u64().unwrap();
        if kind == "NBIRTH" {
            assert_eq!(seq, 0);
        } else if let Some(l) = last {
            assert_eq!(seq, (l + 1) % 256, "a gap before {v}");
        }
        last = Some(seq);
    }
}

#[test]
fn the_edge_node_births_publishes_obeys_rebirth_refuses_commands_and_dies_on_a_real_broker() {
    let mosquitto = tool("LINEGATE_MOSQUITTO", "scripts/mqtt-deps");
    let python = tool("LINEGATE_PYTHON", "scripts/python-deps");
    let dir = scratch("run");
    let mut broker = Broker::start(mosquitto, &dir);
    let mut host = Host::start(&python, broker.port);
    host.wait("the host's subscription", |v| v["event"] == "connected");
    let devices = demo_devices();

    // ---- Births ------------------------------------------------------------------------
    let gw = Linegate::start(&dir, broker.port);
    let nbirth = host.message("NBIRTH", None);
    assert_eq!(nbirth["seq"], 0);
    let first = bd_seq(&nbirth);
    assert_eq!(first, 0, "the first connection of a process has bdSeq 0");
    assert_eq!(
        metric(&nbirth, "Node Control/Rebirth").unwrap()["value"],
        false
    );
    assert_eq!(
        metric(&nbirth, "Properties/Gateway").unwrap()["datatype"],
        "STRING"
    );
    expect_dbirths(&mut host, &devices);

    // ---- Data by alias, named by the host from the births --------------------------------
    let axis = devices
        .iter()
        .find(|d| !d.starts_with("bus_"))
        .unwrap()
        .clone();
    let data = host.wait("a DDATA with an axis' position", |v| {
        v["type"] == "DDATA" && v["device"] == axis.as_str() && metric(v, "Position").is_some()
    });
    let pos = metric(&data, "Position").unwrap();
    assert_eq!(pos["datatype"], "DOUBLE");
    assert!(pos["value"].is_f64(), "{pos}");

    // ---- Rebirth ----------------------------------------------------------------------------
    host.send(&format!("rebirth {EDGE}"));
    let again = host.message("NBIRTH", None);
    assert_eq!(again["seq"], 0);
    assert_eq!(
        bd_seq(&again),
        first,
        "a rebirth keeps the connection's bdSeq"
    );
    expect_dbirths(&mut host, &devices);
    gw.wait_for("rebirth asked for by a host");

    // ---- A device command: refused, logged and counted, not carried out ------------------------
    host.send(&format!("dcmd {EDGE} {axis} Enabled BOOLEAN false"));
    gw.wait_for("sparkplug: command refused");
    let refused = host.wait("the refusal counted in NDATA", |v| {
        v["type"] == "NDATA"
            && v["edge"] == EDGE
            && metric(v, "Sparkplug/Commands refused").is_some_and(|m| m["value"] == 1)
    });
    assert_eq!(refused["device"], Value::Null);
    // The axis stays enabled: no DDATA of it says otherwise after the command.
    let since = host.seen.len();
    host.wait("more data of the axis", |v| {
        v["type"] == "DDATA" && v["device"] == axis.as_str()
    });
    for v in &host.seen[since..] {
        if v["device"] == axis.as_str() {
            if let Some(m) = metric(v, "Enabled") {
                assert_eq!(m["value"], true, "the DCMD was carried out: {v}");
            }
        }
    }
    assert_seq_without_gap(&host.seen);

    // ---- The broker goes away and comes back: the PLC and the bus never notice -------------
    let plc = gw.modbus();
    broker.kill();
    host.wait("the host's disconnection", |v| v["event"] == "disconnected");
    gw.wait_for("sparkplug: connection to");
    let c0 = cycle_counter(plc);
    let t0 = Instant::now();
    while cycle_counter(plc) < c0 + 500 {
        assert!(
            t0.elapsed() < LIMIT,
            "the bus stopped cycling without the broker"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    broker.up();
    // The host and the node reconnect on their own, in either order, and a node born before
    // the host had subscribed again is not seen (births are not retained). So the host, once
    // back, asks for a rebirth, as a host application does on seeing data of a node whose birth
    // it missed (Sparkplug 3.0's primary-host STATE, which the node does not implement, is the
    // other remedy). Whichever NBIRTH comes first, it is the new connection's: reconnect or
    // rebirth, its DBIRTHs follow it. (A loaded CI run lost this race: no NBIRTH in 60 s.)
    host.wait("the host back", |v| v["event"] == "connected");
    host.write(&format!("rebirth {EDGE}"));
    let back = host.message("NBIRTH", None);
    assert!(
        bd_seq(&back) > first,
        "a new connection, the next bdSeq: {back}"
    );
    let last_bd_seq = bd_seq(&back);
    expect_dbirths(&mut host, &devices);

    // ---- Killed: the broker publishes the will, with the last birth's bdSeq ------------------
    let mut gw = gw;
    gw.process.child.kill().unwrap();
    gw.process.child.wait().unwrap();
    let death = host.message("NDEATH", None);
    assert_eq!(bd_seq(&death), last_bd_seq, "{death}");
    drop(gw);

    // ---- A controlled stop publishes its own NDEATH ----------------------------------------
    let gw = Linegate::start(&dir, broker.port);
    let born = host.message("NBIRTH", None);
    assert_eq!(bd_seq(&born), 0, "a new process starts at bdSeq 0");
    expect_dbirths(&mut host, &devices);
    gw.signal(libc::SIGTERM);
    let death = host.message("NDEATH", None);
    assert_eq!(bd_seq(&death), 0);
    gw.wait_for("sparkplug: NDEATH published");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A test CA, the broker's certificate (for 127.0.0.1) and a client certificate, as PEM files.
struct Pki {
    ca: PathBuf,
    other_ca: PathBuf,
    server: (PathBuf, PathBuf),
    client: (PathBuf, PathBuf),
}

fn pki(dir: &Path) -> Pki {
    use rcgen::{
        BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose,
        IsCa, KeyPair, KeyUsagePurpose,
    };
    let ca_params = |name: &str| {
        let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
        p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        p.distinguished_name.push(DnType::CommonName, name);
        p
    };
    let ca =
        CertifiedIssuer::self_signed(ca_params("plant CA"), KeyPair::generate().unwrap()).unwrap();
    let other = CertifiedIssuer::self_signed(ca_params("another CA"), KeyPair::generate().unwrap())
        .unwrap();
    let write = |name: &str, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let leaf = |sans: Vec<String>, usage: ExtendedKeyUsagePurpose, name: &str| {
        let mut p = CertificateParams::new(sans).unwrap();
        p.distinguished_name.push(DnType::CommonName, name);
        p.extended_key_usages = vec![usage];
        let key = KeyPair::generate().unwrap();
        let cert = p.signed_by(&key, &ca).unwrap();
        (
            write(&format!("{name}.pem"), cert.pem()),
            write(&format!("{name}.key"), key.serialize_pem()),
        )
    };
    Pki {
        ca: write("ca.pem", ca.pem()),
        other_ca: write("other-ca.pem", other.pem()),
        server: leaf(
            vec!["127.0.0.1".into()],
            ExtendedKeyUsagePurpose::ServerAuth,
            "broker",
        ),
        client: leaf(vec![], ExtendedKeyUsagePurpose::ClientAuth, "wrapper-3"),
    }
}

#[test]
fn over_tls_with_a_client_certificate_the_node_is_born_and_an_untrusted_broker_is_refused() {
    let mosquitto = tool("LINEGATE_MOSQUITTO", "scripts/mqtt-deps");
    let python = tool("LINEGATE_PYTHON", "scripts/python-deps");
    let dir = scratch("tls");
    let pki = pki(&dir);
    // The host on the plain listener; the gateway on the TLS one, which wants a client
    // certificate from the plant CA.
    let tls_port = free_port();
    let broker = Broker::with(
        mosquitto,
        &dir,
        &format!(
            "listener {tls_port} 127.0.0.1\ncafile {}\ncertfile {}\nkeyfile {}\nrequire_certificate true\n",
            pki.ca.display(),
            pki.server.0.display(),
            pki.server.1.display()
        ),
    );
    let mut host = Host::start(&python, broker.port);
    host.wait("the host's subscription", |v| v["event"] == "connected");
    let url = format!("mqtts://127.0.0.1:{tls_port}");
    let (ca, cert, key) = (
        pki.ca.display().to_string(),
        pki.client.0.display().to_string(),
        pki.client.1.display().to_string(),
    );

    // A broker whose certificate the gateway cannot trust: refused, said so, retried.
    let other = pki.other_ca.display().to_string();
    let gw = Linegate::with(
        &dir,
        &url,
        &[
            ("LINEGATE__SPARKPLUG__TLS__CA", other.as_str()),
            ("LINEGATE__SPARKPLUG__TLS__CERT", cert.as_str()),
            ("LINEGATE__SPARKPLUG__TLS__KEY", key.as_str()),
        ],
    );
    let line = gw.wait_for("sparkplug: cannot connect to 127.0.0.1");
    assert!(
        line.contains("certificate") || line.contains("Tls"),
        "{line}"
    );
    gw.modbus(); // the gateway runs on
    drop(gw);

    // The plant CA and the client certificate: born over TLS.
    let gw = Linegate::with(
        &dir,
        &url,
        &[
            ("LINEGATE__SPARKPLUG__TLS__CA", ca.as_str()),
            ("LINEGATE__SPARKPLUG__TLS__CERT", cert.as_str()),
            ("LINEGATE__SPARKPLUG__TLS__KEY", key.as_str()),
        ],
    );
    let nbirth = host.message("NBIRTH", None);
    assert_eq!(bd_seq(&nbirth), 0);
    expect_dbirths(&mut host, &demo_devices());
    gw.signal(libc::SIGTERM);
    host.message("NDEATH", None);

    // Without a client certificate the broker refuses it.
    let gw = Linegate::with(&dir, &url, &[("LINEGATE__SPARKPLUG__TLS__CA", ca.as_str())]);
    gw.wait_for("sparkplug: cannot connect to 127.0.0.1");
    drop(gw);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_host_may_relearn_a_friction_baseline_where_the_configuration_allows_it() {
    let mosquitto = tool("LINEGATE_MOSQUITTO", "scripts/mqtt-deps");
    let python = tool("LINEGATE_PYTHON", "scripts/python-deps");
    let dir = scratch("relearn");
    let broker = Broker::start(mosquitto, &dir);
    let mut host = Host::start(&python, broker.port);
    host.wait("the host's subscription", |v| v["event"] == "connected");
    // The demo's infeed (bus 0, axis 0) learns its baseline from 2 s of steady sliding.
    let gw = Linegate::with(
        &dir,
        &format!("mqtt://127.0.0.1:{}", broker.port),
        &[
            (
                "LINEGATE__SPARKPLUG__COMMANDS",
                r#"["Condition/Relearn baseline"]"#,
            ),
            ("LINEGATE__BUS__0__AXIS__0__CONDITION__LEARN_S", "2"),
            ("LINEGATE__BUS__0__AXIS__0__CONDITION__WINDOW_S", "2"),
        ],
    );
    let birth = host.message("DBIRTH", Some("infeed"));
    let cmd = metric(&birth, "Condition/Relearn baseline").expect("the command in the birth");
    assert_eq!(cmd["value"], false);
    assert_eq!(cmd["datatype"], "BOOLEAN");
    let state_is = |want: &'static str| {
        move |v: &Value| {
            v["type"] == "DDATA"
                && v["device"] == "infeed"
                && metric(v, "Condition/State").is_some_and(|m| m["value"] == want)
        }
    };
    host.wait("the infeed's baseline learnt", state_is("normal"));
    host.send(&format!(
        "dcmd {EDGE} infeed Condition/Relearn baseline BOOLEAN true"
    ));
    gw.wait_for("asked to relearn the friction baseline of infeed");
    gw.wait_for("friction baseline forgotten");
    host.wait("the infeed learning again", state_is("learning"));
    host.wait("the infeed's new baseline", state_is("normal"));
    // A device that takes no command (a heater) still refuses it.
    host.send(&format!(
        "dcmd {EDGE} jaw Condition/Relearn baseline BOOLEAN true"
    ));
    gw.wait_for("sparkplug: command refused");
    drop(gw);
    let _ = std::fs::remove_dir_all(&dir);
}
