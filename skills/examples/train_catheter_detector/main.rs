//! Trains the catheter detector's classifier (seed 000 §II.F, player 2 of
//! the 2-player tracker) on simulated frames and writes the model file:
//!
//! ```text
//! RAYON_NUM_THREADS=1 cargo run --release -p sonotree-skills --example train_catheter_detector -- \
//!     --out skills/models/catheter_detector.json [--dump DIR] [--csv PATH]
//! ```
//!
//! As seed 000: 250 frames with the catheter in the vessel and 250 without,
//! acquired by following the vessel-centred trajectory (the CCA's centre line
//! into the ICA's, probe in longitudinal view) open-loop; 80 % (a fixed-seed
//! shuffle) train the logistic regression by gradient descent (learning
//! rate 0.001, 100000 iterations), 20 % test it. Frames are labelled from
//! the simulator's ground truth: positive when the whole magnetic tip (its
//! forward end and its tail) lies within 1 mm of the image plane and at least
//! half of it in the image, negative when all of it is 2 mm or more off the
//! plane or out of the image; frames between are ambiguous and left
//! out (replaced by further frames). The patients vary: CCA depth and lumen
//! radii, scanner gain and noise, attenuation, fat, probe indentation and
//! speed, where along the vessel the catheter and the probe start. A second
//! set, other patients with other seeds, is held out: its sensitivity and
//! specificity are what we claim. `--dump DIR` writes the misclassified
//! frames as PGM, `--csv PATH` every frame's features.

mod data;

use std::time::Instant;

use data::{Anatomy, Pass, Sample, acquire};
use sonotree_drivers::sim::rng::SimRng;
use sonotree_skills::catheter::detection::{
    CatheterDetector, Detection, LogisticModel, Rates, ShippedModel, TrainingRecord, raw_product_similarity,
    tip_template,
};
use sonotree_skills::perception::template::GrayImage;

/// Frames per class, as seed 000.
const PER_CLASS: usize = 250;
/// Frames per pass: fifty patients per class (frames of one patient are alike).
const PER_PASS: usize = 5;
/// Held-out frames per class: 100 patients each, so that a rate of 98 % is
/// resolved (one error is 0.2 %).
const HELD_OUT_PER_CLASS: usize = 500;
const TRAIN_FRACTION: f64 = 0.8;
const SPLIT_SEED: u64 = 7;
const LEARNING_RATE: f64 = 0.001;
const ITERATIONS: usize = 100_000;
/// Patients of the training/test set: scenario seeds from here, anatomies
/// from [`ANATOMY_SEED`]; the held-out set's from the other two.
const DATA_SEED_BASE: u64 = 1000;
const ANATOMY_SEED: u64 = 2024;
const HELD_OUT_SEED_BASE: u64 = 5000;
const HELD_OUT_ANATOMY_SEED: u64 = 9091;
/// The preset's CCA, from its first point to the bifurcation, m.
const CCA_LENGTH_M: f64 = 0.07;

struct Args {
    out: Option<String>,
    dump: Option<String>,
    csv: Option<String>,
}

fn args() -> Result<Args, String> {
    let mut a = Args { out: None, dump: None, csv: None };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        match k.as_str() {
            "--out" => a.out = Some(it.next().ok_or("--out needs a path")?),
            "--dump" => a.dump = Some(it.next().ok_or("--dump needs a directory")?),
            "--csv" => a.csv = Some(it.next().ok_or("--csv needs a path")?),
            other => {
                return Err(format!("unknown argument '{other}' (expected --out PATH, --dump DIR, --csv PATH)"));
            }
        }
    }
    Ok(a)
}

/// A frame with its detection.
struct Scored {
    sample: Sample,
    detection: Detection,
    /// The literal variant's features: the ROI's standard deviation and
    /// [`raw_product_similarity`].
    raw: [f64; 2],
}

