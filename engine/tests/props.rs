//! Property tests: random trees of built-in nodes never panic, and halting
//! leaves no node Running (once the cleanups of halted `finally` nodes,
//! which run on by design, have finished).

mod common;

use common::World;
use proptest::prelude::*;
use sonotree_engine::run::{Outcome, SimClock};
use sonotree_engine::tree::NodeStatus;

/// A random node of built-ins as YAML (flow style, one line).
fn node() -> impl Strategy<Value = String> {
    let leaf = prop_oneof![
        Just("succeed".to_string()),
        Just("fail".to_string()),
        (0u32..40).prop_map(|ms| format!("{{ wait: {ms} ms }}")),
        (0u32..3).prop_map(|v| format!("{{ set: {{ key: k, value: {v} }} }}")),
        (0u32..3).prop_map(|v| format!("{{ check: {{ key: k, at_least: {v} }} }}")),
        Just("{ log: hi }".to_string()),
    ];
    leaf.prop_recursive(5, 48, 4, |inner| {
        let kids = prop::collection::vec(inner.clone(), 1..4);
        prop_oneof![
            (
                prop_oneof![Just("sequence"), Just("reactive_sequence"), Just("fallback"), Just("reactive_fallback")],
                kids.clone()
            )
                .prop_map(|(k, c)| format!("{{ {k}: [ {} ] }}", c.join(", "))),
            (kids.clone(), 0u32..4, 0u32..4).prop_map(|(c, s, f)| {
                let n = c.len() as u32;
                format!(
                    "{{ parallel: {{ success: {}, failure: {}, children: [ {} ] }} }}",
                    s % n + 1,
                    f % n + 1,
                    c.join(", ")
                )
            }),
            (prop_oneof![Just("retry"), Just("repeat")], 1u32..4, inner.clone())
                .prop_map(|(k, t, c)| format!("{{ {k}: {{ times: {t}, do: {c} }} }}")),
            (inner.clone(), inner.clone(), 1u32..5)
                .prop_map(|(c, d, m)| format!("{{ repeat_until: {{ condition: {c}, do: {d}, max: {m} }} }}")),
            (1u32..60, inner.clone()).prop_map(|(ms, c)| format!("{{ timeout: {{ after: {ms} ms, do: {c} }} }}")),
            (
                prop_oneof![Just("invert"), Just("force_success"), Just("force_failure"), Just("run_once")],
                inner.clone()
            )
                .prop_map(|(k, c)| format!("{{ {k}: {c} }}")),
            (inner.clone(), inner.clone(), inner.clone(), prop::bool::ANY).prop_map(|(w, d, r, retry)| {
                let then = if retry { "then: retry, max_retries: 2" } else { "then: fail" };
                format!("{{ guard: {{ while: {{ sequence: [ {w} ] }}, do: {d}, on_violation: {r}, {then} }} }}")
            }),
            (inner.clone(), inner.clone()).prop_map(|(d, c)| format!("{{ finally: {{ do: {d}, cleanup: {c} }} }}")),
        ]
    })
}

/// Guard `while` must be conditions: replace actions in it by checks. The
/// generator above puts arbitrary nodes there; the loader rejects the ones
/// that are not conditions, which is also worth exercising.
fn procedure(tree: &str) -> String {
    format!("procedure: random\ntree:\n  sequence: [ {{ set: {{ key: k, value: 0 }} }}, {tree} ]\n")
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn random_trees_never_panic_and_halt_leaves_nothing_running(tree in node(), ticks in 0u64..60) {
        let yaml = procedure(&tree);
        let reg = common::registry();
        let loaded = sonotree_engine::load_str(std::path::Path::new("r.yaml"), &yaml, &reg, &common::site(), &[]);
        let Ok(p) = loaded else {
            // Rejected at load (e.g. an action as a guard condition): fine, no panic.
            return Ok(());
        };
        let mut r = sonotree_engine::Runner::new(p, 0.01);
        let mut w = World::default();
        let mut done = false;
        for _ in 0..ticks {
            if r.step(&mut w, &mut SimClock).is_some() {
                done = true;
                break;
            }
        }
        if !done {
            r.stop(&mut w, Outcome::TimedOut);
        }
        // Halted finally nodes run their cleanups on; one that does not end
        // (a reactive_sequence re-starting its waits) is aborted.
        for _ in 0..10_000 {
            if r.outcome().is_some() {
                break;
            }
            r.step(&mut w, &mut SimClock);
        }
        if r.outcome().is_none() {
            r.abort(&mut w, Outcome::TimedOut);
        }
        let running: Vec<usize> = r.procedure.tree.statuses().enumerate()
            .filter(|(_, s)| *s == NodeStatus::Running).map(|(i, _)| i).collect();
        prop_assert!(running.is_empty(), "nodes {running:?} still Running in\n{yaml}");
        prop_assert!(!r.procedure.tree.cleanups_pending());
    }

    #[test]
    fn arbitrary_text_never_panics_the_loader(text in "\\PC{0,400}") {
        let _ = sonotree_engine::load_str(std::path::Path::new("junk.yaml"), &text, &common::registry(), &common::site(), &[]);
    }

    #[test]
    fn mutated_procedures_never_panic_the_loader(tree in node(), cut in 0usize..400, junk in "[ :{}\\[\\],$\\-a-z0-9\\t\\n]{0,8}") {
        let mut yaml = procedure(&tree);
        let at = cut.min(yaml.len());
        if yaml.is_char_boundary(at) {
            yaml.insert_str(at, &junk);
        }
        let _ = sonotree_engine::load_str(std::path::Path::new("m.yaml"), &yaml, &common::registry(), &common::site(), &[]);
    }
}

/// The generator must mostly produce trees the loader accepts, or the
/// property above would test little.
#[test]
fn most_random_trees_load() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::deterministic();
    let reg = common::registry();
    let mut loaded = 0;
    for _ in 0..300 {
        let tree = node().new_tree(&mut runner).expect("a tree").current();
        let yaml = procedure(&tree);
        if sonotree_engine::load_str(std::path::Path::new("r.yaml"), &yaml, &reg, &common::site(), &[]).is_ok() {
            loaded += 1;
        }
    }
    assert!(loaded >= 150, "only {loaded} of 300 random trees loaded");
}
