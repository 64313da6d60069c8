//! Malformed configurations, environment overrides and command lines, through the real
//! `linegate` binary: `check` and `run` refuse each with exit status 1 (2 for a command-line
//! usage error, from clap) and a message naming the key; none panics (status 101) or hangs.
//! `check` and `run` accept and refuse the same configurations.
use std::ffi::OsString;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A valid configuration on simulated buses (no CAN needed): two axes, an arm and a heater.
const BASE: &str = r#"
[gateway]
status_interval_s = 0.1

[modbus]
listen = "127.0.0.1:0"

[[bus]]
name = "line"
kind = "sim"

[[bus.axis]]
name = "knife"
node_id = 1

[[bus.axis]]
name = "infeed"
node_id = 2

[[bus]]
name = "cell"
kind = "sim"

[[bus.axis]]
name = "shoulder"
node_id = 3
[bus.axis.scaling]
rated_torque_nm = 300.0
[bus.axis.limits]
torque_nm = 1500.0
following_error_rad = 1.0

[[bus.axis]]
name = "elbow"
node_id = 4
[bus.axis.scaling]
rated_torque_nm = 300.0
[bus.axis.limits]
torque_nm = 1500.0
following_error_rad = 1.0

[[bus.group]]
name = "arm"
joints = ["shoulder", "elbow"]

[[bus.heater]]
name = "jaw"
node_id = 10
"#;

