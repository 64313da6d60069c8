//! A bus whose interface goes down and comes back, on a two-bus line: linegate is the master of
//! vcan0 ("left", the feeder) and vcan1 ("right", the sealer), one vcan-sim process on each.
//! `ip link set vcan1 down` for 2 s: the sealer must show the bus fault to the PLC (fault
//! 0xFF09, bus ok clear, bus1.state 1, bus1.last_error 1 "interface down"), the gateway keeps
//! running, the feeder keeps tracking its moves as well as before the fault (RMS of the
//! tracking error from linegate's own per-cycle trace), and once the link is up again and the
//! PLC resets, the sealer is enabled and moves again.
//!
//! Before bus faults were handled, the first ENETDOWN ended the right bus' thread for good: the
//! PLC went on reading "bus ok" and "enabled" for the sealer, and it never came back.
use std::process::Command;
use std::time::{Duration, Instant};

use system_tests::line::*;
use system_tests::{require_can_interface, Proc};

const CONFIG: &str = r#"
[gateway]
name = "bus-fault"
status_interval_s = 0

[modbus]
listen = "127.0.0.1:5502"
# This PLC does not feed the watchdog, and UML stalls the test for over a second at times.
watchdog_timeout_ms = 0

# UML's coarse timing (one CPU for linegate's two bus threads and both simulators): tolerate
# late TPDOs and slow SDO answers, and stalls of the gateway while the plant runs on (a
# fresh-clone CI run saw the feeder 0.343 rad off after one, past the 0.2 rad default, in a
# 180 deg/s move: hence following_error_rad = 1.0 on every axis of these tests).
[[bus]]
name = "left"
interface = "vcan0"
max_missing_tpdos = 50
sdo_timeout_ms = 500
retries = 5
master = { rpdo_deadline_ms = 500 }
[[bus.axis]]
name = "feeder"
node_id = 1
limits = { following_error_rad = 1.0 }

[[bus]]
name = "right"
interface = "vcan1"
max_missing_tpdos = 50
sdo_timeout_ms = 500
retries = 5
master = { rpdo_deadline_ms = 500 }
[[bus.axis]]
name = "sealer"
node_id = 1
limits = { following_error_rad = 1.0 }
"#;

/// bus1's health registers (BUS_BASE 4000 + 1 * 100 + 84).
const BUS1_STATE: u16 = 4184;
const BUS1_LAST_ERROR: u16 = 4185;
const BUS1_FAULTS: u16 = 4190;

fn ip_link(iface: &str, state: &str) {
    let out = Command::new("ip")
        .args(["link", "set", iface, state])
        .output()
        .expect("ip");
    assert!(
        out.status.success(),
        "ip link set {iface} {state}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A one-bus line "line" on vcan0 for the tests below: the gateway named `name`, its Modbus
/// listener on 5502 with no watchdog, UML's tolerances (late TPDOs, slow SDO answers, a 500 ms
/// RPDO deadline), `bus_extra` lines in the bus table, and one axis per `(name, node id)` with a
/// following error window of 1 rad.
fn vcan0_line(name: &str, bus_extra: &str, axes: &[(&str, u8)]) -> String {
    let mut text = format!(
        r#"
[gateway]
name = "{name}"
status_interval_s = 0

[modbus]
listen = "127.0.0.1:5502"
# This PLC does not feed the watchdog, and UML stalls the test for over a second at times.
watchdog_timeout_ms = 0

[[bus]]
name = "line"
interface = "vcan0"
{bus_extra}max_missing_tpdos = 50
sdo_timeout_ms = 500
retries = 5
master = {{ rpdo_deadline_ms = 500 }}
"#
    );
    for (axis, node) in axes {
        text += &format!(
            "[[bus.axis]]\nname = \"{axis}\"\nnode_id = {node}\nlimits = {{ following_error_rad = 1.0 }}\n"
        );
    }
    text
}

/// A move of the feeder to `target` and back to where it was, waited for.
fn there_and_back(plc: &mut Plc, gw: &Proc, target: f64) {
    for t in [target, 0.0] {
        move_and_arrive(plc, gw, AXIS0, t, 180.0);
    }
}

/// Moves the axis at `axis` to `t` at `velocity` and waits until it is in position there.
fn move_and_arrive(plc: &mut Plc, gw: &Proc, axis: u16, t: f64, velocity: f32) {
    plc.move_to(axis, t, velocity);
    wait_move_started(plc, gw, axis, t);
    let p = wait_in_position(plc, gw, axis, Duration::from_secs(20));
    assert!(
        (p - t).abs() <= POSITION_WINDOW_DEG,
        "axis at {axis}: at {p} deg, not {t}"
    );
}

/// RMS tracking error [rad] of the rows of `trace` between rows `from` and `to` where a motion
/// reference runs (velocity reference not zero).
fn moving_rms(rows: &[(f64, f64)], from: usize, to: usize) -> (f64, usize) {
    let moving: Vec<f64> = rows[from..to]
        .iter()
        .filter(|(_, v)| *v != 0.0)
        .map(|(e, _)| *e)
        .collect();
    let n = moving.len();
    (
        (moving.iter().map(|e| e * e).sum::<f64>() / n.max(1) as f64).sqrt(),
        n,
    )
}

fn trace_rows(path: &std::path::Path) -> Vec<(f64, f64)> {
    let csv = std::fs::read_to_string(path).unwrap_or_default();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n);
    // Before the trace writer's first line: nothing yet.
    let (Some(e), Some(v)) = (col("error_rad"), col("velocity_ref_rad_s")) else {
        return Vec::new();
    };
    lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f.get(e)?.parse().ok()?, f.get(v)?.parse().ok()?))
        })
        .collect()
}

