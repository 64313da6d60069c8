//! A third-party Modbus/TCP client, pymodbus (PyPI `pymodbus`, pinned in scripts/python-deps),
//! as the PLC of a line on vcan0: linegate and vcan-sim as real processes, the PLC program in
//! tests/py/plc_pymodbus.py. It enables axis 0, moves it, checks the arrival, then stops
//! feeding the watchdog and checks the documented watchdog stop (gateway.status bit 0, quick
//! stop, the axis holds) and its end. The script's exit status is the verdict.
//!
//! The Python environment comes from `scripts/python-deps` (run by `scripts/test`, which passes
//! its python in LINEGATE_PYTHON; run here if unset). Without it this test fails; it never skips.
use std::process::Command;

use system_tests::line::{gateway_config, python, start_prompt_sim, Gateway};
use system_tests::{require_can_interface, root};

#[test]
fn pymodbus_plc_moves_an_axis_and_the_watchdog_stops_it() {
    let iface = "vcan0";
    require_can_interface(iface);
    let py = python();
    // The two drives of config/gateway.toml (config/sim.toml's are the defaults), answering
    // promptly (see start_prompt_sim): once, in a full suite on a loaded machine, with the
    // simulator at normal priority, the axis reported in position at 71.4 deg of a 90 deg move.
    let _sim = start_prompt_sim(iface, 2);
    // A 3 s watchdog: under UML on a loaded 2-core host the guest is descheduled for 1.2 to
    // 1.9 s at times (the script's longest time between two watchdog writes), and a 300 ms
    // watchdog then stopped the move half way, as it should; the watchdog's behaviour is the
    // same at any timeout.
    let cfg = gateway_config(
        iface,
        &[("watchdog_timeout_ms = 0", "watchdog_timeout_ms = 3000")],
    );
    let gw = Gateway::start("pymodbus", &cfg, &[]);
    gw.booted(&["infeed", "knife"]);
    let script = root().join("tests/py/plc_pymodbus.py");
    let run = Command::new(&py)
        .arg(&script)
        .args([
            &gw.addr.ip().to_string(),
            &gw.addr.port().to_string(),
            "move-and-watchdog",
            "--target-deg",
            "90",
            "--velocity-deg-s",
            "180",
            // The axis' position window (0.05 deg) and the wire's 0.001 deg: the position is
            // read with the in-position bit, in one request.
            "--tolerance-deg",
            "0.0505",
            "--watchdog-ms",
            "3000",
        ])
        .output()
        .unwrap_or_else(|e| panic!("run {py}: {e}"));
    let stdout = String::from_utf8_lossy(&run.stdout);
    println!("plc_pymodbus.py:\n{stdout}");
    eprintln!("{}", String::from_utf8_lossy(&run.stderr));
    assert!(
        run.status.success() && stdout.contains("PASS"),
        "the pymodbus PLC failed ({}); linegate printed:\n{}",
        run.status,
        gw.proc.output().join("\n")
    );
}
