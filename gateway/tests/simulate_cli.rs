//! `linegate simulate` end to end: table, JSON shape, PNG plots.
use std::process::Command;

#[test]
fn simulate_reversal_writes_table_json_and_plot() {
    let dir = std::env::temp_dir().join(format!("linegate-simulate-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("out.json");
    let plots = dir.join("plots");
    let out = Command::new(env!("CARGO_BIN_EXE_linegate"))
        .args(["simulate", "--scenario", "reversal", "--json"])
        .arg(&json)
        .arg("--plots")
        .arg(&plots)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    for word in ["controller", "rms", "reversal_peak", "pid_ff", "oracle"] {
        assert!(table.contains(word), "table lacks {word}:\n{table}");
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = v["scenarios"].as_array().unwrap();
    let controllers: Vec<&str> = rows
        .iter()
        .map(|r| r["controller"].as_str().unwrap())
        .collect();
    assert_eq!(controllers, ["pid", "pid_ff", "ii", "oracle"]);
    for r in rows {
        assert_eq!(r["scenario"], "reversal");
        for key in [
            "rms",
            "max",
            "reversal_peak",
            "rms_tail",
            "du",
            "saturation",
        ] {
            assert!(r[key].as_f64().is_some(), "{key} in {r}");
        }
    }
    let png = std::fs::read(plots.join("reversal.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn simulate_unknown_scenario_fails_with_the_list() {
    let out = Command::new(env!("CARGO_BIN_EXE_linegate"))
        .args(["simulate", "--scenario", "no-such"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("srv02-reversal"));
}
