//! The procedure loader: YAML file -> validated, built tree.
//!
//! One pass walks the spanned YAML, checks every name against the skill
//! registry, every value against its declared unit and range, limits
//! against the site limits, blackboard readers against writers and the
//! static safety lint, and reports every problem it finds, each at its
//! `file:line:col`, with a hint of what to write.
//!
//! File shape:
//! ```yaml
//! procedure: name
//! title: text
//! version: 1
//! requires: [arm, probe, force]
//! scenario: femoral_volunteer_1        # default scenario for `sonotree run`
//! include: [common/retract.yaml]        # files defining `subtrees:`
//! params: { contact_force: 5 N }        # referenced as $contact_force
//! limits: { max_force: 8 N }            # may only tighten the site limits
//! guards:                               # checked every tick before the tree
//!   - force_below: { max: $max_force }
//!     on_violation: retract
//! subtrees: { name: { params: {...}, tree: <node> } }
//! tree: <node>
//! ```
//!
//! A file with `subtrees:` (and maybe `include:`) but no `procedure:` or
//! `tree:` is a library: [`check_file`] checks each of its subtrees on its
//! own, with its declared parameters.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::builtins::{Builtin, Cmp};
use crate::diag::{Diagnostic, Diagnostics, Loc, did_you_mean};
use crate::limits::{Bound, SiteLimits, bound_of};
pub use crate::skill::RESERVED;
use crate::skill::{Hazard, Manifest, ParamKind, ParamSpec, ParamValue, Params, Ports, Registry};
pub use crate::tree::ProcGuard;
use crate::tree::{GuardThen, Kind, NodeMeta, Tree, TreeBuilder};
use crate::units::{Dim, Quantity, parse_quantity};
use crate::value::{Value, ValueType};
use crate::yaml::{self, Key, Node, Yaml};

const FILE_KEYS: &[&str] = &[
    "procedure",
    "title",
    "version",
    "requires",
    "scenario",
    "include",
    "params",
    "limits",
    "guards",
    "subtrees",
    "tree",
];

/// Largest include depth (a chain of files including files).
const MAX_INCLUDE_DEPTH: usize = 16;
/// Largest subtree nesting when expanding uses.
const MAX_SUBTREE_DEPTH: usize = 32;
/// Largest number of nodes a procedure may expand to.
const MAX_NODES: usize = 100_000;

/// What the caller adds to the file: site limits and `--set` overrides.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// Site limits; when `None`, `config/site.yaml` is looked up from the
    /// procedure's directory upwards.
    pub site: Option<SiteLimits>,
    /// `name=value` overrides of procedure params.
    pub overrides: Vec<(String, String)>,
}

/// A loaded, validated procedure.
pub struct Procedure<W> {
    pub name: String,
    pub title: Option<String>,
    pub version: Option<String>,
    pub requires: Vec<String>,
    pub scenario: Option<String>,
    pub tree: Tree<W>,
    pub root: u32,
    pub guards: Vec<ProcGuard>,
    /// Effective parameter values as text (after overrides), for reports.
    pub params: BTreeMap<String, String>,
    /// Effective limits (site, tightened by the procedure).
    pub limits: BTreeMap<String, Quantity>,
    /// Every file read: the procedure first, then includes.
    pub files: Vec<PathBuf>,
    /// The procedure file's text.
    pub source: String,
    /// Every subtree defined in the procedure and its includes, and whether the tree uses it.
    pub subtrees: Vec<SubtreeInfo>,
    /// What loads but deserves a look (a target within noise of a guard's
    /// limit); `check` prints them, and `run` before it starts.
    pub warnings: Vec<Diagnostic>,
}

/// A subtree definition, for `check`'s note on included subtrees nothing uses.
#[derive(Debug, Clone)]
pub struct SubtreeInfo {
    pub name: String,
    /// Its `doc:`.
    pub doc: Option<String>,
    /// Its declared parameters with their defaults as written (`None`:
    /// `required`).
    pub params: Vec<(String, Option<String>)>,
    /// Where it is defined.
    pub loc: Loc,
    /// The defining file, canonical, so that definitions reached through
    /// different paths compare equal.
    pub file: PathBuf,
    pub used: bool,
}

/// A checked file of shared subtrees.
#[derive(Debug, Clone)]
pub struct Library {
    /// The subtrees of its includes and its own, in definition order.
    pub subtrees: Vec<SubtreeInfo>,
    /// The number of subtrees the file itself defines.
    pub own: usize,
}

/// What [`check_file`] found a file to be.
pub enum Checked<W> {
    Procedure(Box<Procedure<W>>),
    Library(Library),
}

/// A value as written in a file or passed with `--set`.
#[derive(Debug, Clone, PartialEq)]
enum Lit {
    Quantity(Quantity),
    /// A bare number: fine for counts and plain numbers, a missing unit elsewhere.
    Number(f64),
    Bool(bool),
    Text(String),
}

impl Lit {
    fn from_text(t: &str) -> Lit {
        match t.trim() {
            "true" => return Lit::Bool(true),
            "false" => return Lit::Bool(false),
            _ => {}
        }
        match parse_quantity(t) {
            Ok(q) if q.dim.is_none() && t.trim().parse::<f64>().is_ok() => Lit::Number(q.si),
            Ok(q) => Lit::Quantity(q),
            Err(_) => Lit::Text(t.to_string()),
        }
    }

    fn from_node(n: &Node) -> Option<Lit> {
        match &n.value {
            Yaml::Int(i) => Some(Lit::Number(*i as f64)),
            Yaml::Float(f) => Some(Lit::Number(*f)),
            Yaml::Bool(b) => Some(Lit::Bool(*b)),
            Yaml::Str(s) => Some(Lit::from_text(s)),
            _ => None,
        }
    }

    fn describe(&self) -> String {
        match self {
            Lit::Quantity(q) => format!("a {} ({q})", q.dim),
            Lit::Number(n) => format!("the bare number {}", crate::units::fmt_num(*n)),
            Lit::Bool(b) => format!("{b}"),
            Lit::Text(t) => format!("the word '{t}'"),
        }
    }

    fn text(&self) -> String {
        match self {
            Lit::Quantity(q) => q.to_string(),
            Lit::Number(n) => crate::units::fmt_num(*n),
            Lit::Bool(b) => b.to_string(),
            Lit::Text(t) => t.clone(),
        }
    }
}

/// A named value in scope: where it was defined, for messages.
#[derive(Debug, Clone)]
struct Bound_ {
    lit: Option<Lit>,
    loc: Loc,
}

type Scope = HashMap<String, Bound_>;

struct SubtreeDef {
    doc: Option<String>,
    params: Vec<(Key, Option<Node>)>,
    tree: Node,
    loc: Loc,
    file: PathBuf,
    /// Definition order, for reports.
    order: usize,
}

struct PortUse {
    key: String,
    ty: ValueType,
    loc: Loc,
    who: String,
    writes: bool,
    /// A read that may find no writer.
    optional: bool,
}

struct Loader<'r, W> {
    reg: &'r Registry<W>,
    diags: Diagnostics,
    b: TreeBuilder<W>,
    subtrees: HashMap<String, SubtreeDef>,
    expanding: Vec<String>,
    ports: Vec<PortUse>,
    requires: Option<Vec<String>>,
    requires_loc: Option<Loc>,
    limits: BTreeMap<String, Quantity>,
    files: Vec<PathBuf>,
    nodes: usize,
    /// Names of the subtrees the tree uses.
    used: HashSet<String>,
    /// Checking a library's subtrees on their own: what depends on the
    /// procedure that uses one (its `requires:`, the guards that cover its
    /// hazards, the writers of the entries it reads) is checked there.
    library: bool,
    /// Targets skills hold under a guard's limit, and the quantity
    /// parameters of guard conditions, for [`Loader::margin_warnings`].
    targets: Vec<Held>,
    guard_limits: Vec<Held>,
    /// Inside a guard's condition (procedure guard or `guard: { while: }`).
    in_guard: u32,
    noise: Vec<crate::limits::Limit>,
}

