//! `sonotree plot`: the figures of seed 002 (Fig. 5 and 6) from run reports:
//! tracking error against distance from the start, and contact force against
//! time, one line per report.

use std::path::Path;

use plotters::prelude::*;
use serde_json::Value as Json;

const COLORS: [RGBColor; 6] = [
    RGBColor(200, 30, 30),
    RGBColor(30, 80, 200),
    RGBColor(20, 150, 60),
    RGBColor(160, 60, 170),
    RGBColor(230, 130, 0),
    RGBColor(60, 60, 60),
];

struct Run {
    label: String,
    tracking: Vec<(f64, f64)>,
    force: Vec<(f64, f64)>,
}

fn points(v: &Json, x: usize, y: usize) -> Vec<(f64, f64)> {
    v.as_array()
        .map(|a| a.iter().filter_map(|p| Some((p.get(x)?.as_f64()?, p.get(y)?.as_f64()?))).collect())
        .unwrap_or_default()
}

fn read(path: &Path) -> Result<Run, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let r: Json = serde_json::from_str(&text).map_err(|e| format!("{}: not a run report: {e}", path.display()))?;
    let tracker = r["params"]["tracker"].as_str().unwrap_or("");
    let scenario = r["scenario"].as_str().unwrap_or("");
    let label = [tracker, scenario].iter().filter(|s| !s.is_empty()).cloned().collect::<Vec<_>>().join(", ");
    Ok(Run {
        label: if label.is_empty() { path.display().to_string() } else { label },
        tracking: points(&r["series"]["tracking_error"], 0, 1),
        force: points(&r["series"]["contact_force"], 0, 1),
    })
}

fn bounds(v: impl Iterator<Item = (f64, f64)>) -> ((f64, f64), (f64, f64)) {
    v.fold(((f64::MAX, f64::MIN), (f64::MAX, f64::MIN)), |((x0, x1), (y0, y1)), (x, y)| {
        ((x0.min(x), x1.max(x)), (y0.min(y), y1.max(y)))
    })
}

/// Draw the reports into an SVG file.
pub fn plot(reports: &[std::path::PathBuf], out: &Path) -> Result<(), String> {
    let runs: Vec<Run> = reports.iter().map(|p| read(p)).collect::<Result<_, _>>()?;
    if runs.iter().all(|r| r.tracking.is_empty() && r.force.is_empty()) {
        return Err("the reports hold no tracking or force series (were they runs of a scanning procedure?)".into());
    }
    let root = SVGBackend::new(out, (1200, 480)).into_drawing_area();
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (left, right) = root.split_horizontally(600);
    let ((x0, x1), (_, y1)) = bounds(runs.iter().flat_map(|r| r.tracking.iter().copied()));
    if x1 > x0 {
        let mut c = ChartBuilder::on(&left)
            .caption("Tracking error along the scan", ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(x0..x1, 0.0..(y1 * 1.1).max(1.0))
            .map_err(e)?;
        c.configure_mesh().x_desc("distance from start [mm]").y_desc("tracking error [mm]").draw().map_err(e)?;
        for (i, r) in runs.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            c.draw_series(LineSeries::new(r.tracking.iter().copied(), color.stroke_width(1)))
                .map_err(e)?
                .label(r.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
        c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(e)?;
    }
    let ((x0, x1), (y0, y1)) = bounds(runs.iter().flat_map(|r| r.force.iter().copied()));
    if x1 > x0 {
        let mut c = ChartBuilder::on(&right)
            .caption("Contact force (measured)", ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(x0..x1, (y0.min(0.0))..(y1 * 1.1).max(1.0))
            .map_err(e)?;
        c.configure_mesh().x_desc("time [s]").y_desc("force [N]").draw().map_err(e)?;
        for (i, r) in runs.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            c.draw_series(LineSeries::new(r.force.iter().copied(), color.stroke_width(1)))
                .map_err(e)?
                .label(r.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
        c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(e)?;
    }
    root.present().map_err(e)
}