/// Where the case's configuration comes from.
enum Source {
    /// BASE with the first `from` replaced by `to`.
    Edit(&'static str, String),
    /// This text as the file.
    Text(Vec<u8>),
    /// This path as it is (a device, a directory, a FIFO).
    Path(PathBuf),
}

struct Case {
    name: &'static str,
    source: Source,
    env: Vec<(&'static str, OsString)>,
    /// What stderr must contain.
    want: Vec<&'static str>,
}

fn edit(name: &'static str, from: &'static str, to: &str, want: &[&'static str]) -> Case {
    Case {
        name,
        source: Source::Edit(from, to.to_string()),
        env: vec![],
        want: want.to_vec(),
    }
}

/// BASE with a line added at the end of the first `[[bus.axis]]` (knife).
fn axis(name: &'static str, lines: &str, want: &[&'static str]) -> Case {
    edit(
        name,
        "node_id = 1\n",
        &format!("node_id = 1\n{lines}\n"),
        want,
    )
}

fn env(name: &'static str, var: &'static str, value: &str, want: &[&'static str]) -> Case {
    Case {
        name,
        source: Source::Text(BASE.into()),
        env: vec![(var, value.into())],
        want: want.to_vec(),
    }
}

struct Outcome {
    code: Option<i32>,
    stderr: String,
    elapsed: Duration,
}

/// Runs the binary with a deadline (a hang fails the test instead of stalling it).
fn linegate(args: &[&str], env: &[(&str, OsString)]) -> Outcome {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_linegate"));
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .env("RUST_BACKTRACE", "0")
        .env_remove("LINEGATE_LOG");
    for (k, _) in std::env::vars_os() {
        if k.to_string_lossy().starts_with("LINEGATE__") {
            cmd.env_remove(k);
        }
    }
    for (k, v) in env {
        cmd.env(k, v);
    }
    let t0 = Instant::now();
    let mut child = cmd.spawn().expect("start linegate");
    let mut stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let code = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status.code();
        }
        if t0.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    Outcome {
        code,
        stderr: reader.join().unwrap(),
        elapsed: t0.elapsed(),
    }
}

fn scratch() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("linegate-robust-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn cases(dir: &Path) -> Vec<Case> {
    let big = {
        let mut t = BASE.to_string();
        while t.len() <= 1 << 20 {
            t.push_str("# padding, padding, padding, padding, padding, padding, padding\n");
        }
        t
    };
    let fifo = dir.join("fifo.toml");
    let _ = std::fs::remove_file(&fifo);
    let made = Command::new("mkfifo").arg(&fifo).status();
    assert!(made.is_ok_and(|s| s.success()), "mkfifo");
    let garbage: Vec<u8> = (0u32..4096)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    let si = "status_interval_s = 0.1";
    let mut v = vec![
        // The status interval: the panics of issue 16, and the rest of its range.
        edit("status 1e20", si, "status_interval_s = 1e20", &["`gateway.status_interval_s`"]),
        edit("status 1e-10", si, "status_interval_s = 1e-10", &["`gateway.status_interval_s`"]),
        edit("status -1", si, "status_interval_s = -1.0", &["`gateway.status_interval_s`"]),
        edit("status nan", si, "status_interval_s = nan", &["`gateway.status_interval_s`"]),
        edit("status inf", si, "status_interval_s = inf", &["`gateway.status_interval_s`"]),
        edit("status subnormal", si, "status_interval_s = 5e-324", &["`gateway.status_interval_s`"]),
        edit(
            "status \"nan\"",
            si,
            "status_interval_s = \"nan\"",
            &["gateway.status_interval_s: expected a number, found a string (\"nan\")"],
        ),
        // No coercion.
        edit(
            "node_id 1.5",
            "node_id = 2",
            "node_id = 1.5",
            &["bus[0].axis[1].node_id: expected an integer, found a float (1.5)"],
        ),
        edit(
            "node_id true",
            "node_id = 2",
            "node_id = true",
            &["bus[0].axis[1].node_id: expected an integer, found a boolean (true)"],
        ),
        edit(
            "node_id \"7\"",
            "node_id = 2",
            "node_id = \"7\"",
            &["bus[0].axis[1].node_id: expected an integer, found a string (\"7\")"],
        ),
        edit(
            "node_id 300",
            "node_id = 2",
            "node_id = 300",
            &["bus[0].axis[1].node_id: expected an integer from 0 to 255, found 300"],
        ),
        edit(
            "node_id -1",
            "node_id = 2",
            "node_id = -1",
            &["bus[0].axis[1].node_id: expected an integer from 0 to 255, found -1"],
        ),
        edit("node_id beyond i64", "node_id = 2", "node_id = 99999999999999999999", &["node_id"]),
        edit(
            "cycle_us \"1000\"",
            "kind = \"sim\"",
            "kind = \"sim\"\ncycle_us = \"1000\"",
            &["bus[0].cycle_us: expected an integer, found a string (\"1000\")"],
        ),
        edit(
            "cycle_us 2^32",
            "kind = \"sim\"",
            "kind = \"sim\"\ncycle_us = 4294967296",
            &["bus[0].cycle_us: expected an integer from 0 to 4294967295"],
        ),
        edit(
            "enabled \"yes\"",
            "[modbus]",
            "[modbus]\nenabled = \"yes\"",
            &["modbus.enabled: expected true or false, found a string (\"yes\")"],
        ),
        edit(
            "max_connections -1",
            "[modbus]",
            "[modbus]\nmax_connections = -1",
            &["modbus.max_connections: expected an integer"],
        ),
        edit(
            "watchdog i64::MAX",
            "[modbus]",
            "[modbus]\nwatchdog_timeout_ms = 9223372036854775807",
            &["`modbus.watchdog_timeout_ms`"],
        ),
        edit(
            "allow not an array",
            "[modbus]",
            "[modbus]\nallow = \"10.0.0.0/8\"",
            &["modbus.allow: expected an array"],
        ),
        edit(
            "realtime_priority 300",
            si,
            "status_interval_s = 0.1\nrealtime_priority = 300",
            &["gateway.realtime_priority: expected an integer from 0 to 255"],
        ),
        edit(
            "name a date",
            si,
            "status_interval_s = 0.1\nname = 1979-05-27",
            &["gateway.name: expected a string, found a date-time"],
        ),
        edit(
            "retries 1e3",
            "kind = \"sim\"",
            "kind = \"sim\"\nretries = 1e3",
            &["bus[0].retries: expected an integer, found a float"],
        ),
        edit(
            "heartbeat_ms u16",
            "kind = \"sim\"",
            "kind = \"sim\"\nheartbeat_ms = 70000",
            &["bus[0].heartbeat_ms: expected an integer from 0 to 65535"],
        ),
        edit(
            "sync_counter 1.0",
            "kind = \"sim\"",
            "kind = \"sim\"\nsync_counter = 1.0",
            &["bus[0].sync_counter: expected an integer, found a float"],
        ),
        Case {
            name: "bus a string",
            source: Source::Text(b"bus = \"x\"\n".to_vec()),
            env: vec![],
            want: vec!["bus: expected an array, found a string (\"x\")"],
        },
        // Nested wrong types and unknown keys.
        axis("limits a string", "limits = \"fast\"", &["bus[0].axis[0].limits: expected a table, found a string"]),
        axis("scaling an array", "scaling = [1, 2]", &["bus[0].axis[0].scaling: expected a table, found an array"]),
        axis(
            "identity vendor a string",
            "identity = { vendor_id = \"abc\" }",
            &["bus[0].axis[0].identity.vendor_id: expected an integer, found a string"],
        ),
        axis(
            "identity vendor negative",
            "identity = { vendor_id = -5 }",
            &["bus[0].axis[0].identity.vendor_id: expected an integer from 0 to 4294967295"],
        ),
        axis("unknown axis key", "speed = 3.0", &["bus[0].axis[0].speed: unknown field `speed`"]),
        edit(
            "unknown section",
            "[modbus]",
            "[modbsu]\nlisten = \"x\"\n[modbus]",
            &["modbsu: unknown field `modbsu`"],
        ),
        axis(
            "encoder counts 2^32",
            "[bus.axis.scaling]\nencoder_counts_per_rev = 4294967296",
            &["bus[0].axis[0].scaling.encoder_counts_per_rev: expected an integer from 0 to 4294967295"],
        ),
        // Ranges: check refused what run refused or panicked on, and absurd limits.
        axis("gear 1e4 on a sim bus", "[bus.axis.scaling]\ngear_ratio = 1e4", &["`bus[0].axis[0].scaling.gear_ratio`"]),
        axis("gear 0", "[bus.axis.scaling]\ngear_ratio = 0.0", &["`bus[0].axis[0].scaling.gear_ratio`"]),
        axis(
            "rated torque tiny",
            "[bus.axis.scaling]\nrated_torque_nm = 1e-300",
            &["`bus[0].axis[0].scaling.rated_torque_nm`"],
        ),
        axis(
            "rated torque above the simulator's",
            "[bus.axis.scaling]\nrated_torque_nm = 5000.0",
            &["`bus[0].axis[0].scaling.rated_torque_nm`"],
        ),
        axis(
            "velocity 1e-45",
            "[bus.axis.limits]\nvelocity_rad_s = 1e-45",
            &["`bus[0].axis[0].limits.velocity_rad_s`"],
        ),
        axis(
            "velocity subnormal",
            "[bus.axis.limits]\nvelocity_rad_s = 5e-324",
            &["`bus[0].axis[0].limits.velocity_rad_s`"],
        ),
        axis(
            "velocity 1e300",
            "[bus.axis.limits]\nvelocity_rad_s = 1e300",
            &["`bus[0].axis[0].limits.velocity_rad_s`"],
        ),
        axis(
            "acceleration 0",
            "[bus.axis.limits]\nacceleration_rad_s2 = 0.0",
            &["`bus[0].axis[0].limits.acceleration_rad_s2`"],
        ),
        axis(
            "acceleration tiny (check's stop time overflowed)",
            "[bus.axis.limits]\nacceleration_rad_s2 = 1e-300",
            &["`bus[0].axis[0].limits.acceleration_rad_s2`"],
        ),
        axis("jerk -1", "[bus.axis.limits]\njerk_rad_s3 = -1.0", &["`bus[0].axis[0].limits.jerk_rad_s3`"]),
        axis("torque nan", "[bus.axis.limits]\ntorque_nm = nan", &["`bus[0].axis[0].limits.torque_nm`"]),
        axis(
            "following error 1e-300",
            "[bus.axis.limits]\nfollowing_error_rad = 1e-300",
            &["`bus[0].axis[0].limits.following_error_rad`"],
        ),
        axis(
            "soft max 1e300",
            "[bus.axis.limits]\nsoft_max_rad = 1e300",
            &["`bus[0].axis[0].limits.soft_max_rad`"],
        ),
        axis("inertia subnormal", "[bus.axis.model]\ninertia_kg_m2 = 1e-320", &["`bus[0].axis[0].model.inertia_kg_m2`"]),
        axis(
            "standstill 1e-45",
            "[bus.axis.settling]\nstandstill_velocity_rad_s = 1e-45",
            &["`bus[0].axis[0].settling.standstill_velocity_rad_s`"],
        ),
        edit(
            "heater dead time 0",
            "node_id = 10",
            "node_id = 10\n[bus.heater.model]\ndead_time_s = 0.0",
            &["`bus[1].heater[0].model.dead_time_s`"],
        ),
        edit(
            "heater dead time 1e12 (the delay line filled the memory)",
            "node_id = 10",
            "node_id = 10\n[bus.heater.model]\ndead_time_s = 1e12",
            &["`bus[1].heater[0].model.dead_time_s`"],
        ),
        edit(
            "heater time scale inf",
            "node_id = 10",
            "node_id = 10\ntime_scale = inf",
            &["`bus[1].heater[0].time_scale`"],
        ),
        edit(
            "arm model subnormal",
            "joints = [\"shoulder\", \"elbow\"]",
            "joints = [\"shoulder\", \"elbow\"]\n[bus.group.model]\nv_kg_m2 = 5e-324",
            &["`bus[1].group[0].model.v_kg_m2`"],
        ),
        // Files that are not configurations.
        Case {
            name: "empty file",
            source: Source::Text(Vec::new()),
            env: vec![],
            want: vec!["`bus` no bus configured"],
        },
        Case {
            name: "binary garbage",
            source: Source::Text(garbage),
            env: vec![],
            want: vec!["config.toml: not UTF-8 text"],
        },
        Case {
            name: "NUL bytes",
            source: Source::Text(vec![0; 64]),
            env: vec![],
            want: vec!["config.toml: TOML parse error"],
        },
        Case {
            name: "over 1 MiB",
            source: Source::Text(big.into_bytes()),
            env: vec![],
            want: vec!["more than the 1048576 allowed"],
        },
        Case {
            name: "/dev/zero",
            source: Source::Path("/dev/zero".into()),
            env: vec![],
            want: vec!["/dev/zero: cannot read the file: it has more than the 1048576 bytes allowed"],
        },
        Case {
            name: "/dev/null",
            source: Source::Path("/dev/null".into()),
            env: vec![],
            want: vec!["`bus` no bus configured"],
        },
        Case {
            name: "a directory",
            source: Source::Path(dir.to_path_buf()),
            env: vec![],
            want: vec!["cannot read the file: it is a directory"],
        },
        Case {
            name: "a FIFO without a writer",
            source: Source::Path(fifo),
            env: vec![],
            want: vec!["it is a FIFO or a socket"],
        },
        Case {
            name: "a missing file",
            source: Source::Path(dir.join("none.toml")),
            env: vec![],
            want: vec!["none.toml: cannot read the file"],
        },
        // The environment: parsed by the type of the key it sets.
        env(
            "env status 1e20",
            "LINEGATE__GATEWAY__STATUS_INTERVAL_S",
            "1e20",
            &["`gateway.status_interval_s`", "LINEGATE__GATEWAY__STATUS_INTERVAL_S"],
        ),
        env(
            "env status nan",
            "LINEGATE__GATEWAY__STATUS_INTERVAL_S",
            "nan",
            &["`gateway.status_interval_s` is NaN"],
        ),
        env(
            "env status \"nan\" (a string)",
            "LINEGATE__GATEWAY__STATUS_INTERVAL_S",
            "\"nan\"",
            &["gateway.status_interval_s: expected a number, found a string"],
        ),
        env(
            "env status empty",
            "LINEGATE__GATEWAY__STATUS_INTERVAL_S",
            "",
            &["gateway.status_interval_s: expected a number, found an empty string"],
        ),
        env(
            "env priority 1.5",
            "LINEGATE__GATEWAY__REALTIME_PRIORITY",
            "1.5",
            &["gateway.realtime_priority: expected an integer, found a float (1.5)"],
        ),
        env(
            "env enabled yes",
            "LINEGATE__MODBUS__ENABLED",
            "yes",
            &["modbus.enabled: expected true or false, found a string (\"yes\")"],
        ),
        env(
            "env max_connections huge",
            "LINEGATE__MODBUS__MAX_CONNECTIONS",
            "99999999999999999999999",
            &["modbus.max_connections: expected an integer"],
        ),
        env(
            "env watchdog negative",
            "LINEGATE__MODBUS__WATCHDOG_TIMEOUT_MS",
            "-5",
            &["modbus.watchdog_timeout_ms: expected an integer from 0 to"],
        ),
        env(
            "env node id 1.5",
            "LINEGATE__BUS__0__AXIS__1__NODE_ID",
            "1.5",
            &["bus[0].axis[1].node_id: expected an integer, found a float (1.5)", "LINEGATE__BUS__0__AXIS__1__NODE_ID"],
        ),
        env(
            "env unknown key",
            "LINEGATE__GATEWAY__NAEM",
            "x",
            &["gateway.naem: unknown field `naem`", "LINEGATE__GATEWAY__NAEM"],
        ),
        env("env unknown section", "LINEGATE__NOPE", "1", &["nope: unknown field `nope`"]),
        env(
            "env bus index out of the file",
            "LINEGATE__BUS__5__NAME",
            "x",
            &["bus: has 2 element(s) in the file", "LINEGATE__BUS__5__NAME"],
        ),
        env(
            "env a table as a scalar",
            "LINEGATE__GATEWAY",
            "1",
            &["gateway: expected a table, found an integer (1)"],
        ),
        env("env no key", "LINEGATE__", "1", &["names no key"]),
        env(
            "env not UTF-8",
            "LINEGATE__GATEWAY__NAME",
            "",
            &["environment variable LINEGATE__GATEWAY__NAME: not UTF-8 text"],
        ),
    ];
    // A value that is not UTF-8 (set here: a literal could not say it).
    use std::os::unix::ffi::OsStringExt as _;
    let last = v.last_mut().unwrap();
    last.env[0].1 = OsString::from_vec(vec![0x66, 0xff, 0x6f]);
    v
}

fn config_path(dir: &Path, i: usize, source: &Source) -> PathBuf {
    match source {
        Source::Path(p) => p.clone(),
        Source::Edit(from, to) => {
            assert!(BASE.contains(from), "{from:?} is not in BASE");
            let p = dir.join(format!("case{i}.toml"));
            std::fs::write(&p, BASE.replacen(from, to, 1)).unwrap();
            p
        }
        Source::Text(bytes) => {
            let sub = dir.join(format!("case{i}"));
            std::fs::create_dir_all(&sub).unwrap();
            let p = sub.join("config.toml");
            std::fs::write(&p, bytes).unwrap();
            p
        }
    }
}

#[test]
fn every_malformed_input_is_refused_naming_the_key_and_none_panics() {
    let dir = scratch();
    let mut failures = Vec::new();
    let cases = cases(&dir);
    for (i, case) in cases.iter().enumerate() {
        let path = config_path(&dir, i, &case.source);
        let p = path.to_str().unwrap();
        for args in [
            vec!["check", "--config", p],
            vec!["run", "--config", p, "--duration-s", "0.5"],
        ] {
            let out = linegate(&args, &case.env);
            let mut wrong = Vec::new();
            if out.code != Some(1) {
                wrong.push(format!("exit status {:?}, not 1", out.code));
            }
            if out.stderr.contains("panicked") {
                wrong.push("a panic".into());
            }
            for w in &case.want {
                if !out.stderr.contains(w) {
                    wrong.push(format!("no {w:?}"));
                }
            }
            if out.elapsed > Duration::from_secs(10) {
                wrong.push(format!("took {:?}", out.elapsed));
            }
            if !wrong.is_empty() {
                failures.push(format!(
                    "{} ({}): {}\n  stderr: {}",
                    case.name,
                    args[0],
                    wrong.join("; "),
                    out.stderr.trim()
                ));
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    eprintln!(
        "{} cases, each through check and run: {} went wrong",
        cases.len(),
        failures.len()
    );
    assert!(
        failures.is_empty(),
        "{} of {} cases went wrong:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

#[test]
fn run_duration_is_checked_by_the_command_line() {
    let dir = scratch().join("duration");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("ok.toml");
    std::fs::write(&path, BASE).unwrap();
    let p = path.to_str().unwrap();
    let mut failures = Vec::new();
    for v in [
        "-1",
        "nan",
        "NaN",
        "inf",
        "-inf",
        "1e20",
        "0",
        "-0",
        "abc",
        "",
        "315576001",
        "1e-400",
    ] {
        let arg = format!("--duration-s={v}");
        let out = linegate(&["run", "--config", p, &arg], &[]);
        if out.code != Some(2) || !out.stderr.contains("--duration-s") {
            failures.push(format!("{v:?}: {:?} {}", out.code, out.stderr.trim()));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The controls: what is valid passes `check`, and `run` with the shortest status interval
/// writes status lines (1e-10 s used to panic a tokio task, so that none ever came).
#[test]
fn valid_inputs_pass_check_and_run() {
    let dir = scratch().join("valid");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("ok.toml");
    std::fs::write(&path, BASE).unwrap();
    let p = path.to_str().unwrap();
    use std::os::unix::ffi::OsStringExt as _;
    for env in [
        vec![],
        // A string key takes the text as it is, digits too.
        vec![("LINEGATE__GATEWAY__NAME", OsString::from("123"))],
        vec![("LINEGATE__MODBUS__ALLOW", OsString::from("[\"127.0.0.1\"]"))],
        vec![("LINEGATE__BUS__0__CYCLE_US", OsString::from("2000"))],
        vec![(
            "LINEGATE__GATEWAY__STATUS_INTERVAL_S",
            OsString::from("86400"),
        )],
        // Not ours: ignored, whatever its bytes.
        vec![("LINEGATE_OTHER", OsString::from_vec(vec![0xff]))],
    ] {
        let out = linegate(&["check", "--config", p], &env);
        assert_eq!(out.code, Some(0), "{env:?}: {}", out.stderr);
    }
    let out = linegate(&["run", "--config", p, "--duration-s", "1.5"], &[]);
    assert_eq!(out.code, Some(0), "{}", out.stderr);
    let status_lines = out.stderr.matches("bus status").count();
    assert!(
        status_lines >= 4,
        "{status_lines} status lines:\n{}",
        out.stderr
    );
    assert!(!out.stderr.contains("log lines dropped"), "{}", out.stderr);
    let _ = std::fs::remove_dir_all(&dir);
}