/// A quantity parameter of a skill node, and where its value came from.
struct Held {
    skill: &'static str,
    param: &'static str,
    value: Quantity,
    loc: Loc,
    /// `name` when the value is `$name` (or a fraction of it).
    source: Option<String>,
    /// The guard condition's (skill, parameter) a target is held under.
    under: Option<(&'static str, &'static str)>,
}

/// Load and validate a procedure file.
pub fn load_file<W>(path: &Path, reg: &Registry<W>, opts: &LoadOptions) -> Result<Procedure<W>, Diagnostics> {
    let text = read_text(&path.display().to_string(), path)?;
    load_str(path, &text, reg, &site_for(path, opts)?, &opts.overrides)
}

/// Check a procedure file, or a library file of shared subtrees (one with
/// `subtrees:` but no `procedure:` or `tree:`), whose subtrees are then
/// checked each on its own.
pub fn check_file<W>(path: &Path, reg: &Registry<W>, opts: &LoadOptions) -> Result<Checked<W>, Diagnostics> {
    let fname: Arc<str> = path.display().to_string().into();
    let text = read_text(&fname, path)?;
    let site = site_for(path, opts)?;
    let doc = yaml::parse(&fname, &text).map_err(|d| Diagnostics(vec![d]))?;
    if !is_library(&doc) {
        return load_str(path, &text, reg, &site, &opts.overrides).map(|p| Checked::Procedure(Box::new(p)));
    }
    let mut ld = Loader::new(reg, &site, path);
    ld.library = true;
    for (k, _) in doc.as_map().unwrap_or(&[]) {
        if k.name != "subtrees" && k.name != "include" {
            ld.err(&k.loc, format!("unknown key '{}' in a library file", k.name)).hint =
                Some("a library file has `subtrees:` (and may `include:` others); a procedure also has `procedure:` and `tree:`".into());
        }
    }
    let mut chain = vec![canonical(path)];
    if let Some(inc) = doc.get("include") {
        ld.includes(path, inc, &mut chain, 0);
    }
    let before = ld.subtrees.len();
    if let Some(st) = doc.get("subtrees") {
        ld.subtree_defs(st, path);
    }
    let own = ld.subtrees.len() - before;
    let file = canonical(path);
    let mut names: Vec<(usize, String)> =
        ld.subtrees.iter().filter(|(_, d)| d.file == file).map(|(n, d)| (d.order, n.clone())).collect();
    names.sort();
    for (_, name) in names {
        ld.library_subtree(&name);
    }
    ld.check_ports();
    if !ld.diags.is_empty() {
        return Err(ld.diags.sorted());
    }
    Ok(Checked::Library(Library { subtrees: ld.subtree_infos(), own }))
}

/// A file of shared subtrees: `subtrees:` but no `procedure:` or `tree:`.
fn is_library(doc: &Node) -> bool {
    doc.get("subtrees").is_some() && doc.get("procedure").is_none() && doc.get("tree").is_none()
}

/// The site limits given, or config/site.yaml found above the file.
fn site_for(path: &Path, opts: &LoadOptions) -> Result<SiteLimits, Diagnostics> {
    if let Some(s) = &opts.site {
        return Ok(s.clone());
    }
    match SiteLimits::find_from(path.parent().unwrap_or(Path::new("."))) {
        Some(p) => SiteLimits::read(&p),
        None => Err(Diagnostics(vec![
            Diagnostic::new(&Loc { file: path.display().to_string().into(), line: 1, col: 1 }, "no site limits found")
                .hint("create config/site.yaml above the procedure, or pass --site FILE"),
        ])),
    }
}

fn read_text(name: &str, path: &Path) -> Result<String, Diagnostics> {
    let at = Loc { file: name.into(), line: 1, col: 1 };
    let meta =
        std::fs::metadata(path).map_err(|e| Diagnostics(vec![Diagnostic::new(&at, format!("cannot read: {e}"))]))?;
    if meta.len() as usize > yaml::MAX_FILE_BYTES {
        return Err(Diagnostics(vec![
            Diagnostic::new(
                &at,
                format!("file is {} bytes; procedure files are limited to {} bytes", meta.len(), yaml::MAX_FILE_BYTES),
            )
            .hint(
                "split it with `include:` of files under procedures/common/, or check that this is the file you meant",
            ),
        ]));
    }
    let bytes =
        std::fs::read(path).map_err(|e| Diagnostics(vec![Diagnostic::new(&at, format!("cannot read: {e}"))]))?;
    String::from_utf8(bytes)
        .map_err(|_| Diagnostics(vec![Diagnostic::new(&at, "file is not UTF-8 text").hint("save it as UTF-8 YAML")]))
}

