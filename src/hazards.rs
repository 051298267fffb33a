//! `sonotree hazards`: each hazard of the site's register traced to what
//! controls it: the guards of the procedures (and libraries) that name it,
//! the lint rules that enforce its control, the site limits the register
//! gives it, and the tests tagged with its id that show the control works;
//! then the hazards nothing controls, those no test shows controlled, and
//! the guards that name no hazard.
//!
//! A test is tagged by a doc comment line among those right above its
//! `#[test]` (other attributes may come between):
//!
//! ```text
//! /// hazard: H-FORCE-01, H-DRIVER-01
//! #[test]
//! fn a_force_spike_fires_the_force_guard() { ... }
//! ```
//!
//! found in every `.rs` file under the tests' root (the directory above the
//! register's `config/`, else the current one), but for `target/` and
//! hidden directories.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde_json::{Value as Json, json};
use sonotree_engine::diag::Diagnostics;
use sonotree_engine::hazards::{HazardEntry, HazardRegister};
use sonotree_engine::limits::SiteLimits;
use sonotree_engine::load::{Checked, GuardInfo, check_file, lint_rules};
use sonotree_engine::{LoadOptions, Registry};

/// A guard of a traced file, with the procedure or library it belongs to.
pub struct TracedGuard {
    /// `procedure femoral_doppler_scan`, `library procedures/common/x.yaml`.
    pub owner: String,
    pub guard: GuardInfo,
}

/// A `#[test]` tagged with hazard ids.
#[derive(Debug, Clone, PartialEq)]
pub struct TaggedTest {
    /// The file, relative to the tests' root.
    pub file: String,
    pub name: String,
    pub hazards: Vec<String>,
}

impl TaggedTest {
    /// `tests/sim_faults.rs::a_force_spike_fires_the_force_guard`.
    pub fn id(&self) -> String {
        format!("{}::{}", self.file, self.name)
    }
}

