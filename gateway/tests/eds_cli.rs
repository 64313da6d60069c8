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
