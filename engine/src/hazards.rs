//! The site's hazard register: `hazards.yaml` next to the site limits
//! (`config/hazards.yaml`), engineer-owned like them. Each hazard has an id,
//! what it is, the harm it can do, its severity and its probability without
//! its control (each on a scale the register states), and its risk control.
//!
//! ```yaml
//! scale:
//!   severity: [negligible, minor, serious, critical, catastrophic]
//!   probability: [improbable, remote, occasional, probable, frequent]
//! hazards:
//!   - id: H-FORCE-01
//!     hazard: Excessive contact force on the patient
//!     harm: Pain, bruising, a vessel pressed shut
//!     severity: 4                 # the 4th word of the severity scale: critical
//!     probability: 3              # without its control: occasional
//!     risk_control: Force guards on every motion in contact
//!     limits: [max_force]         # site limits that control it, if any
//! ```
//!
//! Guards and the safety lint's rules name hazards by id (`hazard:
//! H-FORCE-01`); with a register loaded the loader refuses an id it does not
//! list, and `sonotree hazards` traces each hazard to what controls it.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::diag::{Diagnostic, Diagnostics, Loc, did_you_mean};
use crate::yaml::{self, Node, Yaml};

/// The register's file name, next to the site limits' file.
pub const REGISTER_FILE: &str = "hazards.yaml";

const TOP_KEYS: &[&str] = &["scale", "hazards"];
const SCALE_KEYS: &[&str] = &["severity", "probability"];
const ENTRY_KEYS: &[&str] = &["id", "hazard", "harm", "severity", "probability", "risk_control", "limits"];

/// One hazard of the register.
#[derive(Debug, Clone, PartialEq)]
pub struct HazardEntry {
    pub id: String,
    /// What can go wrong.
    pub hazard: String,
    /// The harm it can do to the patient.
    pub harm: String,
    /// 1-based on the register's severity scale.
    pub severity: usize,
    /// 1-based on the register's probability scale, without the control.
    pub probability: usize,
    pub risk_control: String,
    /// The site limits that control it, each where the register names it.
    pub limits: Vec<(String, Loc)>,
    /// Where its entry starts.
    pub loc: Loc,
}

/// The site's hazards, in the register's order.
#[derive(Debug, Clone, PartialEq)]
pub struct HazardRegister {
    pub file: PathBuf,
    /// The words of the severity scale, least severe first.
    pub severity_scale: Vec<String>,
    /// The words of the probability scale, least likely first.
    pub probability_scale: Vec<String>,
    pub hazards: Vec<HazardEntry>,
}

impl HazardRegister {
    pub fn get(&self, id: &str) -> Option<&HazardEntry> {
        self.hazards.iter().find(|h| h.id == id)
    }

    pub fn ids(&self) -> impl Iterator<Item = &str> {
        self.hazards.iter().map(|h| h.id.as_str())
    }

    /// The severity of `h` as a word of the scale.
    pub fn severity_word(&self, h: &HazardEntry) -> &str {
        self.severity_scale.get(h.severity - 1).map_or("?", String::as_str)
    }

    /// The probability of `h` as a word of the scale.
    pub fn probability_word(&self, h: &HazardEntry) -> &str {
        self.probability_scale.get(h.probability - 1).map_or("?", String::as_str)
    }

    /// The register next to the site limits' file `site`, when there is one.
    pub fn next_to(site: &Path) -> Option<PathBuf> {
        let p = site.parent().unwrap_or(Path::new(".")).join(REGISTER_FILE);
        p.is_file().then_some(p)
    }

    pub fn read(path: &Path) -> Result<HazardRegister, Diagnostics> {
        let (name, text) = crate::diag::read_text(path, "the hazard register")?;
        Self::parse(&name, &text)
    }

