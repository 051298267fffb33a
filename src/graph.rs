//! Drawing a procedure's tree: Graphviz dot and Mermaid.

use sonotree_engine::Procedure;
use sonotree_engine::tree::{Kind, Tree};

fn label<W>(t: &Tree<W>, id: u32) -> String {
    let name = &t.meta[id as usize].name;
    let extra = match t.kind(id) {
        Kind::Parallel { success, failure } => format!(" (success {success}, failure {failure})"),
        Kind::Retry { times } | Kind::Repeat { times } => format!(" x{times}"),
        Kind::RepeatUntil { max: Some(m) } => format!(" (max {m})"),
        Kind::Timeout { after_s, .. } => format!(" {after_s} s"),
        _ => String::new(),
    };
    format!("{name}{extra}").replace('"', "'")
}

fn shape<W>(t: &Tree<W>, id: u32) -> &'static str {
    match t.kind(id) {
        Kind::Skill(_) | Kind::Builtin(_) => "box",
        Kind::Guard { .. } => "octagon",
        _ => "ellipse",
    }
}

/// Graphviz dot: procedure guards first, then the tree.
pub fn dot<W>(p: &Procedure<W>) -> String {
    let t = &p.tree;
    let mut out = format!("digraph \"{}\" {{\n  rankdir=TB;\n  node [fontname=\"Helvetica\"];\n", p.name);
    let mut roots: Vec<(String, u32)> = p.guards.iter().map(|g| (format!("guard: {}", g.name), g.condition)).collect();
    roots.extend(p.guards.iter().filter_map(|g| g.reaction.map(|r| (format!("on violation of {}", g.name), r))));
    roots.push(("tree".to_string(), p.root));
    for (i, (title, root)) in roots.iter().enumerate() {
        out += &format!("  subgraph cluster_{i} {{\n    label=\"{}\";\n", title.replace('"', "'"));
        let mut stack = vec![*root];
        while let Some(id) = stack.pop() {
            out += &format!("    n{id} [label=\"{}\", shape={}];\n", label(t, id), shape(t, id));
            for &c in t.children_of(id) {
                out += &format!("    n{id} -> n{c};\n");
                stack.push(c);
            }
        }
        out += "  }\n";
    }
    out + "}\n"
}

/// Mermaid flowchart.
pub fn mermaid<W>(p: &Procedure<W>) -> String {
    let t = &p.tree;
    let mut out = String::from("flowchart TD\n");
    let mut roots: Vec<u32> = p.guards.iter().map(|g| g.condition).collect();
    roots.extend(p.guards.iter().filter_map(|g| g.reaction));
    roots.push(p.root);
    for root in roots {
        let mut stack = vec![root];
        while let Some(id) = stack.pop() {
            let l = label(t, id);
            let node = match shape(t, id) {
                "box" => format!("n{id}[\"{l}\"]"),
                "octagon" => format!("n{id}{{{{\"{l}\"}}}}"),
                _ => format!("n{id}([\"{l}\"])"),
            };
            out += &format!("  {node}\n");
            for &c in t.children_of(id) {
                out += &format!("  n{id} --> n{c}\n");
                stack.push(c);
            }
        }
    }
    out
}
