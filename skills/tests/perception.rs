//! Perception (seed 002): the image functions on synthetic images with known
//! answers, the skills on a scripted probe (bad frames, jumps, the lost-vessel
//! guard), and both trackers against the simulated femoral legs, where the
//! ground truth is used to check (never by the skills).

use std::any::Any;
use std::path::Path;
use std::sync::Arc;

use nalgebra::{Isometry3, Vector3};
use sonotree_drivers::sim::{SimWorld, presets};
use sonotree_drivers::{DriverError, Drivers, Frame, GroundTruth, ImageGeometry, Probe, Stamp, VesselKind};
use sonotree_engine::limits::SiteLimits;
use sonotree_engine::run::{Outcome, Runner, SimClock};
use sonotree_engine::value::{Image, Value};
use sonotree_engine::{Procedure, load_str};
use sonotree_skills::perception::doppler::{DopplerDetector, RgbImage, red_mask};
use sonotree_skills::perception::template::{GrayImage, NccMatcher, Rect, ScoreMap, Template, ranked_candidates};
use sonotree_skills::perception::tracker::VesselTracker;
use sonotree_skills::{Rig, registry};

fn procedure(yaml: &str) -> Procedure<Rig> {
    let site = SiteLimits::parse("site.yaml", "site: t\nlimits:\n  max_force: 10 N\n  max_speed: 20 mm/s\n").unwrap();
    load_str(Path::new("perception.yaml"), yaml, &registry(), &site, &[]).unwrap_or_else(|d| panic!("{d}"))
}

/// xorshift speckle, deterministic.
fn speckle(w: usize, h: usize, seed: u64) -> Vec<u8> {
    let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..w * h)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            40 + (s >> 58) as u8 * 2
        })
        .collect()
}

/// A vessel-like pattern: dark lumen, bright wall ring.
fn plant_vessel(px: &mut [u8], w: usize, cx: f64, cy: f64, r: f64) {
    let h = px.len() / w;
    for y in 0..h {
        for x in 0..w {
            let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
            if d < r {
                px[y * w + x] = 5;
            } else if d < r + 3.0 {
                px[y * w + x] = 220;
            }
        }
    }
}

#[test]
fn ncc_finds_a_planted_template_exactly() {
    let (w, h) = (220, 170);
    let mut px = speckle(w, h, 7);
    plant_vessel(&mut px, w, 141.0, 97.0, 14.0);
    let img = GrayImage::new(w, h, &px).unwrap();
    // The template is the 40x40 cross-section with its top-left at (121, 77).
    let t = Template::cut(&img, Rect { x: 121, y: 77, width: 40, height: 40 }).unwrap();
    // Matched on a second frame: new speckle, same vessel shifted by (+9, -6).
    let mut px2 = speckle(w, h, 8);
    plant_vessel(&mut px2, w, 150.0, 91.0, 14.0);
    for y in 0..40 {
        for x in 0..40 {
            px2[(71 + y) * w + 130 + x] = t.pixels[y * 40 + x];
        }
    }
    let img2 = GrayImage::new(w, h, &px2).unwrap();
    let mut m = NccMatcher::new(t);
    let mut map = ScoreMap::default();
    m.match_region(&img2, img2.rect(), &mut map).unwrap();
    let c = ranked_candidates(&map, 5, 10.0);
    assert_eq!((c[0].position_px[0].round(), c[0].position_px[1].round()), (130.0, 71.0), "{c:?}");
    assert!((c[0].score - 1.0).abs() < 1e-5, "an exact copy scores 1: {}", c[0].score);
    assert!(c[1].score < c[0].score - 0.02, "the runner-up is clearly worse: {c:?}");
    // A search window around the old position finds it too, with the same score.
    let win = Rect::search_window([141.0, 97.0], 20.0, (40, 40), [20.0, 20.0], (w, h)).unwrap();
    m.match_region(&img2, win, &mut map).unwrap();
    let c2 = ranked_candidates(&map, 1, 10.0);
    assert_eq!((c2[0].position_px[0].round(), c2[0].position_px[1].round()), (130.0, 71.0));
}

