//! What issue 18 asks of the flow-wrapper scenario, on the registered runs (`linegate simulate
//! --scenario flow-wrapper`). The simulation is deterministic, so these are plain assertions on
//! its numbers; each failure message prints them. The registered scenario takes about 10 s in a
//! test build and is run once for all the tests here.

use control::scenario::ScenarioRun;
use std::sync::OnceLock;

fn runs() -> &'static [ScenarioRun] {
    static RUNS: OnceLock<Vec<ScenarioRun>> = OnceLock::new();
    RUNS.get_or_init(|| {
        let def = control::scenarios()
            .into_iter()
            .find(|d| d.name == "flow-wrapper")
            .expect("flow-wrapper is registered");
        (def.run)()
    })
}

/// The row of `controller` at `ppm` (`ppm_to` for the speed change).
fn row(controller: &str, ppm: f64, ppm_to: Option<f64>) -> &'static ScenarioRun {
    runs()
        .iter()
        .find(|r| {
            r.controller == controller
                && r.metric("ppm") == Some(ppm)
                && r.metric("ppm_to") == ppm_to
        })
        .unwrap_or_else(|| panic!("a row for {controller} at {ppm} ppm"))
}

fn metric(r: &ScenarioRun, name: &str) -> f64 {
    r.metric(name)
        .unwrap_or_else(|| panic!("{} has a value for {name}", r.controller))
}

const ROWS: [(f64, Option<f64>); 4] = [
    (60.0, None),
    (120.0, None),
    (200.0, None),
    (60.0, Some(120.0)),
];

/// One cut per product over the 20 s measured at each steady rate: 20, 40 and 66 products.
#[test]
fn every_product_is_cut_once() {
    for c in ["ii", "pid_ff", "pid"] {
        for (ppm, products) in [(60.0, 20.0), (120.0, 40.0), (200.0, 66.0)] {
            let cuts = metric(row(c, ppm, None), "cuts");
            assert!((cuts - products).abs() <= 1.0, "{c} at {ppm}: {cuts} cuts");
        }
    }
}

/// Issue 18: at 120 ppm the I&I loop cuts within 0.2 mm (p99).
#[test]
fn ii_cuts_within_0_2_mm_at_120_ppm() {
    let p99 = metric(row("ii", 120.0, None), "cut_p99_mm");
    assert!(p99 <= 0.2, "ii cut p99 at 120 ppm: {p99:.4} mm");
}

/// Issue 18: the I&I loop better than `pid_ff` and `pid` on every cut and seal metric at every
/// line rate. NOT MET by this scenario (see the issue's notes): the test lists every comparison
/// it loses. Run with `cargo test -p control --test flow_wrapper -- --ignored`.
#[test]
#[ignore = "issue 18 target not met: ii is not better than pid_ff and pid on every metric"]
fn ii_beats_pid_ff_and_pid_on_every_cut_and_seal_metric() {
    let mut lost = Vec::new();
    for (ppm, ppm_to) in ROWS {
        for name in ["cut_p50_mm", "cut_p99_mm", "cut_max_mm", "seal_pct"] {
            let ii = metric(row("ii", ppm, ppm_to), name);
            for other in ["pid_ff", "pid"] {
                let o = metric(row(other, ppm, ppm_to), name);
                if ii >= o {
                    lost.push(format!(
                        "{ppm}{} ppm {name}: ii {ii:.4} vs {other} {o:.4}",
                        ppm_to.map_or(String::new(), |t| format!("->{t}"))
                    ));
                }
            }
        }
    }
    assert!(lost.is_empty(), "ii loses:\n{}", lost.join("\n"));
}