#[test]
fn a_bus_whose_link_goes_down_faults_alone_and_comes_back_after_a_reset() {
    require_can_interface("vcan0");
    require_can_interface("vcan1");
    let _left = start_prompt_sim("vcan0", 1);
    let mut right = start_prompt_sim("vcan1", 1);
    let dir = std::env::temp_dir().join(format!("linegate-busfault-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let trace = dir.join("feeder.csv");
    let _ = std::fs::remove_file(&trace);
    let trace_arg = trace.to_str().unwrap().to_string();
    let gw = Gateway::start(
        "busfault",
        CONFIG,
        &["--trace-axis", "feeder", "--trace-file", &trace_arg],
    );
    gw.booted(&["feeder", "sealer"]);
    let mut plc = Plc::connect(gw.addr);
    for axis in [AXIS0, AXIS1] {
        wait_status(
            &mut plc,
            &gw.proc,
            axis,
            "bus ok",
            Duration::from_secs(5),
            |s| s & ST_BUS_OK != 0,
        );
        plc.command(axis, ENABLE);
    }
    for axis in [AXIS0, AXIS1] {
        wait_status(
            &mut plc,
            &gw.proc,
            axis,
            "enabled",
            Duration::from_secs(5),
            |s| s & ST_ENABLED != 0,
        );
    }

    // Two clean pairs of moves, to compare with (UML's own noise: 0.926e-3 and 1.103e-3 rad in
    // one run).
    let clean_from = trace_rows(&trace).len();
    there_and_back(&mut plc, &gw.proc, 90.0);
    let clean_to = trace_rows(&trace).len();
    there_and_back(&mut plc, &gw.proc, 90.0);
    let clean2_to = trace_rows(&trace).len();

    // vcan1 goes down, and the feeder makes the same moves meanwhile.
    ip_link("vcan1", "down");
    let down_at = Instant::now();
    let fault_from = trace_rows(&trace).len();
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS1,
        "bus fault on the sealer",
        Duration::from_secs(2),
        |s| s & ST_FAULT != 0 && s & (ST_BUS_OK | ST_ENABLED) == 0,
    );
    let seen_after = down_at.elapsed();
    assert_eq!(plc.fault(AXIS1), 0xFF09, "bus fault");
    // The history has both: bus 1's fault (event 6, "interface down") and the sealer's
    // (event 1, axis 1, 0xFF09).
    let history = plc.history();
    assert!(
        history.contains(&(0x6401, 1)) && history.contains(&(0x1101, 0xFF09)),
        "history: {history:04x?}"
    );
    assert_eq!(plc.input_u16(BUS1_STATE), 1, "bus1 faulted");
    assert_eq!(plc.input_u16(BUS1_LAST_ERROR), 1, "bus1: interface down");
    let line = gw.proc.wait_for("BUS FAULT", Duration::from_secs(2));
    assert!(line.contains("\"right\""), "{line}");
    there_and_back(&mut plc, &gw.proc, 90.0);
    let fault_to = trace_rows(&trace).len();
    // The link stays down for 2 s.
    while down_at.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let s = plc.status(AXIS0);
    assert!(
        s & ST_ENABLED != 0 && s & ST_FAULT == 0 && s & ST_BUS_OK != 0,
        "the left bus' axis was disturbed: status {s:#06x}, fault {:#06x}",
        plc.fault(AXIS0)
    );
    ip_link("vcan1", "up");

    // Back: the interface is reopened, the drive booted again; the sealer waits for a reset.
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS1,
        "bus ok again",
        Duration::from_secs(15),
        |s| s & ST_BUS_OK != 0,
    );
    let t0 = Instant::now();
    while plc.input_u16(BUS1_STATE) != 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "bus1 state {}",
            plc.input_u16(BUS1_STATE)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let w = plc.input(BUS1_FAULTS, 2);
    let faults = (u32::from(w[0]) << 16) | u32::from(w[1]);
    assert_eq!(
        faults,
        1,
        "one bus fault; linegate printed:\n{}",
        gw.proc.output().join("\n")
    );
    let s = plc.status(AXIS1);
    assert!(s & ST_ENABLED == 0, "enabled without a reset: {s:#06x}");
    assert_eq!(plc.fault(AXIS1), 0xFF09, "kept until the reset");
    plc.command(AXIS1, ENABLE | FAULT_RESET);
    plc.command(AXIS1, ENABLE);
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS1,
        "sealer enabled again",
        Duration::from_secs(5),
        |s| s & ST_ENABLED != 0 && s & ST_FAULT == 0,
    );
    move_and_arrive(&mut plc, &gw.proc, AXIS1, -45.0, 90.0);
    assert!(
        right.is_running(),
        "vcan-sim on vcan1 survived its link going down"
    );

    // The feeder tracked as well during the other bus' fault as before it.
    let rows = trace_rows(&trace);
    let (clean, n1) = moving_rms(&rows, clean_from, clean_to);
    let (faulted, n2) = moving_rms(&rows, fault_from, fault_to);
    let (clean2, _) = moving_rms(&rows, clean_to, clean2_to);
    let clean = clean.max(clean2);
    eprintln!(
        "bus fault seen by the PLC {seen_after:?} after ip link down; feeder rms over the moves: clean {clean:.4e} rad (worse of two pairs, {n1} cycles each), during the fault {faulted:.4e} rad ({n2} cycles), ratio {:.3}",
        faulted / clean
    );
    assert!(n1 > 500 && n2 > 500, "moves of {n1} and {n2} cycles");
    // The issue's target is "within 10 % of a clean run". The guest's own noise over these
    // 1100-cycle windows is larger: with the guest on one core the ratio was 1.081 and 0.878
    // idle, 1.203, 0.835 and 0.798 beside `stress-ng --cpu 2` (the soak, over 10 000 cycles and
    // more, judged 0.827). So the figure is printed above and what is asserted is what the
    // guest can resolve: no more than 50 % worse (a disturbed bus, a stalled or re-booted
    // feeder, is several times worse). Better is noise, and allowed.
    assert!(
        faulted <= 1.5 * clean,
        "feeder rms during the other bus' fault {faulted:.4e} rad vs {clean:.4e} rad clean: more than 50 % worse"
    );
}