/// What `sonotree hazards` found.
pub struct Trace {
    pub register: Arc<HazardRegister>,
    pub site: SiteLimits,
    pub guards: Vec<TracedGuard>,
    /// Every lint rule and the hazard ids it names.
    pub rules: Vec<(&'static str, &'static [&'static str])>,
    pub tests: Vec<TaggedTest>,
}

/// Trace the procedure and library files `files` (directories: every
/// `.yaml` under them) against the site at `site` (default: config/site.yaml
/// above the first file, else above the current directory) and its
/// register, with the tests under `tests` (default: the directory above the
/// register's `config/`, else the current one). Files that do not load are
/// handed back with their problems.
pub fn trace<W>(
    files: &[PathBuf],
    site: Option<&Path>,
    tests: Option<&Path>,
    reg: &Registry<W>,
) -> Result<(Trace, Vec<Diagnostics>), String> {
    let files = yaml_files(files)?;
    let site_path = match site {
        Some(p) => p.to_path_buf(),
        None => files
            .first()
            .and_then(|f| {
                SiteLimits::find_from(f.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new(".")))
            })
            .or_else(|| SiteLimits::find_from(Path::new(".")))
            .ok_or("no site limits found (config/site.yaml); give one with --site")?,
    };
    let site = SiteLimits::read(&site_path).map_err(|d| d.to_string())?;
    let register = site.hazards.clone().ok_or_else(|| {
        format!(
            "{}: the site has no hazard register; write {} next to it",
            site_path.display(),
            sonotree_engine::hazards::REGISTER_FILE
        )
    })?;
    let opts = LoadOptions { site: Some(site.clone()), overrides: vec![] };
    let mut guards = vec![];
    let mut problems = vec![];
    for f in &files {
        let (owner, found) = match check_file(f, reg, &opts) {
            Ok(Checked::Procedure(p)) => (format!("procedure {}", p.name), p.guard_infos),
            Ok(Checked::Library(lib)) => (format!("library {}", f.display()), lib.guard_infos),
            Err(d) => {
                problems.push(d);
                continue;
            }
        };
        // A subtree used twice puts its guards in the tree twice: listed once.
        let mut seen = BTreeSet::new();
        for g in found {
            if seen.insert(g.loc.to_string()) {
                guards.push(TracedGuard { owner: owner.clone(), guard: g });
            }
        }
    }
    // The workspace: above the register's config/, else here.
    let root = match tests {
        Some(t) => t.to_path_buf(),
        None => register
            .file
            .parent()
            .filter(|d| d.file_name().is_some_and(|n| n == "config"))
            .and_then(Path::parent)
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf(),
    };
    let tests = tagged_tests(&root)?;
    Ok((Trace { register, site, guards, rules: lint_rules().collect(), tests }, problems))
}

/// `files`, with each directory replaced by the `.yaml` files under it (sorted).
fn yaml_files(files: &[PathBuf]) -> Result<Vec<PathBuf>, String> {
    let mut out = vec![];
    for f in files {
        if !f.is_dir() {
            out.push(f.clone());
            continue;
        }
        let mut found = vec![];
        let mut dirs = vec![f.clone()];
        while let Some(dir) = dirs.pop() {
            for entry in std::fs::read_dir(&dir).map_err(|e| format!("{}: {e}", dir.display()))? {
                let p = entry.map_err(|e| format!("{}: {e}", dir.display()))?.path();
                if p.is_dir() {
                    dirs.push(p);
                } else if p.extension().is_some_and(|e| e == "yaml") {
                    found.push(p);
                }
            }
        }
        found.sort();
        out.extend(found);
    }
    Ok(out)
}

/// Every tagged test in the `.rs` files under `root`.
pub fn tagged_tests(root: &Path) -> Result<Vec<TaggedTest>, String> {
    let mut out = vec![];
    let mut dirs = vec![root.to_path_buf()];
    let mut files = vec![];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).map_err(|e| format!("{}: {e}", dir.display()))? {
            let p = entry.map_err(|e| format!("{}: {e}", dir.display()))?.path();
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            if p.is_dir() {
                if name != "target" && !name.starts_with('.') {
                    dirs.push(p);
                }
            } else if name.ends_with(".rs") {
                files.push(p);
            }
        }
    }
    files.sort();
    for p in files {
        // A file that is not UTF-8 text holds no tags.
        let Ok(text) = std::fs::read_to_string(&p) else { continue };
        let rel = p.strip_prefix(root).unwrap_or(&p).display().to_string();
        out.extend(test_tags(&rel, &text));
    }
    Ok(out)
}

/// The tagged tests of one source file.
pub fn test_tags(file: &str, text: &str) -> Vec<TaggedTest> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = vec![];
    for (i, line) in lines.iter().enumerate() {
        if !line.trim_start().starts_with("#[test]") {
            continue;
        }
        let mut hazards = vec![];
        for above in lines[..i].iter().rev().map(|l| l.trim_start()) {
            if let Some(doc) = above.strip_prefix("///") {
                if let Some(ids) = doc.trim().strip_prefix("hazard:") {
                    let ids = ids.split(',').map(str::trim).filter(|s| !s.is_empty()).map(String::from);
                    hazards.splice(0..0, ids);
                }
            } else if !above.starts_with("#[") {
                break;
            }
        }
        let name = lines[i + 1..].iter().take(8).find_map(|l| {
            let at = l.find("fn ")?;
            let rest = &l[at + 3..];
            Some(rest[..rest.find(['(', '<']).unwrap_or(rest.len())].trim().to_string())
        });
        if let Some(name) = name.filter(|_| !hazards.is_empty()) {
            out.push(TaggedTest { file: file.to_string(), name, hazards });
        }
    }
    out
}

impl Trace {
    fn guards_of<'a>(&'a self, id: &'a str) -> impl Iterator<Item = &'a TracedGuard> {
        self.guards.iter().filter(move |g| g.guard.hazards.iter().any(|h| h == id))
    }

