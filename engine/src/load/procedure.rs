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
