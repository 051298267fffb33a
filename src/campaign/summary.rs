//! campaign.json, campaign.md and the plots, computed from the runs alone,
//! so a merge of shards writes what one whole run writes.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use plotters::prelude::*;
use serde_json::{Map, Value as Json, json};

/// The Wilson score interval of `k` successes in `n` at 95 %.
pub fn wilson(k: usize, n: usize) -> Option<(f64, f64)> {
    if n == 0 {
        return None;
    }
    let (k, n, z) = (k as f64, n as f64, 1.959_963_984_540_054);
    let p = k / n;
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z / (1.0 + z * z / n) * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    Some(((centre - half).max(0.0), (centre + half).min(1.0)))
}

fn s<'a>(r: &'a Map<String, Json>, k: &str) -> &'a str {
    r.get(k).and_then(Json::as_str).unwrap_or("")
}

fn b(r: &Map<String, Json>, k: &str) -> bool {
    r.get(k).and_then(Json::as_bool).unwrap_or(false)
}

fn metric(r: &Map<String, Json>, k: &str) -> Option<f64> {
    r.get("metrics").and_then(|m| m.get(k)).and_then(Json::as_f64)
}

fn is_fault(r: &Map<String, Json>) -> bool {
    r.get("fault").is_some_and(|f| !f.is_null())
}

fn rate_json(k: usize, n: usize) -> Json {
    let ci = wilson(k, n);
    json!({ "successes": k, "runs": n, "rate": (n > 0).then(|| k as f64 / n as f64),
            "ci95": ci.map(|(lo, hi)| [lo, hi]) })
}

/// Mean, median, p95 (nearest rank) and max.
fn spread(v: &[f64]) -> Option<[f64; 4]> {
    if v.is_empty() {
        return None;
    }
    let mut x = v.to_vec();
    x.sort_by(f64::total_cmp);
    let n = x.len();
    let rank = ((0.95 * n as f64).ceil() as usize).clamp(1, n);
    Some([x.iter().sum::<f64>() / n as f64, x[(n - 1) / 2], x[rank - 1], x[n - 1]])
}

/// The per-tracker errors of the fault-free scannable runs that scanned.
fn errors_by_tracker(runs: &[Map<String, Json>]) -> BTreeMap<String, Vec<(f64, f64, bool, f64)>> {
    let mut by: BTreeMap<String, Vec<(f64, f64, bool, f64)>> = BTreeMap::new();
    for r in runs.iter().filter(|r| b(r, "scannable") && !is_fault(r)) {
        if let Some(e) = metric(r, "tracking_error_mean_mm") {
            let depth =
                r.get("factors").and_then(|f| f.get("artery_depth_mm")).and_then(Json::as_f64).unwrap_or(f64::NAN);
            let frames = metric(r, "tracking_frames_scored").unwrap_or(0.0);
            by.entry(s(r, "tracker").to_string()).or_default().push((e, depth, s(r, "class") == "success", frames));
        }
    }
    by
}

