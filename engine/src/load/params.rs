//! Parameters: values as written in a file or with `--set`, the procedure's
//! `params:`, and `$name` (or `90 % of $name`) references to them, so that
//! a value is written once and every use says where it was set.

use std::collections::{BTreeMap, HashMap};

use super::Loader;
use crate::diag::{Diagnostic, Loc, did_you_mean};
use crate::limits::{SiteLimits, bound_of};
use crate::units::{Dim, Quantity, parse_quantity};
use crate::yaml::{Node, Yaml};

/// A value as written in a file or passed with `--set`.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Lit {
    Quantity(Quantity),
    /// A bare number: fine for counts and plain numbers, a missing unit elsewhere.
    Number(f64),
    Bool(bool),
    Text(String),
}

impl Lit {
    pub(super) fn from_text(t: &str) -> Lit {
        match t.trim() {
            "true" => return Lit::Bool(true),
            "false" => return Lit::Bool(false),
            _ => {}
        }
        match parse_quantity(t) {
            Ok(q) if q.dim.is_none() && t.trim().parse::<f64>().is_ok() => Lit::Number(q.si),
            Ok(q) => Lit::Quantity(q),
            Err(_) => Lit::Text(t.to_string()),
        }
    }

    pub(super) fn from_node(n: &Node) -> Option<Lit> {
        match &n.value {
            Yaml::Int(i) => Some(Lit::Number(*i as f64)),
            Yaml::Float(f) => Some(Lit::Number(*f)),
            Yaml::Bool(b) => Some(Lit::Bool(*b)),
            Yaml::Str(s) => Some(Lit::from_text(s)),
            _ => None,
        }
    }

    pub(super) fn describe(&self) -> String {
        match self {
            Lit::Quantity(q) => format!("a {} ({q})", q.dim),
            Lit::Number(n) => format!("the bare number {}", crate::units::fmt_num(*n)),
            Lit::Bool(b) => format!("{b}"),
            Lit::Text(t) => format!("the word '{t}'"),
        }
    }

    pub(super) fn text(&self) -> String {
        match self {
            Lit::Quantity(q) => q.to_string(),
            Lit::Number(n) => crate::units::fmt_num(*n),
            Lit::Bool(b) => b.to_string(),
            Lit::Text(t) => t.clone(),
        }
    }
}

/// A named value in scope: where it was defined, for messages.
#[derive(Debug, Clone)]
pub(super) struct Binding {
    pub(super) lit: Option<Lit>,
    pub(super) loc: Loc,
}

pub(super) type Scope = HashMap<String, Binding>;

/// The parameters in scope with a value, as text, for reports.
pub(super) fn params_text(scope: &Scope) -> BTreeMap<String, String> {
    let mut params_text = BTreeMap::new();
    for (k, b) in scope {
        if let Some(l) = &b.lit {
            params_text.insert(k.clone(), l.text());
        }
    }
    params_text
}

