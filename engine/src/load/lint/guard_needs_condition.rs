//! `guard-needs-condition`: a guard is checked every tick, so its condition
//! must decide at once: condition skills, `check`, `succeed`/`fail`, and
//! sequences, fallbacks and inversions of those; an action or another tree
//! keyword would leave the guard Running, neither holding nor violated.

use super::{LintRule, Site, Skills};
use crate::diag::Diagnostic;
use crate::skill::RESERVED;
use crate::yaml::Node;

pub(super) struct GuardNeedsCondition;

impl LintRule for GuardNeedsCondition {
    fn name(&self) -> &'static str {
        "guard-needs-condition"
    }

    fn hazards(&self) -> &'static [&'static str] {
        &["H-GUARD-01"]
    }

    fn check(&self, site: &Site, out: &mut Vec<Diagnostic>) {
        if let Site::GuardCondition { condition, skills } = site {
            require_condition(condition, *skills, out);
        }
    }
}

/// Report every part of condition `n` that may not decide at once.
fn require_condition(n: &Node, skills: &dyn Skills, out: &mut Vec<Diagnostic>) {
    let (name, loc, args) = match (n.as_map(), n.as_str()) {
        (Some([(k, v)]), _) => (k.name.as_str(), &k.loc, Some(v)),
        (_, Some(s)) => (s, &n.loc, None),
        _ => return,
    };
    match name {
        "sequence" | "reactive_sequence" | "fallback" | "reactive_fallback" => {
            for c in args.and_then(Node::as_seq).unwrap_or(&[]) {
                require_condition(c, skills, out);
            }
        }
        "invert" => {
            if let Some(v) = args {
                require_condition(v.get("do").unwrap_or(v), skills, out);
            }
        }
        "check" | "succeed" | "fail" => {}
        other => {
            if let Some(m) = skills.manifest(other)
                && !m.condition
            {
                out.push(
                    Diagnostic::new(loc, format!("'{other}' is an action, not a condition; a guard needs a condition"))
                        .hint("use a condition such as force_below or check"),
                );
            } else if RESERVED.contains(&other) {
                out.push(
                    Diagnostic::new(loc, format!("'{other}' cannot be a guard condition"))
                        .hint("a guard condition is a condition skill, check, or a sequence/fallback of them"),
                );
            }
        }
    }
}
