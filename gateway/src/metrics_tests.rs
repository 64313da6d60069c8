use super::*;
use crate::image::{AxisStatus, GroupStatus, HeaterStatus};

const CONFIG: &str = r#"
[gateway]
name = "wrapper-\"1\""
[metrics]
listen = "127.0.0.1:9464"
[[bus]]
name = "line"
kind = "sim"
[[bus.axis]]
name = "infeed"
node_id = 1
[bus.axis.scaling]
user_units_per_rev = 360.0
user_unit = "deg"
[[bus.axis]]
name = "knife"
node_id = 2
[[bus]]
name = "cell"
kind = "sim"
[[bus.axis]]
name = "shoulder"
node_id = 3
[[bus.axis]]
name = "elbow"
node_id = 4
[[bus.group]]
name = "arm"
joints = ["shoulder", "elbow"]
[[bus.heater]]
name = "jaw"
node_id = 10
"#;

fn settings() -> Settings {
    Settings::from_toml_str(CONFIG, "t.toml", Some(Default::default())).unwrap()
}

/// A snapshot with known figures: bus 0 ran 1000 cycles, one of them 20 ms late, one 200 ms.
fn snapshot(layout: &Layout) -> StatusSnapshot {
    let img = ProcessImage::with_units(
        layout.axes.len(),
        layout.groups.len(),
        layout.heaters.len(),
        layout.buses.len(),
    );
    let mut s = (*img.status()).clone();
    let t = &mut s.gateway.bus_timing[0];
    t.cycles = 1000;
    t.late_tpdos = 3;
    t.missed_deadlines = 2;
    t.lateness_hist[4] = 900; // 8 to 15 us
    t.lateness_hist[5] = 98; // 16 to 31 us
    t.lateness_hist[15] = 2; // 20 ms and 200 ms
    t.lateness_tail[0] = 1; // the 20 ms one
    t.lateness_sum_us = 900 * 10 + 98 * 20 + 20_000 + 200_000;
    t.compute_hist[6] = 1000;
    t.compute_sum_us = 1000 * 40;
    s.gateway.bus_health[1].state = bus_state::FAULTED;
    s.gateway.bus_health[1].faults = 4;
    s.gateway.bus_load = vec![0.25, 0.5];
    s.gateway.watchdog_expiries = 5;
    s.axes[0] = AxisStatus {
        status: sb::FAULT | sb::BUS_OK,
        fault_code: 0x8611,
        following_error: 18.0, // deg
        torque_command: 1.5,
        sigma0_estimate: 1e5,
        ..Default::default()
    };
    s.groups[0] = GroupStatus {
        status: gsb::ENABLED,
        tracking_error: [0.01, -0.02],
        ..Default::default()
    };
    s.heaters[0] = HeaterStatus {
        alarms: hab::OVER_TEMPERATURE,
        temperature_c: 181.5,
        power_pct: 40.0,
        ..Default::default()
    };
    s
}

fn render_test() -> String {
    let layout = Layout::new(&settings());
    let figures = Figures {
        modbus_clients: 2,
        log_lines_dropped: 7,
        ..Default::default()
    };
    render(&layout, &snapshot(&layout), &figures)
}

/// The value of the sample whose line starts with `series` (name and labels as rendered).
fn value(text: &str, series: &str) -> f64 {
    let lines: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with(series) && l[series.len()..].starts_with(' '))
        .collect();
    assert_eq!(lines.len(), 1, "one sample {series}, in:\n{text}");
    lines[0].rsplit(' ').next().unwrap().parse().unwrap()
}

const GW: &str = r#"gateway="wrapper-\"1\"""#;

