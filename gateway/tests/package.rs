//! The Debian package `scripts/package` builds (issue 19), opened as dpkg would lay it out: the
//! binary from it checks the configuration it installs, the unit and the conffile are where
//! systemd and dpkg look for them, and the maintainer scripts create the service's user and
//! leave the service stopped. (A real `dpkg -i`, `linegate check` on the installed file and
//! `dpkg -P` were run by hand on the build machine: README, "On real hardware".)
use std::path::{Path, PathBuf};
use std::process::Command;

fn run(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn the_package_installs_a_binary_that_checks_its_own_configuration() {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("linegate-deb-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let deb = run(Command::new(repo.join("scripts/package"))
        .args(["--fast", "--bin", env!("CARGO_BIN_EXE_linegate"), "--out"])
        .arg(&dir));
    let deb = PathBuf::from(deb.trim());
    assert!(deb.exists(), "{}", deb.display());

    let info = run(Command::new("dpkg-deb").arg("--info").arg(&deb));
    assert!(info.contains("Package: linegate"), "{info}");
    let conffiles = run(Command::new("dpkg-deb")
        .arg("--info")
        .arg(&deb)
        .arg("conffiles"));
    assert_eq!(conffiles.trim(), "/etc/linegate/gateway.toml");
    let postinst = run(Command::new("dpkg-deb")
        .arg("--info")
        .arg(&deb)
        .arg("postinst"));
    assert!(postinst.contains("useradd --system"), "{postinst}");
    assert!(
        !postinst.lines().any(|l| {
            let l = l.trim_start();
            l.starts_with("systemctl enable") || l.starts_with("systemctl start")
        }),
        "the service is neither enabled nor started on install: {postinst}"
    );

    let root = dir.join("root");
    run(Command::new("dpkg-deb").arg("-x").arg(&deb).arg(&root));
    let unit = std::fs::read_to_string(root.join("lib/systemd/system/linegate.service")).unwrap();
    assert_eq!(
        unit,
        std::fs::read_to_string(repo.join("config/systemd/linegate.service")).unwrap()
    );
    let installed: &Path = &root.join("etc/linegate/gateway.toml");
    let check = run(Command::new(root.join("usr/bin/linegate"))
        .args(["check", "--config"])
        .arg(installed));
    assert!(check.contains("configuration OK"), "{check}");
    let _ = std::fs::remove_dir_all(&dir);
}
