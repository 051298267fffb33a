//! The tree model and its executor.
//!
//! Nodes live in one arena (`Vec<Node>`), children as index ranges into one
//! flat list, per-node run state in a parallel vector: a tick walks indices,
//! dispatches on an enum and allocates nothing.
//!
//! Semantics follow BehaviorTree.CPP v4: a Running node that its parent stops
//! ticking is halted, and the halt reaches every Running descendant in the
//! same tick. tests/btcpp_parity.rs holds the nodes both engines have to
//! BT.CPP's own trace; where this engine differs it says so at the node.

use crate::blackboard::Blackboard;
use crate::builtins::Builtin;
use crate::diag::Loc;
use crate::event::{Event, EventKind, Measurement};
use crate::skill::{Context, Skill};

/// The result of ticking a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Success,
    Failure,
    Running,
}

/// A node's state between ticks: `Idle` before its first tick and after a
/// halt or reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeStatus {
    Idle,
    Running,
    Success,
    Failure,
}

impl NodeStatus {
    /// The name used in reports and recordings (as serialised).
    pub fn name(self) -> &'static str {
        match self {
            NodeStatus::Idle => "idle",
            NodeStatus::Running => "running",
            NodeStatus::Success => "success",
            NodeStatus::Failure => "failure",
        }
    }
}

impl From<Status> for NodeStatus {
    fn from(s: Status) -> Self {
        match s {
            Status::Success => NodeStatus::Success,
            Status::Failure => NodeStatus::Failure,
            Status::Running => NodeStatus::Running,
        }
    }
}

/// What `guard` does once its reaction has run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GuardThen {
    /// Start the body again, at most this many times.
    Retry(u32),
    Fail,
}

/// A node kind with its fixed configuration.
#[derive(Debug, Clone)]
pub enum Kind {
    Sequence,
    ReactiveSequence,
    Fallback,
    ReactiveFallback,
    /// Succeeds when `success` children succeeded, fails when `failure` failed.
    Parallel {
        success: u32,
        failure: u32,
    },
    /// Re-runs a failing child, at most `times` attempts.
    Retry {
        times: u32,
    },
    /// Runs a succeeding child `times` times.
    Repeat {
        times: u32,
    },
    /// children: [condition, body]; `max` bounds the iterations.
    RepeatUntil {
        max: Option<u32>,
    },
    /// `until`: the condition the child waits for (a `repeat_until`'s), named
    /// in the timeout event.
    Timeout {
        after_s: f64,
        until: Option<u32>,
    },
    Invert,
    ForceSuccess,
    ForceFailure,
    RunOnce,
    /// children: [while, do, on_violation?]
    Guard {
        then: GuardThen,
        has_reaction: bool,
    },
    /// children: [do, cleanup]
    Finally,
    /// Index into the built-in leaves (kept apart so that a node stays
    /// small: a tick walks the node array).
    Builtin(u32),
    /// Index into the skill instances.
    Skill(u32),
}

#[derive(Debug, Clone)]
pub struct Node {
    pub kind: Kind,
    pub(crate) first: u32,
    pub(crate) len: u32,
}

/// Where a node came from, for events and diagnostics.
#[derive(Debug, Clone)]
pub struct NodeMeta {
    /// e.g. `tree/sequence[2]/repeat_until/do/advance`
    pub path: String,
    pub loc: Loc,
    /// The keyword or skill name.
    pub name: String,
    /// The `name:` the procedure gave the node (a guard's), for events.
    pub label: Option<String>,
    /// What the node measures when it is a condition ("contact force").
    pub measures: Option<String>,
    /// The hazard ids a guard node's `hazard:` names, for its events.
    pub hazards: Vec<String>,
    /// A skill's or built-in leaf's parameters as the loader resolved them
    /// (defaults filled in, `$name`s replaced), for tools that draw the tree;
    /// a control node's configuration is in its [`Kind`].
    pub params: Vec<NodeParam>,
}

