//! Subtrees: definitions (`subtrees:` of a file and its includes), their
//! uses, each expanded in place with its parameters bound, and a library's
//! subtrees checked on their own. A subtree is a node kind a procedure
//! defines, so its name may clash with no keyword or skill.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::files::canonical;
use super::params::{Binding, Scope};
use super::{Loader, SubtreeInfo};
use crate::diag::{Loc, did_you_mean};
use crate::skill::{Hazard, RESERVED};
use crate::yaml::{Key, Node};

/// Largest subtree nesting when expanding uses.
const MAX_SUBTREE_DEPTH: usize = 32;

/// A subtree as defined, expanded at each use.
pub(super) struct SubtreeDef {
    doc: Option<String>,
    params: Vec<(Key, Option<Node>)>,
    tree: Node,
    loc: Loc,
    file: PathBuf,
    /// Definition order, for reports.
    order: usize,
}

impl<W> Loader<'_, W> {
    /// The defined subtrees, in definition order.
    pub(super) fn subtree_infos(&self) -> Vec<SubtreeInfo> {
        let mut v: Vec<(usize, SubtreeInfo)> = self
            .subtrees
            .iter()
            .map(|(name, d)| {
                let params = d
                    .params
                    .iter()
                    .map(|(k, v)| {
                        (k.name.clone(), v.as_ref().map(|n| n.scalar_text().unwrap_or_else(|| n.describe().into())))
                    })
                    .collect();
                let info = SubtreeInfo {
                    name: name.clone(),
                    doc: d.doc.clone(),
                    params,
                    loc: d.loc.clone(),
                    file: d.file.clone(),
                    used: self.used.contains(name),
                };
                (d.order, info)
            })
            .collect();
        v.sort_by_key(|(o, _)| *o);
        v.into_iter().map(|(_, i)| i).collect()
    }

    /// Check each subtree the library `file` defines on its own, in
    /// definition order.
    pub(super) fn library_subtrees(&mut self, file: &Path) {
        let file = canonical(file);
        let mut names: Vec<(usize, String)> =
            self.subtrees.iter().filter(|(_, d)| d.file == file).map(|(n, d)| (d.order, n.clone())).collect();
        names.sort();
        for (_, name) in names {
            self.library_subtree(&name);
        }
    }

    /// Check one subtree of a library on its own: a parameter with a default
    /// has that value; a required one is unknown, so what depends on its
    /// value is checked where a procedure passes one.
    fn library_subtree(&mut self, name: &str) {
        let Some(def) = self.subtrees.get(name) else { return };
        let (params, tree) = (def.params.clone(), def.tree.clone());
        let mut scope: Scope = HashMap::new();
        for (p, default) in &params {
            let lit = match default {
                Some(d) => self.resolve(d, &HashMap::new()),
                None => None,
            };
            scope.insert(p.name.clone(), Binding { lit, loc: p.loc.clone() });
        }
        self.expanding.push(name.to_string());
        self.node(&tree, &scope, &format!("subtrees/{name}"), &Hazard::ALL);
        self.expanding.pop();
    }

    /// The subtrees a file defines, under names no keyword or skill has.
    pub(super) fn subtree_defs(&mut self, st: &Node, file: &Path) {
        let Some(defs) = st.as_map() else {
            self.err(&st.loc, "`subtrees:` is a mapping of name: { params, tree }");
            return;
        };
        for (k, def) in defs {
            if RESERVED.contains(&k.name.as_str()) || self.reg.get(&k.name).is_some() {
                self.err(&k.loc, format!("subtree name '{}' is already a keyword or skill", k.name)).hint =
                    Some("choose another name".into());
                continue;
            }
            if let Some(prev) = self.subtrees.get(&k.name) {
                let at = prev.loc.clone();
                self.err(&k.loc, format!("subtree '{}' is defined twice (also at {at})", k.name));
                continue;
            }
            let Some(tree) = def.get("tree") else {
                self.err(&k.loc, format!("subtree '{}' has no `tree:`", k.name));
                continue;
            };
            for (dk, _) in def.as_map().unwrap_or(&[]) {
                if !["params", "tree", "doc"].contains(&dk.name.as_str()) {
                    self.err(&dk.loc, format!("unknown key '{}' in subtree '{}'", dk.name, k.name)).hint =
                        Some("a subtree has `doc:`, `params:` and `tree:`".into());
                }
            }
            let mut params = vec![];
            if let Some(p) = def.get("params") {
                match p.as_map() {
                    Some(entries) => {
                        for (pk, pv) in entries {
                            let default = if pv.as_str() == Some("required") { None } else { Some(pv.clone()) };
                            params.push((pk.clone(), default));
                        }
                    }
                    None => {
                        self.err(&p.loc, "subtree `params:` is a mapping of name: default (or `required`)");
                    }
                }
            }
            let (file, order) = (canonical(file), self.subtrees.len());
            let doc = def.get("doc").and_then(Node::scalar_text);
            self.subtrees.insert(
                k.name.clone(),
                SubtreeDef { doc, params, tree: tree.clone(), loc: k.loc.clone(), file, order },
            );
        }
    }

    /// A use of subtree `name`: its parameters bound from `args` (or their
    /// defaults), its tree built in place under the guards above the use.
    pub(super) fn subtree_use(
        &mut self,
        name: &str,
        args: &Node,
        scope: &Scope,
        path: &str,
        cover: &[Hazard],
        kloc: &Loc,
    ) -> Option<u32> {
        if self.expanding.iter().any(|s| s == name) {
            let mut cycle = self.expanding.clone();
            cycle.push(name.to_string());
            self.err(kloc, format!("subtree cycle: {}", cycle.join(" -> "))).hint =
                Some("a subtree must not use itself, directly or through others".into());
            return None;
        }
        if self.expanding.len() >= MAX_SUBTREE_DEPTH {
            self.err(kloc, "subtrees nested too deeply");
            return None;
        }
        let def = self.subtrees.get(name)?;
        let (def_params, tree, def_loc) = (def.params.clone(), def.tree.clone(), def.loc.clone());
        let given = args.as_map().unwrap_or(&[]);
        let mut inner: Scope = HashMap::new();
        let mut ok = true;
        for (k, v) in given {
            if !def_params.iter().any(|(p, _)| p.name == k.name) {
                let hint = did_you_mean(&k.name, def_params.iter().map(|(p, _)| p.name.as_str()))
                    .map(|s| format!("did you mean '{s}'?"));
                self.err(&k.loc, format!("subtree '{name}' (defined at {def_loc}) has no parameter '{}'", k.name))
                    .hint = hint;
                ok = false;
                continue;
            }
            let lit = self.resolve(v, scope);
            ok &= lit.is_some();
            // A `$param` passed on keeps where its value was written: errors
            // point there, and a file's path in it is relative to that file
            // (to the current directory when it came from --set).
            let loc = match v.as_str().and_then(|s| s.strip_prefix('$')).and_then(|n| scope.get(n.trim())) {
                Some(outer) => outer.loc.clone(),
                None => v.loc.clone(),
            };
            inner.insert(k.name.clone(), Binding { lit, loc });
        }
        for (p, default) in &def_params {
            if inner.contains_key(&p.name) {
                continue;
            }
            match default {
                Some(d) => {
                    // Defaults may refer to nothing outside the subtree.
                    let lit = self.resolve(d, &HashMap::new());
                    ok &= lit.is_some();
                    inner.insert(p.name.clone(), Binding { lit, loc: d.loc.clone() });
                }
                None => {
                    self.err(kloc, format!("subtree '{name}' needs parameter '{}'", p.name)).hint =
                        Some(format!("add `{}: ...` (declared at {})", p.name, p.loc));
                    ok = false;
                }
            }
        }
        if !ok {
            return None;
        }
        self.used.insert(name.to_string());
        self.expanding.push(name.to_string());
        let r = self.node(&tree, &inner, path, cover);
        self.expanding.pop();
        r
    }
}
