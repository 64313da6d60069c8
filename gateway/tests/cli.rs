//! The `linegate` binary's command line, run as a real process.
use std::process::Command;

fn linegate(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_linegate"))
        .args(args)
        .output()
        .expect("run linegate")
}

#[test]
fn version_prints_the_crate_version() {
    let out = linegate(&["--version"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        text.trim(),
        format!("linegate {}", env!("CARGO_PKG_VERSION"))
    );
}

#[test]
fn help_lists_the_subcommands() {
    let out = linegate(&["--help"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("Usage: linegate"), "{text}");
    assert!(text.contains("Commands:"), "{text}");
}

#[test]
fn an_unknown_subcommand_is_an_error_that_names_it() {
    let out = linegate(&["frobnicate"]);
    assert!(!out.status.success());
    assert_eq!(out.status.code(), Some(2));
    let text = String::from_utf8(out.stderr).unwrap();
    assert!(text.contains("frobnicate"), "{text}");
}
