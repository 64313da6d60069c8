//! Condition monitoring from the friction an axis needs (issue 19): wear, a loss of
//! lubrication, a tight film roll or a jammed guide show as more torque to move the axis long
//! before they stop the machine.
//!
//! What is measured: the torque the position loop commands at a steady reference speed (|v|
//! at least `min_speed_rad_s`, the reference's acceleration below `steady_accel_radps2`, the
//! measured speed within 20 % of the reference's),
//! where it is what the friction and the process load take in the direction of motion. A
//! least-squares line through (|v|, torque) over a sliding window gives the sliding level (its
//! intercept: the Coulomb level when the speeds spread, the torque to slide at the one speed
//! otherwise) and the viscous slope.
//!
//! The commanded torque, not the adaptive loop's friction estimate, is the reading: it is what
//! the motor must deliver whatever the estimator believes, so the monitor does not depend on
//! the estimator having converged (and it works under any controller).
//!
//! Static friction is not judged. The torque at each start from standstill (until the axis
//! slides) was tried as its reading: on the packaging axis under the I&I loop it read 0.33 to
//! 0.35 N m where the preset's Fs is 0.45, and moved +13 % under a +60 % drift of Fs; a
//! jerk-limited start passes the Stribeck region too quickly for the command to show it.
//!
//! A **baseline** is the first `learn_s` seconds of steady sliding (or one given, e.g. read
//! from the file next to the configuration). Then every window is compared with it: a drift of
//! the sliding level by `warn_pct` either way (more torque: wear, a tight roll; less: a broken
//! belt or coupling) raises a warning, by `alarm_pct` an alarm; each clears when
//! the drift falls `hysteresis_pct` below its threshold, so a level near a threshold does not
//! chatter.
//!
//! Sans-IO and deterministic: fed one sample a cycle by [`FrictionMonitor::sample`].

/// Where the monitor listens and what it calls a drift.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorConfig {
    /// Slowest speed counted as sliding (rad/s): above the Stribeck region.
    pub min_speed_rad_s: f64,
    /// Largest reference acceleration counted as steady (rad/s^2).
    pub steady_accel_radps2: f64,
    /// Steady sliding time each comparison is made over (s); the window slides in steps of
    /// one tenth of it.
    pub window_s: f64,
    /// Steady sliding time the baseline is learnt over (s).
    pub learn_s: f64,
    /// Drift raising a warning (% of the baseline).
    pub warn_pct: f64,
    /// Drift raising an alarm (% of the baseline).
    pub alarm_pct: f64,
    /// How far below its threshold a drift must fall to clear it (% points).
    pub hysteresis_pct: f64,
}

impl Default for MonitorConfig {
    /// For a packaging axis: 0.1 rad/s, 1 rad/s^2, a 20 s window, learnt over 20 s, warning
    /// at +25 %, alarm at +50 %, 5 points of hysteresis.
    fn default() -> Self {
        MonitorConfig {
            min_speed_rad_s: 0.1,
            steady_accel_radps2: 1.0,
            window_s: 20.0,
            learn_s: 20.0,
            warn_pct: 25.0,
            alarm_pct: 50.0,
            hysteresis_pct: 5.0,
        }
    }
}

/// The friction levels of an axis, as learnt or as read back.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrictionLevels {
    /// Sliding level: the torque to slide, extrapolated to zero speed when the speeds spread,
    /// else at the one speed seen (N m).
    pub sliding_nm: f64,
    /// Viscous slope (N m s/rad); 0 when the speeds do not spread.
    pub viscous_nm_s_rad: f64,
}

/// The monitor's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub enum Condition {
    /// No baseline yet.
    #[default]
    Learning,
    /// Within the warning threshold.
    Normal,
    /// A drift past the warning threshold.
    Warning,
    /// A drift past the alarm threshold.
    Alarm,
}

impl Condition {
    /// The code the PLC reads: 0 learning, 1 normal, 2 warning, 3 alarm.
    pub fn code(self) -> u16 {
        self as u16
    }

    /// The condition of a [`Condition::code`]; `None` for a code no condition has.
    pub fn from_code(code: u16) -> Option<Condition> {
        [
            Condition::Learning,
            Condition::Normal,
            Condition::Warning,
            Condition::Alarm,
        ]
        .into_iter()
        .find(|c| c.code() == code)
    }

    /// The condition in words (logs, the status view).
    pub fn name(self) -> &'static str {
        match self {
            Condition::Learning => "learning",
            Condition::Normal => "normal",
            Condition::Warning => "warning",
            Condition::Alarm => "alarm",
        }
    }
}

