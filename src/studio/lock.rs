//! What a clinician may not change from the studio: the safety guards and
//! the limits. The parts are compared as parsed YAML (values, not text or
//! positions), so that a comment or a re-indented line changes nothing.
//!
//! Locked: `guards:`, `limits:`, `include:` (which brings subtrees and
//! their guards), every `guard:` node of `tree:` and `subtrees:` but what
//! it guards (`do:`), in the order met, and the `params:` values a locked
//! part refers to as `$name`, which move a guard's threshold as much as
//! writing it there would.

use std::collections::BTreeSet;
use std::sync::Arc;

use sonotree_engine::yaml::{self, Node, Yaml};

/// What differs between the locked parts of two texts of a file, one line
/// each; empty when nothing does. A text that is not YAML differs whole.
pub fn changed(before: &str, after: &str) -> Vec<String> {
    let name: Arc<str> = "".into();
    let (Ok(a), Ok(b)) = (yaml::parse(&name, before), yaml::parse(&name, after)) else {
        return vec!["the file (it is not YAML)".into()];
    };
    let mut out = vec![];
    for key in ["guards", "limits", "include"] {
        if !same_opt(a.get(key), b.get(key)) {
            out.push(format!("`{key}:`"));
        }
    }
    let (ga, gb) = (guard_nodes(&a), guard_nodes(&b));
    if ga.len() != gb.len() {
        out.push(format!("the `guard:` nodes ({} before, {} now)", ga.len(), gb.len()));
    } else {
        for ((path, x), (_, y)) in ga.iter().zip(&gb) {
            if !same_guard(x, y) {
                out.push(format!("the `guard:` node at {path}"));
            }
        }
    }
    let param = |doc: &Node, name: &str| doc.get("params").and_then(|p| p.get(name)).cloned();
    for name in guarded(&a, &ga) {
        if !same_opt(param(&a, &name).as_ref(), param(&b, &name).as_ref()) {
            out.push(format!("the parameter `{name}`, which a guard or limit uses"));
        }
    }
    out
}

/// The `params:` a guard or limit of `text` refers to as `$name`: locked
/// for the clinician role (none when the text is not YAML).
pub fn guarded_params(text: &str) -> BTreeSet<String> {
    let name: Arc<str> = "".into();
    match yaml::parse(&name, text) {
        Ok(doc) => guarded(&doc, &guard_nodes(&doc)),
        Err(_) => BTreeSet::new(),
    }
}

/// The names the guards, limits and `guard:` nodes (`guards`) of `doc` use.
fn guarded(doc: &Node, guards: &[(String, &Node)]) -> BTreeSet<String> {
    let mut refs = BTreeSet::new();
    for key in ["guards", "limits"] {
        if let Some(n) = doc.get(key) {
            dollar_refs(n, &mut refs);
        }
    }
    for (_, g) in guards {
        guard_parts(g).into_iter().for_each(|(_, n)| dollar_refs(n, &mut refs));
    }
    refs
}

/// The `guard:` mappings of `tree:` and `subtrees:`, with where they are.
fn guard_nodes(doc: &Node) -> Vec<(String, &Node)> {
    fn walk<'a>(n: &'a Node, path: String, out: &mut Vec<(String, &'a Node)>) {
        match &n.value {
            Yaml::Map(entries) => {
                for (k, v) in entries {
                    let here = format!("{path}/{}", k.name);
                    if k.name == "guard" {
                        out.push((format!("{here} (line {})", k.loc.line), v));
                    }
                    walk(v, here, out);
                }
            }
            Yaml::Seq(items) => {
                for (i, v) in items.iter().enumerate() {
                    walk(v, format!("{path}[{i}]"), out);
                }
            }
            _ => {}
        }
    }
    let mut out = vec![];
    for key in ["tree", "subtrees"] {
        if let Some(n) = doc.get(key) {
            walk(n, key.to_string(), &mut out);
        }
    }
    out
}

/// A `guard:` node's entries but `do:` (the node itself, unnamed, when it
/// is not a mapping).
fn guard_parts(g: &Node) -> Vec<(&str, &Node)> {
    match g.as_map() {
        Some(m) => m.iter().filter(|(k, _)| k.name != "do").map(|(k, v)| (k.name.as_str(), v)).collect(),
        None => vec![("", g)],
    }
}

fn same_guard(a: &Node, b: &Node) -> bool {
    let (x, y) = (guard_parts(a), guard_parts(b));
    x.len() == y.len() && x.iter().zip(&y).all(|((kx, vx), (ky, vy))| kx == ky && same(vx, vy))
}

fn same_opt(a: Option<&Node>, b: Option<&Node>) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(x), Some(y)) => same(x, y),
        _ => false,
    }
}

/// The same value, wherever it is written.
fn same(a: &Node, b: &Node) -> bool {
    match (&a.value, &b.value) {
        (Yaml::Seq(x), Yaml::Seq(y)) => x.len() == y.len() && x.iter().zip(y).all(|(p, q)| same(p, q)),
        (Yaml::Map(x), Yaml::Map(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|((kp, vp), (kq, vq))| kp.name == kq.name && same(vp, vq))
        }
        (x, y) => x == y,
    }
}

/// The names `$name` refers to in the strings under `n`.
fn dollar_refs(n: &Node, out: &mut BTreeSet<String>) {
    match &n.value {
        Yaml::Str(s) => {
            for part in s.split('$').skip(1) {
                let name: String = part.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
                if !name.is_empty() {
                    out.insert(name);
                }
            }
        }
        Yaml::Seq(items) => items.iter().for_each(|v| dollar_refs(v, out)),
        Yaml::Map(entries) => entries.iter().for_each(|(_, v)| dollar_refs(v, out)),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::changed;

    const FILE: &str = "procedure: p
params:
  speed: 6 mm/s   # a comment
  lost_after: 2 s
limits: { max_force: 8 N }
guards:
  - force_below: { max: $max_force }
    on_violation: hold
tree:
  guard:
    while: { tracking_confident: { for_at_most: $lost_after } }
    do: { advance: { speed: $speed } }
";

    #[test]
    fn parameters_layout_and_comments_are_free() {
        assert!(changed(FILE, &FILE.replace("6 mm/s", "4 mm/s")).is_empty());
        assert!(changed(FILE, &FILE.replace("# a comment", "# another")).is_empty());
        assert!(changed(FILE, &FILE.replace("{ max_force: 8 N }", "\n  max_force: 8 N")).is_empty());
    }

    #[test]
    fn guards_limits_and_what_guards_use_are_locked() {
        assert_eq!(changed(FILE, &FILE.replace("8 N", "9 N")), ["`limits:`"]);
        assert_eq!(changed(FILE, &FILE.replace("on_violation: hold", "on_violation: { log: {} }")), ["`guards:`"]);
        let c = changed(FILE, &FILE.replace("lost_after: 2 s", "lost_after: 5 s"));
        assert_eq!(c, ["the parameter `lost_after`, which a guard or limit uses"]);
        let c = changed(FILE, &FILE.replace("for_at_most: $lost_after", "for_at_most: 9 s"));
        assert_eq!(c, ["the `guard:` node at tree/guard (line 10)"]);
    }
}
