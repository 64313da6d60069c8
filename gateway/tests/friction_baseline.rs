//! Condition monitoring's baseline file, with a real `linegate run` on an in-process simulated
//! line and a tokio-modbus client: the axis' demo pattern learns its friction baseline, the
//! gateway writes it beside the configuration (`<stem>.baseline.toml`), and the next start
//! reads it back, so the PLC sees the axis judged against it from the start (condition 1,
//! the same baseline) instead of learning again.
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use tokio_modbus::client::Reader;

const CONFIG: &str = r#"
[gateway]
name = "baseline-test"

[modbus]
listen = "127.0.0.1:0"
watchdog_timeout_ms = 0

[[bus]]
name = "line"
kind = "sim"

[[bus.axis]]
name = "infeed"
node_id = 1
[bus.axis.condition]
window_s = 1.0
learn_s = 1.0
"#;

/// `linegate run` on `config`; its stderr lines go to the receiver.
fn start(config: &Path) -> (Child, Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_linegate"))
        .args(["run", "--config"])
        .arg(config)
        .args(["--log-format", "json", "--duration-s", "60"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

/// Waits for a log line containing `what` (up to `limit`); the lines seen on the way, and
/// the Modbus address if one of them gave it.
fn wait_for(rx: &Receiver<String>, what: &str, limit: Duration) -> (String, Option<SocketAddr>) {
    let t0 = Instant::now();
    let mut seen = String::new();
    let mut addr = None;
    while t0.elapsed() < limit {
        let Ok(line) = rx.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        if let Some(rest) = line.split("modbus: listening on ").nth(1) {
            addr = rest.split('"').next().and_then(|a| a.parse().ok());
        }
        seen.push_str(&line);
        seen.push('\n');
        if line.contains(what) {
            return (seen, addr);
        }
    }
    panic!("no {what:?} within {limit:?}:\n{seen}");
}

fn f32_at(w: &[u16], i: usize) -> f32 {
    f32::from_bits((u32::from(w[i]) << 16) | u32::from(w[i + 1]))
}

#[test]
fn a_learnt_baseline_is_written_beside_the_configuration_and_read_at_the_next_start() {
    let dir = std::env::temp_dir().join(format!("linegate-baseline-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("line.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let file = dir.join("line.baseline.toml");

    let (mut first, rx) = start(&config);
    let (log, _) = wait_for(&rx, "friction baseline written", Duration::from_secs(30));
    let _ = first.kill();
    let _ = first.wait();
    assert!(log.contains("friction baseline learnt"), "{log}");
    let kept = std::fs::read_to_string(&file).unwrap();
    let table: toml::Table = toml::from_str(&kept).unwrap();
    let sliding = table["axis"]["infeed"]["sliding_nm"].as_float().unwrap();
    // The demo's reversal pattern slides at up to 0.31 rad/s: the packaging axis' Fc of 0.30
    // N m and a little viscous and inertial torque.
    assert!((0.2..0.5).contains(&sliding), "{kept}");

    let (mut second, rx) = start(&config);
    let (log, addr) = wait_for(&rx, "modbus: listening on", Duration::from_secs(20));
    let addr = addr.unwrap_or_else(|| panic!("no address:\n{log}"));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let regs = rt.block_on(async {
        let mut plc = tokio_modbus::client::tcp::connect(addr).await.unwrap();
        // The listener is up before the drives boot: wait for the axis' "bus ok" (status
        // bit 5), published by the bus with its first status.
        let t0 = Instant::now();
        loop {
            let w = plc.read_input_registers(100, 35).await.unwrap().unwrap();
            if w[0] & (1 << 5) != 0 {
                break w[28..].to_vec();
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "never online: {w:?}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    });
    let _ = second.kill();
    let _ = second.wait();
    assert_eq!(
        regs[6], 1,
        "judged against the file from the start: {regs:?}"
    );
    let baseline = f32_at(&regs, 4);
    assert!(
        (f64::from(baseline) - sliding).abs() < 1e-4,
        "{baseline} against the file's {sliding}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
