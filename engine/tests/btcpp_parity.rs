//! Differential test against BehaviorTree.CPP 4 itself: random trees of the
//! control nodes both engines share, over scripted leaves, run through
//! BT.CPP (PyPI behaviortreepy, driven by btcpp/run_trees.py) and through
//! sonotree's loader; the root status and every leaf's starts, ticks and
//! halts must agree tick by tick.
//!
//! Skipped when behaviortreepy is not installed, unless
//! SONOTREE_REQUIRE_BTCPP=1 (as in CI).

mod common;

use std::io::Write;
use std::process::{Command, Stdio};

use common::World;
use sonotree_engine::run::{Outcome, SimClock};

/// Random trees compared (the issue asks for at least 500).
const TREES: u64 = 600;
/// Ticks per tree; a tree still Running then is compared up to here.
const MAX_TICKS: usize = 40;
const INSTALL: &str = "pip install behaviortreepy==0.1.4";

/// Tree keywords compared here, and their BT.CPP 4 node (with its fixed attributes).
const COMPARED: &[(&str, &str)] = &[
    ("sequence", "Sequence"),
    ("reactive_sequence", "ReactiveSequence"),
    ("fallback", "Fallback"),
    ("reactive_fallback", "ReactiveFallback"),
    ("parallel", "Parallel"),
    ("retry", "RetryUntilSuccessful"),
    ("repeat", "Repeat"),
    ("invert", "Inverter"),
    ("force_success", "ForceSuccess"),
    ("force_failure", "ForceFailure"),
    ("run_once", "RunOnce then_skip=\"false\""),
    ("succeed", "AlwaysSuccess"),
    ("fail", "AlwaysFailure"),
];

/// Tree keywords left out, and why (the README's "Where we chose
/// differently" lists the deliberate ones).
const EXCLUDED: &[(&str, &str)] = &[
    ("repeat_until", "differs on purpose: yields the tick after each successful iteration (README)"),
    ("guard", "no BT.CPP counterpart; differs on purpose: halts its body and runs a reaction (README)"),
    (
        "finally",
        "differs on purpose: a halted cleanup runs on over later ticks, where BT.CPP's TryCatch cuts it (README)",
    ),
    ("timeout", "BT.CPP's Timeout runs on a wall-clock timer thread; sonotree's on the tick clock"),
    ("wait", "BT.CPP's Sleep runs on a wall-clock timer; sonotree's on the tick clock"),
    ("set", "blackboard built-in, not control flow: no scripted-leaf counterpart"),
    ("check", "blackboard built-in, not control flow: no scripted-leaf counterpart"),
    ("log", "not control flow: always succeeds, as `succeed` does"),
];

#[test]
fn every_tree_keyword_is_compared_or_excluded_with_a_reason() {
    for k in sonotree_engine::load::RESERVED {
        let n = COMPARED.iter().filter(|c| c.0 == *k).count() + EXCLUDED.iter().filter(|c| c.0 == *k).count();
        assert_eq!(n, 1, "tree keyword `{k}`: compare it with BT.CPP in this test, or exclude it with a reason");
    }
}

/// splitmix64: the same trees on every run and machine.
struct Rng(u64);

impl Rng {
    fn below(&mut self, n: u32) -> u32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) % u64::from(n)) as u32
    }
}