#[test]
fn the_lateness_histogram_is_cumulative_in_seconds_with_sum_and_count() {
    let text = render_test();
    let b = |le: &str| {
        value(
            &text,
            &format!(r#"linegate_bus_cycle_lateness_seconds_bucket{{{GW},bus="line",le="{le}"}}"#),
        )
    };
    assert_eq!(b("0.000001"), 0.0);
    assert_eq!(b("0.000008"), 0.0);
    assert_eq!(b("0.000016"), 900.0);
    assert_eq!(b("0.000032"), 998.0);
    assert_eq!(b("0.016384"), 998.0);
    assert_eq!(b("0.032768"), 999.0, "the 20 ms wake-up");
    assert_eq!(b("0.131072"), 999.0);
    assert_eq!(b("+Inf"), 1000.0, "the 200 ms one only in +Inf");
    let count = value(
        &text,
        &format!(r#"linegate_bus_cycle_lateness_seconds_count{{{GW},bus="line"}}"#),
    );
    assert_eq!(count, 1000.0);
    let sum = value(
        &text,
        &format!(r#"linegate_bus_cycle_lateness_seconds_sum{{{GW},bus="line"}}"#),
    );
    assert!((sum - 0.23096).abs() < 1e-9, "{sum}");
    // 10 us to 100 ms resolved: edges from 1 us to 131 ms, 18 of them plus +Inf.
    let edges = text
        .lines()
        .filter(|l| {
            l.starts_with("linegate_bus_cycle_compute_seconds_bucket{")
                && l.contains(r#"bus="cell""#)
        })
        .count();
    assert_eq!(edges, 19);
    assert_eq!(timing_edges_us().first(), Some(&1));
    assert_eq!(timing_edges_us().last(), Some(&131_072));
}

#[test]
fn every_family_has_help_and_type_once_and_its_samples_together() {
    let text = render_test();
    let mut seen = std::collections::HashSet::new();
    let mut current = String::new();
    for l in text.lines() {
        if let Some(rest) = l.strip_prefix("# TYPE ") {
            let name = rest.split(' ').next().unwrap().to_string();
            assert!(seen.insert(name.clone()), "{name} declared twice");
            current = name;
        } else if !l.starts_with('#') {
            let name = l.split(['{', ' ']).next().unwrap();
            let base = ["_bucket", "_sum", "_count"]
                .iter()
                .find_map(|s| name.strip_suffix(s).filter(|b| *b == current))
                .unwrap_or(name);
            assert_eq!(base, current, "sample {l} outside its family");
            assert!(l.contains(GW), "{l}: the gateway label");
        }
    }
    assert!(seen.len() > 60, "{} families", seen.len());
    assert!(text.ends_with('\n'));
}

#[test]
fn units_labels_and_states_are_as_documented() {
    let text = render_test();
    let axis = |name: &str, axis: &str| {
        value(
            &text,
            &format!(
                r#"{name}{{{GW},bus="{}",axis="{axis}"}}"#,
                if axis == "infeed" || axis == "knife" {
                    "line"
                } else {
                    "cell"
                }
            ),
        )
    };
    assert_eq!(axis("linegate_axis_faulted", "infeed"), 1.0);
    assert_eq!(axis("linegate_axis_faulted", "knife"), 0.0);
    assert_eq!(axis("linegate_axis_online", "infeed"), 1.0);
    assert_eq!(
        axis("linegate_axis_fault_code", "infeed"),
        f64::from(0x8611u16)
    );
    // 18 deg of following error is pi/10 rad.
    let fe = axis("linegate_axis_following_error_radians", "infeed");
    assert!((fe - std::f64::consts::PI / 10.0).abs() < 1e-12, "{fe}");
    assert_eq!(
        axis(
            "linegate_axis_friction_sigma0_newton_meters_per_radian",
            "infeed"
        ),
        1e5
    );
    assert_eq!(
        value(
            &text,
            &format!(
                r#"linegate_axis_torque_newton_meters{{{GW},bus="line",axis="infeed",part="command"}}"#
            )
        ),
        1.5
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_bus_state{{{GW},bus="cell",state="faulted"}}"#)
        ),
        1.0
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_bus_state{{{GW},bus="cell",state="ok"}}"#)
        ),
        0.0
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_bus_state{{{GW},bus="line",state="ok"}}"#)
        ),
        1.0
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_bus_faults_total{{{GW},bus="cell"}}"#)
        ),
        4.0
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_bus_load_planned_ratio{{{GW},bus="cell"}}"#)
        ),
        0.5
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_bus_late_tpdos_total{{{GW},bus="line"}}"#)
        ),
        3.0
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_bus_missed_deadlines_total{{{GW},bus="line"}}"#)
        ),
        2.0
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_group_enabled{{{GW},bus="cell",group="arm"}}"#)
        ),
        1.0
    );
    let te = value(
        &text,
        &format!(
            r#"linegate_group_tracking_error_radians{{{GW},bus="cell",group="arm",joint="2",axis="elbow"}}"#
        ),
    );
    assert!(te < 0.0, "{te}");
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_heater_temperature_celsius{{{GW},bus="cell",heater="jaw"}}"#)
        ),
        181.5
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_heater_power_ratio{{{GW},bus="cell",heater="jaw"}}"#)
        ),
        0.4
    );
    assert_eq!(
        value(
            &text,
            &format!(
                r#"linegate_heater_alarm{{{GW},bus="cell",heater="jaw",alarm="over_temperature"}}"#
            )
        ),
        1.0
    );
    assert_eq!(
        value(
            &text,
            &format!(
                r#"linegate_heater_alarm{{{GW},bus="cell",heater="jaw",alarm="sensor_fault"}}"#
            )
        ),
        0.0
    );
    assert_eq!(
        value(&text, &format!(r#"linegate_modbus_clients{{{GW}}}"#)),
        2.0
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_modbus_refused_connections_total{{{GW}}}"#)
        ),
        0.0
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_plc_watchdog_expiries_total{{{GW}}}"#)
        ),
        5.0
    );
    assert_eq!(
        value(
            &text,
            &format!(r#"linegate_log_lines_dropped_total{{{GW}}}"#)
        ),
        7.0
    );
}