/// `frames` frames of one class from passes over patients drawn from
/// `anatomy_seed`, scenario seeds from `seed_base`.
fn acquire_class(
    catheter: bool,
    frames: usize,
    seed_base: u64,
    anatomy_seed: u64,
    seeds: &mut Vec<u64>,
    ambiguous: &mut Vec<Sample>,
) -> Result<Vec<Sample>, String> {
    let mut rng = SimRng::new(anatomy_seed ^ if catheter { 0x5eed } else { 0 });
    let mut out = Vec::new();
    let mut pass_no = 0;
    let mut tries = 0;
    while out.len() < frames {
        tries += 1;
        if tries > 4 * frames / PER_PASS + 10 {
            return Err(format!("could not acquire {frames} frames (catheter: {catheter})"));
        }
        let seed = seed_base + 2 * pass_no as u64 + catheter as u64;
        let anatomy = Anatomy::draw(&mut rng, seed);
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
        // The catheter's tip 10-70 mm along the CCA (its bifurcation is at 70
        // mm, and the probe then follows the ICA: the tip goes where the
        // magnet drags it, ICA or ECA) or, one pass in five, 2-14 mm into the
        // ICA (which curves and dives there: the tip mostly crosses the
        // image plane), the probe starting over it give or take 3 mm, 1-3 mm into
        // the skin, moving at 1.5-7 mm/s; frames 0.16-0.4 s apart.
        let (vessel, at, along) = if u(0.0, 5.0) < 1.0 {
            let at = u(0.002, 0.014);
            ("ica", at, CCA_LENGTH_M + at)
        } else {
            let at = u(0.01, 0.07);
            ("cca", at, at)
        };
        let pass = Pass {
            anatomy,
            catheter_at: catheter.then_some((vessel, at)),
            start_m: along + u(-0.003, 0.003),
            press_m: u(0.001, 0.003),
            speed_m_per_s: u(0.0015, 0.007),
            frames: PER_PASS.min(frames - out.len()),
            every: 4 + (u(0.0, 7.0) as usize).min(6),
        };
        let Some((samples, amb)) = acquire(&pass) else {
            eprintln!("  pass with seed {seed} failed (world or trajectory); drawing another");
            pass_no += 1;
            continue;
        };
        let n_amb = amb.len();
        ambiguous.extend(amb);
        seeds.push(seed);
        let n = samples.len();
        out.extend(samples);
        eprintln!(
            "  seed {seed}: {n} frames ({} positive, {n_amb} ambiguous left out), depth {:.1} mm, radius x{:.2}, gain {:.0}, noise {:.1}, speed {:.1} mm/s",
            out.iter().rev().take(n).filter(|s| s.positive).count(),
            anatomy.depth_m * 1e3,
            anatomy.radius_scale,
            anatomy.gain_grey,
            anatomy.noise_grey,
            pass.speed_m_per_s * 1e3,
        );
        pass_no += 1;
    }
    Ok(out)
}

fn detect_all(
    detector: &mut CatheterDetector,
    samples: Vec<Sample>,
    time_s: &mut Vec<f64>,
) -> Result<Vec<Scored>, String> {
    samples
        .into_iter()
        .map(|sample| {
            let image = GrayImage::new(sample.width, sample.height, &sample.pixels).map_err(|e| e.to_string())?;
            let t = Instant::now();
            let detection = detector.detect(&image, sample.spacing_m);
            time_s.push(t.elapsed().as_secs_f64());
            // A frame the detector could not search keeps NaN features: it
            // counts as not seen, never as left out.
            let raw_product = tip_template(sample.spacing_m)
                .ok()
                .and_then(|t| raw_product_similarity(&image, detection.roi, &t.template))
                .unwrap_or(f64::NAN);
            Ok(Scored { sample, detection, raw: [detection.features[0], raw_product] })
        })
        .collect()
}

fn rates(model: &LogisticModel, set: &[&Scored]) -> Rates {
    Rates::of(set.iter().map(|s| (model.probability(&s.detection.features) > 0.5, s.sample.positive)))
}