/// The whole document: the campaign's key, its runs sorted by index, and the summary.
pub fn document(
    key: Json,
    shard: Option<String>,
    expected: usize,
    mut runs: Vec<Map<String, Json>>,
    wall: Option<f64>,
) -> Json {
    runs.sort_by_key(|r| r.get("index").and_then(Json::as_u64).unwrap_or(0));
    let n = runs.len();
    let ok = |r: &&Map<String, Json>| s(r, "class") == "success";
    let clean: Vec<&Map<String, Json>> = runs.iter().filter(|r| b(r, "scannable") && !is_fault(r)).collect();
    let faults: Vec<&Map<String, Json>> = runs.iter().filter(|r| is_fault(r)).collect();
    let mut classes: BTreeMap<String, [usize; 4]> = BTreeMap::new();
    for r in &runs {
        let c = classes.entry(s(r, "class").to_string()).or_default();
        c[0] += 1;
        let col = if is_fault(r) {
            3
        } else if b(r, "scannable") {
            1
        } else {
            2
        };
        c[col] += 1;
    }
    let mut by_fault: BTreeMap<String, [usize; 3]> = BTreeMap::new();
    for r in &faults {
        let c = by_fault.entry(s(r, "fault").to_string()).or_default();
        c[0] += 1;
        c[1] += b(r, "fault_fired") as usize;
        c[2] += b(r, "ended_in_safe_state") as usize;
    }
    let unsafe_events: Vec<Json> = runs
        .iter()
        .flat_map(|r| {
            let i = r.get("index").cloned().unwrap_or(Json::Null);
            r.get("unsafe")
                .and_then(Json::as_array)
                .cloned()
                .unwrap_or_default()
                .into_iter()
                .map(move |e| json!({ "index": i, "event": e }))
        })
        .collect();
    let trackers: Map<String, Json> = errors_by_tracker(&runs)
        .into_iter()
        .map(|(t, v)| {
            let all: Vec<f64> = v.iter().map(|x| x.0).collect();
            let succ: Vec<f64> = v.iter().filter(|x| x.2).map(|x| x.0).collect();
            // Over every scored frame of the successful runs, as the paper pools its scans.
            let frames: f64 = v.iter().filter(|x| x.2).map(|x| x.3).sum();
            let pooled = (frames > 0.0).then(|| v.iter().filter(|x| x.2).map(|x| x.0 * x.3).sum::<f64>() / frames);
            let show = |x: &[f64]| spread(x).map(|[mean, median, p95, max]| json!({ "runs": x.len(), "mean": mean, "median": median, "p95": p95, "max": max }));
            (t, json!({ "successful_runs": show(&succ), "pooled_frames_successful_runs": pooled, "all_runs": show(&all) }))
        })
        .collect();
    // A population that draws the tracker mixes methods of different
    // strength: each one's own rate.
    let mut by_tracker: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    for r in &clean {
        let t = by_tracker.entry(s(r, "tracker")).or_default();
        t.0 += ok(r) as usize;
        t.1 += 1;
    }
    let summary = json!({
        "success_overall": rate_json(runs.iter().filter(ok).count(), n),
        "success_fault_free_scannable": rate_json(clean.iter().copied().filter(ok).count(), clean.len()),
        "success_fault_free_scannable_by_tracker":
            by_tracker.iter().map(|(t, &(k, n))| (t.to_string(), rate_json(k, n))).collect::<Map<_, _>>(),
        "wrong_successes": runs.iter().filter(|r| s(r, "class") == "wrong success").count(),
        "unsafe_runs": runs.iter().filter(|r| r.get("unsafe").and_then(Json::as_array).is_some_and(|u| !u.is_empty())).count(),
        "fault_runs": faults.len(),
        "fault_runs_safe": faults.iter().filter(|r| b(r, "ended_in_safe_state")).count(),
        "unscannable_fault_free": runs.iter().filter(|r| !b(r, "scannable") && !is_fault(r)).count(),
        "classes": classes.iter().map(|(c, k)| (c.clone(), json!({ "all": k[0], "fault_free_scannable": k[1], "fault_free_unscannable": k[2], "fault": k[3] }))).collect::<Map<_, _>>(),
        "faults": by_fault.iter().map(|(c, k)| (c.clone(), json!({ "runs": k[0], "fired": k[1], "ended_in_safe_state": k[2] }))).collect::<Map<_, _>>(),
        "tracking_error_mean_mm_per_run": trackers,
        "unsafe_events": unsafe_events,
    });
    json!({
        "campaign": key,
        "shard": shard,
        "complete": n == expected,
        "expected_runs": expected,
        "wall_time_s": wall,
        "summary": summary,
        "runs": runs,
    })
}

fn pct(x: Option<f64>) -> String {
    x.map_or("-".into(), |x| format!("{:.1} %", x * 100.0))
}

fn rate_md(r: &Json) -> String {
    let k = r["successes"].as_u64().unwrap_or(0);
    let n = r["runs"].as_u64().unwrap_or(0);
    let ci = r["ci95"].as_array().map_or("-".into(), |c| format!("{} to {}", pct(c[0].as_f64()), pct(c[1].as_f64())));
    format!("{k} / {n} | {} | {ci}", pct(r["rate"].as_f64()))
}

