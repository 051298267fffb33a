//! `loop-needs-bound`: every loop says how often it may run (`retry` and
//! `repeat` their `times:`, a guard with `then: retry` its `max_retries:`),
//! so that no procedure can retry a failing step on a patient for ever.

use super::{LintRule, Site};
use crate::diag::Diagnostic;

pub(super) struct LoopNeedsBound;

impl LintRule for LoopNeedsBound {
    fn name(&self) -> &'static str {
        "loop-needs-bound"
    }

    fn hazards(&self) -> &'static [&'static str] {
        &["H-LOOP-01"]
    }

    fn check(&self, site: &Site, out: &mut Vec<Diagnostic>) {
        let Site::Loop { kind, bound: None, at } = site else { return };
        out.push(match *kind {
            "guard" => Diagnostic::new(at, "'guard' with `then: retry` has no bound")
                .hint("add `max_retries:` (e.g. `max_retries: 3`)"),
            kind => Diagnostic::new(at, format!("'{kind}' has no bound"))
                .hint(format!("give it `times:` (e.g. `{kind}: {{ times: 3, do: ... }}`)")),
        });
    }
}