/// What changed with a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConditionChange {
    /// The condition before.
    pub from: Condition,
    /// The condition now.
    pub to: Condition,
    /// The levels it was judged on.
    pub levels: FrictionLevels,
    /// The sliding level's drift from the baseline (%).
    pub drift_pct: f64,
}

/// Sums for a least-squares line through (x, y).
#[derive(Debug, Clone, Copy, Default)]
struct LineSums {
    n: f64,
    x: f64,
    y: f64,
    xx: f64,
    xy: f64,
}

impl LineSums {
    fn add(&mut self, x: f64, y: f64) {
        self.n += 1.0;
        self.x += x;
        self.y += y;
        self.xx += x * x;
        self.xy += x * y;
    }
    fn plus(mut self, o: &LineSums) -> LineSums {
        self.n += o.n;
        self.x += o.x;
        self.y += o.y;
        self.xx += o.xx;
        self.xy += o.xy;
        self
    }
    /// (intercept, slope); the mean as the intercept when the speeds do not spread.
    fn fit(&self) -> Option<(f64, f64)> {
        if self.n < 2.0 {
            return None;
        }
        let d = self.n * self.xx - self.x * self.x;
        let spread = d / (self.n * self.n);
        if spread < 1e-6 {
            return Some((self.y / self.n, 0.0));
        }
        let slope = (self.n * self.xy - self.x * self.y) / d;
        Some(((self.y - slope * self.x) / self.n, slope))
    }
}

/// The monitor of one axis.
#[derive(Debug, Clone)]
pub struct FrictionMonitor {
    cfg: MonitorConfig,
    baseline: Option<FrictionLevels>,
    /// Steady samples of the current slice (a tenth of the window).
    slice: LineSums,
    slice_s: f64,
    /// The last ten slices.
    slices: std::collections::VecDeque<LineSums>,
    learning: LineSums,
    learning_s: f64,
    condition: Condition,
    levels: FrictionLevels,
    drift_pct: f64,
}

impl FrictionMonitor {
    /// A monitor that learns its baseline first.
    pub fn new(cfg: MonitorConfig) -> Self {
        FrictionMonitor {
            cfg,
            baseline: None,
            slice: LineSums::default(),
            slice_s: 0.0,
            // Room for the window's slices and the one pushed before the oldest goes: the
            // monitor runs in the bus cycle, which allocates nothing after its start.
            slices: std::collections::VecDeque::with_capacity(11),
            learning: LineSums::default(),
            learning_s: 0.0,
            condition: Condition::Learning,
            levels: FrictionLevels::default(),
            drift_pct: 0.0,
        }
    }

    /// A monitor judged against `baseline` from the start (one recorded at commissioning).
    pub fn with_baseline(cfg: MonitorConfig, baseline: FrictionLevels) -> Self {
        let mut m = Self::new(cfg);
        m.baseline = Some(baseline);
        m.levels = baseline;
        m.condition = Condition::Normal;
        m
    }

    /// Forgets the baseline and the window and learns a new baseline from the next steady
    /// sliding (a commissioning engineer's "record the baseline now", after a repair).
    pub fn relearn(&mut self) {
        self.baseline = None;
        self.slice = LineSums::default();
        self.slice_s = 0.0;
        self.slices.clear();
        self.learning = LineSums::default();
        self.learning_s = 0.0;
        self.condition = Condition::Learning;
        self.levels = FrictionLevels::default();
        self.drift_pct = 0.0;
    }

    /// The configuration it was built with.
    pub fn config(&self) -> &MonitorConfig {
        &self.cfg
    }

    /// The baseline, once learnt or given.
    pub fn baseline(&self) -> Option<FrictionLevels> {
        self.baseline
    }

    /// The condition now.
    pub fn condition(&self) -> Condition {
        self.condition
    }

    /// The levels of the last full window, and the sliding level's drift (%).
    pub fn levels(&self) -> (FrictionLevels, f64) {
        (self.levels, self.drift_pct)
    }

