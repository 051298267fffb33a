//! Running a procedure: a fixed tick period, an injected clock, procedure
//! guards evaluated before the tree every tick, reactions, and the events of
//! the run.

use std::time::{Duration, Instant};

use crate::event::{Event, EventKind};
use crate::load::Procedure;
use crate::tree::{NodeStatus, Status, TickInput, guard_event};

/// The time source of a run.
pub trait Clock {
    /// Called after each tick's work. Returns how long the work took when it
    /// overran the period (a real-time clock), then waits for the next tick.
    fn end_tick(&mut self, period: f64) -> Option<f64>;
    /// Time is simulated (ticks follow at once): off-thread work lands by
    /// simulated time, so a run repeats tick for tick.
    fn simulated(&self) -> bool;
    /// Tick timing so far, for a clock that measures it (real time).
    fn timing(&self) -> Option<TickTiming> {
        None
    }
}

/// Simulated time: ticks follow each other at once, time is `tick * period`.
#[derive(Debug, Default, Clone, Copy)]
pub struct SimClock;

impl Clock for SimClock {
    fn end_tick(&mut self, _period: f64) -> Option<f64> {
        None
    }
    fn simulated(&self) -> bool {
        true
    }
}

/// Monotonic wall-clock time: sleeps to the next deadline, reports ticks
/// whose work overran the period, and keeps the distribution of the tick
/// durations and of the wake-up lateness ([`TickTiming`]).
#[derive(Debug, Clone)]
pub struct MonotonicClock {
    next_deadline: Option<Instant>,
    tick_start: Instant,
    took: Histogram,
    late: Histogram,
}

impl Default for MonotonicClock {
    fn default() -> Self {
        MonotonicClock {
            next_deadline: None,
            tick_start: Instant::now(),
            took: Histogram::default(),
            late: Histogram::default(),
        }
    }
}

impl Clock for MonotonicClock {
    fn end_tick(&mut self, period: f64) -> Option<f64> {
        let now = Instant::now();
        let took = now.duration_since(self.tick_start).as_secs_f64();
        self.took.add(took);
        let deadline = self.next_deadline.unwrap_or(self.tick_start) + Duration::from_secs_f64(period);
        let overrun = (took > period).then_some(took);
        let next = if deadline > now {
            std::thread::sleep(deadline - now);
            deadline
        } else {
            // Late: start the next period now rather than bursting to catch up.
            now
        };
        self.next_deadline = Some(next);
        self.tick_start = Instant::now();
        // How late the next tick starts after its deadline (the sleep's
        // wake-up jitter, or an overrun's delay).
        self.late.add(self.tick_start.saturating_duration_since(deadline).as_secs_f64());
        overrun
    }
    fn simulated(&self) -> bool {
        false
    }
    fn timing(&self) -> Option<TickTiming> {
        Some(TickTiming {
            ticks: self.took.count,
            duration_p50_s: self.took.quantile(0.5),
            duration_p99_s: self.took.quantile(0.99),
            duration_max_s: self.took.max_s,
            late_p99_s: self.late.quantile(0.99),
            late_max_s: self.late.max_s,
        })
    }
}

/// Tick timing of a real-time run: how long each tick's work took (the
/// tree, the drivers' step and whatever the loop does between ticks), and
/// how late each tick started after its deadline (the period's jitter).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TickTiming {
    pub ticks: u64,
    pub duration_p50_s: f64,
    pub duration_p99_s: f64,
    pub duration_max_s: f64,
    pub late_p99_s: f64,
    pub late_max_s: f64,
}

/// Durations in 1 us bins up to 20 ms (the last bin holds the rest), and
/// the exact maximum: no allocation per tick.
#[derive(Debug, Clone)]
struct Histogram {
    bins: Vec<u32>,
    count: u64,
    max_s: f64,
}

const BIN_S: f64 = 1e-6;
const BINS: usize = 20_000;

impl Default for Histogram {
    fn default() -> Self {
        Histogram { bins: vec![0; BINS], count: 0, max_s: 0.0 }
    }
}

impl Histogram {
    fn add(&mut self, s: f64) {
        let i = ((s / BIN_S) as usize).min(BINS - 1);
        self.bins[i] = self.bins[i].saturating_add(1);
        self.count += 1;
        self.max_s = self.max_s.max(s);
    }

