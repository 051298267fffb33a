//! `energy-needs-margin-guard`: a skill that delivers electrosurgical energy
//! must run under a guard whose condition covers [`Hazard::DeliversEnergy`]
//! (the tool stays outside the margin volume), so that it never burns
//! inside the margin.

use super::{LintRule, Site};
use crate::diag::Diagnostic;
use crate::skill::Hazard;

pub(super) struct EnergyNeedsMarginGuard;

impl LintRule for EnergyNeedsMarginGuard {
    fn name(&self) -> &'static str {
        "energy-needs-margin-guard"
    }

    fn hazards(&self) -> &'static [&'static str] {
        &["H-ENERGY-01"]
    }

    fn check(&self, site: &Site, out: &mut Vec<Diagnostic>) {
        if let Some((skill, at)) = site.uncovered(Hazard::DeliversEnergy) {
            out.push(
                Diagnostic::new(at, format!("'{skill}' delivers electrosurgical energy but is not under an energy guard"))
                    .hint("add a procedure guard `- tool_outside_margin: {}` (the tool never enters the margin volume) or wrap it in `guard: { while: { tool_outside_margin: {} }, do: ... }`"),
            );
        }
    }
}