    /// One cycle: the reference's velocity and acceleration, the measured velocity, the
    /// torque commanded, the cycle time. The change of condition, if any.
    pub fn sample(
        &mut self,
        v_ref: f64,
        a_ref: f64,
        v: f64,
        torque_nm: f64,
        dt_s: f64,
    ) -> Option<ConditionChange> {
        if !(v_ref.is_finite() && a_ref.is_finite() && v.is_finite() && torque_nm.is_finite()) {
            return None;
        }
        // Steady, and following: an axis off its reference by more than a fifth of the speed
        // (catching up after a stall of the computer, a jam it pushes against) is commanded
        // the torque to correct that, not the torque to slide.
        let steady = v_ref.abs() >= self.cfg.min_speed_rad_s
            && a_ref.abs() <= self.cfg.steady_accel_radps2
            && (v - v_ref).abs() <= 0.2 * v_ref.abs();
        if !steady {
            return None;
        }
        // Friction opposes the motion: the torque in the direction of motion is what it takes.
        let (x, y) = (v_ref.abs(), torque_nm * v_ref.signum());
        if self.baseline.is_none() {
            self.learning.add(x, y);
            self.learning_s += dt_s;
            if self.learning_s >= self.cfg.learn_s {
                let (sliding_nm, viscous_nm_s_rad) = self.learning.fit()?;
                self.baseline = Some(FrictionLevels {
                    sliding_nm,
                    viscous_nm_s_rad,
                });
                self.levels = self.baseline.unwrap_or_default();
                return self.set(Condition::Normal);
            }
            return None;
        }
        self.slice.add(x, y);
        self.slice_s += dt_s;
        if self.slice_s < self.cfg.window_s / 10.0 {
            return None;
        }
        self.slices.push_back(std::mem::take(&mut self.slice));
        self.slice_s = 0.0;
        if self.slices.len() > 10 {
            self.slices.pop_front();
        }
        if self.slices.len() < 10 {
            return None;
        }
        self.judge()
    }

    fn judge(&mut self) -> Option<ConditionChange> {
        let base = self.baseline?;
        let sums = self
            .slices
            .iter()
            .fold(LineSums::default(), |acc, s| acc.plus(s));
        let (sliding_nm, viscous_nm_s_rad) = sums.fit()?;
        self.levels = FrictionLevels {
            sliding_nm,
            viscous_nm_s_rad,
        };
        self.drift_pct = 100.0 * (sliding_nm - base.sliding_nm) / base.sliding_nm.abs().max(1e-9);
        // Either way: less torque to slide can be a broken belt or coupling, or lost product.
        let worst = self.drift_pct.abs();
        let c = &self.cfg;
        let next = match self.condition {
            _ if worst >= c.alarm_pct => Condition::Alarm,
            Condition::Alarm if worst >= c.alarm_pct - c.hysteresis_pct => Condition::Alarm,
            _ if worst >= c.warn_pct => Condition::Warning,
            Condition::Alarm | Condition::Warning if worst >= c.warn_pct - c.hysteresis_pct => {
                Condition::Warning
            }
            _ => Condition::Normal,
        };
        self.set(next)
    }

