//! Per-frame cost of the femoral trackers (seed 002) on 512 x 512 simulated
//! frames, to set beside OpenCV on the very same frames
//! (`bench/cv_same_frames.py` reads what this bench writes):
//!
//! - `ncc_full_frame/512x512_t64`: eq. 8 of a 64 x 64 template at every
//!   placement in a 512 x 512 B-mode frame (OpenCV: `matchTemplate`,
//!   `TM_CCORR_NORMED`);
//! - `template_tracker/512x512_t96_r80`: what `track_vessel { method: template }`
//!   does per frame with its defaults: eq. 8 over the search window (96 px
//!   template, 80 px radius), ranked candidates, Algorithm 1;
//! - `doppler_mask_components/512x512`: HSV red mask and connected components
//!   with stats (OpenCV: `cvtColor` + `inRange` x 2 + `connectedComponentsWithStats`);
//! - `doppler_tracker/512x512`: what `track_vessel { method: doppler }` does
//!   per frame: mask, components, Appendix A merge, Algorithm 1.
//!
//! Frames, templates and the search window go to `target/bench-frames/`.

use std::fmt::Write as _;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::sync::Arc;

mod common;

use criterion::{Criterion, criterion_group, criterion_main};
use sonotree_drivers::Drivers;
use sonotree_drivers::sim::output::write_pnm;
use sonotree_engine::value::Image;
use sonotree_skills::perception::doppler::{DopplerDetector, Labeller, RgbImage, red_mask};
use sonotree_skills::perception::template::{GrayImage, NccMatcher, Rect, ScoreMap, Template, ranked_candidates};
use sonotree_skills::perception::tracker::VesselTracker;

const FRAMES: usize = 8;

struct Frames {
    bmode: Vec<Arc<Image>>,
    doppler: Vec<Arc<Image>>,
    dir: PathBuf,
}

/// Femoral leg 1 seen through a 512 x 512 probe pressed onto the skin over
/// the artery; B-mode and Doppler frames 0.1 s apart (a heart cycle).
fn frames() -> Frames {
    let mut w = common::pressed_femoral_leg();
    let (mut bmode, mut doppler) = (vec![], vec![]);
    for _ in 0..FRAMES {
        w.step(0.1);
        let p = w.probe().expect("probe");
        bmode.push(p.latest_bmode().expect("B-mode").image);
        doppler.push(p.latest_doppler().expect("Doppler").image);
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/bench-frames");
    std::fs::create_dir_all(&dir).expect("bench frame directory");
    for (k, (b, d)) in bmode.iter().zip(&doppler).enumerate() {
        write_pnm(b, &dir.join(format!("bmode_{k}.pgm"))).expect("write B-mode");
        write_pnm(d, &dir.join(format!("doppler_{k}.ppm"))).expect("write Doppler");
    }
    Frames { bmode, doppler, dir }
}

fn gray(i: &Image) -> GrayImage<'_> {
    GrayImage::from_frame(i).expect("B-mode is grey")
}

fn bench(c: &mut Criterion) {
    let f = frames();
    let (w, h) = (512usize, 512usize);
    // The start cross-section as the skill selects it: the largest Doppler cluster.
    let mut det = DopplerDetector::new();
    let start = f
        .doppler
        .iter()
        .find_map(|d| {
            let rgb = RgbImage::from_frame(d).expect("Doppler is RGB");
            det.candidates(&rgb, 50.0, 40).expect("valid frame").first().map(|c| c.centroid_px)
        })
        .unwrap_or([256.0, 256.0]);
    let b0 = gray(&f.bmode[0]);
    let mut meta = String::new();
    let cut = |size: usize, meta: &mut String| {
        let rect = Rect::centered(start, (size, size), (w, h)).expect("fits");
        let t = Template::cut(&b0, rect).expect("not black");
        let img = Image::new(size as u32, size as u32, 1, [1e-4; 2], t.pixels.clone().into()).expect("template image");
        write_pnm(&img, &f.dir.join(format!("template_{size}.pgm"))).expect("write template");
        let _ = writeln!(meta, "template_{size} {} {}", rect.x, rect.y);
        (t, [start[0] - rect.x as f64, start[1] - rect.y as f64])
    };
    let (t64, _) = cut(64, &mut meta);
    let (t96, off96) = cut(96, &mut meta);
    let window = Rect::search_window(start, 80.0, (96, 96), off96, (w, h)).expect("window");
    let _ = writeln!(meta, "window_96 {} {} {} {}", window.x, window.y, window.width, window.height);

    let mut m64 = NccMatcher::new(t64);
    let mut map = ScoreMap::default();
    m64.match_region(&b0, b0.rect(), &mut map).expect("match");
    let best = ranked_candidates(&map, 1, 16.0);
    if let Some(b) = best.first() {
        let _ = writeln!(meta, "rust_full_best {:.0} {:.0} {:.6}", b.position_px[0], b.position_px[1], b.score);
    }
    let rgb0 = RgbImage::from_frame(&f.doppler[0]).expect("RGB");
    let mut mask = Vec::new();
    red_mask(&rgb0, &mut mask);
    let mask_img = Image::new(512, 512, 1, [1e-4; 2], mask.clone().into()).expect("mask image");
    write_pnm(&mask_img, &f.dir.join("mask_rust_0.pgm")).expect("write mask");
    std::fs::write(f.dir.join("meta.txt"), &meta).expect("write meta");

    c.bench_function("ncc_full_frame/512x512_t64", |b| {
        b.iter(|| {
            m64.match_region(&b0, b0.rect(), &mut map).expect("match");
            black_box(map.scores[0])
        })
    });

    let mut m96 = NccMatcher::new(t96);
    let mut tracker = VesselTracker::starting_at(50.0, start);
    let mut k = 0;
    c.bench_function("template_tracker/512x512_t96_r80", |b| {
        b.iter(|| {
            let img = gray(&f.bmode[k % FRAMES]);
            k += 1;
            let last = tracker.position_px().unwrap_or(start);
            let win = Rect::search_window(last, 80.0, (96, 96), off96, (w, h)).expect("window");
            m96.match_region(&img, win, &mut map).expect("match");
            let cands = ranked_candidates(&map, 5, 24.0);
            black_box(tracker.update(cands.iter().map(|c| [c.position_px[0] + off96[0], c.position_px[1] + off96[1]])))
        })
    });

    let mut labeller = Labeller::default();
    let mut blobs = Vec::new();
    c.bench_function("doppler_mask_components/512x512", |b| {
        b.iter(|| {
            let rgb = RgbImage::from_frame(&f.doppler[k % FRAMES]).expect("RGB");
            k += 1;
            red_mask(&rgb, &mut mask);
            labeller.components(&mask, 512, 512, &mut blobs).expect("components");
            black_box(blobs.len())
        })
    });

    let mut tracker = VesselTracker::new(50.0);
    c.bench_function("doppler_tracker/512x512", |b| {
        b.iter(|| {
            let rgb = RgbImage::from_frame(&f.doppler[k % FRAMES]).expect("RGB");
            k += 1;
            let clusters = det.candidates(&rgb, 50.0, 40).expect("candidates");
            black_box(tracker.update(clusters.iter().map(|c| c.centroid_px)))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
