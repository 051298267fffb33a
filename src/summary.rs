//! `sonotree summarize`: a markdown table of run reports grouped by a
//! parameter (e.g. the tracker), with mean +- standard deviation across runs
//! and the outcomes, for studies such as seed 002's seven volunteers.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde_json::Value as Json;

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
            let v: Vec<f64> = runs.iter().filter_map(|r| r["metrics"][m.as_str()].as_f64()).collect();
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
