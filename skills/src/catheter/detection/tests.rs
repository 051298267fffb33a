use super::*;

/// The training example's data module: simulated frames labelled from the
/// ground truth (the tests' labels only, never the detector's input).
#[path = "../../../examples/train_catheter_detector/data.rs"]
mod data;

const SPACING: [f64; 2] = [0.098e-3, 0.098e-3];

/// Deterministic speckle-like noise, 0..=`amp`.
fn noise(w: usize, h: usize, seed: u64, amp: u8) -> Vec<u8> {
    let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..w * h)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 56) as u32 * amp as u32 / 255) as u8
        })
        .collect()
}

/// `template` pasted into `px` (width `w`) at (x, y).
fn paste(px: &mut [u8], w: usize, t: &Template, x: usize, y: usize) {
    for ty in 0..t.height {
        for tx in 0..t.width {
            px[(y + ty) * w + x + tx] = t.pixels[ty * t.width + tx];
        }
    }
}

#[test]
fn the_template_is_the_tip_at_the_pixel_spacing() {
    let tip = tip_template(SPACING).unwrap();
    let t = &tip.template;
    // 1 + 1 + 6 + 1 + 1 mm across, 2 + 2 mm down, at 0.098 mm/px.
    assert_eq!((t.width, t.height), (102, 41));
    // The forward end: 3 mm right of the centre, on the axis 1 mm down.
    assert!((tip.forward_end_px[0] - (51.0 + 3e-3 / SPACING[0] - 0.5)).abs() < 1e-9, "{:?}", tip.forward_end_px);
    assert!((tip.forward_end_px[1] - (1e-3 / SPACING[1] - 0.5)).abs() < 1e-9);
    let at = |x: usize, y: usize| t.pixels[y * t.width + x];
    // Bright on the axis, dark before the tip and in the shadow below it.
    assert_eq!(at(51, 10), TIP_GREY as u8);
    assert_eq!(at(3, 10), LUMEN_GREY as u8);
    assert_eq!(at(51, 35), LUMEN_GREY as u8);
    // Below the lumen before the tip: not modelled, the template's mean.
    let mean = t.pixels.iter().map(|&p| p as f64).sum::<f64>() / t.pixels.len() as f64;
    assert!((at(2, 38) as f64 - mean).abs() < 1.5, "{} vs {mean}", at(2, 38));
    // Coarser pixels, a smaller template of the same size in metres.
    let coarse = tip_template([0.2e-3, 0.15e-3]).unwrap();
    assert_eq!((coarse.template.width, coarse.template.height), (50, 27));
    assert_eq!(tip_template([0.0, 1e-4]).err(), Some(PerceptionError::BadSpacing));
    assert_eq!(tip_template([f64::NAN, 1e-4]).err(), Some(PerceptionError::BadSpacing));
    assert!(matches!(tip_template([1e-6, 1e-6]), Err(PerceptionError::TemplateTooLarge { .. })));
}

