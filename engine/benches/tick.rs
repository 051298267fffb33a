//! Tick cost of trees of trivial leaves, and load + validate time of a
//! 500-line procedure. The tree shape matches the peers' harness
//! (../shared/bench-peers/bt_tick_peers.py): a reactive_sequence root over
//! groups of sequence(fallback(fail, succeed), succeed x 8), so every leaf is
//! ticked each tick. A second shape mixes in parallel nodes.
//!
//! A counting global allocator shows that a steady-state tick allocates
//! nothing: the count is printed before the timings.
//!
//! Run: cargo bench -p sonotree-engine --bench tick

use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use sonotree_engine::limits::SiteLimits;
use sonotree_engine::tree::TickInput;
use sonotree_engine::{Procedure, Registry, load_str};

struct Counting;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The peers' shape with `groups` groups (12 nodes each, plus the root).
fn peer_shape(groups: usize) -> String {
    let mut y = String::from("procedure: bench\ntree:\n  reactive_sequence:\n");
    for _ in 0..groups {
        y += "    - sequence:\n        - fallback: [ fail, succeed ]\n";
        for _ in 0..8 {
            y += "        - succeed\n";
        }
    }
    y
}

/// A mix of all four control nodes: groups of parallel(sequence, fallback,
/// reactive_sequence) over trivial leaves.
fn mixed_shape(groups: usize) -> String {
    let mut y = String::from("procedure: bench\ntree:\n  reactive_sequence:\n");
    for _ in 0..groups {
        y += "    - parallel:\n        children:\n";
        y += "          - sequence: [ succeed, succeed, succeed ]\n";
        y += "          - fallback: [ fail, fail, succeed ]\n";
        y += "          - reactive_sequence: [ succeed, succeed ]\n";
    }
    y
}

fn site() -> SiteLimits {
    SiteLimits::parse("site.yaml", "site: bench\nlimits:\n  max_force: 10 N\n").expect("site")
}

fn load(yaml: &str) -> Procedure<()> {
    load_str(Path::new("bench.yaml"), yaml, &Registry::new(), &site(), &[]).expect("bench tree loads")
}

fn tick(p: &mut Procedure<()>, t: u64, events: &mut Vec<sonotree_engine::event::Event>) {
    let root = p.root;
    let s = p.tree.tick(root, TickInput { world: &mut (), now: t as f64 * 1e-3, tick: t, period: 1e-3, events });
    black_box(s);
}

fn allocations_per_tick(p: &mut Procedure<()>) -> f64 {
    let mut events = Vec::with_capacity(16);
    for t in 0..1_000 {
        tick(p, t, &mut events);
    }
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let n = 100_000;
    for t in 0..n {
        tick(p, 1_000 + t, &mut events);
    }
    (ALLOCATIONS.load(Ordering::Relaxed) - before) as f64 / n as f64
}

fn bench_ticks(c: &mut Criterion) {
    let mut g = c.benchmark_group("tick");
    for (shape, make) in [("peer_shape", peer_shape as fn(usize) -> String), ("mixed", mixed_shape)] {
        for target in [10usize, 100, 1000] {
            // The peers' harness takes groups = max(1, N / 11).
            let groups = (target / 11).max(1);
            let mut p = load(&make(groups));
            let nodes = p.tree.len();
            println!("{shape} target {target}: {nodes} nodes, {} allocations per tick", allocations_per_tick(&mut p));
            let mut events = Vec::with_capacity(16);
            let mut t = 0;
            g.bench_with_input(BenchmarkId::new(shape, nodes), &nodes, |b, _| {
                b.iter(|| {
                    t += 1;
                    tick(&mut p, t, &mut events)
                })
            });
        }
    }
    g.finish();
}

/// A 500-line procedure: params, a guard, subtrees and a long sequence.
fn five_hundred_lines() -> String {
    let mut y = String::from(
        "procedure: big\ntitle: 500 lines\nparams:\n  pause: 10 ms\n  n: 3\nsubtrees:\n  step:\n    params: { d: 1 ms }\n    tree:\n      sequence:\n        - wait: { duration: $d }\n        - log: { message: step }\ntree:\n  sequence:\n",
    );
    let mut i = 0;
    while y.lines().count() < 496 {
        y += &format!(
            "    - retry:\n        times: $n\n        do:\n          fallback:\n            - check: {{ key: k{i}, at_least: 1 mm }}\n            - set: {{ key: k{i}, value: 2 mm }}\n    - step: {{ d: $pause }}\n"
        );
        i += 1;
    }
    y
}

fn bench_load(c: &mut Criterion) {
    let text = five_hundred_lines();
    println!("load benchmark: {} lines", text.lines().count());
    let reg: Registry<()> = Registry::new();
    let site = site();
    c.bench_function("load_validate_500_lines", |b| {
        b.iter(|| black_box(load_str(Path::new("big.yaml"), black_box(&text), &reg, &site, &[]).expect("loads")))
    });
}

criterion_group!(benches, bench_ticks, bench_load);
criterion_main!(benches);
