//! Limits: the procedure's `limits:` may only tighten the site limits
//! (`config/site.yaml`, see [`crate::limits`]), never loosen them, and a
//! `--set` of a limit is held to the same rule. The effective limits are
//! parameters too (`$max_force`), and cap the skill parameters that declare
//! `capped_by` (skill_args.rs).

use super::Loader;
use super::params::{Binding, Lit, Scope};
use crate::diag::{Loc, did_you_mean};
use crate::limits::{Bound, SiteLimits, bound_of};
use crate::units::{Dim, Quantity};
use crate::yaml::Node;

impl<W> Loader<'_, W> {
    /// The effective limits as parameters (`$max_force`), each where it is
    /// set: under the procedure's `limits:`, else in the site limits.
    pub(super) fn limit_scope(&self, site: &SiteLimits, lim: Option<&Node>, top: &Loc) -> Scope {
        let mut scope: Scope = self
            .limits
            .iter()
            .map(|(n, q)| {
                let loc = site.get(n).map(|l| l.loc.clone()).unwrap_or_else(|| top.clone());
                (n.clone(), Binding { lit: Some(Lit::Quantity(*q)), loc })
            })
            .collect();
        if let Some(lim) = lim.and_then(Node::as_map) {
            for (k, v) in lim {
                if let Some(b) = scope.get_mut(&k.name) {
                    b.loc = v.loc.clone();
                }
            }
        }
        scope
    }

    /// Overridden limits are limits too.
    pub(super) fn overridden_limits(&mut self, scope: &Scope) {
        for (k, b) in scope {
            if let (Some(Lit::Quantity(q)), Some(_)) = (&b.lit, bound_of(k))
                && self.limits.contains_key(k)
            {
                self.limits.insert(k.clone(), *q);
            }
        }
    }

    /// A limit set to `value` where the site has `site`: the same kind of
    /// quantity, and no looser.
    pub(super) fn check_tighten(&mut self, name: &str, value: Quantity, site: Quantity, bound: Bound, at: &Loc) {
        if value.dim != site.dim {
            self.err(at, format!("limit '{name}' is a {}, found a {}", site.dim, value.dim)).hint =
                Some(format!("write it in {} (the site limit is {site})", site.dim.preferred_unit()));
            return;
        }
        match bound {
            Bound::Upper if value.si > site.si => {
                self.err(at, format!("{name} {value} exceeds the site limit {site}")).hint =
                    Some(format!("a procedure may only tighten site limits: use at most {site}"));
            }
            Bound::Lower if value.si < site.si => {
                self.err(at, format!("{name} {value} is below the site limit {site}")).hint =
                    Some(format!("a procedure may only tighten site limits: use at least {site}"));
            }
            _ => {}
        }
    }

    /// The procedure's `limits:`, each a site limit tightened.
    pub(super) fn procedure_limits(&mut self, lim: &Node, site: &SiteLimits) {
        let Some(entries) = lim.as_map() else {
            self.err(&lim.loc, "`limits:` is a mapping of name: value").hint =
                Some("limits: { max_force: 8 N }".into());
            return;
        };
        for (k, v) in entries {
            let Some(site_l) = site.get(&k.name) else {
                let names: Vec<&str> = site.limits.iter().map(|l| l.name.as_str()).collect();
                let hint = did_you_mean(&k.name, names.iter().copied())
                    .map(|s| format!("did you mean '{s}'?"))
                    .unwrap_or_else(|| format!("the site defines: {}", names.join(", ")));
                self.err(&k.loc, format!("unknown limit '{}'", k.name)).hint = Some(hint);
                continue;
            };
            let Some(q) = self.quantity_literal(v, site_l.value.dim, &k.name) else {
                continue;
            };
            if let Some(bound) = bound_of(&k.name) {
                self.check_tighten(&k.name, q, site_l.value, bound, &v.loc);
            }
            self.limits.insert(k.name.clone(), q);
        }
    }

    /// A literal quantity of the given dimension, or a diagnostic.
    fn quantity_literal(&mut self, v: &Node, dim: Dim, name: &str) -> Option<Quantity> {
        match Lit::from_node(v) {
            Some(Lit::Quantity(q)) if q.dim == dim => Some(q),
            Some(Lit::Quantity(q)) => {
                self.err(&v.loc, format!("'{name}' is a {dim}, found a {} ({q})", q.dim)).hint =
                    Some(format!("write it in {}", dim.preferred_unit()));
                None
            }
            Some(Lit::Number(n)) if dim.is_none() => Some(Quantity::plain(n)),
            Some(Lit::Number(n)) => {
                let unit = dim.preferred_unit();
                self.err(
                    &v.loc,
                    format!(
                        "'{name}: {}' has no unit (write {} {unit})",
                        crate::units::fmt_num(n),
                        crate::units::fmt_num(n)
                    ),
                )
                .hint = Some(format!("'{name}' is a {dim}"));
                None
            }
            _ => {
                self.err(&v.loc, format!("'{name}' needs a {dim}, found {}", v.describe())).hint =
                    Some(format!("write a number and a unit, e.g. 5 {}", dim.preferred_unit()));
                None
            }
        }
    }
}