fn raw_rates(model: &LogisticModel, set: &[&Scored]) -> Rates {
    Rates::of(set.iter().map(|s| (model.probability(&s.raw) > 0.5, s.sample.positive)))
}

fn show(name: &str, r: &Rates) {
    eprintln!(
        "{name}: sensitivity {:.4} ({}/{}), specificity {:.4} ({}/{})",
        r.sensitivity, r.true_positives, r.positives, r.specificity, r.true_negatives, r.negatives
    );
}

/// Tip localisation on true positives: distance of the detector's tip from
/// the true one, mm (median, 95th percentile, max).
fn localisation(set: &[Scored], model: &LogisticModel) -> (f64, f64, f64) {
    let mut d: Vec<f64> = set
        .iter()
        .filter(|s| s.sample.positive && model.probability(&s.detection.features) > 0.5)
        .filter_map(|s| {
            let t = s.sample.truth?.forward_px;
            let [sx, sy] = s.sample.spacing_m;
            let (dx, dy) = ((s.detection.tip_px[0] - t[0]) * sx, (s.detection.tip_px[1] - t[1]) * sy);
            Some((dx * dx + dy * dy).sqrt() * 1e3)
        })
        .collect();
    d.sort_by(f64::total_cmp);
    let q = |f: f64| d.get(((d.len() as f64 - 1.0) * f).round() as usize).copied().unwrap_or(f64::NAN);
    (q(0.5), q(0.95), d.last().copied().unwrap_or(f64::NAN))
}

fn dump(dir: &str, tag: &str, set: &[Scored], model: &LogisticModel) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    for (i, s) in set.iter().enumerate() {
        let called = model.probability(&s.detection.features) > 0.5;
        if called == s.sample.positive {
            continue;
        }
        let mut out = format!("P5\n{} {}\n255\n", s.sample.width, s.sample.height).into_bytes();
        out.extend_from_slice(&s.sample.pixels);
        let name = format!("{dir}/{tag}_{i:03}_{}.pgm", if s.sample.positive { "missed" } else { "false" });
        std::fs::write(&name, out)?;
        eprintln!(
            "  {name}: p {:.3}, features [{:.2}, {:.4}], roi {:?}, tip {:?}, truth {:?}, elevation {:?}",
            model.probability(&s.detection.features),
            s.detection.features[0],
            s.detection.features[1],
            s.detection.roi,
            s.detection.tip_px,
            s.sample.truth.map(|t| t.forward_px),
            s.sample.truth.map(|t| t.elevation_m)
        );
    }
    Ok(())
}