    pub fn parse(file: &str, text: &str) -> Result<HazardRegister, Diagnostics> {
        let fname: Arc<str> = file.into();
        let doc = yaml::parse(&fname, text).map_err(|d| Diagnostics(vec![d]))?;
        let mut diags = Diagnostics::default();
        let mut out = HazardRegister {
            file: PathBuf::from(file),
            severity_scale: vec![],
            probability_scale: vec![],
            hazards: vec![],
        };
        if doc.as_map().is_none() {
            return Err(Diagnostics(vec![
                Diagnostic::new(&doc.loc, "a hazard register is a mapping with `scale:` and `hazards:`")
                    .hint("scale:\n  severity: [negligible, minor, serious, critical, catastrophic]\n  probability: [improbable, remote, occasional, probable, frequent]\nhazards:\n  - id: H-FORCE-01\n    ..."),
            ]));
        }
        unknown_keys(&doc, TOP_KEYS, "a hazard register", &mut diags);
        match doc.get("scale") {
            Some(scale) => {
                scale.fields("scale", SCALE_KEYS, &mut diags);
                out.severity_scale = words(scale, "severity", &mut diags);
                out.probability_scale = words(scale, "probability", &mut diags);
            }
            None => {
                diags.error(&doc.loc, "the register states no `scale:`").hint = Some(
                    "scale:\n  severity: [negligible, minor, serious, critical, catastrophic]\n  probability: [improbable, remote, occasional, probable, frequent]"
                        .into(),
                )
            }
        }
        let entries = match doc.get("hazards") {
            Some(h) => match h.as_seq() {
                Some(items) => items,
                None => {
                    diags.error(&h.loc, format!("`hazards:` is a list of hazards, found {}", h.describe())).hint =
                        Some("hazards:\n  - id: H-FORCE-01\n    hazard: ...".into());
                    &[]
                }
            },
            None => {
                diags.error(&doc.loc, "the register lists no `hazards:`");
                &[]
            }
        };
        for item in entries {
            if let Some(h) = entry(item, &out, &mut diags) {
                if let Some(first) = out.get(&h.id) {
                    diags.error(&h.loc, format!("hazard '{}' is listed twice (first at {})", h.id, first.loc));
                    continue;
                }
                out.hazards.push(h);
            }
        }
        if diags.is_empty() { Ok(out) } else { Err(diags.sorted()) }
    }
}

/// Report each key of the mapping `n` (`what`) that is not in `allowed`.
fn unknown_keys(n: &Node, allowed: &[&str], what: &str, diags: &mut Diagnostics) {
    for (k, _) in n.as_map().unwrap_or(&[]) {
        if !allowed.contains(&k.name.as_str()) {
            let hint = did_you_mean(&k.name, allowed.iter().copied())
                .map(|s| format!("did you mean '{s}'?"))
                .unwrap_or_else(|| format!("{what} has the keys {}", allowed.join(", ")));
            diags.error(&k.loc, format!("unknown key '{}' in {what}", k.name)).hint = Some(hint);
        }
    }
}

/// The scale `key` of `scale:`: a list of words, least first.
fn words(scale: &Node, key: &str, diags: &mut Diagnostics) -> Vec<String> {
    let Some(v) = scale.get(key) else {
        diags.error(&scale.loc, format!("`scale:` has no `{key}:`")).hint =
            Some(format!("{key}: [a word for 1, a word for 2, ...]"));
        return vec![];
    };
    let words: Vec<String> = v.as_seq().unwrap_or(&[]).iter().filter_map(Node::as_str).map(String::from).collect();
    if words.is_empty() || words.len() != v.as_seq().map_or(0, <[Node]>::len) {
        diags.error(&v.loc, format!("the {key} scale is a list of words, least first")).hint =
            Some(format!("{key}: [negligible, minor, serious, critical, catastrophic]"));
        return vec![];
    }
    words
}

/// One entry of `hazards:`, or `None` (with its problems in `diags`).
fn entry(item: &Node, reg: &HazardRegister, diags: &mut Diagnostics) -> Option<HazardEntry> {
    if item.as_map().is_none() {
        diags.error(&item.loc, format!("a hazard is a mapping, found {}", item.describe())).hint =
            Some(format!("a hazard has the keys {}", ENTRY_KEYS.join(", ")));
        return None;
    }
    unknown_keys(item, ENTRY_KEYS, "a hazard", diags);
    let before = diags.len();
    let mut text = |key: &str| match item.get(key) {
        Some(v) => match v.as_str().map(str::trim).filter(|t| !t.is_empty()) {
            Some(t) => t.to_string(),
            None => {
                diags.error(&v.loc, format!("a hazard's `{key}:` is text, found {}", v.describe()));
                String::new()
            }
        },
        None => {
            diags.error(&item.loc, format!("a hazard needs `{key}:`"));
            String::new()
        }
    };
    let (id, hazard, harm, risk_control) = (text("id"), text("hazard"), text("harm"), text("risk_control"));
    if id.chars().any(char::is_whitespace) {
        let at = item.get("id").map_or(&item.loc, |v| &v.loc);
        diags.error(at, format!("hazard id '{id}' has spaces")).hint = Some("write an id such as H-FORCE-01".into());
    }
    let severity = rank(item, "severity", &reg.severity_scale, diags);
    let probability = rank(item, "probability", &reg.probability_scale, diags);
    let mut limits = vec![];
    if let Some(l) = item.get("limits") {
        match l.as_seq() {
            Some(names) => {
                for n in names {
                    match n.as_str() {
                        Some(s) => limits.push((s.to_string(), n.loc.clone())),
                        None => diags.push(Diagnostic::new(&n.loc, "a limit is named by its name, e.g. max_force")),
                    }
                }
            }
            None => diags.push(
                Diagnostic::new(&l.loc, "`limits:` lists the site limits that control the hazard")
                    .hint("limits: [max_force]"),
            ),
        }
    }
    (diags.len() == before).then(|| HazardEntry {
        id,
        hazard,
        harm,
        severity,
        probability,
        risk_control,
        limits,
        loc: item.loc.clone(),
    })
}