const QUEUE_CONFIG: &str = r#"
[gateway]
name = "tx-queue"
status_interval_s = 0

[modbus]
listen = "127.0.0.1:5502"
# This PLC does not feed the watchdog, and UML stalls the test for over a second at times.
watchdog_timeout_ms = 0

[[bus]]
name = "plugged"
interface = "vcan2"
max_missing_tpdos = 50
sdo_timeout_ms = 500
retries = 5
master = { rpdo_deadline_ms = 500 }
[[bus.axis]]
name = "film"
node_id = 1
limits = { following_error_rad = 1.0 }
"#;

fn tc(args: &[&str]) {
    let out = Command::new("tc").args(args).output().expect("tc");
    assert!(
        out.status.success(),
        "tc {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// What a bus where nothing acknowledges does to SocketCAN (a pulled cable, every drive
/// unpowered): the transmit queue fills and every send gives ENOBUFS. The `plug` queueing
/// discipline on vcan2 does exactly that (scripts/can-runner loads sch_plug). After 100 ms of
/// it the bus is faulted with "transmit queue full" (errno 105); released, the bus comes back.
#[test]
fn a_transmit_queue_nobody_empties_faults_the_bus_and_it_recovers_when_released() {
    require_can_interface("vcan2");
    // 64 bytes: four frames held, then ENOBUFS. Added blocking; released at once.
    tc(&[
        "qdisc", "add", "dev", "vcan2", "root", "plug", "limit", "64",
    ]);
    tc(&[
        "qdisc",
        "change",
        "dev",
        "vcan2",
        "root",
        "plug",
        "release_indefinite",
    ]);
    let _sim = start_prompt_sim("vcan2", 1);
    let gw = Gateway::start("txqueue", QUEUE_CONFIG, &[]);
    gw.booted(&["film"]);
    let mut plc = Plc::connect(gw.addr);
    enable_once_online(&mut plc, &gw.proc, AXIS0);
    tc(&["qdisc", "change", "dev", "vcan2", "root", "plug", "block"]);
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS0,
        "bus fault",
        Duration::from_secs(5),
        |s| s & ST_FAULT != 0 && s & ST_BUS_OK == 0,
    );
    let t0 = Instant::now();
    while plc.input_u16(4084) != 1 {
        assert!(t0.elapsed() < Duration::from_secs(5), "bus0 not faulted");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(plc.input(4085, 2), [3, 105], "transmit queue full, ENOBUFS");
    assert_eq!(plc.fault(AXIS0), 0xFF09);
    let w = plc.input(4094, 2); // bus0.tx_retries
    let retries = (u32::from(w[0]) << 16) | u32::from(w[1]);
    assert!(retries > 0, "sends retried before the fault");
    gw.proc
        .wait_for("transmit queue full for 100 ms", Duration::from_secs(2));
    tc(&[
        "qdisc",
        "change",
        "dev",
        "vcan2",
        "root",
        "plug",
        "release_indefinite",
    ]);
    let t0 = Instant::now();
    while plc.input_u16(4084) != 0 || plc.status(AXIS0) & ST_BUS_OK == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "not recovered: bus0 state {}\nlinegate printed:\n{}",
            plc.input_u16(4084),
            gw.proc.output().join("\n")
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    plc.command(AXIS0, ENABLE | FAULT_RESET);
    plc.command(AXIS0, ENABLE);
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS0,
        "enabled again",
        Duration::from_secs(5),
        |s| s & ST_ENABLED != 0 && s & ST_FAULT == 0,
    );
    move_and_arrive(&mut plc, &gw.proc, AXIS0, 30.0, 90.0);
    tc(&["qdisc", "del", "dev", "vcan2", "root"]);
}

/// Three drives on vcan3: node 1 works, node 2 aborts every SDO (vcan-sim 2001h = 4), node 3's
/// SDO server hangs (2001h = 3). The two broken ones fail their boot with an error that names
/// the node, the step and the abort code or the missing answer, are booted again every 5 s, and
/// node 1 is booted, enabled and moved meanwhile.
#[test]
fn drives_whose_sdo_server_aborts_or_hangs_fail_their_boot_by_name_and_the_others_run() {
    require_can_interface("vcan3");
    let sim = r#"
[[node]]
node_id = 1
[[node]]
node_id = 2
[node.faults]
crash = 4
[[node]]
node_id = 3
[node.faults]
crash = 3
"#;
    let _sim = start_vcan_sim(sim, "vcan3", "sdo-faults");
    let config = r#"
[gateway]
name = "sdo-faults"
status_interval_s = 0

[modbus]
listen = "127.0.0.1:5502"
# This PLC does not feed the watchdog, and UML stalls the test for over a second at times.
watchdog_timeout_ms = 0

[[bus]]
name = "line"
interface = "vcan3"
max_missing_tpdos = 50
sdo_timeout_ms = 500
retries = 2
master = { rpdo_deadline_ms = 500 }
[[bus.axis]]
name = "good"
node_id = 1
limits = { following_error_rad = 1.0 }
[[bus.axis]]
name = "aborts"
node_id = 2
limits = { following_error_rad = 1.0 }
[[bus.axis]]
name = "hangs"
node_id = 3
limits = { following_error_rad = 1.0 }
"#;
    let gw = Gateway::start("sdofaults", config, &[]);
    let aborted = gw
        .proc
        .wait_for("SDO abort 0x08000000", Duration::from_secs(10));
    assert!(
        aborted.contains("\"aborts\"")
            && aborted.contains("node 2")
            && aborted.contains("boot failed"),
        "{aborted}"
    );
    let hung = gw
        .proc
        .wait_for("no SDO answer after", Duration::from_secs(10));
    assert!(
        hung.contains("\"hangs\"") && hung.contains("node 3") && hung.contains("after 3 tries"),
        "{hung}"
    );
    gw.booted(&["good"]);
    let mut plc = Plc::connect(gw.addr);
    for (axis, name) in [(AXIS1, "aborts"), (300, "hangs")] {
        // The log line can come before the bus thread's next published image (a loaded
        // fresh-clone run read 0x0000 for "hangs" right after its line): wait for the image.
        let s = wait_status(
            &mut plc,
            &gw.proc,
            axis,
            &format!("{name} faulted"),
            Duration::from_secs(10),
            |s| s & ST_FAULT != 0,
        );
        assert_eq!(s & ST_BUS_OK, 0, "{name}: {s:#06x}");
        assert_eq!(plc.fault(axis), 0xFF02, "{name}: boot failed");
    }
    enable_once_online(&mut plc, &gw.proc, AXIS0);
    move_and_arrive(&mut plc, &gw.proc, AXIS0, 45.0, 90.0);
    // Retried: each broken drive fails its boot again (BOOT_RETRY is 5 s).
    let t0 = Instant::now();
    loop {
        let out = gw.proc.output();
        let fails = |name: &str| {
            out.iter()
                .filter(|l| l.contains("boot failed") && l.contains(&format!("\"{name}\"")))
                .count()
        };
        if fails("aborts") >= 2 && fails("hangs") >= 2 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the broken drives were not booted again:\n{}",
            out.join("\n")
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let s = plc.status(AXIS0);
    assert!(
        s & ST_ENABLED != 0 && s & ST_FAULT == 0,
        "good disturbed: {s:#06x}"
    );
}

/// Parameters at boot (issue 20): the knife's drive gets the fixture DCF's parameter values
/// and a `parameters` list (which wins over the DCF's 6066h), read back and stored (vcan-sim's
/// 1010h takes "save"); by SDO after the boot its objects hold the configured values, and the
/// DCF's entries that the boot owns (1017h, 6060h) or that are process data (6072h, `rww`)
/// were not written. The other axis' list names an object vcan-sim lacks: its boot fails with
/// the object and the abort in words, is retried, and the knife runs meanwhile.
#[test]
fn drives_get_their_parameters_at_boot_and_a_parameter_the_drive_lacks_fails_that_axis_alone() {
    require_can_interface("vcan3");
    let _sim = start_vcan_sim(
        "[[node]]\nnode_id = 1\n[[node]]\nnode_id = 2\n",
        "vcan3",
        "params",
    );
    let dcf = system_tests::root().join("gateway/tests/fixtures/knife-parameters.dcf");
    let config = format!(
        r#"
[gateway]
name = "parameters"
status_interval_s = 0

[modbus]
listen = "127.0.0.1:5502"
watchdog_timeout_ms = 0

[[bus]]
name = "line"
interface = "vcan3"
max_missing_tpdos = 50
sdo_timeout_ms = 500
retries = 2
master = {{ rpdo_deadline_ms = 500 }}
[[bus.axis]]
name = "knife"
node_id = 1
limits = {{ following_error_rad = 1.0 }}
dcf = "{}"
store_parameters = true
parameters = [
  {{ index = 0x6066, type = "u16", value = 30 }},
  {{ index = 0x200B, type = "d", value = "6C 69 6E 65" }},
]
[[bus.axis]]
name = "wrong"
node_id = 2
limits = {{ following_error_rad = 1.0 }}
parameters = [{{ index = 0x2F00, sub = 1, type = "u16", value = 7 }}]
"#,
        dcf.display()
    );
    let gw = Gateway::start("params", &config, &[]);
    let failed = gw
        .proc
        .wait_for("SDO abort 0x06020000", Duration::from_secs(15));
    assert!(
        failed.contains("\"wrong\"")
            && failed.contains("boot failed")
            && failed.contains(
                "node 2: write 2F00h.01 (parameters[0]: UNSIGNED16 7): SDO abort 0x06020000 \
                 (Object does not exist in the object dictionary)"
            ),
        "{failed}"
    );
    gw.booted(&["knife"]);
    let mut probe = CanProbe::open("vcan3");
    // UML may stall the guest past the probe's 1 s: try a few times.
    let mut read = |index: u16, sub: u8| {
        (0..5)
            .find_map(|_| probe.upload(1, index, sub))
            .unwrap_or_else(|| panic!("no answer to a read of {index:04X}h.{sub}"))
    };
    assert_eq!(read(0x6065, 0), 200_000, "from the DCF");
    assert_eq!(read(0x607D, 1) as i32, -2_000_000_000, "from the DCF");
    assert_eq!(read(0x607D, 2) as i32, 2_000_000_000, "from the DCF");
    assert_eq!(read(0x6066, 0), 30, "the list wins over the DCF's 20");
    assert_eq!(
        read(0x200B, 0),
        u32::from_le_bytes(*b"line"),
        "from the list"
    );
    assert_eq!(
        read(0x1017, 0),
        100,
        "the boot's heartbeat, not the DCF's 500"
    );
    assert_eq!(read(0x6060, 0), 10, "CST, not the DCF's 8");
    assert_eq!(read(0x6072, 0), 3000, "rww: not the DCF's 2500");
    let mut plc = Plc::connect(gw.addr);
    // Waited for in the image, not read once after the log line (see the SDO faults test).
    let s = wait_status(
        &mut plc,
        &gw.proc,
        AXIS1,
        "wrong faulted",
        Duration::from_secs(10),
        |s| s & ST_FAULT != 0,
    );
    assert_eq!(s & ST_BUS_OK, 0, "wrong: {s:#06x}");
    assert_eq!(plc.fault(AXIS1), 0xFF02, "wrong: boot failed");
    enable_once_online(&mut plc, &gw.proc, AXIS0);
    move_and_arrive(&mut plc, &gw.proc, AXIS0, 45.0, 90.0);
}

/// A drive's heartbeat stops (vcan-sim 2001h = 1, a loose connector on a drive that keeps
/// running) and comes back (2001h = 0) without a boot-up message: the axis faults with 0xFF01,
/// then the drive is booted again, and it runs again after the PLC's reset.
#[test]
fn a_heartbeat_that_stops_and_resumes_faults_the_axis_then_brings_it_back_after_a_reset() {
    require_can_interface("vcan0");
    let _sim = start_prompt_sim("vcan0", 1);
    let config = &vcan0_line("heartbeat", "", &[("knife", 1)]);
    let gw = Gateway::start("heartbeat", config, &[]);
    gw.booted(&["knife"]);
    let mut plc = Plc::connect(gw.addr);
    enable_once_online(&mut plc, &gw.proc, AXIS0);
    sdo_download("vcan0", 1, 0x2001, 0, &[1]);
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS0,
        "heartbeat lost",
        Duration::from_secs(5),
        |s| s & ST_FAULT != 0 && s & ST_BUS_OK == 0,
    );
    assert_eq!(plc.fault(AXIS0), 0xFF01);
    sdo_download("vcan0", 1, 0x2001, 0, &[0]);
    gw.proc
        .wait_for("heartbeat back without a boot-up", Duration::from_secs(5));
    let t0 = Instant::now();
    while gw
        .proc
        .output()
        .iter()
        .filter(|l| l.contains("drive booted"))
        .count()
        < 2
    {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "not booted again:\n{}",
            gw.proc.output().join("\n")
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS0,
        "bus ok again",
        Duration::from_secs(5),
        |s| s & ST_BUS_OK != 0,
    );
    let s = plc.status(AXIS0);
    assert!(
        s & ST_ENABLED == 0 && s & ST_FAULT != 0,
        "not enabled before the reset: {s:#06x}"
    );
    plc.command(AXIS0, ENABLE | FAULT_RESET);
    plc.command(AXIS0, ENABLE);
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS0,
        "enabled after the reset",
        Duration::from_secs(5),
        |s| s & ST_ENABLED != 0 && s & ST_FAULT == 0,
    );
    move_and_arrive(&mut plc, &gw.proc, AXIS0, -30.0, 90.0);
}

