//! The skill contract: a skill is a Rust type registered once with its
//! manifest (parameters with units, defaults and ranges; blackboard ports;
//! driver capabilities; safety flags). The loader validates procedure files
//! against the manifests, so a skill's factory only ever sees checked values.
//!
//! Lifecycle as BehaviorTree.CPP's stateful action: `start` on the first tick,
//! `tick` while Running, `halt` when a parent stops ticking it (a halted skill
//! must stop its motion). Work longer than a tick goes to a
//! [`crate::work::Worker`] (the threaded action): handed over in one tick,
//! taken in a later one, cancelled on halt.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::blackboard::{Blackboard, Slot};
use crate::event::{Event, EventKind, Measurement};
use crate::tree::Status;
use crate::units::{Dim, Quantity, parse_quantity};
use crate::value::ValueType;

/// What a skill sees on each tick: the world `W` (the driver handles, for the
/// skills crate), the blackboard, and the clock.
pub struct Context<'a, W> {
    pub world: &'a mut W,
    pub bb: &'a mut Blackboard,
    /// Seconds since the run started (simulated or monotonic).
    pub now: f64,
    pub tick: u64,
    /// The fixed tick period in seconds.
    pub period: f64,
    /// The clock is simulated (not the wall clock): work handed to a
    /// [`crate::work::Worker`] lands at a tick decided by simulated time.
    pub lockstep: bool,
    pub(crate) landings: &'a mut Option<crate::tree::LandingSchedule>,
    pub(crate) events: &'a mut Vec<Event>,
    pub(crate) node: u32,
}

impl<W> Context<'_, W> {
    /// Put a line into the run's event log, attributed to the current node.
    pub fn log(&mut self, text: impl Into<String>) {
        self.events.push(Event {
            tick: self.tick,
            t: self.now,
            node: Some(self.node),
            kind: EventKind::Log { text: text.into() },
        });
    }
}

/// A skill instance in a tree. `W` is the world the skills act on.
pub trait Skill<W> {
    /// First tick after being idle. Defaults to `tick`.
    fn start(&mut self, cx: &mut Context<W>) -> Status {
        self.tick(cx)
    }
    fn tick(&mut self, cx: &mut Context<W>) -> Status;
    /// The parent stopped ticking this skill while it was Running.
    fn halt(&mut self, _cx: &mut Context<W>) {}
    /// For conditions used as guards: what was measured against which limit,
    /// reported in the violation event.
    fn measurement(&self) -> Option<Measurement> {
        None
    }
}

/// The quantity kind of a parameter.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ParamKind {
    Quantity(Dim),
    /// A whole number (counts, attempts).
    Count,
    Bool,
    /// One of a fixed set of words.
    Choice(Vec<&'static str>),
    Text,
    /// A file the skill reads (a model, a calibration), as a path relative
    /// to the procedure file that names it; empty for none. The loader
    /// reads it once, hands the skill its bytes ([`FileParam`]) and records
    /// their sha256 ([`crate::load::DataFile`]), so a report and a
    /// recording say which file decided.
    File,
}

/// One declared parameter of a skill.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ParamSpec {
    pub name: &'static str,
    pub doc: &'static str,
    pub kind: ParamKind,
    /// Default as written in a procedure file ("50 px"); `None` means required.
    pub default: Option<&'static str>,
    /// Inclusive range in SI (for counts: the count itself).
    pub range: Option<(f64, f64)>,
    /// A site limit (e.g. `max_force`) the value may not exceed.
    pub capped_by: Option<&'static str>,
    /// A target the skill holds while a guard watches it: the guard
    /// condition's (skill, parameter) whose value is the limit it must stay
    /// under, so the loader can warn when noise alone would trip the guard.
    pub held_under: Option<(&'static str, &'static str)>,
}

