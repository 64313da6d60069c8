//! The `reversal` benchmark through real processes: a linegate process (`run --demo`, the
//! built-in pattern being the reversal reference 0.1 (1 - cos(pi t)) rad) against a vcan-sim
//! process on vcan0, its RMS tracking error computed from linegate's `--trace-axis` CSV over
//! the window `gateway/tests/sim_reversal.rs` uses (10 000 cycles from the first one that
//! commands torque), and compared with `linegate simulate`'s offline figure for `ii`, computed
//! here through the `control` crate.
use std::process::Command;
use std::sync::Mutex;
use std::time::Duration;

use system_tests::line::start_prompt_sim;
use system_tests::{require_can_interface, workspace_bin, Proc};

const CONFIG: &str = r#"
[gateway]
status_interval_s = 0

[modbus]
enabled = false

[[bus]]
name = "line"
interface = "vcan0"
# UML: a late TPDO holds the torque for a cycle instead of faulting the axis; how many there
# were is printed (linegate's cycle summary).
max_missing_tpdos = 50
sdo_timeout_ms = 500
retries = 5
# and a torque RPDO deadline UML's scheduler cannot trip (on a line PC: the default).
master = { rpdo_deadline_ms = 200 }
[[bus.axis]]
name = "knife"
node_id = 1
"#;

/// Cycles of the offline `reversal` scenario (10 s at 1 kHz).
const WINDOW: usize = 10_000;

/// `linegate simulate`'s offline RMS of the `reversal` scenario for `controller`.
fn offline_rms(controller: &str) -> f64 {
    control::scenarios()
        .into_iter()
        .find(|d| d.name == "reversal")
        .map(|d| (d.run)())
        .unwrap()
        .into_iter()
        .find(|r| r.controller == controller)
        .and_then(|r| r.metric("rms"))
        .unwrap()
}

