//! PNG figures of a scenario, drawn generically from its [`Panel`]s: each panel overlays the
//! named channels of every run (colour per controller) and the shared channels of the first run
//! (black). Text uses DejaVu Sans compiled into the binary (plotters' `ab_glyph` backend), so no
//! system font or font library is needed.

use anyhow::anyhow;
use control::scenario::{Panel, ScenarioDef, ScenarioRun};
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The embedded font is a valid TTF; failing here would be a build defect.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

const PANEL_HEIGHT: u32 = 320;
const WIDTH: u32 = 1400;

/// Draws the scenario's figure into `path` (PNG).
pub fn draw(def: &ScenarioDef, runs: &[ScenarioRun], path: &Path) -> anyhow::Result<()> {
    register_font();
    let n = def.panels.len().max(1) as u32;
    let root = BitMapBackend::new(path, (WIDTH, PANEL_HEIGHT * n + 40)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let (title, body) = root.split_vertically(40);
    title
        .titled(
            &format!("{}: {}", def.name, def.description),
            ("sans-serif", 20),
        )
        .map_err(|e| anyhow!("{e}"))?;
    let areas = body.split_evenly((n as usize, 1));
    for (panel, area) in def.panels.iter().zip(areas) {
        draw_panel(panel, runs, &area)?;
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

struct Series<'a> {
    label: String,
    colour: RGBColor,
    t: &'a [f64],
    y: &'a [f64],
}

fn draw_panel(
    panel: &Panel,
    runs: &[ScenarioRun],
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
) -> anyhow::Result<()> {
    let mut series = Vec::new();
    if let Some(first) = runs.first() {
        for ch in panel.shared_channels {
            if let Some(y) = first.trace.channel(ch) {
                series.push(Series {
                    label: (*ch).to_string(),
                    colour: BLACK,
                    t: &first.trace.t,
                    y,
                });
            }
        }
    }
    for (i, r) in runs.iter().enumerate() {
        let base = COLOURS[i % COLOURS.len()];
        for (j, ch) in panel.channels.iter().enumerate() {
            if let Some(y) = r.trace.channel(ch) {
                // further channels of the same run: the run's colour, lightened
                let colour = if j == 0 { base } else { lighten(base, 0.45) };
                let label = if panel.channels.len() == 1 {
                    r.controller.clone()
                } else {
                    format!("{} {}", r.controller, ch)
                };
                series.push(Series {
                    label,
                    colour,
                    t: &r.trace.t,
                    y,
                });
            }
        }
    }
    let (mut t0, mut t1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for s in &series {
        for (&t, &y) in s.t.iter().zip(s.y) {
            if t.is_finite() && y.is_finite() {
                t0 = t0.min(t);
                t1 = t1.max(t);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if t0 >= t1 {
        (t0, t1) = (0.0, 1.0);
    }
    if y0 > y1 {
        (y0, y1) = (-1.0, 1.0);
    }
    let pad = ((y1 - y0) * 0.05).max(1e-12);
    let mut chart = ChartBuilder::on(area)
        .caption(panel.title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(80)
        .build_cartesian_2d(t0..t1, (y0 - pad)..(y1 + pad))
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(panel.y_label)
        .y_label_formatter(&|v| {
            if v.abs() < 1e-12 {
                "0".to_string()
            } else {
                format!("{v:.2e}")
            }
        })
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for s in &series {
        let colour = s.colour;
        chart
            .draw_series(LineSeries::new(
                s.t.iter().zip(s.y).map(|(&t, &y)| (t, y)),
                colour.stroke_width(1),
            ))
            .map_err(|e| anyhow!("{e}"))?
            .label(s.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

fn lighten(c: RGBColor, f: f64) -> RGBColor {
    let l = |x: u8| (f64::from(x) + (255.0 - f64::from(x)) * f) as u8;
    RGBColor(l(c.0), l(c.1), l(c.2))
}
