//! Semantics of every node type, halting and reactive re-evaluation.

mod common;

use common::*;
use sonotree_engine::event::EventKind;
use sonotree_engine::run::{Outcome, SimClock};
use sonotree_engine::tree::NodeStatus;
use sonotree_engine::units::Quantity;
use sonotree_engine::value::Value;

fn set_bb(r: &mut sonotree_engine::Runner<World>, key: &str, v: f64) {
    let bb = &mut r.procedure.tree.bb;
    let slot = bb.slot(key).expect("declared");
    bb.set(slot, Value::Quantity(Quantity::plain(v))).unwrap();
}

#[test]
fn sequence_resumes_the_running_child_and_does_not_retick_earlier_ones() {
    let mut r = runner("sequence:\n  - busy: { label: a }\n  - busy: { label: b, ticks: 3 }\n  - busy: { label: c }");
    let mut w = World::default();
    let (o, ticks) = run(&mut r, &mut w, 10);
    assert_eq!(o, Some(Outcome::Success));
    assert_eq!(ticks, 3);
    assert_eq!((w.count("start", "a"), w.count("tick", "a")), (1, 1));
    assert_eq!((w.count("start", "b"), w.count("tick", "b")), (1, 3));
    assert_eq!(w.count("start", "c"), 1);
}

#[test]
fn sequence_fails_on_the_first_failure_and_skips_the_rest() {
    let mut r = runner("sequence:\n  - busy: { label: a, result: failure }\n  - busy: { label: b }");
    let mut w = World::default();
    assert_eq!(run(&mut r, &mut w, 10).0, Some(Outcome::Failure));
    assert_eq!(w.count("start", "b"), 0);
}

#[test]
fn fallback_tries_children_until_one_succeeds() {
    let mut r = runner("fallback:\n  - fail\n  - busy: { label: a, ticks: 2 }\n  - busy: { label: b }");
    let mut w = World::default();
    assert_eq!(run(&mut r, &mut w, 10), (Some(Outcome::Success), 2));
    assert_eq!(w.count("start", "b"), 0);
    let mut r = runner("fallback:\n  - fail\n  - fail");
    assert_eq!(run(&mut r, &mut World::default(), 10).0, Some(Outcome::Failure));
}

#[test]
fn reactive_sequence_rechecks_conditions_and_halts_the_running_child_in_the_same_tick() {
    let mut r = runner(
        "sequence:\n  - set: { key: ok, value: 1 }\n  - reactive_sequence:\n      - check: { key: ok, at_least: 1 }\n      - busy: { label: long, ticks: 100 }",
    );
    let mut w = World::default();
    for _ in 0..5 {
        assert_eq!(r.step(&mut w, &mut SimClock), None);
    }
    assert_eq!(w.count("tick", "long"), 5);
    set_bb(&mut r, "ok", 0.0);
    assert_eq!(r.step(&mut w, &mut SimClock), Some(Outcome::Failure));
    assert_eq!(w.count("halt", "long"), 1, "halted in the tick the condition failed");
    assert_eq!(w.count("tick", "long"), 5, "not ticked again after the condition failed");
    assert!(r.procedure.tree.statuses().all(|s| s != NodeStatus::Running));
}

#[test]
fn reactive_fallback_halts_the_running_fallback_when_an_earlier_child_succeeds() {
    let mut r = runner(
        "sequence:\n  - set: { key: ok, value: 0 }\n  - reactive_fallback:\n      - check: { key: ok, at_least: 1 }\n      - busy: { label: work, ticks: 100 }",
    );
    let mut w = World::default();
    for _ in 0..3 {
        r.step(&mut w, &mut SimClock);
    }
    assert_eq!(w.count("halt", "work"), 0);
    set_bb(&mut r, "ok", 1.0);
    assert_eq!(r.step(&mut w, &mut SimClock), Some(Outcome::Success));
    assert_eq!(w.count("halt", "work"), 1);
}

