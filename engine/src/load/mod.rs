//! The procedure loader: YAML file -> validated, built tree.
//!
//! One walk over the spanned YAML builds the tree and, on the way, checks
//! every name against the skill registry, every value against its declared
//! unit and range, limits against the site limits, blackboard readers
//! against writers and the static safety lint, and reports every problem it
//! finds, each at its `file:line:col`, with a hint of what to write.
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
//!
//! The walk is one `Loader`; this file holds it and the order of the passes
//! over a file, and each pass is an `impl` block of it in a file of its own:
//!
//! - `files.rs`: reading a file, the site limits above it, `include:`;
//! - `subtrees.rs`: subtree definitions, their uses, a library's subtrees;
//! - `structure.rs`: node kinds and their shape (keys, children, counts);
//! - `guards.rs`: procedure guards and `guard:` nodes;
//! - `params.rs`: values as written, `$name` references, `--set` overrides;
//! - `skill_args.rs`: a skill node's parameters against its manifest
//!   (names, kinds, units, ranges) and the drivers it needs;
//! - `procedure_limits.rs`: the procedure's `limits:`, which only tighten
//!   the site's, and cap skill parameters;
//! - `ports.rs`: blackboard entries, each reader's type against the writers';
//! - `lint/`: the static safety lint, a file per rule;
//! - `procedure.rs`: what a load hands back.
//!
//! Dependencies point one way: the loader uses the registry and manifests
//! ([`crate::skill`], which owns the tree keywords, [`RESERVED`]), the tree
//! builder ([`crate::tree`], which owns [`ProcGuard`]), the built-ins, the
//! site limits, units and YAML, and none of those uses the loader; in the
//! engine only the runner ([`crate::run`], which runs a [`Procedure`]) does.
//! Inside, the passes share the `Loader`; the lint shares nothing with them
//! but a few data types: the walk hands it sites and takes its reports.

mod files;
mod guards;
mod lint;
mod params;
mod ports;
mod procedure;
mod procedure_limits;
mod skill_args;
mod structure;
mod subtrees;

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::diag::{Diagnostic, Diagnostics, Loc, did_you_mean};
use crate::hazards::HazardRegister;
use crate::limits::SiteLimits;
use crate::skill::{FileParam, Hazard, Registry};
use crate::tree::TreeBuilder;
use crate::units::Quantity;
use crate::yaml::{self, Node, Yaml};

pub use crate::skill::RESERVED;
pub use crate::tree::ProcGuard;
pub use lint::rules as lint_rules;
pub use procedure::{Checked, GuardInfo, Library, LoadOptions, Procedure, SubtreeInfo};

pub use files::{DataFile, sha256_hex};
use files::{canonical, is_library, read_text, site_for};
use lint::{QuantityParam, Seen, Site};
use params::params_text;
use ports::PortUse;
use subtrees::SubtreeDef;

/// The top-level keys of a procedure file.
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

/// One load: what the walk has built and found so far.
struct Loader<'r, W> {
    reg: &'r Registry<W>,
    diags: Diagnostics,
    b: TreeBuilder<W>,
    /// The subtrees defined, by name.
    subtrees: HashMap<String, SubtreeDef>,
    /// The subtree uses being expanded, innermost last (for cycles).
    expanding: Vec<String>,
    /// Every read and write of a blackboard entry, for `check_ports`.
    ports: Vec<PortUse>,
    /// The drivers `requires:` lists, and where.
    requires: Option<Vec<String>>,
    requires_loc: Option<Loc>,
    /// The effective limits: the site's, tightened by the procedure.
    limits: BTreeMap<String, Quantity>,
    /// Every file read: the procedure first, then includes.
    files: Vec<PathBuf>,
    /// Nodes built so far, against `MAX_NODES`.
    nodes: usize,
    /// Names of the subtrees the tree uses.
    used: HashSet<String>,
    /// Checking a library's subtrees on their own: what depends on the
    /// procedure that uses one (its `requires:`, the guards that cover its
    /// hazards, the writers of the entries it reads) is checked there.
    library: bool,
    /// The quantity parameters of skill nodes, for the lint once the
    /// procedure has loaded.
    quantities: Vec<QuantityParam>,
    /// Inside a guard's condition (procedure guard or `guard: { while: }`).
    in_guard: u32,
    /// The site's hazard register, which a guard's `hazard:` ids are from.
    register: Option<Arc<HazardRegister>>,
    /// Every guard built, in the order met.
    guards: Vec<GuardInfo>,
    /// The files skills read through file parameters, in the order met.
    data_files: Vec<DataFile>,
    /// Their bytes, read once however many nodes name one file.
    read_files: Vec<FileParam>,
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
    let text = read_text(&path.display().to_string(), path)?;
    check_str(path, &text, reg, opts)
}