/// One resolved parameter of a node, as people read it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct NodeParam {
    pub name: String,
    /// The number in `unit`, or the word, flag or text.
    pub value: String,
    /// The quantity's unit (its preferred one: `8 N`, `6 mm/s`, `0.15 s`);
    /// empty for a plain number, a count, a word or a flag.
    pub unit: String,
}

impl NodeParam {
    pub fn quantity(name: &str, q: &crate::units::Quantity) -> NodeParam {
        let shown = q.to_string();
        let (value, unit) = match shown.split_once(' ') {
            Some((v, u)) if !q.dim.is_none() => (v.to_string(), u.to_string()),
            _ => (shown, String::new()),
        };
        NodeParam { name: name.to_string(), value, unit }
    }
    pub fn text(name: &str, value: impl ToString) -> NodeParam {
        NodeParam { name: name.to_string(), value: value.to_string(), unit: String::new() }
    }
}

#[derive(Debug, Clone, Copy)]
struct NodeState {
    status: NodeStatus,
    /// Current child or phase.
    cursor: u32,
    /// Attempts, iterations, or a stored result.
    count: u32,
    /// Time the node started (timeout, wait).
    started: f64,
    /// Tick at which a `finally` was last ticked (its detached cleanup then
    /// ran inside the tree's tick); other nodes do not keep it.
    last_tick: u64,
}

const FRESH: NodeState = NodeState { status: NodeStatus::Idle, cursor: 0, count: 0, started: 0.0, last_tick: u64::MAX };

/// `finally` phases (in `cursor`).
const FIN_BODY: u32 = 0;
const FIN_CLEANUP: u32 = 1;
const FIN_DETACHED: u32 = 2;

/// A built tree, ready to tick.
pub struct Tree<W> {
    pub(crate) nodes: Vec<Node>,
    pub(crate) children: Vec<u32>,
    pub meta: Vec<NodeMeta>,
    state: Vec<NodeState>,
    skills: Vec<Box<dyn Skill<W>>>,
    builtins: Vec<Builtin>,
    /// `finally` nodes whose cleanup runs on after they were halted.
    detached: Vec<u32>,
    /// The condition that failed last with a measurement, and what it measured.
    last_measurement: Option<(u32, Measurement)>,
    pub bb: Blackboard,
    /// The run's clock is simulated: off-thread work lands at the tick the
    /// simulated clock decides (see [`crate::work`]). The runner sets it.
    pub lockstep: bool,
    /// Replaying a real-time run: the ticks at which each node's off-thread
    /// work landed in it.
    landings: Option<LandingSchedule>,
}

/// Per node, the ticks at which its off-thread work landed, in order.
pub type LandingSchedule = std::collections::BTreeMap<u32, std::collections::VecDeque<u64>>;

/// Builds a tree bottom-up: children first, then their parent.
pub struct TreeBuilder<W> {
    tree: Tree<W>,
}

impl<W> Default for TreeBuilder<W> {
    fn default() -> Self {
        Self::new()
    }
}

impl<W> TreeBuilder<W> {
    pub fn new() -> Self {
        TreeBuilder {
            tree: Tree {
                nodes: vec![],
                children: vec![],
                meta: vec![],
                state: vec![],
                skills: vec![],
                builtins: vec![],
                detached: vec![],
                last_measurement: None,
                bb: Blackboard::default(),
                lockstep: true,
                landings: None,
            },
        }
    }

    pub fn bb(&mut self) -> &mut Blackboard {
        &mut self.tree.bb
    }

    /// Add a node over already-added children; returns its id.
    pub fn node(&mut self, kind: Kind, children: &[u32], meta: NodeMeta) -> u32 {
        let t = &mut self.tree;
        let first = t.children.len() as u32;
        t.children.extend_from_slice(children);
        t.nodes.push(Node { kind, first, len: children.len() as u32 });
        t.meta.push(meta);
        t.state.push(FRESH);
        t.nodes.len() as u32 - 1
    }

    pub fn builtin(&mut self, builtin: Builtin, meta: NodeMeta) -> u32 {
        let idx = self.tree.builtins.len() as u32;
        self.tree.builtins.push(builtin);
        self.node(Kind::Builtin(idx), &[], meta)
    }

