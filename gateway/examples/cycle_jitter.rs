//! Compares ways of pacing a 1 ms cycle, side by side in one run, and prints a table of the
//! wake-up lateness against the ideal absolute deadline (p50, p99, max).
//!
//!     cargo run --release -p linegate --example cycle_jitter [-- PERIODS]
//!
//! On a shared virtual machine the tail is dominated by the VM being descheduled: compare the
//! rows with each other (medians and ratios), not with a line PC's figures.
use std::time::{Duration, Instant};

use linegate::pacer::Pacer;

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

fn row(name: &str, mut lateness: Vec<Duration>) {
    lateness.sort();
    println!(
        "| {name:<42} | {:>9.1} | {:>9.1} | {:>9.1} |",
        percentile(&lateness, 0.5).as_secs_f64() * 1e6,
        percentile(&lateness, 0.99).as_secs_f64() * 1e6,
        lateness.last().unwrap().as_secs_f64() * 1e6
    );
}

fn tokio_interval(periods: usize, period: Duration) -> Vec<Duration> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
        .unwrap();
    rt.block_on(async {
        let start = tokio::time::Instant::now() + period;
        let mut iv = tokio::time::interval_at(start, period);
        iv.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut out = Vec::with_capacity(periods);
        for _ in 0..periods {
            // `tick` returns the deadline it was due at.
            let due = iv.tick().await;
            out.push(Instant::now().saturating_duration_since(due.into_std()));
        }
        out
    })
}

fn pacer(periods: usize, period: Duration, spin: Duration) -> Vec<Duration> {
    let mut p = Pacer::new(period, spin);
    (0..periods).map(|_| p.wait().lateness).collect()
}

fn main() {
    let periods: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(5000);
    let period = Duration::from_millis(1);
    println!("wake-up lateness over {periods} periods of 1 ms, in microseconds");
    println!(
        "| {:<42} | {:>9} | {:>9} | {:>9} |",
        "method", "p50", "p99", "max"
    );
    println!("|{:-<44}|{:->11}|{:->11}|{:->11}|", "", "", "", "");
    row(
        "tokio::time::interval (current-thread)",
        tokio_interval(periods, period),
    );
    row(
        "Pacer: clock_nanosleep(ABSTIME), no spin",
        pacer(periods, period, Duration::ZERO),
    );
    row(
        "Pacer: clock_nanosleep + 50 us spin",
        pacer(periods, period, Duration::from_micros(50)),
    );
}
