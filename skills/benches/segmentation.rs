//! Per-frame cost of the lumen segmentations behind `segment_vessel` (seed
//! 003; issue 18), to set beside onnxruntime on the same model
//! (`bench/onnx_same_frames.py`):
//!
//! - `vessel_unet/tract_256x256`: the shipped model (models/vessel_unet.onnx)
//!   in tract on one 256 x 256 frame, its input size: inference alone;
//! - `vessel_unet/segment_512x512`: what `segment_vessel { model: }` does per
//!   512 x 512 frame: the frame resampled to 256 x 256, inference, instances;
//! - `classical/segment_512x512`: the classical segmentation of the same frame.
//!
//! Frames: femoral leg 1 through a 512 x 512 probe pressed onto the skin (the
//! cost does not depend on what the frame shows; the model's layers do the
//! same work on any frame).

use std::hint::black_box;
use std::path::Path;

mod common;

use criterion::{Criterion, criterion_group, criterion_main};
use sonotree_drivers::Drivers;
use sonotree_skills::perception::model::{SegmentationModel, resample_area};
use sonotree_skills::perception::segmentation::segment;
use sonotree_skills::perception::template::GrayImage;

fn frame() -> Vec<u8> {
    let mut w = common::pressed_femoral_leg();
    w.probe().expect("probe").latest_bmode().expect("B-mode").image.data.to_vec()
}

fn bench(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/vessel_unet.onnx");
    let mut model = SegmentationModel::load(&path).expect("the shipped model loads");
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
}

criterion_group!(benches, bench);
criterion_main!(benches);