/// An RGB image with filled discs of the given colour.
fn discs(w: usize, h: usize, discs: &[(f64, f64, f64, [u8; 3])]) -> Vec<u8> {
    let mut px = vec![60u8; w * h * 3];
    for &(cx, cy, r, c) in discs {
        for y in 0..h {
            for x in 0..w {
                if (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r {
                    px[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&c);
                }
            }
        }
    }
    px
}

const RED: [u8; 3] = [200, 30, 0];
const BLUE: [u8; 3] = [0, 30, 200];

#[test]
fn red_areas_merge_within_t_cl_and_not_beyond_and_blue_is_ignored() {
    let (w, h) = (300, 200);
    // A large red area, two fragments 30 and 45 px from its centre (merged),
    // one 80 px away (its own cluster), and a bigger blue vein beside it.
    let px = discs(
        w,
        h,
        &[
            (100.0, 100.0, 12.0, RED),
            (130.0, 100.0, 4.0, RED),
            (100.0, 145.0, 4.0, RED),
            (180.0, 100.0, 6.0, RED),
            (60.0, 100.0, 20.0, BLUE),
        ],
    );
    let img = RgbImage::new(w, h, &px).unwrap();
    let mut mask = Vec::new();
    red_mask(&img, &mut mask);
    assert_eq!(mask[100 * w + 60], 0, "the vein is not arterial flow");
    assert_eq!(mask[100 * w + 100], 255);
    let mut d = DopplerDetector::new();
    let c = d.candidates(&img, 50.0, 0).unwrap();
    assert_eq!(d.blobs().len(), 4, "four red areas");
    assert_eq!(c.len(), 2, "{c:?}");
    assert_eq!(c[0].blobs, 3, "the fragments within 50 px join the largest area");
    let (big, frag) = (d.blobs().iter().map(|b| b.area).max().unwrap(), c[0].area);
    assert!(frag > big, "merged area {frag} > largest area {big}");
    // Area-weighted centroid: pulled a little toward the fragments.
    assert!(c[0].centroid_px[0] > 100.5 && c[0].centroid_px[1] > 100.5, "{c:?}");
    assert!((c[1].centroid_px[0] - 180.0).abs() < 1e-9, "the far area stays apart: {c:?}");
    // With T_cl = 40 px the fragment 45 px away is no longer merged.
    let c = d.candidates(&img, 40.0, 0).unwrap();
    assert_eq!(c.len(), 3);
    assert_eq!(c[0].blobs, 2);
    // A size floor drops the small clusters.
    let c = d.candidates(&img, 40.0, 60).unwrap();
    assert_eq!(c.len(), 2, "{c:?}");
}

#[test]
fn the_tracker_keeps_the_last_position_on_a_jump_beyond_t_d() {
    let mut t = VesselTracker::starting_at(50.0, [200.0, 150.0]);
    assert!(t.update([[210.0, 155.0]]).accepted);
    let u = t.update([[290.0, 150.0], [210.0, 230.0]]);
    assert!(!u.accepted, "both candidates are more than 50 px away");
    assert_eq!(u.position_px, Some([210.0, 155.0]));
    assert!(u.nearest_px > 50.0);
}

/// A probe that plays back scripted frames: frame `k` of a stream is current
/// from `k * period` on.
struct ScriptedRig {
    t: f64,
    probe: ScriptedProbe,
}

struct ScriptedProbe {
    t: f64,
    doppler: Vec<Arc<Image>>,
    bmode: Vec<Arc<Image>>,
    period: f64,
}

impl ScriptedProbe {
    fn frame(&self, frames: &[Arc<Image>]) -> Result<Frame, DriverError> {
        if frames.is_empty() {
            return Err(DriverError::NotAvailable { device: "probe", what: "stream" });
        }
        let k = ((self.t / self.period).floor() as usize).min(frames.len() - 1);
        Ok(Frame { stamp: Stamp { t_s: k as f64 * self.period, seq: k as u64 }, image: frames[k].clone() })
    }
}

impl Probe for ScriptedProbe {
    fn geometry(&self) -> ImageGeometry {
        let i = self.doppler.first().or(self.bmode.first());
        let (w, h) = i.map(|i| (i.width, i.height)).unwrap_or((1, 1));
        ImageGeometry {
            width_px: w,
            height_px: h,
            spacing_m: [1e-4; 2],
            width_m: w as f64 * 1e-4,
            depth_m: h as f64 * 1e-4,
        }
    }
    fn bmode_rate_hz(&self) -> f64 {
        1.0 / self.period
    }
    fn doppler_rate_hz(&self) -> f64 {
        1.0 / self.period
    }
    fn latest_bmode(&mut self) -> Result<Frame, DriverError> {
        self.frame(&self.bmode)
    }
    fn latest_doppler(&mut self) -> Result<Frame, DriverError> {
        self.frame(&self.doppler)
    }
}

impl Drivers for ScriptedRig {
    fn step(&mut self, dt: f64) {
        self.t += dt;
        self.probe.t = self.t;
    }
    fn time_s(&self) -> f64 {
        self.t
    }
    fn probe(&mut self) -> Option<&mut dyn Probe> {
        Some(&mut self.probe)
    }
    fn capabilities(&self) -> Vec<&'static str> {
        vec!["probe"]
    }
}