#[test]
fn reactive_sequence_halts_later_running_children_when_an_earlier_one_runs() {
    // child 0 becomes Running again after child 1 started: child 1 is halted.
    let mut r = runner(
        "sequence:\n  - set: { key: go, value: 0 }\n  - reactive_sequence:\n      - reactive_fallback:\n          - check: { key: go, at_least: 1 }\n          - busy: { label: wait_for_go, ticks: 1000 }\n      - busy: { label: act, ticks: 1000 }",
    );
    let mut w = World::default();
    r.step(&mut w, &mut SimClock);
    assert_eq!(w.count("start", "act"), 0);
    set_bb(&mut r, "go", 1.0);
    r.step(&mut w, &mut SimClock);
    assert_eq!(w.count("start", "act"), 1);
    assert_eq!(
        w.count("halt", "wait_for_go"),
        1,
        "the reactive fallback halts its running child when the check succeeds"
    );
    set_bb(&mut r, "go", 0.0);
    r.step(&mut w, &mut SimClock);
    assert_eq!(w.count("halt", "act"), 1);
}

#[test]
fn parallel_meets_its_success_threshold_and_halts_the_rest() {
    let mut r = runner(
        "parallel:\n  success: 1\n  children:\n    - busy: { label: fast, ticks: 2 }\n    - busy: { label: slow, ticks: 50 }",
    );
    let mut w = World::default();
    assert_eq!(run(&mut r, &mut w, 100), (Some(Outcome::Success), 2));
    assert_eq!(w.count("halt", "slow"), 1);
    assert_eq!(w.count("tick", "fast"), 2, "a finished child is not ticked again");
}

#[test]
fn the_progress_line_names_the_deepest_running_node_not_a_watcher_beside_it() {
    // A watcher runs first in the parallel; the work is a sequence deeper down.
    let mut r = runner(
        "parallel:\n  children:\n    - busy: { label: watcher, ticks: 50 }\n    - sequence:\n        - busy: { label: first, ticks: 2 }\n        - busy: { label: second, ticks: 50 }",
    );
    let mut w = World::default();
    assert_eq!(r.active_path(), "", "nothing runs before the first tick");
    r.step(&mut w, &mut SimClock);
    assert!(r.active_path().ends_with("sequence[0]/busy"), "{}", r.active_path());
    r.step(&mut w, &mut SimClock);
    r.step(&mut w, &mut SimClock);
    assert!(r.active_path().ends_with("sequence[1]/busy"), "{}", r.active_path());
    // Equally deep: the first in tree order.
    let mut flat =
        runner("parallel:\n  children:\n    - busy: { label: a, ticks: 50 }\n    - busy: { label: b, ticks: 50 }");
    flat.step(&mut w, &mut SimClock);
    assert!(flat.active_path().ends_with("parallel[0]/busy"), "{}", flat.active_path());
}

#[test]
fn parallel_fails_at_its_failure_threshold() {
    let mut r = runner(
        "parallel:\n  success: 1\n  failure: 2\n  children:\n    - busy: { label: a, ticks: 1, result: failure }\n    - busy: { label: b, ticks: 3, result: failure }\n    - busy: { label: c, ticks: 30 }",
    );
    let mut w = World::default();
    assert_eq!(run(&mut r, &mut w, 100), (Some(Outcome::Failure), 3));
    assert_eq!(w.count("halt", "c"), 1);
    // default thresholds: all must succeed, one failure fails, and the
    // children after the one that decides are not started (as BehaviorTree.CPP 4)
    let mut r = runner("parallel:\n  children:\n    - succeed\n    - fail\n    - busy: { label: x, ticks: 9 }");
    let mut w = World::default();
    assert_eq!(run(&mut r, &mut w, 100), (Some(Outcome::Failure), 1));
    assert_eq!(w.count("start", "x"), 0);
}

#[test]
fn parallel_fails_once_its_success_threshold_is_out_of_reach() {
    let mut r = runner(
        "parallel:\n  success: 2\n  failure: 2\n  children:\n    - busy: { label: a, ticks: 3, result: failure }\n    - busy: { label: b, ticks: 30 }",
    );
    let mut w = World::default();
    assert_eq!(run(&mut r, &mut w, 100), (Some(Outcome::Failure), 3));
    assert_eq!(w.count("halt", "b"), 1);
}

