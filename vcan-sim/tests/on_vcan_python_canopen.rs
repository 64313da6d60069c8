//! A widely used third-party CANopen master, python-canopen (PyPI `canopen` 2.4.1 with
//! `python-can`), configures, starts and runs a vcan-sim drive on vcan0 the way it would a real
//! one (tests/python/canopen_master.py). The drive is the built-in one, emulated from the EDS
//! that `vcan-sim eds` writes, which python-canopen also reads: both ends use one description.
//!
//! The Python environment comes from `scripts/python-deps` (run by `scripts/test`, which passes
//! its python in LINEGATE_PYTHON; run here if unset). Without it this test fails; it never skips.

mod wire;

use std::process::Command;
use wire::{repo_path, SimProcess};

fn python() -> String {
    if let Ok(p) = std::env::var("LINEGATE_PYTHON") {
        return p;
    }
    let out = Command::new(repo_path("scripts/python-deps"))
        .output()
        .expect("run scripts/python-deps");
    assert!(
        out.status.success(),
        "scripts/python-deps could not provide python-canopen:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

#[test]
fn python_canopen_runs_a_simulated_drive() {
    let iface = "vcan0";
    wire::require_can_interface(iface);
    let py = python();
    let eds = format!("{}/vcan-sim-node7.eds", env!("CARGO_TARGET_TMPDIR"));
    let out = Command::new(env!("CARGO_BIN_EXE_vcan-sim"))
        .args(["eds", "--node-id", "7"])
        .output()
        .unwrap();
    assert!(out.status.success());
    std::fs::write(&eds, &out.stdout).unwrap();
    let _sim = SimProcess::spawn(&["--eds", &eds, "--node-id", "7", "--iface", iface]);
    let script = format!(
        "{}/tests/python/canopen_master.py",
        env!("CARGO_MANIFEST_DIR")
    );
    let run = Command::new(&py)
        .args([&script, iface, &eds, "7"])
        .output()
        .unwrap_or_else(|e| panic!("run {py}: {e}"));
    let stdout = String::from_utf8_lossy(&run.stdout);
    println!("{stdout}");
    eprintln!("{}", String::from_utf8_lossy(&run.stderr));
    assert!(
        run.status.success() && stdout.contains("PASS"),
        "python-canopen master failed"
    );
}
