//! Events of a run: guard violations, timeouts, tick overruns, log lines.

use crate::units::Quantity;

/// What a guard condition measured against which limit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Measurement {
    pub measured: Quantity,
    pub limit: Quantity,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    /// A guard's condition failed; `guard` is its `name:`, or its node path
    /// when it has none.
    GuardViolation {
        guard: String,
        /// The guard's node path (`guards[0]/force_below`, `tree/.../guard`).
        path: String,
        /// What the failed condition measures ("contact force").
        what: Option<String>,
        /// The measurement as text in the unit a person reads ("9.2 N").
        measured: Option<String>,
        limit: Option<String>,
        /// Raw SI values for tools.
        measured_si: Option<f64>,
        limit_si: Option<f64>,
        /// The hazard ids the guard's `hazard:` names (of the site's register).
        hazards: Vec<String>,
    },
    Timeout {
        after_s: f64,
        /// What the timed-out child was waiting for, when it waits for a
        /// condition ("contact_force stayed below 2.7 N for 15 s").
        #[serde(skip_serializing_if = "Option::is_none")]
        waited_for: Option<String>,
    },
    /// A tick took longer than the period (monotonic clock only).
    Overrun {
        took_s: f64,
        period_s: f64,
    },
    Log {
        text: String,
    },
    /// A skill failed with a reason.
    Failure {
        reason: String,
    },
    /// Off-thread work ([`crate::work::Worker`]) of the event's node landed
    /// on this tick, at a moment the wall clock chose (real-time runs
    /// only): what a replay needs to land it on the same tick.
    WorkLanded,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Event {
    pub tick: u64,
    /// Seconds since start.
    pub t: f64,
    /// Node id (index into the tree), when the event belongs to a node.
    #[serde(skip)]
    pub node: Option<u32>,
    #[serde(flatten)]
    pub kind: EventKind,
}
