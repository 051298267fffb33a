//! `target-within-noise-of-guard` (a warning): a target a skill holds under
//! a guard's limit (a contact force under a force guard) must keep a margin
//! below it: above the limit less the larger of three standard deviations
//! of the site's noise for that quantity and a tenth of the limit, noise
//! alone trips the guard (an 8 N contact force under an 8 N force guard).

use super::{LintRule, Seen};
use crate::diag::Diagnostic;
use crate::units::Quantity;

pub(super) struct TargetWithinNoiseOfGuard;

impl LintRule for TargetWithinNoiseOfGuard {
    fn name(&self) -> &'static str {
        "target-within-noise-of-guard"
    }

    fn hazards(&self) -> &'static [&'static str] {
        &["H-NOISE-01"]
    }

    fn check_procedure(&self, seen: &Seen, out: &mut Vec<Diagnostic>) {
        // The limits: the quantity parameters of guard conditions.
        let guard_limits: Vec<_> = seen.quantities.iter().filter(|q| q.in_guard && q.under.is_none()).collect();
        for t in seen.quantities {
            let Some((skill, param)) = t.under else { continue };
            let limit = guard_limits
                .iter()
                .filter(|g| g.skill == skill && g.param == param && g.value.dim == t.value.dim)
                .min_by(|a, b| a.value.si.total_cmp(&b.value.si));
            let Some(g) = limit else { continue };
            let sigma = seen.noise.iter().find(|n| n.value.dim == t.value.dim).map(|n| n.value);
            let margin_si = (3.0 * sigma.map_or(0.0, |s| s.si)).max(0.1 * g.value.si.abs());
            let most = Quantity::new(g.value.si - margin_si, t.value.dim);
            if t.value.si <= most.si {
                continue;
            }
            let margin = Quantity::new(margin_si, t.value.dim);
            let noise = match sigma {
                Some(s) => format!("the sensor's noise ({s}, one standard deviation)"),
                None => "noise".to_string(),
            };
            let origin = t
                .source
                .as_ref()
                .and_then(|n| seen.scope.get(n).map(|b| format!(" (${n} is set at {})", b.loc)))
                .unwrap_or_default();
            let set = match &t.source {
                Some(n) => format!("set {n} to at most {most}"),
                None => format!("set '{}' of '{}' to at most {most}", t.param, t.skill),
            };
            let raise = match &g.source {
                Some(n) => format!("raise {n}"),
                None => format!("raise '{}' of '{skill}' at {}", g.param, g.loc),
            };
            out.push(
                Diagnostic::new(
                    &t.loc,
                    format!(
                        "'{}' of '{}' is {}, within {margin} of the guard limit {} ('{param}' of '{skill}' at {}): {noise} alone can trip the guard{origin}",
                        t.param, t.skill, t.value, g.value, g.loc
                    ),
                )
                .hint(format!("{set} or {raise}"))
                .warning(),
            );
        }
    }
}
