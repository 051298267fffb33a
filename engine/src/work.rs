//! Work that takes longer than a tick, off the control thread: the async
//! side of the skill API, in the spirit of BehaviorTree.CPP's
//! `ThreadedAction`. A skill owns a [`Worker`], hands it an input, stays
//! Running, and takes the result on a later tick; on halt it cancels.
//!
//! Determinism: under a simulated clock ([`crate::Context::lockstep`]) a
//! result lands at the tick the simulated clock decides, never when the
//! wall clock happens to finish it: [`Worker::take`] then waits for the
//! worker, so the result lands `latency` after its input (rounded up to
//! the next tick; at 0, the tick it was handed over, as if the work had
//! run inside the tick). On a real-time clock `take` never waits: the
//! result lands at the first tick after the worker finished, and the tick
//! goes on meanwhile; that tick goes into the run's events, so that a
//! replay of the recording lands the result on the same tick.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::event::{Event, EventKind};
use crate::skill::Context;

/// Set when the work's result is no longer wanted (the skill was halted):
/// long work may poll it and return early.
#[derive(Debug, Clone, Default)]
pub struct Cancel(Arc<AtomicBool>);

impl Cancel {
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// Why a worker can take no more work.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WorkerError {
    /// The previous input's result has not been taken yet.
    Busy,
    /// The worker thread ended (its work panicked).
    Gone,
}

impl std::fmt::Display for WorkerError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WorkerError::Busy => write!(f, "the worker is still busy with its last input"),
            WorkerError::Gone => write!(f, "the worker thread ended (its work panicked)"),
        }
    }
}

impl std::error::Error for WorkerError {}

struct InFlight {
    /// Simulated time at which the result may land, s.
    due_s: f64,
    cancel: Cancel,
}

/// A thread that runs one job at a time, `f(input, cancel) -> output`,
/// keeping whatever state `f` owns from one job to the next (a tracker's
/// template, say).
pub struct Worker<I, O> {
    inputs: Option<Sender<(I, Cancel)>>,
    outputs: Receiver<Option<O>>,
    in_flight: Option<InFlight>,
    /// Results of cancelled jobs still to come, to be dropped.
    stale: usize,
    latency_s: f64,
    thread: Option<JoinHandle<()>>,
}

impl<I: Send + 'static, O: Send + 'static> Worker<I, O> {
    /// Start the thread. `latency_s` is the compute time a simulated run
    /// models (0: the result lands on the tick of its input).
    pub fn spawn(
        name: &str,
        latency_s: f64,
        mut f: impl FnMut(I, &Cancel) -> O + Send + 'static,
    ) -> std::io::Result<Worker<I, O>> {
        let (inputs, jobs) = mpsc::channel::<(I, Cancel)>();
        let (done, outputs) = mpsc::channel();
        let thread = std::thread::Builder::new().name(name.to_string()).spawn(move || {
            for (input, cancel) in jobs {
                // A cancelled job is still answered (with nothing), so that
                // results and inputs stay paired.
                let out = (!cancel.is_cancelled()).then(|| f(input, &cancel));
                if done.send(out).is_err() {
                    break;
                }
            }
        })?;
        Ok(Worker {
            inputs: Some(inputs),
            outputs,
            in_flight: None,
            stale: 0,
            latency_s: latency_s.max(0.0),
            thread: Some(thread),
        })
    }

    /// Whether an input is being worked on (its result not taken yet).
    pub fn busy(&self) -> bool {
        self.in_flight.is_some()
    }

    /// Hand over an input at simulated time `now`.
    pub fn submit(&mut self, now: f64, input: I) -> Result<(), WorkerError> {
        if self.in_flight.is_some() {
            return Err(WorkerError::Busy);
        }
        let cancel = Cancel::default();
        let inputs = self.inputs.as_ref().ok_or(WorkerError::Gone)?;
        inputs.send((input, cancel.clone())).map_err(|_| WorkerError::Gone)?;
        self.in_flight = Some(InFlight { due_s: now + self.latency_s, cancel });
        Ok(())
    }