/// [`check_file`] of `text` as the file at `path` (which names it in
/// messages and anchors its includes and its site limits): what an editor
/// checks before the text is saved.
pub fn check_str<W>(path: &Path, text: &str, reg: &Registry<W>, opts: &LoadOptions) -> Result<Checked<W>, Diagnostics> {
    let fname: Arc<str> = path.display().to_string().into();
    let site = site_for(path, opts)?;
    let doc = yaml::parse(&fname, text).map_err(|d| Diagnostics(vec![d]))?;
    if !is_library(&doc) {
        return load_str(path, text, reg, &site, &opts.overrides).map(|p| Checked::Procedure(Box::new(p)));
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
    ld.library_subtrees(path);
    ld.check_ports();
    if !ld.diags.is_empty() {
        return Err(ld.diags.sorted());
    }
    Ok(Checked::Library(Library { subtrees: ld.subtree_infos(), own, guard_infos: ld.guards }))
}

/// The subtrees a procedure or library file declares and those of the
/// files it includes, each include resolved as a load resolves it, in
/// definition order; nothing else of the file is checked, so a file whose
/// tree has errors still names its subtrees (an editor's schema for it:
/// `sonotree schema --for FILE`). Err when the file cannot be read or is not
/// YAML; an include or a definition a load would refuse is left out.
pub fn declared_subtrees<W>(path: &Path, reg: &Registry<W>) -> Result<Vec<SubtreeInfo>, Diagnostics> {
    let fname: Arc<str> = path.display().to_string().into();
    let text = read_text(&fname, path)?;
    let doc = yaml::parse(&fname, &text).map_err(|d| Diagnostics(vec![d]))?;
    let mut ld = Loader::new(reg, &SiteLimits::default(), path);
    let mut chain = vec![canonical(path)];
    if let Some(inc) = doc.get("include") {
        ld.includes(path, inc, &mut chain, 0);
    }
    if let Some(st) = doc.get("subtrees") {
        ld.subtree_defs(st, path);
    }
    Ok(ld.subtree_infos())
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
    let mut scope = ld.limit_scope(site, get("limits"), &top);
    if let Some(p) = get("params") {
        ld.params(p, &mut scope);
    }
    ld.overrides(overrides, site, &mut scope);
    let params_text = params_text(&scope);
    ld.overridden_limits(&scope);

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
    let warnings = lint::check_procedure(&Seen {
        quantities: &ld.quantities,
        noise: &site.noise,
        scope: &scope,
        guards: &ld.guards,
        profile: site.profile,
        register: site.hazards.as_deref(),
    });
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
        data_files: ld.data_files,
        source: text.to_string(),
        warnings,
        guard_infos: ld.guards,
    })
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
            quantities: vec![],
            in_guard: 0,
            register: site.hazards.clone(),
            guards: vec![],
            data_files: vec![],
            read_files: vec![],
        }
    }

    /// Report what the lint's rules find at `site`.
    fn lint(&mut self, site: &Site) {
        for d in lint::check(site) {
            self.diags.push(d);
        }
    }

    /// Report an error at `loc`; the caller may set its hint.
    fn err(&mut self, loc: &Loc, msg: impl Into<String>) -> &mut Diagnostic {
        self.diags.error(loc, msg)
    }
}