fn run() -> Result<(), String> {
    let args = args()?;
    let t0 = Instant::now();
    // Player 1 needs no training: any classifier serves to compute the
    // features, which do not depend on it.
    let mut detector =
        CatheterDetector::with_model(LogisticModel { mean: [0.0; 2], std: [1.0; 2], weights: [0.0; 2], bias: 0.0 });
    let mut times = Vec::new();
    let (mut seeds, mut held_seeds, mut ambiguous, mut held_ambiguous) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());

    eprintln!("training/test frames with the catheter:");
    let with = acquire_class(true, PER_CLASS, DATA_SEED_BASE, ANATOMY_SEED, &mut seeds, &mut ambiguous)?;
    eprintln!("training/test frames without the catheter:");
    let without = acquire_class(false, PER_CLASS, DATA_SEED_BASE, ANATOMY_SEED, &mut seeds, &mut ambiguous)?;
    let (n_with, n_without) = (with.len(), without.len());
    let negatives_with_catheter = with.iter().filter(|s| !s.positive).count();
    let data: Vec<Scored> = detect_all(&mut detector, with.into_iter().chain(without).collect(), &mut times)?;
    eprintln!("acquired and detected {} frames in {:.1} s", data.len(), t0.elapsed().as_secs_f64());

    // The 80/20 split: a fixed-seed Fisher-Yates shuffle of all frames.
    let mut order: Vec<usize> = (0..data.len()).collect();
    let mut rng = SimRng::new(SPLIT_SEED);
    for i in (1..order.len()).rev() {
        let j = ((rng.uniform() * (i + 1) as f64) as usize).min(i);
        order.swap(i, j);
    }
    let n_train = (data.len() as f64 * TRAIN_FRACTION).round() as usize;
    let train: Vec<&Scored> = order[..n_train].iter().map(|&i| &data[i]).collect();
    let test: Vec<&Scored> = order[n_train..].iter().map(|&i| &data[i]).collect();
    // Gradient descent needs numbers: frames the detector could not search
    // (none expected) stay out of training but in every rate.
    let searched: Vec<&Scored> =
        train.iter().copied().filter(|s| s.raw.iter().chain(&s.detection.features).all(|v| v.is_finite())).collect();
    if searched.len() < train.len() {
        eprintln!("{} training frames could not be searched", train.len() - searched.len());
    }
    let xs: Vec<[f64; 2]> = searched.iter().map(|s| s.detection.features).collect();
    let ys: Vec<bool> = searched.iter().map(|s| s.sample.positive).collect();
    let t = Instant::now();
    let model = LogisticModel::train(&xs, &ys, LEARNING_RATE, ITERATIONS);
    eprintln!(
        "trained in {:.2} s: {model:?}, training log-loss {:.4}",
        t.elapsed().as_secs_f64(),
        model.log_loss(&xs, &ys)
    );
    let (r_train, r_test) = (rates(&model, &train), rates(&model, &test));
    show("train", &r_train);
    show("test (20 %)", &r_test);
    let raw_xs: Vec<[f64; 2]> = searched.iter().map(|s| s.raw).collect();
    let raw_model = LogisticModel::train(&raw_xs, &ys, LEARNING_RATE, ITERATIONS);
    let raw_test = raw_rates(&raw_model, &test);
    show("literal product similarity, test (20 %)", &raw_test);

    eprintln!("held-out frames with the catheter (other patients and seeds):");
    let h_with = acquire_class(
        true,
        HELD_OUT_PER_CLASS,
        HELD_OUT_SEED_BASE,
        HELD_OUT_ANATOMY_SEED,
        &mut held_seeds,
        &mut held_ambiguous,
    )?;
    eprintln!("held-out frames without the catheter:");
    let h_without = acquire_class(
        false,
        HELD_OUT_PER_CLASS,
        HELD_OUT_SEED_BASE,
        HELD_OUT_ANATOMY_SEED,
        &mut held_seeds,
        &mut held_ambiguous,
    )?;
    let held: Vec<Scored> = detect_all(&mut detector, h_with.into_iter().chain(h_without).collect(), &mut times)?;
    let held_refs: Vec<&Scored> = held.iter().collect();
    let r_held = rates(&model, &held_refs);
    show("held out", &r_held);
    let raw_held = raw_rates(&raw_model, &held_refs);
    show("literal product similarity, held out", &raw_held);
    let (n_ambiguous, n_held_ambiguous) = (ambiguous.len(), held_ambiguous.len());
    let ambiguous_scored =
        detect_all(&mut detector, ambiguous.into_iter().chain(held_ambiguous).collect(), &mut times)?;
    let ambiguous_seen = ambiguous_scored.iter().filter(|s| model.probability(&s.detection.features) > 0.5).count();
    eprintln!(
        "ambiguous frames left out: {n_ambiguous} + {n_held_ambiguous} held out; {ambiguous_seen} of them called seen"
    );
    let (med, p95, max) = localisation(&held, &model);
    eprintln!("held-out tip localisation on true positives: median {med:.2} mm, 95 % {p95:.2} mm, max {max:.2} mm");
    times.sort_by(f64::total_cmp);
    let mean_ms = times.iter().sum::<f64>() / times.len().max(1) as f64 * 1e3;
    eprintln!(
        "detector: {mean_ms:.2} ms per frame on average, {:.2} ms at the 95th percentile ({} frames)",
        times.get(times.len() * 95 / 100).copied().unwrap_or(f64::NAN) * 1e3,
        times.len()
    );

    if let Some(path) = &args.csv {
        let mut csv =
            String::from("set,label,std_grey,similarity,raw_product,match_score,elevation_m,tail_elevation_m\n");
        for (tag, set) in [("data", &data), ("held_out", &held), ("ambiguous", &ambiguous_scored)] {
            for s in set.iter() {
                let [std, sim] = s.detection.features;
                let [e0, e1] =
                    s.sample.truth.map_or([String::new(), String::new()], |t| t.elevation_m.map(|e| e.to_string()));
                csv += &format!(
                    "{tag},{},{std},{sim},{},{},{e0},{e1}\n",
                    s.sample.positive as u8, s.raw[1], s.detection.match_score
                );
            }
        }
        std::fs::write(path, csv).map_err(|e| format!("{path}: {e}"))?;
    }
    if let Some(dir) = &args.dump {
        dump(dir, "heldout", &held, &model).map_err(|e| e.to_string())?;
        dump(dir, "data", &data, &model).map_err(|e| e.to_string())?;
    }

    let positives = data.iter().filter(|s| s.sample.positive).count();
    let shipped = ShippedModel {
        features: ["roi_std_grey".into(), "roi_template_correlation".into()],
        model,
        training: TrainingRecord {
            frames_with_catheter: n_with,
            frames_without_catheter: n_without,
            ambiguous_left_out: n_ambiguous,
            positives,
            negatives: data.len() - positives,
            negatives_with_catheter,
            train_fraction: TRAIN_FRACTION,
            split_seed: SPLIT_SEED,
            learning_rate: LEARNING_RATE,
            iterations: ITERATIONS,
            data_seeds: TrainingRecord::ranges(&seeds),
            held_out_seeds: TrainingRecord::ranges(&held_seeds),
            train: r_train,
            test: r_test,
            held_out: r_held,
            raw_product_test: raw_test,
            raw_product_held_out: raw_held,
            notes: format!(
                "Simulated tcar_carotid frames (388x510 px, 0.098 mm/px), the probe in longitudinal view following \
                 the CCA centre line into the ICA open-loop, {PER_PASS} frames per pass 0.16-0.4 s apart, one \
                 patient per pass (CCA 14-28 mm deep, lumen radii x0.83-1.17, gain 70-120, noise 3-10 grey, \
                 attenuation 0.3-0.9 dB/cm, fat 1.5-6 mm; the catheter's tip 10-70 mm along the CCA or (one pass \
                 in five) 2-14 mm into the ICA, the probe \
                 starting over it +-3 mm, 1-3 mm into the skin, at 1.5-7 mm/s; no patient shift). Positive: the \
                 whole magnetic tip (forward end and tail) within 1 mm of the image plane and at least half of it \
                 in the image; negative: all of it 2 mm or more off the plane, or out of the image. Catheter frames \
                 with the tip partly 1-2 mm off the plane or partly out of the image are ambiguous and left out \
                 ({n_ambiguous} here, {n_held_ambiguous} in the held-out set; {ambiguous_seen} of them called seen). Features: ROI grey standard deviation, \
                 ROI-template correlation coefficient (the sum of pixel products of both normalised to zero mean \
                 and unit norm). Held out: {} frames of other patients (anatomy seed {HELD_OUT_ANATOMY_SEED}, \
                 scenario seeds from {HELD_OUT_SEED_BASE}).",
                held.len()
            ),
        },
    };
    let json = serde_json::to_string_pretty(&shipped).map_err(|e| e.to_string())?;
    match &args.out {
        Some(path) => {
            std::fs::write(path, json + "\n").map_err(|e| format!("{path}: {e}"))?;
            eprintln!("wrote {path}");
        }
        None => println!("{json}"),
    }
    eprintln!("total {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
