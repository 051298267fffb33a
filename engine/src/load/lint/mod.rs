//! The static safety lint: rules about what a procedure does rather than
//! how it is written. A skill that creates a hazard must be under a guard
//! that covers it, a guard's condition must decide at once, a loop must be
//! bounded, and a target held within noise of its guard's limit is a
//! warning.
//!
//! The walk shows the lint each [`Site`] a rule may care about as it meets
//! it (a hazard a skill node creates, a guard's condition, a loop), and,
//! once a procedure has loaded, what it has seen of it as a whole
//! ([`Seen`]); each rule reports what breaks it, and the lint tags each
//! report with the rule's name. The lint knows nothing of the walk but
//! these.
//!
//! Each rule names the hazards of the site's register whose control it
//! enforces ([`LintRule::hazards`], ids of the shipped config/hazards.yaml),
//! so that `sonotree hazards` traces them.
//!
//! Adding a rule: a file here with a type that implements [`LintRule`], and
//! its entry in [`RULES`]. A new kind of hazard also needs its variant of
//! [`Hazard`] (in skill.rs), which skills declare and guard conditions cover.

mod catheter_needs_visibility_guard;
mod contact_needs_force_guard;
mod energy_needs_margin_guard;
mod guard_names_hazard;
mod guard_needs_condition;
mod loop_needs_bound;
mod target_within_noise_of_guard;

use super::GuardInfo;
use super::params::Scope;
use crate::diag::{Diagnostic, Loc};
use crate::hazards::HazardRegister;
use crate::limits::{Limit, Profile};
use crate::skill::{Hazard, Manifest, Registry};
use crate::units::Quantity;
use crate::yaml::Node;

/// Every rule of the lint.
const RULES: &[&dyn LintRule] = &[
    &contact_needs_force_guard::ContactNeedsForceGuard,
    &catheter_needs_visibility_guard::CatheterNeedsVisibilityGuard,
    &energy_needs_margin_guard::EnergyNeedsMarginGuard,
    &guard_needs_condition::GuardNeedsCondition,
    &loop_needs_bound::LoopNeedsBound,
    &target_within_noise_of_guard::TargetWithinNoiseOfGuard,
    &guard_names_hazard::GuardNamesHazard,
];

/// A rule of the lint; it implements the checks it needs.
trait LintRule {
    /// Its name, printed after each of its reports: `[rule NAME]`.
    fn name(&self) -> &'static str;
    /// The ids of the hazards whose control it enforces (in the register).
    fn hazards(&self) -> &'static [&'static str];
    /// Report what breaks the rule at one site of the walk.
    fn check(&self, _site: &Site, _out: &mut Vec<Diagnostic>) {}
    /// Report what breaks the rule in a procedure that loaded.
    fn check_procedure(&self, _seen: &Seen, _out: &mut Vec<Diagnostic>) {}
}

/// A place in the procedure a rule may care about, as the walk meets it.
pub(super) enum Site<'a> {
    /// A hazard a skill node creates (one site for each its manifest
    /// lists, in that order), with the hazards the guards on its path cover.
    Hazard { skill: &'a str, hazard: Hazard, cover: &'a [Hazard], at: &'a Loc },
    /// A guard's condition as written (a procedure guard's, or
    /// `guard: { while: }`), before it is built.
    GuardCondition { condition: &'a Node, skills: &'a dyn Skills },
    /// A loop and its bound: `retry` or `repeat` and its `times:`, or a
    /// `guard` with `then: retry` and its `max_retries:`.
    Loop { kind: &'a str, bound: Option<&'a Node>, at: &'a Loc },
}

impl Site<'_> {
    /// The skill and place of a site where it creates `hazard` and no guard
    /// on its path covers it.
    fn uncovered(&self, hazard: Hazard) -> Option<(&str, &Loc)> {
        match self {
            Site::Hazard { skill, hazard: h, cover, at } if *h == hazard && !cover.contains(h) => Some((skill, at)),
            _ => None,
        }
    }
}

/// The manifests of the skills a procedure may use, by name.
pub(super) trait Skills {
    fn manifest(&self, name: &str) -> Option<&Manifest>;
}

impl<W> Skills for Registry<W> {
    fn manifest(&self, name: &str) -> Option<&Manifest> {
        self.get(name).map(|e| &e.manifest)
    }
}

/// What the walk saw of a procedure that loaded.
pub(super) struct Seen<'a> {
    /// The quantity parameters of its skill nodes, in the order they came.
    pub(super) quantities: &'a [QuantityParam],
    /// The site's sensor noise (one standard deviation of each quantity).
    pub(super) noise: &'a [Limit],
    /// Its parameters, and where each is set.
    pub(super) scope: &'a Scope,
    /// Its guards, as written.
    pub(super) guards: &'a [GuardInfo],
    /// The site's profile and hazard register.
    pub(super) profile: Profile,
    pub(super) register: Option<&'a HazardRegister>,
}

/// A quantity parameter of a skill node, and where its value came from.
pub(super) struct QuantityParam {
    pub(super) skill: &'static str,
    pub(super) param: &'static str,
    pub(super) value: Quantity,
    pub(super) loc: Loc,
    /// `name` when the value is `$name` (or a fraction of it).
    pub(super) source: Option<String>,
    /// The guard condition's (skill, parameter) a target is held under.
    pub(super) under: Option<(&'static str, &'static str)>,
    /// The node is (in) a guard's condition.
    pub(super) in_guard: bool,
}

/// Every rule's name and the ids of the hazards whose control it enforces.
pub fn rules() -> impl Iterator<Item = (&'static str, &'static [&'static str])> {
    RULES.iter().map(|r| (r.name(), r.hazards()))
}

/// Every rule's reports at one site, in the order of [`RULES`].
pub(super) fn check(site: &Site) -> Vec<Diagnostic> {
    reports(|rule, out| rule.check(site, out))
}

/// Every rule's reports on a procedure that loaded, in file order.
pub(super) fn check_procedure(seen: &Seen) -> Vec<Diagnostic> {
    let mut out = reports(|rule, out| rule.check_procedure(seen, out));
    out.sort_by_key(|d| (d.loc.line, d.loc.col));
    out.dedup();
    out
}

/// What `check` has each rule report, each report tagged with its rule.
fn reports(check: impl Fn(&dyn LintRule, &mut Vec<Diagnostic>)) -> Vec<Diagnostic> {
    let mut out = vec![];
    for &rule in RULES {
        let from = out.len();
        check(rule, &mut out);
        for d in &mut out[from..] {
            d.rule = Some(rule.name());
        }
    }
    out
}