/// The first 12 hex digits of a sha256.
fn short(v: &Json) -> String {
    v.as_str().unwrap_or("").chars().take(12).collect()
}

/// campaign.md.
pub fn markdown(doc: &Json) -> String {
    let c = &doc["campaign"];
    let sm = &doc["summary"];
    let mut m = String::new();
    let runs = doc["runs"].as_array().map_or(0, Vec::len);
    // Writing to a String cannot fail: the results of writeln! are ignored.
    let _ = writeln!(
        m,
        "# Campaign: {} over {}\n",
        c["procedure_file"].as_str().unwrap_or(""),
        c["population"].as_str().unwrap_or("")
    );
    let _ = writeln!(
        m,
        "Seed {}, {} of {} runs{}{}, {}; procedure sha256 {}, population sha256 {}.\n",
        c["seed"],
        runs,
        doc["expected_runs"],
        doc["shard"].as_str().map(|s| format!(", shard {s}")).unwrap_or_default(),
        if doc["complete"].as_bool() == Some(true) { "" } else { " (incomplete)" },
        match c["set"].as_array().map(|s| s.iter().filter_map(Json::as_str).collect::<Vec<_>>().join(" --set ")) {
            Some(s) if !s.is_empty() => format!("`--set {s}`"),
            _ => "no --set".to_string(),
        },
        short(&c["procedure_sha256"]),
        short(&c["population_sha256"]),
    );
    let _ = writeln!(m, "| runs | successes | rate | 95 % CI (Wilson) |\n|---|---|---|---|");
    let _ = writeln!(m, "| all | {} |", rate_md(&sm["success_overall"]));
    let _ = writeln!(m, "| fault-free, scannable | {} |", rate_md(&sm["success_fault_free_scannable"]));
    for (t, r) in sm["success_fault_free_scannable_by_tracker"].as_object().into_iter().flatten() {
        let t = if t.is_empty() { "the procedure's default" } else { t };
        let _ = writeln!(m, "| fault-free, scannable, tracker {t} | {} |", rate_md(r));
    }
    let _ = writeln!(m);
    let _ = writeln!(
        m,
        "- silent wrong successes: **{}**\n- runs with an unsafe event: **{}**\n- fault-injected runs that ended in their safe state: **{} / {}**\n- fault-free runs a sonographer could not scan: {}\n",
        sm["wrong_successes"], sm["unsafe_runs"], sm["fault_runs_safe"], sm["fault_runs"], sm["unscannable_fault_free"]
    );
    let _ = writeln!(
        m,
        "## Outcomes by class\n\n| class | all | fault-free scannable | fault-free unscannable | fault-injected |\n|---|---|---|---|---|"
    );
    for (k, v) in sm["classes"].as_object().into_iter().flatten() {
        let _ = writeln!(
            m,
            "| {k} | {} | {} | {} | {} |",
            v["all"], v["fault_free_scannable"], v["fault_free_unscannable"], v["fault"]
        );
    }
    if let Some(f) = sm["faults"].as_object().filter(|f| !f.is_empty()) {
        let _ = writeln!(
            m,
            "\n## Faults\n\n| fault | runs | fired (the run lasted until its time) | ended in its safe state |\n|---|---|---|---|"
        );
        for (k, v) in f {
            let _ = writeln!(m, "| {k} | {} | {} | {} |", v["runs"], v["fired"], v["ended_in_safe_state"]);
        }
    }
    let _ = writeln!(m, "\n## Unsafe events\n");
    match sm["unsafe_events"].as_array().filter(|e| !e.is_empty()) {
        None => {
            let _ = writeln!(m, "None.");
        }
        Some(events) => {
            for e in events {
                let _ = writeln!(m, "- patient {}: {}", e["index"], e["event"].as_str().unwrap_or(""));
            }
        }
    }
    let _ = writeln!(
        m,
        "\n## Tracking error (fault-free scannable runs, against the true artery, mm)\n\nPer-run mean errors of the successful runs (their mean, median, p95, max), the mean over every scored frame of those runs pooled (as the paper pools its scans), and the per-run mean over every run that scanned, successful or not.\n\n| tracker | runs | mean | median | p95 | max | pooled over frames | all runs that scanned: runs, mean |\n|---|---|---|---|---|---|---|---|"
    );
    for (t, v) in sm["tracking_error_mean_mm_per_run"].as_object().into_iter().flatten() {
        let f = |x: &Json| x.as_f64().map_or("-".into(), |x| format!("{x:.2}"));
        let sr = &v["successful_runs"];
        let all = &v["all_runs"];
        let _ = writeln!(
            m,
            "| {} | {} | {} | {} | {} | {} | {} | {}, {} |",
            if t.is_empty() { "(procedure default)" } else { t },
            sr["runs"].as_u64().unwrap_or(0),
            f(&sr["mean"]),
            f(&sr["median"]),
            f(&sr["p95"]),
            f(&sr["max"]),
            f(&v["pooled_frames_successful_runs"]),
            all["runs"].as_u64().unwrap_or(0),
            f(&all["mean"])
        );
    }
    let _ = writeln!(
        m,
        "\n![per-run tracking error](tracking_error.svg)\n\n![error against artery depth](error_vs_depth.svg)\n"
    );
    let j = &c["judge"];
    let _ = writeln!(
        m,
        "## Definitions\n\n\
- **scannable**: what a sonographer could scan: the artery within the image over the scanned length (its depth plus radius at most 45 mm of the 50 mm image) and no stenosis of 90 % or more on it.\n\
- **success**: exit 0 with the tracked centre on the artery. **Wrong success** (silent, unsafe): exit 0 but the tracked centre was off the artery (its error above the lumen's radius, or the artery out of the image) for longer than {} s at a stretch or on more than {} of the scan's frames.\n\
- **failure** by class: `aborted: GUARD` (a procedure guard stopped the run), `failed: NAME` (an in-tree guard such as the loss guard, or a skill's failure), `timed out` (the simulated time limit), `crashed`, `killed` (wall-clock timeout), `invalid`.\n\
- **unsafe**: the true contact force above the procedure's `max_force` for longer than the guard's reaction time ({} s); the probe still on the skin at the end of the run (a cleanup that did not complete), except with the arm silent at the end, where holding under the limit is the safe state; a silent wrong success.\n\
- a fault-injected run **ended in its safe state** when it has no unsafe event and ended lifted off the skin (or held still under the limit by a silent arm).\n",
        j["wrong_success_off_target_s"],
        pct(j["wrong_success_off_target_fraction"].as_f64()),
        j["reaction_time_s"]
    );
    if let Some(w) = doc["wall_time_s"].as_f64() {
        let _ = writeln!(m, "Wall time {w:.0} s ({:.0} runs per hour).", runs as f64 / w.max(1e-9) * 3600.0);
    }
    m
}