    fn rules_of<'a>(&'a self, id: &'a str) -> impl Iterator<Item = &'static str> + 'a {
        self.rules.iter().filter(move |(_, ids)| ids.contains(&id)).map(|(name, _)| *name)
    }

    fn tests_of<'a>(&'a self, id: &'a str) -> impl Iterator<Item = &'a TaggedTest> {
        self.tests.iter().filter(move |t| t.hazards.iter().any(|h| h == id))
    }

    /// The site limits the register gives `h`, with their values.
    fn limits_of(&self, h: &HazardEntry) -> Vec<String> {
        h.limits
            .iter()
            .map(|(n, _)| self.site.get(n).map_or_else(|| n.clone(), |l| format!("{n} {}", l.value)))
            .collect()
    }

    /// A guard, a lint rule or a site limit controls `h`.
    fn controlled(&self, h: &HazardEntry) -> bool {
        self.guards_of(&h.id).next().is_some() || self.rules_of(&h.id).next().is_some() || !h.limits.is_empty()
    }

    pub fn uncontrolled(&self) -> Vec<&HazardEntry> {
        self.register.hazards.iter().filter(|h| !self.controlled(h)).collect()
    }

    /// Hazards with a control that no tagged test shows working.
    pub fn untested(&self) -> Vec<&HazardEntry> {
        self.register.hazards.iter().filter(|h| self.controlled(h) && self.tests_of(&h.id).next().is_none()).collect()
    }

    pub fn guards_without_hazard(&self) -> Vec<&TracedGuard> {
        self.guards.iter().filter(|g| g.guard.hazards.is_empty()).collect()
    }

    /// Ids named by lint rules and tests that the register does not list:
    /// (who, id).
    pub fn unknown_ids(&self) -> Vec<(String, String)> {
        let rules = self.rules.iter().flat_map(|(r, ids)| ids.iter().map(move |id| (format!("lint rule {r}"), *id)));
        let tests =
            self.tests.iter().flat_map(|t| t.hazards.iter().map(move |id| (format!("test {}", t.id()), id.as_str())));
        rules
            .chain(tests)
            .filter(|(_, id)| self.register.get(id).is_none())
            .map(|(who, id)| (who, id.to_string()))
            .collect()
    }

    fn guard_line(g: &TracedGuard) -> String {
        let kind = if g.guard.procedure_level { "procedure guard" } else { "guard" };
        format!("{}: {kind} '{}' ({}) at {}", g.owner, g.guard.name, g.guard.condition, g.guard.loc)
    }

    /// The trace for people.
    pub fn text(&self) -> String {
        let r = &self.register;
        let scale = |words: &[String]| {
            words.iter().enumerate().map(|(i, w)| format!("{} {w}", i + 1)).collect::<Vec<_>>().join(", ")
        };
        let mut s = format!(
            "hazard register {} ({} hazards)\n  severity: {}\n  probability (without the control): {}\n",
            shown(&r.file),
            r.hazards.len(),
            scale(&r.severity_scale),
            scale(&r.probability_scale)
        );
        for h in &r.hazards {
            s.push_str(&format!(
                "\n{}  {}\n  severity {} ({}), probability {} ({})\n  harm: {}\n  risk control: {}\n",
                h.id,
                h.hazard,
                h.severity,
                r.severity_word(h),
                h.probability,
                r.probability_word(h),
                h.harm,
                h.risk_control
            ));
            list(&mut s, "  ", "guards", self.guards_of(&h.id).map(Self::guard_line));
            list(&mut s, "  ", "lint rules", self.rules_of(&h.id).map(String::from));
            list(&mut s, "  ", "site limits", self.limits_of(h).into_iter());
            list(&mut s, "  ", "tests", self.tests_of(&h.id).map(TaggedTest::id));
        }
        let line = |h: &HazardEntry| format!("{}  {}", h.id, h.hazard);
        let summaries: [(&str, Vec<String>); 4] = [
            (
                "Hazards nothing controls (no guard, lint rule or site limit)",
                self.uncontrolled().into_iter().map(line).collect(),
            ),
            ("Hazards with a control that no test shows", self.untested().into_iter().map(line).collect()),
            ("Guards that name no hazard", self.guards_without_hazard().into_iter().map(Self::guard_line).collect()),
            (
                "Hazard ids not in the register",
                self.unknown_ids().into_iter().map(|(who, id)| format!("{id}, named by {who}")).collect(),
            ),
        ];
        for (title, items) in summaries {
            s.push('\n');
            list(&mut s, "", title, items.into_iter());
        }
        s
    }

    /// The trace for tools.
    pub fn json(&self) -> Json {
        let r = &self.register;
        let guard = |g: &TracedGuard| {
            json!({
                "owner": g.owner, "guard": g.guard.name, "path": g.guard.path, "condition": g.guard.condition,
                "at": g.guard.loc.to_string(), "procedure_guard": g.guard.procedure_level, "hazards": g.guard.hazards,
            })
        };
        let ids = |hs: Vec<&HazardEntry>| hs.iter().map(|h| h.id.clone()).collect::<Vec<_>>();
        json!({
            "register": shown(&r.file),
            "scale": { "severity": r.severity_scale, "probability": r.probability_scale },
            "hazards": r.hazards.iter().map(|h| json!({
                "id": h.id, "hazard": h.hazard, "harm": h.harm,
                "severity": h.severity, "severity_word": r.severity_word(h),
                "probability": h.probability, "probability_word": r.probability_word(h),
                "risk_control": h.risk_control,
                "guards": self.guards_of(&h.id).map(guard).collect::<Vec<_>>(),
                "lint_rules": self.rules_of(&h.id).collect::<Vec<_>>(),
                "site_limits": self.limits_of(h),
                "tests": self.tests_of(&h.id).map(TaggedTest::id).collect::<Vec<_>>(),
                "controlled": self.controlled(h),
            })).collect::<Vec<_>>(),
            "uncontrolled": ids(self.uncontrolled()),
            "untested": ids(self.untested()),
            "guards_without_hazard": self.guards_without_hazard().into_iter().map(guard).collect::<Vec<_>>(),
            "unknown_ids": self.unknown_ids().into_iter().map(|(who, id)| json!({ "id": id, "named_by": who })).collect::<Vec<_>>(),
        })
    }
}

