//! YAML documents as trees of spanned nodes, parsed by serde-saphyr.
//!
//! The loader walks these nodes instead of deserializing into structs, so
//! that it can report every error in one pass, each at its line and column,
//! with a hint of what to write.

use std::fmt;
use std::sync::Arc;

use serde::de::{Deserialize, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_saphyr::Spanned;

use crate::diag::{Diagnostic, Diagnostics, Loc, did_you_mean};

/// Largest file the loader reads: a procedure is a page or two of YAML, so
/// anything this big is a mistake (a log or a binary passed by accident).
pub const MAX_FILE_BYTES: usize = 1 << 20;

#[derive(Debug, Clone, PartialEq)]
pub enum Yaml {
    Null,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Seq(Vec<Node>),
    /// Keys are strings (procedure files use no other keys), in file order.
    Map(Vec<(Key, Node)>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Key {
    pub name: String,
    pub loc: Loc,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub loc: Loc,
    pub value: Yaml,
}

impl Node {
    /// The entries of the mapping `what:`, each key not in `allowed` (and
    /// a node that is no mapping) reported to `diags` with what to write.
    pub fn fields(&self, what: &str, allowed: &[&str], diags: &mut Diagnostics) -> &[(Key, Node)] {
        let Some(map) = self.as_map() else {
            diags.error(&self.loc, format!("`{what}:` is a mapping, found {}", self.describe())).hint =
                Some(format!("its keys are: {}", allowed.join(", ")));
            return &[];
        };
        for (k, _) in map {
            if !allowed.contains(&k.name.as_str()) {
                let hint = did_you_mean(&k.name, allowed.iter().copied())
                    .map(|s| format!("did you mean '{s}'?"))
                    .unwrap_or_else(|| format!("`{what}:` has the keys {}", allowed.join(", ")));
                diags.error(&k.loc, format!("unknown key '{}' in `{what}:`", k.name)).hint = Some(hint);
            }
        }
        map
    }

    pub fn as_map(&self) -> Option<&[(Key, Node)]> {
        match &self.value {
            Yaml::Map(m) => Some(m),
            _ => None,
        }
    }
    pub fn as_seq(&self) -> Option<&[Node]> {
        match &self.value {
            Yaml::Seq(s) => Some(s),
            _ => None,
        }
    }
    pub fn as_str(&self) -> Option<&str> {
        match &self.value {
            Yaml::Str(s) => Some(s),
            _ => None,
        }
    }
    /// The scalar as it would be written (numbers and booleans as text).
    pub fn scalar_text(&self) -> Option<String> {
        match &self.value {
            Yaml::Str(s) => Some(s.clone()),
            Yaml::Int(i) => Some(i.to_string()),
            Yaml::Float(f) => Some(crate::units::fmt_num(*f)),
            Yaml::Bool(b) => Some(b.to_string()),
            _ => None,
        }
    }
    pub fn is_number(&self) -> bool {
        matches!(self.value, Yaml::Int(_) | Yaml::Float(_))
    }
    /// What kind of YAML value this is, for messages.
    pub fn describe(&self) -> &'static str {
        match self.value {
            Yaml::Null => "nothing",
            Yaml::Bool(_) => "true/false",
            Yaml::Int(_) | Yaml::Float(_) => "a number",
            Yaml::Str(_) => "text",
            Yaml::Seq(_) => "a list",
            Yaml::Map(_) => "a mapping",
        }
    }
    pub fn get(&self, key: &str) -> Option<&Node> {
        self.as_map()?.iter().find(|(k, _)| k.name == key).map(|(_, v)| v)
    }
}

/// Parse one YAML document. Errors carry the file position.
pub fn parse(file: &Arc<str>, text: &str) -> Result<Node, Diagnostic> {
    let at = |line: u64, col: u64| Loc { file: file.clone(), line: line as u32, col: col as u32 };
    if text.len() > MAX_FILE_BYTES {
        return Err(Diagnostic::new(
            &at(1, 1),
            format!(
                "file is {} bytes; procedure and scenario files are limited to {} bytes",
                text.len(),
                MAX_FILE_BYTES
            ),
        )
        .hint("split it with `include:` of files under procedures/common/, or check that this is the file you meant"));
    }
    if let Some((line, col)) = find_tab_indent(text) {
        return Err(Diagnostic::new(&at(line, col), "a tab is used for indentation")
            .hint("YAML indents with spaces only: replace the tab with spaces"));
    }
    let mut options = serde_saphyr::Options::default();
    options.strict_booleans = true;
    let mut budget = serde_saphyr::Budget::default();
    budget.max_aliases = 1_000;
    budget.max_anchors = 1_000;
    budget.max_nodes = 200_000;
    budget.max_depth = 48;
    budget.max_documents = 1;
    options.budget = Some(budget);
    options.alias_limits.max_total_replayed_events = 100_000;
    let parsed: Result<Spanned<Raw>, _> = serde_saphyr::from_str_with_options(text, options);
    match parsed {
        Ok(raw) => Ok(convert(file, raw)),
        Err(e) => {
            let (line, col) = e.location().map(|l| (l.line().max(1), l.column().max(1))).unwrap_or((1, 1));
            let msg = first_line(&e.to_string());
            let hint = if msg.contains("budget") || msg.contains("alias") {
                Some("the file expands to too much data (a YAML alias bomb?); write the tree out without deep aliases")
            } else {
                None
            };
            Err(Diagnostic::new(&at(line, col), format!("malformed YAML: {msg}")).maybe_hint(hint.map(String::from)))
        }
    }
}

/// serde-saphyr's message without its own location prefix and snippet.
fn first_line(msg: &str) -> String {
    let line = msg.lines().next().unwrap_or(msg);
    let line = line.strip_prefix("error: ").unwrap_or(line);
    // "line 1 column 4: while scanning ..." -> "while scanning ..."
    match line.split_once(": ") {
        Some((head, rest)) if head.starts_with("line ") => rest.to_string(),
        _ => line.to_string(),
    }
}

/// A tab in the leading whitespace of a line (YAML forbids tab indentation;
/// saying so beats the parser's generic message).
fn find_tab_indent(text: &str) -> Option<(u64, u64)> {
    for (n, line) in text.lines().enumerate() {
        for (c, ch) in line.chars().enumerate() {
            match ch {
                '\t' => return Some((n as u64 + 1, c as u64 + 1)),
                ' ' => continue,
                _ => break,
            }
        }
    }
    None
}

fn convert(file: &Arc<str>, raw: Spanned<Raw>) -> Node {
    let loc = Loc { file: file.clone(), line: raw.referenced.line() as u32, col: raw.referenced.column() as u32 };
    let value = match raw.value {
        Raw::Null => Yaml::Null,
        Raw::Bool(b) => Yaml::Bool(b),
        Raw::Int(i) => Yaml::Int(i),
        Raw::Float(f) => Yaml::Float(f),
        Raw::Str(s) => Yaml::Str(s),
        Raw::Seq(items) => Yaml::Seq(items.into_iter().map(|i| convert(file, i)).collect()),
        Raw::Map(entries) => Yaml::Map(
            entries
                .into_iter()
                .map(|(k, v)| {
                    let key = Key {
                        name: k.value,
                        loc: Loc {
                            file: file.clone(),
                            line: k.referenced.line() as u32,
                            col: k.referenced.column() as u32,
                        },
                    };
                    (key, convert(file, v))
                })
                .collect(),
        ),
    };
    Node { loc, value }
}

/// The untyped document as serde-saphyr hands it over.
enum Raw {
    Null,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Seq(Vec<Spanned<Raw>>),
    Map(Vec<(Spanned<String>, Spanned<Raw>)>),
}

struct RawVisitor;

impl<'de> Visitor<'de> for RawVisitor {
    type Value = Raw;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a YAML value")
    }
    fn visit_unit<E>(self) -> Result<Raw, E> {
        Ok(Raw::Null)
    }
    fn visit_none<E>(self) -> Result<Raw, E> {
        Ok(Raw::Null)
    }
    fn visit_bool<E>(self, v: bool) -> Result<Raw, E> {
        Ok(Raw::Bool(v))
    }
    fn visit_i64<E>(self, v: i64) -> Result<Raw, E> {
        Ok(Raw::Int(v))
    }
    fn visit_u64<E>(self, v: u64) -> Result<Raw, E> {
        Ok(i64::try_from(v).map(Raw::Int).unwrap_or(Raw::Float(v as f64)))
    }
    fn visit_f64<E>(self, v: f64) -> Result<Raw, E> {
        Ok(Raw::Float(v))
    }
    fn visit_str<E>(self, v: &str) -> Result<Raw, E> {
        Ok(Raw::Str(v.to_string()))
    }
    fn visit_string<E>(self, v: String) -> Result<Raw, E> {
        Ok(Raw::Str(v))
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut a: A) -> Result<Raw, A::Error> {
        let mut items = Vec::new();
        while let Some(x) = a.next_element::<Spanned<Raw>>()? {
            items.push(x);
        }
        Ok(Raw::Seq(items))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut a: A) -> Result<Raw, A::Error> {
        let mut entries = Vec::new();
        while let Some(k) = a.next_key::<Spanned<String>>()? {
            let v = a.next_value::<Spanned<Raw>>()?;
            entries.push((k, v));
        }
        Ok(Raw::Map(entries))
    }
}

impl<'de> Deserialize<'de> for Raw {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Raw, D::Error> {
        d.deserialize_any(RawVisitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(text: &str) -> Result<Node, Diagnostic> {
        parse(&Arc::from("t.yaml"), text)
    }

    #[test]
    fn spans_point_at_values() {
        let n = p("a: 1\nb:\n  c: 5 N\n").unwrap();
        let c = n.get("b").and_then(|b| b.get("c")).unwrap();
        assert_eq!((c.loc.line, c.loc.col), (3, 6));
        assert_eq!(c.as_str(), Some("5 N"));
    }

    #[test]
    fn single_letter_keys_stay_words() {
        let n = p("n: 5\ny: no\n").unwrap();
        assert_eq!(n.get("n").map(|v| v.value.clone()), Some(Yaml::Int(5)));
        assert_eq!(n.get("y").and_then(Node::as_str), Some("no"));
    }

    #[test]
    fn tabs_bombs_and_garbage_are_diagnosed() {
        let e = p("a:\n\tb: 1\n").unwrap_err();
        assert_eq!((e.loc.line, e.loc.col), (2, 1));
        let bomb = "a: &a [x,x,x,x,x,x,x,x,x,x]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a]\nc: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b,*b]\nd: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c,*c]\ne: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d,*d]\nf: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e,*e]\n";
        assert!(p(bomb).is_err());
        assert!(p("a: [1, 2\n").unwrap_err().message.starts_with("malformed YAML"));
        assert!(p(&"x".repeat(MAX_FILE_BYTES + 1)).unwrap_err().message.contains("limited"));
    }
}
