//! Guards: the procedure's `guards:`, ticked before the tree every tick, and
//! `guard:` nodes around a subtree. A guard's condition must decide at once,
//! and the hazards it covers hold for everything below it, which the lint
//! checks skill by skill. A guard's `hazard:` names the hazards of the
//! site's register it controls, for its events and `sonotree hazards`.

use super::lint::Site;
use super::params::Scope;
use super::{GuardInfo, Loader, ProcGuard};
use crate::diag::{Loc, did_you_mean};
use crate::hazards::unknown_id;
use crate::skill::{Hazard, RESERVED};
use crate::tree::{GuardThen, Kind};
use crate::yaml::{Key, Node, Yaml};

/// The keys of a procedure guard besides its condition.
const PROC_GUARD_KEYS: &[&str] = &["name", "on_violation", "hazard"];

impl<W> Loader<'_, W> {
    /// The procedure's `guards:`; `cover` gains what their conditions cover.
    pub(super) fn proc_guards(&mut self, g: &Node, scope: &Scope, cover: &mut Vec<Hazard>) -> Vec<ProcGuard> {
        let mut out = vec![];
        let Some(items) = g.as_seq() else {
            self.err(&g.loc, "`guards:` is a list").hint =
                Some("guards:\n  - force_below: { max: $max_force }\n    on_violation: retract".into());
            return out;
        };
        for (i, item) in items.iter().enumerate() {
            let Some(map) = item.as_map() else {
                self.err(&item.loc, "a guard is a condition with `on_violation:`").hint =
                    Some("- force_below: { max: $max_force }\n    on_violation: retract".into());
                continue;
            };
            let mut cond: Option<(&Key, &Node)> = None;
            let mut reaction = None;
            let mut name = None;
            let mut hazards = vec![];
            for (k, v) in map {
                let key = k.name.as_str();
                // Neither a key of a guard nor a condition: a misspelt key.
                let misspelt = (self.reg.get(key).is_none() && !RESERVED.contains(&key))
                    .then(|| did_you_mean(key, PROC_GUARD_KEYS.iter().copied()))
                    .flatten();
                match (key, misspelt) {
                    ("on_violation", _) => reaction = Some(v),
                    ("name", _) => name = v.scalar_text(),
                    ("hazard", _) => hazards = self.hazard_ids(v),
                    (_, Some(guess)) => {
                        self.err(&k.loc, format!("a guard has no '{key}'")).hint =
                            Some(format!("did you mean '{guess}'?"));
                    }
                    _ if cond.is_none() => cond = Some((k, v)),
                    _ => {
                        self.err(&k.loc, format!("a guard has one condition; found '{}' as well", k.name)).hint =
                            Some("put each condition in its own `- ` entry".into());
                    }
                }
            }
            let Some((ck, cv)) = cond else {
                self.err(&item.loc, "a guard needs a condition");
                continue;
            };
            let path = format!("guards[{i}]/{}", ck.name);
            let cnode = Node { loc: ck.loc.clone(), value: Yaml::Map(vec![(ck.clone(), cv.clone())]) };
            self.lint(&Site::GuardCondition { condition: &cnode, skills: self.reg });
            cover.extend(self.covers_of(&cnode));
            self.in_guard += 1;
            let cid = self.node(&cnode, scope, &path, &[]);
            self.in_guard -= 1;
            let Some(cid) = cid else {
                continue;
            };
            let rid = reaction.and_then(|r| self.node(r, scope, &format!("guards[{i}]/on_violation"), &[]));
            let name = name.unwrap_or_else(|| path.clone());
            self.guards.push(GuardInfo {
                name: name.clone(),
                path: path.clone(),
                condition: ck.name.clone(),
                loc: ck.loc.clone(),
                hazards: hazards.clone(),
                procedure_level: true,
            });
            out.push(ProcGuard { name, path, condition: cid, reaction: rid, hazards });
        }
        out
    }

    /// A guard's `hazard:`: one id or a list of them, each in the site's
    /// register when it has one.
    fn hazard_ids(&mut self, v: &Node) -> Vec<String> {
        const EXAMPLE: &str = "hazard: H-FORCE-01, or a list: hazard: [H-FORCE-01, H-DRIVER-01]";
        let items: Vec<&Node> = match &v.value {
            Yaml::Str(_) => vec![v],
            Yaml::Seq(s) if !s.is_empty() => s.iter().collect(),
            Yaml::Seq(_) => {
                self.err(&v.loc, "a guard's `hazard:` lists no hazard").hint = Some(EXAMPLE.into());
                return vec![];
            }
            _ => {
                self.err(
                    &v.loc,
                    format!("a guard's `hazard:` is a hazard id or a list of them, found {}", v.describe()),
                )
                .hint = Some(EXAMPLE.into());
                return vec![];
            }
        };
        let mut ids: Vec<String> = vec![];
        for item in items {
            let Some(id) = item.as_str().map(str::trim).filter(|t| !t.is_empty() && !t.contains(char::is_whitespace))
            else {
                let found = item.as_str().map_or_else(|| item.describe().to_string(), |t| format!("'{t}'"));
                self.err(&item.loc, format!("a hazard id is one word, found {found}")).hint = Some(EXAMPLE.into());
                continue;
            };
            if ids.iter().any(|i| i == id) {
                self.err(&item.loc, format!("hazard '{id}' is named twice"));
                continue;
            }
            if let Some(register) = self.register.clone()
                && register.get(id).is_none()
            {
                let (msg, hint) = unknown_id(&register, id);
                self.err(&item.loc, msg).hint = Some(hint);
                continue;
            }
            ids.push(id.to_string());
        }
        ids
    }

    /// A `guard:` node: its condition covers its `do:`, not its reaction.
    pub(super) fn guard(
        &mut self,
        args: &Node,
        scope: &Scope,
        path: &str,
        cover: &[Hazard],
        kloc: &Loc,
    ) -> Option<u32> {
        self.only_keys(args, &["name", "while", "do", "on_violation", "then", "max_retries", "hazard"], "guard");
        let label = match args.get("name") {
            Some(n) => match n.scalar_text().filter(|t| !t.trim().is_empty()) {
                Some(t) => Some(t),
                None => {
                    self.err(&n.loc, "a guard's `name:` is a short text").hint = Some(
                        "name: artery lost (it names the guard in events, the report and the exit message)".into(),
                    );
                    return None;
                }
            },
            None => None,
        };
        let hazards = args.get("hazard").map(|h| self.hazard_ids(h)).unwrap_or_default();
        let cond = self.required(args, "while", kloc, "guard");
        let body = self.required(args, "do", kloc, "guard");
        let then = match args.get("then").map(|t| (t, t.as_str())) {
            None | Some((_, Some("fail"))) => GuardThen::Fail,
            Some((_, Some("retry"))) => {
                let bound = args.get("max_retries");
                self.lint(&Site::Loop { kind: "guard", bound, at: kloc });
                GuardThen::Retry(self.count_node(bound?, scope, "max_retries")?)
            }
            Some((t, _)) => {
                self.err(&t.loc, "`then:` is retry or fail");
                return None;
            }
        };
        let cond = cond?;
        self.lint(&Site::GuardCondition { condition: cond, skills: self.reg });
        let mut inner = cover.to_vec();
        inner.extend(self.covers_of(cond));
        self.in_guard += 1;
        let c = self.node(cond, scope, &format!("{path}/while"), cover);
        self.in_guard -= 1;
        let d = self.node(body?, scope, &format!("{path}/do"), &inner);
        let r = match args.get("on_violation") {
            Some(r) => Some(self.node(r, scope, &format!("{path}/on_violation"), cover)?),
            None => None,
        };
        let mut kids = vec![c?, d?];
        kids.extend(r);
        let mut meta = self.meta(path, kloc, "guard");
        self.guards.push(GuardInfo {
            name: label.clone().unwrap_or_else(|| path.to_string()),
            path: path.to_string(),
            condition: condition_name(cond),
            loc: kloc.clone(),
            hazards: hazards.clone(),
            procedure_level: false,
        });
        meta.label = label;
        meta.hazards = hazards;
        Some(self.b.node(Kind::Guard { then, has_reaction: r.is_some() }, &kids, meta))
    }

    /// Hazards a guard condition covers: a condition skill's own, or the
    /// union over a sequence of conditions (all must hold). A fallback or
    /// inversion covers nothing: one of its branches may hold without it.
    fn covers_of(&self, n: &Node) -> Vec<Hazard> {
        let Some([(k, v)]) = n.as_map() else {
            return vec![];
        };
        match k.name.as_str() {
            "sequence" | "reactive_sequence" => {
                v.as_seq().unwrap_or(&[]).iter().flat_map(|c| self.covers_of(c)).collect()
            }
            name => self.reg.get(name).map(|e| e.manifest.covers.clone()).unwrap_or_default(),
        }
    }
}

/// The keyword or skill of a condition as written (`force_below`).
fn condition_name(n: &Node) -> String {
    match (n.as_map(), n.as_str()) {
        (Some([(k, _), ..]), _) => k.name.clone(),
        (_, Some(s)) => s.to_string(),
        _ => n.describe().to_string(),
    }
}