#[test]
fn without_modbus_there_are_no_modbus_metrics() {
    let mut layout = Layout::new(&settings());
    layout.modbus = false;
    let text = render(&layout, &snapshot(&layout), &Figures::default());
    assert!(!text.contains("linegate_modbus_"), "{text}");
    assert!(text.contains("linegate_log_lines_dropped_total"));
}

#[test]
fn floats_and_label_values_are_written_as_the_format_wants() {
    assert_eq!(float(f64::NAN), "NaN");
    assert_eq!(float(f64::INFINITY), "+Inf");
    assert_eq!(float(f64::NEG_INFINITY), "-Inf");
    assert_eq!(float(1e-6), "0.000001");
    assert_eq!(float(0.131072), "0.131072");
    let mut s = String::new();
    escape_into(&mut s, "a\\b\"c\nd");
    assert_eq!(s, r#"a\\b\"c\nd"#);
}

#[test]
fn the_responder_answers_get_metrics_and_nothing_else() {
    let text = |b: Vec<u8>| String::from_utf8(b).unwrap();
    let ok = text(respond(
        b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n",
        true,
        || "m 1\n".into(),
    ));
    assert!(ok.starts_with("HTTP/1.1 200 OK\r\n"), "{ok}");
    assert!(
        ok.contains("Content-Type: text/plain; version=0.0.4; charset=utf-8\r\n"),
        "{ok}"
    );
    assert!(
        ok.contains("Content-Length: 4\r\n") && ok.contains("Connection: close\r\n"),
        "{ok}"
    );
    assert!(ok.ends_with("\r\n\r\nm 1\n"), "{ok}");
    let head = text(respond(b"HEAD /metrics?x=1 HTTP/1.0\r\n\r\n", true, || {
        "m 1\n".into()
    }));
    assert!(
        head.starts_with("HTTP/1.1 200 OK\r\n") && head.ends_with("\r\n\r\n"),
        "{head}"
    );
    let never = || -> String { panic!("rendered for a refused request") };
    for (req, status) in [
        (&b"GET / HTTP/1.1\r\n\r\n"[..], "404"),
        (b"GET /metricsx HTTP/1.1\r\n\r\n", "404"),
        (b"POST /metrics HTTP/1.1\r\n\r\n", "405"),
        (b"GET /metrics\r\n\r\n", "400"),
        (b"GET /metrics SPDY/3\r\n\r\n", "400"),
        (b"\xff\xfe\r\n\r\n", "400"),
        (b"", "400"),
    ] {
        let r = text(respond(req, true, never));
        assert!(
            r.starts_with(&format!("HTTP/1.1 {status} ")),
            "{req:?}: {r}"
        );
        assert!(r.contains("Connection: close\r\n"), "{r}");
    }
    let big = text(respond(b"GET /metrics HTTP/1.1\r\nX: ", false, never));
    assert!(big.starts_with("HTTP/1.1 431 "), "{big}");
}

#[test]
fn a_request_head_is_read_to_its_blank_line_and_no_further_than_the_bound() {
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut r: &[u8] = b"GET /metrics HTTP/1.1\r\nHost: a\r\n\r\nrest";
        let (head, complete) = read_head(&mut r).await.unwrap();
        assert!(complete && head.ends_with(b"\r\n\r\nrest"));
        let long = vec![b'a'; MAX_REQUEST_BYTES * 2];
        let (head, complete) = read_head(&mut &long[..]).await.unwrap();
        assert!(!complete);
        assert_eq!(head.len(), MAX_REQUEST_BYTES);
        assert!(
            read_head(&mut &b"GET / HTTP/1.1\r\n"[..]).await.is_err(),
            "closed before the blank line"
        );
    });
}
