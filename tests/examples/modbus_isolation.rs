//! Does the Modbus side disturb the cycle? Runs linegate idle and then with Modbus clients
//! polling as fast as they can, and compares the cycle's wake-up lateness.
//!
//!     scripts/modbus-isolation [sim|vcan] [-- OPTIONS]      (builds release, then runs this)
//!     target/release/examples/modbus_isolation [--config PATH] [--seconds S] [--rounds R]
//!         [--clients N] [--address A] [--count C] [--vcan-sim PATH --sim-config PATH]
//!
//! Each round is two linegate runs of S seconds (`linegate run --duration-s S`, Modbus on a free
//! loopback port): idle (no client connected), then loaded (N clients, each on its own TCP
//! connection, reading C input registers from A back to back: the next request as soon as
//! the answer is in). The figures are those of linegate's own end-of-run "cycle summary" log
//! line for bus 0 (lateness p50/p99/max against the absolute deadline, 1 us buckets, over the
//! whole run). With `--vcan-sim`, a vcan-sim process is started per run too (the vcan path;
//! inside UML: `LINEGATE_CAN_HARNESS=uml scripts/can-runner ...`).
//!
//! `--interleave W` instead measures inside one linegate run, so that a change of the machine's
//! background load between runs cannot pass for an effect of the load: the clients stay
//! connected and are switched on and off every two of linegate's 1000-cycle timing windows, and
//! a monitor connection reads the bus 0 timing block (`bus0.window_cycles`, `bus0.jitter_*`)
//! every 20 ms to catch each complete window's figures; the second window of each phase is kept
//! (the first one holds the switch), W of each phase; the table gives the medians over them.
//!
//! linegate inherits the environment, so `LINEGATE__GATEWAY__REALTIME_PRIORITY=80` measures
//! with a SCHED_FIFO bus thread. A measurement, not a test: it prints, it does not judge.
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use tokio_modbus::client::Reader;

struct Args {
    linegate: PathBuf,
    config: PathBuf,
    seconds: f64,
    rounds: usize,
    clients: usize,
    address: u16,
    count: u16,
    vcan_sim: Option<PathBuf>,
    sim_config: Option<PathBuf>,
    interleave: Option<usize>,
    client_nice: i32,
}

fn parse_args() -> Args {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut a = Args {
        linegate: root.join("target/release/linegate"),
        config: root.join("config/demo.toml"),
        seconds: 10.0,
        rounds: 2,
        clients: 8,
        // The bus 0 timing block: 84 registers, the largest contiguous block of the map.
        address: 4000,
        count: 84,
        vcan_sim: None,
        sim_config: None,
        interleave: None,
        client_nice: 0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut v = || it.next().unwrap_or_else(|| panic!("{k} needs a value"));
        match k.as_str() {
            "--linegate" => a.linegate = v().into(),
            "--config" => a.config = v().into(),
            "--seconds" => a.seconds = v().parse().expect("--seconds"),
            "--rounds" => a.rounds = v().parse().expect("--rounds"),
            "--clients" => a.clients = v().parse().expect("--clients"),
            "--address" => a.address = v().parse().expect("--address"),
            "--count" => a.count = v().parse().expect("--count"),
            "--vcan-sim" => a.vcan_sim = Some(v().into()),
            "--sim-config" => a.sim_config = Some(v().into()),
            "--interleave" => a.interleave = Some(v().parse().expect("--interleave")),
            "--client-nice" => a.client_nice = v().parse().expect("--client-nice"),
            other => panic!(
                "unknown option {other} (see the header of tests/examples/modbus_isolation.rs)"
            ),
        }
    }
    a
}

/// Bus 0's end-of-run figures, from linegate's "cycle summary" line.
#[derive(Debug, Clone, Copy, Default)]
struct Summary {
    cycles: f64,
    late_tpdos: f64,
    p50: f64,
    p99: f64,
    max: f64,
    compute_p99: f64,
    missed: f64,
}