    /// The upper edge of the bin holding quantile `q` (at most the maximum).
    fn quantile(&self, q: f64) -> f64 {
        let rank = (q * self.count as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, n) in self.bins.iter().enumerate() {
            seen += u64::from(*n);
            if seen >= rank {
                // The last bin holds everything above the range: its maximum.
                return if i + 1 == BINS { self.max_s } else { ((i + 1) as f64 * BIN_S).min(self.max_s) };
            }
        }
        self.max_s
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum Outcome {
    Success,
    Failure,
    /// A procedure guard fired; its reaction ran; the run stopped.
    Aborted {
        guard: String,
    },
    /// The run hit its time limit while the tree was still Running.
    TimedOut,
    /// The operator stopped the run (e.g. Ctrl-C); the tree was halted and
    /// its cleanups ran.
    Interrupted,
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    Running,
    /// Running the reaction of procedure guard `i`.
    Reacting(usize),
    /// The tree is done; halted `finally` cleanups are still running.
    Finishing(Outcome),
    Done(Outcome),
}

/// Drives a procedure tick by tick.
pub struct Runner<W> {
    pub procedure: Procedure<W>,
    pub period: f64,
    pub tick: u64,
    pub events: Vec<Event>,
    phase: Phase,
}

impl<W> Runner<W> {
    pub fn new(procedure: Procedure<W>, period: f64) -> Self {
        Runner { procedure, period, tick: 0, events: Vec::with_capacity(256), phase: Phase::Running }
    }

    /// Seconds since the start (of the tick about to run).
    pub fn now(&self) -> f64 {
        self.tick as f64 * self.period
    }

    pub fn outcome(&self) -> Option<&Outcome> {
        match &self.phase {
            Phase::Done(o) => Some(o),
            _ => None,
        }
    }

    /// One tick: guards, then the tree (or the active reaction), then the
    /// cleanups of halted `finally` nodes. Returns the outcome once the run
    /// is over.
    pub fn step(&mut self, world: &mut W, clock: &mut dyn Clock) -> Option<Outcome> {
        if let Phase::Done(o) = &self.phase {
            return Some(o.clone());
        }
        let now = self.now();
        let (tick, period) = (self.tick, self.period);
        self.procedure.tree.lockstep = clock.simulated();
        macro_rules! input {
            () => {
                TickInput { world: &mut *world, now, tick, period, events: &mut self.events }
            };
        }
        match self.phase.clone() {
            Phase::Running => match self.violated_guard(world) {
                Some(i) => {
                    let p = &mut self.procedure;
                    p.tree.halt(p.root, input!());
                    self.phase = Phase::Reacting(i);
                    self.react(i, world);
                }
                None => match self.procedure.tree.tick(self.procedure.root, input!()) {
                    Status::Running => {}
                    Status::Success => self.phase = Phase::Finishing(Outcome::Success),
                    // A failure that a violated guard explains (a driver that died
                    // during the tick, say) is that guard's abort, with its reaction.
                    Status::Failure => match self.violated_guard(world) {
                        Some(i) => {
                            self.phase = Phase::Reacting(i);
                            self.react(i, world);
                        }
                        None => self.phase = Phase::Finishing(Outcome::Failure),
                    },
                },
            },
            Phase::Reacting(i) => self.react(i, world),
            Phase::Finishing(_) | Phase::Done(_) => {}
        }
        let p = &mut self.procedure;
        p.tree.tick_cleanups(TickInput { world: &mut *world, now, tick, period, events: &mut self.events });
        if let Phase::Finishing(o) = &self.phase
            && !p.tree.cleanups_pending()
        {
            self.phase = Phase::Done(o.clone());
        }
        if let Some(took) = clock.end_tick(period) {
            self.events.push(Event {
                tick,
                t: now,
                node: None,
                kind: EventKind::Overrun { took_s: took, period_s: period },
            });
        }
        self.tick += 1;
        self.outcome().cloned()
    }

    /// The first procedure guard whose condition does not hold now, with its
    /// event recorded.
    fn violated_guard(&mut self, world: &mut W) -> Option<usize> {
        let (now, tick, period) = (self.now(), self.tick, self.period);
        let p = &mut self.procedure;
        for (i, g) in p.guards.iter().enumerate() {
            // The event carries this condition's measurement or none, never
            // one the tree left behind (a measured condition that failed in it).
            p.tree.take_measurement();
            let input = TickInput { world: &mut *world, now, tick, period, events: &mut self.events };
            let s = p.tree.tick(g.condition, input);
            p.tree.halt(g.condition, TickInput { world: &mut *world, now, tick, period, events: &mut self.events });
            if s != Status::Success {
                let m = p.tree.take_measurement();
                self.events.push(guard_event(&p.tree, tick, now, g, m));
                return Some(i);
            }
        }
        None
    }

    fn react(&mut self, i: usize, world: &mut W) {
        let (now, tick, period) = (self.now(), self.tick, self.period);
        let p = &mut self.procedure;
        let name = p.guards[i].name.clone();
        let done = match p.guards[i].reaction {
            Some(r) => {
                let s = p.tree.tick(r, TickInput { world, now, tick, period, events: &mut self.events });
                if s != Status::Running {
                    self.events.push(Event {
                        tick,
                        t: now,
                        node: Some(r),
                        kind: EventKind::Log { text: format!("reaction of guard {name} ended: {s:?}") },
                    });
                }
                s != Status::Running
            }
            None => true,
        };
        if done {
            self.phase = Phase::Finishing(Outcome::Aborted { guard: name });
        }
    }

    /// Stop the run now (e.g. the time limit): halts the tree; the outcome is
    /// `outcome` once cleanups finish.
    pub fn stop(&mut self, world: &mut W, outcome: Outcome) {
        let (now, tick, period) = (self.now(), self.tick, self.period);
        let p = &mut self.procedure;
        p.tree.halt(p.root, TickInput { world, now, tick, period, events: &mut self.events });
        for g in &p.guards {
            if let Some(r) = g.reaction {
                p.tree.halt(r, TickInput { world, now, tick, period, events: &mut self.events });
            }
        }
        self.phase = if p.tree.cleanups_pending() { Phase::Finishing(outcome) } else { Phase::Done(outcome) };
    }

    /// Stop the run at once: halt the tree and the cleanups of halted
    /// `finally` nodes; the outcome is `outcome` now. For when waiting for
    /// cleanups is over (a cleanup that does not end).
    pub fn abort(&mut self, world: &mut W, outcome: Outcome) {
        self.stop(world, outcome.clone());
        let (now, tick, period) = (self.now(), self.tick, self.period);
        let input = TickInput { world, now, tick, period, events: &mut self.events };
        self.procedure.tree.abort_cleanups(input);
        self.phase = Phase::Done(outcome);
    }

    /// The path of the deepest Running node (for progress lines), the first
    /// in tree order among equally deep ones. Deepest, not the first
    /// running child all the way down: in a parallel the first children are
    /// usually watchers that run all along (a pose estimate, a detector),
    /// and the branch doing the work is deeper.
    pub fn active_path(&self) -> &str {
        let t = &self.procedure.tree;
        let top = match &self.phase {
            Phase::Reacting(i) => match self.procedure.guards[*i].reaction {
                Some(r) => r,
                None => return "",
            },
            _ => self.procedure.root,
        };
        if t.status(top) != NodeStatus::Running {
            return "";
        }
        let (mut deepest, mut deepest_depth) = (top, 0);
        let mut stack = vec![(top, 0usize)];
        while let Some((id, depth)) = stack.pop() {
            if depth > deepest_depth {
                (deepest, deepest_depth) = (id, depth);
            }
            // Reversed, so that the first child is visited first.
            for &c in t.children_of(id).iter().rev() {
                if t.status(c) == NodeStatus::Running {
                    stack.push((c, depth + 1));
                }
            }
        }
        &t.meta[deepest as usize].path
    }

    /// Guard violations so far.
    pub fn guard_events(&self) -> impl Iterator<Item = &Event> {
        self.events.iter().filter(|e| matches!(e.kind, EventKind::GuardViolation { .. }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_timing_quantiles_come_from_the_histogram() {
        let mut h = Histogram::default();
        for us in 1..=100 {
            h.add(us as f64 * 1e-6 - 1e-7);
        }
        h.add(0.5); // one tick beyond the bins' 20 ms
        assert_eq!(h.count, 101);
        assert!((h.quantile(0.5) - 51e-6).abs() < 1.5e-6, "{}", h.quantile(0.5));
        assert!((h.quantile(0.99) - 100e-6).abs() < 1.5e-6, "{}", h.quantile(0.99));
        assert_eq!(h.quantile(1.0), 0.5);
        assert_eq!(h.max_s, 0.5);
    }

    #[test]
    fn only_the_simulated_clock_is_lockstep() {
        assert!(SimClock.simulated());
        assert!(SimClock.timing().is_none());
        let mut c = MonotonicClock::default();
        assert!(!c.simulated());
        c.end_tick(1e-4);
        assert_eq!(c.timing().map(|t| t.ticks), Some(1));
    }
}
