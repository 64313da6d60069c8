//! Capacity of the gateway (issue 17): the cost of one steady cycle of a bus engine with 1, 4, 8
//! and 16 axes, and of 8 buses of 4 axes stepped one after another in one process, the drives
//! fed synthetic TPDOs (`tests/steady_bus`). `cargo bench -p linegate --bench cycle` runs the
//! criterion groups, then prints a Markdown table (per-cycle and per-axis cost, and the fraction
//! of one core that 32 axes at 1 kHz take); `CYCLE_TABLE_ONLY=1 cargo bench -p linegate --bench
//! cycle` prints only the table. Nothing here asserts on time: the numbers depend on the machine.
use std::hint::black_box;
use std::time::Instant as WallClock;

use criterion::{BenchmarkId, Criterion};

#[path = "../tests/steady_bus/mod.rs"]
mod steady_bus;
use steady_bus::{Rig, PERIOD_MS};

/// The single-bus cases (axes on one bus) and the multi-bus one (buses x axes).
const SINGLE_BUS_AXES: [usize; 4] = [1, 4, 8, 16];
const MULTI_BUS: (usize, usize) = (8, 4);

/// The hand-timed table: cycles per batch, and batches (the median is reported).
const TABLE_CYCLES: usize = 20_000;
const TABLE_BATCHES: usize = 5;

/// Several buses of one process, stepped one after another (what one core would do if the
/// gateway's bus threads shared it).
struct Line {
    buses: Vec<Rig>,
}

impl Line {
    fn new(buses: usize, axes: usize) -> Self {
        Self {
            buses: (0..buses)
                .map(|b| Rig::online(&format!("bus{b}"), axes))
                .collect(),
        }
    }

    fn axes(&self) -> usize {
        self.buses.iter().map(Rig::axes).sum()
    }

    fn step(&mut self) -> usize {
        self.buses.iter_mut().map(Rig::step).sum()
    }

    fn expect_healthy(&self, case: &str) {
        for r in &self.buses {
            r.expect_healthy(case);
        }
    }
}

/// The case's name in criterion's ids and in the table.
fn case_name(buses: usize, axes: usize) -> String {
    if buses == 1 {
        format!("1 bus x {axes}")
    } else {
        format!("{buses} buses x {axes}")
    }
}

/// Every case: (buses, axes per bus).
fn cases() -> Vec<(usize, usize)> {
    SINGLE_BUS_AXES
        .iter()
        .map(|&a| (1, a))
        .chain(std::iter::once(MULTI_BUS))
        .collect()
}

fn engine_cycle(c: &mut Criterion) {
    let mut g = c.benchmark_group("engine_cycle");
    for (buses, axes) in cases() {
        let mut line = Line::new(buses, axes);
        g.bench_function(BenchmarkId::from_parameter(case_name(buses, axes)), |b| {
            b.iter(|| black_box(line.step()))
        });
        line.expect_healthy(&case_name(buses, axes));
    }
    g.finish();
}

/// Median of `TABLE_BATCHES` batches of `TABLE_CYCLES` cycles, in ns per cycle.
fn hand_timed_ns(line: &mut Line) -> f64 {
    for _ in 0..TABLE_CYCLES / 10 {
        black_box(line.step());
    }
    let mut batches: Vec<f64> = (0..TABLE_BATCHES)
        .map(|_| {
            let t0 = WallClock::now();
            for _ in 0..TABLE_CYCLES {
                black_box(line.step());
            }
            t0.elapsed().as_secs_f64() * 1e9 / TABLE_CYCLES as f64
        })
        .collect();
    batches.sort_by(f64::total_cmp);
    batches[batches.len() / 2]
}

/// The capacity table: per case the median cost of a cycle and per axis; for the 8 x 4 case
/// (32 axes) the fraction of one core at 1 kHz (cost of a cycle x 1000 cycles per second).
fn print_table() {
    println!();
    println!(
        "Capacity ({TABLE_BATCHES} batches of {TABLE_CYCLES} cycles, median; 1 kHz = 1 000 000 ns per second):"
    );
    println!();
    println!("| case | axes | ns per cycle | ns per axis | one core at 1 kHz |");
    println!("|---|---:|---:|---:|---:|");
    for (buses, axes) in cases() {
        let mut line = Line::new(buses, axes);
        let ns = hand_timed_ns(&mut line);
        line.expect_healthy(&case_name(buses, axes));
        let n = line.axes();
        let core = ns * (1000 / PERIOD_MS) as f64 / 1e9;
        println!(
            "| {} | {n} | {ns:.0} | {:.0} | {:.2} % |",
            case_name(buses, axes),
            ns / n as f64,
            core * 100.0
        );
    }
    println!();
    println!("(the last column is the fraction of one core the case's axes take at 1 kHz; the issue's target: 32 axes, the 8 buses x 4 row, under 10 %)");
}

/// The table is a measurement: printed under `cargo bench` (which passes `--bench`) or with
/// `CYCLE_TABLE_ONLY`, not when `cargo test --benches` runs each case once or on `--list`.
fn table_wanted(table_only: bool) -> bool {
    let args: Vec<String> = std::env::args().collect();
    let listing = args.iter().any(|a| a == "--list" || a == "--test");
    table_only || (args.iter().any(|a| a == "--bench") && !listing)
}

fn main() {
    let table_only = std::env::var_os("CYCLE_TABLE_ONLY").is_some();
    if !table_only {
        let mut c = Criterion::default().configure_from_args();
        engine_cycle(&mut c);
        c.final_summary();
    }
    if table_wanted(table_only) {
        print_table();
    }
}