/// hazard: H-LOOP-01
#[test]
fn retry_reruns_a_failing_child_up_to_its_count() {
    let mut r = runner("retry:\n  times: 3\n  do: { busy: { label: f, ticks: 2, result: failure } }");
    let mut w = World::default();
    // An attempt that was Running and failed is restarted in the same tick
    // (as BehaviorTree.CPP 4): attempts run in ticks 1-2, 2-3 and 3-4.
    assert_eq!(run(&mut r, &mut w, 100), (Some(Outcome::Failure), 4));
    assert_eq!(w.count("start", "f"), 3);
    // One that started and failed in one tick yields first: one attempt a tick.
    let mut r = runner("retry: { times: 3, do: { busy: { label: f, result: failure } } }");
    let mut w = World::default();
    assert_eq!(run(&mut r, &mut w, 100), (Some(Outcome::Failure), 3));
    assert_eq!(w.count("start", "f"), 3);
    let mut r = runner("retry: { times: 5, do: succeed }");
    assert_eq!(run(&mut r, &mut World::default(), 10), (Some(Outcome::Success), 1));
}

#[test]
fn repeat_runs_a_succeeding_child_count_times_and_stops_on_failure() {
    let mut r = runner(
        "sequence:\n  - repeat: { times: 4, do: incr }\n  - check: { key: counter, at_least: 4 }\n  - check: { key: counter, at_most: 4 }",
    );
    // An instant child's runs take one tick each (BehaviorTree.CPP 4 yields between them).
    assert_eq!(run(&mut r, &mut World::default(), 10), (Some(Outcome::Success), 4));
    let mut r = runner("repeat: { times: 4, do: { busy: { label: x, result: failure } } }");
    let mut w = World::default();
    assert_eq!(run(&mut r, &mut w, 10).0, Some(Outcome::Failure));
    assert_eq!(w.count("start", "x"), 1);
}

#[test]
fn repeat_until_checks_before_each_iteration_and_yields_between_them() {
    let mut r = runner(
        "sequence:\n  - set: { key: counter, value: 0 }\n  - repeat_until:\n      condition: { check: { key: counter, at_least: 3 } }\n      do: incr",
    );
    let mut w = World::default();
    let (o, ticks) = run(&mut r, &mut w, 100);
    assert_eq!(o, Some(Outcome::Success));
    assert_eq!(ticks, 4, "one iteration per tick, then the condition holds");
    let bb = &r.procedure.tree.bb;
    assert_eq!(bb.get(bb.slot("counter").unwrap()).and_then(Value::as_quantity).map(|q| q.si), Some(3.0));
    // bounded by max
    let mut r = runner(
        "sequence:\n  - set: { key: counter, value: 0 }\n  - repeat_until:\n      condition: { check: { key: counter, at_least: 100 } }\n      do: incr\n      max: 5",
    );
    assert_eq!(run(&mut r, &mut World::default(), 100), (Some(Outcome::Failure), 5));
}

#[test]
fn timeout_halts_its_child_and_fails_with_an_event() {
    let mut r = runner("timeout: { after: 50 ms, do: { busy: { label: slow, ticks: 1000 } } }");
    let mut w = World::default();
    let (o, ticks) = run(&mut r, &mut w, 100);
    assert_eq!(o, Some(Outcome::Failure));
    assert_eq!(ticks, 6, "5 ticks of 10 ms run, the 6th sees 50 ms elapsed");
    assert_eq!(w.count("halt", "slow"), 1);
    assert!(r.events.iter().any(|e| matches!(e.kind, EventKind::Timeout { .. })));
    let mut r = runner("timeout: { after: 1 s, do: { busy: { ticks: 3 } } }");
    assert_eq!(run(&mut r, &mut World::default(), 100), (Some(Outcome::Success), 3));
}

