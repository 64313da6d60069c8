//! `linegate status` against a real `linegate run` (the shipped demo configuration: two
//! simulated buses, five axes, an arm group and a heater; its listeners on ephemeral loopback
//! ports, the knife's following-error limit tight): the JSON names every configured unit,
//! its figures are what a Modbus read of the same registers returns, a fault the test makes
//! shows with its code and text; a gateway that is not there, and a configuration that is not
//! the gateway's, fail with exit status 1 naming the address and the registers; without a
//! terminal the view prints one plain screen per interval.
//!
//! The direct reads decode by hand (Modbus words, high word first), not with the register
//! map's codec the command uses; the addresses come from the map (by register name).
mod common;

use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::gateway::{run_json, Collected};
use common::pdu;
use linegate::image::{command_bits as cb, status_bits as sb};
use linegate::modbus::map::{Register, Table, ValueType};
use linegate::modbus::RegisterMap;
use linegate::settings::Settings;

fn bin() -> String {
    std::env::var("LINEGATE_BIN").unwrap_or(env!("CARGO_BIN_EXE_linegate").into())
}

/// The demo with both listeners on ephemeral ports, no PLC watchdog (the test's writes are
/// seconds apart), and the knife tripping on its following error (0.1 mrad: the demo pattern
/// leaves about 5 mrad, a move far more).
fn config() -> String {
    let demo =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/demo.toml"))
            .unwrap();
    let knife = "name = \"knife\"\nnode_id = 2\ncontroller = \"ii\"\n";
    assert!(demo.contains(knife), "the demo's knife changed");
    let listen = "listen = \"127.0.0.1:5502\"\n";
    assert!(demo.contains(listen), "the demo's listener changed");
    demo.replace(
        knife,
        &format!("{knife}[bus.axis.limits]\nfollowing_error_rad = 0.0001\n"),
    )
    .replace(
        listen,
        "listen = \"127.0.0.1:0\"\nread_only_listen = \"127.0.0.2:0\"\n",
    )
    .replace("watchdog_timeout_ms = 500", "watchdog_timeout_ms = 0")
    .replace("status_interval_s = 1.0", "status_interval_s = 0")
}

/// `linegate run` on [`config`]; its stderr (JSON lines) collected.
struct Gateway {
    /// Kept for its drop, which ends the process.
    _process: Collected,
    dir: PathBuf,
    path: PathBuf,
    map: RegisterMap,
    /// The read-write listener (the test's PLC) and the read-only one (`linegate status`).
    plc: SocketAddr,
    read_only: SocketAddr,
}

