//! `sonotree summarize`: a markdown table of run reports grouped by a
//! parameter (e.g. the tracker), with mean +- standard deviation across runs
//! and the outcomes, for studies such as seed 002's seven volunteers.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde_json::Value as Json;

/// A metric by name; `hepatic.path_error_fused_mean_mm` reaches into the
/// report's `hepatic` object. A yes/no metric (`hepatic.bifurcation_reached`)
/// counts as 1 or 0, so its mean is the share of runs.
fn metric(metrics: &Json, name: &str) -> Option<f64> {
    let v = match metrics.get(name) {
        Some(v) => v,
        None => name.split('.').try_fold(metrics, |v, k| v.get(k))?,
    };
    v.as_f64().or_else(|| v.as_bool().map(|b| if b { 1.0 } else { 0.0 }))
}

pub fn summarize(reports: &[PathBuf], by: &str, metrics: &[String]) -> Result<String, String> {
    let mut groups: BTreeMap<String, Vec<Json>> = BTreeMap::new();
    for p in reports {
        let text = std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
        let r: Json = serde_json::from_str(&text).map_err(|e| format!("{}: not a run report: {e}", p.display()))?;
        let key = r["params"][by].as_str().unwrap_or("(none)").to_string();
        groups.entry(key).or_default().push(r);
    }
    let mut out = format!("| {by} | runs | succeeded |");
    for m in metrics {
        out += &format!(" {m} |");
    }
    out += "\n|---|---|---|";
    out += &"---|".repeat(metrics.len());
    out += "\n";
    for (key, runs) in &groups {
        let ok = runs.iter().filter(|r| r["outcome"] == "success").count();
        out += &format!("| {key} | {} | {ok} |", runs.len());
        for m in metrics {
            let v: Vec<f64> = runs.iter().filter_map(|r| metric(&r["metrics"], m)).collect();
            if v.is_empty() {
                out += " - |";
                continue;
            }
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            out += &format!(" {mean:.2} +- {std:.2} |");
        }
        out += "\n";
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    #[test]
    fn nested_and_yes_no_metrics_are_summarized() {
        let m =
            json!({ "scan_time_s": 3.0, "hepatic": { "path_error_fused_mean_mm": 2.5, "bifurcation_reached": true } });
        assert_eq!(metric(&m, "scan_time_s"), Some(3.0));
        assert_eq!(metric(&m, "hepatic.path_error_fused_mean_mm"), Some(2.5));
        assert_eq!(metric(&m, "hepatic.bifurcation_reached"), Some(1.0));
        assert_eq!(metric(&m, "hepatic.missing"), None);
    }
}