#[test]
fn the_features_are_the_rois_spread_and_its_correlation_with_the_template() {
    let t = tip_template(SPACING).unwrap().template;
    let (w, h) = (200, 120);
    let mut px = noise(w, h, 3, 60);
    paste(&mut px, w, &t, 40, 30);
    let img = GrayImage::new(w, h, &px).unwrap();
    let roi = Rect { x: 40, y: 30, width: t.width, height: t.height };
    let [std, sim] = roi_features(&img, roi, &t).unwrap();
    let n = t.pixels.len() as f64;
    let mean = t.pixels.iter().map(|&p| p as f64).sum::<f64>() / n;
    let sd = (t.pixels.iter().map(|&p| (p as f64 - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!((std - sd).abs() < 1e-9 && (sim - 1.0).abs() < 1e-12, "{std} {sim}");
    // The similarity ignores gain and offset; the raw product does not.
    let dimmer: Vec<u8> = px.iter().map(|&p| p / 2 + 10).collect();
    let dim = GrayImage::new(w, h, &dimmer).unwrap();
    let [std2, sim2] = roi_features(&dim, roi, &t).unwrap();
    assert!((sim2 - 1.0).abs() < 1e-3 && (std2 - sd / 2.0).abs() < 1.0, "{std2} {sim2}");
    let (raw, raw2) = (raw_product_similarity(&img, roi, &t).unwrap(), raw_product_similarity(&dim, roi, &t).unwrap());
    assert!(raw2 < 0.6 * raw, "{raw} {raw2}");
    // A flat ROI: no spread, no similarity; a misfit ROI: none.
    let flat = vec![90u8; w * h];
    let flat = GrayImage::new(w, h, &flat).unwrap();
    assert_eq!(roi_features(&flat, roi, &t), Some([0.0, 0.0]));
    assert_eq!(roi_features(&img, Rect { x: 150, ..roi }, &t), None);
    assert_eq!(roi_features(&img, Rect { width: 10, ..roi }, &t), None);
}

#[test]
fn logistic_regression_separates_a_linearly_separable_set() {
    // 300 points in two clouds on either side of x0 + 2 x1 = 3, with a gap.
    let mut s = 12345u64;
    let mut uniform = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    while xs.len() < 300 {
        let x = [uniform() * 6.0 - 1.0, uniform() * 4.0 - 1.0];
        let margin = x[0] + 2.0 * x[1] - 3.0;
        if margin.abs() > 0.5 {
            xs.push([x[0] * 40.0 + 100.0, x[1] * 0.01]);
            ys.push(margin > 0.0);
        }
    }
    let initial = LogisticModel { mean: [0.0; 2], std: [1.0; 2], weights: [0.0; 2], bias: 0.0 };
    assert!((initial.log_loss(&xs, &ys) - std::f64::consts::LN_2).abs() < 1e-12);
    let m = LogisticModel::train(&xs, &ys, 0.001, 100_000);
    let correct = xs.iter().zip(&ys).filter(|(x, y)| (m.probability(x) > 0.5) == **y).count();
    assert_eq!(correct, xs.len(), "{m:?}");
    assert!(m.log_loss(&xs, &ys) < 0.25, "{}", m.log_loss(&xs, &ys));
    // The features were standardised (wildly different scales) and the
    // boundary has the true one's direction: w / std along (1, 2) / scales.
    let dir = [m.weights[0] / m.std[0] * 40.0, m.weights[1] / m.std[1] * 0.01];
    let cos = (dir[0] + 2.0 * dir[1]) / ((dir[0].powi(2) + dir[1].powi(2)).sqrt() * 5f64.sqrt());
    assert!(cos > 0.99, "{cos} {m:?}");
    // No data: p = 0.5 everywhere.
    assert_eq!(LogisticModel::train(&[], &[], 0.001, 10).probability(&[3.0, 4.0]), 0.5);
}

#[test]
fn the_shipped_model_parses_and_is_the_one_claimed() {
    let shipped = ShippedModel::shipped().expect("the shipped model parses");
    assert_eq!(shipped.features, ["roi_std_grey".to_string(), "roi_template_correlation".to_string()]);
    let t = &shipped.training;
    // Seed 000's recipe.
    assert_eq!((t.frames_with_catheter, t.frames_without_catheter), (250, 250));
    assert_eq!((t.train_fraction, t.learning_rate, t.iterations), (0.8, 0.001, 100_000));
    assert_eq!(t.positives + t.negatives, 500);
    assert_eq!(t.train.positives + t.train.negatives, 400);
    assert_eq!(t.test.positives + t.test.negatives, 100);
    // What we claim: better than seed 000's 98 % on frames of other patients.
    assert!(t.held_out.positives >= 300 && t.held_out.negatives >= 300, "{:?}", t.held_out);
    assert!(t.held_out.sensitivity > 0.98 && t.held_out.specificity > 0.98, "{:?}", t.held_out);
    // The 20 % split is 100 frames (about 40 with the tip): one miss is 2.5 %.
    assert!(t.test.sensitivity > 0.95 && t.test.specificity > 0.95, "{:?}", t.test);
    let m = shipped.model;
    assert!(m.std.iter().all(|s| *s > 0.0) && m.weights.iter().all(|w| *w > 0.0), "{m:?}");
    // The detector loads the same numbers.
    assert_eq!(*CatheterDetector::new().model(), m);
}

/// A pass along the CCA of the preset's anatomy, with scenario seeds that
/// neither the training nor the held-out set used.
fn pass(seed: u64, catheter: bool) -> data::Pass {
    let anatomy = data::Anatomy {
        seed,
        depth_m: 0.02,
        radius_scale: 1.0,
        gain_grey: 95.0,
        noise_grey: 6.0,
        attenuation_db_per_cm: 0.5,
        fat_m: 0.003,
    };
    data::Pass {
        anatomy,
        catheter_at: catheter.then_some(("cca", 0.03)),
        start_m: 0.031,
        press_m: 0.002,
        speed_m_per_s: 0.004,
        frames: 4,
        every: 5,
    }
}

const TEST_SEEDS: [u64; 2] = [77_001, 77_002];
const LOCATION_SEEDS: [u64; 2] = [77_011, 77_013];

#[test]
fn the_shipped_model_sees_the_tip_in_frames_with_it_and_not_in_frames_without() {
    let shipped = ShippedModel::shipped().unwrap();
    for s in TEST_SEEDS.iter().chain(&LOCATION_SEEDS) {
        assert!(!shipped.training.uses_seed(*s), "seed {s} was used in training");
    }
    assert!(shipped.training.uses_seed(1000) && !shipped.training.uses_seed(999));
    let mut detector = CatheterDetector::new();
    let (with, _) = data::acquire(&pass(TEST_SEEDS[0], true)).expect("pass with the catheter");
    let (without, _) = data::acquire(&pass(TEST_SEEDS[1], false)).expect("pass without the catheter");
    assert!(with.iter().filter(|s| s.positive).count() >= 3, "the tip should be in view");
    assert!(without.len() >= 3 && without.iter().all(|s| !s.positive));
    for s in with.iter().filter(|s| s.positive).chain(&without) {
        let img = GrayImage::new(s.width, s.height, &s.pixels).unwrap();
        let d = detector.detect(&img, s.spacing_m);
        if s.positive {
            assert!(d.seen && d.probability > 0.5, "tip missed: {d:?}");
        } else {
            assert!(!d.seen && d.probability < 0.5, "tip seen where there is none: {d:?}");
        }
    }
}

#[test]
fn the_tip_is_located_within_a_millimetre_and_a_half() {
    let mut detector = CatheterDetector::new();
    let mut checked = 0;
    for seed in LOCATION_SEEDS {
        let (samples, _) = data::acquire(&pass(seed, true)).expect("pass");
        for s in samples.iter().filter(|s| s.positive) {
            let truth = s.truth.expect("a catheter frame has a truth").forward_px;
            let img = GrayImage::new(s.width, s.height, &s.pixels).unwrap();
            let d = detector.detect(&img, s.spacing_m);
            let err_m = ((d.tip_px[0] - truth[0]) * s.spacing_m[0]).hypot((d.tip_px[1] - truth[1]) * s.spacing_m[1]);
            assert!(err_m < 1.5e-3, "tip off by {:.2} mm: {d:?} vs {truth:?}", err_m * 1e3);
            checked += 1;
        }
    }
    assert!(checked >= 5, "{checked} frames checked");
}

#[test]
fn the_detector_finds_a_planted_tip_in_the_band_and_reports_its_forward_end() {
    let tip = tip_template(SPACING).unwrap();
    let t = &tip.template;
    let (w, h) = (388, 300);
    let mut px = noise(w, h, 9, 50);
    // A decoy tip near the top, the real one deeper.
    paste(&mut px, w, t, 30, 20);
    paste(&mut px, w, t, 200, 180);
    let img = GrayImage::new(w, h, &px).unwrap();
    let model = LogisticModel { mean: [0.0, 0.5], std: [1.0, 0.1], weights: [0.0, 1.0], bias: 0.0 };
    let mut d = CatheterDetector::with_model(model);
    // The axis of the deeper tip lies at row 180 + 9.7, that is 18.6 mm.
    let depth = (180.0 + tip.forward_end_px[1] + 0.5) * SPACING[1];
    d.set_expected_depth(Some(depth));
    let r = d.detect(&img, SPACING);
    assert_eq!((r.roi.x, r.roi.y), (200, 180), "{r:?}");
    assert!((r.tip_px[0] - (200.0 + tip.forward_end_px[0])).abs() < 0.5, "{r:?}");
    assert!((r.tip_px[1] - (180.0 + tip.forward_end_px[1])).abs() < 0.5, "{r:?}");
    assert!(r.match_score > 0.99 && (r.features[1] - 1.0).abs() < 1e-9 && r.seen, "{r:?}");
    // Advancing leftward, the forward end is the capsule's other end.
    d.set_forward_right(false);
    let l = d.detect(&img, SPACING);
    let back = 200.0 + tip.forward_end_px[0] - TIP_LENGTH_M / SPACING[0];
    assert!((l.tip_px[0] - back).abs() < 0.5 && (l.tip_px[1] - r.tip_px[1]).abs() < 1e-9, "{l:?}");
    // Without a depth either planted tip is a perfect match: the first wins.
    d.set_expected_depth(None);
    let any = d.detect(&img, SPACING);
    assert!([(30, 20), (200, 180)].contains(&(any.roi.x, any.roi.y)), "{any:?}");
    // A band outside the image searches the whole frame.
    d.set_expected_depth(Some(1.0));
    assert!(d.detect(&img, SPACING).match_score > 0.99);
    // Frames it cannot search are frames without the tip.
    let small = vec![0u8; 50 * 20];
    let small = GrayImage::new(50, 20, &small).unwrap();
    assert!(d.try_detect(&small, SPACING).is_err());
    let none = d.detect(&small, SPACING);
    assert!(!none.seen && none.probability == 0.0);
    assert!(d.try_detect(&img, [0.0, 0.0]).is_err());
}

#[test]
fn seeds_are_recorded_as_ranges() {
    assert_eq!(TrainingRecord::ranges(&[5, 3, 4, 9, 1, 4]), vec![[1, 1], [3, 5], [9, 9]]);
    assert!(TrainingRecord::ranges(&[]).is_empty());
}

#[test]
fn rates_count_sensitivity_and_specificity() {
    let r = Rates::of([(true, true), (false, true), (true, true), (false, false), (true, false)]);
    assert_eq!((r.positives, r.negatives, r.true_positives, r.true_negatives), (3, 2, 2, 1));
    assert!((r.sensitivity - 2.0 / 3.0).abs() < 1e-12 && (r.specificity - 0.5).abs() < 1e-12);
}

#[test]
fn the_depth_band_holds_every_placement_whose_axis_is_near_the_depth() {
    let sy = 1e-4;
    // Axis at 20.03 mm = row 199.8; the template's axis is its row 9.5.
    let r = depth_band(0.02003, sy, 9.5, (102, 41), (388, 510)).unwrap();
    assert_eq!((r.x, r.width), (0, 388));
    assert_eq!(r.y, 130); // 199.8 - 60 - 9.5, rounded down
    assert_eq!(r.y + r.height - 41, 251); // 199.8 + 60 - 9.5, rounded up
    assert_eq!(depth_band(0.2, sy, 9.5, (102, 41), (388, 510)), None);
    // Near the top, the band is clipped to the image.
    assert_eq!(depth_band(0.002, sy, 9.5, (102, 41), (388, 510)).map(|r| r.y), Some(0));
}
