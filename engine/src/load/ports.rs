//! Blackboard types: every port a node reads or writes, renamed with
//! `ports:`, is recorded as it is bound; at the end every reader's entry
//! must have a writer of the same type, and all writers of an entry agree.

use std::collections::HashMap;

use super::Loader;
use crate::diag::{Diagnostic, Loc, did_you_mean};
use crate::skill::{Manifest, Ports};
use crate::value::ValueType;
use crate::yaml::Node;

/// A read or write of a blackboard entry by a node.
pub(super) struct PortUse {
    pub(super) key: String,
    pub(super) ty: ValueType,
    pub(super) loc: Loc,
    pub(super) who: String,
    pub(super) writes: bool,
    /// A read that may find no writer.
    pub(super) optional: bool,
}

impl<W> Loader<'_, W> {
    /// Bind a skill node's ports to blackboard slots, each under its name
    /// or the entry `ports:` maps it to, and record the use.
    pub(super) fn bind_ports(
        &mut self,
        m: &Manifest,
        remap: &HashMap<&str, (String, Loc)>,
        kloc: &Loc,
        path: &str,
    ) -> Ports {
        let mut ports = Ports::default();
        for (spec, writes) in m.reads.iter().map(|p| (p, false)).chain(m.writes.iter().map(|p| (p, true))) {
            let (key, loc) = remap.get(spec.name).cloned().unwrap_or_else(|| (spec.name.to_string(), kloc.clone()));
            let slot = self.b.bb().declare(&key, spec.ty);
            ports.0.insert(spec.name, slot);
            self.ports.push(PortUse { key, ty: spec.ty, loc, who: path.to_string(), writes, optional: spec.optional });
        }
        ports
    }

    /// A node's `ports:`: each port of the manifest to the entry it uses.
    pub(super) fn port_remap<'m>(
        &mut self,
        m: &'m Manifest,
        v: &Node,
        remap: &mut HashMap<&'m str, (String, Loc)>,
    ) -> bool {
        let Some(entries) = v.as_map() else {
            self.err(
                &v.loc,
                "`ports:` maps a port to a blackboard entry, e.g. `ports: { vessel_center: left_center }`",
            );
            return false;
        };
        let mut ok = true;
        for (pk, pv) in entries {
            let Some(spec) = m.reads.iter().chain(&m.writes).find(|p| p.name == pk.name) else {
                let names = m.reads.iter().chain(&m.writes).map(|p| p.name);
                let hint = did_you_mean(&pk.name, names).map(|s| format!("did you mean '{s}'?"));
                self.err(&pk.loc, format!("'{}' has no port '{}'", m.name, pk.name)).hint = hint;
                ok = false;
                continue;
            };
            match pv.scalar_text() {
                Some(key) => {
                    remap.insert(spec.name, (key, pv.loc.clone()));
                }
                None => {
                    self.err(&pv.loc, "a port maps to a blackboard entry name");
                    ok = false;
                }
            }
        }
        ok
    }

    /// Every reader's entry is written somewhere with the same type, and all
    /// writers of an entry agree.
    pub(super) fn check_ports(&mut self) {
        let mut first_writer: HashMap<&str, &PortUse> = HashMap::new();
        for u in self.ports.iter().filter(|u| u.writes) {
            first_writer.entry(u.key.as_str()).or_insert(u);
        }
        let mut out = vec![];
        for u in &self.ports {
            match first_writer.get(u.key.as_str()) {
                // A skill that reads and writes the entry is reported once.
                Some(w) if w.ty != u.ty && out.last().is_none_or(|d: &Diagnostic| d.loc != u.loc) => {
                    let verb = if u.writes { "writes" } else { "reads" };
                    let (who, writer) = (leaf(&u.who), leaf(&w.who));
                    out.push(
                        Diagnostic::new(
                            &u.loc,
                            format!(
                                "'{who}' {verb} '{}' as a {}, but '{writer}' at {} writes it as a {}",
                                u.key, u.ty, w.loc, w.ty
                            ),
                        )
                        .hint("use the same kind of value on both sides, or a different entry name"),
                    );
                }
                None if !u.writes && !u.optional && !self.library => out.push(
                    Diagnostic::new(
                        &u.loc,
                        format!("'{}' reads '{}', but nothing in the procedure writes it", leaf(&u.who), u.key),
                    )
                    .hint(match self.producers(&u.key).as_slice() {
                        [] => "write it first (e.g. with `set:` or a skill that produces it), or fix the entry name"
                            .to_string(),
                        skills => format!(
                            "run a skill that writes it before: {} (or `set:` it), or fix the entry name",
                            skills.iter().map(|s| format!("`{s}`")).collect::<Vec<_>>().join(" or ")
                        ),
                    }),
                ),
                _ => {}
            }
        }
        for d in out {
            self.diags.push(d);
        }
    }

    /// The registered skills whose own port writes `key` (by its default name), sorted.
    fn producers(&self, key: &str) -> Vec<&'static str> {
        let mut skills: Vec<&'static str> = self
            .reg
            .names()
            .filter(|n| self.reg.get(n).is_some_and(|e| e.manifest.writes.iter().any(|p| p.name == key)))
            .collect();
        skills.sort_unstable();
        skills
    }
}

fn leaf(path: &str) -> &str {
    path.rsplit('/').next().unwrap_or(path)
}
