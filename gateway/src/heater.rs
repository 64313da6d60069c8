//! A heater node (a sealing jaw behind a CiA 401-style analog I/O node) and its temperature
//! loop, run by the gateway at the heater's own period: the node sends its temperature (6401h
//! sub 1, 0.1 degC) every `period_cycles` SYNCs, and each sample steps the controller (the
//! fuzzy-neural self-tuning PID or the fixed SIMC PI) and sends the power (6411h sub 1, 0.01 %).
//!
//! Safe state: power 0 %. It is entered, with an alarm that latches until the PLC resets it
//! once the cause is gone, the moment the alarm latches (a status never shows an alarm with
//! power; the RPDO with 0 % follows at the next step, within one bus cycle), on
//! - over-temperature (a reading above `over_temperature_c`; for example a welded relay);
//! - a sensor fault: a reading outside `sensor_min_c..sensor_max_c` (a broken thermocouple
//!   reads over-range, 32767), or an EMCY 73xxh (sensor) from the node;
//! - heater open circuit: an EMCY 23xxh (output current) from the node;
//! - lost communication: the heartbeat or three periods of temperature samples missing;
//! - a failed boot or a reboot of the node.
//!
//! The PLC watchdog does not stop a heater: a jaw takes minutes to reheat, and a stopped line
//! with a hot jaw is the normal state. Shutdown (SIGTERM) switches it off.
use control::process::fuzzy_nn_pid::FuzzyNnPid;
use control::process::scenarios::fuzzy_config;
use control::process::simc_pid::{PiTuning, SimcPi};

use crate::image::{
    heater_alarm_bits as ha, heater_command_bits as hc, heater_status_bits as hs, HeaterCommand,
    HeaterStatus,
};
use crate::settings::{HeaterControllerKind, HeaterSettings};

/// Setpoint of the demo (a `sim` bus with no PLC) [degC].
pub const DEMO_SETPOINT_C: f64 = 160.0;
/// Hysteresis below `over_temperature_c` before the alarm may be reset [K].
pub const OVER_TEMPERATURE_HYSTERESIS_K: f64 = 5.0;
/// Periods without a temperature sample that raise the communication alarm.
pub const MISSING_PERIODS: u32 = 3;
/// Band of "at setpoint", as a fraction of the span from ambient to the setpoint.
pub const AT_SETPOINT_BAND: f64 = 0.02;

#[derive(Debug, Clone)]
enum Loop {
    Fuzzy(Box<FuzzyNnPid>),
    Pid(SimcPi),
}

/// The runtime of one heater.
#[derive(Debug)]
pub struct HeaterRuntime {
    cfg: HeaterSettings,
    kind: HeaterControllerKind,
    ctrl: Loop,
    demo: bool,
    plc_control: bool,
    online: bool,
    alarms: u16,
    emcy_code: u16,
    last_command: u16,
    last_reset_edges: u32,
    /// The last sample [degC], if it was valid.
    temperature_c: Option<f64>,
    raw: Option<i16>,
    fresh: bool,
    cycles_since_sample: u32,
    power_pct: f64,
    sent_power: Option<i16>,
    gains: [f64; 3],
    setpoint_c: f64,
    regulating: bool,
}

fn make_loop(cfg: &HeaterSettings, kind: HeaterControllerKind) -> Loop {
    match kind {
        HeaterControllerKind::FuzzyNnPid => {
            Loop::Fuzzy(Box::new(FuzzyNnPid::new(fuzzy_config(&cfg.model), 0.0)))
        }
        HeaterControllerKind::Pid => Loop::Pid(SimcPi::new(PiTuning::simc_tight(&cfg.model), 0.0)),
    }
}

impl HeaterRuntime {
    pub fn new(cfg: HeaterSettings, demo: bool) -> Self {
        Self {
            kind: cfg.controller,
            ctrl: make_loop(&cfg, cfg.controller),
            cfg,
            demo,
            plc_control: false,
            online: false,
            alarms: 0,
            emcy_code: 0,
            last_command: 0,
            last_reset_edges: 0,
            temperature_c: None,
            raw: None,
            fresh: false,
            cycles_since_sample: 0,
            power_pct: 0.0,
            sent_power: None,
            gains: [0.0; 3],
            setpoint_c: 0.0,
            regulating: false,
        }
    }

