//! The run report (JSON) and the human-readable skill listing.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{Value as Json, json};
use sha2::{Digest, Sha256};
use sonotree_engine::event::{Event, EventKind};
use sonotree_engine::run::Outcome;
use sonotree_engine::skill::{Manifest, ParamKind};
use sonotree_engine::units::{Quantity, fmt_num};

#[derive(serde::Serialize)]
pub struct Report {
    pub procedure: String,
    pub procedure_file: String,
    pub procedure_sha256: String,
    pub scenario: Option<String>,
    pub seed: Option<u64>,
    #[serde(flatten)]
    pub outcome: Outcome,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub ticks: u64,
    pub period_s: f64,
    pub params: BTreeMap<String, String>,
    pub guard_events: Vec<Event>,
    pub events: Vec<Event>,
    /// Computed against the simulator's ground truth (src/metrics.rs).
    pub metrics: serde_json::Map<String, Json>,
    /// The samples behind the metrics, for `sonotree plot`.
    pub series: Json,
    /// Drivers in other processes (`--drivers ipc`): each device's messages
    /// and how many were rejected (empty, and left out, in-process).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub driver_messages: Vec<DriverMessages>,
}

/// What one device's driver sent over a run.
#[derive(serde::Serialize)]
pub struct DriverMessages {
    pub device: String,
    pub received: u64,
    pub rejected: u64,
    /// Rejected over the last `recent` messages: above half, the device is
    /// garbled and `drivers_alive` fails.
    pub recent_rejection_rate: f64,
    pub recent: u32,
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Write via a temporary file and rename, so a crash never leaves half a report.
pub fn write(path: &Path, r: &Report) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let text = serde_json::to_string_pretty(r).map_err(std::io::Error::other)?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text + "\n")?;
    std::fs::rename(&tmp, path)
}

pub fn describe_event(e: &Event) -> String {
    match &e.kind {
        EventKind::GuardViolation { guard, measured: Some(m), limit: Some(l), .. } => {
            format!("tick {} (t={:.3} s): guard {guard} violated: measured {m} against limit {l}", e.tick, e.t)
        }
        EventKind::GuardViolation { guard, .. } => {
            format!("tick {} (t={:.3} s): guard {guard} violated (see the log events of that tick)", e.tick, e.t)
        }
        k => format!("tick {} (t={:.3} s): {k:?}", e.tick, e.t),
    }
}

fn kind_json(k: &ParamKind) -> Json {
    match k {
        ParamKind::Quantity(d) => json!({
            "type": "quantity", "dimension": d.name(), "unit": d.preferred_unit(), "si_unit": d.si_unit()
        }),
        ParamKind::Count => json!({ "type": "count" }),
        ParamKind::Bool => json!({ "type": "bool" }),
        ParamKind::Choice(o) => json!({ "type": "choice", "options": o }),
        ParamKind::Text => json!({ "type": "text" }),
    }
}

fn show_si(k: &ParamKind, si: f64) -> String {
    match k {
        ParamKind::Quantity(d) => Quantity::new(si, *d).to_string(),
        _ => fmt_num(si),
    }
}

/// The machine-readable manifest of every skill.
pub fn manifest_json(ms: &[Manifest]) -> Json {
    let skills: Vec<Json> = ms
        .iter()
        .map(|m| {
            let params: Vec<Json> = m
                .params
                .iter()
                .map(|p| {
                    json!({
                        "name": p.name,
                        "doc": p.doc,
                        "kind": kind_json(&p.kind),
                        "default": p.default,
                        "required": p.required() && !m.builtin,
                        "range": p.range.map(|(lo, hi)| json!({
                            "min": show_si(&p.kind, lo), "max": show_si(&p.kind, hi), "min_si": lo, "max_si": hi
                        })),
                        "capped_by": p.capped_by,
                    })
                })
                .collect();
            let port = |ps: &[sonotree_engine::skill::PortSpec]| -> Vec<Json> {
                ps.iter().map(|p| json!({ "name": p.name, "type": p.ty.to_string(), "doc": p.doc })).collect()
            };
            json!({
                "name": m.name,
                "doc": m.doc,
                "builtin": m.builtin,
                "condition": m.condition,
                "params": params,
                "reads": port(&m.reads),
                "writes": port(&m.writes),
                "needs": m.needs,
                "moves_in_contact": m.hazards.contains(&sonotree_engine::skill::Hazard::MovesInContact),
                "advances_catheter": m.hazards.contains(&sonotree_engine::skill::Hazard::AdvancesCatheter),
                "guards_against": m.covers,
            })
        })
        .collect();
    json!({ "sonotree": env!("CARGO_PKG_VERSION"), "skills": skills })
}

/// `sonotree skills` without --json.
pub fn manifest_text(ms: &[Manifest]) -> String {
    let mut out = String::new();
    for m in ms {
        let mut flags = vec![];
        if m.builtin {
            flags.push("built-in".to_string());
        }
        if m.condition {
            flags.push("condition".to_string());
        }
        for h in &m.hazards {
            flags.push(h.name().to_string());
        }
        for h in &m.covers {
            flags.push(format!("guards {}", h.name()));
        }
        if !m.needs.is_empty() {
            flags.push(format!("needs {}", m.needs.join(", ")));
        }
        let flags = if flags.is_empty() { String::new() } else { format!("  [{}]", flags.join("; ")) };
        out += &format!("{}{flags}\n    {}\n", m.name, m.doc);
        for p in &m.params {
            let kind = match &p.kind {
                ParamKind::Quantity(d) if d.is_none() => "number".to_string(),
                ParamKind::Quantity(d) => format!("{} [{}]", d.name(), d.preferred_unit()),
                ParamKind::Count => "count".into(),
                ParamKind::Bool => "true/false".into(),
                ParamKind::Choice(o) => o.join(" | "),
                ParamKind::Text => "text".into(),
            };
            let default = p.default.map(|d| format!(" = {d}")).unwrap_or_default();
            let range = p
                .range
                .map(|(lo, hi)| format!(", {} to {}", show_si(&p.kind, lo), show_si(&p.kind, hi)))
                .unwrap_or_default();
            let cap = p.capped_by.map(|c| format!(", at most {c}")).unwrap_or_default();
            out += &format!("    {}: {kind}{default}{range}{cap}\n        {}\n", p.name, p.doc);
        }
        for p in &m.reads {
            out += &format!("    reads  {} ({})\n", p.name, p.ty);
        }
        for p in &m.writes {
            out += &format!("    writes {} ({})\n", p.name, p.ty);
        }
    }
    out
}
