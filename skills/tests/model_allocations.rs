//! Issue 18: a model runs on the frame with no allocation per frame after
//! warm-up. This test binary counts every heap allocation (its own global
//! allocator) while the shipped models run on frames after warm-up.
//!
//! What it finds: the skills' side (resampling, slicing, the input tensor,
//! the output copy) allocates nothing after warm-up. tract itself
//! allocates each node's output tensors on every run (0.23 has no arena on
//! the CPU), so a run of the skill's model allocates exactly what a bare
//! run of tract's plan does, the same count on every frame, all of it freed
//! within the frame: the heap does not grow.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicIsize, AtomicUsize, Ordering};

use sonotree_engine::skill::FileParam;
use sonotree_skills::perception::model::{CouplingModel, SegmentationModel};
use sonotree_skills::perception::template::GrayImage;
use tract_onnx::prelude::*;

/// The system allocator, counting allocations and the bytes they leave
/// live while `COUNTING` is set.
struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
static LIVE_BYTES: AtomicIsize = AtomicIsize::new(0);

fn add_live(bytes: usize, sign: isize) {
    if COUNTING.load(Ordering::Relaxed) {
        LIVE_BYTES.fetch_add(sign * bytes as isize, Ordering::Relaxed);
    }
}

// SAFETY: every call is passed on to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        add_live(layout.size(), 1);
        // SAFETY: the caller's contract is the system allocator's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        add_live(layout.size(), -1);
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        add_live(new_size, 1);
        add_live(layout.size(), -1);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f`, and the bytes it left allocated. The test
/// binary's other tests run on other threads and could be counted too:
/// this binary holds one test.
fn allocations(f: impl FnOnce()) -> (usize, isize) {
    ALLOCATIONS.store(0, Ordering::Relaxed);
    LIVE_BYTES.store(0, Ordering::Relaxed);
    COUNTING.store(true, Ordering::Relaxed);
    f();
    COUNTING.store(false, Ordering::Relaxed);
    (ALLOCATIONS.load(Ordering::Relaxed), LIVE_BYTES.load(Ordering::Relaxed))
}

/// Allocations of one run of tract's plan of `file`, bare: the input
/// tensor kept and handed in as the skills' runner does, after the
/// warm-up runs.
fn bare_tract_run(file: &FileParam, shape: &[usize]) -> usize {
    let plan = tract_onnx::onnx()
        .model_for_read(&mut &file.bytes[..])
        .and_then(|m| m.into_optimized())
        .and_then(|m| m.into_runnable())
        .expect("plans");
    let mut state = plan.spawn().expect("spawns");
    let input = Arc::new(Tensor::zero::<f32>(shape).expect("a tensor"));
    let mut run = || {
        let outputs = state.run(tvec!(TValue::from_const(input.clone()))).expect("runs");
        drop(outputs);
        state.reset_turn().expect("resets");
    };
    for _ in 0..WARM_UP_FRAMES {
        run();
    }
    allocations(run).0
}

/// A probe-sized grey frame whose content changes with `k` (a dark disc
/// on speckle-like texture), so no run is a repeat of the last.
fn frame(k: usize) -> Vec<u8> {
    let (w, h) = (512usize, 512usize);
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let (cx, cy) = (200.0 + 10.0 * k as f64, 260.0);
            if (x - cx).hypot(y - cy) < 40.0 { 10 } else { (60 + (i * 2654435761 + k * 97) % 120) as u8 }
        })
        .collect()
}

/// Frames before the count: the first sizes the skills' buffers; on the
/// second, tract's scratch space grows once more (by 2.3 MB for the U-Net
/// when the DC-Net ran on the same thread in between), then never again.
const WARM_UP_FRAMES: usize = 2;

#[test]
fn the_shipped_models_allocate_on_a_frame_only_what_tract_itself_does_and_the_heap_does_not_grow() {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let load = |name: &str| FileParam::read(&models.join(name)).expect("the shipped model is there");
    let (unet, dcnet) = (load("vessel_unet.onnx"), load("coupling_dcnet.onnx"));
    let mut segmentation = SegmentationModel::load(&unet).expect("loads");
    let mut coupling = CouplingModel::load(&dcnet).expect("loads");
    let (h, w) = segmentation.input_size();
    let tract_unet = bare_tract_run(&unet, &[1, 1, h, w]);
    let (sh, sw) = coupling.input_size();
    let tract_dcnet = bare_tract_run(&dcnet, &[coupling.slices(), 1, sh, sw]);
    let frames: Vec<Vec<u8>> = (0..8).map(frame).collect();
    let image = |k: usize| GrayImage::new(512, 512, &frames[k]).expect("512 x 512");

    for k in 0..WARM_UP_FRAMES {
        segmentation.probabilities(&image(k)).expect("runs");
        coupling.decoupling(&image(k)).expect("runs");
    }
    for k in WARM_UP_FRAMES..frames.len() {
        let (n, live) = allocations(|| {
            segmentation.probabilities(&image(k)).expect("runs");
        });
        assert_eq!(n, tract_unet, "frame {k}: the segmentation allocated {n} times, a bare tract run {tract_unet}");
        assert_eq!(live, 0, "frame {k}: the segmentation left {live} bytes allocated");
        let (n, live) = allocations(|| {
            coupling.decoupling(&image(k)).expect("runs");
        });
        assert_eq!(n, tract_dcnet, "frame {k}: the coupling model allocated {n} times, a bare tract run {tract_dcnet}");
        assert_eq!(live, 0, "frame {k}: the coupling model left {live} bytes allocated");
    }
    // tract's share, for the record (BENCHMARKS.md): shown with --nocapture.
    println!("allocations per frame, all tract's: U-Net {tract_unet}, DC-Net {tract_dcnet}");
}
