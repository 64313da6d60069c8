//! The README's promises that code can check: its register map is the one the code builds for
//! the shipped configuration, and every shipped configuration loads.
use std::path::Path;

use linegate::modbus::RegisterMap;
use linegate::settings::Settings;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

#[test]
fn the_readme_register_map_matches_the_code() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let begin = readme
        .find("<!-- regmap:begin -->\n")
        .expect("regmap:begin marker")
        + 22;
    let end = readme
        .find("<!-- regmap:end -->")
        .expect("regmap:end marker");
    let settings = Settings::load_with_env(
        &root().join("config/gateway.toml"),
        Some(Default::default()),
    )
    .unwrap();
    let generated = RegisterMap::new(&settings).to_markdown();
    assert!(
        readme[begin..end] == generated,
        "README.md's register map is stale: regenerate it with\n  linegate regmap --config config/gateway.toml --format md"
    );
}

/// The README's group and heater rows are those of `config/gateway-cell.toml`.
#[test]
fn the_readme_group_and_heater_registers_match_the_code() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let begin = readme
        .find("<!-- regmap-cell:begin -->\n")
        .expect("regmap-cell:begin marker")
        + 27;
    let end = readme
        .find("<!-- regmap-cell:end -->")
        .expect("regmap-cell:end marker");
    let settings = Settings::load_with_env(
        &root().join("config/gateway-cell.toml"),
        Some(Default::default()),
    )
    .unwrap();
    let generated: String = RegisterMap::new(&settings)
        .to_markdown()
        .lines()
        .filter(|l| {
            l.starts_with("| name")
                || l.starts_with("|---")
                || l.starts_with("| `group")
                || l.starts_with("| `heater")
        })
        .map(|l| format!("{l}\n"))
        .collect();
    assert!(
        readme[begin..end] == generated,
        "README.md's group and heater registers are stale: regenerate them with\n  linegate regmap --config config/gateway-cell.toml --format md | grep -E '^\\| (name|---|`group|`heater)'"
    );
}

#[test]
fn every_shipped_configuration_loads() {
    let mut n = 0;
    for entry in std::fs::read_dir(root().join("config")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml")
            && path
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| !n.starts_with("sim"))
        {
            Settings::load_with_env(&path, Some(Default::default()))
                .unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 2, "config/gateway.toml and config/demo.toml at least");
}

/// The PLC watchdog is on in every shipped gateway configuration (and by default); off is an
/// explicit `watchdog_timeout_ms = 0`.
#[test]
fn every_shipped_configuration_has_the_plc_watchdog_on() {
    for name in ["demo.toml", "gateway.toml", "gateway-cell.toml"] {
        let s =
            Settings::load_with_env(&root().join("config").join(name), Some(Default::default()))
                .unwrap();
        let m = s.modbus.expect("a Modbus server");
        assert_eq!(
            m.watchdog_timeout,
            Some(std::time::Duration::from_millis(
                linegate::watchdog::DEFAULT_TIMEOUT_MS
            )),
            "config/{name}"
        );
    }
}
