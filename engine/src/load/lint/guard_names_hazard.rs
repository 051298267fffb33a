//! `guard-names-hazard` (a warning, under the site's `clinical` profile):
//! every guard names the hazards of the site's register it controls
//! (`hazard: H-FORCE-01`), so that each control traces to its hazard (`sonotree
//! hazards`) and each guard event names the hazards it relates to.

use super::{LintRule, Seen};
use crate::diag::Diagnostic;
use crate::limits::Profile;

pub(super) struct GuardNamesHazard;

impl LintRule for GuardNamesHazard {
    fn name(&self) -> &'static str {
        "guard-names-hazard"
    }

    /// It traces controls to hazards; it controls none itself.
    fn hazards(&self) -> &'static [&'static str] {
        &[]
    }

    fn check_procedure(&self, seen: &Seen, out: &mut Vec<Diagnostic>) {
        if seen.profile != Profile::Clinical {
            return;
        }
        let ids = match seen.register {
            Some(r) => format!(", an id of the site's hazard register: {}", r.ids().collect::<Vec<_>>().join(", ")),
            None => " (the site has no hazard register yet: write hazards.yaml next to its site file)".to_string(),
        };
        for g in seen.guards.iter().filter(|g| g.hazards.is_empty()) {
            out.push(
                Diagnostic::new(
                    &g.loc,
                    format!("guard '{}' names no hazard, and the site's profile is clinical", g.name),
                )
                .hint(format!("add `hazard: ID` (or a list of them) to the guard, naming what it controls{ids}"))
                .warning(),
            );
        }
    }
}
