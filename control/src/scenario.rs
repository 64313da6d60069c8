//! Offline scenarios: the shared shape of a simulated run, so that every controller family (axis,
//! arm, process loop) reports through one runner, one JSON writer and one plotter.
//!
//! A [`ScenarioDef`] names a scenario and knows how to run it; running gives one [`ScenarioRun`]
//! per controller, each with its metrics (the JSON row) and its time series (for plots).

/// One metric value of a JSON row. `None` is written as `null` (for example a settling time
/// when the loop never settles).
pub type Metric = Option<f64>;

/// The result of one controller on one scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioRun {
    /// Scenario name, for example `reversal`.
    pub scenario: String,
    /// Controller name, for example `ii`.
    pub controller: String,
    /// The row's metrics in the order they are printed, for example `("rms", Some(6.2e-4))`.
    /// Names are the JSON keys; units are those the scenario documents.
    pub metrics: Vec<(&'static str, Metric)>,
    /// Sampled time series for plots. All channels share `trace.t`.
    pub trace: Trace,
}

impl ScenarioRun {
    /// The value of a metric by name (`None` if absent or null).
    pub fn metric(&self, name: &str) -> Metric {
        self.metrics
            .iter()
            .find(|(n, _)| *n == name)
            .and_then(|(_, v)| *v)
    }
}

/// Time series recorded during a run, decimated to what a plot needs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {
    /// Sample times [s].
    pub t: Vec<f64>,
    /// Named channels, each as long as `t`.
    pub channels: Vec<Channel>,
}

/// One recorded signal.
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    /// Channel name, for example `position_rad` or `torque_nm`.
    pub name: String,
    pub values: Vec<f64>,
}

impl Trace {
    /// The channel of that name, if recorded.
    pub fn channel(&self, name: &str) -> Option<&[f64]> {
        self.channels
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.values.as_slice())
    }

    /// Appends a sample of every channel (creating channels on first use, in order).
    pub fn push(&mut self, t: f64, values: &[(&str, f64)]) {
        if self.t.is_empty() {
            self.channels = values
                .iter()
                .map(|(n, _)| Channel {
                    name: (*n).to_string(),
                    values: Vec::new(),
                })
                .collect();
        }
        self.t.push(t);
        for (ch, (_, v)) in self.channels.iter_mut().zip(values) {
            ch.values.push(*v);
        }
    }
}

/// One panel of a scenario's figure: the named channels of every controller's run overlaid.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Panel title, for example `tracking error`.
    pub title: &'static str,
    /// Y axis label with unit, for example `e [rad]`.
    pub y_label: &'static str,
    /// Channels drawn for each controller's run.
    pub channels: &'static [&'static str],
    /// Channels drawn once (from the first run), for example the reference.
    pub shared_channels: &'static [&'static str],
}

/// A named scenario that can be run offline.
#[derive(Debug, Clone)]
pub struct ScenarioDef {
    pub name: &'static str,
    pub description: &'static str,
    /// Runs every controller of the scenario, deterministically.
    pub run: fn() -> Vec<ScenarioRun>,
    /// The figure to draw from the runs.
    pub panels: Vec<Panel>,
}