    pub fn settings(&self) -> &HeaterSettings {
        &self.cfg
    }

    /// The node came online or went offline.
    pub fn set_online(&mut self, online: bool) {
        self.online = online;
        self.cycles_since_sample = 0;
        self.sent_power = None;
    }

    /// Raises an alarm (bits of [`crate::image::heater_alarm_bits`]).
    pub fn raise(&mut self, alarm: u16) {
        self.latch(alarm);
    }

    /// Latches `alarm` and enters the safe state at once: the power commanded is 0 from this
    /// moment, so no status taken after it shows an alarm with power (the RPDO with 0 goes
    /// out at the next [`HeaterRuntime::step`], within one bus cycle). Alarms come from the
    /// node's frames (samples, EMCYs) and the engine's events between two steps, not only
    /// from a step.
    fn latch(&mut self, alarm: u16) {
        self.alarms |= alarm;
        self.stop_regulating(self.kind);
    }

    /// Power 0 and no setpoint; the next regulation starts with a fresh `kind` controller.
    fn stop_regulating(&mut self, kind: HeaterControllerKind) {
        if self.regulating || kind != self.kind {
            self.kind = kind;
            self.ctrl = make_loop(&self.cfg, kind);
        }
        self.regulating = false;
        self.power_pct = 0.0;
        self.setpoint_c = 0.0;
    }

    /// Holds (or lifts) the `UNSUPERVISED` alarm, which no alarm reset clears.
    pub fn inhibit(&mut self, on: bool) {
        if on {
            self.alarms |= ha::UNSUPERVISED;
        } else {
            self.alarms &= !ha::UNSUPERVISED;
        }
    }

    /// The active alarms.
    pub fn alarms(&self) -> u16 {
        self.alarms
    }

    /// An EMCY from the node: 73xxh is a sensor fault, 23xxh an output current fault (open
    /// circuit); 0000h (error reset) says the causes are gone.
    pub fn emcy(&mut self, code: u16) {
        self.emcy_code = code;
        match code >> 8 {
            0x73 => self.latch(ha::SENSOR_FAULT),
            0x23 => self.latch(ha::OPEN_CIRCUIT),
            _ => {}
        }
    }

    /// A temperature TPDO (6401h sub 1, 0.1 degC).
    pub fn sample(&mut self, raw: i16) {
        self.raw = Some(raw);
        self.fresh = true;
        self.cycles_since_sample = 0;
        let t = f64::from(raw) * 0.1;
        let broken = raw == i16::MAX || raw == i16::MIN;
        if broken || t < self.cfg.sensor_min_c || t > self.cfg.sensor_max_c {
            self.temperature_c = None;
            self.latch(ha::SENSOR_FAULT);
        } else {
            self.temperature_c = Some(t);
            if t > self.cfg.over_temperature_c {
                self.latch(ha::OVER_TEMPERATURE);
            }
        }
    }

    /// Which alarms' causes are gone now.
    fn cleared_causes(&self) -> u16 {
        let mut gone = 0;
        if let Some(t) = self.temperature_c {
            gone |= ha::COMMUNICATION;
            if self.emcy_code >> 8 != 0x73 {
                gone |= ha::SENSOR_FAULT;
            }
            if t < self.cfg.over_temperature_c - OVER_TEMPERATURE_HYSTERESIS_K {
                gone |= ha::OVER_TEMPERATURE;
            }
        }
        if self.emcy_code >> 8 != 0x23 {
            gone |= ha::OPEN_CIRCUIT;
        }
        if self.online {
            gone |= ha::BOOT_FAILED | ha::REBOOTED;
        } else {
            gone &= !ha::COMMUNICATION;
        }
        gone
    }