fn image(w: u32, h: u32, channels: u8, data: Vec<u8>) -> Arc<Image> {
    Arc::new(Image::new(w, h, channels, [1e-4; 2], data.into()).expect("consistent image"))
}

/// Run `yaml` on scripted frames for at most `seconds`; the outcome, the run
/// and the rig.
fn run_scripted(yaml: &str, doppler: Vec<Arc<Image>>, bmode: Vec<Arc<Image>>, seconds: f64) -> (Outcome, Runner<Rig>) {
    let period = 0.02;
    let rig = ScriptedRig { t: 0.0, probe: ScriptedProbe { t: 0.0, doppler, bmode, period: 0.1 } };
    let mut rig = Rig::new(Box::new(rig));
    let mut r = Runner::new(procedure(yaml), period);
    let outcome = loop {
        if let Some(o) = r.step(&mut rig, &mut SimClock) {
            break o;
        }
        rig.drivers.step(period);
        if r.now() > seconds {
            break Outcome::TimedOut;
        }
    };
    (outcome, r)
}

fn bb_value(r: &Runner<Rig>, name: &str) -> Option<Value> {
    let bb = &r.procedure.tree.bb;
    bb.slot(name).and_then(|s| bb.get(s)).cloned()
}

fn logs(r: &Runner<Rig>) -> String {
    format!("{:?}", r.events)
}

const TRACK_AND_WAIT: &str = r#"
procedure: track
requires: [probe]
guards:
  - vessel_visible: { lost_for_at_most: 0.35 s }
tree:
  reactive_sequence:
    - track_vessel: { method: doppler, max_jump: 50 px }
    - wait: 3 s
"#;

/// hazard: H-TRACK-01
#[test]
fn a_jump_keeps_the_position_and_the_lost_vessel_guard_fires_after_its_bound() {
    let (w, h) = (240, 160);
    let at = |x: f64| image(w as u32, h as u32, 3, discs(w, h, &[(x, 80.0, 10.0, RED), (x + 40.0, 85.0, 12.0, BLUE)]));
    // Three frames at x = 100, 110, 120, then the red flow jumps to x = 200.
    let frames = vec![at(100.0), at(110.0), at(120.0), at(200.0)];
    let (outcome, r) = run_scripted(TRACK_AND_WAIT, frames, vec![], 3.0);
    assert_eq!(outcome, Outcome::Aborted { guard: "guards[0]/vessel_visible".into() }, "{}", logs(&r));
    let Some(Value::ImagePoint(c)) = bb_value(&r, "vessel_center") else { panic!("no vessel_center: {}", logs(&r)) };
    assert!((c[0] - 120.0).abs() < 0.5 && (c[1] - 80.0).abs() < 0.5, "the last plausible position stays: {c:?}");
    assert_eq!(bb_value(&r, "vessel_visible"), Some(Value::Bool(false)));
    // Frame 3 (the jump) arrives at about 0.3 s; the guard (which runs before
    // the tree, so sees the flag one tick late) allows 0.35 s from then.
    let t_fire = r.now();
    assert!((0.6..0.75).contains(&t_fire), "fired at {t_fire:.2} s");
    assert!(logs(&r).contains("limit_si: Some(0.35)"), "the violation reports its bound: {}", logs(&r));
    let Some(Value::Quantity(ms)) = bb_value(&r, "tracking_time") else { panic!("no tracking_time") };
    assert!(ms.si > 0.0 && ms.si < 0.5, "a measured compute time: {} s", ms.si);
}