impl<W> Loader<'_, W> {
    /// The procedure's `params:`, into `scope`.
    pub(super) fn params(&mut self, p: &Node, scope: &mut Scope) {
        let Some(entries) = p.as_map() else {
            self.err(&p.loc, "`params:` is a mapping of name: value").hint =
                Some("params: { contact_force: 5 N }".into());
            return;
        };
        for (k, v) in entries {
            if scope.contains_key(&k.name) && self.limits.contains_key(&k.name) {
                self.err(&k.loc, format!("'{}' is a limit; set it under `limits:`", k.name));
                continue;
            }
            match Lit::from_node(v) {
                Some(lit) => {
                    scope.insert(k.name.clone(), Binding { lit: Some(lit), loc: v.loc.clone() });
                }
                None => {
                    self.err(&v.loc, format!("param '{}' needs a single value, found {}", k.name, v.describe()));
                }
            }
        }
    }

    /// `--set name=value` overrides: only of a parameter the procedure has,
    /// with a value of the same kind; a limit may only be tightened.
    pub(super) fn overrides(&mut self, overrides: &[(String, String)], site: &SiteLimits, scope: &mut Scope) {
        for (k, v) in overrides {
            let at = Loc { file: "--set".into(), line: 1, col: 1 };
            match scope.get(k) {
                None => {
                    let names: Vec<&str> = scope.keys().map(String::as_str).collect();
                    self.diags.push(
                        Diagnostic::new(&at, format!("--set {k}: the procedure has no parameter '{k}'"))
                            .maybe_hint(did_you_mean(k, names).map(|s| format!("did you mean '{s}'?"))),
                    );
                }
                Some(old) => {
                    let new = Lit::from_text(v);
                    let compatible = match (&old.lit, &new) {
                        (Some(Lit::Quantity(a)), Lit::Quantity(b)) => a.dim == b.dim,
                        (Some(Lit::Quantity(_)), _) => false,
                        _ => true,
                    };
                    if !compatible {
                        let want = old.lit.as_ref().map(Lit::describe).unwrap_or_default();
                        self.diags.push(Diagnostic::new(&at, format!("--set {k}={v}: expected a value like {want}")));
                    } else {
                        if let (Some(bound), Lit::Quantity(q)) = (bound_of(k), &new)
                            && let Some(site_l) = site.get(k)
                        {
                            self.check_tighten(k, *q, site_l.value, bound, &at);
                        }
                        // Line 0: shown as the option itself, where to change it.
                        let loc = Loc { file: format!("--set {k}={v}").into(), line: 0, col: 0 };
                        scope.insert(k.clone(), Binding { lit: Some(new), loc });
                    }
                }
            }
        }
    }

    /// A whole number (a count of children, tries, repeats).
    pub(super) fn count_node(&mut self, n: &Node, scope: &Scope, what: &str) -> Option<u32> {
        let lit = self.resolve(n, scope)?;
        match lit {
            Lit::Number(x) if x >= 0.0 && x.fract() == 0.0 && x <= u32::MAX as f64 => Some(x as u32),
            other => {
                self.err(&n.loc, format!("'{what}' is a whole number, found {}", other.describe()));
                None
            }
        }
    }

    /// A scalar, with `$name` replaced by the parameter's value, and
    /// `F of $name` (`90 % of $contact_force`) by that fraction of it, so a
    /// threshold follows the parameter it derives from, `--set` included.
    pub(super) fn resolve(&mut self, n: &Node, scope: &Scope) -> Option<Lit> {
        if let Some(s) = n.as_str() {
            if let Some(name) = s.strip_prefix('$') {
                return self.lookup(name, n, scope);
            }
            if let Some((factor, name)) = s.split_once(" of ")
                && let Some(name) = name.trim().strip_prefix('$')
            {
                return self.fraction_of(factor.trim(), name, n, scope);
            }
        }
        match Lit::from_node(n) {
            Some(l) => Some(l),
            None => {
                self.err(&n.loc, format!("expected a single value, found {}", n.describe()));
                None
            }
        }
    }

    fn lookup(&mut self, name: &str, n: &Node, scope: &Scope) -> Option<Lit> {
        match scope.get(name) {
            Some(Binding { lit: Some(l), .. }) => Some(l.clone()),
            Some(Binding { lit: None, .. }) => None,
            None => {
                let names: Vec<&str> = scope.keys().map(String::as_str).collect();
                let hint = did_you_mean(name, names.iter().copied())
                    .map(|s| format!("did you mean '${s}'?"))
                    .unwrap_or_else(|| format!("declare it under `params:` (e.g. `{name}: 5 N`)"));
                self.err(&n.loc, format!("unknown parameter '${name}'")).hint = Some(hint);
                None
            }
        }
    }

    /// `factor of $name`: the factor is a plain number or a percentage, the
    /// parameter a quantity; the result has the parameter's unit.
    fn fraction_of(&mut self, factor: &str, name: &str, n: &Node, scope: &Scope) -> Option<Lit> {
        let text = n.as_str().unwrap_or_default();
        let f = match parse_quantity(factor) {
            Ok(q) if q.dim.is_none() && q.si >= 0.0 => q.si,
            Ok(q) if q.dim.is_none() => {
                self.err(&n.loc, format!("'{text}': a fraction cannot be negative")).hint =
                    Some(format!("write a percentage, e.g. `90 % of ${name}`"));
                return None;
            }
            Ok(q) => {
                self.err(&n.loc, format!("'{text}': the part before `of` is a fraction, found a {} ({q})", q.dim))
                    .hint =
                    Some(format!("write a percentage or a plain factor, e.g. `90 % of ${name}` or `0.9 of ${name}`"));
                return None;
            }
            Err(e) => {
                self.err(&n.loc, format!("'{text}': the part before `of` does not parse: {e}")).hint =
                    Some(format!("write a percentage, e.g. `90 % of ${name}`"));
                return None;
            }
        };
        match self.lookup(name, n, scope)? {
            Lit::Quantity(q) => Some(Lit::Quantity(Quantity::new(f * q.si, q.dim))),
            Lit::Number(x) => Some(Lit::Number(f * x)),
            other => {
                self.value_err(n, scope, format!("'{text}': ${name} is {}, not a quantity", other.describe())).hint =
                    Some("take a fraction of a parameter with a value and a unit (e.g. `contact_force: 5 N`)".into());
                None
            }
        }
    }

    /// An error about a value; when the value came from `$name`, the message
    /// says where that parameter is set, since that is where to fix it.
    pub(super) fn value_err(&mut self, v: &Node, scope: &Scope, msg: String) -> &mut Diagnostic {
        let origin = v
            .as_str()
            .and_then(|s| s.rsplit_once('$').map(|(_, name)| name))
            .and_then(|name| scope.get(name).map(|b| format!(" (${name} is set at {})", b.loc)))
            .unwrap_or_default();
        self.err(&v.loc, format!("{msg}{origin}"))
    }

    pub(super) fn quantity_param(&mut self, v: &Node, scope: &Scope, name: &str, dim: Dim) -> Option<Quantity> {
        match self.resolve(v, scope)? {
            Lit::Quantity(q) if q.dim == dim => Some(q),
            Lit::Quantity(q) => {
                self.value_err(v, scope, format!("'{name}' needs a {dim}, found a {} ({q})", q.dim)).hint =
                    Some(format!("write it in {}", dim.preferred_unit()));
                None
            }
            Lit::Number(x) if dim.is_none() => Some(Quantity::plain(x)),
            Lit::Number(x) => {
                let x = crate::units::fmt_num(x);
                self.value_err(v, scope, format!("'{name}: {x}' has no unit (write {x} {})", dim.preferred_unit()))
                    .hint = Some(format!("'{name}' is a {dim}"));
                None
            }
            other => {
                self.value_err(v, scope, format!("'{name}' needs a {dim}, found {}", other.describe())).hint =
                    Some(format!("e.g. 5 {}", dim.preferred_unit()));
                None
            }
        }
    }
}