    /// The result of the input in flight, if it lands on this tick:
    ///
    /// - replaying a real-time run, on the tick it landed in the recording;
    /// - under the simulated clock, once its latency has passed;
    /// - in real time, as soon as the thread has it, and then the landing
    ///   is put in the run's events
    ///   ([`crate::event::EventKind::WorkLanded`]) for a replay.
    ///
    /// Where it lands by the first two, `take` waits for the thread if need
    /// be. `None` while it has not landed or when nothing is in flight.
    pub fn take<W>(&mut self, cx: &mut Context<'_, W>) -> Result<Option<O>, WorkerError> {
        let Some(job) = &self.in_flight else { return Ok(None) };
        if let Some(schedule) = cx.landings.as_mut() {
            let ticks = schedule.entry(cx.node).or_default();
            if ticks.front().is_none_or(|&t| t > cx.tick) {
                return Ok(None);
            }
            ticks.pop_front();
            return self.receive(true);
        }
        if cx.lockstep {
            if cx.now + 1e-9 < job.due_s {
                return Ok(None);
            }
            return self.receive(true);
        }
        let landed = self.receive(false)?;
        if landed.is_some() {
            cx.events.push(Event { tick: cx.tick, t: cx.now, node: Some(cx.node), kind: EventKind::WorkLanded });
        }
        Ok(landed)
    }

    /// The next result of the job in flight, the stale ones of cancelled
    /// jobs dropped: waiting for it, or only if it is there.
    fn receive(&mut self, wait: bool) -> Result<Option<O>, WorkerError> {
        loop {
            let answer = if wait {
                // Waits; a worker that died drops its sender, which ends the wait.
                self.outputs.recv().map_err(|_| WorkerError::Gone)
            } else {
                match self.outputs.try_recv() {
                    Ok(a) => Ok(a),
                    Err(TryRecvError::Empty) => return Ok(None),
                    Err(TryRecvError::Disconnected) => Err(WorkerError::Gone),
                }
            }?;
            if self.stale > 0 {
                self.stale -= 1;
                continue;
            }
            self.in_flight = None;
            // A job is answered with nothing only when cancelled, and
            // cancelled jobs are counted in `stale`: this one was not.
            return answer.map(Some).ok_or(WorkerError::Gone);
        }
    }

    /// Drop the input in flight: its result will not land (the work sees
    /// [`Cancel::is_cancelled`] and may stop early).
    pub fn cancel(&mut self) {
        if let Some(job) = self.in_flight.take() {
            job.cancel.0.store(true, Ordering::Relaxed);
            self.stale += 1;
        }
    }
}

