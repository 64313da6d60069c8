//! PLC takeover per block, on the embedded default (`config/demo.toml`, every unit running its
//! demo pattern) as a real process with a tokio-modbus client as the PLC: the PLC's first write
//! to axis 0 makes that axis the PLC's, and only it. The knife keeps its demo pattern, the log
//! has one WARN "PLC takeover" naming the infeed, and gateway.status bit 1 is set. Before, the
//! first write took every block: the other axes, the arm and the heater stopped, silently.
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio_modbus::client::{Reader, Writer};

const INFEED: u16 = 100;
const KNIFE: u16 = 200;
const ENABLE: u16 = 1;
const ST_PLC_CONTROL: u16 = 1 << 6;

/// The status word and the position [deg] of the axis block at `base`.
async fn axis(plc: &mut tokio_modbus::client::Context, base: u16) -> (u16, f64) {
    let w = plc.read_input_registers(base, 6).await.unwrap().unwrap();
    let pos = ((u32::from(w[4]) << 16) | u32::from(w[5])) as i32;
    (w[0], f64::from(pos) * 0.001)
}

#[test]
fn the_plcs_first_write_takes_only_the_block_it_writes() {
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/demo.toml");
    let mut child = Command::new(env!("CARGO_BIN_EXE_linegate"))
        .args([
            "run",
            "--config",
            config,
            "--log-format",
            "json",
            "--duration-s",
            "30",
        ])
        .env("LINEGATE__MODBUS__LISTEN", "127.0.0.1:0")
        // This test's PLC writes once and does not feed the watchdog.
        .env("LINEGATE__MODBUS__WATCHDOG_TIMEOUT_MS", "0")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = Arc::new(Mutex::new(Vec::<String>::new()));
    let (tx, rx) = std::sync::mpsc::channel::<SocketAddr>();
    let stderr = child.stderr.take().unwrap();
    let log = lines.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(rest) = line.split("modbus: listening on ").nth(1) {
                if let Ok(a) = rest.split('"').next().unwrap_or("").parse() {
                    let _ = tx.send(a);
                }
            }
            log.lock().unwrap().push(line);
        }
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(20))
        .expect("linegate did not listen");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let result = rt.block_on(async {
        let mut plc = tokio_modbus::client::tcp::connect(addr).await.unwrap();
        // Both axes run their demo pattern until the PLC writes.
        let t0 = Instant::now();
        loop {
            let (s, _) = axis(&mut plc, KNIFE).await;
            if s & 1 != 0 {
                break; // the knife is enabled by its demo
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the demo never enabled the knife"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        plc.write_single_register(INFEED, ENABLE)
            .await
            .unwrap()
            .unwrap();
        // The infeed is the PLC's ...
        let t0 = Instant::now();
        while axis(&mut plc, INFEED).await.0 & ST_PLC_CONTROL == 0 {
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "the infeed was not taken"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let gw = plc.read_input_registers(5, 1).await.unwrap().unwrap()[0];
        // The history in one request: the takeover of axis 0 (event 3, kind 1, index 0).
        let h = plc.read_input_registers(7000, 100).await.unwrap().unwrap();
        assert!(h[0] != 0 || h[1] != 0, "no event counted: {:?}", &h[..4]);
        assert!(
            (0..32).any(|k| h[5 + 3 * k] == 0x3100),
            "no takeover of axis 0 in the history: {:04x?}",
            &h[..40]
        );
        // ... the knife still runs its pattern: it moves, and is not the PLC's.
        let (s0, p0) = axis(&mut plc, KNIFE).await;
        let mut moved = 0.0f64;
        let t0 = Instant::now();
        while moved < 0.5 && t0.elapsed() < Duration::from_secs(5) {
            tokio::time::sleep(Duration::from_millis(50)).await;
            let (_, p) = axis(&mut plc, KNIFE).await;
            moved = moved.max((p - p0).abs());
        }
        let (s1, _) = axis(&mut plc, KNIFE).await;
        (gw, s0, s1, moved)
    });
    let _ = child.kill();
    let _ = child.wait();
    let (gw, s0, s1, moved) = result;
    let log = lines.lock().unwrap().join("\n");
    assert_eq!(
        gw & 2,
        2,
        "gateway.status bit 1 (the PLC commands a block): {gw:#06x}"
    );
    for s in [s0, s1] {
        assert_eq!(s & ST_PLC_CONTROL, 0, "the knife was taken too: {s:#06x}");
        assert_ne!(s & 1, 0, "the knife's demo stopped: {s:#06x}");
    }
    assert!(moved >= 0.5, "the knife stood still ({moved} deg):\n{log}");
    let takeovers: Vec<&str> = log.lines().filter(|l| l.contains("PLC takeover")).collect();
    assert_eq!(takeovers.len(), 1, "{log}");
    assert!(
        takeovers[0].contains("\"WARN\"") && takeovers[0].contains("\"infeed\""),
        "{}",
        takeovers[0]
    );
}