    pub fn skill(&mut self, skill: Box<dyn Skill<W>>, meta: NodeMeta) -> u32 {
        let idx = self.tree.skills.len() as u32;
        self.tree.skills.push(skill);
        self.node(Kind::Skill(idx), &[], meta)
    }

    /// The condition node `id` waits for: a `repeat_until`'s condition.
    pub(crate) fn waited_condition(&self, id: u32) -> Option<u32> {
        let n = self.tree.nodes.get(id as usize)?;
        match n.kind {
            Kind::RepeatUntil { .. } => self.tree.children.get(n.first as usize).copied(),
            _ => None,
        }
    }

    pub fn finish(mut self) -> Tree<W> {
        let finals = self.tree.nodes.iter().filter(|n| matches!(n.kind, Kind::Finally)).count();
        self.tree.detached.reserve(finals);
        self.tree
    }
}

/// The clock and the world a tick runs in.
pub struct TickInput<'a, W> {
    pub world: &'a mut W,
    pub now: f64,
    pub tick: u64,
    pub period: f64,
    pub events: &'a mut Vec<Event>,
}

impl<W> Tree<W> {
    pub fn len(&self) -> usize {
        self.nodes.len()
    }
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }
    pub fn status(&self, id: u32) -> NodeStatus {
        self.state[id as usize].status
    }
    /// Statuses of every node, for tests and the recorder.
    pub fn statuses(&self) -> impl Iterator<Item = NodeStatus> + '_ {
        self.state.iter().map(|s| s.status)
    }
    pub fn children_of(&self, id: u32) -> &[u32] {
        let n = &self.nodes[id as usize];
        &self.children[n.first as usize..(n.first + n.len) as usize]
    }
    pub fn kind(&self, id: u32) -> &Kind {
        &self.nodes[id as usize].kind
    }
    /// The nodes inside a `finally`'s cleanup: what they log after a step
    /// failed is the cleanup's, not the failure's cause.
    pub fn cleanup_nodes(&self) -> Vec<bool> {
        let mut inside = vec![false; self.nodes.len()];
        for (id, n) in self.nodes.iter().enumerate() {
            if matches!(n.kind, Kind::Finally)
                && let Some(&cleanup) = self.children_of(id as u32).get(1)
            {
                let mut stack = vec![cleanup];
                while let Some(c) = stack.pop() {
                    inside[c as usize] = true;
                    stack.extend_from_slice(self.children_of(c));
                }
            }
        }
        inside
    }
    /// True while a halted `finally` still runs its cleanup.
    pub fn cleanups_pending(&self) -> bool {
        !self.detached.is_empty()
    }
    /// Replay a real-time run: off-thread work lands at the ticks it landed
    /// in the recording ([`crate::event::EventKind::WorkLanded`]), whatever
    /// the clock.
    pub fn set_landing_schedule(&mut self, schedule: LandingSchedule) {
        self.landings = Some(schedule);
    }

    /// The most recent measurement of a failed condition, with the
    /// condition's node (for guard events).
    pub fn take_measurement(&mut self) -> Option<(u32, Measurement)> {
        self.last_measurement.take()
    }

    fn exec<'a>(&'a mut self, input: TickInput<'a, W>) -> Exec<'a, W> {
        Exec {
            nodes: &self.nodes,
            children: &self.children,
            meta: &self.meta,
            st: &mut self.state,
            skills: &mut self.skills,
            builtins: &self.builtins,
            detached: &mut self.detached,
            last_measurement: &mut self.last_measurement,
            bb: &mut self.bb,
            world: input.world,
            events: input.events,
            now: input.now,
            tick: input.tick,
            period: input.period,
            lockstep: self.lockstep,
            landings: &mut self.landings,
        }
    }

    /// Tick the subtree rooted at `id`.
    pub fn tick(&mut self, id: u32, input: TickInput<'_, W>) -> Status {
        self.exec(input).tick(id)
    }

    /// Halt the subtree rooted at `id`; every Running descendant is halted in
    /// this call. Halted `finally` nodes keep running their cleanup, ticked by
    /// [`Tree::tick_cleanups`].
    pub fn halt(&mut self, id: u32, input: TickInput<'_, W>) {
        self.exec(input).halt(id)
    }

    /// Emergency stop: halt the cleanups of halted `finally` nodes too, so
    /// that nothing is left Running. For a cleanup that does not end (a
    /// `reactive_sequence` re-starting its waits, say) once the caller's
    /// patience is over.
    pub fn abort_cleanups(&mut self, input: TickInput<'_, W>) {
        let mut ex = self.exec(input);
        // Halting a cleanup may detach a `finally` inside it: keep popping.
        while let Some(id) = ex.detached.pop() {
            let cleanup = ex.child(id, 1);
            ex.halt(cleanup);
            ex.st[id as usize] = FRESH;
        }
    }

    /// Tick the cleanups of halted `finally` nodes that their parents did not
    /// tick this tick.
    pub fn tick_cleanups(&mut self, input: TickInput<'_, W>) {
        if self.detached.is_empty() {
            return;
        }
        let mut ex = self.exec(input);
        let mut i = 0;
        while i < ex.detached.len() {
            let id = ex.detached[i];
            let st = ex.st[id as usize];
            if st.cursor != FIN_DETACHED || st.last_tick == ex.tick {
                // Re-entered by its parent this tick, or finished there.
                if st.cursor != FIN_DETACHED {
                    ex.detached.swap_remove(i);
                } else {
                    i += 1;
                }
                continue;
            }
            let cleanup = ex.child(id, 1);
            if ex.tick(cleanup) != Status::Running {
                ex.st[id as usize] = FRESH;
                ex.detached.swap_remove(i);
            } else {
                i += 1;
            }
        }
    }
}