    /// Runs one bus cycle; returns the power to send (0.01 %) when an RPDO is due: after each
    /// sample, and at once when the output must drop to 0.
    pub fn step(&mut self, cmd: Option<&HeaterCommand>) -> Option<i16> {
        let (bits, setpoint, controller) = match cmd {
            Some(c) => {
                self.plc_control = true;
                (c.command, c.setpoint_c, c.controller)
            }
            None if self.demo => (hc::ENABLE, DEMO_SETPOINT_C, self.kind as u16),
            None => (0, 0.0, self.kind as u16),
        };
        let mut rising = bits & !self.last_command;
        self.last_command = bits;
        if let Some(c) = cmd {
            if c.reset_edges != self.last_reset_edges {
                rising |= hc::ALARM_RESET;
            }
            self.last_reset_edges = c.reset_edges;
        }
        if self.online {
            self.cycles_since_sample += 1;
            let limit = MISSING_PERIODS * u32::from(self.cfg.period_cycles) + 2;
            if self.cycles_since_sample > limit {
                self.temperature_c = None;
                self.latch(ha::COMMUNICATION);
            }
        }
        if rising & hc::ALARM_RESET != 0 {
            self.alarms &= !self.cleared_causes();
        }
        let fresh = std::mem::take(&mut self.fresh);
        let enabled = bits & hc::ENABLE != 0
            && self.alarms == 0
            && self.online
            && self.temperature_c.is_some();
        if !enabled {
            self.stop_regulating(if controller == 1 {
                HeaterControllerKind::Pid
            } else {
                HeaterControllerKind::FuzzyNnPid
            });
        } else if fresh {
            self.regulating = true;
            let sp = setpoint.clamp(0.0, self.cfg.setpoint_max_c);
            self.setpoint_c = sp;
            let t = self.temperature_c.expect("enabled needs a valid sample");
            let dt = self.cfg.plant_period_s;
            let (power, gains) = match &mut self.ctrl {
                Loop::Fuzzy(f) => {
                    let o = f.step(sp, t, dt);
                    (
                        o.power_pct,
                        [o.kp_pct_per_k, o.ki_pct_per_k_s, o.kd_pct_s_per_k],
                    )
                }
                Loop::Pid(p) => {
                    let o = p.step(sp, t, dt);
                    let k = p.tuning;
                    (o.power_pct, [k.kc_pct_per_k, k.ki_pct_per_k_s(), 0.0])
                }
            };
            self.power_pct = power.clamp(0.0, 100.0);
            self.gains = gains;
        }
        if !self.online {
            return None;
        }
        let out = (self.power_pct * 100.0).round() as i16;
        let due = fresh || (out == 0 && self.sent_power != Some(0));
        if due {
            self.sent_power = Some(out);
            Some(out)
        } else {
            None
        }
    }