fn summary_of(line: &str) -> Option<Summary> {
    let v: serde_json::Value = serde_json::from_str(line).ok()?;
    let f = v.get("fields")?;
    if !f.get("message")?.as_str()?.starts_with("cycle summary") || f.get("bus")? != 0 {
        return None;
    }
    let n = |k: &str| f.get(k).and_then(|x| x.as_f64()).unwrap_or(f64::NAN);
    Some(Summary {
        cycles: n("cycles"),
        late_tpdos: n("late_tpdos"),
        p50: n("lateness_p50_us"),
        p99: n("lateness_p99_us"),
        max: n("lateness_max_us"),
        compute_p99: n("compute_p99_us"),
        missed: n("missed_deadlines"),
    })
}

struct Run {
    summary: Summary,
    requests: u64,
    errors: u64,
    load_s: f64,
    /// `--interleave`: the kept windows.
    windows: Vec<Window>,
    active_clients: u64,
}

/// One complete 1000-cycle timing window of bus 0, as read from the register map.
#[derive(Debug, Clone, Copy)]
struct Window {
    loaded: bool,
    p50: f64,
    p99: f64,
    max: f64,
    requests_per_s: f64,
    /// Its coarse lateness histogram: the difference of bus0.jitter_hist0..15 over the window.
    hist: [u32; 16],
}

fn f32_at(w: &[u16], i: usize) -> f64 {
    f64::from(f32::from_bits(
        (u32::from(w[i]) << 16) | u32::from(w[i + 1]),
    ))
}

/// `--interleave`: switches the load every two complete timing windows of bus 0 and keeps the
/// figures of the second window of each phase, until `want` windows of each phase are kept.
async fn interleave(
    addr: SocketAddr,
    load_on: Arc<AtomicBool>,
    requests: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    want: usize,
) -> Vec<Window> {
    let mut ctx = tokio_modbus::client::tcp::connect(addr)
        .await
        .expect("monitor connection");
    let mut kept = Vec::new();
    let mut in_phase = 0; // complete windows seen in the current phase
    let mut last_cycles = 0u32;
    let mut last_requests = 0u64;
    let mut last_t = Instant::now();
    let mut last_hist: Option<(u32, [u32; 16])> = None;
    while (kept.iter().filter(|w: &&Window| w.loaded).count() < want
        || kept.iter().filter(|w| !w.loaded).count() < want)
        && !stop.load(Ordering::Relaxed)
    {
        tokio::time::sleep(Duration::from_millis(20)).await;
        // bus0.cycles .. bus0.window_cycles and bus0.jitter_hist0..15: 4000..4052.
        let Ok(Ok(w)) = ctx.read_input_registers(4000, 52).await else {
            continue;
        };
        let u32_at = |i: usize| (u32::from(w[i]) << 16) | u32::from(w[i + 1]);
        let hist: [u32; 16] = std::array::from_fn(|k| u32_at(20 + 2 * k));
        let cycles = (u32::from(w[0]) << 16) | u32::from(w[1]);
        let window = (u32::from(w[18]) << 16) | u32::from(w[19]);
        if window != 1000 || cycles == last_cycles {
            continue;
        }
        last_cycles = cycles;
        // Consecutive complete windows: the histogram difference is exactly this window's.
        let window_hist = last_hist
            .filter(|(c, _)| cycles.wrapping_sub(*c) == 1000)
            .map(|(_, h)| std::array::from_fn(|k| hist[k].wrapping_sub(h[k])));
        last_hist = Some((cycles, hist));
        let n = requests.load(Ordering::Relaxed);
        // Over the time between two complete windows (1000 cycles, plus skipped deadlines).
        let rate = (n - last_requests) as f64 / last_t.elapsed().as_secs_f64();
        last_requests = n;
        last_t = Instant::now();
        in_phase += 1;
        let loaded = load_on.load(Ordering::Relaxed);
        if in_phase == 2 {
            kept.push(Window {
                loaded,
                p50: f32_at(&w, 6),
                p99: f32_at(&w, 8),
                max: f32_at(&w, 10),
                requests_per_s: rate,
                hist: window_hist.unwrap_or([0; 16]),
            });
            load_on.store(!loaded, Ordering::Relaxed);
            in_phase = 0;
        }
    }
    kept
}