/// The context a skill sees, built from the executor's borrowed parts (a
/// macro rather than a method, so the skill itself can be borrowed beside it).
macro_rules! skill_context {
    ($ex:ident, $id:expr) => {
        Context {
            world: &mut *$ex.world,
            bb: &mut *$ex.bb,
            now: $ex.now,
            tick: $ex.tick,
            period: $ex.period,
            lockstep: $ex.lockstep,
            landings: &mut *$ex.landings,
            events: &mut *$ex.events,
            node: $id,
        }
    };
}

struct Exec<'a, W> {
    nodes: &'a [Node],
    children: &'a [u32],
    meta: &'a [NodeMeta],
    st: &'a mut [NodeState],
    skills: &'a mut [Box<dyn Skill<W>>],
    builtins: &'a [Builtin],
    detached: &'a mut Vec<u32>,
    last_measurement: &'a mut Option<(u32, Measurement)>,
    bb: &'a mut Blackboard,
    world: &'a mut W,
    events: &'a mut Vec<Event>,
    now: f64,
    tick: u64,
    period: f64,
    lockstep: bool,
    landings: &'a mut Option<LandingSchedule>,
}

impl<'a, W> Exec<'a, W> {
    #[inline]
    fn child(&self, id: u32, i: u32) -> u32 {
        let n = &self.nodes[id as usize];
        self.children[(n.first + i) as usize]
    }

