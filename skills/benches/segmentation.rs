//! Per-frame cost of the lumen segmentations behind `segment_vessel` (seed
//! 003; issue 18), to set beside onnxruntime on the same model
//! (`bench/onnx_same_frames.py`):
//!
//! - `vessel_unet/tract_256x256`: the shipped model (models/vessel_unet.onnx)
//!   in tract on one 256 x 256 frame, its input size: inference alone;
//! - `vessel_unet/segment_512x512`: what `segment_vessel { model: }` does per
//!   512 x 512 frame: the frame resampled to 256 x 256, inference, instances;
//! - `classical/segment_512x512`: the classical segmentation of the same frame;
//! - `coupling_dcnet/tract_32_slices`: the shipped coupling classifier
//!   (models/coupling_dcnet.onnx) on one frame's 32 slices of 64 x 8;
//! - `coupling_dcnet/classify_512x512`: what `coupling_quality { model: }`
//!   does per 512 x 512 frame: the slices cut and resampled, inference;
//! - `coupling_classical/classify_512x512`: the classical slice classifier.
//!
//! Frames: femoral leg 1 through a 512 x 512 probe pressed onto the skin (the
//! cost does not depend on what the frame shows; the model's layers do the
//! same work on any frame).

use std::hint::black_box;
use std::path::Path;

mod common;

use criterion::{Criterion, criterion_group, criterion_main};
use sonotree_drivers::Drivers;
use sonotree_engine::skill::FileParam;
use sonotree_skills::perception::coupling::{SLICES, slice_coupling};
use sonotree_skills::perception::model::{CouplingModel, SegmentationModel, resample_area};
use sonotree_skills::perception::segmentation::segment;
use sonotree_skills::perception::template::GrayImage;

fn frame() -> Vec<u8> {
    let mut w = common::pressed_femoral_leg();
    w.probe().expect("probe").latest_bmode().expect("B-mode").image.data.to_vec()
}

fn bench(c: &mut Criterion) {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let mut model = FileParam::read(&models.join("vessel_unet.onnx"))
        .and_then(|f| SegmentationModel::load(&f))
        .expect("the shipped model loads");
    let mut coupling = FileParam::read(&models.join("coupling_dcnet.onnx"))
        .and_then(|f| CouplingModel::load(&f))
        .expect("the shipped model loads");
    let full = frame();
    let big = GrayImage::new(512, 512, &full).expect("grey");
    let mut small_px = vec![];
    resample_area(&full, (512, 512), (256, 256), &mut small_px);
    let small: Vec<u8> = small_px.iter().map(|&p| p.round() as u8).collect();
    let small = GrayImage::new(256, 256, &small).expect("grey");

    c.bench_function("vessel_unet/tract_256x256", |b| {
        b.iter(|| black_box(model.probabilities(&small).expect("runs")[0]))
    });
    c.bench_function("vessel_unet/segment_512x512", |b| {
        b.iter(|| black_box(model.segment(&big, 20.0).expect("runs").len()))
    });
    c.bench_function("classical/segment_512x512", |b| b.iter(|| black_box(segment(&big, 20.0).len())));
    coupling.decoupling(&big).expect("runs");
    let slices = coupling.last_input().to_vec();
    c.bench_function("coupling_dcnet/tract_32_slices", |b| {
        b.iter(|| black_box(coupling.decoupling_of_input(&slices).expect("runs")[0]))
    });
    c.bench_function("coupling_dcnet/classify_512x512", |b| {
        b.iter(|| black_box(coupling.decoupling(&big).expect("runs")[0]))
    });
    c.bench_function("coupling_classical/classify_512x512", |b| b.iter(|| black_box(slice_coupling(&big, SLICES)[0])));
}

criterion_group!(benches, bench);
criterion_main!(benches);
