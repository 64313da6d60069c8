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

#[test]
fn every_shipped_configuration_loads() {
    let mut n = 0;
    for entry in std::fs::read_dir(root().join("config")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml")
            && path.file_name().is_some_and(|n| n != "sim.toml")
        {
            Settings::load_with_env(&path, Some(Default::default()))
                .unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 2, "config/gateway.toml and config/demo.toml at least");
}