impl ParamSpec {
    fn new(name: &'static str, kind: ParamKind, doc: &'static str) -> Self {
        ParamSpec { name, doc, kind, default: None, range: None, capped_by: None, held_under: None }
    }
    pub fn quantity(name: &'static str, dim: Dim, doc: &'static str) -> Self {
        Self::new(name, ParamKind::Quantity(dim), doc)
    }
    pub fn count(name: &'static str, doc: &'static str) -> Self {
        Self::new(name, ParamKind::Count, doc)
    }
    pub fn flag(name: &'static str, doc: &'static str) -> Self {
        Self::new(name, ParamKind::Bool, doc)
    }
    pub fn choice(name: &'static str, options: &[&'static str], doc: &'static str) -> Self {
        Self::new(name, ParamKind::Choice(options.to_vec()), doc)
    }
    pub fn text(name: &'static str, doc: &'static str) -> Self {
        Self::new(name, ParamKind::Text, doc)
    }
    /// An optional file ([`ParamKind::File`]): none unless given.
    pub fn file(name: &'static str, doc: &'static str) -> Self {
        Self::new(name, ParamKind::File, doc).default("")
    }
    pub fn default(mut self, literal: &'static str) -> Self {
        self.default = Some(literal);
        self
    }
    /// Range as written in a file ("1 px", "500 px"); checked when registered.
    pub fn range(mut self, lo: &'static str, hi: &'static str) -> Self {
        let si = |s: &str| parse_quantity(s).map(|q| q.si).unwrap_or(f64::NAN);
        self.range = Some((si(lo), si(hi)));
        self
    }
    pub fn capped_by(mut self, limit: &'static str) -> Self {
        self.capped_by = Some(limit);
        self
    }
    /// The value is a target held under the limit `param` of the guard
    /// condition `skill` (e.g. a contact force under `force_below.max`).
    pub fn held_under(mut self, skill: &'static str, param: &'static str) -> Self {
        self.held_under = Some((skill, param));
        self
    }
    pub fn required(&self) -> bool {
        self.default.is_none()
    }
}

/// A blackboard entry a skill reads or writes.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PortSpec {
    pub name: &'static str,
    pub ty: ValueType,
    pub doc: &'static str,
    /// A read that may find nothing (a set-point other skills may publish).
    pub optional: bool,
}

/// A hazard a skill creates; the static safety lint demands a guard that
/// covers it on the path from the root (or a procedure guard), a rule for
/// each hazard (engine/src/load/lint/).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Hazard {
    /// Moves the probe while it touches the patient: needs a force guard.
    MovesInContact,
    /// Advances a catheter: needs a catheter-visible guard.
    AdvancesCatheter,
    /// Delivers electrosurgical energy: needs an energy guard.
    DeliversEnergy,
}

impl Hazard {
    /// Every hazard: what a library's subtree, checked on its own, is
    /// taken to be guarded against (the procedure using it is checked).
    pub const ALL: [Hazard; 3] = [Hazard::MovesInContact, Hazard::AdvancesCatheter, Hazard::DeliversEnergy];

    pub fn name(self) -> &'static str {
        match self {
            Hazard::MovesInContact => "moves_in_contact",
            Hazard::AdvancesCatheter => "advances_catheter",
            Hazard::DeliversEnergy => "delivers_energy",
        }
    }
}

/// Creates a skill instance from checked parameters and bound ports. A
/// closure, so a registration may carry configuration of its own (a model
/// loaded once, a calibration) rather than a parameter for it.
pub type Factory<W> = Box<dyn Fn(&Params, &Ports) -> Result<Box<dyn Skill<W>>, String> + Send + Sync>;

/// Parameters and ports several skills declare alike, as one field of a
/// `#[derive(Declared)]` struct (`#[part]`): its parameters go where the
/// field is among the struct's, its ports after the struct's own.
pub trait Part: Sized {
    fn params(manifest: Manifest) -> Manifest;
    fn ports(manifest: Manifest) -> Manifest;
    /// The field from checked values.
    fn build(params: &Params, ports: &Ports) -> Result<Self, String>;
}

