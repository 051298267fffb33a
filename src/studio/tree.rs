//! The loaded procedure's tree as `/api/check` sends it, for the edit page
//! to draw: procedure guards first, then the tree, walked as
//! [`crate::graph`] walks it for Graphviz.

use serde::Serialize;
use sonotree_engine::Procedure;
use sonotree_engine::tree::{GuardThen, Kind, NodeParam, Tree};
use sonotree_engine::units::{Dim, Quantity};

/// A procedure's guards and tree.
#[derive(Debug, Clone, Serialize)]
pub struct Drawn {
    pub guards: Vec<Guard>,
    pub root: TreeNode,
}

/// A procedure guard (under `guards:`).
#[derive(Debug, Clone, Serialize)]
pub struct Guard {
    pub name: String,
    /// The hazard ids its `hazard:` names, comma-separated; `None` without one.
    pub hazard: Option<String>,
    pub condition: TreeNode,
    pub on_violation: Option<TreeNode>,
}

/// A node: its kind (`sequence`, `guard`, `skill`, `builtin`, ...), its name
/// (the skill's or built-in's, a guard's `name:`, or the keyword), its
/// parameters as the loader resolved them, and its children.
#[derive(Debug, Clone, Serialize)]
pub struct TreeNode {
    /// The node's id in the loaded tree: a rehearsal's statuses are by it.
    pub id: u32,
    /// Its path (`tree/finally/do/sequence[4]/advance`): what a breakpoint names.
    pub path: String,
    pub kind: &'static str,
    pub name: String,
    /// What the node is to its parent, where that has a key in the file
    /// (`while`, `do`, `on_violation`, `condition`, `cleanup`).
    pub role: Option<&'static str>,
    /// The hazard ids a `guard:` node's `hazard:` names.
    pub hazards: Vec<String>,
    pub params: Vec<NodeParam>,
    pub children: Vec<TreeNode>,
}

pub fn drawn<W>(p: &Procedure<W>) -> Drawn {
    let t = &p.tree;
    let guards = p
        .guards
        .iter()
        .map(|g| Guard {
            name: g.name.clone(),
            hazard: (!g.hazards.is_empty()).then(|| g.hazards.join(", ")),
            condition: node(t, g.condition, None),
            on_violation: g.reaction.map(|r| node(t, r, None)),
        })
        .collect();
    Drawn { guards, root: node(t, p.root, None) }
}

fn kind_name(k: &Kind) -> &'static str {
    match k {
        Kind::Sequence => "sequence",
        Kind::ReactiveSequence => "reactive_sequence",
        Kind::Fallback => "fallback",
        Kind::ReactiveFallback => "reactive_fallback",
        Kind::Parallel { .. } => "parallel",
        Kind::Retry { .. } => "retry",
        Kind::Repeat { .. } => "repeat",
        Kind::RepeatUntil { .. } => "repeat_until",
        Kind::Timeout { .. } => "timeout",
        Kind::Invert => "invert",
        Kind::ForceSuccess => "force_success",
        Kind::ForceFailure => "force_failure",
        Kind::RunOnce => "run_once",
        Kind::Guard { .. } => "guard",
        Kind::Finally => "finally",
        Kind::Builtin(_) => "builtin",
        Kind::Skill(_) => "skill",
    }
}

/// A control node's configuration, from its kind.
fn kind_params(k: &Kind) -> Vec<NodeParam> {
    match k {
        Kind::Parallel { success, failure } => {
            vec![NodeParam::text("success", success), NodeParam::text("failure", failure)]
        }
        Kind::Retry { times } | Kind::Repeat { times } => vec![NodeParam::text("times", times)],
        Kind::RepeatUntil { max: Some(m) } => vec![NodeParam::text("max", m)],
        Kind::Timeout { after_s, .. } => vec![NodeParam::quantity("after", &Quantity::new(*after_s, Dim::TIME))],
        Kind::Guard { then: GuardThen::Retry(n), .. } => vec![NodeParam::text("retry", n)],
        _ => vec![],
    }
}

/// The keys a node's children stand under, in order, where the file names them.
fn roles(k: &Kind) -> &'static [&'static str] {
    match k {
        Kind::Guard { .. } => &["while", "do", "on_violation"],
        Kind::RepeatUntil { .. } => &["condition", "do"],
        Kind::Finally => &["do", "cleanup"],
        Kind::Timeout { .. } => &["do"],
        _ => &[],
    }
}

fn node<W>(t: &Tree<W>, id: u32, role: Option<&'static str>) -> TreeNode {
    let meta = &t.meta[id as usize];
    let kind = t.kind(id);
    let mut params = kind_params(kind);
    params.extend(meta.params.iter().cloned());
    let roles = roles(kind);
    let children = t.children_of(id).iter().enumerate().map(|(i, &c)| node(t, c, roles.get(i).copied())).collect();
    TreeNode {
        id,
        path: meta.path.clone(),
        kind: kind_name(kind),
        name: meta.label.clone().unwrap_or_else(|| meta.name.clone()),
        role,
        hazards: meta.hazards.clone(),
        params,
        children,
    }
}
