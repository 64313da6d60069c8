//! The shipped unit file `config/systemd/linegate.service` is one systemd accepts without a
//! warning (`systemd-analyze verify`, with its ExecStart pointed at the binary under test), and
//! it asks for what the service protocol and the cycle need: `Type=notify` with a watchdog, the
//! controlled stop's signal and time, the real-time limits, no root.
use std::path::PathBuf;
use std::process::Command;

fn unit() -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/systemd/linegate.service");
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `systemd-analyze verify` of `text` (ExecStart and ExecStartPre on the built binary): its
/// exit status and what it printed.
fn verify(text: &str, tag: &str) -> (bool, String) {
    let bin = env!("CARGO_BIN_EXE_linegate");
    let dir = std::env::temp_dir().join(format!("linegate-unit-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("linegate.service");
    std::fs::write(&file, text.replace("/usr/bin/linegate", bin)).unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&file)
        .output()
        .expect("systemd-analyze (Debian's systemd package) runs");
    let _ = std::fs::remove_dir_all(&dir);
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), said)
}

#[test]
fn systemd_accepts_the_unit_without_a_warning() {
    let (ok, said) = verify(&unit(), "good");
    assert!(
        ok && said.trim().is_empty(),
        "systemd-analyze verify: {said}"
    );
}

#[test]
fn the_check_sees_a_misspelt_key() {
    // Without this, a verify that says nothing at all would pass the test above.
    let (_, said) = verify(&unit().replace("Type=notify", "Typ=notify"), "bad");
    assert!(said.contains("Typ"), "{said}");
}

#[test]
fn the_unit_asks_for_the_protocol_the_stop_and_real_time_and_nothing_more() {
    let u = unit();
    let has = |line: &str| u.lines().any(|l| l.trim() == line);
    for line in [
        "Type=notify",
        "NotifyAccess=main",
        "WatchdogSec=2s",
        "Restart=on-failure",
        "TimeoutStopSec=10s",
        "LimitMEMLOCK=infinity",
        "CapabilityBoundingSet=",
        "NoNewPrivileges=yes",
        "User=linegate",
    ] {
        assert!(has(line), "the unit lacks {line:?}");
    }
    assert!(
        !u.lines()
            .any(|l| l.trim_start().starts_with("AmbientCapabilities")),
        "no capabilities: the limits are enough"
    );
    // The priority the limit allows is the default the gateway asks for.
    let rtprio = format!(
        "LimitRTPRIO={}",
        linegate::settings::file::AUTO_REALTIME_PRIORITY
    );
    assert!(has(&rtprio), "the unit lacks {rtprio:?}");
}