#[test]
fn invert_and_forced_results() {
    for (tree, want) in [
        ("invert: succeed", Outcome::Failure),
        ("invert: fail", Outcome::Success),
        ("invert: { do: fail }", Outcome::Success),
        ("force_success: fail", Outcome::Success),
        ("force_failure: succeed", Outcome::Failure),
        ("force_success: { busy: { ticks: 3, result: failure } }", Outcome::Success),
    ] {
        let mut r = runner(tree);
        assert_eq!(run(&mut r, &mut World::default(), 10).0, Some(want), "{tree}");
    }
    // Running passes through
    let mut r = runner("invert: { busy: { ticks: 3 } }");
    assert_eq!(run(&mut r, &mut World::default(), 10), (Some(Outcome::Failure), 3));
}

#[test]
fn run_once_runs_its_child_once_and_remembers_the_result() {
    let mut r = runner(
        "repeat:\n  times: 3\n  do: { sequence: [ { run_once: { busy: { label: once, ticks: 2 } } }, { busy: { label: each } } ] }",
    );
    let mut w = World::default();
    assert_eq!(run(&mut r, &mut w, 100).0, Some(Outcome::Success));
    assert_eq!(w.count("start", "once"), 1);
    assert_eq!(w.count("start", "each"), 3);
}

#[test]
fn wait_takes_its_duration_on_the_simulated_clock() {
    let mut r = runner("wait: { duration: 100 ms }");
    assert_eq!(run(&mut r, &mut World::default(), 100), (Some(Outcome::Success), 11));
    let mut r = runner("wait: 0 s");
    assert_eq!(run(&mut r, &mut World::default(), 100), (Some(Outcome::Success), 1));
}

#[test]
fn log_writes_an_event() {
    let mut r = runner("log: { message: hello clinician }");
    run(&mut r, &mut World::default(), 10);
    assert!(r.events.iter().any(|e| e.kind == EventKind::Log { text: "hello clinician".into() }));
}

#[test]
fn guard_decorator_halts_runs_its_reaction_and_retries_with_an_event() {
    let mut r = runner(
        "guard:\n  while: { force_below: { max: 8 N } }\n  do: { press: { label: scan, ticks: 5 } }\n  on_violation: { busy: { label: back_off, ticks: 2 } }\n  then: retry\n  max_retries: 2",
    );
    let mut w = World::default();
    for _ in 0..3 {
        r.step(&mut w, &mut SimClock);
    }
    w.force_n = 9.5;
    r.step(&mut w, &mut SimClock);
    assert_eq!(w.count("halt", "scan"), 1, "body halted in the violating tick");
    assert_eq!(w.count("start", "back_off"), 1, "reaction started in the same tick");
    let ev = r.guard_events().next().expect("a violation event");
    match &ev.kind {
        EventKind::GuardViolation { measured, limit, guard, .. } => {
            assert_eq!(measured.as_deref(), Some("9.5 N"));
            assert_eq!(limit.as_deref(), Some("8 N"));
            assert!(guard.ends_with("/guard"), "{guard}");
        }
        k => panic!("{k:?}"),
    }
    assert_eq!(ev.tick, 3);
    w.force_n = 1.0;
    let (o, _) = run(&mut r, &mut w, 100);
    assert_eq!(o, Some(Outcome::Success), "retried after the reaction and completed");
    assert_eq!(w.count("start", "scan"), 2);
}

#[test]
fn guard_with_then_fail_fails_after_the_reaction() {
    let mut r = runner(
        "guard:\n  while: { force_below: { max: 8 N } }\n  do: { press: { label: scan, ticks: 50 } }\n  on_violation: { busy: { label: back_off, ticks: 2 } }",
    );
    let mut w = World { force_n: 20.0, ..Default::default() };
    assert_eq!(run(&mut r, &mut w, 100), (Some(Outcome::Failure), 2));
    assert_eq!(w.count("start", "scan"), 0, "the body never starts while the guard is violated");
}

