//! `linegate simulate`: runs the offline scenarios of [`control::scenarios`] and reports them as
//! a table, a JSON file and PNG plots. The maths is all in `control`; this module only selects,
//! formats and writes. It knows no metric or channel names: the table columns and JSON keys come
//! from each run's metrics, the plots from each scenario's panels.

mod plot;

use anyhow::{bail, Context};
use control::scenario::{ScenarioDef, ScenarioRun};
use serde::ser::{Serialize, SerializeMap, Serializer};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Arguments of `linegate simulate`.
#[derive(clap::Args, Debug, Clone)]
pub struct SimulateArgs {
    /// Scenario name, or `all`.
    #[arg(long, default_value = "all")]
    pub scenario: String,
    /// Write the results as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write one PNG figure per scenario into this directory.
    #[arg(long)]
    pub plots: Option<PathBuf>,
}

/// The scenarios selected by name (`all` for every one).
pub fn select(name: &str) -> anyhow::Result<Vec<ScenarioDef>> {
    let all = control::scenarios();
    if name == "all" {
        return Ok(all);
    }
    let names: Vec<&str> = all.iter().map(|d| d.name).collect();
    match all.iter().position(|d| d.name == name) {
        Some(i) => Ok(vec![all[i].clone()]),
        None => bail!(
            "unknown scenario {name:?}; known: all, {}",
            names.join(", ")
        ),
    }
}

/// Runs `linegate simulate`: prints the table, writes JSON and plots if asked.
pub fn run(args: &SimulateArgs) -> anyhow::Result<()> {
    let defs = select(&args.scenario)?;
    let mut all_runs = Vec::new();
    for def in &defs {
        let runs = (def.run)();
        print!("{}", table(def, &runs));
        if let Some(dir) = &args.plots {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("creating plot directory {}", dir.display()))?;
            let path = dir.join(format!("{}.png", def.name));
            plot::draw(def, &runs, &path).with_context(|| format!("drawing {}", path.display()))?;
            println!("plot: {}", path.display());
        }
        all_runs.extend(runs);
    }
    if let Some(path) = &args.json {
        write_json(&all_runs, path)?;
        println!("json: {}", path.display());
    }
    Ok(())
}

/// The printed table of one scenario: a row per controller, a column per metric (the names of
/// the first run's metrics, in order).
pub fn table(def: &ScenarioDef, runs: &[ScenarioRun]) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "\n{} - {}", def.name, def.description);
    let Some(first) = runs.first() else {
        let _ = writeln!(out, "  (no runs)");
        return out;
    };
    let names: Vec<&str> = first.metrics.iter().map(|(n, _)| *n).collect();
    let width = names.iter().map(|n| n.len()).max().unwrap_or(0).max(10);
    let cw = runs
        .iter()
        .map(|r| r.controller.len())
        .max()
        .unwrap_or(0)
        .max(10);
    let _ = write!(out, "  {:cw$}", "controller");
    for n in &names {
        let _ = write!(out, " {n:>width$}");
    }
    out.push('\n');
    for r in runs {
        let _ = write!(out, "  {:cw$}", r.controller);
        for n in &names {
            let cell = match r.metric(n) {
                Some(v) => format_value(v),
                None => "-".to_string(),
            };
            let _ = write!(out, " {cell:>width$}");
        }
        out.push('\n');
    }
    out
}

/// Whole numbers (counts, grid choices) as integers, everything else in scientific notation so
/// that a column of errors of different magnitudes lines up.
fn format_value(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e6 {
        format!("{v:.0}")
    } else {
        format!("{v:.3e}")
    }
}

/// One JSON row: `{"scenario":..,"controller":..,<metric>:<value or null>,...}`, keys in order.
struct Row<'a>(&'a ScenarioRun);

impl Serialize for Row<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let r = self.0;
        let mut m = s.serialize_map(Some(2 + r.metrics.len()))?;
        m.serialize_entry("scenario", &r.scenario)?;
        m.serialize_entry("controller", &r.controller)?;
        for (name, value) in &r.metrics {
            m.serialize_entry(name, &value.filter(|v| v.is_finite()))?;
        }
        m.end()
    }
}

/// The JSON document `{"scenarios":[row, ...]}`.
pub fn to_json(runs: &[ScenarioRun]) -> serde_json::Result<String> {
    #[derive(serde::Serialize)]
    struct Doc<'a> {
        scenarios: Vec<Row<'a>>,
    }
    serde_json::to_string_pretty(&Doc {
        scenarios: runs.iter().map(Row).collect(),
    })
}

fn write_json(runs: &[ScenarioRun], path: &Path) -> anyhow::Result<()> {
    let text = to_json(runs)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::scenario::Trace;

    fn fake() -> ScenarioRun {
        ScenarioRun {
            scenario: "s".into(),
            controller: "c".into(),
            metrics: vec![
                ("zeta", Some(1.5)),
                ("alpha", None),
                ("inf", Some(f64::INFINITY)),
            ],
            trace: Trace::default(),
        }
    }

    #[test]
    fn json_keeps_order_and_writes_null() {
        let j = to_json(&[fake()]).unwrap();
        let v: serde_json::Value = serde_json::from_str(&j).unwrap();
        let row = &v["scenarios"][0];
        assert_eq!(row["scenario"], "s");
        assert_eq!(row["zeta"], 1.5);
        assert!(row["alpha"].is_null() && row["inf"].is_null());
        let (a, z) = (j.find("\"alpha\"").unwrap(), j.find("\"zeta\"").unwrap());
        assert!(z < a, "metric order preserved");
    }

    #[test]
    fn unknown_scenario_is_an_error_naming_the_known_ones() {
        let e = select("nope").unwrap_err().to_string();
        assert!(e.contains("reversal"), "{e}");
    }
}