/// hazard: H-TRACK-01
#[test]
fn the_confidence_guard_fires_once_no_confident_fix_came_for_its_bound() {
    const CONFIDENT: &str = r#"
procedure: track
requires: [probe]
guards:
  - tracking_confident: { min: 0.5, for_at_most: 0.35 s }
tree:
  reactive_sequence:
    - track_vessel: { method: doppler, max_jump: 50 px }
    - wait: 3 s
"#;
    let (w, h) = (240, 160);
    let at = |x: f64| image(w as u32, h as u32, 3, discs(w, h, &[(x, 80.0, 10.0, RED)]));
    let (outcome, r) = run_scripted(CONFIDENT, vec![at(100.0), at(110.0), at(120.0), at(200.0)], vec![], 3.0);
    assert_eq!(outcome, Outcome::Aborted { guard: "guards[0]/tracking_confident".into() }, "{}", logs(&r));
    let Some(Value::Quantity(c)) = bb_value(&r, "tracking_confidence") else { panic!("no confidence: {}", logs(&r)) };
    assert_eq!(c.si, 0.0, "a rejected jump is no confident fix");
    assert!((0.6..0.75).contains(&r.now()), "fired at {:.2} s", r.now());
    // A steady flow keeps the confidence at 1 and the guard quiet.
    let steady: Vec<_> = (0..40).map(|k| at(100.0 + k as f64)).collect();
    let (outcome, r) = run_scripted(CONFIDENT, steady, vec![], 5.0);
    assert_eq!(outcome, Outcome::Success, "{}", logs(&r));
    let Some(Value::Quantity(c)) = bb_value(&r, "tracking_confidence") else { panic!("no confidence") };
    assert_eq!(c.si, 1.0);
}

#[test]
fn a_steady_vessel_keeps_the_guard_quiet_and_the_scan_runs_to_its_end() {
    let (w, h) = (240, 160);
    let frames: Vec<_> =
        (0..40).map(|k| image(w as u32, h as u32, 3, discs(w, h, &[(100.0 + k as f64, 80.0, 10.0, RED)]))).collect();
    let (outcome, r) = run_scripted(TRACK_AND_WAIT, frames, vec![], 5.0);
    assert_eq!(outcome, Outcome::Success, "{}", logs(&r));
    let Some(Value::ImagePoint(c)) = bb_value(&r, "vessel_center") else { panic!("no vessel_center") };
    assert!((128.0..=131.0).contains(&c[0]), "followed the moving flow to frame 29 or 30: {c:?}");
    assert_eq!(bb_value(&r, "vessel_visible"), Some(Value::Bool(true)));
}