/// A hazard's `key:`, a rank 1..=len on `scale` (unchecked when the scale
/// itself is broken, which is reported already).
fn rank(item: &Node, key: &str, scale: &[String], diags: &mut Diagnostics) -> usize {
    let Some(v) = item.get(key) else {
        diags.error(&item.loc, format!("a hazard needs `{key}:`"));
        return 0;
    };
    match v.value {
        Yaml::Int(i) if i >= 1 && (scale.is_empty() || i as usize <= scale.len()) => i as usize,
        _ => {
            let words: Vec<String> = scale.iter().enumerate().map(|(i, w)| format!("{} {w}", i + 1)).collect();
            let msg = match v.as_str().and_then(|s| scale.iter().position(|w| w == s)) {
                Some(i) => format!("a hazard's `{key}:` is a rank on the scale: write {} for '{}'", i + 1, scale[i]),
                None if scale.is_empty() => format!("a hazard's `{key}:` is a rank on the {key} scale, from 1"),
                None => format!("a hazard's `{key}:` is a rank 1 to {} on the {key} scale", scale.len()),
            };
            diags.error(&v.loc, msg).hint = Some(format!("the {key} scale: {}", words.join(", ")));
            0
        }
    }
}

/// `name` when it is not an id of the register: the error's message and hint.
pub fn unknown_id(reg: &HazardRegister, name: &str) -> (String, String) {
    let guess = did_you_mean(name, reg.ids()).map(|s| format!(" (did you mean '{s}'?)")).unwrap_or_default();
    let ids: Vec<&str> = reg.ids().collect();
    (format!("unknown hazard '{name}'{guess}"), format!("the site's hazard register lists {}", ids.join(", ")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::limits::{Profile, SiteLimits};

    #[test]
    fn the_shipped_site_reads_its_register_and_profile() {
        let site = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/site.yaml");
        let site = SiteLimits::read(&site).unwrap_or_else(|d| panic!("{d}"));
        assert_eq!(site.profile, Profile::Clinical);
        let reg = site.hazards.expect("config/hazards.yaml");
        let force = reg.get("H-FORCE-01").expect("the force hazard");
        assert_eq!((reg.severity_word(force), reg.probability_word(force)), ("critical", "occasional"));
        assert_eq!(force.limits.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(), ["max_force"]);
    }

    #[test]
    fn a_broken_register_says_where_and_what_to_write() {
        let text = "\
scale:
  severity: [minor, serious]
  probability: [remote, probable]
hazards:
  - { id: H-A, hazard: a, harm: b, severity: 1, probability: 1, risk_control: c }
  - { id: H-A, hazard: a, harm: b, severity: 2, probability: 2, risk_control: c }
  - id: H-B
    hazard: a
    harm: b
    severity: 3
    probability: probable
    risk_control: c
    limts: [max_force]
  - id: H C
    hazard: a
    severity: 1
    probability: 1
    risk_control: c
";
        let e = HazardRegister::parse("h.yaml", text).expect_err("broken").to_string();
        for want in [
            "h.yaml:6:5: hazard 'H-A' is listed twice (first at h.yaml:5:5)",
            "h.yaml:10:15: a hazard's `severity:` is a rank 1 to 2 on the severity scale\n  hint: the severity scale: 1 minor, 2 serious",
            "h.yaml:11:18: a hazard's `probability:` is a rank on the scale: write 2 for 'probable'",
            "h.yaml:13:5: unknown key 'limts' in a hazard (did you mean 'limits'?)",
            "h.yaml:14:5: a hazard needs `harm:`",
            "h.yaml:14:9: hazard id 'H C' has spaces",
        ] {
            assert!(e.contains(want), "{want:?} in:\n{e}");
        }
        // A site limit the site file does not set.
        let dir = std::env::temp_dir().join(format!("sonotree_register_{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::write(dir.join("site.yaml"), "site: t\nlimits:\n  max_force: 10 N\n").expect("site");
        let register = "scale:\n  severity: [minor]\n  probability: [remote]\nhazards:\n  - { id: H-A, hazard: a, harm: b, severity: 1, probability: 1, risk_control: c, limits: [max_forse] }\n";
        std::fs::write(dir.join(REGISTER_FILE), register).expect("register");
        let e = SiteLimits::read(&dir.join("site.yaml")).expect_err("unknown limit").to_string();
        assert!(
            e.contains(":5:91: hazard 'H-A' names the site limit 'max_forse', which the site file does not set (did you mean 'max_force'?)"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