/// A skill declared once, on its struct: `#[derive(Declared)]`
/// ([`sonotree_macros`]) writes this from the struct's `#[skill]`,
/// `#[param]`, `#[read]` and `#[write]` attributes, and
/// [`Registry::add`] registers it.
pub trait Declared<W>: Skill<W> + Sized + 'static {
    fn manifest() -> Manifest;
    /// The skill with its parameter and port fields set from checked
    /// values, its other fields at their defaults.
    fn build(params: &Params, ports: &Ports) -> Result<Self, String>;
}

/// Everything the engine and the tools know about a skill.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Manifest {
    pub name: &'static str,
    pub doc: &'static str,
    pub params: Vec<ParamSpec>,
    pub reads: Vec<PortSpec>,
    pub writes: Vec<PortSpec>,
    pub needs: Vec<&'static str>,
    pub hazards: Vec<Hazard>,
    /// Hazards this skill, used as a guard condition, covers.
    pub covers: Vec<Hazard>,
    /// A condition decides at once (Success or Failure, never Running); only
    /// conditions may be guards.
    pub condition: bool,
    /// Engine built-in (no driver needed).
    pub builtin: bool,
    /// What a condition measures, as a guard event says it ("vessel unseen
    /// for" 2.04 s); the skill's name when not given.
    pub measures: Option<&'static str>,
}

impl Manifest {
    pub fn new(name: &'static str, doc: &'static str) -> Self {
        Manifest {
            name,
            doc,
            params: vec![],
            reads: vec![],
            writes: vec![],
            needs: vec![],
            hazards: vec![],
            covers: vec![],
            condition: false,
            builtin: false,
            measures: None,
        }
    }
    pub fn param(mut self, p: ParamSpec) -> Self {
        self.params.push(p);
        self
    }
    pub fn reads(mut self, name: &'static str, ty: ValueType, doc: &'static str) -> Self {
        self.reads.push(PortSpec { name, ty, doc, optional: false });
        self
    }
    /// A read of an entry that may have no writer in the tree (the skill
    /// treats it as absent); the type must still agree with any writer.
    pub fn reads_optional(mut self, name: &'static str, ty: ValueType, doc: &'static str) -> Self {
        self.reads.push(PortSpec { name, ty, doc, optional: true });
        self
    }
    pub fn writes(mut self, name: &'static str, ty: ValueType, doc: &'static str) -> Self {
        self.writes.push(PortSpec { name, ty, doc, optional: false });
        self
    }
    pub fn needs(mut self, capability: &'static str) -> Self {
        self.needs.push(capability);
        self
    }
    pub fn moves_in_contact(mut self) -> Self {
        self.hazards.push(Hazard::MovesInContact);
        self
    }
    pub fn advances_catheter(mut self) -> Self {
        self.hazards.push(Hazard::AdvancesCatheter);
        self
    }
    pub fn delivers_energy(mut self) -> Self {
        self.hazards.push(Hazard::DeliversEnergy);
        self
    }
    /// A condition that, as a guard, covers `hazard`.
    pub fn guards_against(mut self, hazard: Hazard) -> Self {
        self.covers.push(hazard);
        self.condition = true;
        self
    }
    pub fn condition(mut self) -> Self {
        self.condition = true;
        self
    }
    /// Words for what the condition measures, put before the measured value
    /// in a guard event ("contact force" 8.09 N).
    pub fn measures(mut self, what: &'static str) -> Self {
        self.measures = Some(what);
        self
    }

    /// Checks that the manifest itself is sound: defaults parse, fit their
    /// kind and their range. Run at registration, so a bad manifest is caught
    /// by the first test rather than by a clinician.
    pub fn check(&self) -> Result<(), String> {
        for p in &self.params {
            if p.held_under.is_some() && !matches!(p.kind, ParamKind::Quantity(_)) {
                return Err(format!("{}.{}: only a quantity can be held under a guard's limit", self.name, p.name));
            }
            if let Some((lo, hi)) = p.range
                && lo.partial_cmp(&hi).is_none_or(|o| o == std::cmp::Ordering::Greater)
            {
                return Err(format!("{}.{}: range does not parse or is empty", self.name, p.name));
            }
            if let Some(d) = p.default {
                let v = ParamValue::from_literal(d, &p.kind)
                    .map_err(|e| format!("{}.{}: default '{d}': {e}", self.name, p.name))?;
                if let (Some((lo, hi)), Some(x)) = (p.range, v.as_f64())
                    && !(lo..=hi).contains(&x)
                {
                    return Err(format!("{}.{}: default '{d}' is out of range", self.name, p.name));
                }
            }
        }
        Ok(())
    }
}

