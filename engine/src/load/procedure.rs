//! What a load hands back: a procedure ready to run, or a checked library
//! of shared subtrees, and the options a caller adds to a file.

use std::collections::BTreeMap;
use std::path::PathBuf;

use super::ProcGuard;
use crate::diag::{Diagnostic, Loc};
use crate::limits::SiteLimits;
use crate::tree::Tree;
use crate::units::Quantity;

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
    /// The files skills read (models), with their sha256 at load.
    pub data_files: Vec<super::DataFile>,
    /// The procedure file's text.
    pub source: String,
    /// Every subtree defined in the procedure and its includes, and whether the tree uses it.
    pub subtrees: Vec<SubtreeInfo>,
    /// What loads but deserves a look (a target within noise of a guard's
    /// limit); `check` prints them, and `run` before it starts.
    pub warnings: Vec<Diagnostic>,
    /// Every guard, procedure guards and `guard:` nodes (those of the
    /// subtrees it uses included), in the order the loader met them.
    pub guard_infos: Vec<GuardInfo>,
}

/// A guard as written, and the hazards it names, for `sonotree hazards`.
#[derive(Debug, Clone)]
pub struct GuardInfo {
    /// Its `name:`, or its path when it has none.
    pub name: String,
    /// Its node path: `guards[0]/force_below`, `tree/.../guard`.
    pub path: String,
    /// The keyword or skill of its condition (`force_below`).
    pub condition: String,
    /// Where it is written: its condition's key under `guards:`, its
    /// `guard:` key in a tree.
    pub loc: Loc,
    /// The hazard ids its `hazard:` names.
    pub hazards: Vec<String>,
    /// A procedure guard (under `guards:`), not a `guard:` node.
    pub procedure_level: bool,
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
    /// The `guard:` nodes of its subtrees, each checked on its own.
    pub guard_infos: Vec<GuardInfo>,
}

/// What [`check_file`] found a file to be.
pub enum Checked<W> {
    Procedure(Box<Procedure<W>>),
    Library(Library),
}
