//! The Prometheus endpoint of a real `linegate run` (the shipped demo configuration, two
//! simulated buses, with `metrics.listen` set to an ephemeral loopback port by the
//! environment), scraped over TCP:
//! the output passes `promtool check metrics` (Debian's prometheus package) and parses with
//! prometheus_client's parser (PyPI), and its figures are the running gateway's: the buses
//! cycle, the histograms' counts are their +Inf buckets, the labels are the configuration's
//! names, and a PLC's refused write and lost connection show in their counters.
//!
//! The tools come from the project's scripts, through the environment `scripts/test` sets:
//! `LINEGATE_PROMTOOL` (scripts/metrics-deps) and `LINEGATE_PYTHON` (scripts/python-deps).
//! Without them this test fails; it never skips.
use std::collections::{BTreeSet, HashMap};
use std::io::{Read as _, Write as _};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::gateway::{run_json, tool, Collected};

mod common;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `linegate run` on `config`; its stderr (JSON lines) collected.
struct Linegate {
    process: Collected,
    dir: PathBuf,
}

impl Linegate {
    fn start(tag: &str, config: &str, env: &[(&str, &str)]) -> Self {
        let dir =
            std::env::temp_dir().join(format!("linegate-metrics-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("gateway.toml");
        std::fs::write(&path, config).unwrap();
        let mut cmd = run_json(&path);
        cmd.envs(env.iter().copied());
        Self {
            process: Collected::spawn(cmd),
            dir,
        }
    }

    fn output(&self) -> Vec<String> {
        self.process.output()
    }

    /// The first line containing `needle`.
    fn wait_for(&self, needle: &str, limit: Duration) -> String {
        self.process.wait_for(&[needle], limit)
    }

    /// The address in the line announcing `prefix` (up to the next `"` or `/`).
    fn address(&self, prefix: &str) -> SocketAddr {
        self.process.address(prefix, Duration::from_secs(30))
    }
}

impl Drop for Linegate {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// One HTTP request over a fresh connection: the status line, the headers and the body.
fn http(addr: SocketAddr, request: &str) -> (String, String, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut out = Vec::new();
    s.read_to_end(&mut out).unwrap();
    let out = String::from_utf8(out).expect("UTF-8 response");
    let (head, body) = out.split_once("\r\n\r\n").expect("a response head");
    let (status, headers) = head.split_once("\r\n").unwrap_or((head, ""));
    (status.to_string(), headers.to_string(), body.to_string())
}

fn scrape(addr: SocketAddr) -> String {
    let (status, headers, body) = http(addr, "GET /metrics HTTP/1.1\r\nHost: test\r\n\r\n");
    assert_eq!(status, "HTTP/1.1 200 OK");
    assert!(
        headers.contains("Content-Type: text/plain; version=0.0.4"),
        "{headers}"
    );
    assert!(
        headers.contains(&format!("Content-Length: {}", body.len())),
        "{headers}"
    );
    body
}

/// The value of the one sample `name{labels}` (labels as rendered, in order).
fn value(text: &str, series: &str) -> f64 {
    let found: Vec<f64> = text
        .lines()
        .filter_map(|l| l.strip_prefix(series))
        .filter_map(|rest| rest.strip_prefix(' '))
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(found.len(), 1, "one sample {series} in:\n{text}");
    found[0]
}

/// A Modbus/TCP request (unit 1) and its response's PDU.
fn modbus(s: &mut TcpStream, tid: u16, pdu: &[u8]) -> Vec<u8> {
    let mut frame = Vec::new();
    frame.extend_from_slice(&tid.to_be_bytes());
    frame.extend_from_slice(&[0, 0]);
    frame.extend_from_slice(&(pdu.len() as u16 + 1).to_be_bytes());
    frame.push(1);
    frame.extend_from_slice(pdu);
    s.write_all(&frame).unwrap();
    let mut head = [0u8; 7];
    s.read_exact(&mut head).unwrap();
    assert_eq!(u16::from_be_bytes([head[0], head[1]]), tid);
    let len = u16::from_be_bytes([head[4], head[5]]) as usize;
    let mut pdu = vec![0u8; len - 1];
    s.read_exact(&mut pdu).unwrap();
    pdu
}

/// Polls the endpoint until `series` reaches `want` (within `limit`); the last scrape.
fn scrape_until(
    addr: SocketAddr,
    series: &str,
    want: impl Fn(f64) -> bool,
    limit: Duration,
) -> String {
    let t0 = Instant::now();
    loop {
        let text = scrape(addr);
        if want(value(&text, series)) {
            return text;
        }
        assert!(
            t0.elapsed() < limit,
            "{series} not as wanted within {limit:?}:\n{text}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

const GW: &str = r#"gateway="wrapper-1""#;

#[test]
fn a_running_gateway_serves_metrics_that_promtool_and_prometheus_client_accept() {
    // Both tools first: a missing one fails here, before anything starts.
    let promtool = tool("LINEGATE_PROMTOOL", "scripts/metrics-deps");
    let python = tool("LINEGATE_PYTHON", "scripts/python-deps");

    // The shipped demo as it is, the endpoint (and Modbus) on ephemeral ports by environment.
    let demo = std::fs::read_to_string(root().join("config/demo.toml")).unwrap();
    let gw = Linegate::start(
        "run",
        &demo,
        &[
            ("LINEGATE__MODBUS__LISTEN", "127.0.0.1:0"),
            ("LINEGATE__METRICS__LISTEN", "127.0.0.1:0"),
        ],
    );
    let addr = gw.address("metrics: Prometheus endpoint on http://");
    let plc_addr = gw.address("modbus: listening on ");

    // Both buses have cycled and published their timing (every 100 cycles).
    for bus in ["line", "cell"] {
        scrape_until(
            addr,
            &format!(r#"linegate_bus_cycles_total{{{GW},bus="{bus}"}}"#),
            |v| v >= 200.0,
            Duration::from_secs(30),
        );
    }
    // And every axis booted.
    for (bus, axis) in [
        ("line", "infeed"),
        ("line", "knife"),
        ("cell", "shoulder"),
        ("cell", "elbow"),
    ] {
        scrape_until(
            addr,
            &format!(r#"linegate_axis_online{{{GW},bus="{bus}",axis="{axis}"}}"#),
            |v| v == 1.0,
            Duration::from_secs(30),
        );
    }

    // A PLC: one refused write (an unmapped holding register: exception 02), one accepted
    // write (the watchdog), then its connection closes: the watchdog expires at once.
    let mut plc = TcpStream::connect(plc_addr).unwrap();
    plc.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    assert_eq!(modbus(&mut plc, 1, &[6, 0xEE, 0x00, 0, 1]), [0x86, 2]);
    let text = scrape(addr);
    assert_eq!(
        value(&text, &format!("linegate_modbus_clients{{{GW}}}")),
        1.0
    );
    assert_eq!(
        value(
            &text,
            &format!("linegate_modbus_refused_writes_total{{{GW}}}")
        ),
        1.0
    );
    assert_eq!(
        value(
            &text,
            &format!("linegate_plc_watchdog_expiries_total{{{GW}}}")
        ),
        0.0
    );
    assert_eq!(modbus(&mut plc, 2, &[6, 0, 0, 0, 7]), [6, 0, 0, 0, 7]);
    drop(plc);
    let text = scrape_until(
        addr,
        &format!("linegate_plc_watchdog_expiries_total{{{GW}}}"),
        |v| v >= 1.0,
        Duration::from_secs(10),
    );
    assert_eq!(
        value(
            &text,
            &format!("linegate_plc_watchdog_expiries_total{{{GW}}}")
        ),
        1.0
    );
    assert_eq!(
        value(&text, &format!("linegate_plc_watchdog_expired{{{GW}}}")),
        1.0
    );
    assert_eq!(
        value(
            &text,
            &format!("linegate_plc_connections_lost_total{{{GW}}}")
        ),
        1.0
    );
    assert_eq!(
        value(&text, &format!("linegate_modbus_clients{{{GW}}}")),
        0.0
    );

    // The timing published again since, so the figures below are of a running gateway.
    let before = value(
        &text,
        &format!(r#"linegate_bus_cycles_total{{{GW},bus="line"}}"#),
    );
    let text = scrape_until(
        addr,
        &format!(r#"linegate_bus_cycles_total{{{GW},bus="line"}}"#),
        |v| v > before,
        Duration::from_secs(10),
    );
    let file = gw.dir.join("metrics.txt");
    std::fs::write(&file, &text).unwrap();

    // promtool: the format and the naming conventions (it prints nothing when all is well).
    let out = Command::new(&promtool)
        .args(["check", "metrics"])
        .stdin(std::fs::File::open(&file).unwrap())
        .output()
        .unwrap_or_else(|e| panic!("run {promtool} (LINEGATE_PROMTOOL): {e}"));
    assert!(
        out.status.success() && out.stdout.is_empty() && out.stderr.is_empty(),
        "promtool check metrics: {}\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );

    // prometheus_client's parser.
    let out = Command::new(&python)
        .arg(root().join("gateway/tests/py/metrics_parse.py"))
        .stdin(std::fs::File::open(&file).unwrap())
        .output()
        .unwrap_or_else(|e| panic!("run {python} (LINEGATE_PYTHON): {e}"));
    assert!(
        out.status.success(),
        "prometheus_client could not parse the output: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let families: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let by_name: HashMap<&str, &serde_json::Value> = families
        .iter()
        .map(|f| (f["name"].as_str().unwrap(), f))
        .collect();
    let samples = |family: &str| -> Vec<(String, HashMap<String, String>, f64)> {
        let f = by_name
            .get(family)
            .unwrap_or_else(|| panic!("no family {family} in {:?}", by_name.keys()));
        f["samples"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                let labels = s[1]
                    .as_object()
                    .unwrap()
                    .iter()
                    .map(|(k, v)| (k.clone(), v.as_str().unwrap().to_string()))
                    .collect();
                (
                    s[0].as_str().unwrap().to_string(),
                    labels,
                    s[2].as_f64().unwrap_or(f64::NAN),
                )
            })
            .collect()
    };
    let kind = |family: &str| by_name[family]["type"].as_str().unwrap().to_string();
    assert!(families.len() > 60, "{} families", families.len());
    // The parser names a counter's family without its `_total`.
    assert_eq!(kind("linegate_bus_cycles"), "counter");
    assert_eq!(kind("linegate_bus_cycle_lateness_seconds"), "histogram");
    assert_eq!(kind("linegate_bus_cycle_compute_seconds"), "histogram");
    assert_eq!(kind("linegate_axis_fault_code"), "gauge");
    for s in families
        .iter()
        .flat_map(|f| f["samples"].as_array().unwrap())
    {
        assert_eq!(s[1]["gateway"], "wrapper-1", "{s}");
    }

    // Every histogram: cumulative, its count its +Inf bucket, and every cycle in it.
    for family in [
        "linegate_bus_cycle_lateness_seconds",
        "linegate_bus_cycle_compute_seconds",
    ] {
        let all = samples(family);
        for bus in ["line", "cell"] {
            let of = |suffix: &str| -> Vec<(Option<String>, f64)> {
                all.iter()
                    .filter(|(n, l, _)| n == &format!("{family}{suffix}") && l["bus"] == bus)
                    .map(|(_, l, v)| (l.get("le").cloned(), *v))
                    .collect()
            };
            let buckets = of("_bucket");
            assert_eq!(buckets.len(), 19, "{family} {bus}: 18 edges and +Inf");
            let les: Vec<f64> = buckets
                .iter()
                .map(|(le, _)| le.as_ref().unwrap().parse().unwrap())
                .collect();
            assert_eq!(les[0], 1e-6);
            assert!(les.contains(&8e-6) && les.contains(&0.016384) && les.contains(&0.131072));
            assert!(les.windows(2).all(|w| w[0] < w[1]), "{les:?}");
            assert_eq!(les[18], f64::INFINITY);
            let counts: Vec<f64> = buckets.iter().map(|(_, v)| *v).collect();
            assert!(
                counts.windows(2).all(|w| w[0] <= w[1]),
                "{family} {bus} cumulative: {counts:?}"
            );
            let count = of("_count")[0].1;
            assert_eq!(
                count, counts[18],
                "{family} {bus}: _count is the +Inf bucket"
            );
            let cycles = value(
                &text,
                &format!(r#"linegate_bus_cycles_total{{{GW},bus="{bus}"}}"#),
            );
            assert_eq!(count, cycles, "{family} {bus}: every cycle counted once");
            // The sums are of whole microseconds: a bus thread at SCHED_FIFO (the default where
            // the process may) can wake within a microsecond on every cycle, a lateness sum of 0.
            let sum = of("_sum")[0].1;
            let floor = if family.contains("lateness") {
                0.0
            } else {
                f64::MIN_POSITIVE
            };
            assert!(
                sum >= floor && sum < count * 0.131072,
                "{family} {bus}: sum {sum} of {count}"
            );
            // Most of them resolved below the top edge, even on a loaded machine.
            assert!(counts[17] > 0.5 * count, "{family} {bus}: {counts:?}");
        }
    }

    // Labels are the configuration's names.
    let names = |family: &str, label: &str| -> BTreeSet<String> {
        samples(family)
            .into_iter()
            .map(|(_, l, _)| l[label].clone())
            .collect()
    };
    let set = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<BTreeSet<_>>();
    assert_eq!(
        names("linegate_axis_fault_code", "axis"),
        set(&["infeed", "knife", "shoulder", "elbow", "film", "cross_seal"])
    );
    assert_eq!(
        names("linegate_bus_state", "bus"),
        set(&["line", "cell", "wrapper"])
    );
    assert_eq!(
        names("linegate_group_tracking_error_radians", "group"),
        set(&["arm"])
    );
    assert_eq!(
        names("linegate_group_tracking_error_radians", "axis"),
        set(&["shoulder", "elbow"])
    );
    assert_eq!(
        names("linegate_heater_temperature_celsius", "heater"),
        set(&["jaw"])
    );

    // The simulated line: every bus ok, every axis online and not faulted (fault code 0), the
    // jaw near ambient or above, the planned load that of `linegate check`.
    for (_, l, v) in samples("linegate_bus_state") {
        assert_eq!(v, f64::from(u8::from(l["state"] == "ok")), "{l:?}");
    }
    for family in [
        "linegate_axis_online",
        "linegate_axis_faulted",
        "linegate_axis_fault_code",
    ] {
        for (_, l, v) in samples(family) {
            let want = if family == "linegate_axis_online" {
                1.0
            } else {
                0.0
            };
            assert_eq!(v, want, "{family} {l:?}");
        }
    }
    let t = samples("linegate_heater_temperature_celsius")[0].2;
    assert!((10.0..400.0).contains(&t), "jaw at {t} degC");
    for (_, l, v) in samples("linegate_bus_load_planned_ratio") {
        assert!(v > 0.0 && v < 1.0, "{l:?}: {v}");
    }
    let measured: f64 = samples("linegate_bus_load_measured_ratio")
        .iter()
        .map(|s| s.2)
        .sum();
    assert!(measured > 0.0, "the sim buses carry frames");
    let sent: f64 = samples("linegate_bus_frames_sent")
        .iter()
        .map(|s| s.2)
        .sum();
    assert!(sent > 0.0, "frames sent");

    // Anything else than GET /metrics.
    let (status, _, _) = http(addr, "GET / HTTP/1.1\r\n\r\n");
    assert_eq!(status, "HTTP/1.1 404 Not Found");
    let (status, _, _) = http(addr, "DELETE /metrics HTTP/1.1\r\n\r\n");
    assert_eq!(status, "HTTP/1.1 405 Method Not Allowed");
    let long = format!("GET /metrics HTTP/1.1\r\nX: {}\r\n\r\n", "a".repeat(10_000));
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let _ = s.write_all(long.as_bytes());
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    assert!(out.starts_with("HTTP/1.1 431 "), "{out}");
    // Still serving.
    scrape(addr);
}

#[test]
fn a_busy_metrics_port_fails_the_start_naming_the_key() {
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let config = format!(
        "[gateway]\nstatus_interval_s = 0\n[modbus]\nlisten = \"127.0.0.1:0\"\n\
         [metrics]\nlisten = \"127.0.0.1:{port}\"\n\
         [[bus]]\nname = \"line\"\nkind = \"sim\"\n[[bus.axis]]\nname = \"knife\"\nnode_id = 1\n"
    );
    let mut gw = Linegate::start("busy", &config, &[]);
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = gw.process.child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "still running with its port taken"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(!status.success());
    let line = gw.wait_for("error:", Duration::from_secs(5));
    assert!(
        line.contains(&format!("metrics.listen 127.0.0.1:{port}")),
        "{line}"
    );
    assert!(
        gw.output().iter().all(|l| !l.contains("bus started")),
        "no bus started:\n{}",
        gw.output().join("\n")
    );
}

#[test]
fn metrics_are_off_unless_configured() {
    let config = "[gateway]\nstatus_interval_s = 0\n[modbus]\nlisten = \"127.0.0.1:0\"\n\
         [[bus]]\nname = \"line\"\nkind = \"sim\"\n[[bus.axis]]\nname = \"knife\"\nnode_id = 1\n";
    let gw = Linegate::start("off", config, &[]);
    gw.wait_for("bus started", Duration::from_secs(30));
    gw.wait_for("modbus: listening on ", Duration::from_secs(30));
    // The metrics line would come right after the Modbus one.
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        gw.output().iter().all(|l| !l.contains("metrics")),
        "{:?}",
        gw.output()
    );
}

/// The README's alert queries are valid PromQL (promtool parses them as alerting rules).
#[test]
fn the_readme_alert_queries_parse() {
    let promtool = tool("LINEGATE_PROMTOOL", "scripts/metrics-deps");
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let section = readme
        .split("## Metrics (Prometheus)")
        .nth(1)
        .expect("a Metrics (Prometheus) section");
    let block = section
        .split("```promql\n")
        .nth(1)
        .and_then(|b| b.split("```").next())
        .expect("a promql block");
    let queries: Vec<&str> = block
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .collect();
    assert!(queries.len() >= 3, "{queries:?}");
    let mut rules = String::from("groups:\n  - name: readme\n    rules:\n");
    for (i, q) in queries.iter().enumerate() {
        assert!(q.contains("linegate_"), "{q}");
        rules += &format!(
            "      - alert: Readme{i}\n        expr: '{}'\n",
            q.replace('\'', "''")
        );
    }
    let dir = std::env::temp_dir().join(format!("linegate-metrics-rules-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("rules.yml");
    std::fs::write(&file, &rules).unwrap();
    let out = Command::new(&promtool)
        .args(["check", "rules"])
        .arg(&file)
        .output()
        .unwrap_or_else(|e| panic!("run {promtool} (LINEGATE_PROMTOOL): {e}"));
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        out.status.success(),
        "promtool check rules:\n{rules}\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains(&format!("SUCCESS: {} rules found", queries.len())),
        "{said}"
    );
}

/// A faulted axis shows as faulted with its fault code; the other axis of the bus does not.
/// The knife's following-error limit (0.1 mrad) is far below what the demo pattern's motion
/// leaves (about 5 mrad), so it trips with 0xFF03 (following error) once it moves.
#[test]
fn a_faulted_axis_shows_its_fault_code() {
    let config = "[gateway]\nname = \"wrapper-2\"\nstatus_interval_s = 0\n\
         [modbus]\nlisten = \"127.0.0.1:0\"\n[metrics]\nlisten = \"127.0.0.1:0\"\n\
         [[bus]]\nname = \"line\"\nkind = \"sim\"\n\
         [[bus.axis]]\nname = \"infeed\"\nnode_id = 1\n\
         [[bus.axis]]\nname = \"knife\"\nnode_id = 2\n[bus.axis.limits]\nfollowing_error_rad = 0.0001\n";
    let gw = Linegate::start("fault", config, &[]);
    let addr = gw.address("metrics: Prometheus endpoint on http://");
    let gw2 = r#"gateway="wrapper-2""#;
    let knife = format!(r#"{{{gw2},bus="line",axis="knife"}}"#);
    let infeed = format!(r#"{{{gw2},bus="line",axis="infeed"}}"#);
    let text = scrape_until(
        addr,
        &format!("linegate_axis_faulted{knife}"),
        |v| v == 1.0,
        Duration::from_secs(30),
    );
    assert_eq!(
        value(&text, &format!("linegate_axis_fault_code{knife}")),
        f64::from(0xFF03u16)
    );
    assert_eq!(value(&text, &format!("linegate_axis_faulted{infeed}")), 0.0);
    assert_eq!(
        value(&text, &format!("linegate_axis_fault_code{infeed}")),
        0.0
    );
    // The log says the same fault.
    gw.wait_for("AXIS FAULT 0xff03", Duration::from_secs(5));
}
