//! Prints the axis benchmark table (a quick look without the gateway).
fn main() {
    let names: Vec<String> = std::env::args().skip(1).collect();
    for def in control::scenarios() {
        if !names.is_empty() && !names.iter().any(|n| n == def.name) {
            continue;
        }
        for run in (def.run)() {
            let cols: Vec<String> = run
                .metrics
                .iter()
                .map(|(n, v)| match v {
                    Some(x) => format!("{n} {x:.3e}"),
                    None => format!("{n} -"),
                })
                .collect();
            println!(
                "{:15} {:7} {}",
                run.scenario,
                run.controller,
                cols.join("  ")
            );
        }
    }
}
