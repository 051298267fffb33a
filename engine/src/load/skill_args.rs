//! Skill arguments: a skill node's parameters checked against its manifest,
//! names, kinds, units and ranges (capped by the effective limits), its
//! defaults filled in, and the drivers it needs against `requires:`, so
//! that a skill's factory only ever sees checked values.

use std::collections::HashMap;

use super::Loader;
use super::lint::QuantityParam;
use super::params::{Lit, Scope};
use crate::diag::{Loc, did_you_mean};
use crate::skill::{Manifest, ParamKind, ParamSpec, ParamValue, Params, Ports};
use crate::units::{Dim, Quantity};
use crate::yaml::Node;

impl<W> Loader<'_, W> {
    /// The drivers a skill needs are listed in `requires:`.
    pub(super) fn check_needs(&mut self, m: &Manifest, at: &Loc) {
        let Some(req) = &self.requires else {
            if !m.needs.is_empty() && self.requires_loc.is_none() {
                let list = m.needs.join(", ");
                self.err(
                    at,
                    format!("'{}' needs the {list} driver(s), but the procedure has no `requires:`", m.name),
                )
                .hint = Some(format!("add `requires: [{list}]` near the top"));
                self.requires_loc = Some(at.clone()); // report once
            }
            return;
        };
        let missing: Vec<&str> = m.needs.iter().copied().filter(|n| !req.iter().any(|r| r == n)).collect();
        if !missing.is_empty() {
            let list = missing.join(", ");
            self.err(at, format!("'{}' needs the {list} driver(s), which `requires:` does not list", m.name)).hint =
                Some(format!("add {list} to `requires:`"));
        }
    }

    /// A skill node's parameters, checked and with defaults, and its ports
    /// bound; `None` when any is wrong (each reported).
    pub(super) fn skill_args(
        &mut self,
        m: &Manifest,
        args: &Node,
        scope: &Scope,
        kloc: &Loc,
        path: &str,
    ) -> Option<(Params, Ports)> {
        let Some(map) = args.as_map() else {
            self.err(&args.loc, format!("'{}' takes a mapping of parameters, found {}", m.name, args.describe()))
                .hint = Some(format!("{}: {{ ... }}", m.name));
            return None;
        };
        let mut params = Params::default();
        // Written, even when wrong (reported as such, not as missing too).
        let mut given: Vec<&str> = vec![];
        let mut remap: HashMap<&str, (String, Loc)> = HashMap::new();
        let mut ok = true;
        for (k, v) in map {
            if k.name == "ports" {
                ok &= self.port_remap(m, v, &mut remap);
                continue;
            }
            let Some(spec) = m.params.iter().find(|p| p.name == k.name) else {
                let hint = did_you_mean(&k.name, m.params.iter().map(|p| p.name))
                    .map(|s| format!("did you mean '{s}'?"))
                    .unwrap_or_else(|| {
                        let names: Vec<&str> = m.params.iter().map(|p| p.name).collect();
                        if names.is_empty() {
                            format!("'{}' takes no parameters", m.name)
                        } else {
                            format!("'{}' takes {}", m.name, names.join(", "))
                        }
                    });
                self.err(&k.loc, format!("'{}' has no parameter '{}'", m.name, k.name)).hint = Some(hint);
                ok = false;
                continue;
            };
            given.push(spec.name);
            match self.param_value(m, spec, v, scope) {
                Some(pv) => {
                    params.0.insert(spec.name, pv);
                }
                None => ok = false,
            }
        }
        for spec in &m.params {
            if given.contains(&spec.name) {
                continue;
            }
            match spec.default.map(|d| ParamValue::from_literal(d, &spec.kind)) {
                Some(Ok(v)) => {
                    params.0.insert(spec.name, v);
                }
                Some(Err(e)) => {
                    self.err(kloc, format!("{}: default of '{}': {e}", m.name, spec.name));
                    ok = false;
                }
                None => {
                    self.err(kloc, format!("'{}' needs parameter '{}' ({})", m.name, spec.name, spec.doc)).hint =
                        Some(format!("add `{}: {}`", spec.name, example(&spec.kind)));
                    ok = false;
                }
            }
        }
        let ports = self.bind_ports(m, &remap, kloc, path);
        ok.then_some((params, ports))
    }

    /// Record a skill node's quantity parameters, for the lint's look at
    /// targets held under a guard's limit once the procedure has loaded.
    pub(super) fn note_quantities(&mut self, m: &Manifest, params: &Params, args: &Node, kloc: &Loc) {
        for spec in &m.params {
            let Some(ParamValue::Quantity(q)) = params.0.get(spec.name) else { continue };
            let given = args.get(spec.name);
            self.quantities.push(QuantityParam {
                skill: m.name,
                param: spec.name,
                value: *q,
                loc: given.map_or_else(|| kloc.clone(), |g| g.loc.clone()),
                source: given
                    .and_then(Node::as_str)
                    .and_then(|s| s.rsplit_once('$'))
                    .map(|(_, name)| name.trim().to_string()),
                under: spec.held_under,
                in_guard: self.in_guard > 0,
            });
        }
    }

    fn param_value(&mut self, m: &Manifest, spec: &ParamSpec, v: &Node, scope: &Scope) -> Option<ParamValue> {
        let name = spec.name;
        let lit = self.resolve(v, scope)?;
        let value = match (&spec.kind, lit) {
            (ParamKind::Quantity(dim), Lit::Quantity(q)) if q.dim == *dim => ParamValue::Quantity(q),
            (ParamKind::Quantity(dim), Lit::Number(x)) if dim.is_none() => ParamValue::Quantity(Quantity::plain(x)),
            (ParamKind::Quantity(dim), Lit::Number(x)) => {
                let x = crate::units::fmt_num(x);
                let unit = dim.preferred_unit();
                self.value_err(v, scope, format!("'{name}: {x}' has no unit (write {x} {unit})")).hint =
                    Some(format!("'{name}' of '{}' is a {dim}", m.name));
                return None;
            }
            (ParamKind::Quantity(dim), other) => {
                self.value_err(v, scope, format!("'{name}' of '{}' is a {dim}, found {}", m.name, other.describe()))
                    .hint = Some(format!("write it in {}, e.g. {}", dim.preferred_unit(), example(&spec.kind)));
                return None;
            }
            (ParamKind::Count, Lit::Number(x)) if x >= 0.0 && x.fract() == 0.0 => ParamValue::Count(x as u64),
            (ParamKind::Count, Lit::Quantity(q)) if q.dim == Dim::FRAMES && q.si >= 0.0 && q.si.fract() == 0.0 => {
                ParamValue::Count(q.si as u64)
            }
            (ParamKind::Bool, Lit::Bool(b)) => ParamValue::Bool(b),
            (ParamKind::Choice(options), Lit::Text(t)) if options.contains(&t.as_str()) => ParamValue::Text(t.into()),
            (ParamKind::Choice(options), other) => {
                let hint = match &other {
                    Lit::Text(t) => did_you_mean(t, options.iter().copied()).map(|s| format!("did you mean '{s}'?")),
                    _ => None,
                };
                self.err(
                    &v.loc,
                    format!("'{name}' of '{}' is one of {}, found {}", m.name, options.join(", "), other.describe()),
                )
                .hint = hint.or_else(|| Some(format!("write one of: {}", options.join(", "))));
                return None;
            }
            (ParamKind::Text, other) => ParamValue::Text(other.text().into()),
            (ParamKind::File, Lit::Text(t)) => ParamValue::File(self.data_file(m.name, spec.name, &t, v, scope)?),
            (kind, other) => {
                self.err(
                    &v.loc,
                    format!("'{name}' of '{}' needs {}, found {}", m.name, describe_kind(kind), other.describe()),
                )
                .hint = Some(format!("e.g. `{name}: {}`", example(kind)));
                return None;
            }
        };
        let show = |si: f64| match spec.kind {
            ParamKind::Quantity(d) => Quantity::new(si, d).to_string(),
            _ => crate::units::fmt_num(si),
        };
        // The effective range: the skill's, capped by the effective limit.
        let cap = match (spec.capped_by, &value) {
            (Some(limit), ParamValue::Quantity(q)) => {
                self.limits.get(limit).filter(|l| l.dim == q.dim).map(|l| (limit, l.si))
            }
            _ => None,
        };
        let (lo, hi) = spec.range.unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
        let eff_hi = cap.map_or(hi, |(_, c)| c.min(hi));
        if let Some(x) = value.as_f64()
            && !(lo..=eff_hi).contains(&x)
        {
            let msg = match cap {
                Some((limit, c)) if eff_hi < lo => format!(
                    "'{name}' of '{}' is {}; it must be at least {}, but {limit} is {}",
                    m.name,
                    show(x),
                    show(lo),
                    show(c)
                ),
                Some((limit, c)) if c < hi && x > c && (lo..=hi).contains(&x) => {
                    format!("'{name}' of '{}' is {}, above the limit {limit} {}", m.name, show(x), show(c))
                }
                Some((limit, c)) if c < hi => format!(
                    "'{name}' of '{}' is {}, out of its range {} to {} (the skill's {}, capped by {limit})",
                    m.name,
                    show(x),
                    show(lo),
                    show(eff_hi),
                    show(hi)
                ),
                _ if spec.range.is_none() => {
                    format!("'{name}' of '{}' is {}, above the limit {}", m.name, show(x), show(eff_hi))
                }
                _ => format!("'{name}' of '{}' is {}, out of its range {} to {}", m.name, show(x), show(lo), show(hi)),
            };
            let hint = match cap {
                Some((limit, _)) if eff_hi < lo => {
                    format!("raise {limit} to at least {} (in the site limits), or use another skill", show(lo))
                }
                _ if spec.range.is_none() => format!("use at most {}", show(eff_hi)),
                _ => format!("use a value between {} and {}", show(lo), show(eff_hi)),
            };
            self.value_err(v, scope, msg).hint = Some(hint);
            return None;
        }
        Some(value)
    }
}

fn describe_kind(k: &ParamKind) -> String {
    match k {
        ParamKind::Quantity(d) => format!("a {d}"),
        ParamKind::Count => "a whole number".into(),
        ParamKind::Bool => "true or false".into(),
        ParamKind::Choice(o) => format!("one of {}", o.join(", ")),
        ParamKind::Text => "text".into(),
        ParamKind::File => "a file's path".into(),
    }
}

fn example(k: &ParamKind) -> String {
    match k {
        ParamKind::Quantity(d) if d.is_none() => "1".into(),
        ParamKind::Quantity(d) => format!("5 {}", d.preferred_unit()),
        ParamKind::Count => "3".into(),
        ParamKind::Bool => "true".into(),
        ParamKind::Choice(o) => o.first().copied().unwrap_or("").into(),
        ParamKind::Text => "text".into(),
        ParamKind::File => "../models/name.onnx".into(),
    }
}
