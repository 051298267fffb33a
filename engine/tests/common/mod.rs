//! Test fixtures: a world that logs what skills did, and skills whose
//! behaviour is scripted by their parameters.

#![allow(dead_code)]

use std::path::Path;

use sonotree_engine::blackboard::Slot;
use sonotree_engine::event::Measurement;
use sonotree_engine::limits::SiteLimits;
use sonotree_engine::run::{Outcome, Runner, SimClock};
use sonotree_engine::skill::{Hazard, Manifest, ParamSpec, Params, Ports, Registry, Skill};
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::{Value, ValueType};
use sonotree_engine::{Context, Procedure, Status, load_str};

/// What the test skills did, in order: ("start"|"tick"|"halt", label).
#[derive(Default, Debug)]
pub struct World {
    pub log: Vec<(&'static str, String)>,
    pub force_n: f64,
    /// What the `alive` condition checks.
    pub dead: bool,
}

impl World {
    pub fn count(&self, what: &str, label: &str) -> usize {
        self.log.iter().filter(|(w, l)| *w == what && l == label).count()
    }
}

/// Runs for `ticks` ticks (counting the first), then returns `result`.
struct Busy {
    label: String,
    ticks: u64,
    left: u64,
    result: Status,
}

impl Skill<World> for Busy {
    fn start(&mut self, cx: &mut Context<World>) -> Status {
        cx.world.log.push(("start", self.label.clone()));
        self.left = self.ticks;
        self.tick(cx)
    }
    fn tick(&mut self, cx: &mut Context<World>) -> Status {
        cx.world.log.push(("tick", self.label.clone()));
        self.left = self.left.saturating_sub(1);
        if self.left == 0 { self.result } else { Status::Running }
    }
    fn halt(&mut self, cx: &mut Context<World>) {
        cx.world.log.push(("halt", self.label.clone()));
    }
}

/// Adds one to a plain-number blackboard entry.
struct Incr {
    slot: Slot,
}

impl Skill<World> for Incr {
    fn tick(&mut self, cx: &mut Context<World>) -> Status {
        let v = cx.bb.get(self.slot).and_then(Value::as_quantity).map(|q| q.si).unwrap_or(0.0);
        match cx.bb.set(self.slot, Value::Quantity(Quantity::plain(v + 1.0))) {
            Ok(()) => Status::Success,
            Err(_) => Status::Failure,
        }
    }
}

/// A force guard reading the world's force.
struct ForceBelow {
    max: f64,
    last: f64,
}

impl Skill<World> for ForceBelow {
    fn tick(&mut self, cx: &mut Context<World>) -> Status {
        self.last = cx.world.force_n;
        if self.last.is_finite() && self.last < self.max { Status::Success } else { Status::Failure }
    }
    fn measurement(&self) -> Option<Measurement> {
        Some(Measurement { measured: Quantity::new(self.last, Dim::FORCE), limit: Quantity::new(self.max, Dim::FORCE) })
    }
}

/// A collision: the force jumps to 9 N and the skill fails, in one tick.
struct Knocked;

impl Skill<World> for Knocked {
    fn tick(&mut self, cx: &mut Context<World>) -> Status {
        cx.world.force_n = 9.0;
        Status::Failure
    }
}

/// A condition without a measurement: fails once the world is dead.
struct Alive;

impl Skill<World> for Alive {
    fn tick(&mut self, cx: &mut Context<World>) -> Status {
        if cx.world.dead { Status::Failure } else { Status::Success }
    }
}

/// A skill that moves in contact (for the safety lint); it works like Busy.
pub fn registry() -> Registry<World> {
    let mut r = Registry::new();
    let busy_params = |m: Manifest| {
        m.param(ParamSpec::text("label", "name in the log").default("busy"))
            .param(ParamSpec::count("ticks", "ticks until done").default("1"))
            .param(ParamSpec::choice("result", &["success", "failure"], "final status").default("success"))
    };
    fn make_busy(p: &Params, _: &Ports) -> Result<Box<dyn Skill<World>>, String> {
        let result = if p.text("result")? == "success" { Status::Success } else { Status::Failure };
        Ok(Box::new(Busy { label: p.text("label")?.to_string(), ticks: p.count("ticks")?, left: 0, result }))
    }
    r.register(busy_params(Manifest::new("busy", "Run for some ticks")), make_busy).unwrap();
    r.register(
        busy_params(Manifest::new("press", "Move in contact").needs("arm").moves_in_contact()).param(
            ParamSpec::quantity("force", Dim::FORCE, "contact force")
                .default("5 N")
                .range("0 N", "20 N")
                .capped_by("max_force")
                .held_under("force_below", "max"),
        ),
        make_busy,
    )
    .unwrap();
    r.register(
        Manifest::new("incr", "Add one to an entry").writes("counter", ValueType::Quantity(Dim::NONE), "the count"),
        |_, ports| Ok(Box::new(Incr { slot: ports.slot("counter")? })),
    )
    .unwrap();
    r.register(
        Manifest::new("force_below", "Holds while the force is below max")
            .needs("force")
            .param(ParamSpec::quantity("max", Dim::FORCE, "limit").capped_by("max_force"))
            .guards_against(Hazard::MovesInContact),
        |p, _| Ok(Box::new(ForceBelow { max: p.si("max")?, last: 0.0 })),
    )
    .unwrap();
    r.register(Manifest::new("alive", "Holds while the world is alive").condition(), |_, _| Ok(Box::new(Alive)))
        .unwrap();
    r.register(Manifest::new("knocked", "The arm is knocked: 9 N, and failure"), |_, _| Ok(Box::new(Knocked))).unwrap();
    r.register(
        Manifest::new("read_length", "Reads a length").reads("distance", ValueType::Quantity(Dim::LENGTH), "a length"),
        |_, _| Ok(Box::new(Busy { label: "read".into(), ticks: 1, left: 0, result: Status::Success })),
    )
    .unwrap();
    r
}

pub fn site() -> SiteLimits {
    SiteLimits::parse("site.yaml", "site: test\nlimits:\n  max_force: 10 N\n  max_speed: 20 mm/s\n").unwrap()
}

pub fn load(yaml: &str) -> Procedure<World> {
    match load_str(Path::new("t.yaml"), yaml, &registry(), &site(), &[]) {
        Ok(p) => p,
        Err(d) => panic!("load failed:\n{d}"),
    }
}

pub fn load_err(yaml: &str) -> String {
    match load_str(Path::new("t.yaml"), yaml, &registry(), &site(), &[]) {
        Ok(_) => panic!("expected a load error"),
        Err(d) => d.to_string(),
    }
}

/// A procedure around a tree, with a period of 10 ms.
pub fn runner(tree: &str) -> Runner<World> {
    let yaml = format!("procedure: t\nrequires: [arm, force]\ntree:\n{}", indent(tree));
    Runner::new(load(&yaml), 0.01)
}

pub fn indent(s: &str) -> String {
    s.lines().map(|l| format!("  {l}\n")).collect()
}

/// Step until done (at most `max` ticks); returns the outcome and ticks used.
pub fn run(r: &mut Runner<World>, w: &mut World, max: u64) -> (Option<Outcome>, u64) {
    for _ in 0..max {
        if let Some(o) = r.step(w, &mut SimClock) {
            return (Some(o), r.tick);
        }
    }
    (None, r.tick)
}