#[test]
fn unusable_frames_fail_with_a_reason_and_never_panic() {
    let doppler_only = |method: &str| {
        format!(
            "procedure: bad\nrequires: [probe]\ntree:\n  reactive_sequence:\n    - track_vessel: {{ method: {method} }}\n    - wait: 1 s\n"
        )
    };
    // A grey frame where colour Doppler is expected.
    let grey = image(64, 48, 1, vec![100; 64 * 48]);
    let (o, r) = run_scripted(&doppler_only("doppler"), vec![grey.clone()], vec![], 1.0);
    assert_eq!(o, Outcome::Failure);
    assert!(logs(&r).contains("expected an image of 3 channel(s), got 1"), "{}", logs(&r));
    // A colour frame where B-mode is expected.
    let colour = image(64, 48, 3, vec![100; 64 * 48 * 3]);
    let (o, r) = run_scripted(&doppler_only("template"), vec![], vec![colour.clone()], 1.0);
    assert_eq!(o, Outcome::Failure);
    assert!(logs(&r).contains("expected an image of 1 channel(s), got 3"), "{}", logs(&r));
    // A B-mode frame smaller than the 96 px template.
    let (o, r) = run_scripted(&doppler_only("template"), vec![], vec![grey], 1.0);
    assert_eq!(o, Outcome::Failure);
    assert!(logs(&r).contains("smaller than the 96 px template"), "{}", logs(&r));
    // An empty (0 x 0) Doppler frame has no flow: the tracker keeps looking
    // (Running), and nothing is written as a position.
    let empty = image(0, 0, 3, vec![]);
    let (o, r) = run_scripted(&doppler_only("doppler"), vec![empty.clone()], vec![], 0.5);
    assert_eq!(o, Outcome::TimedOut, "{}", logs(&r));
    assert_eq!(bb_value(&r, "vessel_center"), None);
    assert_eq!(bb_value(&r, "vessel_visible"), Some(Value::Bool(false)));
    // An empty B-mode frame cannot hold the template.
    let (o, r) = run_scripted(&doppler_only("template"), vec![], vec![image(0, 0, 1, vec![])], 0.5);
    assert_eq!(o, Outcome::Failure, "{}", logs(&r));
    // Odd sizes are fine when they hold the template (no fixed size assumed).
    let mut px = speckle(131, 117, 3);
    plant_vessel(&mut px, 131, 65.0, 58.0, 20.0);
    let odd = image(131, 117, 1, px);
    let dop = image(131, 117, 3, discs(131, 117, &[(65.0, 58.0, 15.0, RED)]));
    // (The template method selects the start cross-section over 0.8 s of frames.)
    let (o, r) = run_scripted(&doppler_only("template"), vec![dop], vec![odd; 12], 1.0);
    assert_eq!(o, Outcome::TimedOut, "{}", logs(&r));
    let Some(Value::ImagePoint(c)) = bb_value(&r, "vessel_center") else { panic!("no vessel_center: {}", logs(&r)) };
    assert!((c[0] - 65.0).abs() < 1.0 && (c[1] - 58.0).abs() < 1.0, "{c:?}");
}

fn truth(rig: &Rig) -> &dyn GroundTruth {
    let any: &dyn Any = rig.drivers.as_ref();
    any.downcast_ref::<SimWorld>().expect("a simulated rig")
}

const BOTH_TRACKERS: &str = r#"
procedure: both_trackers
requires: [probe]
tree:
  reactive_sequence:
    - track_vessel:
        method: doppler
        ports: { vessel_center: doppler_center, vessel_visible: doppler_visible, tracking_time: doppler_time }
    - track_vessel:
        method: template
        ports: { vessel_center: template_center, vessel_visible: template_visible, tracking_time: template_time }
    - wait: 1000 s
"#;