#[test]
fn finally_runs_its_cleanup_after_success_failure_and_halt() {
    for (result, want) in [("success", Outcome::Success), ("failure", Outcome::Failure)] {
        let mut r = runner(&format!(
            "finally:\n  do: {{ busy: {{ label: body, ticks: 2, result: {result} }} }}\n  cleanup: {{ busy: {{ label: retract, ticks: 3 }} }}"
        ));
        let mut w = World::default();
        assert_eq!(run(&mut r, &mut w, 100), (Some(want), 4));
        assert_eq!(w.count("start", "retract"), 1);
    }
    // Halted by a timeout: the cleanup still runs to its end, detached.
    let mut r = runner(
        "timeout:\n  after: 30 ms\n  do:\n    finally:\n      do: { busy: { label: body, ticks: 100 } }\n      cleanup: { busy: { label: retract, ticks: 4 } }",
    );
    let mut w = World::default();
    let (o, ticks) = run(&mut r, &mut w, 100);
    assert_eq!(o, Some(Outcome::Failure));
    assert_eq!(w.count("halt", "body"), 1);
    assert_eq!(w.count("start", "retract"), 1);
    assert_eq!(w.count("tick", "retract"), 4, "cleanup ran to completion");
    assert_eq!(ticks, 4 + 3, "the run ends when the cleanup is done");
    assert!(r.procedure.tree.statuses().all(|s| s != NodeStatus::Running));
}

/// hazard: H-FORCE-01
#[test]
fn procedure_guard_is_checked_before_the_tree_and_aborts_with_its_reaction() {
    let yaml = "procedure: t\nrequires: [arm, force]\nlimits: { max_force: 8 N }\nguards:\n  - force_below: { max: $max_force }\n    on_violation: { busy: { label: retract, ticks: 3 } }\ntree:\n  press: { label: scan, ticks: 1000 }\n";
    let mut r = sonotree_engine::Runner::new(load(yaml), 0.01);
    let mut w = World::default();
    for _ in 0..10 {
        r.step(&mut w, &mut SimClock);
    }
    w.force_n = 8.2;
    r.step(&mut w, &mut SimClock);
    assert_eq!(w.count("tick", "scan"), 10, "the tree is not ticked in the violating tick");
    assert_eq!(w.count("halt", "scan"), 1);
    let (o, _) = run(&mut r, &mut w, 100);
    assert_eq!(o, Some(Outcome::Aborted { guard: "guards[0]/force_below".into() }));
    assert_eq!(w.count("tick", "retract"), 3);
    assert_eq!(r.guard_events().count(), 1);
}

#[test]
fn a_tree_failure_that_a_violated_guard_explains_is_that_guards_abort() {
    let yaml = "procedure: t\nrequires: [arm, force]\nguards:\n  - force_below: { max: 8 N }\n    on_violation: { busy: { label: retract, ticks: 2 } }\ntree:\n  sequence: [ { press: { label: scan, ticks: 3 } }, knocked ]\n";
    let mut r = sonotree_engine::Runner::new(load(yaml), 0.01);
    let mut w = World::default();
    let (o, _) = run(&mut r, &mut w, 100);
    assert_eq!(o, Some(Outcome::Aborted { guard: "guards[0]/force_below".into() }));
    assert_eq!(w.count("tick", "retract"), 2, "the reaction ran");
    assert_eq!(r.guard_events().count(), 1);
    let e = r.guard_events().next().expect("event");
    // press ends on its third tick (tick 2) and knocked fails in that same tick.
    assert_eq!(e.tick, 2, "in the tick the tree failed");
}

#[test]
fn a_tree_failure_with_every_guard_holding_stays_a_failure() {
    let yaml = "procedure: t\nrequires: [arm, force]\nguards:\n  - force_below: { max: 8 N }\ntree:\n  press: { ticks: 3, result: failure }\n";
    let mut r = sonotree_engine::Runner::new(load(yaml), 0.01);
    assert_eq!(run(&mut r, &mut World::default(), 100).0, Some(Outcome::Failure));
    assert_eq!(r.guard_events().count(), 0);
}

#[test]
fn a_nan_reading_violates_a_guard() {
    let yaml = "procedure: t\nrequires: [arm, force]\nguards:\n  - force_below: { max: 8 N }\ntree:\n  press: { ticks: 1000 }\n";
    let mut r = sonotree_engine::Runner::new(load(yaml), 0.01);
    let mut w = World { force_n: f64::NAN, ..Default::default() };
    assert!(matches!(run(&mut r, &mut w, 10).0, Some(Outcome::Aborted { .. })));
}