    /// The children of `id` (a slice of the tree's, not of `self`, so that
    /// it stays valid while the children are ticked).
    #[inline]
    fn children_of(&self, id: u32) -> &'a [u32] {
        let n = &self.nodes[id as usize];
        &self.children[n.first as usize..(n.first + n.len) as usize]
    }

    #[inline]
    fn nchildren(&self, id: u32) -> u32 {
        self.nodes[id as usize].len
    }

    fn tick(&mut self, id: u32) -> Status {
        let i = id as usize;
        let was_running = self.st[i].status == NodeStatus::Running;
        if !was_running {
            self.restart(id);
        }
        let s = match &self.nodes[i].kind {
            Kind::Sequence => self.sequence(id, Status::Success),
            Kind::Fallback => self.sequence(id, Status::Failure),
            Kind::ReactiveSequence => self.reactive(id, Status::Success),
            Kind::ReactiveFallback => self.reactive(id, Status::Failure),
            &Kind::Parallel { success, failure } => self.parallel(id, success, failure),
            &Kind::Retry { times } => self.repeat(id, times, Status::Failure),
            &Kind::Repeat { times } => self.repeat(id, times, Status::Success),
            &Kind::RepeatUntil { max } => self.repeat_until(id, max),
            &Kind::Timeout { after_s, until } => self.timeout(id, after_s, until),
            Kind::Invert => match self.tick(self.child(id, 0)) {
                Status::Success => Status::Failure,
                Status::Failure => Status::Success,
                Status::Running => Status::Running,
            },
            Kind::ForceSuccess => match self.tick(self.child(id, 0)) {
                Status::Running => Status::Running,
                _ => Status::Success,
            },
            Kind::ForceFailure => match self.tick(self.child(id, 0)) {
                Status::Running => Status::Running,
                _ => Status::Failure,
            },
            Kind::RunOnce => self.run_once(id),
            &Kind::Guard { then, has_reaction } => self.guard(id, then, has_reaction),
            Kind::Finally => self.finally(id),
            &Kind::Builtin(b) => self.builtin(id, b),
            &Kind::Skill(k) => {
                let mut cx = skill_context!(self, id);
                let skill = &mut self.skills[k as usize];
                let s = if was_running { skill.tick(&mut cx) } else { skill.start(&mut cx) };
                if s == Status::Failure
                    && let Some(m) = skill.measurement()
                {
                    *self.last_measurement = Some((id, m));
                }
                s
            }
        };
        self.st[i].status = s.into();
        s
    }

    /// Tick a child of a composite: a built-in leaf in line (most leaves of
    /// a tree; it saves the call and the dispatch of [`Exec::tick`]),
    /// anything else through `tick`.
    #[inline(always)]
    fn tick_child(&mut self, id: u32) -> Status {
        let i = id as usize;
        let Kind::Builtin(b) = self.nodes[i].kind else { return self.tick(id) };
        let st = &mut self.st[i];
        if st.status != NodeStatus::Running {
            st.started = self.now;
        }
        let s = self.builtin(id, b);
        self.st[i].status = s.into();
        s
    }

    #[inline(always)]
    fn builtin(&mut self, id: u32, b: u32) -> Status {
        // The two constant leaves without the general call (whose result
        // carries a measurement).
        match self.builtins[b as usize] {
            Builtin::Succeed => return Status::Success,
            Builtin::Fail => return Status::Failure,
            _ => {}
        }
        let started = self.st[id as usize].started;
        let (s, m) = self.builtins[b as usize].tick(self.bb, self.events, self.now, started, self.tick, id);
        if s == Status::Failure
            && let Some(m) = m
        {
            *self.last_measurement = Some((id, m));
        }
        s
    }

    /// Fresh state for a node that starts (it was Idle, or completed earlier).
    ///
    /// Completed subtrees are not reset when they complete: a node that is
    /// not Running has no Running descendant, so a stale Success below it is
    /// harmless and is replaced when that node starts again. This keeps a
    /// tick to one visit per ticked node. Two states survive a restart: the
    /// memory of `run_once`, and a `finally` whose halted cleanup still runs.
    fn restart(&mut self, id: u32) {
        let i = id as usize;
        let st = &mut self.st[i];
        match self.nodes[i].kind {
            Kind::RunOnce => {
                let done = st.count;
                *st = FRESH;
                st.count = done;
            }
            Kind::Finally if st.cursor == FIN_DETACHED => {}
            // A leaf keeps no cursor or count: only when it started.
            Kind::Builtin(_) | Kind::Skill(_) => {}
            Kind::Parallel { .. } => {
                *st = FRESH;
                // Results of the previous run must not count in this one.
                for c in 0..self.nchildren(id) {
                    let ch = self.child(id, c) as usize;
                    if self.st[ch].status != NodeStatus::Running {
                        self.st[ch].status = NodeStatus::Idle;
                    }
                }
            }
            _ => *st = FRESH,
        }
        self.st[i].started = self.now;
    }

    /// `sequence` (until = Success) and `fallback` (until = Failure), with
    /// memory: a Running child is resumed, earlier children are not re-ticked.
    fn sequence(&mut self, id: u32, until: Status) -> Status {
        let children = self.children_of(id);
        let n = children.len() as u32;
        let mut c = self.st[id as usize].cursor;
        while c < n {
            match self.tick_child(children[c as usize]) {
                Status::Running => {
                    self.st[id as usize].cursor = c;
                    return Status::Running;
                }
                s if s == until => c += 1,
                s => return s,
            }
        }
        until
    }

    /// `reactive_sequence` / `reactive_fallback`: every tick starts from the
    /// first child; when child i is Running or decides the result, Running
    /// children after it are halted (BehaviorTree.CPP v4 ReactiveSequence).
    fn reactive(&mut self, id: u32, until: Status) -> Status {
        let children = self.children_of(id);
        for (c, &child) in children.iter().enumerate() {
            match self.tick_child(child) {
                s if s == until => {}
                s => {
                    for &later in &children[c + 1..] {
                        self.halt(later);
                    }
                    return s;
                }
            }
        }
        until
    }

    /// `parallel` (BehaviorTree.CPP v4 ParallelNode): unfinished children are
    /// ticked in order, and after each one the thresholds are checked, so
    /// the first child to decide wins and the children after it are not
    /// ticked. It fails as soon as success is out of reach. On completion the
    /// Running children are halted. The counts of finished children live in
    /// the node's state (`count` successes, `cursor` failures).
    fn parallel(&mut self, id: u32, need_success: u32, need_failure: u32) -> Status {
        let n = self.nchildren(id);
        for c in 0..n {
            let ch = self.child(id, c);
            if matches!(self.st[ch as usize].status, NodeStatus::Success | NodeStatus::Failure) {
                continue;
            }
            let s = self.tick_child(ch);
            let counts = &mut self.st[id as usize];
            match s {
                Status::Running => continue,
                Status::Success => counts.count += 1,
                Status::Failure => counts.cursor += 1,
            }
            let done = if counts.count >= need_success {
                Status::Success
            } else if counts.cursor >= need_failure || n - counts.cursor < need_success {
                Status::Failure
            } else {
                continue;
            };
            for c in 0..n {
                self.halt(self.child(id, c));
            }
            return done;
        }
        Status::Running
    }

    /// `retry` (again on Failure) and `repeat` (again on Success), at most
    /// `times` runs. As in BehaviorTree.CPP v4, a run that started and ended
    /// in this tick yields (Running) before the next one, so a loop over an
    /// instant child takes one tick per run; a run that ended after being
    /// Running is followed by the next one in the same tick.
    fn repeat(&mut self, id: u32, times: u32, again_on: Status) -> Status {
        let child = self.child(id, 0);
        loop {
            let resumed = self.st[child as usize].status == NodeStatus::Running;
            match self.tick(child) {
                Status::Running => return Status::Running,
                s if s == again_on => {
                    let st = &mut self.st[id as usize];
                    st.count += 1;
                    if st.count >= times {
                        st.count = 0;
                        return s;
                    }
                    if !resumed {
                        return Status::Running;
                    }
                }
                s => {
                    self.st[id as usize].count = 0;
                    return s;
                }
            }
        }
    }

    /// `repeat_until`: the condition is checked before each iteration; an
    /// iteration that succeeds yields the tick (Running), so the loop never
    /// stalls a tick however fast its body is. Fails when the body fails or
    /// after `max` iterations.
    fn repeat_until(&mut self, id: u32, max: Option<u32>) -> Status {
        let (cond, body) = (self.child(id, 0), self.child(id, 1));
        if self.st[id as usize].cursor == 0 {
            match self.tick(cond) {
                Status::Success => return Status::Success,
                Status::Running => return Status::Running,
                Status::Failure => self.st[id as usize].cursor = 1,
            }
        }
        let st_after = self.tick(body);
        let st = &mut self.st[id as usize];
        match st_after {
            Status::Running => Status::Running,
            Status::Failure => Status::Failure,
            Status::Success => {
                st.count += 1;
                st.cursor = 0;
                if max.is_some_and(|m| st.count >= m) { Status::Failure } else { Status::Running }
            }
        }
    }

    fn timeout(&mut self, id: u32, after_s: f64, until: Option<u32>) -> Status {
        let child = self.child(id, 0);
        if self.now - self.st[id as usize].started >= after_s {
            self.halt(child);
            let waited_for = until.map(|c| self.unmet(c, after_s));
            self.events.push(Event {
                tick: self.tick,
                t: self.now,
                node: Some(id),
                kind: EventKind::Timeout { after_s, waited_for },
            });
            return Status::Failure;
        }
        self.tick(child)
    }

    /// Why a condition waited for did not come true, for the timeout event.
    fn unmet(&self, cond: u32, after_s: f64) -> String {
        let after = crate::units::Quantity::new(after_s, crate::units::Dim::TIME);
        if let Kind::Builtin(b) = self.nodes[cond as usize].kind
            && let Some(text) = self.builtins[b as usize].unmet(self.bb, after)
        {
            return text;
        }
        format!("{} did not hold for {after}", self.meta[cond as usize].name)
    }

    /// `run_once`: the first run's result is remembered (in `count`: 1
    /// success, 2 failure) and returned from then on without ticking the child
    /// again. The memory survives halts.
    fn run_once(&mut self, id: u32) -> Status {
        match self.st[id as usize].count {
            1 => return Status::Success,
            2 => return Status::Failure,
            _ => {}
        }
        let s = self.tick(self.child(id, 0));
        self.st[id as usize].count = match s {
            Status::Success => 1,
            Status::Failure => 2,
            Status::Running => 0,
        };
        s
    }

    /// `guard`: the `while` condition is evaluated every tick before the body;
    /// on violation the body is halted in the same tick, the event recorded,
    /// the reaction run to completion, then `then` decides (retry or fail).
    fn guard(&mut self, id: u32, then: GuardThen, has_reaction: bool) -> Status {
        let (cond, body) = (self.child(id, 0), self.child(id, 1));
        if self.st[id as usize].cursor == 0 {
            *self.last_measurement = None;
            let holds = self.tick(cond) == Status::Success;
            // A condition that did not decide is stopped (and counts as violated).
            self.halt(cond);
            if holds {
                let s = self.tick(body);
                if s != Status::Running {
                    self.st[id as usize].count = 0;
                }
                return s;
            }
            self.halt(body);
            let m = self.last_measurement.take();
            self.events.push(violation(self.tick, self.now, id, self.meta, m));
            self.st[id as usize].cursor = 1;
        }
        if has_reaction {
            match self.tick(self.child(id, 2)) {
                Status::Running => return Status::Running,
                Status::Failure => {
                    let st = &mut self.st[id as usize];
                    (st.cursor, st.count) = (0, 0);
                    return Status::Failure;
                }
                Status::Success => {}
            }
        }
        let st = &mut self.st[id as usize];
        st.cursor = 0;
        match then {
            GuardThen::Retry(max) if st.count < max => {
                st.count += 1;
                Status::Running
            }
            _ => {
                st.count = 0;
                Status::Failure
            }
        }
    }

    /// `finally`: the cleanup child runs after the body, whether the body
    /// succeeded, failed or was halted (halted: the cleanup goes on as a
    /// detached task, ticked after the tree each tick). Returns the body's
    /// result, or Failure when the cleanup fails.
    fn finally(&mut self, id: u32) -> Status {
        let (body, cleanup) = (self.child(id, 0), self.child(id, 1));
        let i = id as usize;
        self.st[i].last_tick = self.tick;
        if self.st[i].cursor == FIN_DETACHED {
            // Re-entered while the cleanup of a halted run is still going.
            if self.tick(cleanup) == Status::Running {
                return Status::Running;
            }
            self.st[i].cursor = FIN_BODY;
        }
        if self.st[i].cursor == FIN_BODY {
            match self.tick(body) {
                Status::Running => return Status::Running,
                s => {
                    self.st[i].cursor = FIN_CLEANUP;
                    self.st[i].count = (s == Status::Failure) as u32;
                }
            }
        }
        let c = self.tick(cleanup);
        if c == Status::Running {
            return Status::Running;
        }
        let body_failed = self.st[i].count == 1;
        (self.st[i].cursor, self.st[i].count) = (FIN_BODY, 0);
        if c == Status::Failure || body_failed { Status::Failure } else { Status::Success }
    }

    /// Halt a Running node: every Running descendant is halted first (skills
    /// get their `halt`), then the node returns to Idle. A node that is not
    /// Running has no Running descendant, so there is nothing to do.
    fn halt(&mut self, id: u32) {
        let i = id as usize;
        if self.st[i].status != NodeStatus::Running {
            return;
        }
        match self.nodes[i].kind {
            Kind::Finally => return self.halt_finally(id),
            Kind::Skill(k) => {
                let mut cx = skill_context!(self, id);
                self.skills[k as usize].halt(&mut cx);
            }
            _ => {
                for c in 0..self.nchildren(id) {
                    self.halt(self.child(id, c));
                }
            }
        }
        let keep_once = matches!(self.nodes[i].kind, Kind::RunOnce).then_some(self.st[i].count);
        self.st[i] = FRESH;
        if let Some(c) = keep_once {
            self.st[i].count = c;
        }
    }

    /// A halted `finally`: its body is halted, and its cleanup (started now,
    /// or already running) goes on detached until it completes.
    fn halt_finally(&mut self, id: u32) {
        let i = id as usize;
        if self.st[i].cursor == FIN_BODY {
            self.halt(self.child(id, 0));
        }
        self.st[i].cursor = FIN_DETACHED;
        self.st[i].status = NodeStatus::Idle;
        if !self.detached.contains(&id) {
            self.detached.push(id);
        }
    }
}