/// A checked parameter value.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    Quantity(Quantity),
    Count(u64),
    Bool(bool),
    Text(Arc<str>),
    /// A file parameter ([`ParamKind::File`]): the file the loader read, or
    /// none (the default).
    File(Option<FileParam>),
}

/// A file a skill reads, as the loader read it: the bytes it hashed for
/// the report ([`crate::load::DataFile`]) are the bytes the skill gets, so
/// the file is read once and a file changed after the load cannot decide
/// in place of the one the report names.
#[derive(Clone, PartialEq, Eq)]
pub struct FileParam {
    /// Resolved: relative to the file that names it, for messages.
    pub path: std::path::PathBuf,
    pub bytes: Arc<[u8]>,
}

impl FileParam {
    /// Read `path` whole (for a command that names a file itself, such as
    /// `score-segmentation --model`).
    pub fn read(path: &std::path::Path) -> Result<FileParam, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        Ok(FileParam { path: path.to_path_buf(), bytes: bytes.into() })
    }
}

impl std::fmt::Debug for FileParam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "FileParam({}, {} bytes)", self.path.display(), self.bytes.len())
    }
}

impl ParamValue {
    /// Parse a literal as written in a file for the given kind.
    pub fn from_literal(text: &str, kind: &ParamKind) -> Result<ParamValue, String> {
        match kind {
            ParamKind::Quantity(dim) => {
                let q = parse_quantity(text).map_err(|e| e.to_string())?;
                if q.dim != *dim {
                    return Err(format!("expected a {dim}, found a {}", q.dim));
                }
                Ok(ParamValue::Quantity(q))
            }
            ParamKind::Count => {
                text.trim().parse::<u64>().map(ParamValue::Count).map_err(|_| "expected a whole number".to_string())
            }
            ParamKind::Bool => match text.trim() {
                "true" => Ok(ParamValue::Bool(true)),
                "false" => Ok(ParamValue::Bool(false)),
                _ => Err("expected true or false".to_string()),
            },
            ParamKind::Choice(options) => {
                if options.contains(&text) {
                    Ok(ParamValue::Text(text.into()))
                } else {
                    Err(format!("expected one of {}", options.join(", ")))
                }
            }
            ParamKind::Text => Ok(ParamValue::Text(text.into())),
            // Only the loader reads a file (and hashes it); as a literal
            // (a default) a file parameter is none.
            ParamKind::File if text.is_empty() => Ok(ParamValue::File(None)),
            ParamKind::File => Err("a file parameter's default is none (\"\")".into()),
        }
    }

    pub fn as_f64(&self) -> Option<f64> {
        match self {
            ParamValue::Quantity(q) => Some(q.si),
            ParamValue::Count(n) => Some(*n as f64),
            _ => None,
        }
    }
}

