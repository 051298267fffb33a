//! Structure: the node kinds (control nodes, decorators, built-ins, skills,
//! subtree uses) and the shape each takes, its keys, children and counts.
//! Everything else the walk checks hangs off this pass: it hands a skill
//! node's arguments to skill_args.rs and its hazards to the lint, a subtree
//! use to its expansion, a guard to guards.rs.

use super::Loader;
use super::lint::Site;
use super::params::{Lit, Scope};
use super::ports::PortUse;
use crate::builtins::{Builtin, Cmp};
use crate::diag::{Loc, did_you_mean};
use crate::skill::ParamValue;
use crate::skill::{Hazard, RESERVED};
use crate::tree::{Kind, NodeMeta, NodeParam};
use crate::units::{Dim, Quantity};
use crate::value::{Value, ValueType};
use crate::yaml::{Node, Yaml};

/// Largest number of nodes a procedure may expand to.
const MAX_NODES: usize = 100_000;

impl<W> Loader<'_, W> {
    /// A node's metadata: where it is, in the tree and in the file.
    pub(super) fn meta(&self, path: &str, loc: &Loc, name: &str) -> NodeMeta {
        NodeMeta {
            path: path.to_string(),
            loc: loc.clone(),
            name: name.to_string(),
            label: None,
            measures: None,
            hazards: vec![],
            params: vec![],
        }
    }

    /// Build one tree node (and its subtree); `cover` are the hazards the
    /// guards on the path from the root cover.
    pub(super) fn node(&mut self, n: &Node, scope: &Scope, path: &str, cover: &[Hazard]) -> Option<u32> {
        self.nodes += 1;
        if self.nodes > MAX_NODES {
            if self.nodes == MAX_NODES + 1 {
                self.err(&n.loc, format!("the procedure expands to more than {MAX_NODES} nodes"));
            }
            return None;
        }
        let empty = Node { loc: n.loc.clone(), value: Yaml::Map(vec![]) };
        let (kloc, kind, args) = match &n.value {
            Yaml::Str(s) => (n.loc.clone(), s.clone(), &empty),
            Yaml::Map(m) if m.len() == 1 => (m[0].0.loc.clone(), m[0].0.name.clone(), &m[0].1),
            Yaml::Map(m) if m.is_empty() => {
                self.err(&n.loc, "empty node").hint =
                    Some("a node is `name: { params }`, e.g. `wait: { duration: 1 s }`".into());
                return None;
            }
            Yaml::Map(m) => {
                let keys: Vec<&str> = m.iter().map(|(k, _)| k.name.as_str()).collect();
                self.err(&m[1].0.loc, format!("a node has exactly one key, found {}", keys.join(", "))).hint =
                    Some("put each step in its own `- ` list entry, and a skill's parameters inside its braces".into());
                return None;
            }
            _ => {
                self.err(&n.loc, format!("expected a node, found {}", n.describe())).hint =
                    Some("a node is `name: { params }` or a list entry under sequence/fallback".into());
                return None;
            }
        };
        let path = format!("{path}/{kind}");
        match kind.as_str() {
            "sequence" | "reactive_sequence" | "fallback" | "reactive_fallback" => {
                let k = match kind.as_str() {
                    "sequence" => Kind::Sequence,
                    "reactive_sequence" => Kind::ReactiveSequence,
                    "fallback" => Kind::Fallback,
                    _ => Kind::ReactiveFallback,
                };
                let kids = self.children_list(args, scope, &path, cover, &kind)?;
                Some(self.b.node(k, &kids, self.meta(&path, &kloc, &kind)))
            }
            "parallel" => {
                let list = args.get("children");
                self.only_keys(args, &["children", "success", "failure"], "parallel");
                let Some(list) = list else {
                    self.err(&kloc, "parallel needs `children:`").hint =
                        Some("parallel: { success: 1, children: [ ... ] }".into());
                    return None;
                };
                let kids = self.children_list(list, scope, &path, cover, "parallel")?;
                let n_kids = kids.len() as u32;
                let success = match args.get("success") {
                    Some(s) => self.count_node(s, scope, "success")?,
                    None => n_kids,
                };
                let failure = match args.get("failure") {
                    Some(s) => self.count_node(s, scope, "failure")?,
                    None => 1,
                };
                if success == 0 || success > n_kids || failure == 0 || failure > n_kids {
                    self.err(&kloc, format!("parallel thresholds must be between 1 and its {n_kids} children (success {success}, failure {failure})"));
                    return None;
                }
                Some(self.b.node(Kind::Parallel { success, failure }, &kids, self.meta(&path, &kloc, &kind)))
            }
            "invert" | "force_success" | "force_failure" | "run_once" => {
                let body = args.get("do").unwrap_or(args);
                let c = self.node(body, scope, &path, cover)?;
                let k = match kind.as_str() {
                    "invert" => Kind::Invert,
                    "force_success" => Kind::ForceSuccess,
                    "force_failure" => Kind::ForceFailure,
                    _ => Kind::RunOnce,
                };
                Some(self.b.node(k, &[c], self.meta(&path, &kloc, &kind)))
            }
            "retry" | "repeat" => {
                self.only_keys(args, &["times", "do"], &kind);
                let body = self.required(args, "do", &kloc, &kind)?;
                let bound = args.get("times");
                self.lint(&Site::Loop { kind: &kind, bound, at: &kloc });
                let times = bound.and_then(|t| self.count_node(t, scope, "times"));
                let c = self.node(body, scope, &path, cover)?;
                let times = times?;
                if times == 0 {
                    self.err(&kloc, format!("'{kind}' with `times: 0` never runs its child"));
                    return None;
                }
                let k = if kind == "retry" { Kind::Retry { times } } else { Kind::Repeat { times } };
                Some(self.b.node(k, &[c], self.meta(&path, &kloc, &kind)))
            }
            "repeat_until" => {
                self.only_keys(args, &["condition", "do", "max"], "repeat_until");
                let cond = self.required(args, "condition", &kloc, "repeat_until");
                let body = self.required(args, "do", &kloc, "repeat_until");
                let max = match args.get("max") {
                    Some(m) => Some(self.count_node(m, scope, "max")?),
                    None => None,
                };
                let c = self.node(cond?, scope, &format!("{path}/condition"), cover);
                let d = self.node(body?, scope, &format!("{path}/do"), cover);
                Some(self.b.node(Kind::RepeatUntil { max }, &[c?, d?], self.meta(&path, &kloc, &kind)))
            }
            "timeout" => {
                self.only_keys(args, &["after", "do"], "timeout");
                let after = self.required(args, "after", &kloc, "timeout");
                let body = self.required(args, "do", &kloc, "timeout");
                let after_s = after.and_then(|a| self.quantity_param(a, scope, "after", Dim::TIME));
                let c = self.node(body?, scope, &path, cover)?;
                let until = self.b.waited_condition(c);
                Some(self.b.node(Kind::Timeout { after_s: after_s?.si, until }, &[c], self.meta(&path, &kloc, &kind)))
            }
            "guard" => self.guard(args, scope, &path, cover, &kloc),
            "finally" => {
                self.only_keys(args, &["do", "cleanup"], "finally");
                let body = self.required(args, "do", &kloc, "finally");
                let cleanup = self.required(args, "cleanup", &kloc, "finally");
                let d = self.node(body?, scope, &format!("{path}/do"), cover);
                let c = self.node(cleanup?, scope, &format!("{path}/cleanup"), cover);
                Some(self.b.node(Kind::Finally, &[d?, c?], self.meta(&path, &kloc, &kind)))
            }
            "succeed" | "fail" | "wait" | "set" | "check" | "log" => {
                let b = self.builtin(&kind, args, scope, &kloc, &path)?;
                let mut meta = self.meta(&path, &kloc, &kind);
                if let Builtin::Check { slot, .. } = &b {
                    meta.measures = Some(self.b.bb().name(*slot).to_string());
                }
                meta.params = self.builtin_params(&b);
                Some(self.b.builtin(b, meta))
            }
            name => {
                if let Some(entry) = self.reg.get(name) {
                    let manifest = entry.manifest.clone();
                    let factory = &entry.factory;
                    for &hazard in &manifest.hazards {
                        self.lint(&Site::Hazard { skill: name, hazard, cover, at: &kloc });
                    }
                    if !self.library {
                        self.check_needs(&manifest, &kloc);
                    }
                    let (params, ports) = self.skill_args(&manifest, args, scope, &kloc, &path)?;
                    self.note_quantities(&manifest, &params, args, &kloc);
                    match factory(&params, &ports) {
                        Ok(skill) => {
                            let mut meta = self.meta(&path, &kloc, name);
                            meta.measures = manifest.measures.map(str::to_string);
                            meta.params = manifest
                                .params
                                .iter()
                                .filter_map(|s| params.0.get(s.name).map(|v| skill_param(s.name, v)))
                                .collect();
                            Some(self.b.skill(skill, meta))
                        }
                        Err(e) => {
                            self.err(&kloc, format!("{name}: {e}"));
                            None
                        }
                    }
                } else if self.subtrees.contains_key(name) {
                    self.subtree_use(name, args, scope, &path, cover, &kloc)
                } else {
                    let mut names: Vec<String> = RESERVED.iter().map(|s| s.to_string()).collect();
                    names.extend(self.reg.names().map(String::from));
                    names.extend(self.subtrees.keys().cloned());
                    let hint = did_you_mean(name, names.iter().map(String::as_str))
                        .map(|s| format!("did you mean '{s}'?"))
                        .unwrap_or_else(|| {
                            "`sonotree skills` lists the skills; subtrees come from `subtrees:` and `include:`".into()
                        });
                    let msg = format!("unknown skill '{name}'");
                    self.err(&kloc, msg).hint = Some(hint);
                    None
                }
            }
        }
    }

    /// The steps of a control node, each built.
    fn children_list(
        &mut self,
        list: &Node,
        scope: &Scope,
        path: &str,
        cover: &[Hazard],
        kind: &str,
    ) -> Option<Vec<u32>> {
        let Some(items) = list.as_seq() else {
            self.err(&list.loc, format!("'{kind}' takes a list of steps, found {}", list.describe())).hint =
                Some(format!("{kind}:\n  - first_step: {{}}\n  - second_step: {{}}"));
            return None;
        };
        if items.is_empty() {
            self.err(&list.loc, format!("'{kind}' has no steps"));
            return None;
        }
        let mut kids = Vec::with_capacity(items.len());
        let mut ok = true;
        for (i, item) in items.iter().enumerate() {
            match self.node(item, scope, &format!("{path}[{i}]"), cover) {
                Some(c) => kids.push(c),
                None => ok = false,
            }
        }
        ok.then_some(kids)
    }

    /// Report the keys of `args` that `kind` does not take.
    pub(super) fn only_keys(&mut self, args: &Node, allowed: &[&str], kind: &str) {
        let Some(map) = args.as_map() else { return };
        for (k, _) in map {
            if !allowed.contains(&k.name.as_str()) {
                let hint = did_you_mean(&k.name, allowed.iter().copied())
                    .map(|s| format!("did you mean '{s}'?"))
                    .unwrap_or_else(|| format!("'{kind}' takes {}", allowed.join(", ")));
                self.err(&k.loc, format!("'{kind}' has no '{}'", k.name)).hint = Some(hint);
            }
        }
    }

    /// The value of `key` in `args`, or an error that `kind` needs it.
    pub(super) fn required<'n>(&mut self, args: &'n Node, key: &str, at: &Loc, kind: &str) -> Option<&'n Node> {
        if args.as_map().is_none() {
            self.err(&args.loc, format!("'{kind}' takes a mapping, found {}", args.describe()));
            return None;
        }
        let v = args.get(key);
        if v.is_none() {
            self.err(at, format!("'{kind}' needs `{key}:`"));
        }
        v
    }

    /// The arguments of a built-in node.
    /// A built-in leaf's parameters, for [`NodeMeta::params`].
    fn builtin_params(&mut self, b: &Builtin) -> Vec<NodeParam> {
        match b {
            Builtin::Succeed | Builtin::Fail => vec![],
            Builtin::Wait { duration_s } => {
                vec![NodeParam::quantity("duration", &Quantity::new(*duration_s, Dim::TIME))]
            }
            Builtin::Log { text } => vec![NodeParam::text("message", text)],
            Builtin::Set { slot, value } => {
                let key = NodeParam::text("key", self.b.bb().name(*slot));
                let value = match value {
                    Value::Quantity(q) => NodeParam::quantity("value", q),
                    v => NodeParam::text("value", v),
                };
                vec![key, value]
            }
            Builtin::Check { slot, cmp, threshold } => {
                let key = NodeParam::text("key", self.b.bb().name(*slot));
                let op = Cmp::KEYS.iter().find(|(_, c)| c == cmp).map_or("threshold", |(n, _)| n);
                vec![key, NodeParam::quantity(op, threshold)]
            }
        }
    }

    fn builtin(&mut self, kind: &str, args: &Node, scope: &Scope, kloc: &Loc, path: &str) -> Option<Builtin> {
        let is_map = args.as_map().is_some();
        match kind {
            "succeed" => Some(Builtin::Succeed),
            "fail" => Some(Builtin::Fail),
            "wait" => {
                let d = if is_map {
                    self.only_keys(args, &["duration"], "wait");
                    self.required(args, "duration", kloc, "wait")?
                } else {
                    args
                };
                let q = self.quantity_param(d, scope, "duration", Dim::TIME)?;
                if q.si < 0.0 {
                    self.err(&d.loc, "a wait cannot be negative");
                    return None;
                }
                Some(Builtin::Wait { duration_s: q.si })
            }
            "log" => {
                let m = if is_map {
                    self.only_keys(args, &["message"], "log");
                    self.required(args, "message", kloc, "log")?
                } else {
                    args
                };
                let text = m.scalar_text().unwrap_or_default();
                Some(Builtin::Log { text: text.into() })
            }
            "set" => {
                self.only_keys(args, &["key", "value"], "set");
                let key = self.required(args, "key", kloc, "set")?.scalar_text()?;
                let v = self.required(args, "value", kloc, "set")?;
                let value = match self.resolve(v, scope)? {
                    Lit::Quantity(q) => Value::Quantity(q),
                    Lit::Number(x) => Value::Quantity(Quantity::plain(x)),
                    Lit::Bool(b) => Value::Bool(b),
                    Lit::Text(t) => Value::Text(t.into()),
                };
                let ty = value.value_type();
                let slot = self.b.bb().declare(&key, ty);
                self.ports.push(PortUse {
                    key,
                    ty,
                    loc: v.loc.clone(),
                    who: path.to_string(),
                    writes: true,
                    optional: false,
                });
                Some(Builtin::Set { slot, value })
            }
            "check" => {
                let allowed = ["key", "at_least", "at_most", "above", "below"];
                self.only_keys(args, &allowed, "check");
                let key_node = self.required(args, "key", kloc, "check")?;
                let key = key_node.scalar_text()?;
                let cmps: Vec<(Cmp, &Node)> =
                    Cmp::KEYS.iter().filter_map(|(name, c)| args.get(name).map(|n| (*c, n))).collect();
                let [(cmp, tn)] = cmps.as_slice() else {
                    self.err(kloc, "'check' needs exactly one of at_least, at_most, above, below").hint =
                        Some("check: { key: scanned, at_least: 200 mm }".into());
                    return None;
                };
                let threshold = match self.resolve(tn, scope)? {
                    Lit::Quantity(q) => q,
                    Lit::Number(x) => Quantity::plain(x),
                    other => {
                        self.err(&tn.loc, format!("'check' compares with a quantity, found {}", other.describe()));
                        return None;
                    }
                };
                let ty = ValueType::Quantity(threshold.dim);
                let slot = self.b.bb().declare(&key, ty);
                self.ports.push(PortUse {
                    key,
                    ty,
                    loc: key_node.loc.clone(),
                    who: path.to_string(),
                    writes: false,
                    optional: false,
                });
                Some(Builtin::Check { slot, cmp: *cmp, threshold })
            }
            _ => None,
        }
    }
}

/// A skill's checked parameter, for [`NodeMeta::params`].
fn skill_param(name: &str, v: &ParamValue) -> NodeParam {
    match v {
        ParamValue::Quantity(q) => NodeParam::quantity(name, q),
        ParamValue::Count(n) => NodeParam::text(name, n),
        ParamValue::Bool(b) => NodeParam::text(name, b),
        ParamValue::Text(t) => NodeParam::text(name, t),
        ParamValue::File(f) => {
            NodeParam::text(name, f.as_ref().map(|f| f.path.display().to_string()).unwrap_or_default())
        }
    }
}
