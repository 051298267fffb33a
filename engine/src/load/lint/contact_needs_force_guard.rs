//! `contact-needs-force-guard`: a skill that moves the probe while it
//! touches the patient must run under a force guard (a procedure guard, or
//! a `guard:` around it, whose condition covers [`Hazard::MovesInContact`]),
//! so that no motion in contact can press harder than the limit.

use super::{LintRule, Site};
use crate::diag::Diagnostic;
use crate::skill::Hazard;

pub(super) struct ContactNeedsForceGuard;

impl LintRule for ContactNeedsForceGuard {
    fn name(&self) -> &'static str {
        "contact-needs-force-guard"
    }

    fn hazards(&self) -> &'static [&'static str] {
        &["H-FORCE-01"]
    }

    fn check(&self, site: &Site, out: &mut Vec<Diagnostic>) {
        if let Some((skill, at)) = site.uncovered(Hazard::MovesInContact) {
            out.push(
                Diagnostic::new(at, format!("'{skill}' moves the probe in contact but is not under a force guard"))
                    .hint("add a procedure guard such as `- force_below: { max: $max_force }` (`fsr_below` on a rig whose force comes from an FSR) or wrap it in `guard: { while: { force_below: ... }, do: ... }`"),
            );
        }
    }
}