    /// The heater's status for the process image.
    pub fn status(&self) -> HeaterStatus {
        let mut bits = 0;
        if self.regulating {
            bits |= hs::REGULATING;
            if let Some(t) = self.temperature_c {
                let span = (self.setpoint_c - self.cfg.model.ambient_c).abs().max(1.0);
                if (t - self.setpoint_c).abs() <= AT_SETPOINT_BAND * span {
                    bits |= hs::AT_SETPOINT;
                }
            }
        }
        if self.alarms != 0 {
            bits |= hs::ALARM;
        }
        if self.online {
            bits |= hs::BUS_OK;
        }
        if self.plc_control {
            bits |= hs::PLC_CONTROL;
        }
        HeaterStatus {
            status: bits,
            alarms: self.alarms,
            temperature_c: self
                .temperature_c
                .or(self.raw.map(|r| f64::from(r) * 0.1))
                .unwrap_or(0.0),
            power_pct: self.power_pct,
            kp: self.gains[0],
            ki: self.gains[1],
            kd: self.gains[2],
            setpoint_c: self.setpoint_c,
            emcy_code: self.emcy_code,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::Settings;

    fn heater(extra: &str) -> HeaterRuntime {
        let text = format!(
            r#"
[[bus]]
name = "seal"
kind = "sim"
[[bus.heater]]
name = "jaw"
node_id = 10
period_ms = 10
{extra}
"#
        );
        let s = Settings::from_toml_str(&text, "t.toml", Some(Default::default())).unwrap();
        let mut h = HeaterRuntime::new(s.buses[0].heaters[0].clone(), false);
        h.set_online(true);
        h
    }

    fn enable(setpoint_c: f64) -> HeaterCommand {
        HeaterCommand {
            command: hc::ENABLE,
            setpoint_c,
            ..Default::default()
        }
    }

    /// One sample period (10 cycles), the sample at its start; the power sent, if any.
    fn period(h: &mut HeaterRuntime, raw: i16, cmd: &HeaterCommand) -> Vec<i16> {
        h.sample(raw);
        (0..10).filter_map(|_| h.step(Some(cmd))).collect()
    }

    #[test]
    fn regulates_and_sends_power_once_per_sample() {
        let mut h = heater("");
        let sent = period(&mut h, 250, &enable(160.0));
        assert_eq!(sent.len(), 1, "one RPDO per sample: {sent:?}");
        assert_eq!(sent[0], 10_000, "135 K below the setpoint: full power");
        let st = h.status();
        assert!(st.status & hs::REGULATING != 0);
        assert!(st.kp > 0.0 && st.ki > 0.0, "gains shown: {st:?}");
        assert_eq!(st.setpoint_c, 160.0);
    }

    #[test]
    fn over_temperature_is_a_latched_safe_state() {
        let mut h = heater("over_temperature_c = 200.0\nsetpoint_max_c = 190.0");
        let cmd = enable(180.0);
        period(&mut h, 1700, &cmd);
        assert!(h.status().power_pct > 0.0);
        let sent = period(&mut h, 2010, &cmd); // 201.0 C: a welded relay
        assert_eq!(sent, vec![0], "power 0 at once");
        assert_eq!(h.alarms(), ha::OVER_TEMPERATURE);
        assert!(h.status().status & hs::ALARM != 0);
        // Still too hot (within the hysteresis): a reset does not clear it.
        let mut reset = cmd;
        reset.reset_edges += 1;
        period(&mut h, 1980, &reset);
        assert_eq!(h.alarms(), ha::OVER_TEMPERATURE);
        // Cooled down: the next reset clears it and regulation resumes.
        reset.reset_edges += 1;
        let sent = period(&mut h, 1800, &reset);
        assert_eq!(h.alarms(), 0);
        assert!(sent.iter().all(|p| *p >= 0) && h.status().status & hs::REGULATING != 0);
    }

    #[test]
    fn a_broken_sensor_reads_over_range_and_stops_the_heater() {
        let mut h = heater("");
        let cmd = enable(160.0);
        period(&mut h, 1000, &cmd);
        let sent = period(&mut h, i16::MAX, &cmd);
        assert_eq!(sent, vec![0]);
        assert_eq!(h.alarms(), ha::SENSOR_FAULT);
        // A reading outside the configured range is a sensor fault too.
        let mut h = heater("sensor_min_c = 0.0");
        period(&mut h, -50, &cmd);
        assert_eq!(h.alarms(), ha::SENSOR_FAULT);
        // A sensor EMCY from the node: the alarm stays until the node's error reset.
        let mut h = heater("");
        period(&mut h, 1000, &cmd);
        h.emcy(0x7300);
        assert_eq!(h.step(Some(&cmd)), Some(0));
        let mut reset = cmd;
        reset.reset_edges += 1;
        period(&mut h, 1000, &reset);
        assert_eq!(h.alarms(), ha::SENSOR_FAULT, "the node still reports it");
        h.emcy(0);
        reset.reset_edges += 1;
        period(&mut h, 1000, &reset);
        assert_eq!(h.alarms(), 0);
    }

    #[test]
    fn open_circuit_and_lost_samples_raise_their_alarms() {
        let mut h = heater("");
        let cmd = enable(160.0);
        period(&mut h, 1000, &cmd);
        h.emcy(0x2300);
        assert_eq!(h.step(Some(&cmd)), Some(0));
        assert_eq!(h.alarms(), ha::OPEN_CIRCUIT);
        let mut h = heater("");
        period(&mut h, 1000, &cmd);
        // No sample for more than three periods.
        for _ in 0..40 {
            h.step(Some(&cmd));
        }
        assert_eq!(h.alarms(), ha::COMMUNICATION);
        assert_eq!(h.status().power_pct, 0.0);
    }

    /// The engine feeds samples and EMCYs between two steps (a heater's TPDO is not waited
    /// for: it is often handled after the cycle's compute, just before the status is
    /// published): the status taken then must already show power 0 with the alarm.
    #[test]
    fn an_alarm_and_power_0_are_in_the_same_status() {
        let cmd = enable(160.0);
        let regulating = |h: &mut HeaterRuntime| {
            period(h, 1500, &cmd);
            let st = h.status();
            assert!(st.power_pct > 0.0 && st.status & hs::ALARM == 0, "{st:?}");
        };
        let mut h = heater("");
        regulating(&mut h);
        h.sample(i16::MAX); // a broken thermocouple, between two steps
        let st = h.status();
        assert_eq!(st.alarms, ha::SENSOR_FAULT);
        assert_eq!(
            (st.status & (hs::ALARM | hs::REGULATING), st.power_pct),
            (hs::ALARM, 0.0)
        );
        assert_eq!(h.step(Some(&cmd)), Some(0), "the 0 % RPDO at the next step");
        for (emcy, alarm) in [(0x7300, ha::SENSOR_FAULT), (0x2300, ha::OPEN_CIRCUIT)] {
            let mut h = heater("");
            regulating(&mut h);
            h.emcy(emcy);
            let st = h.status();
            assert_eq!(
                (st.alarms, st.power_pct),
                (alarm, 0.0),
                "EMCY {emcy:04X}h: {st:?}"
            );
        }
        let mut h = heater("over_temperature_c = 200.0\nsetpoint_max_c = 190.0");
        regulating(&mut h);
        h.sample(2010);
        let st = h.status();
        assert_eq!(
            (st.alarms, st.power_pct),
            (ha::OVER_TEMPERATURE, 0.0),
            "{st:?}"
        );
        let mut h = heater("");
        regulating(&mut h);
        h.raise(ha::COMMUNICATION); // the engine: heartbeat lost
        assert_eq!(h.status().power_pct, 0.0);
    }

    /// An alarm reset acts only on a heater in alarm: on a healthy, regulating one it changes
    /// nothing (not the power, not the controller's state).
    #[test]
    fn an_alarm_reset_of_a_healthy_heater_changes_nothing() {
        let (mut a, mut b) = (heater(""), heater(""));
        let cmd = enable(160.0);
        let mut reset = cmd;
        for k in 0..50 {
            let raw = 250 + 20 * k as i16;
            if k == 20 {
                reset.command |= hc::ALARM_RESET; // a rising edge
            }
            if k == 30 {
                reset.command = cmd.command;
                reset.reset_edges += 1; // an edge the cycle saw only as a count
            }
            assert_eq!(
                period(&mut a, raw, &cmd),
                period(&mut b, raw, &reset),
                "period {k}"
            );
            assert_eq!(a.status(), b.status(), "period {k}");
        }
        assert!(b.status().status & hs::REGULATING != 0);
    }

    #[test]
    fn disabled_means_zero_power_and_the_controller_choice_is_taken() {
        let mut h = heater("");
        let mut cmd = enable(160.0);
        cmd.command = 0;
        cmd.controller = 1;
        let sent = period(&mut h, 250, &cmd);
        assert_eq!(sent, vec![0]);
        cmd.command = hc::ENABLE;
        period(&mut h, 250, &cmd);
        let st = h.status();
        // The fixed PI: Kc 3.33 %/K, Ki = Kc / 16 s, no derivative.
        assert!((st.kp - 10.0 / 3.0).abs() < 1e-9, "{st:?}");
        assert_eq!(st.kd, 0.0);
    }
}
