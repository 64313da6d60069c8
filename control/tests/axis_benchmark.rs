//! What issue 3 says the axis benchmark must show (design note section 4). The simulation is
//! deterministic, so these are plain assertions on its numbers; each failure message prints them.

use control::axis_scenarios::robustness_grid;
use control::scenario::ScenarioRun;

fn run(name: &str) -> Vec<ScenarioRun> {
    let def = control::scenarios()
        .into_iter()
        .find(|d| d.name == name)
        .unwrap_or_else(|| panic!("scenario {name} is registered"));
    (def.run)()
}

fn metric(runs: &[ScenarioRun], controller: &str, name: &str) -> f64 {
    runs.iter()
        .find(|r| r.controller == controller)
        .unwrap_or_else(|| panic!("controller {controller}"))
        .metric(name)
        .unwrap_or_else(|| panic!("{controller} has a value for {name}"))
}

/// `ii du <= 3 x pid du`: no chatter bought with the accuracy.
fn assert_no_chatter(runs: &[ScenarioRun]) {
    let (ii, pid) = (metric(runs, "ii", "du"), metric(runs, "pid", "du"));
    assert!(
        ii <= 3.0 * pid,
        "{}: ii du {ii:.1} vs pid du {pid:.1}",
        runs[0].scenario
    );
}

#[test]
fn reversal_ii_beats_pid_and_approaches_oracle() {
    let r = run("reversal");
    let controllers: Vec<&str> = r.iter().map(|x| x.controller.as_str()).collect();
    assert_eq!(controllers, ["pid", "pid_ff", "ii", "oracle"]);
    let (ii, pid) = (metric(&r, "ii", "rms"), metric(&r, "pid", "rms"));
    assert!(ii <= 0.25 * pid, "rms: ii {ii:.3e} pid {pid:.3e}");
    let (ii, pid) = (
        metric(&r, "ii", "reversal_peak"),
        metric(&r, "pid", "reversal_peak"),
    );
    assert!(ii <= 0.5 * pid, "reversal_peak: ii {ii:.3e} pid {pid:.3e}");
    let (ii, oracle) = (
        metric(&r, "ii", "rms_tail"),
        metric(&r, "oracle", "rms_tail"),
    );
    assert!(
        ii <= 3.0 * oracle,
        "rms_tail: ii {ii:.3e} oracle {oracle:.3e}"
    );
    assert_no_chatter(&r);
    // the PID's integral rate is the grid's choice and is reported
    assert!(metric(&r, "pid", "ki") > 0.0);
    assert_eq!(r[3].metric("ki"), None);
}

#[test]
fn drift_ii_tracks_the_friction_change_static_feedforward_does_not() {
    let r = run("drift");
    let (ii, ff) = (
        metric(&r, "ii", "rms_tail"),
        metric(&r, "pid_ff", "rms_tail"),
    );
    assert!(ii <= 0.5 * ff, "rms_tail: ii {ii:.3e} pid_ff {ff:.3e}");
    assert_no_chatter(&r);
}

#[test]
fn slow_sine_and_step_no_chatter_and_ii_beats_pid() {
    for name in ["slow-sine", "step"] {
        let r = run(name);
        assert_no_chatter(&r);
        let (ii, pid) = (metric(&r, "ii", "rms"), metric(&r, "pid", "rms"));
        assert!(ii < 0.5 * pid, "{name} rms: ii {ii:.3e} pid {pid:.3e}");
    }
}

#[test]
fn srv02_reversal_ii_beats_pid() {
    let r = run("srv02-reversal");
    let (ii, pid) = (metric(&r, "ii", "rms"), metric(&r, "pid", "rms"));
    assert!(ii < pid, "rms: ii {ii:.3e} pid {pid:.3e}");
    assert_no_chatter(&r);
}

#[test]
fn robustness_wrong_nominal_friction_60s() {
    for c in robustness_grid(60.0) {
        let what = format!("sigma0n x{} Fc x{}", c.sigma0_factor, c.fc_factor);
        assert!(
            !c.ii.diverged && c.ii.max < 0.05,
            "{what}: diverged, {:?}",
            c.ii
        );
        assert!(
            c.ii.max_box_ratio <= 1.0 && c.ii.min_estimate >= 0.0,
            "{what}: left the box"
        );
        assert!(
            c.ii.rms < c.pid_rms,
            "{what}: ii rms {:.3e} pid {:.3e}",
            c.ii.rms,
            c.pid_rms
        );
    }
}

#[test]
fn traces_carry_the_plotted_channels() {
    for def in control::scenarios()
        .into_iter()
        .filter(|d| d.name == "reversal")
    {
        let runs = (def.run)();
        for p in &def.panels {
            for ch in p.channels.iter().chain(p.shared_channels) {
                for r in &runs {
                    let v = r
                        .trace
                        .channel(ch)
                        .unwrap_or_else(|| panic!("channel {ch}"));
                    assert_eq!(v.len(), r.trace.t.len());
                    assert!(v.iter().all(|x| x.is_finite()));
                }
            }
        }
    }
}

/// The claims are not an accident of one gain: with the adaptation gain 20 % lower or 25 %
/// higher the I&I still clears the reversal and SRV02 bars (the runs are sensitive to small
/// changes because of quantization and stick-slip, so single numbers move by tens of percent).
#[test]
fn claims_hold_over_a_range_of_adaptation_gains() {
    use control::axis_scenarios::{best_pid, simulate, spec};
    use control::ii::IiController;
    for name in ["reversal", "srv02-reversal"] {
        let base = spec(name).unwrap();
        let (_, pid) = best_pid(&base);
        for factor in [0.8, 1.25] {
            let mut s = base.clone();
            s.ii_gamma *= factor;
            let cfg = s.ii_config();
            let ii = simulate(&s, &mut IiController::new(cfg), 0, Some(cfg.theta_max)).metrics;
            let bar = if name == "reversal" { 0.25 } else { 1.0 };
            assert!(
                ii.rms <= bar * pid.rms,
                "{name} gamma x{factor}: ii {:.3e} pid {:.3e}",
                ii.rms,
                pid.rms
            );
            assert!(
                ii.du <= 3.0 * pid.du,
                "{name} gamma x{factor}: du ii {:.1} pid {:.1}",
                ii.du,
                pid.du
            );
        }
    }
}