#[test]
fn halting_the_root_halts_every_running_descendant_in_the_same_call() {
    let mut r = runner(
        "parallel:\n  children:\n    - sequence: [ { busy: { label: a, ticks: 100 } } ]\n    - reactive_sequence: [ succeed, { busy: { label: b, ticks: 100 } } ]\n    - timeout: { after: 10 s, do: { parallel: { children: [ { busy: { label: c, ticks: 100 } }, { busy: { label: d, ticks: 100 } } ] } } }",
    );
    let mut w = World::default();
    r.step(&mut w, &mut SimClock);
    r.step(&mut w, &mut SimClock);
    assert!(r.procedure.tree.statuses().any(|s| s == NodeStatus::Running));
    r.stop(&mut w, Outcome::TimedOut);
    for l in ["a", "b", "c", "d"] {
        assert_eq!(w.count("halt", l), 1, "{l}");
    }
    assert!(r.procedure.tree.statuses().all(|s| s != NodeStatus::Running));
    assert_eq!(r.outcome(), Some(&Outcome::TimedOut));
}

#[test]
fn same_procedure_gives_the_same_decisions_tick_for_tick() {
    let tree = "sequence:\n  - set: { key: counter, value: 0 }\n  - repeat_until:\n      condition: { check: { key: counter, at_least: 20 } }\n      do: { sequence: [ incr, { busy: { ticks: 2 } } ] }";
    let trace = || {
        let mut r = runner(tree);
        let mut w = World::default();
        let mut t = vec![];
        while r.step(&mut w, &mut SimClock).is_none() {
            t.push(r.procedure.tree.statuses().collect::<Vec<_>>());
        }
        (t, w.log)
    };
    assert_eq!(trace(), trace());
}

#[test]
fn a_cleanup_that_never_ends_is_cut_by_abort() {
    // A reactive_sequence re-starts its completed first wait every tick, so
    // this cleanup never completes (found by the property test).
    let mut r = runner(
        "finally:\n  do: { busy: { label: body, ticks: 100 } }\n  cleanup: { reactive_sequence: [ { wait: 1 ms }, { wait: 1 ms } ] }",
    );
    let mut w = World::default();
    r.step(&mut w, &mut SimClock);
    r.stop(&mut w, Outcome::TimedOut);
    assert_eq!(run(&mut r, &mut w, 1000).0, None, "the cleanup runs on");
    assert!(r.procedure.tree.cleanups_pending());
    r.abort(&mut w, Outcome::TimedOut);
    assert_eq!(r.outcome(), Some(&Outcome::TimedOut));
    assert!(!r.procedure.tree.cleanups_pending());
    assert!(r.procedure.tree.statuses().all(|s| s != NodeStatus::Running));
}

/// A procedure guard's event reports its own condition's measurement, or
/// none: not the 3.7 N a condition in the tree measured when it failed.
#[test]
fn a_procedure_guard_event_reports_its_own_measurement() {
    let yaml = "procedure: t\nrequires: [arm, force]\nguards:\n  - force_below: { max: 8 N }\n  - alive: {}\n    on_violation: { busy: { label: stop } }\ntree:\n  reactive_fallback: [ { force_below: { max: 1 N } }, { press: { ticks: 1000 } } ]\n";
    let mut r = sonotree_engine::Runner::new(load(yaml), 0.01);
    let mut w = World { force_n: 3.7, ..Default::default() };
    for _ in 0..5 {
        r.step(&mut w, &mut SimClock);
    }
    w.dead = true;
    assert!(matches!(run(&mut r, &mut w, 10).0, Some(Outcome::Aborted { .. })));
    let ev = r.guard_events().next().expect("the guard's event");
    match &ev.kind {
        EventKind::GuardViolation { measured, limit, .. } => assert_eq!((measured, limit), (&None, &None)),
        k => panic!("{k:?}"),
    }
}