enum Node {
    /// Runs `ticks` ticks (counting its first), then succeeds or fails.
    Leaf {
        label: String,
        ticks: u32,
        fails: bool,
    },
    Succeed,
    Fail,
    /// sequence, fallback and their reactive forms.
    Control(&'static str, Vec<Node>),
    Parallel {
        success: u32,
        failure: u32,
        children: Vec<Node>,
    },
    /// retry, repeat.
    Loop(&'static str, u32, Box<Node>),
    /// invert, force_success, force_failure, run_once.
    Decorator(&'static str, Box<Node>),
}

struct Gen {
    rng: Rng,
    leaves: u32,
}

impl Gen {
    fn node(&mut self, depth: u32) -> Node {
        let leaf_chance = [0, 3, 5, 7, 10][depth.min(4) as usize];
        if self.rng.below(10) < leaf_chance {
            return match self.rng.below(10) {
                0 => Node::Succeed,
                1 => Node::Fail,
                _ => {
                    self.leaves += 1;
                    leaf(&format!("l{}", self.leaves), 1 + self.rng.below(4), self.rng.below(2) == 0)
                }
            };
        }
        match self.rng.below(12) {
            k @ 0..=3 => {
                let kind = ["sequence", "fallback", "reactive_sequence", "reactive_fallback"][k as usize];
                Node::Control(kind, self.children(depth))
            }
            4 | 5 => {
                let children = self.children(depth);
                let n = children.len() as u32;
                Node::Parallel { success: 1 + self.rng.below(n), failure: 1 + self.rng.below(n), children }
            }
            k @ (6 | 7) => {
                let times = 1 + self.rng.below(3);
                Node::Loop(if k == 6 { "retry" } else { "repeat" }, times, Box::new(self.node(depth + 1)))
            }
            k => {
                let kind = ["invert", "force_success", "force_failure", "run_once"][(k - 8) as usize];
                Node::Decorator(kind, Box::new(self.node(depth + 1)))
            }
        }
    }

    fn children(&mut self, depth: u32) -> Vec<Node> {
        (0..1 + self.rng.below(4)).map(|_| self.node(depth + 1)).collect()
    }
}

fn yaml(n: &Node) -> String {
    let list = |c: &[Node]| c.iter().map(yaml).collect::<Vec<_>>().join(", ");
    match n {
        Node::Leaf { label, ticks, fails } => {
            let result = if *fails { "failure" } else { "success" };
            format!("{{ busy: {{ label: {label}, ticks: {ticks}, result: {result} }} }}")
        }
        Node::Succeed => "succeed".into(),
        Node::Fail => "fail".into(),
        Node::Control(k, c) => format!("{{ {k}: [ {} ] }}", list(c)),
        Node::Parallel { success, failure, children } => {
            format!("{{ parallel: {{ success: {success}, failure: {failure}, children: [ {} ] }} }}", list(children))
        }
        Node::Loop(k, times, c) => format!("{{ {k}: {{ times: {times}, do: {} }} }}", yaml(c)),
        Node::Decorator(k, c) => format!("{{ {k}: {} }}", yaml(c)),
    }
}

fn xml(n: &Node, out: &mut String) {
    let (open, children): (String, Vec<&Node>) = match n {
        Node::Leaf { label, .. } => return out.push_str(&format!("<Leaf name=\"{label}\"/>")),
        Node::Succeed => return out.push_str("<AlwaysSuccess/>"),
        Node::Fail => return out.push_str("<AlwaysFailure/>"),
        Node::Control(k, c) => (bt_name(k).into(), c.iter().collect()),
        Node::Parallel { success, failure, children } => {
            (format!("Parallel success_count=\"{success}\" failure_count=\"{failure}\""), children.iter().collect())
        }
        Node::Loop(k, times, c) => {
            let port = if *k == "retry" { "num_attempts" } else { "num_cycles" };
            (format!("{} {port}=\"{times}\"", bt_name(k)), vec![c])
        }
        Node::Decorator(k, c) => (bt_name(k).into(), vec![c]),
    };
    out.push_str(&format!("<{open}>"));
    for c in children {
        xml(c, out);
    }
    let tag = open.split(' ').next().unwrap_or_default();
    out.push_str(&format!("</{tag}>"));
}

/// The BT.CPP node of a compared keyword.
fn bt_name(keyword: &str) -> &'static str {
    match COMPARED.iter().find(|c| c.0 == keyword) {
        Some(&(_, name)) => name,
        None => panic!("`{keyword}` is not in COMPARED"),
    }
}

/// One tick: the root's status and what the leaves did, in order.
#[derive(Debug, PartialEq, serde::Deserialize)]
struct Tick {
    status: String,
    log: Vec<(String, String)>,
}

fn sonotree_trace(tree: &Node) -> Vec<Tick> {
    let mut r = common::runner(&yaml(tree));
    let mut w = World::default();
    let mut trace = vec![];
    for _ in 0..MAX_TICKS {
        let status = match r.step(&mut w, &mut SimClock) {
            None => "running",
            Some(Outcome::Success) => "success",
            Some(Outcome::Failure) => "failure",
            Some(o) => panic!("unexpected outcome {o:?}"),
        };
        let log = w.log.drain(..).map(|(what, label)| (what.to_string(), label)).collect();
        trace.push(Tick { status: status.into(), log });
        if status != "running" {
            break;
        }
    }
    trace
}

/// The scripts of a tree's leaves, as run_trees.py takes them.
fn scripts(n: &Node, out: &mut serde_json::Map<String, serde_json::Value>) {
    match n {
        Node::Leaf { label, ticks, fails } => {
            out.insert(label.clone(), serde_json::json!([ticks, if *fails { "failure" } else { "success" }]));
        }
        Node::Succeed | Node::Fail => {}
        Node::Control(_, c) | Node::Parallel { children: c, .. } => c.iter().for_each(|c| scripts(c, out)),
        Node::Loop(_, _, c) | Node::Decorator(_, c) => scripts(c, out),
    }
}

/// Runs every tree through BehaviorTree.CPP, in one python3 process.
fn btcpp_traces(trees: &[Node]) -> Vec<Vec<Tick>> {
    let input: Vec<serde_json::Value> = trees
        .iter()
        .map(|t| {
            let mut x = String::from("<root BTCPP_format=\"4\"><BehaviorTree ID=\"Main\">");
            xml(t, &mut x);
            x.push_str("</BehaviorTree></root>");
            let mut leaves = serde_json::Map::new();
            scripts(t, &mut leaves);
            serde_json::json!({ "xml": x, "leaves": leaves, "max_ticks": MAX_TICKS })
        })
        .collect();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/btcpp/run_trees.py");
    let mut child = Command::new("python3")
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    let body = serde_json::to_vec(&input).expect("JSON of plain values");
    child.stdin.take().expect("stdin is piped").write_all(&body).expect("python3 reads the trees");
    let out = child.wait_with_output().expect("python3 finishes");
    assert!(out.status.success(), "run_trees.py failed:\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("run_trees.py prints a JSON list of traces")
}

fn btcpp_available() -> bool {
    let required = std::env::var("SONOTREE_REQUIRE_BTCPP").is_ok_and(|v| v == "1");
    let available =
        Command::new("python3").args(["-c", "import behaviortreepy"]).output().is_ok_and(|o| o.status.success());
    assert!(available || !required, "SONOTREE_REQUIRE_BTCPP=1 but python3 cannot import behaviortreepy ({INSTALL})");
    if !available {
        eprintln!("skipped: python3 with behaviortreepy (BehaviorTree.CPP 4) is not available ({INSTALL})");
    }
    available
}

fn leaf(label: &str, ticks: u32, fails: bool) -> Node {
    Node::Leaf { label: label.into(), ticks, fails }
}

/// Trees of the three causes of mismatch, ahead of the random ones.
fn known_cases() -> Vec<Node> {
    let par = |success, failure, children| Node::Parallel { success, failure, children };
    vec![
        // The first child to decide wins; later children are not started.
        par(1, 1, vec![leaf("a", 1, true), leaf("b", 1, false)]),
        // Fails once success can no longer be reached.
        par(2, 2, vec![leaf("a", 2, true), leaf("b", 30, false)]),
        // A loop over an instant child yields between runs ...
        Node::Loop("repeat", 3, Box::new(leaf("a", 1, false))),
        Node::Loop("retry", 3, Box::new(leaf("a", 1, true))),
        // ... but not after a child that was Running: the next run starts in the same tick.
        Node::Loop("repeat", 3, Box::new(leaf("a", 2, false))),
    ]
}

#[test]
fn random_trees_run_as_in_behaviortree_cpp() {
    if !btcpp_available() {
        return;
    }
    let mut trees = known_cases();
    let known = trees.len();
    for seed in 0..TREES {
        let mut g = Gen { rng: Rng(seed), leaves: 0 };
        trees.push(match g.node(0) {
            // The root is a control node, so that every tree has some structure.
            n @ (Node::Control(..) | Node::Parallel { .. }) => n,
            n => Node::Control("sequence", vec![n]),
        });
    }
    let expected = btcpp_traces(&trees);
    assert_eq!(expected.len(), trees.len(), "one BT.CPP trace per tree");
    let mut mismatches = vec![];
    for (i, (tree, want)) in trees.iter().zip(&expected).enumerate() {
        let got = sonotree_trace(tree);
        if got != *want {
            let at = got.iter().zip(want).position(|(g, w)| g != w).unwrap_or(got.len().min(want.len()));
            mismatches.push(format!(
                "tree {i}: {}\n  first difference at tick {at}:\n  sonotree: {:?}\n  BT.CPP:   {:?}",
                yaml(tree),
                got.get(at),
                want.get(at)
            ));
        }
    }
    let compared = trees.len();
    let long = expected.iter().filter(|t| t.len() > 1).count();
    let halting = expected.iter().filter(|t| t.iter().any(|k| k.log.iter().any(|(w, _)| w == "halt"))).count();
    eprintln!(
        "{} of {compared} trees ({known} known cases, {TREES} random; {long} ran more than one tick, {halting} halted a leaf) match BehaviorTree.CPP 4",
        compared - mismatches.len()
    );
    assert!(
        mismatches.is_empty(),
        "{} of {compared} trees differ from BehaviorTree.CPP 4; the first ones:\n{}",
        mismatches.len(),
        mismatches.iter().take(5).cloned().collect::<Vec<_>>().join("\n")
    );
}
