//! `catheter-needs-visibility-guard`: a skill that advances a catheter must
//! run under a guard whose condition covers [`Hazard::AdvancesCatheter`]
//! (the catheter is visible in the image), so that it never advances blind.

use super::{LintRule, Site};
use crate::diag::Diagnostic;
use crate::skill::Hazard;

pub(super) struct CatheterNeedsVisibilityGuard;

impl LintRule for CatheterNeedsVisibilityGuard {
    fn name(&self) -> &'static str {
        "catheter-needs-visibility-guard"
    }

    fn hazards(&self) -> &'static [&'static str] {
        &["H-CATH-01"]
    }

    fn check(&self, site: &Site, out: &mut Vec<Diagnostic>) {
        if let Some((skill, at)) = site.uncovered(Hazard::AdvancesCatheter) {
            out.push(
                Diagnostic::new(at, format!("'{skill}' advances the catheter but is not under a catheter-visible guard"))
                    .hint("wrap it in `guard: { while: { catheter_visible: { lost_for_at_most: 5 frames } }, do: ..., on_violation: ... }`"),
            );
        }
    }
}