impl Gateway {
    fn start(tag: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("linegate-status-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("gateway.toml");
        std::fs::write(&path, config()).unwrap();
        let process = Collected::spawn(run_json(&path));
        let map = RegisterMap::new(&Settings::load(&path).unwrap());
        let limit = Duration::from_secs(30);
        let plc = process.address("modbus: listening on ", limit);
        let read_only = process.address("modbus: read-only listener on ", limit);
        Self {
            _process: process,
            dir,
            path,
            map,
            plc,
            read_only,
        }
    }

    fn register(&self, name: &str) -> &Register {
        self.map
            .by_name(name)
            .unwrap_or_else(|| panic!("no register {name}"))
    }

    /// `linegate status --config .. --connect <read-only> args..`, to its end.
    fn status(&self, args: &[&str]) -> Output {
        Command::new(bin())
            .args(["status", "--config"])
            .arg(&self.path)
            .args(["--connect", &self.read_only.to_string()])
            .args(args)
            .output()
            .unwrap()
    }

    /// One `status --once --json` snapshot.
    fn snapshot(&self) -> serde_json::Value {
        let out = self.status(&["--once", "--json"]);
        assert!(
            out.status.success(),
            "status failed: {:?}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8(out.stdout).unwrap();
        assert_eq!(text.lines().count(), 1, "one JSON object, one line: {text}");
        serde_json::from_str(&text).unwrap()
    }
}

impl Drop for Gateway {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A Modbus/TCP client speaking raw frames.
struct Plc {
    stream: TcpStream,
    tid: u16,
}

impl Plc {
    fn connect(addr: SocketAddr) -> Self {
        let stream = TcpStream::connect(addr).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        Self { stream, tid: 0 }
    }

    fn request(&mut self, pdu: &[u8]) -> Vec<u8> {
        self.tid = self.tid.wrapping_add(1);
        let mut frame = self.tid.to_be_bytes().to_vec();
        frame.extend_from_slice(&[0, 0]);
        frame.extend_from_slice(&(pdu.len() as u16 + 1).to_be_bytes());
        frame.push(1);
        frame.extend_from_slice(pdu);
        self.stream.write_all(&frame).unwrap();
        let mut head = [0u8; 7];
        self.stream.read_exact(&mut head).unwrap();
        assert_eq!(u16::from_be_bytes([head[0], head[1]]), self.tid);
        let mut body = vec![0u8; usize::from(u16::from_be_bytes([head[4], head[5]])) - 1];
        self.stream.read_exact(&mut body).unwrap();
        body
    }

    /// The value of an input register, decoded by hand from its type and scale.
    fn value(&mut self, r: &Register) -> f64 {
        assert_eq!(r.table, Table::Input, "{}", r.name);
        let w = pdu::read_response(4, &self.request(&pdu::read(4, r.address, r.ty.count())))
            .unwrap_or_else(|e| panic!("{}: exception {e}", r.name));
        let bits = match r.ty.count() {
            1 => u32::from(w[0]),
            _ => u32::from(w[0]) << 16 | u32::from(w[1]),
        };
        let raw = match r.ty {
            ValueType::I32 => f64::from(bits as i32),
            ValueType::F32 => f64::from(f32::from_bits(bits)),
            _ => f64::from(bits),
        };
        raw * r.scale.unwrap_or(1.0)
    }

    fn write(&mut self, r: &Register, words: &[u16]) {
        let req = pdu::write(r.address, words);
        pdu::write_response(&req, &self.request(&req))
            .unwrap_or_else(|e| panic!("write {}: exception {e}", r.name));
    }
}

/// Waits until `pred` holds of the value of `r`.
fn wait_value(plc: &mut Plc, r: &Register, what: &str, pred: impl Fn(f64) -> bool) -> f64 {
    let t0 = Instant::now();
    loop {
        let v = plc.value(r);
        if pred(v) {
            return v;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{what}: {} is {v} after 30 s",
            r.name
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn has(bits: f64, bit: u16) -> bool {
    (bits as u16) & bit != 0
}

/// The unit of `list` named `name`.
fn unit<'a>(json: &'a serde_json::Value, list: &str, name: &str) -> &'a serde_json::Value {
    json[list]
        .as_array()
        .unwrap_or_else(|| panic!("no {list}: {json}"))
        .iter()
        .find(|u| u["name"] == name)
        .unwrap_or_else(|| panic!("no {list} {name:?}: {json}"))
}

#[test]
fn the_snapshot_names_every_unit_with_the_gateways_values_and_a_fault_in_words() {
    let gw = Gateway::start("snapshot");
    let mut plc = Plc::connect(gw.plc);
    let knife_status = gw.register("axis1.status").clone();
    let knife_command = gw.register("axis1.command").clone();
    let knife_position = gw.register("axis1.actual_position").clone();
    // The demo pattern trips the knife (0xFF03); the PLC takes it over with a fault reset,
    // which leaves it disabled, at rest, without a fault.
    wait_value(&mut plc, &knife_status, "knife faulted by the demo", |v| {
        has(v, sb::FAULT)
    });
    plc.write(&knife_command, &[cb::FAULT_RESET]);
    plc.write(&knife_command, &[0]);
    wait_value(&mut plc, &knife_status, "knife reset", |v| {
        !has(v, sb::FAULT)
    });

    let cycles = gw.register("bus0.cycles").clone();
    let events = gw.register("history.count").clone();
    let (cycles_before, events_before, position_before) = (
        plc.value(&cycles),
        plc.value(&events),
        plc.value(&knife_position),
    );
    let json = gw.snapshot();
    let (cycles_after, events_after, position_after) = (
        plc.value(&cycles),
        plc.value(&events),
        plc.value(&knife_position),
    );

    // Every configured unit, by name, in configuration order.
    let names = |list: &str| -> Vec<String> {
        json[list]
            .as_array()
            .unwrap()
            .iter()
            .map(|u| u["name"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(names("buses"), ["line", "cell", "wrapper"]);
    assert_eq!(
        names("axes"),
        ["infeed", "knife", "shoulder", "elbow", "film", "cross_seal"]
    );
    assert_eq!(names("groups"), ["arm"]);
    assert_eq!(names("heaters"), ["jaw"]);
    assert_eq!(json["gateway"]["name"], "wrapper-1");
    assert_eq!(json["gateway"]["address"], gw.read_only.to_string());

    // The figures are the gateway's: what a direct read of the same registers says, read
    // just before and just after (the counters only grow, the disabled knife is at rest).
    let between = |v: &serde_json::Value, lo: f64, hi: f64, what: &str| {
        let v = v
            .as_f64()
            .unwrap_or_else(|| panic!("{what}: {v} is not a number"));
        assert!(lo <= v && v <= hi, "{what}: {v} not within {lo}..={hi}");
    };
    between(
        &unit(&json, "buses", "line")["cycles"],
        cycles_before,
        cycles_after,
        "bus0.cycles",
    );
    between(
        &json["event_count"],
        events_before,
        events_after,
        "history.count",
    );
    let knife = unit(&json, "axes", "knife");
    // Within half a register count: the view rounds the scaled value to its 3 decimals
    // (0.003), a plain decode keeps the product (3 x 0.001 = 0.0030000000000000001).
    between(
        &knife["position"],
        position_before.min(position_after) - 0.0005,
        position_before.max(position_after) + 0.0005,
        "knife position",
    );
    assert_eq!(knife["position_unit"], "deg");
    for (list, name, register) in [
        ("axes", "infeed", "axis0.node_id"),
        ("axes", "knife", "axis1.node_id"),
        ("axes", "elbow", "axis3.node_id"),
        ("heaters", "jaw", "heater0.node_id"),
    ] {
        let direct = plc.value(gw.register(register));
        assert_eq!(unit(&json, list, name)["node_id"], direct, "{register}");
    }
    assert_eq!(knife["status"]["fault"], false, "{knife}");
    assert_eq!(knife["status"]["plc_control"], true, "{knife}");
    assert_eq!(knife["drive_state"], "switch on disabled", "{knife}");
    assert!(unit(&json, "axes", "infeed")["torque_nm"].is_number());
    assert!(unit(&json, "axes", "infeed")["sigma0_nm_per_rad"].is_number());
    assert!(unit(&json, "heaters", "jaw")["temperature_c"].is_number());
    // The demo's fault and its reset, newest first.
    let first: Vec<(String, String)> = json["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["name"] == "knife" && (e["event"] == "fault" || e["event"] == "reset"))
        .map(|e| (e["event"].as_str().unwrap().into(), e["text"].to_string()))
        .take(2)
        .collect();
    assert_eq!(
        first,
        [
            ("reset".to_string(), "\"following error\"".to_string()),
            ("fault".to_string(), "\"following error\"".to_string())
        ],
        "{}",
        json["events"]
    );

    // Now the PLC makes the knife fault: enable it, and a move trips its following error.
    plc.write(&knife_command, &[cb::ENABLE]);
    wait_value(&mut plc, &knife_status, "knife enabled", |v| {
        has(v, sb::ENABLED) || has(v, sb::FAULT)
    });
    let target = gw.register("axis1.target_position").clone();
    let t = 90_000i32 as u32; // 90 deg in thousandths
    plc.write(&target, &[(t >> 16) as u16, t as u16]);
    plc.write(&knife_command, &[cb::ENABLE | cb::START_MOVE]);
    wait_value(&mut plc, &knife_status, "knife faulted by the move", |v| {
        has(v, sb::FAULT)
    });
    let json = gw.snapshot();
    let knife = unit(&json, "axes", "knife");
    assert_eq!(knife["status"]["fault"], true, "{knife}");
    assert_eq!(knife["fault_code"], 0xFF03, "{knife}");
    assert_eq!(knife["fault_text"], "following error", "{knife}");
    let newest = &json["events"][0];
    assert_eq!(
        (
            &newest["event"],
            &newest["kind"],
            &newest["name"],
            &newest["code"],
            &newest["text"]
        ),
        (
            &"fault".into(),
            &"axis".into(),
            &"knife".into(),
            &0xFF03.into(),
            &"following error".into()
        ),
        "{}",
        json["events"]
    );
    assert_eq!(
        unit(&json, "axes", "infeed")["status"]["fault"],
        false,
        "only the knife"
    );
}

#[test]
fn without_a_terminal_the_view_prints_a_plain_screen_per_interval() {
    let gw = Gateway::start("pipe");
    let mut child = Command::new(bin())
        .args(["status", "--interval-ms", "100", "--config"])
        .arg(&gw.path)
        .args(["--connect", &gw.read_only.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = mpsc::channel();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    let header = format!("linegate \"wrapper-1\" at {}", gw.read_only);
    let mut text = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    while text
        .iter()
        .filter(|l: &&String| l.starts_with(&header))
        .count()
        < 2
    {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(l) => text.push(l),
            Err(e) => panic!("two screens not within 30 s ({e}): {text:#?}"),
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    let text = text.join("\n");
    assert!(!text.contains('\x1b'), "no escape codes on a pipe:\n{text}");
    for row in [
        "line ",
        "cell ",
        "infeed ",
        "knife ",
        "shoulder (arm) ",
        "arm ",
        "jaw ",
    ] {
        assert!(
            text.lines().any(|l| l.starts_with(row)),
            "no row {row:?}:\n{text}"
        );
    }
}

#[test]
fn a_gateway_that_is_not_there_fails_naming_its_address() {
    // A port nothing listens on: bound, then closed.
    let addr = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let dir = std::env::temp_dir().join(format!("linegate-status-none-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("gateway.toml");
    std::fs::write(&path, config()).unwrap();
    let out = Command::new(bin())
        .args(["status", "--once", "--json", "--config"])
        .arg(&path)
        .args(["--connect", &addr.to_string()])
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.starts_with(&format!("error: cannot reach the gateway at {addr}: ")),
        "{stderr}"
    );
    assert!(out.stdout.is_empty(), "nothing on stdout");
}

#[test]
fn a_configuration_with_a_unit_the_gateway_lacks_fails_naming_the_registers() {
    let gw = Gateway::start("other");
    // The same line with a seventh axis (axis 6, on the last bus): its block is not mapped in
    // the running gateway, exception 02.
    let other = gw.dir.join("other.toml");
    std::fs::write(
        &other,
        format!(
            "{}\n[[bus.axis]]\nname = \"spare\"\nnode_id = 5\n",
            config()
        ),
    )
    .unwrap();
    let out = Command::new(bin())
        .args(["status", "--once", "--json", "--config"])
        .arg(&other)
        .args(["--connect", &gw.read_only.to_string()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let map = RegisterMap::new(&Settings::load(&other).unwrap());
    // The block's last input register, whatever it is.
    let end = map
        .registers()
        .iter()
        .filter(|r| r.name.starts_with("axis6.") && r.table == Table::Input)
        .max_by_key(|r| r.address)
        .unwrap();
    let (first, last) = (
        map.by_name("axis6.status").unwrap().address,
        end.address + end.ty.count() - 1,
    );
    assert_eq!(
        stderr.trim_end(),
        format!(
            "error: the gateway at {} answered exception 02 (Illegal data address) to the read of axis6.status to {} (input registers {first} to {last})",
            gw.read_only, end.name
        )
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}
