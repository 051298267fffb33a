//! Diagnostics for people who edit procedure files: `file:line:col: message`,
//! with a hint that says what to write instead, and the name of the safety
//! rule when one was broken.

use std::fmt;
use std::path::Path;
use std::sync::Arc;

/// A place in a source file (1-based line and column).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Loc {
    pub file: Arc<str>,
    pub line: u32,
    pub col: u32,
}

impl fmt::Display for Loc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            // Not in a file (a command-line option): the name alone.
            return write!(f, "{}", self.file);
        }
        write!(f, "{}:{}:{}", self.file, self.line, self.col)
    }
}

/// One problem found in a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostic {
    pub loc: Loc,
    pub message: String,
    pub hint: Option<String>,
    /// The safety rule broken, for lint errors (e.g. `contact-needs-force-guard`).
    pub rule: Option<&'static str>,
    /// A warning: the file loads, but a reader should look (printed by
    /// `check` and at the start of `run`).
    pub warning: bool,
}

impl Diagnostic {
    pub fn new(loc: &Loc, message: impl Into<String>) -> Self {
        Diagnostic { loc: loc.clone(), message: message.into(), hint: None, rule: None, warning: false }
    }

    pub fn hint(mut self, hint: impl Into<String>) -> Self {
        self.hint = Some(hint.into());
        self
    }

    pub fn maybe_hint(mut self, hint: Option<String>) -> Self {
        self.hint = hint;
        self
    }

    pub fn rule(mut self, rule: &'static str) -> Self {
        self.rule = Some(rule);
        self
    }

    pub fn warning(mut self) -> Self {
        self.warning = true;
        self
    }
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let severity = if self.warning { "warning: " } else { "" };
        write!(f, "{}: {severity}{}", self.loc, self.message)?;
        if let Some(rule) = self.rule {
            write!(f, " [rule {rule}]")?;
        }
        if let Some(h) = &self.hint {
            write!(f, "\n  hint: {h}")?;
        }
        Ok(())
    }
}

/// All problems found in one pass, in file order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Diagnostics(pub Vec<Diagnostic>);

impl Diagnostics {
    pub fn push(&mut self, d: Diagnostic) {
        self.0.push(d);
    }
    /// Add an error at `loc` and hand it back, so a hint can be set on it.
    pub fn error(&mut self, loc: &Loc, msg: impl Into<String>) -> &mut Diagnostic {
        self.0.push(Diagnostic::new(loc, msg));
        let last = self.0.len() - 1;
        &mut self.0[last]
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    pub fn len(&self) -> usize {
        self.0.len()
    }
    pub fn iter(&self) -> std::slice::Iter<'_, Diagnostic> {
        self.0.iter()
    }
    /// Sorted by file position, duplicates removed; a did-you-mean hint is
    /// folded into its message, where a reader looks first.
    pub fn sorted(mut self) -> Self {
        for d in &mut self.0 {
            if let Some(h) = d.hint.take_if(|h| h.starts_with("did you mean")) {
                d.message = format!("{} ({h})", d.message);
            }
        }
        self.0.sort_by(|a, b| {
            (a.loc.file.as_ref(), a.loc.line, a.loc.col).cmp(&(b.loc.file.as_ref(), b.loc.line, b.loc.col))
        });
        self.0.dedup();
        self
    }
}

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for d in &self.0 {
            writeln!(f, "{d}")?;
        }
        Ok(())
    }
}

impl std::error::Error for Diagnostics {}

/// The closest candidate to a misspelt name, if one is close enough to be a
/// plausible typo: a match ignoring case first, then the fewest edits (at most
/// a third of the name), then the best Jaro-Winkler similarity above 0.85.
pub fn did_you_mean<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    let candidates: Vec<&'a str> = candidates.into_iter().collect();
    if let Some(c) = candidates.iter().find(|c| c.eq_ignore_ascii_case(name)) {
        return Some(c);
    }
    let max_edits = (name.chars().count() / 3).max(1);
    let by_edits = candidates
        .iter()
        .map(|c| (strsim::levenshtein(name, c), *c))
        .filter(|(d, _)| *d <= max_edits)
        .min_by_key(|(d, _)| *d);
    if let Some((_, c)) = by_edits {
        return Some(c);
    }
    candidates
        .iter()
        .map(|c| (strsim::jaro_winkler(name, c), *c))
        .filter(|(score, _)| *score > 0.85)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| c)
}

/// The text of the file at `path` and its name as diagnostics give it, or
/// a diagnostic at its first line that `what` cannot be read.
pub fn read_text(path: &Path, what: &str) -> Result<(String, String), Diagnostics> {
    let name = path.display().to_string();
    match std::fs::read_to_string(path) {
        Ok(text) => Ok((name, text)),
        Err(e) => {
            let at = Loc { file: name.as_str().into(), line: 1, col: 1 };
            Err(Diagnostics(vec![Diagnostic::new(&at, format!("cannot read {what}: {e}"))]))
        }
    }
}
