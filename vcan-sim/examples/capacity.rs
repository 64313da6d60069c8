//! How many nodes one vcan-sim serves at a 1 ms SYNC before it misses a period.
//!
//! For each node count N: starts `vcan-sim --axes N` on the interface, starts the nodes, sends
//! SYNC on absolute 1 ms deadlines for a few seconds and counts the periods in which fewer
//! than N TPDO1 arrived before the next SYNC went out (a missed period). Also reports the
//! library's own compute time per SYNC for N nodes (in-process, no bus).
//!
//!   cargo build --release -p vcan-sim --bins --examples
//!   target/release/examples/capacity --iface vcan0                     # host vcan0
//!   LINEGATE_CAN_HARNESS=uml scripts/can-runner target/release/examples/capacity # in UML
//!
//! Arguments: `--iface IFACE` (vcan0), `--seconds S` (3), `--nodes 1,2,4,...`, `--rpdo off`
//! (by default the master also sends one RPDO1 per node after each SYNC, as the gateway does).
use drives::socketcan::{from_socketcan, to_socketcan};
use drives::{CanFrame, CanNode, Instant};
use socketcan::{CanSocket, Socket};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use vcan_sim::{SimConfig, Simulator};

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn in_process_us_per_sync(n: u8) -> f64 {
    let mut sim = Simulator::from_config(&SimConfig::axes(n)).expect("config");
    sim.boot(Instant::ZERO);
    sim.handle_frame(Instant::ZERO, &CanFrame::new(0, &[1, 0]).expect("frame"));
    while sim.poll_transmit().is_some() {}
    let sync = CanFrame::new(0x80, &[]).expect("frame");
    let reps = 2000u64;
    let t = std::time::Instant::now();
    for k in 0..reps {
        sim.handle_frame(Instant::from_micros(k * 1000), &sync);
        while sim.poll_transmit().is_some() {}
    }
    t.elapsed().as_secs_f64() * 1e6 / reps as f64
}

fn on_bus(iface: &str, n: u8, seconds: f64, rpdos: bool) -> (u64, u64, u64) {
    let sock = CanSocket::open(iface).expect("open CAN socket");
    let exe = std::env::current_exe().expect("exe");
    let sim_exe = exe
        .parent()
        .and_then(|p| p.parent())
        .map(|p| p.join("vcan-sim"))
        .expect("target dir");
    let mut child = Command::new(&sim_exe)
        .args(["--axes", &n.to_string(), "--iface", iface, "--stats"])
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| {
            panic!(
                "spawn {}: {e} (cargo build -p vcan-sim first)",
                sim_exe.display()
            )
        });
    let mut booted = 0;
    sock.set_read_timeout(Duration::from_millis(200))
        .expect("timeout");
    let t0 = std::time::Instant::now();
    while booted < n && t0.elapsed() < Duration::from_secs(10) {
        if let Ok(f) = sock.read_frame() {
            if let Some(f) = from_socketcan(&f) {
                if f.std_id().is_some_and(|id| (0x701..=0x77F).contains(&id)) && f.data() == [0] {
                    booted += 1;
                }
            }
        }
    }
    let send = |f: CanFrame| sock.write_frame_insist(&to_socketcan(&f)).expect("write");
    send(CanFrame::new(0, &[1, 0]).expect("frame"));
    std::thread::sleep(Duration::from_millis(100));
    // A receiving thread counts TPDO1s (blocking reads wake at once; read timeouts in UML
    // have jiffy granularity, sleeps do not); this thread paces SYNC with absolute sleeps.
    let answered = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let rx = {
        let (answered, stop) = (answered.clone(), stop.clone());
        let sock = CanSocket::open(iface).expect("open CAN socket");
        sock.set_read_timeout(Duration::from_millis(50))
            .expect("timeout");
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                if let Ok(f) = sock.read_frame() {
                    if from_socketcan(&f)
                        .and_then(|f| f.std_id())
                        .is_some_and(|id| (0x181..=0x1FF).contains(&id))
                    {
                        answered.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        })
    };
    let periods = (seconds * 1000.0) as u64;
    let (mut missed, mut late_syncs) = (0u64, 0u64);
    let start = std::time::Instant::now();
    for k in 0..=periods {
        let deadline = start + Duration::from_millis(k);
        let now = std::time::Instant::now();
        if now < deadline {
            std::thread::sleep(deadline - now);
        } else if now > deadline + Duration::from_micros(500) {
            late_syncs += 1;
        }
        let got = answered.swap(0, Ordering::Relaxed);
        if k > 0 && got < u64::from(n) {
            missed += 1;
        }
        if k < periods {
            send(CanFrame::new(0x80, &[]).expect("frame"));
            // And what a master sends in each cycle: one RPDO1 per drive (controlword 0,
            // torque 0), as the gateway does.
            if rpdos {
                for id in 1..=u16::from(n) {
                    send(CanFrame::new(0x200 + id, &[0, 0, 0, 0]).expect("frame"));
                }
            }
        }
    }
    stop.store(true, Ordering::Relaxed);
    let _ = rx.join();
    let _ = child.kill();
    if let Ok(out) = child.wait_with_output() {
        let text = String::from_utf8_lossy(&out.stderr);
        if let Some(last) = text.lines().filter(|l| l.contains("stats")).nth(1) {
            println!("      {n:3} nodes, {last}");
        }
    }
    (periods, missed, late_syncs)
}

fn main() {
    let iface = arg("--iface").unwrap_or_else(|| "vcan0".into());
    let seconds: f64 = arg("--seconds").and_then(|s| s.parse().ok()).unwrap_or(3.0);
    let counts: Vec<u8> = arg("--nodes")
        .unwrap_or_else(|| "1,2,4,8,12,16,24,32,48,64".into())
        .split(',')
        .filter_map(|s| s.parse().ok())
        .collect();
    let rpdos = arg("--rpdo").is_none_or(|v| v != "off");
    println!(
        "RPDO1 per node and cycle: {}",
        if rpdos { "yes" } else { "no" }
    );
    println!("nodes | library us/SYNC | periods | missed | SYNC sent >0.5 ms late");
    for n in counts {
        let lib = in_process_us_per_sync(n);
        let (periods, missed, late) = on_bus(&iface, n, seconds, rpdos);
        println!(
            "{n:5} | {lib:15.1} | {periods:7} | {missed:6} ({:.2} %) | {late}",
            100.0 * missed as f64 / periods as f64
        );
    }
}
