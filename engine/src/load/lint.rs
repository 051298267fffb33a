//! The static safety lint: a skill that creates a hazard must be under a
//! guard that covers it, a guard's condition must decide at once, and a
//! target held within noise of its guard's limit is a warning.

use super::Loader;
use super::params::Scope;
use crate::diag::{Diagnostic, Loc};
use crate::skill::{Hazard, Manifest, ParamValue, Params, RESERVED};
use crate::units::Quantity;
use crate::yaml::{Key, Node};

/// A quantity parameter of a skill node, and where its value came from.
pub(super) struct Held {
    skill: &'static str,
    param: &'static str,
    value: Quantity,
    loc: Loc,
    /// `name` when the value is `$name` (or a fraction of it).
    source: Option<String>,
    /// The guard condition's (skill, parameter) a target is held under.
    under: Option<(&'static str, &'static str)>,
}

impl<W> Loader<'_, W> {
    /// Hazards a guard condition covers: a condition skill's own, or the
    /// union over a sequence of conditions (all must hold). A fallback or
    /// inversion covers nothing: one of its branches may hold without it.
    pub(super) fn covers_of(&self, n: &Node) -> Vec<Hazard> {
        let Some((k, v)) = single_entry(n) else {
            return vec![];
        };
        match k.name.as_str() {
            "sequence" | "reactive_sequence" => {
                v.as_seq().unwrap_or(&[]).iter().flat_map(|c| self.covers_of(c)).collect()
            }
            name => self.reg.get(name).map(|e| e.manifest.covers.clone()).unwrap_or_default(),
        }
    }

    /// Guard conditions must decide at once: condition skills, `check`,
    /// `succeed`/`fail`, and sequences, fallbacks and inversions of those.
    pub(super) fn require_condition(&mut self, n: &Node) {
        let (name, loc, args) = match (single_entry(n), n.as_str()) {
            (Some((k, v)), _) => (k.name.as_str(), &k.loc, Some(v)),
            (None, Some(s)) => (s, &n.loc, None),
            _ => return,
        };
        match name {
            "sequence" | "reactive_sequence" | "fallback" | "reactive_fallback" => {
                for c in args.and_then(Node::as_seq).unwrap_or(&[]) {
                    self.require_condition(c);
                }
            }
            "invert" => {
                if let Some(v) = args {
                    self.require_condition(v.get("do").unwrap_or(v));
                }
            }
            "check" | "succeed" | "fail" => {}
            other => {
                if let Some(e) = self.reg.get(other)
                    && !e.manifest.condition
                {
                    let d = Diagnostic::new(
                        loc,
                        format!("'{other}' is an action, not a condition; a guard needs a condition"),
                    )
                    .hint("use a condition such as force_below or check")
                    .rule("guard-needs-condition");
                    self.diags.push(d);
                } else if RESERVED.contains(&other) {
                    let d = Diagnostic::new(loc, format!("'{other}' cannot be a guard condition"))
                        .hint("a guard condition is a condition skill, check, or a sequence/fallback of them")
                        .rule("guard-needs-condition");
                    self.diags.push(d);
                }
            }
        }
    }

    /// Remember a node's targets held under a guard's limit, and, inside a
    /// guard's condition, its quantity parameters (the limits).
    pub(super) fn note_held(&mut self, m: &Manifest, params: &Params, args: &Node, kloc: &Loc) {
        for spec in &m.params {
            let Some(ParamValue::Quantity(q)) = params.0.get(spec.name) else { continue };
            if spec.held_under.is_none() && self.in_guard == 0 {
                continue;
            }
            let given = args.get(spec.name);
            let held = Held {
                skill: m.name,
                param: spec.name,
                value: *q,
                loc: given.map_or_else(|| kloc.clone(), |g| g.loc.clone()),
                source: given
                    .and_then(Node::as_str)
                    .and_then(|s| s.rsplit_once('$'))
                    .map(|(_, name)| name.trim().to_string()),
                under: spec.held_under,
            };
            if spec.held_under.is_some() {
                self.targets.push(held);
            } else {
                self.guard_limits.push(held);
            }
        }
    }

    /// Warnings for targets held within noise of a guard's limit: above the
    /// limit less the larger of three standard deviations of the site's
    /// noise for that quantity and a tenth of the limit, noise alone trips
    /// the guard (an 8 N contact force under an 8 N force guard).
    pub(super) fn margin_warnings(&self, scope: &Scope) -> Vec<Diagnostic> {
        let mut out = vec![];
        for t in &self.targets {
            let Some((skill, param)) = t.under else { continue };
            let limit = self
                .guard_limits
                .iter()
                .filter(|g| g.skill == skill && g.param == param && g.value.dim == t.value.dim)
                .min_by(|a, b| a.value.si.total_cmp(&b.value.si));
            let Some(g) = limit else { continue };
            let sigma = self.noise.iter().find(|n| n.value.dim == t.value.dim).map(|n| n.value);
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
                .and_then(|n| scope.get(n).map(|b| format!(" (${n} is set at {})", b.loc)))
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
                .rule("target-within-noise-of-guard")
                .warning(),
            );
        }
        out.sort_by_key(|d| (d.loc.line, d.loc.col));
        out.dedup();
        out
    }
}

pub(super) fn single_entry(n: &Node) -> Option<(&Key, &Node)> {
    match n.as_map() {
        Some([(k, v)]) => Some((k, v)),
        _ => None,
    }
}