/// The checked parameters of one node. Every declared parameter is present
/// (given or defaulted) with the declared kind; the accessors still return
/// errors rather than panic, so a factory can use `?`.
#[derive(Debug, Clone, Default)]
pub struct Params(pub BTreeMap<&'static str, ParamValue>);

impl Params {
    fn get(&self, name: &str) -> Result<&ParamValue, String> {
        self.0.get(name).ok_or_else(|| format!("parameter '{name}' missing"))
    }
    /// A quantity in SI units.
    pub fn si(&self, name: &str) -> Result<f64, String> {
        match self.get(name)? {
            ParamValue::Quantity(q) => Ok(q.si),
            _ => Err(format!("parameter '{name}' is not a quantity")),
        }
    }
    pub fn quantity(&self, name: &str) -> Result<Quantity, String> {
        match self.get(name)? {
            ParamValue::Quantity(q) => Ok(*q),
            _ => Err(format!("parameter '{name}' is not a quantity")),
        }
    }
    pub fn count(&self, name: &str) -> Result<u64, String> {
        match self.get(name)? {
            ParamValue::Count(n) => Ok(*n),
            _ => Err(format!("parameter '{name}' is not a count")),
        }
    }
    pub fn flag(&self, name: &str) -> Result<bool, String> {
        match self.get(name)? {
            ParamValue::Bool(b) => Ok(*b),
            _ => Err(format!("parameter '{name}' is not true/false")),
        }
    }
    pub fn text(&self, name: &str) -> Result<&str, String> {
        match self.get(name)? {
            ParamValue::Text(t) => Ok(t),
            _ => Err(format!("parameter '{name}' is not text")),
        }
    }
    /// A file parameter ([`ParamKind::File`]) as the loader read it, `None`
    /// when not given.
    pub fn file(&self, name: &str) -> Result<Option<FileParam>, String> {
        match self.get(name)? {
            ParamValue::File(f) => Ok(f.clone()),
            _ => Err(format!("parameter '{name}' is not a file")),
        }
    }
}

/// The blackboard slots bound to a node's declared ports.
#[derive(Debug, Clone, Default)]
pub struct Ports(pub BTreeMap<&'static str, Slot>);

impl Ports {
    pub fn slot(&self, port: &str) -> Result<Slot, String> {
        self.0.get(port).copied().ok_or_else(|| format!("port '{port}' not bound"))
    }
}

/// Tree keywords; no skill or subtree may take these names: the registry
/// refuses them as skill names, the loader reads them as node kinds.
pub const RESERVED: &[&str] = &[
    "sequence",
    "reactive_sequence",
    "fallback",
    "reactive_fallback",
    "parallel",
    "retry",
    "repeat",
    "repeat_until",
    "timeout",
    "invert",
    "force_success",
    "force_failure",
    "run_once",
    "guard",
    "finally",
    "succeed",
    "fail",
    "wait",
    "set",
    "check",
    "log",
];

/// A registered skill.
pub struct SkillEntry<W> {
    pub manifest: Manifest,
    pub factory: Factory<W>,
}

/// The skills a procedure may use.
pub struct Registry<W> {
    entries: BTreeMap<&'static str, SkillEntry<W>>,
}

impl<W> Default for Registry<W> {
    fn default() -> Self {
        Registry { entries: BTreeMap::new() }
    }
}

impl<W> Registry<W> {
    pub fn new() -> Self {
        Self::default()
    }

    /// Register a skill; fails when the name is taken, is a tree keyword, or
    /// the manifest is unsound.
    pub fn register(
        &mut self,
        manifest: Manifest,
        factory: impl Fn(&Params, &Ports) -> Result<Box<dyn Skill<W>>, String> + Send + Sync + 'static,
    ) -> Result<(), String> {
        let factory: Factory<W> = Box::new(factory);
        manifest.check()?;
        if RESERVED.contains(&manifest.name) {
            return Err(format!("'{}' is a tree keyword, not a skill name", manifest.name));
        }
        if self.entries.contains_key(manifest.name) {
            return Err(format!("skill '{}' registered twice", manifest.name));
        }
        self.entries.insert(manifest.name, SkillEntry { manifest, factory });
        Ok(())
    }

    /// Register a skill declared with `#[derive(Declared)]`.
    pub fn add<S: Declared<W>>(&mut self) -> Result<(), String>
    where
        W: 'static,
    {
        self.register(S::manifest(), |params: &Params, ports: &Ports| {
            Ok(Box::new(S::build(params, ports)?) as Box<dyn Skill<W>>)
        })
    }

    pub fn get(&self, name: &str) -> Option<&SkillEntry<W>> {
        self.entries.get(name)
    }

    pub fn names(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.entries.keys().copied()
    }

    /// Manifests of the registered skills followed by the engine built-ins.
    pub fn manifests(&self) -> Vec<Manifest> {
        let mut all: Vec<Manifest> = self.entries.values().map(|e| e.manifest.clone()).collect();
        all.extend(crate::builtins::manifests());
        all
    }
}
