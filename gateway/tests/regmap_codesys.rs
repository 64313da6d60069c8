//! `linegate regmap --format codesys`: the PLCopen XML for CODESYS, checked against the CSV of
//! the same configuration by a parser that is not ours (Python's xml.etree, in
//! tests/py/plcopen_check.py), for the shipped configurations and for unit names that do not
//! make IEC identifiers on their own.
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python() -> String {
    std::env::var("LINEGATE_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn regmap(config: &Path, format: &str) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_linegate"))
        .args(["regmap", "--config"])
        .arg(config)
        .args(["--format", format])
        .output()
        .expect("run linegate");
    assert!(
        out.status.success(),
        "regmap --format {format}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Writes both exports of `config` and runs the checker; returns its summary line.
fn check(tag: &str, config: &Path) -> String {
    let dir = std::env::temp_dir().join(format!("linegate-codesys-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (xml, csv) = (dir.join("map.xml"), dir.join("map.csv"));
    std::fs::write(&xml, regmap(config, "codesys")).unwrap();
    std::fs::write(&csv, regmap(config, "csv")).unwrap();
    let out = Command::new(python())
        .arg(repo().join("gateway/tests/py/plcopen_check.py"))
        .args([&xml, &csv])
        .output()
        .expect("run the checker (python3)");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{tag}: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

/// A count from the checker's summary (`plcopen: N constants, M from ..., K under ...`).
fn count(summary: &str, before: &str) -> usize {
    let head = summary.split(before).next().unwrap();
    head.rsplit(' ').next().unwrap().parse().unwrap()
}

#[test]
fn the_shipped_configs_export_every_register_and_bit() {
    for name in ["gateway.toml", "gateway-cell.toml", "demo.toml"] {
        let summary = check(name, &repo().join("config").join(name));
        println!("{name}: {summary}");
        let all = count(&summary, " constants");
        let generic = count(&summary, " from the map's names");
        // Every unit of the shipped configs has a name that makes an identifier of its own.
        assert!(
            all > generic && summary.contains("under the units' own names"),
            "{summary}"
        );
    }
    let xml = regmap(&repo().join("config/gateway.toml"), "codesys");
    assert!(
        xml.contains(r#"<variable name="axis0_status_in_position">"#)
            && xml.contains(r#"<simpleValue value="16#0002" />"#),
        "{xml}"
    );
    assert!(
        xml.contains("high word first"),
        "32-bit registers say their word order"
    );
}

/// A unit named like another unit's generic prefix, one whose name needs cleaning, one that
/// differs from another only in case: the names that collide are left out (the generic names
/// stay), the others are cleaned to identifiers; the low-first word order is said.
#[test]
fn unit_names_that_collide_are_left_out_and_the_rest_are_cleaned() {
    let dir = std::env::temp_dir().join(format!("linegate-codesys-{}-names", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("gateway.toml");
    std::fs::write(
        &config,
        r#"
[modbus]
listen = "127.0.0.1:5502"
word_order = "low_first"

[[bus]]
name = "line"
interface = "vcan0"

[[bus.axis]]
name = "axis1"
node_id = 1

[[bus.axis]]
name = "film-feed"
node_id = 2

[[bus.axis]]
name = "Film_Feed"
node_id = 3
"#,
    )
    .unwrap();
    check("names", &config);
    let xml = regmap(&config, "codesys");
    // axis0 is named "axis1": its alias would collide with axis1's generic names.
    assert!(xml.contains(r#"<variable name="axis1_status">"#));
    assert_eq!(xml.matches(r#"<variable name="axis1_status">"#).count(), 1);
    // "film-feed" and "Film_Feed" make the same identifier, whatever the case: both left out.
    assert!(
        !xml.to_lowercase().contains(r#"name="film_feed_status""#),
        "{xml}"
    );
    assert!(xml.contains("low word first"));
    assert!(!xml.contains("high word first"));
}