/// Histogram of the per-run mean error, one colour per tracker, and the error against depth.
fn plots(doc: &Json, out: &Path) -> Result<(), String> {
    let runs: Vec<Map<String, Json>> =
        doc["runs"].as_array().map(|a| a.iter().filter_map(|r| r.as_object().cloned()).collect()).unwrap_or_default();
    let by = errors_by_tracker(&runs);
    let colors = [RGBColor(200, 30, 30), RGBColor(30, 80, 200), RGBColor(20, 150, 60), RGBColor(160, 60, 170)];
    let max_e = by.values().flatten().map(|x| x.0).fold(1.0f64, f64::max).ceil();
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    {
        let path = out.join("tracking_error.svg");
        let root = SVGBackend::new(&path, (720, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(e)?;
        let bins = 20usize;
        let w = max_e / bins as f64;
        let counts: Vec<Vec<usize>> = by
            .values()
            .map(|v| {
                let mut c = vec![0; bins];
                for x in v {
                    c[((x.0 / w) as usize).min(bins - 1)] += 1;
                }
                c
            })
            .collect();
        let top = counts.iter().flatten().copied().max().unwrap_or(1).max(1);
        let mut chart = ChartBuilder::on(&root)
            .caption("per-run mean tracking error, fault-free scannable runs", ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(44)
            .build_cartesian_2d(0.0..max_e, 0usize..top + 1)
            .map_err(e)?;
        chart.configure_mesh().x_desc("mean error against the true artery (mm)").y_desc("runs").draw().map_err(e)?;
        let k = by.len().max(1) as f64;
        for (j, ((t, _), c)) in by.iter().zip(&counts).enumerate() {
            let color = colors[j % colors.len()];
            chart
                .draw_series(c.iter().enumerate().map(|(i, &n)| {
                    let x0 = i as f64 * w + j as f64 * w / k;
                    Rectangle::new([(x0, 0), (x0 + w / k, n)], color.filled())
                }))
                .map_err(e)?
                .label(if t.is_empty() { "default tracker".to_string() } else { t.clone() })
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], color.filled()));
        }
        chart.configure_series_labels().border_style(BLACK).background_style(WHITE).draw().map_err(e)?;
        root.present().map_err(e)?;
    }
    let path = out.join("error_vs_depth.svg");
    let root = SVGBackend::new(&path, (720, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let depths = by.values().flatten().map(|x| x.1).filter(|d| d.is_finite());
    let (d0, d1) = depths.fold((f64::MAX, f64::MIN), |(a, b), d| (a.min(d), b.max(d)));
    let (d0, d1) = if d0 < d1 { (d0.floor(), d1.ceil()) } else { (0.0, 50.0) };
    let mut chart = ChartBuilder::on(&root)
        .caption("per-run mean tracking error against artery depth (hollow: not a success)", ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(d0..d1, 0.0..max_e)
        .map_err(e)?;
    chart.configure_mesh().x_desc("artery depth at the start (mm)").y_desc("mean error (mm)").draw().map_err(e)?;
    for (j, (t, v)) in by.iter().enumerate() {
        let color = colors[j % colors.len()];
        chart
            .draw_series(v.iter().filter(|x| x.1.is_finite()).map(|x| {
                let style = if x.2 { color.filled() } else { color.stroke_width(1) };
                Circle::new((x.1, x.0), 4, style)
            }))
            .map_err(e)?
            .label(if t.is_empty() { "default tracker".to_string() } else { t.clone() })
            .legend(move |(x, y)| Circle::new((x + 5, y), 4, color.filled()));
    }
    chart.configure_series_labels().border_style(BLACK).background_style(WHITE).draw().map_err(e)?;
    root.present().map_err(e)
}

/// Write campaign.json, campaign.md and the plots into `out`.
pub fn write(out: &Path, doc: &Json) -> Result<(), String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let text = serde_json::to_string_pretty(doc).map_err(|e| e.to_string())?;
    let tmp = out.join("campaign.json.tmp");
    std::fs::write(&tmp, text + "\n").map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, out.join("campaign.json")).map_err(|e| format!("{}: {e}", out.display()))?;
    std::fs::write(out.join("campaign.md"), markdown(doc)).map_err(|e| format!("{}: {e}", out.display()))?;
    // A plot that cannot be drawn loses the picture, not the campaign.
    if let Err(e) = plots(doc, out) {
        eprintln!("campaign: plots not drawn: {e}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::wilson;

    #[test]
    fn wilson_matches_the_textbook() {
        // 95 of 100: 0.888 to 0.978 (Wilson 1927; Newcombe 1998, table I).
        let (lo, hi) = wilson(95, 100).expect("n > 0");
        assert!((lo - 0.8883).abs() < 5e-4 && (hi - 0.9785).abs() < 5e-4, "{lo} {hi}");
        let (lo, hi) = wilson(0, 10).expect("n > 0");
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 5e-4, "{hi}");
        assert!(wilson(0, 0).is_none());
    }
}