impl<I, O> Drop for Worker<I, O> {
    fn drop(&mut self) {
        if let Some(job) = &self.in_flight {
            job.cancel.0.store(true, Ordering::Relaxed);
        }
        // Closing the input channel ends the thread's loop after its job.
        self.inputs = None;
        if let Some(t) = self.thread.take() {
            // Wait a little for a clean end; a job that will not stop is
            // left to finish on its own (the thread is detached).
            let deadline = std::time::Instant::now() + Duration::from_millis(200);
            while !t.is_finished() && std::time::Instant::now() < deadline {
                match self.outputs.recv_timeout(Duration::from_millis(10)) {
                    Ok(_) | Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            }
            if t.is_finished() {
                let _ = t.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blackboard::Blackboard;
    use crate::tree::LandingSchedule;

    /// What a skill's context holds, for `take`.
    #[derive(Default)]
    struct Run {
        bb: Blackboard,
        events: Vec<Event>,
        landings: Option<LandingSchedule>,
    }

    const NODE: u32 = 7;

    impl Run {
        /// `take` on the tick at `now` (1 ms ticks) as node [`NODE`].
        fn take<O: Send + 'static>(
            &mut self,
            w: &mut Worker<u32, O>,
            now: f64,
            lockstep: bool,
        ) -> Result<Option<O>, WorkerError> {
            let mut world = ();
            let mut cx = Context {
                world: &mut world,
                bb: &mut self.bb,
                now,
                tick: (now * 1e3).round() as u64,
                period: 1e-3,
                lockstep,
                landings: &mut self.landings,
                events: &mut self.events,
                node: NODE,
            };
            w.take(&mut cx)
        }
    }

    fn doubler(latency_s: f64) -> Worker<u32, u32> {
        Worker::spawn("test", latency_s, |x: u32, _: &Cancel| x * 2).expect("a thread")
    }

    #[test]
    fn in_lockstep_a_result_lands_after_its_latency_and_not_before() {
        let mut run = Run::default();
        let mut w = doubler(0.010);
        w.submit(1.0, 21).expect("idle");
        assert_eq!(w.submit(1.0, 1), Err(WorkerError::Busy));
        assert_eq!(run.take(&mut w, 1.005, true), Ok(None));
        assert!(w.busy());
        assert_eq!(run.take(&mut w, 1.010, true), Ok(Some(42)));
        assert!(!w.busy());
        assert_eq!(run.take(&mut w, 1.011, true), Ok(None));
        assert!(run.events.is_empty(), "simulated time needs no record of landings");
    }

    #[test]
    fn at_zero_latency_the_result_lands_on_the_tick_of_its_input() {
        let mut run = Run::default();
        let mut w = doubler(0.0);
        for x in 0..100 {
            w.submit(x as f64, x).expect("idle");
            assert_eq!(run.take(&mut w, x as f64, true), Ok(Some(2 * x)));
        }
    }

    #[test]
    fn in_real_time_take_never_waits_and_the_landing_is_recorded() {
        let mut run = Run::default();
        let (gate_tx, gate) = mpsc::channel::<()>();
        let gate = std::sync::Mutex::new(gate);
        let mut w = Worker::spawn("gated", 0.0, move |x: u32, _: &Cancel| {
            let _ = gate.lock().map(|g| g.recv());
            x + 1
        })
        .expect("a thread");
        w.submit(0.0, 1).expect("idle");
        // The job is held at the gate: the tick goes on.
        assert_eq!(run.take(&mut w, 0.0, false), Ok(None));
        gate_tx.send(()).expect("the worker waits");
        let mut got = None;
        for k in 1..1000 {
            if let Some(v) = run.take(&mut w, k as f64 * 1e-3, false).expect("alive") {
                got = Some((k, v));
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let (k, v) = got.expect("the result came");
        assert_eq!(v, 2);
        assert_eq!(run.events.len(), 1);
        assert_eq!(
            (run.events[0].tick, run.events[0].node, &run.events[0].kind),
            (k, Some(NODE), &EventKind::WorkLanded)
        );
    }

    #[test]
    fn a_replay_lands_each_result_on_its_recorded_tick() {
        let mut run = Run { landings: Some(LandingSchedule::from([(NODE, [3u64, 9].into())])), ..Run::default() };
        let mut w = doubler(0.0);
        w.submit(0.0, 1).expect("idle");
        // Simulated time would land it at once; the recording says tick 3.
        for t in 0..3 {
            assert_eq!(run.take(&mut w, t as f64 * 1e-3, true), Ok(None), "tick {t}");
        }
        assert_eq!(run.take(&mut w, 0.003, true), Ok(Some(2)));
        w.submit(0.004, 5).expect("idle");
        assert_eq!(run.take(&mut w, 0.008, true), Ok(None));
        assert_eq!(run.take(&mut w, 0.009, true), Ok(Some(10)));
        assert!(run.events.is_empty());
    }

    #[test]
    fn a_cancelled_result_never_lands_and_the_next_one_does() {
        let mut run = Run::default();
        let mut w = doubler(0.0);
        w.submit(0.0, 5).expect("idle");
        w.cancel();
        assert!(!w.busy());
        w.submit(0.0, 7).expect("idle after cancel");
        assert_eq!(run.take(&mut w, 0.0, true), Ok(Some(14)));
    }

    #[test]
    fn a_panicking_job_is_reported_not_waited_for() {
        let mut run = Run::default();
        let mut w = Worker::spawn("panics", 0.0, |_: u32, _: &Cancel| -> u32 { panic!("boom") }).expect("a thread");
        w.submit(0.0, 1).expect("idle");
        assert_eq!(run.take(&mut w, 0.0, true), Err(WorkerError::Gone));
    }
}