/// One run: `drives` simulated drives (nodes 1..) on vcan0 and linegate's demo with `config`,
/// traced on `axis`; the RMS tracking error over the window [rad], the late TPDOs of the cycle
/// summary, and the summary.
fn reversal_run(tag: &str, config: &str, drives: usize, axis: &str) -> (f64, u64, String) {
    require_can_interface("vcan0");
    let dir = std::env::temp_dir().join(format!("linegate-reversal-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("gateway.toml");
    std::fs::write(&cfg, system_tests::line::sync_from_the_gateway(config)).unwrap();
    // The simulated drive's own EDS, for a configuration whose axes name `eds = "drive.eds"`.
    let eds = Command::new(workspace_bin("vcan-sim"))
        .arg("eds")
        .output()
        .unwrap();
    assert!(eds.status.success(), "vcan-sim eds: {eds:?}");
    std::fs::write(dir.join("drive.eds"), eds.stdout).unwrap();
    let trace = dir.join(format!("{axis}.csv"));
    // Process ids repeat from one UML boot to the next: never read an earlier run's trace.
    let _ = std::fs::remove_file(&trace);
    // The simulator at real-time priority: with it at normal priority 6 runs of 6 failed in
    // UML (ratio 1.25 to 2.25, 37 to 153 late TPDOs), see start_prompt_sim.
    let _sim = start_prompt_sim("vcan0", drives);
    std::thread::sleep(Duration::from_millis(300));
    let mut cmd = Command::new(workspace_bin("linegate"));
    cmd.env(
        "LINEGATE__GATEWAY__REALTIME_PRIORITY",
        system_tests::line::NORMAL_PRIORITY,
    );
    cmd.args(["run", "--log-format", "json", "--demo"])
        .arg("--config")
        .arg(&cfg)
        .args(["--trace-axis", axis, "--trace-file"])
        .arg(&trace);
    let mut gw = Proc::spawn("linegate", cmd);
    // Run until the trace holds the boot, the window and a margin (a loaded machine runs fewer
    // cycles per second than 1000: cycles count, not seconds), then a controlled stop.
    let t0 = std::time::Instant::now();
    while std::fs::read_to_string(&trace).map_or(0, |t| t.lines().count()) < WINDOW + 3000 {
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "the trace did not reach {} rows in 90 s:\n{}",
            WINDOW + 3000,
            gw.output().join("\n")
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    gw.signal("TERM");
    let status = gw.wait_exit(Duration::from_secs(20));
    let log = gw.output().join("\n");
    assert!(status.success(), "linegate exited {status:?}:\n{log}");
    let summary = gw.wait_for("cycle summary", Duration::from_secs(1));
    let layout = gw.wait_for("PDO layout", Duration::from_secs(1));
    let csv = std::fs::read_to_string(&trace).unwrap();
    let header = csv.lines().next().unwrap().split(',');
    let col = |name: &str| {
        header
            .clone()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no {name} column"))
    };
    let (err_col, torque_col) = (col("error_rad"), col("torque_nm"));
    let rows: Vec<(f64, f64)> = csv
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((
                f.get(err_col)?.parse().ok()?,
                f.get(torque_col)?.parse().ok()?,
            ))
        })
        .collect();
    let start = rows
        .iter()
        .position(|&(_, torque)| torque != 0.0)
        .unwrap_or_else(|| panic!("the demo never commanded torque:\n{log}"));
    assert!(
        rows.len() >= start + WINDOW,
        "{} rows, the pattern started at row {start}: less than {WINDOW} cycles of it\n{log}",
        rows.len()
    );
    let window = &rows[start..start + WINDOW];
    let rms = (window.iter().map(|(e, _)| e * e).sum::<f64>() / WINDOW as f64).sqrt();
    let late: u64 = serde_json::from_str::<serde_json::Value>(&summary)
        .ok()
        .and_then(|v| v["fields"]["late_tpdos"].as_u64())
        .unwrap_or_else(|| panic!("no late_tpdos in the cycle summary: {summary}"));
    (rms, late, format!("{layout}\n{summary}"))
}

/// The offline figure assumes every sample on time. A run whose TPDOs all came in their cycle
/// must match it within 20 % (measured: ratio 0.984 twice, no late TPDO). A host so loaded that
/// samples came late (stress-ng --cpu 2: 25 to 129 late TPDOs, ratios 1.25 to 1.86, with the
/// simulator in lockstep too) lost control cycles the model does not have; there the adaptive
/// controller must still beat the next best one's offline figure (pid_ff, 2.5 times ii's),
/// which a broken friction compensation does not.
fn judge(what: &str, rms: f64, late: u64, summary: &str) {
    let offline = offline_rms("ii");
    eprintln!(
        "reversal, ii, {what}: through linegate + vcan-sim on vcan0 rms {rms:.4e} rad, offline {offline:.4e} rad, ratio {:.3}, {late} late TPDOs\n{summary}",
        rms / offline
    );
    if late == 0 {
        assert!(
            (rms - offline).abs() <= 0.2 * offline,
            "{what}: rms {rms:.4e} rad vs offline {offline:.4e} rad: more than 20 % apart\n{summary}"
        );
    } else {
        let next_best = offline_rms("pid_ff");
        eprintln!("{late} late TPDOs: judged against pid_ff's offline {next_best:.4e} rad");
        assert!(
            rms < next_best,
            "{what}: rms {rms:.4e} rad with {late} late TPDOs: not better than pid_ff offline ({next_best:.4e} rad)\n{summary}"
        );
    }
}

/// The runs share vcan0 and its node ids: one at a time. Holds the one-axis run once made.
static VCAN0: Mutex<Option<(f64, u64, String)>> = Mutex::new(None);

/// The one-axis run (made once, while `held` is locked).
fn one_axis(held: &mut Option<(f64, u64, String)>) -> (f64, u64, String) {
    held.get_or_insert_with(|| reversal_run("one", CONFIG, 1, "knife"))
        .clone()
}

#[test]
fn reversal_through_linegate_and_vcan_sim_processes_matches_the_offline_figure() {
    let mut held = VCAN0.lock().unwrap_or_else(|e| e.into_inner());
    let (rms, late, summary) = one_axis(&mut held);
    judge("one axis", rms, late, &summary);
}

/// Issue 17: five drives on the bus in the `shared` PDO layout (the torques of four in one
/// frame, the fifth in a second; each drive's controlword on change; position alone), every
/// axis running the demo, the fifth (in the second frame) traced: it tracks as the single axis
/// in its own PDOs does, within 10 % of its RMS, when neither run had a late TPDO; otherwise
/// it must beat pid_ff's offline figure, as [`judge`] asks of a loaded run. The layout is not
/// named: `pdo_layout = "auto"` (the default) chooses it from the drives' EDS (vcan-sim's
/// own, which allows dummy mapping), as five drives per_axis would need 126 % of the bus.
#[test]
fn five_drives_in_the_shared_layout_track_the_reversal_as_one_does() {
    let mut held = VCAN0.lock().unwrap_or_else(|e| e.into_inner());
    let (rms1, late1, _) = one_axis(&mut held);
    let axes: String = (2..=5)
        .map(|n| format!("[[bus.axis]]\nname = \"axis{n}\"\nnode_id = {n}\neds = \"drive.eds\"\n"))
        .collect();
    let config = CONFIG.replace("node_id = 1\n", "node_id = 1\neds = \"drive.eds\"\n") + &axes;
    assert!(!config.contains("pdo_layout"));
    let (rms, late, summary) = reversal_run("five", &config, 5, "axis5");
    assert!(
        summary.contains("PDO layout shared"),
        "pdo_layout = \"auto\" did not choose the shared layout:\n{summary}"
    );
    eprintln!(
        "reversal, ii: five shared axes, the fifth: rms {rms:.4e} rad ({late} late TPDOs); one axis in its own PDOs {rms1:.4e} rad ({late1} late); ratio {:.3}\n{summary}",
        rms / rms1
    );
    if late == 0 && late1 == 0 {
        assert!(
            rms <= 1.1 * rms1,
            "five shared axes: rms {rms:.4e} rad against {rms1:.4e} rad for one: more than 10 % worse\n{summary}"
        );
    } else {
        let next_best = offline_rms("pid_ff");
        assert!(
            rms < next_best,
            "five shared axes: rms {rms:.4e} rad with {late} late TPDOs: not better than pid_ff offline ({next_best:.4e} rad)\n{summary}"
        );
    }
}