/// `p` relative to the current directory when it is under it.
fn shown(p: &Path) -> String {
    let cwd = std::env::current_dir().ok().and_then(|d| d.canonicalize().ok());
    cwd.and_then(|d| p.strip_prefix(d).ok().map(|r| r.display().to_string())).unwrap_or_else(|| p.display().to_string())
}

/// `items` under `title`, one a line indented below it, or `title: none`.
fn list(s: &mut String, indent: &str, title: &str, items: impl Iterator<Item = String>) {
    let items: Vec<String> = items.collect();
    if items.is_empty() {
        s.push_str(&format!("{indent}{title}: none\n"));
        return;
    }
    s.push_str(&format!("{indent}{title}:\n"));
    for i in items {
        s.push_str(&format!("{indent}  {i}\n"));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_test_is_tagged_by_the_doc_lines_right_above_its_test_attribute() {
        let src = "/// Spikes.\n/// hazard: H-FORCE-01, H-DRIVER-01\n#[test]\n#[ignore]\nfn spike() {}\n\n\
                   /// hazard: H-STALE-01\n\n#[test]\nfn detached() {}\n\n\
                   /// hazard: H-CATH-01\nfn not_a_test() {}\n\n#[test]\nfn untagged() {}\n\n\
                   /// hazard: H-A\n#[cfg(unix)]\n/// hazard: H-B\n#[test]\npub fn generic<T>() {}\n";
        let tags = test_tags("tests/x.rs", src);
        let got: Vec<(String, Vec<String>)> = tags.iter().map(|t| (t.id(), t.hazards.clone())).collect();
        let ids = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            got,
            vec![
                ("tests/x.rs::spike".to_string(), ids(&["H-FORCE-01", "H-DRIVER-01"])),
                ("tests/x.rs::generic".to_string(), ids(&["H-A", "H-B"])),
            ]
        );
    }
}