fn kill(child: &mut Child) {
    let _ = child.kill();
    let _ = child.wait();
}

fn one_run(a: &Args, clients: usize) -> Run {
    let seconds = match a.interleave {
        // Four windows per pair of kept ones, with room for skipped deadlines and the boot;
        // linegate is stopped (SIGTERM) as soon as the windows are in.
        Some(w) => 8.0 * w as f64 + 30.0,
        None => a.seconds,
    };
    let mut sim = a.vcan_sim.as_ref().map(|bin| {
        let mut cmd = Command::new(bin);
        if let Some(c) = &a.sim_config {
            cmd.arg("--config").arg(c);
        }
        let child = cmd
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start vcan-sim");
        std::thread::sleep(Duration::from_millis(500));
        child
    });
    let mut gw = Command::new(&a.linegate)
        .args(["run", "--log-format", "json", "--duration-s"])
        .arg(seconds.to_string())
        .arg("--config")
        .arg(&a.config)
        .env("LINEGATE__MODBUS__LISTEN", "127.0.0.1:0")
        .env("LINEGATE__GATEWAY__STATUS_INTERVAL_S", "0")
        // The load clients and the monitor of --interleave, all served.
        .env(
            "LINEGATE__MODBUS__MAX_CONNECTIONS",
            (a.clients + 2).to_string(),
        )
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("start {}: {e}", a.linegate.display()));
    let (tx, rx) = mpsc::channel::<String>();
    let stderr = gw.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut log = Vec::new();
    let addr: SocketAddr = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(10))
            .unwrap_or_else(|_| panic!("linegate did not listen; it printed:\n{}", log.join("\n")));
        if let Some(rest) = line.split("modbus: listening on ").nth(1) {
            break rest.split('"').next().unwrap().parse().unwrap();
        }
        log.push(line);
    };
    let stop = Arc::new(AtomicBool::new(false));
    let requests = Arc::new(AtomicU64::new(0));
    let errors = Arc::new(AtomicU64::new(0));
    // Clients that had at least one answer (a client beyond modbus.max_connections has none).
    let active = Arc::new(AtomicU64::new(0));
    let load_on = Arc::new(AtomicBool::new(a.interleave.is_none()));
    let (windows_tx, windows_rx) = mpsc::channel();
    let t0 = Instant::now();
    let load = (clients > 0).then(|| {
        let (stop, requests, errors) = (stop.clone(), requests.clone(), errors.clone());
        let active = active.clone();
        let (address, count) = (a.address, a.count);
        let (load_on, want, nice) = (load_on.clone(), a.interleave, a.client_nice);
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .on_thread_start(move || {
                    // SAFETY: plain integers; 0 is the calling thread (Linux: per thread).
                    unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
                })
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async move {
                let mut tasks = Vec::new();
                if let Some(want) = want {
                    let (load_on, requests, stop) =
                        (load_on.clone(), requests.clone(), stop.clone());
                    tasks.push(tokio::spawn(async move {
                        let kept = interleave(addr, load_on, requests, stop, want).await;
                        let _ = windows_tx.send(kept);
                    }));
                }
                for _ in 0..clients {
                    let (stop, requests, errors) = (stop.clone(), requests.clone(), errors.clone());
                    let (load_on, active) = (load_on.clone(), active.clone());
                    tasks.push(tokio::spawn(async move {
                        let Ok(mut ctx) = tokio_modbus::client::tcp::connect(addr).await else {
                            errors.fetch_add(1, Ordering::Relaxed);
                            return;
                        };
                        let mut answered = false;
                        while !stop.load(Ordering::Relaxed) {
                            if !load_on.load(Ordering::Relaxed) {
                                tokio::time::sleep(Duration::from_millis(1)).await;
                                continue;
                            }
                            match ctx.read_input_registers(address, count).await {
                                Ok(Ok(w)) if w.len() == usize::from(count) => {
                                    requests.fetch_add(1, Ordering::Relaxed);
                                    if !answered {
                                        answered = true;
                                        active.fetch_add(1, Ordering::Relaxed);
                                    }
                                }
                                Ok(_) => {
                                    errors.fetch_add(1, Ordering::Relaxed);
                                }
                                Err(_) => {
                                    // The server went away (the run ended).
                                    return;
                                }
                            }
                        }
                    }));
                }
                for t in tasks {
                    let _ = t.await;
                }
            });
        })
    });
    // Until linegate has printed its summary: the server still answers during the controlled
    // stop at the end of the run, which the summary covers too, so the load goes on until then.
    let mut summary = None;
    let mut windows = None;
    let deadline = Instant::now() + Duration::from_secs_f64(seconds + 15.0);
    while summary.is_none() && Instant::now() < deadline {
        if windows.is_none() {
            windows = windows_rx.try_recv().ok();
            if windows.is_some() {
                // The controlled stop and the summary, now.
                // SAFETY: plain integers; the pid is our child's.
                unsafe { libc::kill(gw.id() as i32, libc::SIGTERM) };
            }
        }
        if let Ok(line) = rx.recv_timeout(Duration::from_millis(100)) {
            summary = summary.or_else(|| summary_of(&line));
            log.push(line);
        }
    }
    stop.store(true, Ordering::Relaxed);
    let load_s = t0.elapsed().as_secs_f64();
    if let Some(h) = load {
        let _ = h.join();
    }
    let _ = gw.wait();
    if let Some(s) = sim.as_mut() {
        kill(s);
    }
    let summary = summary.unwrap_or_else(|| {
        panic!(
            "no cycle summary from linegate; it printed:\n{}",
            log.join("\n")
        )
    });
    Run {
        summary,
        requests: requests.load(Ordering::Relaxed),
        errors: errors.load(Ordering::Relaxed),
        load_s,
        windows: windows.unwrap_or_default(),
        active_clients: active.load(Ordering::Relaxed),
    }
}