/// The event of guard `id` whose condition failed with measurement `m`
/// (taken at condition node `m.0`).
fn violation(tick: u64, now: f64, id: u32, meta: &[NodeMeta], m: Option<(u32, Measurement)>) -> Event {
    let g = &meta[id as usize];
    let what = m.and_then(|(c, _)| meta.get(c as usize)).map(|c| c.measures.clone().unwrap_or_else(|| c.name.clone()));
    let m = m.map(|(_, m)| m);
    Event {
        tick,
        t: now,
        node: Some(id),
        kind: EventKind::GuardViolation {
            guard: g.label.clone().unwrap_or_else(|| g.path.clone()),
            path: g.path.clone(),
            what,
            measured: m.map(|m| m.measured.to_string()),
            limit: m.map(|m| m.limit.to_string()),
            measured_si: m.map(|m| m.measured.si),
            limit_si: m.map(|m| m.limit.si),
            hazards: g.hazards.clone(),
        },
    }
}

/// A procedure-level guard: its condition is ticked before the tree, every tick.
#[derive(Debug, Clone)]
pub struct ProcGuard {
    /// Its `name:`, or its path when it has none.
    pub name: String,
    /// Where it is in the file: `guards[0]/force_below`.
    pub path: String,
    pub condition: u32,
    pub reaction: Option<u32>,
    /// The hazard ids its `hazard:` names, for its events.
    pub hazards: Vec<String>,
}

/// A guard-violation event for a procedure-level guard.
pub(crate) fn guard_event<W>(
    tree: &Tree<W>,
    tick: u64,
    now: f64,
    g: &ProcGuard,
    m: Option<(u32, Measurement)>,
) -> Event {
    let mut e = violation(tick, now, g.condition, &tree.meta, m);
    if let EventKind::GuardViolation { guard, path, hazards, .. } = &mut e.kind {
        (*guard, *path, *hazards) = (g.name.clone(), g.path.clone(), g.hazards.clone());
    }
    e
}