    fn set(&mut self, to: Condition) -> Option<ConditionChange> {
        let from = self.condition;
        self.condition = to;
        (from != to).then_some(ConditionChange {
            from,
            to,
            levels: self.levels,
            drift_pct: self.drift_pct,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::axis::controller::AxisModel;
    use crate::axis::{AxisController, AxisMeasurement, AxisParams, AxisPlant, FrictionDrift};
    use crate::ii::{IiConfig, IiController};
    use crate::trajectory::{MotionLimits, PointToPoint};

    const DT: f64 = 1e-3;

    /// The packaging axis under the I&I loop, moving 0 <-> 3 rad at 2 rad/s with a 0.5 s dwell
    /// (a feed roller's index), for `seconds`, the Fc and Fs levels drifting as `drift` says;
    /// every change of condition with its time.
    fn run(
        drift: Option<FrictionDrift>,
        seconds: f64,
    ) -> (Vec<(f64, ConditionChange)>, FrictionMonitor) {
        let params = AxisParams::packaging_axis();
        let mut plant = AxisPlant::new(params);
        if let Some(d) = drift {
            plant = plant.with_drift(d);
        }
        let mut ctrl = IiController::new(IiConfig::new(
            AxisModel::from(&params),
            params.friction,
            30.0,
        ));
        let lim = MotionLimits {
            velocity_radps: 2.0,
            accel_radps2: 20.0,
            jerk_radps3: 400.0,
        };
        let mut mon = FrictionMonitor::new(MonitorConfig::default());
        let mut changes = Vec::new();
        let (mut from, mut to) = (0.0, 3.0);
        let mut mv = PointToPoint::new(from, to, 0.0, lim);
        let mut next_start = mv.end_s() + 0.5;
        let n = (seconds / DT) as usize;
        for k in 0..n {
            let t = k as f64 * DT;
            if t >= next_start {
                std::mem::swap(&mut from, &mut to);
                mv = PointToPoint::new(from, to, t, lim);
                next_start = mv.end_s() + 0.5;
            }
            let r = mv.sample(t);
            let meas = AxisMeasurement {
                position_rad: plant.position_measured_rad(),
                velocity_radps: plant.velocity_estimate_radps(),
                command_applied: plant.command_applied(),
                true_friction_nm: None,
            };
            let out = ctrl.step(&meas, &r, DT);
            if let Some(c) = mon.sample(
                r.velocity_radps,
                r.accel_radps2,
                meas.velocity_radps,
                out.command,
                DT,
            ) {
                changes.push((t, c));
            }
            plant.step(out.command, DT);
        }
        (changes, mon)
    }

    #[test]
    fn a_clean_run_learns_its_baseline_and_stays_normal() {
        let (changes, mon) = run(None, 240.0);
        let base = mon.baseline().expect("a baseline");
        let (levels, drift) = mon.levels();
        eprintln!("baseline {base:?}\nlevels {levels:?} drift {drift:?}\nchanges {changes:?}");
        assert_eq!(changes.len(), 1, "{changes:?}");
        assert_eq!(changes[0].1.to, Condition::Normal);
        // One cruise speed, 2 rad/s: the preset's Fc 0.30 N m and (sigma2 0.02 + the plant's
        // damping 0.005 N m s/rad) x 2 rad/s = 0.35 N m.
        assert!((base.sliding_nm - 0.35).abs() < 0.01, "{base:?}");
        assert!(drift.abs() < 2.0, "{drift:?}");
        assert_eq!(mon.condition(), Condition::Normal);
    }

    #[test]
    fn a_friction_drift_of_60_percent_trips_the_warning_then_the_alarm() {
        // +60 % of Fc and Fs ramped over 120 s from t = 60 s (after the baseline).
        let drift = FrictionDrift {
            start_s: 60.0,
            ramp_s: 120.0,
            factor: 1.6,
        };
        let (changes, mon) = run(Some(drift), 240.0);
        eprintln!("changes {changes:#?}\nlevels {:?}", mon.levels());
        let at = |c: Condition| changes.iter().find(|(_, ch)| ch.to == c).map(|(t, _)| *t);
        let warn = at(Condition::Warning).expect("a warning");
        let alarm = at(Condition::Alarm).expect("an alarm");
        // Fc 0.30 of the 0.35 N m grows 60 %: the sliding level crosses +25 % when Fc has grown
        // 29 %, at 60 + 120 * 29/60 = 118 s, and +50 % at 60 + 120 * 58/60 = 177 s; the window
        // holds 20 s of steady sliding, about 30 s of the run, so the monitor sees each up to a
        // window late.
        assert!(warn > 118.0 && warn < 160.0, "warning at {warn} s");
        assert!(alarm > 177.0 && alarm < 225.0, "alarm at {alarm} s");
        assert_eq!(mon.condition(), Condition::Alarm);
    }

    #[test]
    fn a_level_near_a_threshold_does_not_chatter() {
        let cfg = MonitorConfig {
            window_s: 1.0,
            learn_s: 1.0,
            ..MonitorConfig::default()
        };
        let mut m = FrictionMonitor::with_baseline(
            cfg,
            FrictionLevels {
                sliding_nm: 1.0,
                viscous_nm_s_rad: 0.0,
            },
        );
        let mut changes = Vec::new();
        // Torque alternating around +25 % (1.23 / 1.27 N m, one window each).
        for k in 0..20_000 {
            let torque = if (k / 1000) % 2 == 0 { 1.27 } else { 1.23 };
            if let Some(c) = m.sample(1.0, 0.0, 1.0, torque, DT) {
                changes.push(c.to);
            }
        }
        assert_eq!(changes, [Condition::Warning], "{changes:?}");
        // Well below: it clears.
        for _ in 0..2000 {
            m.sample(1.0, 0.0, 1.0, 1.05, DT);
        }
        assert_eq!(m.condition(), Condition::Normal);
        // Far less torque than the baseline (a broken belt): an alarm too.
        for _ in 0..2000 {
            m.sample(-1.0, 0.0, -1.0, -0.4, DT);
        }
        assert_eq!(m.condition(), Condition::Alarm, "{:?}", m.levels());
        // Non-finite input is ignored.
        assert_eq!(m.sample(f64::NAN, 0.0, 1.0, 1.0, DT), None);
        // Relearnt (after a repair): the new level is the baseline, judged normal.
        m.relearn();
        assert_eq!((m.condition(), m.baseline()), (Condition::Learning, None));
        let mut changes = Vec::new();
        for _ in 0..3000 {
            changes.extend(m.sample(-1.0, 0.0, -1.0, -0.4, DT).map(|c| c.to));
        }
        assert_eq!(changes, [Condition::Normal]);
        assert!((m.baseline().unwrap().sliding_nm - 0.4).abs() < 1e-9);
    }
}