/// Issue 17, the `shared` PDO layout: the torques of both drives travel in one frame, so when
/// the gateway loses one drive (its heartbeat stops: vcan-sim 2001h = 1, a drive that still
/// hears the bus) that drive still receives the frame, its RPDO deadline never trips, and it
/// would hold torque 0 in Operation enabled with nothing braking a load. The gateway sends it a
/// quick stop instead: its statusword (read by SDO, as a service tool would) leaves Operation
/// enabled, while the other drive of the frame runs on and finishes a move.
#[test]
fn a_drive_lost_from_a_shared_torque_frame_quick_stops_and_its_neighbour_runs_on() {
    require_can_interface("vcan0");
    let _sim = start_prompt_sim("vcan0", 2);
    let config = &vcan0_line(
        "shared-loss",
        "pdo_layout = \"shared\"\n",
        &[("infeed", 1), ("knife", 2)],
    );
    let gw = Gateway::start("shared-loss", config, &[]);
    gw.booted(&["infeed", "knife"]);
    let mut plc = Plc::connect(gw.addr);
    enable_once_online(&mut plc, &gw.proc, AXIS0);
    enable_once_online(&mut plc, &gw.proc, AXIS1);
    // The knife jogs; then its heartbeat stops.
    plc.write(AXIS1 + 10, &f32_words(90.0)).unwrap();
    plc.command(AXIS1, ENABLE | JOG_POSITIVE);
    let t0 = Instant::now();
    while plc.velocity(AXIS1) < 45.0 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the knife does not jog: status {:#06x}:\n{}",
            plc.status(AXIS1),
            gw.proc.output().join("\n")
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    sdo_download("vcan0", 2, 0x2001, 0, &[1]);
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS1,
        "heartbeat lost",
        Duration::from_secs(5),
        |s| s & ST_FAULT != 0 && s & ST_BUS_OK == 0,
    );
    assert_eq!(plc.fault(AXIS1), 0xFF01);
    // The drive itself: out of Operation enabled (CiA 402 statusword xxxx xxxx x01x 0111b).
    let t0 = Instant::now();
    let statusword = loop {
        let sw = CanProbe::open("vcan0").upload(2, 0x6041, 0);
        if let Some(sw) = sw.filter(|sw| sw & 0x6F != 0x27) {
            break sw;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the lost drive stays in Operation enabled (statusword {}):\n{}",
            sw.map_or("no SDO answer".into(), |sw| format!("{sw:#06x}")),
            gw.proc.output().join("\n")
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    eprintln!("the lost drive's statusword: {statusword:#06x}");
    // The infeed, in the same torque frame, runs on.
    move_and_arrive(&mut plc, &gw.proc, AXIS0, 45.0, 90.0);
}

/// A babbling node: a third party floods vcan0 with high-priority frames (id 001h, 8 bytes) as
/// fast as it can for 4 s. The gateway must keep running and report the load it measures
/// (`bus0.load_measured` rises by the flood's share); an axis whose TPDOs stopped reaching it
/// meanwhile is faulted (TPDOs missing, heartbeat lost, the drive's own 8250h, or 0xFF0A), and after the
/// flood a reset brings the line back: enabled, and a move arrives.
#[test]
fn a_babbling_node_is_reported_and_the_line_recovers_when_it_stops() {
    use linegate::transport::socketcan::SocketCanTransport;
    use linegate::transport::CanTransport;
    require_can_interface("vcan0");
    let _sim = start_prompt_sim("vcan0", 1);
    let config = &vcan0_line("babble", "", &[("knife", 1)]);
    let gw = Gateway::start("babble", config, &[]);
    gw.booted(&["knife"]);
    let mut plc = Plc::connect(gw.addr);
    enable_once_online(&mut plc, &gw.proc, AXIS0);
    // The measured load before the flood (0.1 %, published every 100 cycles).
    let t0 = Instant::now();
    while plc.input_u16(4089) == 0 {
        assert!(t0.elapsed() < Duration::from_secs(5), "no measured load");
        std::thread::sleep(Duration::from_millis(20));
    }
    let before = f64::from(plc.input_u16(4089)) / 10.0;
    // The gateway's own share of that load depends on how many cycles it runs, and the flood
    // slows it: its cycle rate now (bus0.cycles, published every 100 cycles), to scale the
    // share by the rate during the flood.
    let cycles_now = |plc: &mut Plc| {
        let w = plc.input(4000, 2);
        (u32::from(w[0]) << 16) | u32::from(w[1])
    };
    let (c0, t_rate) = (cycles_now(&mut plc), Instant::now());
    std::thread::sleep(Duration::from_secs(1));
    let rate_before =
        f64::from(cycles_now(&mut plc) - c0).max(100.0) / t_rate.elapsed().as_secs_f64();
    // The babbling node is another device: it floods the bus, not the gateway's CPU. So the
    // flooder sends in bursts of 20 frames with a millisecond's pause between them (at most
    // 20 000 frames a second), leaving the guest's one CPU to the gateway in between. Sending
    // flat out, it starved the gateway, which then lost most of the frames from its socket's
    // receive queue (a loaded fresh-clone run: 4877 frames sent, +16.5 % of the bus, the
    // measured load up by 1.7 %).
    let flood = std::thread::spawn(|| {
        let mut t = SocketCanTransport::open("vcan0").unwrap();
        let f = drives::CanFrame::new(0x001, &[0xAA; 8]).unwrap();
        let t0 = Instant::now();
        let mut n = 0u64;
        while t0.elapsed() < Duration::from_secs(4) {
            for _ in 0..20 {
                if t.send(&f).is_ok() {
                    n += 1;
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        n
    });
    // Measured load during the flood (published every 100 cycles).
    // With the bus thread's cycles (bus0.cycles), which must go on: a loaded run once saw
    // them stand still for the whole flood, the thread reading a queue that never emptied.
    let mut peak = 0.0f64;
    let t0 = Instant::now();
    let mut trace = String::new();
    let mut cycles_seen = Vec::new();
    while !flood.is_finished() {
        let cycles = cycles_now(&mut plc);
        let load = f64::from(plc.input_u16(4089)) / 10.0;
        trace += &format!(" {}:{cycles}:{load}", t0.elapsed().as_millis());
        cycles_seen.push((t0.elapsed().as_secs_f64(), cycles));
        peak = peak.max(load);
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!("during the flood (ms:cycles:measured load %):{trace}");
    // Published every 100 cycles; in five runs in UML the flood cost a third of them
    // (some 300 a second ran), and a thread stuck on its queue ran none.
    let (first, last) = (cycles_seen[0], cycles_seen[cycles_seen.len() - 1]);
    let ran = last.1 - first.1;
    let rate_during = f64::from(ran) / (last.0 - first.0).max(0.1);
    assert!(
        ran >= 100,
        "{ran} cycles during the 4 s flood\nlinegate printed:\n{}",
        gw.proc.output().join("\n")
    );
    let frames = flood.join().unwrap();
    // The figure covers 100 cycles: in UML, starved by the flooder, the gateway runs about 100
    // a second, so the window that ends after the flood still holds part of it.
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(1500) {
        peak = peak.max(f64::from(plc.input_u16(4089)) / 10.0);
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(gw.proc.output().iter().all(|l| !l.contains("panicked")));
    // What the flood alone adds at 1 Mbit/s: 135 bits a frame (8 bytes, worst-case stuffing).
    // On vcan a flooder is bound by the CPU it gets (in UML about 1500 frames a second), not by
    // the bus, and the gateway, descheduled meanwhile, loses frames from its socket's full
    // receive queue. Paced in bursts, the flood's rise seen in three runs of the test beside
    // `stress-ng --cpu 2`: 88 %, 16 % and 85 % of what was sent (flat out it was 10 %, and
    // +7.4 % seen of +21.2 % sent before that): a tenth of it must show up. (That was before
    // the simulator filtered what its drives do not take: it then woke, at real-time priority,
    // for every frame of the flood, and the flood reached a third of what it does now.)
    let added = frames as f64 / 4.0 * 135.0 / 1e6 * 100.0;
    // The gateway's own frames at its cycle rate during the flood. A loaded run once measured
    // 23.3 % before, at nearly the full rate, and no more during a flood that slowed the cycle.
    let own = before * (rate_during / rate_before).min(1.0);
    eprintln!(
        "babbling node: {frames} frames in 4 s (+{added:.1} % of the bus); measured load {before:.1} % before (planned {:.1} %) at {rate_before:.0} cycles/s, {rate_during:.0} cycles/s during (own frames {own:.1} %), peak {peak:.1} % during; knife status {:#06x} fault {:#06x}",
        f64::from(plc.input_u16(14)) / 10.0,
        plc.status(AXIS0),
        plc.fault(AXIS0)
    );
    assert!(
        peak >= own + 0.1 * added,
        "measured load {peak} % during the flood, {before} % before ({own:.1} % at the cycle rate during it), the flood alone {added:.1} %\nlinegate printed:\n{}",
        gw.proc.output().join("\n")
    );
    // After the flood: a faulted axis shows why, and a reset brings it back.
    std::thread::sleep(Duration::from_millis(500));
    // 0xFF0A: the drive quick-stopped on losing the gateway and its EMCY was among the frames
    // the flood pushed out of the gateway's receive queue.
    let fault = plc.fault(AXIS0);
    assert!(
        [0, 0xFF05, 0xFF01, 0xFF0A, 0x8250, 0x8130].contains(&fault),
        "fault {fault:#06x} after the flood"
    );
    plc.command(AXIS0, ENABLE | FAULT_RESET);
    plc.command(AXIS0, ENABLE);
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS0,
        "enabled after the flood",
        Duration::from_secs(10),
        |s| s & ST_ENABLED != 0 && s & ST_FAULT == 0 && s & ST_BUS_OK != 0,
    );
    move_and_arrive(&mut plc, &gw.proc, AXIS0, 20.0, 90.0);
    // Back to a normal load (a figure over 100 cycles, published every 100: a starved guest
    // takes seconds for that; 20 s, since a CI run's guest took longer than 5 s). Normal is
    // the planned load (a guest that keeps the 1 ms cycle) or the figure before the flood,
    // whichever is higher: a guest slowed down before the flood measures less than its own
    // frames make at full speed (a fresh clone's run: 16.8 % before, 27.7 % after, planned
    // load not read).
    let planned = f64::from(plc.input_u16(14)) / 10.0; // gateway.bus0_load
    let normal = before.max(planned);
    let t0 = Instant::now();
    while f64::from(plc.input_u16(4089)) / 10.0 > normal + 0.1 * added {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the measured load stays high: {:.1} % (before the flood {before:.1} %, planned {planned:.1} %)",
            f64::from(plc.input_u16(4089)) / 10.0
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// SYNC -> RPDO timing of node 1 on `iface` for `seconds`, as a bus analyser sees it: the
/// kernel's receive timestamps, read by python-can (tests/py/rpdo_timing.py).
fn rpdo_timing(iface: &str, seconds: f64) -> serde_json::Value {
    let t0 = Instant::now();
    let out = Command::new(python())
        .arg(system_tests::root().join("tests/py/rpdo_timing.py"))
        .args([iface, &seconds.to_string(), "0x201"])
        .output()
        .expect("run tests/py/rpdo_timing.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "rpdo_timing.py failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!(
        "rpdo_timing.py: {:.1} s for a {seconds} s window",
        t0.elapsed().as_secs_f64()
    );
    serde_json::from_str(stdout.lines().last().unwrap_or("")).expect("rpdo_timing.py's JSON line")
}

/// The TPDO cut-off holds to the microsecond on SocketCAN: with one drive's TPDOs all dropped
/// (vcan-sim 2000h:1 = 1000 per mille), the gateway waits for them until half the period after
/// SYNC and no longer, so the other drive's RPDO still leaves before the next SYNC is due.
/// Before the cut-off was waited for with `ppoll` (it was `poll`, in whole milliseconds), the
/// 500 us cut-off of a 1 ms cycle became 1 ms or more: every RPDO of the bus a cycle late.
///
/// It judges timing in the guest: it was left out of the default run while the UML guest did
/// not hold a 1 ms cycle (SYNC period p50 2466 us in a fresh-clone CI run, when the guest's
/// threads were spread over both host cores). With the guest on one core (scripts/can-runner),
/// beside `stress-ng --cpu 2`, the RPDO left 635 to 643 us after SYNC at p50 (p90 661 to 681
/// us) and the period held 985 to 1000 us, in 7 runs of 7.
#[test]
fn one_drive_whose_tpdos_stop_delays_the_others_rpdos_by_the_cut_off_only() {
    require_can_interface("vcan0");
    let _sim = start_prompt_sim("vcan0", 2);
    let config = &vcan0_line(
        "cut-off",
        "cycle_us = 1000\n",
        &[("knife", 1), ("infeed", 2)],
    );
    let gw = Gateway::start("cut-off", config, &[]);
    gw.booted(&["knife", "infeed"]);
    let mut plc = Plc::connect(gw.addr);
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS1,
        "bus ok",
        Duration::from_secs(5),
        |s| s & ST_BUS_OK != 0,
    );
    // Both enabled: an axis counts its missing TPDOs while it runs.
    for axis in [AXIS0, AXIS1] {
        plc.command(axis, ENABLE);
    }
    for axis in [AXIS0, AXIS1] {
        wait_status(
            &mut plc,
            &gw.proc,
            axis,
            "enabled",
            Duration::from_secs(5),
            |s| s & ST_ENABLED != 0,
        );
    }
    // The PLC's connection is closed while the analyser measures (UML can make that take
    // longer than modbus.idle_timeout_s, and the PLC is not the subject here): a new one after.
    drop(plc);
    let clean = rpdo_timing("vcan0", 1.5);
    let mut plc = Plc::connect(gw.addr);
    // The infeed's drive stops sending its TPDOs (it stays on the bus: heartbeat, SDO).
    sdo_download("vcan0", 2, 0x2000, 1, &1000u16.to_le_bytes());
    wait_status(
        &mut plc,
        &gw.proc,
        AXIS1,
        "the infeed faulted for its missing TPDOs",
        Duration::from_secs(5),
        |s| s & ST_FAULT != 0,
    );
    assert_eq!(plc.fault(AXIS1), 0xFF05, "TPDOs missing");
    drop(plc);
    let cut = rpdo_timing("vcan0", 1.5);
    let mut plc = Plc::connect(gw.addr);
    eprintln!(
        "SYNC -> knife RPDO, clean: {clean}\nSYNC -> knife RPDO, infeed TPDOs dropped: {cut}"
    );
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    // The cut-off is waited for (the infeed's TPDO is missing in every cycle) ...
    assert!(
        f(&cut, "p50_us") >= 500.0,
        "the knife's RPDO did not wait for the cut-off: {cut}"
    );
    // ... and no longer: the RPDO leaves before the next SYNC is due (1000 us), in most cycles
    // (UML's timers wake a few hundred us late: measured p50 730 us, p90 903 us, with the
    // machine's two cores busy), and the cycle keeps its period. Rounded up to whole
    // milliseconds the wait alone is 1000 us, in every cycle.
    assert!(
        f(&cut, "p50_us") < 1000.0,
        "the knife's RPDO is a cycle late: {cut}"
    );
    // (Measured p50 1012 to 1122 us; 2622 us with the wait rounded up to milliseconds.)
    assert!(
        f(&cut, "period_p50_us") < 1500.0,
        "SYNC period stretched: {cut}"
    );
    assert!(
        f(&cut, "missed") <= 0.01 * f(&cut, "syncs"),
        "SYNCs without the knife's RPDO: {cut}"
    );
    let s = plc.status(AXIS0);
    assert!(
        s & ST_ENABLED != 0 && s & ST_FAULT == 0,
        "the knife kept running: {s:#06x}"
    );
}

/// Every startup check that can fail runs before a drive is touched: with its Modbus port
/// taken, linegate exits with an error naming `modbus.listen`, and not one frame of it went
/// out on the bus (before, the buses started first: NMT, SDO and SYNC frames reset the line's
/// drives, then the bind failed).
#[test]
fn a_busy_modbus_port_stops_linegate_before_it_touches_a_drive() {
    use linegate::transport::socketcan::SocketCanTransport;
    use linegate::transport::CanTransport;
    require_can_interface("vcan3");
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = busy.local_addr().unwrap();
    let mut analyser = SocketCanTransport::open("vcan3").unwrap();
    let dir = std::env::temp_dir().join(format!("linegate-busy-port-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("gateway.toml");
    std::fs::write(
        &path,
        format!(
            r#"
[modbus]
listen = "{port}"

[[bus]]
name = "line"
interface = "vcan3"
[[bus.axis]]
name = "knife"
node_id = 1
"#
        ),
    )
    .unwrap();
    let mut child = Command::new(system_tests::workspace_bin("linegate"))
        .args(["run", "--config"])
        .arg(&path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            panic!("linegate kept running with its Modbus port taken");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!status.success(), "linegate exited 0:\n{stderr}");
    assert!(
        stderr.contains("modbus.listen") && stderr.contains(&port.to_string()),
        "the error names the key and the address:\n{stderr}"
    );
    // Whatever linegate sent is queued on the analyser's socket by now (it has exited).
    let mut frames = Vec::new();
    while let Some(f) = analyser.try_recv().unwrap() {
        frames.push(f);
    }
    assert!(
        frames.is_empty(),
        "linegate sent {} frames before it gave up, the first {:?}:\n{stderr}",
        frames.len(),
        frames.first()
    );
    drop(busy);
}
