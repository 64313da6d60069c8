//! Prints the metrics of the arm and heater scenarios as a table:
//! `cargo run -p control --release --example arm_process_table`.

fn main() {
    for def in control::scenarios()
        .into_iter()
        .filter(|d| d.name.starts_with("arm-") || d.name.starts_with("heater-"))
    {
        for run in (def.run)() {
            let cells: Vec<String> = run
                .metrics
                .iter()
                .map(|(n, v)| match v {
                    Some(v) => format!("{n}={v:.4e}"),
                    None => format!("{n}=null"),
                })
                .collect();
            println!(
                "{:<16} {:<13} {}",
                run.scenario,
                run.controller,
                cells.join("  ")
            );
        }
    }
}