/// Load a procedure from text (`path` names it in messages and anchors includes).
pub fn load_str<W>(
    path: &Path,
    text: &str,
    reg: &Registry<W>,
    site: &SiteLimits,
    overrides: &[(String, String)],
) -> Result<Procedure<W>, Diagnostics> {
    let fname: Arc<str> = path.display().to_string().into();
    let top = Loc { file: fname.clone(), line: 1, col: 1 };
    let doc = yaml::parse(&fname, text).map_err(|d| Diagnostics(vec![d]))?;
    let Some(map) = doc.as_map() else {
        let msg = if matches!(doc.value, Yaml::Null) {
            "file is empty".to_string()
        } else {
            format!("a procedure file is a mapping of keys, found {}", doc.describe())
        };
        return Err(Diagnostics(vec![
            Diagnostic::new(&top, msg).hint("a procedure needs at least `procedure: <name>` and `tree: <node>`"),
        ]));
    };

    if is_library(&doc) {
        let file = path.file_name().map(|f| f.to_string_lossy()).unwrap_or_default();
        return Err(Diagnostics(vec![
            Diagnostic::new(
                &top,
                "this is a library of subtrees (`subtrees:` but no `procedure:` or `tree:`), not a procedure",
            )
            .hint(format!(
                "include it from a procedure (`include: [common/{file}]`); `sonotree check` checks it on its own"
            )),
        ]));
    }
    let mut ld = Loader::new(reg, site, path);

    for (k, _) in map {
        if !FILE_KEYS.contains(&k.name.as_str()) {
            let hint = did_you_mean(&k.name, FILE_KEYS.iter().copied())
                .map(|s| format!("did you mean '{s}'?"))
                .unwrap_or_else(|| format!("a procedure file has the keys {}", FILE_KEYS.join(", ")));
            ld.diags.push(Diagnostic::new(&k.loc, format!("unknown key '{}'", k.name)).hint(hint));
        }
    }
    let get = |k: &str| doc.get(k);

    let name = match get("procedure").and_then(Node::scalar_text) {
        Some(n) => n,
        None => {
            ld.diags.push(
                Diagnostic::new(&top, "missing `procedure: <name>`")
                    .hint("add a first line such as `procedure: femoral_doppler_scan`"),
            );
            String::new()
        }
    };
    let title = get("title").and_then(Node::scalar_text);
    let version = get("version").and_then(Node::scalar_text);
    let scenario = get("scenario").and_then(Node::scalar_text);
    if let Some(r) = get("requires") {
        ld.requires_loc = Some(r.loc.clone());
        match r.as_seq() {
            Some(items) => ld.requires = Some(items.iter().filter_map(Node::scalar_text).collect()),
            None => ld.diags.push(
                Diagnostic::new(&r.loc, "`requires:` is a list of driver capabilities")
                    .hint("requires: [arm, probe, force]"),
            ),
        }
    }

    // Includes, then this file's own subtrees.
    let mut chain = vec![canonical(path)];
    if let Some(inc) = get("include") {
        ld.includes(path, inc, &mut chain, 0);
    }
    if let Some(st) = get("subtrees") {
        ld.subtree_defs(st, path);
    }

    // Limits: the site's, tightened (never loosened) by the procedure.
    if let Some(lim) = get("limits") {
        ld.procedure_limits(lim, site);
    }

    // Params, with --set overrides; limits are referable as params too.
    let mut scope: Scope = ld
        .limits
        .iter()
        .map(|(n, q)| {
            let loc = site.get(n).map(|l| l.loc.clone()).unwrap_or_else(|| top.clone());
            (n.clone(), Bound_ { lit: Some(Lit::Quantity(*q)), loc })
        })
        .collect();
    if let Some(lim) = get("limits").and_then(Node::as_map) {
        for (k, v) in lim {
            if let Some(b) = scope.get_mut(&k.name) {
                b.loc = v.loc.clone();
            }
        }
    }
    if let Some(p) = get("params") {
        ld.params(p, &mut scope);
    }
    let mut params_text = BTreeMap::new();
    for (k, v) in overrides {
        let at = Loc { file: "--set".into(), line: 1, col: 1 };
        match scope.get(k) {
            None => {
                let names: Vec<&str> = scope.keys().map(String::as_str).collect();
                ld.diags.push(
                    Diagnostic::new(&at, format!("--set {k}: the procedure has no parameter '{k}'"))
                        .maybe_hint(did_you_mean(k, names).map(|s| format!("did you mean '{s}'?"))),
                );
            }
            Some(old) => {
                let new = Lit::from_text(v);
                let compatible = match (&old.lit, &new) {
                    (Some(Lit::Quantity(a)), Lit::Quantity(b)) => a.dim == b.dim,
                    (Some(Lit::Quantity(_)), _) => false,
                    _ => true,
                };
                if !compatible {
                    let want = old.lit.as_ref().map(Lit::describe).unwrap_or_default();
                    ld.diags.push(Diagnostic::new(&at, format!("--set {k}={v}: expected a value like {want}")));
                } else {
                    if let (Some(bound), Lit::Quantity(q)) = (bound_of(k), &new)
                        && let Some(site_l) = site.get(k)
                    {
                        ld.check_tighten(k, *q, site_l.value, bound, &at);
                    }
                    // Line 0: shown as the option itself, where to change it.
                    let loc = Loc { file: format!("--set {k}={v}").into(), line: 0, col: 0 };
                    scope.insert(k.clone(), Bound_ { lit: Some(new), loc });
                }
            }
        }
    }
    for (k, b) in &scope {
        if let Some(l) = &b.lit {
            params_text.insert(k.clone(), l.text());
        }
    }
    // Overridden limits are limits too.
    for (k, b) in &scope {
        if let (Some(Lit::Quantity(q)), Some(_)) = (&b.lit, bound_of(k))
            && ld.limits.contains_key(k)
        {
            ld.limits.insert(k.clone(), *q);
        }
    }

    // Guards first: their coverage applies to the whole tree.
    let mut guards = vec![];
    let mut global_cover: Vec<Hazard> = vec![];
    if let Some(g) = get("guards") {
        guards = ld.proc_guards(g, &scope, &mut global_cover);
    }

    let root = match get("tree") {
        Some(t) => ld.node(t, &scope, "tree", &global_cover),
        None => {
            ld.diags.push(
                Diagnostic::new(&top, "missing `tree:`")
                    .hint("add `tree:` with the procedure's steps, e.g. `tree: { sequence: [ ... ] }`"),
            );
            None
        }
    };
    ld.check_ports();

    if !ld.diags.is_empty() {
        return Err(ld.diags.sorted());
    }
    let Some(root) = root else {
        return Err(Diagnostics(vec![Diagnostic::new(&top, "the tree could not be built")]));
    };
    let subtrees = ld.subtree_infos();
    let warnings = ld.margin_warnings(&scope);
    Ok(Procedure {
        name,
        title,
        version,
        requires: ld.requires.unwrap_or_default(),
        scenario,
        tree: ld.b.finish(),
        root,
        guards,
        params: params_text,
        limits: ld.limits,
        subtrees,
        files: ld.files,
        source: text.to_string(),
        warnings,
    })
}

fn canonical(p: &Path) -> PathBuf {
    p.canonicalize().unwrap_or_else(|_| p.to_path_buf())
}

impl<'r, W> Loader<'r, W> {
    fn new(reg: &'r Registry<W>, site: &SiteLimits, path: &Path) -> Self {
        Loader {
            reg,
            diags: Diagnostics::default(),
            b: TreeBuilder::new(),
            subtrees: HashMap::new(),
            expanding: vec![],
            ports: vec![],
            requires: None,
            requires_loc: None,
            limits: site.limits.iter().map(|l| (l.name.clone(), l.value)).collect(),
            files: vec![path.to_path_buf()],
            nodes: 0,
            used: HashSet::new(),
            library: false,
            targets: vec![],
            guard_limits: vec![],
            in_guard: 0,
            noise: site.noise.clone(),
        }
    }