fn main() {
    let a = parse_args();
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!(
        "linegate {} --config {}, {} s per run, {} round(s); loaded: {} clients x read {} input registers at {} back to back; {} CPUs; realtime_priority {}",
        a.linegate.display(),
        a.config.display(),
        a.seconds,
        a.rounds,
        a.clients,
        a.count,
        a.address,
        cpus,
        std::env::var("LINEGATE__GATEWAY__REALTIME_PRIORITY").unwrap_or_else(|_| "off".into()),
    );
    if let Some(want) = a.interleave {
        let run = one_run(&a, a.clients);
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            if v.is_empty() {
                f64::NAN
            } else {
                v[v.len() / 2]
            }
        };
        let pick = |loaded: bool, k: usize| {
            median(
                run.windows
                    .iter()
                    .filter(|w| w.loaded == loaded)
                    .map(|w| [w.p50, w.p99, w.max, w.requests_per_s][k])
                    .collect(),
            )
        };
        // Pooled over the phase's windows: the share of cycles at least 2^(k-1) us late.
        let share_from = |loaded: bool, k: usize| {
            let (mut above, mut all) = (0u64, 0u64);
            for w in run.windows.iter().filter(|w| w.loaded == loaded) {
                above += w.hist[k..].iter().map(|&c| u64::from(c)).sum::<u64>();
                all += w.hist.iter().map(|&c| u64::from(c)).sum::<u64>();
            }
            1000.0 * above as f64 / all.max(1) as f64
        };
        // Pooled over the phase's windows: the coarse bucket holding the p99 of all its cycles.
        let pooled_p99 = |loaded: bool| {
            let mut h = [0u64; 16];
            for w in run.windows.iter().filter(|w| w.loaded == loaded) {
                for (acc, c) in h.iter_mut().zip(w.hist) {
                    *acc += u64::from(c);
                }
            }
            let want = (0.99 * h.iter().sum::<u64>() as f64).ceil() as u64;
            let mut seen = 0;
            for (k, c) in h.iter().enumerate() {
                seen += c;
                if seen >= want.max(1) {
                    let lo = if k == 0 { 0 } else { 1u64 << (k - 1) };
                    return if k == 15 {
                        format!(">= {lo}")
                    } else {
                        format!("{lo}..{}", (1u64 << k) - 1)
                    };
                }
            }
            "-".into()
        };
        println!();
        println!("interleaved in one run, {want} complete 1000-cycle windows per phase kept; {} of {} load clients answered; medians over the windows:", run.active_clients, a.clients);
        println!();
        println!("| phase | windows | requests/s | lateness p50 us | p99 us | max us | pooled p99 bucket us | cycles >= 128 us late (per mille, pooled) | >= 1024 us |");
        println!("|---|---|---|---|---|---|---|---|---|");
        for (name, loaded) in [("idle", false), ("loaded", true)] {
            println!(
                "| {name} | {} | {:.0} | {:.0} | {:.0} | {:.0} | {} | {:.1} | {:.1} |",
                run.windows.iter().filter(|w| w.loaded == loaded).count(),
                pick(loaded, 3),
                pick(loaded, 0),
                pick(loaded, 1),
                pick(loaded, 2),
                pooled_p99(loaded),
                share_from(loaded, 8),
                share_from(loaded, 11)
            );
        }
        let p99 = |loaded: bool| -> Vec<String> {
            run.windows
                .iter()
                .filter(|w| w.loaded == loaded)
                .map(|w| format!("{:.0}", w.p99))
                .collect()
        };
        println!();
        println!("p99 per window, idle:   {}", p99(false).join(" "));
        println!("p99 per window, loaded: {}", p99(true).join(" "));
        let s = run.summary;
        println!(
            "whole run (linegate's cycle summary): {:.0} cycles, {:.0} missed deadlines, lateness p50 {:.0} p99 {:.0} max {:.0} us",
            s.cycles, s.missed, s.p50, s.p99, s.max
        );
        println!();
        println!(
            "median p99: idle {:.0} us, loaded {:.0} us: loaded/idle = {:.2} (target: at most 1.20)",
            pick(false, 1),
            pick(true, 1),
            pick(true, 1) / pick(false, 1)
        );
        return;
    }
    println!();
    println!("| round | phase  | requests/s | cycles | late TPDOs | missed | lateness p50 us | p99 us | max us | compute p99 us |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    if a.rounds == 0 {
        return; // `--rounds 0`: built and started, nothing measured
    }
    let mut idle_p99 = Vec::new();
    let mut loaded_p99 = Vec::new();
    let mut rates = Vec::new();
    for r in 1..=a.rounds {
        for (phase, clients) in [("idle", 0), ("loaded", a.clients)] {
            let run = one_run(&a, clients);
            let s = run.summary;
            let rate = run.requests as f64 / run.load_s;
            println!(
                "| {r} | {phase:<6} | {:>10.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} |{}",
                rate,
                s.cycles,
                s.late_tpdos,
                s.missed,
                s.p50,
                s.p99,
                s.max,
                s.compute_p99,
                match (run.errors, clients > 0 && run.active_clients < clients as u64) {
                    (0, false) => String::new(),
                    (e, _) => format!(
                        " ({e} failed requests, {} of {clients} clients answered)",
                        run.active_clients
                    ),
                }
            );
            if clients == 0 {
                idle_p99.push(s.p99);
            } else {
                loaded_p99.push(s.p99);
                rates.push(rate);
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (i, l) = (median(&mut idle_p99), median(&mut loaded_p99));
    println!();
    println!(
        "median over rounds: idle p99 {i:.0} us, loaded p99 {l:.0} us ({:.0} requests/s): loaded/idle = {:.2} (target: at most 1.20)",
        median(&mut rates),
        l / i
    );
}
