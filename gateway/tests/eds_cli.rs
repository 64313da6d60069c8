//! Runs the real `linegate` binary on an EDS fixture and on a broken file.

use std::process::Command;

fn linegate(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_linegate"))
        .args(args)
        .output()
        .expect("run linegate")
}

fn fixture(name: &str) -> String {
    format!(
        "{}/../tests/fixtures/eds/{name}",
        env!("CARGO_MANIFEST_DIR")
    )
}

#[test]
fn summarises_a_real_eds() {
    let out = linegate(&["eds", &fixture("ros2_canopen-cia402_slave.eds")]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("ProductName      CIA402VTD"), "{text}");
    assert!(text.contains("6040h     Controlword 1"), "{text}");
    assert!(text.contains("UNSIGNED16      rww    yes"), "{text}");
    assert!(
        text.contains("TPDO4   COB-ID $NODEID+0xC0000480 not valid transmission 0xFE"),
        "{text}"
    );
    assert!(text.contains("$NODEID+0x80"), "{text}");
    assert!(text.contains("RPDO1"), "{text}");
    assert!(text.contains("TPDO4"), "{text}");
}

#[test]
fn summarises_a_dcf_with_mappings() {
    let out = linegate(&["eds", &fixture("ros2_canopen-pilz_prbt.dcf")]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("6040h.00 16 bit  "), "{text}");
}

#[test]
fn broken_file_exits_non_zero_with_the_line() {
    let dir = std::env::temp_dir().join(format!("linegate-eds-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("broken.eds");
    std::fs::write(
        &path,
        "[DeviceInfo]\nVendorName=x\n\n[1000]\nParameterName=Device type\nDataType=0x0007\nAccessType=readonly\n",
    )
    .unwrap();
    let out = linegate(&["eds", path.to_str().unwrap()]);
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("line 7: [1000] AccessType: unknown access type \"readonly\""),
        "{err}"
    );
    assert!(out.stdout.is_empty());
}

/// A temporary directory with `linegate.toml` holding one sim axis with `eds = "<eds>"`.
fn config_with_eds(tag: &str, eds: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("linegate-eds-check-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("linegate.toml");
    std::fs::write(
        &path,
        format!(
            "[[bus]]\nname = \"line\"\nkind = \"sim\"\n[[bus.axis]]\nname = \"knife\"\nnode_id = 1\neds = {eds:?}\n"
        ),
    )
    .unwrap();
    path
}

#[test]
fn check_refuses_a_drive_whose_eds_lacks_what_the_boot_writes() {
    let path = config_with_eds("lacks", &fixture("ros2_canopen-technosoft_ipos.eds"));
    let out = linegate(&["check", "--config", path.to_str().unwrap()]);
    let _ = std::fs::remove_dir_all(path.parent().unwrap());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(
        text.contains("MISSING 6076h:00 motor rated torque: not in the file"),
        "{text}"
    );
    assert!(
        text.contains("MISSING 603Fh:00 error code: not in the file"),
        "{text}"
    );
    assert!(text.contains("configuration refused"), "{text}");
    assert!(!text.contains("configuration OK"), "{text}");
}

#[test]
fn check_passes_a_drive_whose_eds_has_everything_and_says_what_it_checked() {
    // The simulated drive's own dictionary, written as an EDS next to the configuration and
    // named relative to it.
    let path = config_with_eds("passes", "drives/sim.eds");
    let dir = path.parent().unwrap();
    std::fs::create_dir_all(dir.join("drives")).unwrap();
    let od = vcan_sim::objects::drive_od(
        &vcan_sim::objects::DriveUnits::default(),
        &vcan_sim::objects::Identity::servo(),
        1000,
    );
    let eds = drives::eds::Eds {
        file_info: vec![("FileName".into(), "sim.eds".into())],
        device_info: vec![("ProductName".into(), "vcan-sim drive".into())],
        node_id: None,
        dummy_usage: Vec::new(),
        od,
    };
    std::fs::write(dir.join("drives/sim.eds"), drives::eds::write_eds(&eds)).unwrap();
    // Run from elsewhere: the path is relative to the configuration, not the working directory.
    let out = Command::new(env!("CARGO_BIN_EXE_linegate"))
        .args(["check", "--config", path.to_str().unwrap()])
        .current_dir("/")
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(dir);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("axis \"knife\" (bus \"line\", node 1):"),
        "{text}"
    );
    assert!(text.contains("drives/sim.eds: 4 RPDOs, 4 TPDOs;"), "{text}");
    assert!(text.contains("the drive can take the boot"), "{text}");
    assert!(!text.contains("MISSING"), "{text}");
    assert!(text.contains("configuration OK"), "{text}");
}

#[test]
fn check_names_the_key_and_the_file_of_a_missing_or_broken_eds() {
    let path = config_with_eds("absent", "no-such.eds");
    let out = linegate(&["check", "--config", path.to_str().unwrap()]);
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("`bus[0].axis[0].eds`"), "{err}");
    assert!(err.contains("no-such.eds: cannot read the file"), "{err}");

    std::fs::write(
        path.parent().unwrap().join("no-such.eds"),
        "[1000]\nParameterName=Device type\nDataType=0x0007\nAccessType=readonly\n",
    )
    .unwrap();
    let out = linegate(&["check", "--config", path.to_str().unwrap()]);
    let _ = std::fs::remove_dir_all(path.parent().unwrap());
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("`bus[0].axis[0].eds`"), "{err}");
    assert!(err.contains("line 4"), "{err}");
}
