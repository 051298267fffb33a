//! Engine built-in leaves, so trees can be written and tested before any
//! ultrasound skill exists: `succeed`, `fail`, `wait`, `set`, `check`, `log`.

use std::sync::Arc;

use crate::blackboard::{Blackboard, Slot};
use crate::event::{Event, EventKind, Measurement};
use crate::skill::{Manifest, ParamSpec};
use crate::tree::Status;
use crate::units::{Dim, Quantity};
use crate::value::Value;

/// How `check` compares the entry with its threshold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cmp {
    AtLeast,
    AtMost,
    Above,
    Below,
}

impl Cmp {
    pub const KEYS: [(&'static str, Cmp); 4] =
        [("at_least", Cmp::AtLeast), ("at_most", Cmp::AtMost), ("above", Cmp::Above), ("below", Cmp::Below)];

    /// What a value that never passed did, for a timeout: "stayed below".
    fn failing(self) -> &'static str {
        match self {
            Cmp::AtLeast => "stayed below",
            Cmp::AtMost => "stayed above",
            Cmp::Above => "stayed at or below",
            Cmp::Below => "stayed at or above",
        }
    }

    fn holds(self, v: f64, t: f64) -> bool {
        match self {
            Cmp::AtLeast => v >= t,
            Cmp::AtMost => v <= t,
            Cmp::Above => v > t,
            Cmp::Below => v < t,
        }
    }
}

#[derive(Debug, Clone)]
pub enum Builtin {
    Succeed,
    Fail,
    /// Running until `duration_s` has passed since it started.
    Wait {
        duration_s: f64,
    },
    Set {
        slot: Slot,
        value: Value,
    },
    /// Fails when the entry is missing, not finite, or the comparison fails.
    Check {
        slot: Slot,
        cmp: Cmp,
        threshold: Quantity,
    },
    Log {
        text: Arc<str>,
    },
}

impl Builtin {
    /// For a `check` waited for `after` in vain: what the entry did ("contact_force
    /// stayed below 2.7 N for 15 s (last 2.31 N)"); `None` for other leaves.
    pub fn unmet(&self, bb: &Blackboard, after: Quantity) -> Option<String> {
        let Builtin::Check { slot, cmp, threshold } = self else { return None };
        let key = bb.name(*slot);
        Some(match bb.get(*slot).and_then(Value::as_quantity) {
            Some(q) => format!("{key} {} {threshold} for {after} (last {q})", cmp.failing()),
            None => format!("{key} was not written in {after} (waited for it to pass {threshold})"),
        })
    }

    pub(crate) fn tick(
        &self,
        bb: &mut Blackboard,
        events: &mut Vec<Event>,
        now: f64,
        started: f64,
        tick: u64,
        id: u32,
    ) -> (Status, Option<Measurement>) {
        match self {
            Builtin::Succeed => (Status::Success, None),
            Builtin::Fail => (Status::Failure, None),
            Builtin::Wait { duration_s } => {
                // Half a microsecond of slack absorbs the rounding of a clock
                // that advances by summing periods.
                if now - started + 5e-7 >= *duration_s { (Status::Success, None) } else { (Status::Running, None) }
            }
            Builtin::Set { slot, value } => match bb.set(*slot, value.clone()) {
                Ok(()) => (Status::Success, None),
                Err(reason) => {
                    events.push(Event { tick, t: now, node: Some(id), kind: EventKind::Failure { reason } });
                    (Status::Failure, None)
                }
            },
            Builtin::Check { slot, cmp, threshold } => {
                let measured = bb.get(*slot).and_then(Value::as_quantity);
                match measured {
                    Some(q) if q.si.is_finite() && cmp.holds(q.si, threshold.si) => (Status::Success, None),
                    Some(q) => (Status::Failure, Some(Measurement { measured: q, limit: *threshold })),
                    None => (Status::Failure, None),
                }
            }
            Builtin::Log { text } => {
                events.push(Event { tick, t: now, node: Some(id), kind: EventKind::Log { text: text.to_string() } });
                (Status::Success, None)
            }
        }
    }
}

/// Manifests of the built-ins, for `sonotree skills` and the JSON Schema.
/// `set` and `check` take their value type from what they are given, so
/// their parameters are described here rather than checked by kind.
pub fn manifests() -> Vec<Manifest> {
    let b = |m: Manifest| Manifest { builtin: true, ..m };
    vec![
        b(Manifest::new("succeed", "Succeed at once").condition()),
        b(Manifest::new("fail", "Fail at once").condition()),
        b(Manifest::new("wait", "Wait for a duration, then succeed")
            .param(ParamSpec::quantity("duration", Dim::TIME, "How long to wait").range("0 s", "86400 s"))),
        b(Manifest::new("set", "Write a value to the blackboard")
            .param(ParamSpec::text("key", "Blackboard entry to write"))
            .param(ParamSpec::text("value", "A quantity with its unit (e.g. 0 mm), true/false, or text"))),
        b(Manifest::new("check", "Compare a blackboard quantity with a threshold; succeed when the comparison holds")
            .condition()
            .param(ParamSpec::text("key", "Blackboard entry to read"))
            .param(ParamSpec::text("at_least", "Succeed when the entry is >= this quantity"))
            .param(ParamSpec::text("at_most", "Succeed when the entry is <= this quantity"))
            .param(ParamSpec::text("above", "Succeed when the entry is > this quantity"))
            .param(ParamSpec::text("below", "Succeed when the entry is < this quantity"))),
        b(Manifest::new("log", "Write a line to the run's event log").param(ParamSpec::text("message", "The line"))),
    ]
}