/// Per-leg errors of both trackers, px: (doppler mean, doppler max, template
/// mean, template max, Doppler distance to the vein minus to the artery, min).
fn track_leg(n: usize) -> (f64, f64, f64, f64, f64) {
    let mut world = SimWorld::new(presets::femoral_leg(n)).expect("preset builds");
    // The preset starts 5 mm above the skin over the artery: press 4 mm in.
    let start = world.t_base_probe_true();
    let beam = start.rotation * Vector3::z();
    // The preset leaves the artery ahead along the probe's +y (a forward scan).
    let along = start.rotation * Vector3::y();
    let pose = |k: usize| {
        Isometry3::from_parts(
            (start.translation.vector + beam * 0.009 + along * (0.0015 * k as f64)).into(),
            start.rotation,
        )
    };
    world.arm().expect("arm").move_to_pose(pose(0)).expect("reachable");
    world.step(0.5);
    let mut rig = Rig::new(Box::new(world));
    let period = 0.02;
    let mut r = Runner::new(procedure(BOTH_TRACKERS), period);
    let (mut de, mut te, mut sep) = (vec![], vec![], f64::INFINITY);
    // The Doppler tracker is Running until the first systole shows colour;
    // only then, in the reactive sequence, does the template method watch
    // the Doppler for its 0.8 s: two heartbeats are enough for both.
    for _ in 0..120 {
        if let Some(o) = r.step(&mut rig, &mut SimClock) {
            panic!("leg {n}: the tracking tree ended: {o:?} {}", logs(&r));
        }
        rig.drivers.step(period);
    }
    // 20 moves of 1.5 mm along the leg, 0.3 s each: the last Doppler frame
    // of each dwell was taken after the probe settled.
    for k in 1..=20 {
        for _ in 0..15 {
            if let Some(o) = r.step(&mut rig, &mut SimClock) {
                panic!("leg {n}: the tracking tree ended: {o:?} {}", logs(&r));
            }
            rig.drivers.step(period);
        }
        let sections = truth(&rig).vessel_sections();
        let artery = sections
            .iter()
            .find(|s| s.kind == VesselKind::Artery && s.in_image)
            .unwrap_or_else(|| panic!("leg {n}, step {k}: artery not in view: {sections:?}"));
        let vein = sections.iter().find(|s| s.kind == VesselKind::Vein).expect("vein");
        let dist = |p: [f64; 2], q: [f64; 2]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
        let Some(Value::ImagePoint(d)) = bb_value(&r, "doppler_center") else { panic!("leg {n}: no Doppler centre") };
        let Some(Value::ImagePoint(t)) = bb_value(&r, "template_center") else { panic!("leg {n}: no template centre") };
        de.push(dist(d, artery.center_px));
        te.push(dist(t, artery.center_px));
        sep = sep.min(dist(d, vein.center_px) - dist(d, artery.center_px));
        rig.drivers.arm().expect("arm").move_to_pose(pose(k)).expect("reachable");
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let max = |v: &[f64]| v.iter().cloned().fold(0.0, f64::max);
    let Some(Value::Quantity(dt)) = bb_value(&r, "doppler_time") else { panic!("no doppler_time") };
    let Some(Value::Quantity(tt)) = bb_value(&r, "template_time") else { panic!("no template_time") };
    println!(
        "femoral_leg_{n}: doppler {:.2} px mean, {:.2} max; template {:.2} px mean, {:.2} max; vein margin {:.0} px; \
         compute {:.2} / {:.2} ms per frame (unoptimised test build)",
        mean(&de),
        max(&de),
        mean(&te),
        max(&te),
        sep,
        dt.si * 1e3,
        tt.si * 1e3
    );
    (mean(&de), max(&de), mean(&te), max(&te), sep)
}

#[test]
fn both_trackers_follow_the_artery_of_every_simulated_leg() {
    let mut all = vec![];
    for n in 1..=7 {
        let (dm, dx, tm, tx, sep) = track_leg(n);
        // Following the artery, not exact: the calibrated simulator (issue 10)
        // gives the paper's methods the paper's errors, about 1 mm.
        assert!(dm < 20.0 && dx < 45.0, "leg {n}: Doppler error {dm:.2} px mean, {dx:.2} px max");
        assert!(tm < 40.0 && tx < 80.0, "leg {n}: template error {tm:.2} px mean, {tx:.2} px max");
        // The vein passes behind the artery down the leg: the margin shrinks.
        assert!(sep > 25.0, "leg {n}: the Doppler centre is on the artery, not the vein (margin {sep:.0} px)");
        all.push((dm, tm));
    }
    let n = all.len() as f64;
    let (doppler, template) = (all.iter().map(|a| a.0).sum::<f64>() / n, all.iter().map(|a| a.1).sum::<f64>() / n);
    println!("all legs: doppler {doppler:.2} px, template {template:.2} px mean error");
    // Seed 002: 10.7 px (Doppler) and 13.9 px (template); within a factor 2.
    assert!(doppler > 10.7 / 2.0 && doppler < 10.7 * 2.0, "Doppler {doppler:.2} px");
    assert!(template > 13.9 / 2.0 && template < 13.9 * 2.0, "template {template:.2} px");
}

#[test]
fn the_selection_is_centred_on_the_dark_lumen() {
    let (w, h) = (256, 256);
    let mut px = speckle(w, h, 3);
    plant_vessel(&mut px, w, 120.3, 110.6, 32.0);
    let img = GrayImage::new(w, h, &px).unwrap();
    // A flow centroid 14 px off the lumen's centre, as in diastole.
    let c = sonotree_skills::perception::template::lumen_center(&img, [130.0, 100.0], 48).expect("a lumen");
    assert!((c[0] - 120.3).abs() < 1.0 && (c[1] - 110.6).abs() < 1.0, "{c:?}");
    // In plain tissue there is no lumen to centre on.
    assert_eq!(sonotree_skills::perception::template::lumen_center(&img, [40.0, 220.0], 30), None);
}