    /// The defined subtrees, in definition order.
    fn subtree_infos(&self) -> Vec<SubtreeInfo> {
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
            scope.insert(p.name.clone(), Bound_ { lit, loc: p.loc.clone() });
        }
        self.expanding.push(name.to_string());
        self.node(
            &tree,
            &scope,
            &format!("subtrees/{name}"),
            &[Hazard::MovesInContact, Hazard::AdvancesCatheter, Hazard::DeliversEnergy],
        );
        self.expanding.pop();
    }

    fn err(&mut self, loc: &Loc, msg: impl Into<String>) -> &mut Diagnostic {
        self.diags.error(loc, msg)
    }

    fn includes(&mut self, from: &Path, inc: &Node, chain: &mut Vec<PathBuf>, depth: usize) {
        let items: Vec<&Node> = match &inc.value {
            Yaml::Seq(s) => s.iter().collect(),
            Yaml::Str(_) => vec![inc],
            _ => {
                self.err(&inc.loc, "`include:` is a list of files").hint =
                    Some("include: [common/retract.yaml]".into());
                return;
            }
        };
        for item in items {
            let Some(rel) = item.as_str() else {
                self.err(&item.loc, "an include is a file path");
                continue;
            };
            let path = from.parent().unwrap_or(Path::new(".")).join(rel);
            let canon = canonical(&path);
            if let Some(pos) = chain.iter().position(|p| *p == canon) {
                let cycle: Vec<String> = chain[pos..]
                    .iter()
                    .chain(std::iter::once(&canon))
                    .map(|p| p.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default())
                    .collect();
                self.err(&item.loc, format!("include cycle: {}", cycle.join(" -> "))).hint =
                    Some("an included file must not include, directly or not, the file that includes it".into());
                continue;
            }
            if self.files.iter().any(|f| canonical(f) == canon) {
                continue; // already included through another path
            }
            if depth >= MAX_INCLUDE_DEPTH {
                self.err(&item.loc, "includes nested too deeply");
                continue;
            }
            let name = path.display().to_string();
            let text = match read_text(&name, &path) {
                Ok(t) => t,
                Err(d) => {
                    let msg = d.0.first().map(|d| d.message.clone()).unwrap_or_default();
                    self.err(&item.loc, format!("cannot include '{rel}': {msg}"));
                    continue;
                }
            };
            self.files.push(path.clone());
            let fname: Arc<str> = name.into();
            let doc = match yaml::parse(&fname, &text) {
                Ok(d) => d,
                Err(d) => {
                    self.diags.push(d);
                    continue;
                }
            };
            let Some(map) = doc.as_map() else {
                self.err(&doc.loc, "an included file is a mapping with `subtrees:`");
                continue;
            };
            for (k, _) in map {
                if k.name != "subtrees" && k.name != "include" {
                    self.err(&k.loc, format!("unknown key '{}' in an included file", k.name)).hint =
                        Some("an included file has `subtrees:` (and may `include:` others)".into());
                }
            }
            chain.push(canon);
            if let Some(inner) = doc.get("include") {
                self.includes(&path, inner, chain, depth + 1);
            }
            chain.pop();
            if let Some(st) = doc.get("subtrees") {
                self.subtree_defs(st, &path);
            }
        }
    }

    fn subtree_defs(&mut self, st: &Node, file: &Path) {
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

    fn check_tighten(&mut self, name: &str, value: Quantity, site: Quantity, bound: Bound, at: &Loc) {
        if value.dim != site.dim {
            self.err(at, format!("limit '{name}' is a {}, found a {}", site.dim, value.dim)).hint =
                Some(format!("write it in {} (the site limit is {site})", site.dim.preferred_unit()));
            return;
        }
        match bound {
            Bound::Upper if value.si > site.si => {
                self.err(at, format!("{name} {value} exceeds the site limit {site}")).hint =
                    Some(format!("a procedure may only tighten site limits: use at most {site}"));
            }
            Bound::Lower if value.si < site.si => {
                self.err(at, format!("{name} {value} is below the site limit {site}")).hint =
                    Some(format!("a procedure may only tighten site limits: use at least {site}"));
            }
            _ => {}
        }
    }

    fn procedure_limits(&mut self, lim: &Node, site: &SiteLimits) {
        let Some(entries) = lim.as_map() else {
            self.err(&lim.loc, "`limits:` is a mapping of name: value").hint =
                Some("limits: { max_force: 8 N }".into());
            return;
        };
        for (k, v) in entries {
            let Some(site_l) = site.get(&k.name) else {
                let names: Vec<&str> = site.limits.iter().map(|l| l.name.as_str()).collect();
                let hint = did_you_mean(&k.name, names.iter().copied())
                    .map(|s| format!("did you mean '{s}'?"))
                    .unwrap_or_else(|| format!("the site defines: {}", names.join(", ")));
                self.err(&k.loc, format!("unknown limit '{}'", k.name)).hint = Some(hint);
                continue;
            };
            let Some(q) = self.quantity_literal(v, site_l.value.dim, &k.name) else {
                continue;
            };
            if let Some(bound) = bound_of(&k.name) {
                self.check_tighten(&k.name, q, site_l.value, bound, &v.loc);
            }
            self.limits.insert(k.name.clone(), q);
        }
    }

    /// A literal quantity of the given dimension, or a diagnostic.
    fn quantity_literal(&mut self, v: &Node, dim: Dim, name: &str) -> Option<Quantity> {
        match Lit::from_node(v) {
            Some(Lit::Quantity(q)) if q.dim == dim => Some(q),
            Some(Lit::Quantity(q)) => {
                self.err(&v.loc, format!("'{name}' is a {dim}, found a {} ({q})", q.dim)).hint =
                    Some(format!("write it in {}", dim.preferred_unit()));
                None
            }
            Some(Lit::Number(n)) if dim.is_none() => Some(Quantity::plain(n)),
            Some(Lit::Number(n)) => {
                let unit = dim.preferred_unit();
                self.err(
                    &v.loc,
                    format!(
                        "'{name}: {}' has no unit (write {} {unit})",
                        crate::units::fmt_num(n),
                        crate::units::fmt_num(n)
                    ),
                )
                .hint = Some(format!("'{name}' is a {dim}"));
                None
            }
            _ => {
                self.err(&v.loc, format!("'{name}' needs a {dim}, found {}", v.describe())).hint =
                    Some(format!("write a number and a unit, e.g. 5 {}", dim.preferred_unit()));
                None
            }
        }
    }

    fn params(&mut self, p: &Node, scope: &mut Scope) {
        let Some(entries) = p.as_map() else {
            self.err(&p.loc, "`params:` is a mapping of name: value").hint =
                Some("params: { contact_force: 5 N }".into());
            return;
        };
        for (k, v) in entries {
            if scope.contains_key(&k.name) && self.limits.contains_key(&k.name) {
                self.err(&k.loc, format!("'{}' is a limit; set it under `limits:`", k.name));
                continue;
            }
            match Lit::from_node(v) {
                Some(lit) => {
                    scope.insert(k.name.clone(), Bound_ { lit: Some(lit), loc: v.loc.clone() });
                }
                None => {
                    self.err(&v.loc, format!("param '{}' needs a single value, found {}", k.name, v.describe()));
                }
            }
        }
    }

    fn proc_guards(&mut self, g: &Node, scope: &Scope, cover: &mut Vec<Hazard>) -> Vec<ProcGuard> {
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
            for (k, v) in map {
                match k.name.as_str() {
                    "on_violation" => reaction = Some(v),
                    "name" => name = v.scalar_text(),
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
            self.require_condition(&cnode);
            cover.extend(self.covers_of(&cnode));
            self.in_guard += 1;
            let cid = self.node(&cnode, scope, &path, &[]);
            self.in_guard -= 1;
            let Some(cid) = cid else {
                continue;
            };
            let rid = reaction.and_then(|r| self.node(r, scope, &format!("guards[{i}]/on_violation"), &[]));
            out.push(ProcGuard { name: name.unwrap_or_else(|| path.clone()), path, condition: cid, reaction: rid });
        }
        out
    }

    /// Hazards a guard condition covers: a condition skill's own, or the
    /// union over a sequence of conditions (all must hold). A fallback or
    /// inversion covers nothing: one of its branches may hold without it.
    fn covers_of(&self, n: &Node) -> Vec<Hazard> {
        let Some((k, v)) = single_entry(n) else {
            return vec![];
        };
        match k.name.as_str() {
            "sequence" | "reactive_sequence" => {
                v.as_seq().unwrap_or(&[]).iter().flat_map(|c| self.covers_of(c)).collect()
            }
            name => self.reg.get(name).map(|e| e.manifest.covers.clone()).unwrap_or_default(),
        }
    }

    /// Guard conditions must decide at once: condition skills, `check`,
    /// `succeed`/`fail`, and sequences, fallbacks and inversions of those.
    fn require_condition(&mut self, n: &Node) {
        let (name, loc, args) = match (single_entry(n), n.as_str()) {
            (Some((k, v)), _) => (k.name.as_str(), &k.loc, Some(v)),
            (None, Some(s)) => (s, &n.loc, None),
            _ => return,
        };
        match name {
            "sequence" | "reactive_sequence" | "fallback" | "reactive_fallback" => {
                for c in args.and_then(Node::as_seq).unwrap_or(&[]) {
                    self.require_condition(c);
                }
            }
            "invert" => {
                if let Some(v) = args {
                    self.require_condition(v.get("do").unwrap_or(v));
                }
            }
            "check" | "succeed" | "fail" => {}
            other => {
                if let Some(e) = self.reg.get(other)
                    && !e.manifest.condition
                {
                    let d = Diagnostic::new(
                        loc,
                        format!("'{other}' is an action, not a condition; a guard needs a condition"),
                    )
                    .hint("use a condition such as force_below or check")
                    .rule("guard-needs-condition");
                    self.diags.push(d);
                } else if RESERVED.contains(&other) {
                    let d = Diagnostic::new(loc, format!("'{other}' cannot be a guard condition"))
                        .hint("a guard condition is a condition skill, check, or a sequence/fallback of them")
                        .rule("guard-needs-condition");
                    self.diags.push(d);
                }
            }
        }
    }

    fn count_node(&mut self, n: &Node, scope: &Scope, what: &str) -> Option<u32> {
        let lit = self.resolve(n, scope)?;
        match lit {
            Lit::Number(x) if x >= 0.0 && x.fract() == 0.0 && x <= u32::MAX as f64 => Some(x as u32),
            other => {
                self.err(&n.loc, format!("'{what}' is a whole number, found {}", other.describe()));
                None
            }
        }
    }

    /// A scalar, with `$name` replaced by the parameter's value, and
    /// `F of $name` (`90 % of $contact_force`) by that fraction of it, so a
    /// threshold follows the parameter it derives from, `--set` included.
    fn resolve(&mut self, n: &Node, scope: &Scope) -> Option<Lit> {
        if let Some(s) = n.as_str() {
            if let Some(name) = s.strip_prefix('$') {
                return self.lookup(name, n, scope);
            }
            if let Some((factor, name)) = s.split_once(" of ")
                && let Some(name) = name.trim().strip_prefix('$')
            {
                return self.fraction_of(factor.trim(), name, n, scope);
            }
        }
        match Lit::from_node(n) {
            Some(l) => Some(l),
            None => {
                self.err(&n.loc, format!("expected a single value, found {}", n.describe()));
                None
            }
        }
    }

    /// Remember a node's targets held under a guard's limit, and, inside a
    /// guard's condition, its quantity parameters (the limits).
    fn note_held(&mut self, m: &Manifest, params: &Params, args: &Node, kloc: &Loc) {
        for spec in &m.params {
            let Some(ParamValue::Quantity(q)) = params.0.get(spec.name) else { continue };
            if spec.held_under.is_none() && self.in_guard == 0 {
                continue;
            }
            let given = args.get(spec.name);
            let held = Held {
                skill: m.name,
                param: spec.name,
                value: *q,
                loc: given.map_or_else(|| kloc.clone(), |g| g.loc.clone()),
                source: given
                    .and_then(Node::as_str)
                    .and_then(|s| s.rsplit_once('$'))
                    .map(|(_, name)| name.trim().to_string()),
                under: spec.held_under,
            };
            if spec.held_under.is_some() {
                self.targets.push(held);
            } else {
                self.guard_limits.push(held);
            }
        }
    }

    /// Warnings for targets held within noise of a guard's limit: above the
    /// limit less the larger of three standard deviations of the site's
    /// noise for that quantity and a tenth of the limit, noise alone trips
    /// the guard (an 8 N contact force under an 8 N force guard).
    fn margin_warnings(&self, scope: &Scope) -> Vec<Diagnostic> {
        let mut out = vec![];
        for t in &self.targets {
            let Some((skill, param)) = t.under else { continue };
            let limit = self
                .guard_limits
                .iter()
                .filter(|g| g.skill == skill && g.param == param && g.value.dim == t.value.dim)
                .min_by(|a, b| a.value.si.total_cmp(&b.value.si));
            let Some(g) = limit else { continue };
            let sigma = self.noise.iter().find(|n| n.value.dim == t.value.dim).map(|n| n.value);
            let margin_si = (3.0 * sigma.map_or(0.0, |s| s.si)).max(0.1 * g.value.si.abs());
            let most = Quantity::new(g.value.si - margin_si, t.value.dim);
            if t.value.si <= most.si {
                continue;
            }
            let margin = Quantity::new(margin_si, t.value.dim);
            let noise = match sigma {
                Some(s) => format!("the sensor's noise ({s}, one standard deviation)"),
                None => "noise".to_string(),
            };
            let origin = t
                .source
                .as_ref()
                .and_then(|n| scope.get(n).map(|b| format!(" (${n} is set at {})", b.loc)))
                .unwrap_or_default();
            let set = match &t.source {
                Some(n) => format!("set {n} to at most {most}"),
                None => format!("set '{}' of '{}' to at most {most}", t.param, t.skill),
            };
            let raise = match &g.source {
                Some(n) => format!("raise {n}"),
                None => format!("raise '{}' of '{skill}' at {}", g.param, g.loc),
            };
            out.push(
                Diagnostic::new(
                    &t.loc,
                    format!(
                        "'{}' of '{}' is {}, within {margin} of the guard limit {} ('{param}' of '{skill}' at {}): {noise} alone can trip the guard{origin}",
                        t.param, t.skill, t.value, g.value, g.loc
                    ),
                )
                .hint(format!("{set} or {raise}"))
                .rule("target-within-noise-of-guard")
                .warning(),
            );
        }
        out.sort_by_key(|d| (d.loc.line, d.loc.col));
        out.dedup();
        out
    }

    fn lookup(&mut self, name: &str, n: &Node, scope: &Scope) -> Option<Lit> {
        match scope.get(name) {
            Some(Bound_ { lit: Some(l), .. }) => Some(l.clone()),
            Some(Bound_ { lit: None, .. }) => None,
            None => {
                let names: Vec<&str> = scope.keys().map(String::as_str).collect();
                let hint = did_you_mean(name, names.iter().copied())
                    .map(|s| format!("did you mean '${s}'?"))
                    .unwrap_or_else(|| format!("declare it under `params:` (e.g. `{name}: 5 N`)"));
                self.err(&n.loc, format!("unknown parameter '${name}'")).hint = Some(hint);
                None
            }
        }
    }

    /// `factor of $name`: the factor is a plain number or a percentage, the
    /// parameter a quantity; the result has the parameter's unit.
    fn fraction_of(&mut self, factor: &str, name: &str, n: &Node, scope: &Scope) -> Option<Lit> {
        let text = n.as_str().unwrap_or_default();
        let f = match parse_quantity(factor) {
            Ok(q) if q.dim.is_none() && q.si >= 0.0 => q.si,
            Ok(q) if q.dim.is_none() => {
                self.err(&n.loc, format!("'{text}': a fraction cannot be negative")).hint =
                    Some(format!("write a percentage, e.g. `90 % of ${name}`"));
                return None;
            }
            Ok(q) => {
                self.err(&n.loc, format!("'{text}': the part before `of` is a fraction, found a {} ({q})", q.dim))
                    .hint =
                    Some(format!("write a percentage or a plain factor, e.g. `90 % of ${name}` or `0.9 of ${name}`"));
                return None;
            }
            Err(e) => {
                self.err(&n.loc, format!("'{text}': the part before `of` does not parse: {e}")).hint =
                    Some(format!("write a percentage, e.g. `90 % of ${name}`"));
                return None;
            }
        };
        match self.lookup(name, n, scope)? {
            Lit::Quantity(q) => Some(Lit::Quantity(Quantity::new(f * q.si, q.dim))),
            Lit::Number(x) => Some(Lit::Number(f * x)),
            other => {
                self.value_err(n, scope, format!("'{text}': ${name} is {}, not a quantity", other.describe())).hint =
                    Some("take a fraction of a parameter with a value and a unit (e.g. `contact_force: 5 N`)".into());
                None
            }
        }
    }

    fn meta(&self, path: &str, loc: &Loc, name: &str) -> NodeMeta {
        NodeMeta { path: path.to_string(), loc: loc.clone(), name: name.to_string(), label: None, measures: None }
    }

    /// Build one tree node (and its subtree); `cover` are the hazards the
    /// guards on the path from the root cover.
    fn node(&mut self, n: &Node, scope: &Scope, path: &str, cover: &[Hazard]) -> Option<u32> {
        self.nodes += 1;
        if self.nodes > MAX_NODES {
            if self.nodes == MAX_NODES + 1 {
                self.err(&n.loc, format!("the procedure expands to more than {MAX_NODES} nodes"));
            }
            return None;
        }
        let empty = Node { loc: n.loc.clone(), value: Yaml::Map(vec![]) };
        let (kloc, kind, args) = match &n.value {
            Yaml::Str(s) => (n.loc.clone(), s.clone(), &empty),
            Yaml::Map(m) if m.len() == 1 => (m[0].0.loc.clone(), m[0].0.name.clone(), &m[0].1),
            Yaml::Map(m) if m.is_empty() => {
                self.err(&n.loc, "empty node").hint =
                    Some("a node is `name: { params }`, e.g. `wait: { duration: 1 s }`".into());
                return None;
            }
            Yaml::Map(m) => {
                let keys: Vec<&str> = m.iter().map(|(k, _)| k.name.as_str()).collect();
                self.err(&m[1].0.loc, format!("a node has exactly one key, found {}", keys.join(", "))).hint =
                    Some("put each step in its own `- ` list entry, and a skill's parameters inside its braces".into());
                return None;
            }
            _ => {
                self.err(&n.loc, format!("expected a node, found {}", n.describe())).hint =
                    Some("a node is `name: { params }` or a list entry under sequence/fallback".into());
                return None;
            }
        };
        let path = format!("{path}/{kind}");
        match kind.as_str() {
            "sequence" | "reactive_sequence" | "fallback" | "reactive_fallback" => {
                let k = match kind.as_str() {
                    "sequence" => Kind::Sequence,
                    "reactive_sequence" => Kind::ReactiveSequence,
                    "fallback" => Kind::Fallback,
                    _ => Kind::ReactiveFallback,
                };
                let kids = self.children_list(args, scope, &path, cover, &kind)?;
                Some(self.b.node(k, &kids, self.meta(&path, &kloc, &kind)))
            }
            "parallel" => {
                let list = args.get("children");
                self.only_keys(args, &["children", "success", "failure"], "parallel");
                let Some(list) = list else {
                    self.err(&kloc, "parallel needs `children:`").hint =
                        Some("parallel: { success: 1, children: [ ... ] }".into());
                    return None;
                };
                let kids = self.children_list(list, scope, &path, cover, "parallel")?;
                let n_kids = kids.len() as u32;
                let success = match args.get("success") {
                    Some(s) => self.count_node(s, scope, "success")?,
                    None => n_kids,
                };
                let failure = match args.get("failure") {
                    Some(s) => self.count_node(s, scope, "failure")?,
                    None => 1,
                };
                if success == 0 || success > n_kids || failure == 0 || failure > n_kids {
                    self.err(&kloc, format!("parallel thresholds must be between 1 and its {n_kids} children (success {success}, failure {failure})"));
                    return None;
                }
                Some(self.b.node(Kind::Parallel { success, failure }, &kids, self.meta(&path, &kloc, &kind)))
            }
            "invert" | "force_success" | "force_failure" | "run_once" => {
                let body = args.get("do").unwrap_or(args);
                let c = self.node(body, scope, &path, cover)?;
                let k = match kind.as_str() {
                    "invert" => Kind::Invert,
                    "force_success" => Kind::ForceSuccess,
                    "force_failure" => Kind::ForceFailure,
                    _ => Kind::RunOnce,
                };
                Some(self.b.node(k, &[c], self.meta(&path, &kloc, &kind)))
            }
            "retry" | "repeat" => {
                self.only_keys(args, &["times", "do"], &kind);
                let body = self.required(args, "do", &kloc, &kind)?;
                let times = match args.get("times") {
                    Some(t) => self.count_node(t, scope, "times"),
                    None => {
                        self.diags.push(
                            Diagnostic::new(&kloc, format!("'{kind}' has no bound"))
                                .hint(format!("give it `times:` (e.g. `{kind}: {{ times: 3, do: ... }}`)"))
                                .rule("loop-needs-bound"),
                        );
                        None
                    }
                };
                let c = self.node(body, scope, &path, cover)?;
                let times = times?;
                if times == 0 {
                    self.err(&kloc, format!("'{kind}' with `times: 0` never runs its child"));
                    return None;
                }
                let k = if kind == "retry" { Kind::Retry { times } } else { Kind::Repeat { times } };
                Some(self.b.node(k, &[c], self.meta(&path, &kloc, &kind)))
            }
            "repeat_until" => {
                self.only_keys(args, &["condition", "do", "max"], "repeat_until");
                let cond = self.required(args, "condition", &kloc, "repeat_until");
                let body = self.required(args, "do", &kloc, "repeat_until");
                let max = match args.get("max") {
                    Some(m) => Some(self.count_node(m, scope, "max")?),
                    None => None,
                };
                let c = self.node(cond?, scope, &format!("{path}/condition"), cover);
                let d = self.node(body?, scope, &format!("{path}/do"), cover);
                Some(self.b.node(Kind::RepeatUntil { max }, &[c?, d?], self.meta(&path, &kloc, &kind)))
            }
            "timeout" => {
                self.only_keys(args, &["after", "do"], "timeout");
                let after = self.required(args, "after", &kloc, "timeout");
                let body = self.required(args, "do", &kloc, "timeout");
                let after_s = after.and_then(|a| self.quantity_param(a, scope, "after", Dim::TIME));
                let c = self.node(body?, scope, &path, cover)?;
                let until = self.b.waited_condition(c);
                Some(self.b.node(Kind::Timeout { after_s: after_s?.si, until }, &[c], self.meta(&path, &kloc, &kind)))
            }
            "guard" => self.guard(args, scope, &path, cover, &kloc),
            "finally" => {
                self.only_keys(args, &["do", "cleanup"], "finally");
                let body = self.required(args, "do", &kloc, "finally");
                let cleanup = self.required(args, "cleanup", &kloc, "finally");
                let d = self.node(body?, scope, &format!("{path}/do"), cover);
                let c = self.node(cleanup?, scope, &format!("{path}/cleanup"), cover);
                Some(self.b.node(Kind::Finally, &[d?, c?], self.meta(&path, &kloc, &kind)))
            }
            "succeed" | "fail" | "wait" | "set" | "check" | "log" => {
                let b = self.builtin(&kind, args, scope, &kloc, &path)?;
                let mut meta = self.meta(&path, &kloc, &kind);
                if let Builtin::Check { slot, .. } = &b {
                    meta.measures = Some(self.b.bb().name(*slot).to_string());
                }
                Some(self.b.builtin(b, meta))
            }
            name => {
                if let Some(entry) = self.reg.get(name) {
                    let manifest = entry.manifest.clone();
                    let factory = entry.factory;
                    for h in &manifest.hazards {
                        if !cover.contains(h) {
                            self.diags.push(
                                Diagnostic::new(&kloc, format!("'{name}' {}", h.describe()))
                                    .hint(h.fix())
                                    .rule(h.rule()),
                            );
                        }
                    }
                    if !self.library {
                        self.check_needs(&manifest, &kloc);
                    }
                    let (params, ports) = self.skill_args(&manifest, args, scope, &kloc, &path)?;
                    self.note_held(&manifest, &params, args, &kloc);
                    match factory(&params, &ports) {
                        Ok(skill) => {
                            let mut meta = self.meta(&path, &kloc, name);
                            meta.measures = manifest.measures.map(str::to_string);
                            Some(self.b.skill(skill, meta))
                        }
                        Err(e) => {
                            self.err(&kloc, format!("{name}: {e}"));
                            None
                        }
                    }
                } else if self.subtrees.contains_key(name) {
                    self.subtree_use(name, args, scope, &path, cover, &kloc)
                } else {
                    let mut names: Vec<String> = RESERVED.iter().map(|s| s.to_string()).collect();
                    names.extend(self.reg.names().map(String::from));
                    names.extend(self.subtrees.keys().cloned());
                    let hint = did_you_mean(name, names.iter().map(String::as_str))
                        .map(|s| format!("did you mean '{s}'?"))
                        .unwrap_or_else(|| {
                            "`sonotree skills` lists the skills; subtrees come from `subtrees:` and `include:`".into()
                        });
                    let msg = format!("unknown skill '{name}'");
                    self.err(&kloc, msg).hint = Some(hint);
                    None
                }
            }
        }
    }

    fn children_list(
        &mut self,
        list: &Node,
        scope: &Scope,
        path: &str,
        cover: &[Hazard],
        kind: &str,
    ) -> Option<Vec<u32>> {
        let Some(items) = list.as_seq() else {
            self.err(&list.loc, format!("'{kind}' takes a list of steps, found {}", list.describe())).hint =
                Some(format!("{kind}:\n  - first_step: {{}}\n  - second_step: {{}}"));
            return None;
        };
        if items.is_empty() {
            self.err(&list.loc, format!("'{kind}' has no steps"));
            return None;
        }
        let mut kids = Vec::with_capacity(items.len());
        let mut ok = true;
        for (i, item) in items.iter().enumerate() {
            match self.node(item, scope, &format!("{path}[{i}]"), cover) {
                Some(c) => kids.push(c),
                None => ok = false,
            }
        }
        ok.then_some(kids)
    }

    fn only_keys(&mut self, args: &Node, allowed: &[&str], kind: &str) {
        let Some(map) = args.as_map() else { return };
        for (k, _) in map {
            if !allowed.contains(&k.name.as_str()) {
                let hint = did_you_mean(&k.name, allowed.iter().copied())
                    .map(|s| format!("did you mean '{s}'?"))
                    .unwrap_or_else(|| format!("'{kind}' takes {}", allowed.join(", ")));
                self.err(&k.loc, format!("'{kind}' has no '{}'", k.name)).hint = Some(hint);
            }
        }
    }

    fn required<'n>(&mut self, args: &'n Node, key: &str, at: &Loc, kind: &str) -> Option<&'n Node> {
        if args.as_map().is_none() {
            self.err(&args.loc, format!("'{kind}' takes a mapping, found {}", args.describe()));
            return None;
        }
        let v = args.get(key);
        if v.is_none() {
            self.err(at, format!("'{kind}' needs `{key}:`"));
        }
        v
    }

    /// An error about a value; when the value came from `$name`, the message
    /// says where that parameter is set, since that is where to fix it.
    fn value_err(&mut self, v: &Node, scope: &Scope, msg: String) -> &mut Diagnostic {
        let origin = v
            .as_str()
            .and_then(|s| s.rsplit_once('$').map(|(_, name)| name))
            .and_then(|name| scope.get(name).map(|b| format!(" (${name} is set at {})", b.loc)))
            .unwrap_or_default();
        self.err(&v.loc, format!("{msg}{origin}"))
    }

    fn quantity_param(&mut self, v: &Node, scope: &Scope, name: &str, dim: Dim) -> Option<Quantity> {
        match self.resolve(v, scope)? {
            Lit::Quantity(q) if q.dim == dim => Some(q),
            Lit::Quantity(q) => {
                self.value_err(v, scope, format!("'{name}' needs a {dim}, found a {} ({q})", q.dim)).hint =
                    Some(format!("write it in {}", dim.preferred_unit()));
                None
            }
            Lit::Number(x) if dim.is_none() => Some(Quantity::plain(x)),
            Lit::Number(x) => {
                let x = crate::units::fmt_num(x);
                self.value_err(v, scope, format!("'{name}: {x}' has no unit (write {x} {})", dim.preferred_unit()))
                    .hint = Some(format!("'{name}' is a {dim}"));
                None
            }
            other => {
                self.value_err(v, scope, format!("'{name}' needs a {dim}, found {}", other.describe())).hint =
                    Some(format!("e.g. 5 {}", dim.preferred_unit()));
                None
            }
        }
    }

    fn guard(&mut self, args: &Node, scope: &Scope, path: &str, cover: &[Hazard], kloc: &Loc) -> Option<u32> {
        self.only_keys(args, &["name", "while", "do", "on_violation", "then", "max_retries"], "guard");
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
        let cond = self.required(args, "while", kloc, "guard");
        let body = self.required(args, "do", kloc, "guard");
        let then = match args.get("then").map(|t| (t, t.as_str())) {
            None | Some((_, Some("fail"))) => GuardThen::Fail,
            Some((_, Some("retry"))) => match args.get("max_retries") {
                Some(m) => GuardThen::Retry(self.count_node(m, scope, "max_retries")?),
                None => {
                    self.diags.push(
                        Diagnostic::new(kloc, "'guard' with `then: retry` has no bound")
                            .hint("add `max_retries:` (e.g. `max_retries: 3`)")
                            .rule("loop-needs-bound"),
                    );
                    return None;
                }
            },
            Some((t, _)) => {
                self.err(&t.loc, "`then:` is retry or fail");
                return None;
            }
        };
        let cond = cond?;
        self.require_condition(cond);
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
        meta.label = label;
        Some(self.b.node(Kind::Guard { then, has_reaction: r.is_some() }, &kids, meta))
    }

    fn builtin(&mut self, kind: &str, args: &Node, scope: &Scope, kloc: &Loc, path: &str) -> Option<Builtin> {
        let is_map = args.as_map().is_some();
        match kind {
            "succeed" => Some(Builtin::Succeed),
            "fail" => Some(Builtin::Fail),
            "wait" => {
                let d = if is_map {
                    self.only_keys(args, &["duration"], "wait");
                    self.required(args, "duration", kloc, "wait")?
                } else {
                    args
                };
                let q = self.quantity_param(d, scope, "duration", Dim::TIME)?;
                if q.si < 0.0 {
                    self.err(&d.loc, "a wait cannot be negative");
                    return None;
                }
                Some(Builtin::Wait { duration_s: q.si })
            }
            "log" => {
                let m = if is_map {
                    self.only_keys(args, &["message"], "log");
                    self.required(args, "message", kloc, "log")?
                } else {
                    args
                };
                let text = m.scalar_text().unwrap_or_default();
                Some(Builtin::Log { text: text.into() })
            }
            "set" => {
                self.only_keys(args, &["key", "value"], "set");
                let key = self.required(args, "key", kloc, "set")?.scalar_text()?;
                let v = self.required(args, "value", kloc, "set")?;
                let value = match self.resolve(v, scope)? {
                    Lit::Quantity(q) => Value::Quantity(q),
                    Lit::Number(x) => Value::Quantity(Quantity::plain(x)),
                    Lit::Bool(b) => Value::Bool(b),
                    Lit::Text(t) => Value::Text(t.into()),
                };
                let ty = value.value_type();
                let slot = self.b.bb().declare(&key, ty);
                self.ports.push(PortUse {
                    key,
                    ty,
                    loc: v.loc.clone(),
                    who: path.to_string(),
                    writes: true,
                    optional: false,
                });
                Some(Builtin::Set { slot, value })
            }
            "check" => {
                let allowed = ["key", "at_least", "at_most", "above", "below"];
                self.only_keys(args, &allowed, "check");
                let key_node = self.required(args, "key", kloc, "check")?;
                let key = key_node.scalar_text()?;
                let cmps: Vec<(Cmp, &Node)> =
                    Cmp::KEYS.iter().filter_map(|(name, c)| args.get(name).map(|n| (*c, n))).collect();
                let [(cmp, tn)] = cmps.as_slice() else {
                    self.err(kloc, "'check' needs exactly one of at_least, at_most, above, below").hint =
                        Some("check: { key: scanned, at_least: 200 mm }".into());
                    return None;
                };
                let threshold = match self.resolve(tn, scope)? {
                    Lit::Quantity(q) => q,
                    Lit::Number(x) => Quantity::plain(x),
                    other => {
                        self.err(&tn.loc, format!("'check' compares with a quantity, found {}", other.describe()));
                        return None;
                    }
                };
                let ty = ValueType::Quantity(threshold.dim);
                let slot = self.b.bb().declare(&key, ty);
                self.ports.push(PortUse {
                    key,
                    ty,
                    loc: key_node.loc.clone(),
                    who: path.to_string(),
                    writes: false,
                    optional: false,
                });
                Some(Builtin::Check { slot, cmp: *cmp, threshold })
            }
            _ => None,
        }
    }

    fn check_needs(&mut self, m: &Manifest, at: &Loc) {
        let Some(req) = &self.requires else {
            if !m.needs.is_empty() && self.requires_loc.is_none() {
                let list = m.needs.join(", ");
                self.err(
                    at,
                    format!("'{}' needs the {list} driver(s), but the procedure has no `requires:`", m.name),
                )
                .hint = Some(format!("add `requires: [{list}]` near the top"));
                self.requires_loc = Some(at.clone()); // report once
            }
            return;
        };
        let missing: Vec<&str> = m.needs.iter().copied().filter(|n| !req.iter().any(|r| r == n)).collect();
        if !missing.is_empty() {
            let list = missing.join(", ");
            self.err(at, format!("'{}' needs the {list} driver(s), which `requires:` does not list", m.name)).hint =
                Some(format!("add {list} to `requires:`"));
        }
    }

    fn skill_args(
        &mut self,
        m: &Manifest,
        args: &Node,
        scope: &Scope,
        kloc: &Loc,
        path: &str,
    ) -> Option<(Params, Ports)> {
        let Some(map) = args.as_map() else {
            self.err(&args.loc, format!("'{}' takes a mapping of parameters, found {}", m.name, args.describe()))
                .hint = Some(format!("{}: {{ ... }}", m.name));
            return None;
        };
        let mut params = Params::default();
        let mut remap: HashMap<&str, (String, Loc)> = HashMap::new();
        let mut ok = true;
        for (k, v) in map {
            if k.name == "ports" {
                ok &= self.port_remap(m, v, &mut remap);
                continue;
            }
            let Some(spec) = m.params.iter().find(|p| p.name == k.name) else {
                let hint = did_you_mean(&k.name, m.params.iter().map(|p| p.name))
                    .map(|s| format!("did you mean '{s}'?"))
                    .unwrap_or_else(|| {
                        let names: Vec<&str> = m.params.iter().map(|p| p.name).collect();
                        if names.is_empty() {
                            format!("'{}' takes no parameters", m.name)
                        } else {
                            format!("'{}' takes {}", m.name, names.join(", "))
                        }
                    });
                self.err(&k.loc, format!("'{}' has no parameter '{}'", m.name, k.name)).hint = Some(hint);
                ok = false;
                continue;
            };
            match self.param_value(m, spec, v, scope) {
                Some(pv) => {
                    params.0.insert(spec.name, pv);
                }
                None => ok = false,
            }
        }
        for spec in &m.params {
            if params.0.contains_key(spec.name) {
                continue;
            }
            match spec.default.map(|d| ParamValue::from_literal(d, &spec.kind)) {
                Some(Ok(v)) => {
                    params.0.insert(spec.name, v);
                }
                Some(Err(e)) => {
                    self.err(kloc, format!("{}: default of '{}': {e}", m.name, spec.name));
                    ok = false;
                }
                None => {
                    self.err(kloc, format!("'{}' needs parameter '{}' ({})", m.name, spec.name, spec.doc)).hint =
                        Some(format!("add `{}: {}`", spec.name, example(&spec.kind)));
                    ok = false;
                }
            }
        }
        let mut ports = Ports::default();
        for (spec, writes) in m.reads.iter().map(|p| (p, false)).chain(m.writes.iter().map(|p| (p, true))) {
            let (key, loc) = remap.get(spec.name).cloned().unwrap_or_else(|| (spec.name.to_string(), kloc.clone()));
            let slot = self.b.bb().declare(&key, spec.ty);
            ports.0.insert(spec.name, slot);
            self.ports.push(PortUse { key, ty: spec.ty, loc, who: path.to_string(), writes, optional: spec.optional });
        }
        ok.then_some((params, ports))
    }

    fn port_remap<'m>(&mut self, m: &'m Manifest, v: &Node, remap: &mut HashMap<&'m str, (String, Loc)>) -> bool {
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

    fn param_value(&mut self, m: &Manifest, spec: &ParamSpec, v: &Node, scope: &Scope) -> Option<ParamValue> {
        let name = spec.name;
        let lit = self.resolve(v, scope)?;
        let value = match (&spec.kind, lit) {
            (ParamKind::Quantity(dim), Lit::Quantity(q)) if q.dim == *dim => ParamValue::Quantity(q),
            (ParamKind::Quantity(dim), Lit::Number(x)) if dim.is_none() => ParamValue::Quantity(Quantity::plain(x)),
            (ParamKind::Quantity(dim), Lit::Number(x)) => {
                let x = crate::units::fmt_num(x);
                let unit = dim.preferred_unit();
                self.value_err(v, scope, format!("'{name}: {x}' has no unit (write {x} {unit})")).hint =
                    Some(format!("'{name}' of '{}' is a {dim}", m.name));
                return None;
            }
            (ParamKind::Quantity(dim), other) => {
                self.value_err(v, scope, format!("'{name}' of '{}' is a {dim}, found {}", m.name, other.describe()))
                    .hint = Some(format!("write it in {}, e.g. {}", dim.preferred_unit(), example(&spec.kind)));
                return None;
            }
            (ParamKind::Count, Lit::Number(x)) if x >= 0.0 && x.fract() == 0.0 => ParamValue::Count(x as u64),
            (ParamKind::Count, Lit::Quantity(q)) if q.dim == Dim::FRAMES && q.si >= 0.0 && q.si.fract() == 0.0 => {
                ParamValue::Count(q.si as u64)
            }
            (ParamKind::Bool, Lit::Bool(b)) => ParamValue::Bool(b),
            (ParamKind::Choice(options), Lit::Text(t)) if options.contains(&t.as_str()) => ParamValue::Text(t.into()),
            (ParamKind::Choice(options), other) => {
                let hint = match &other {
                    Lit::Text(t) => did_you_mean(t, options.iter().copied()).map(|s| format!("did you mean '{s}'?")),
                    _ => None,
                };
                self.err(
                    &v.loc,
                    format!("'{name}' of '{}' is one of {}, found {}", m.name, options.join(", "), other.describe()),
                )
                .hint = hint.or_else(|| Some(format!("write one of: {}", options.join(", "))));
                return None;
            }
            (ParamKind::Text, other) => ParamValue::Text(other.text().into()),
            (kind, other) => {
                self.err(
                    &v.loc,
                    format!("'{name}' of '{}' needs {}, found {}", m.name, describe_kind(kind), other.describe()),
                )
                .hint = Some(format!("e.g. `{name}: {}`", example(kind)));
                return None;
            }
        };
        let show = |si: f64| match spec.kind {
            ParamKind::Quantity(d) => Quantity::new(si, d).to_string(),
            _ => crate::units::fmt_num(si),
        };
        // The effective range: the skill's, capped by the effective limit.
        let cap = match (spec.capped_by, &value) {
            (Some(limit), ParamValue::Quantity(q)) => {
                self.limits.get(limit).filter(|l| l.dim == q.dim).map(|l| (limit, l.si))
            }
            _ => None,
        };
        let (lo, hi) = spec.range.unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
        let eff_hi = cap.map_or(hi, |(_, c)| c.min(hi));
        if let Some(x) = value.as_f64()
            && !(lo..=eff_hi).contains(&x)
        {
            let msg = match cap {
                Some((limit, c)) if eff_hi < lo => format!(
                    "'{name}' of '{}' is {}; it must be at least {}, but {limit} is {}",
                    m.name,
                    show(x),
                    show(lo),
                    show(c)
                ),
                Some((limit, c)) if c < hi && x > c && (lo..=hi).contains(&x) => {
                    format!("'{name}' of '{}' is {}, above the limit {limit} {}", m.name, show(x), show(c))
                }
                Some((limit, c)) if c < hi => format!(
                    "'{name}' of '{}' is {}, out of its range {} to {} (the skill's {}, capped by {limit})",
                    m.name,
                    show(x),
                    show(lo),
                    show(eff_hi),
                    show(hi)
                ),
                _ if spec.range.is_none() => {
                    format!("'{name}' of '{}' is {}, above the limit {}", m.name, show(x), show(eff_hi))
                }
                _ => format!("'{name}' of '{}' is {}, out of its range {} to {}", m.name, show(x), show(lo), show(hi)),
            };
            let hint = match cap {
                Some((limit, _)) if eff_hi < lo => {
                    format!("raise {limit} to at least {} (in the site limits), or use another skill", show(lo))
                }
                _ if spec.range.is_none() => format!("use at most {}", show(eff_hi)),
                _ => format!("use a value between {} and {}", show(lo), show(eff_hi)),
            };
            self.value_err(v, scope, msg).hint = Some(hint);
            return None;
        }
        Some(value)
    }

    fn subtree_use(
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
            inner.insert(k.name.clone(), Bound_ { lit, loc: v.loc.clone() });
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
                    inner.insert(p.name.clone(), Bound_ { lit, loc: d.loc.clone() });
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

    /// Every reader's entry is written somewhere with the same type, and all
    /// writers of an entry agree.
    fn check_ports(&mut self) {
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
                    .hint("write it first (e.g. with `set:` or a skill that produces it), or fix the entry name"),
                ),
                _ => {}
            }
        }
        for d in out {
            self.diags.push(d);
        }
    }
}

fn single_entry(n: &Node) -> Option<(&Key, &Node)> {
    match n.as_map() {
        Some([(k, v)]) => Some((k, v)),
        _ => None,
    }
}

fn leaf(path: &str) -> &str {
    path.rsplit('/').next().unwrap_or(path)
}

fn describe_kind(k: &ParamKind) -> String {
    match k {
        ParamKind::Quantity(d) => format!("a {d}"),
        ParamKind::Count => "a whole number".into(),
        ParamKind::Bool => "true or false".into(),
        ParamKind::Choice(o) => format!("one of {}", o.join(", ")),
        ParamKind::Text => "text".into(),
    }
}

fn example(k: &ParamKind) -> String {
    match k {
        ParamKind::Quantity(d) if d.is_none() => "1".into(),
        ParamKind::Quantity(d) => format!("5 {}", d.preferred_unit()),
        ParamKind::Count => "3".into(),
        ParamKind::Bool => "true".into(),
        ParamKind::Choice(o) => o.first().copied().unwrap_or("").into(),
        ParamKind::Text => "text".into(),
    }
}
