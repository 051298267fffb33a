//! The run report (JSON) and the human-readable skill listing.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{Value as Json, json};
use sonotree_engine::event::{Event, EventKind};
use sonotree_engine::run::{Outcome, TickTiming};
use sonotree_engine::skill::{Manifest, ParamKind};
use sonotree_engine::units::{Quantity, fmt_num};

/// One line on a real-time run's tick timing.
pub fn describe_timing(t: &TickTiming, period_s: f64) -> String {
    let us = |s: f64| format!("{:.0} us", s * 1e6);
    format!(
        "tick timing over {} ticks of {}: work p50 {}, p99 {}, max {}; start late p99 {}, max {}",
        t.ticks,
        us(period_s),
        us(t.duration_p50_s),
        us(t.duration_p99_s),
        us(t.duration_max_s),
        us(t.late_p99_s),
        us(t.late_max_s)
    )
}

#[derive(serde::Serialize)]
pub struct Report {
    pub procedure: String,
    pub procedure_file: String,
    pub procedure_sha256: String,
    /// The files skills read (models): which file decided, by its sha256.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub data_files: Vec<sonotree_engine::load::DataFile>,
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
    /// Real-time runs (`--realtime`, or a free-running rig): the tick's
    /// duration and the period's jitter.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tick_timing: Option<TickTiming>,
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

pub use sonotree_engine::load::sha256_hex;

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
    let at = format!("tick {} (t={:.3} s)", e.tick, e.t);
    match &e.kind {
        EventKind::GuardViolation { .. } => format!("{at}: {}", violation_text(e, false)),
        EventKind::Timeout { waited_for: Some(w), .. } => format!("{at}: timeout: {w}"),
        EventKind::Timeout { after_s, .. } => format!("{at}: timeout after {} s", fmt_num(*after_s)),
        EventKind::Failure { reason } => format!("{at}: failure: {reason}"),
        EventKind::Log { text } => format!("{at}: {text}"),
        k => format!("{at}: {k:?}"),
    }
}

/// Seconds to the millisecond, without trailing zeros ("23.4 s", "0.021 s").
fn secs(t: f64) -> String {
    format!("{} s", fmt_num((t * 1000.0).round() / 1000.0))
}

/// "guard 'artery lost' tripped [at 23.4 s]: vessel unseen for 2.04 s (limit 2 s)".
fn violation_text(e: &Event, when: bool) -> String {
    let EventKind::GuardViolation { guard, what, measured, limit, .. } = &e.kind else { return String::new() };
    let why = match (what, measured, limit) {
        (Some(w), Some(m), Some(l)) => format!("{w} {m} (limit {l})"),
        (None, Some(m), Some(l)) => format!("measured {m} against limit {l}"),
        _ => "its condition failed (see the log events of that tick)".to_string(),
    };
    let at = if when { format!(" at {}", secs(e.t)) } else { String::new() };
    format!("guard '{guard}' tripped{at}: {why}")
}

/// Why a run ended as it did, from its events: the guard that aborted it,
/// or for a failure the last guard violation, timeout or skill failure
/// (what stopped the tree); `None` for a success. `in_cleanup` marks the
/// nodes inside a `finally`'s cleanup ([`Tree::cleanup_nodes`]), whose
/// events come after the cause.
///
/// [`Tree::cleanup_nodes`]: sonotree_engine::tree::Tree::cleanup_nodes
pub fn stop_reason(outcome: &Outcome, events: &[Event], in_cleanup: &[bool]) -> Option<String> {
    match outcome {
        Outcome::Success => None,
        Outcome::Aborted { guard } => {
            let e = events
                .iter()
                .rev()
                .find(|e| matches!(&e.kind, EventKind::GuardViolation { guard: g, .. } if g == guard));
            Some(match e {
                Some(e) => format!("{}; its reaction ran", violation_text(e, true)),
                None => format!("guard '{guard}' tripped; its reaction ran"),
            })
        }
        Outcome::Failure => {
            // The cause is the failed step's: a `finally`'s cleanup runs
            // after it and logs on its own (a rollback with nowhere to go),
            // so its events count only when nothing else says why.
            let cleanup = |e: &&Event| e.node.is_some_and(|n| in_cleanup.get(n as usize).copied().unwrap_or(false));
            // Searched from the end: the steps' events, latest first, then the cleanup's.
            let events: Vec<&Event> =
                events.iter().filter(cleanup).chain(events.iter().filter(|e| !cleanup(e))).collect();
            let cause = events.iter().rev().find(|e| {
                matches!(
                    e.kind,
                    EventKind::GuardViolation { .. } | EventKind::Timeout { .. } | EventKind::Failure { .. }
                )
            });
            Some(match cause.map(|e| (e, &e.kind)) {
                Some((e, EventKind::GuardViolation { .. })) => violation_text(e, true),
                Some((e, EventKind::Timeout { waited_for: Some(w), .. })) => format!("timed out at {}: {w}", secs(e.t)),
                Some((e, EventKind::Timeout { after_s, .. })) => {
                    format!("timed out at {} (after {} s)", secs(e.t), fmt_num(*after_s))
                }
                Some((e, EventKind::Failure { reason })) => format!("at {}: {reason}", secs(e.t)),
                _ => match events.iter().rev().find(|e| matches!(e.kind, EventKind::Log { .. })) {
                    Some(Event { kind: EventKind::Log { text }, t, .. }) => {
                        format!("a step failed; the last log line, at {}: {text}", secs(*t))
                    }
                    _ => "a step failed (the report's events say no more)".to_string(),
                },
            })
        }
        Outcome::TimedOut => Some("it reached the time limit (--max-time)".to_string()),
        Outcome::Interrupted => Some("the operator stopped it".to_string()),
    }
}

/// The last line of `sonotree run`: the outcome, when, and why.
pub fn outcome_line(outcome: &Outcome, events: &[Event], in_cleanup: &[bool], sim_s: f64, ticks: u64) -> String {
    let what = match outcome {
        Outcome::Success => "succeeded",
        Outcome::Failure => "failed",
        Outcome::Aborted { .. } => "aborted by a guard",
        Outcome::TimedOut => "stopped at the time limit",
        Outcome::Interrupted => "was interrupted by the operator",
    };
    let why = stop_reason(outcome, events, in_cleanup).map(|w| format!(": {w}")).unwrap_or_default();
    format!("procedure {what} after {sim_s:.3} s simulated, {ticks} ticks{why}")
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
        ParamKind::File => json!({ "type": "file" }),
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
                "delivers_energy": m.hazards.contains(&sonotree_engine::skill::Hazard::DeliversEnergy),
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
                ParamKind::File => "file (relative to the procedure)".into(),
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
