//! Perception (seed 002, "Vessel tracking"): find the femoral artery's centre
//! in each new frame, as a two-step method. First, candidate positions `C_v`
//! from the image: template matching by normalized cross-correlation (eq. 8,
//! [`template`]) on B-mode, or the red arterial flow of colour Doppler (HSV
//! thresholds eq. 9-11 and the cluster merging of Appendix A, [`doppler`]).
//! Second, the plausibility check against the previous position (Algorithm 1,
//! [`tracker`]).
//!
//! Skills:
//! - `track_vessel { method: doppler | template, max_jump, cluster_distance,
//!   template_size, search_radius, candidates, min_cluster_pixels }` writes
//!   `vessel_center` (image point), `vessel_visible` (yes/no) and
//!   `tracking_time` (mean compute time per frame);
//! - `vessel_visible { lost_for_at_most }`, a condition (and guard): fails once
//!   the vessel has not been seen for longer than the bound.
//!
//! The image functions in the submodules are pure (no driver, no
//! blackboard); the skills below only fetch frames and write results.

pub mod coupling;
pub mod doppler;
pub mod fused;
pub mod lumen;
pub mod model;
pub mod segmentation;
pub mod template;
pub mod tracker;

use std::time::Instant;

use sonotree_drivers::{DriverError, Frame};
use sonotree_engine::blackboard::Slot;
use sonotree_engine::event::Measurement;
use sonotree_engine::skill::Registry;
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Cancel, Context, Declared, Skill, Status, Worker};

use crate::Rig;
use doppler::{DopplerDetector, RgbImage};
use fused::{FixSource, FusedTracker, RedFlow};
use lumen::{Lumen, LumenFinder};
use template::{GrayImage, NccMatcher, Rect, ScoreMap, Template, ranked_candidates};
use tracker::VesselTracker;

/// Blackboard entries written by `track_vessel`.
pub const VESSEL_CENTER: &str = "vessel_center";
pub const VESSEL_VISIBLE: &str = "vessel_visible";
pub const TRACKING_TIME: &str = "tracking_time";
pub const TRACKING_CONFIDENCE: &str = "tracking_confidence";

/// The newest B-mode frame, at most once per `period` and only when it is
/// new: the pacing that `segment_vessel` and `coupling_quality` share.
pub(crate) struct FramePacer {
    next_s: f64,
    last_seq: Option<u64>,
}

impl Default for FramePacer {
    /// A frame is due at once.
    fn default() -> Self {
        FramePacer { next_s: f64::NEG_INFINITY, last_seq: None }
    }
}

impl FramePacer {
    /// The newest frame if it is new and `period_s` has passed since the
    /// last one. `Ok(None)` when no new frame is due, or the probe is
    /// silent (the `frames_fresh` guard's to judge); `Err` on a reading
    /// that cannot be used.
    pub(crate) fn next(&mut self, cx: &mut Context<Rig>, period_s: f64) -> Result<Option<Frame>, String> {
        if cx.now + 1e-9 < self.next_s {
            return Ok(None);
        }
        let probe = cx.world.drivers.probe().ok_or("no probe")?;
        let frame = match probe.latest_bmode() {
            Ok(f) => f,
            Err(DriverError::Silent { .. } | DriverError::NotAvailable { .. }) => return Ok(None),
            Err(e) => return Err(e.to_string()),
        };
        if self.last_seq == Some(frame.stamp.seq) {
            return Ok(None);
        }
        self.last_seq = Some(frame.stamp.seq);
        self.next_s = cx.now + period_s;
        Ok(Some(frame))
    }
}

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    segmentation::register(r)?;
    coupling::register(r)?;
    r.add::<TrackVessel>()?;
    r.add::<VesselVisible>()?;
    r.add::<TrackingConfident>()
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Method {
    Doppler,
    Template,
    Fused,
}

/// Largest dark region that counts as a vessel lumen for the template's
/// confidence, px (8 mm at 0.1 mm/px: an artery merged with its vein).
const MAX_LUMEN_RADIUS_PX: f64 = 80.0;

/// The template matcher with where, inside the template, the vessel centre lies.
struct TemplateState {
    matcher: NccMatcher,
    /// Vessel centre relative to the template's top-left corner, px.
    center_offset_px: [f64; 2],
}

/// How long the template method watches the colour Doppler before it
/// selects the start cross-section, s: most of a heart cycle (60-80 bpm), so
/// that the selection sees systole, when the flow fills the lumen.
pub const SELECTION_S: f64 = 0.8;

/// The template method's start-up: the largest red cluster seen so far.
struct Selection {
    start_s: f64,
    /// (area, centre in B-mode pixels).
    best: Option<(usize, [f64; 2])>,
    doppler_seq: Option<u64>,
}

/// Find the artery's centre in each new frame (Doppler flow or template matching) and keep it plausible
///
/// One leaf per scan that, on every tick, processes the
/// newest frame of its stream if it is new (its sequence number changed):
/// candidates by the chosen method, then Algorithm 1.
///
/// Status: Success on every tick once a vessel position is known, whether or
/// not a new frame came (the ports then still hold the newest estimate);
/// Running only until the first position is found. It never waits Running
/// between frames on purpose: in a `reactive_sequence` a Running first child
/// halts the children after it, which would stop `advance` between Doppler
/// frames (10 Hz). How long the vessel may stay unseen is the job of the
/// `vessel_visible` guard, not of a timeout here. Failure (with the reason in
/// the log) on frames it cannot use: wrong channel count, wrong size, a
/// driver error other than silence (silence is the `frames_fresh` guard's).
///
/// Template method: the paper's operator selects the artery's cross-section
/// at the start. Here the selection is made from the colour Doppler frames of
/// the start position during the first [`SELECTION_S`] (the centroid of the
/// largest red cluster seen, the same Appendix A result as the Doppler
/// method; Running meanwhile), as an operator picks the artery from what the
/// screen shows, or the image centre when the scanner has no Doppler or shows
/// no flow; the template is the `template_size` square of the B-mode frame
/// around it. `template_center: lumen` moves the selection onto the centre of
/// the dark lumen around the flow ([`template::lumen_center`]): better than
/// the paper's selection, so not its default (the calibration of issue 10
/// runs the paper's method). A `vessel_visible` guard must allow more than
/// this start-up.
///
/// Fused method ([`fused`]): the same start-up selection from colour, then
/// the dark lumen of every B-mode frame, confirmed and kept on the artery by
/// the red flow of each new colour frame.
///
/// Every processed frame also writes `tracking_confidence`, which the
/// `tracking_confident` guard watches.
///
/// The tracker state persists over halts and restarts (each scan step
/// restarts the leaf): the last position is the best prior for the next frame.
///
/// The tracking runs on a [`Worker`] thread (issue 13: a 1 kHz controller
/// must not stop while perception runs): the leaf fetches the frames and
/// hands them over, and writes the result on the tick it lands. Under the
/// simulated clock it lands on the tick of its frame, as if tracked inside
/// the tick; in real time at the first tick after the worker finished.
#[derive(Declared)]
#[skill(name = "track_vessel", needs = "probe", prepare = Self::spawn)]
pub struct TrackVessel {
    /// doppler: red flow in colour Doppler; template: the start cross-section matched in B-mode (both as seed 002 describes them); fused: the dark lumen in every B-mode frame, told apart from the vein and confirmed by the red flow
    #[param(choice("doppler", "template", "fused"), default = "doppler")]
    method: String,
    /// Largest accepted move of the vessel between frames (T_d)
    #[param(unit = PIXELS, default = "50 px", range("1 px", "500 px"))]
    max_jump: f64,
    /// Doppler: flow areas closer than this to the largest one count as one vessel (T_cl)
    #[param(unit = PIXELS, default = "50 px", range("1 px", "500 px"))]
    cluster_distance: f64,
    /// Template: side of the square cross-section matched
    #[param(unit = PIXELS, default = "96 px", range("8 px", "256 px"))]
    template_size: f64,
    /// Template: how far from the last position the template is searched
    #[param(unit = PIXELS, default = "80 px", range("1 px", "1000 px"))]
    search_radius: f64,
    /// Template: best matches handed to the tracker
    #[param(default = "5")]
    candidates: u64,
    /// Template: centre the start cross-section on the colour flow seen there (as an operator picks it from the screen, seed 002) or move it onto the dark lumen around the flow
    #[param(choice("flow", "lumen"), default = "flow")]
    template_center: String,
    /// Doppler: smaller flow clusters are ignored (flash artefacts)
    #[param(default = "40")]
    min_cluster_pixels: u64,
    /// Tracked vessel centre (column, row), px
    #[write(name = VESSEL_CENTER, ty = ValueType::ImagePoint)]
    center: Slot,
    /// The last frame showed the vessel (a candidate was accepted)
    #[write(name = VESSEL_VISIBLE, ty = ValueType::Bool)]
    visible: Slot,
    /// Confidence in the last estimate, 0-1 (doppler: 1 when a candidate was accepted; template: the contrast of the dark lumen its estimate lies in; fused: colour and lumen agreement, see perception::fused)
    #[write(name = TRACKING_CONFIDENCE, ty = ValueType::Quantity(Dim::NONE))]
    confidence: Slot,
    /// Mean compute time per processed frame (measured, for the report)
    #[write(name = TRACKING_TIME, ty = ValueType::Quantity(Dim::TIME))]
    time: Slot,
    /// The tracking thread, started when the procedure is loaded.
    worker: Option<Worker<TrackJob, Tracked>>,
    /// The method wants the newest colour frame with each B-mode frame.
    wants_colour: bool,
    position_px: Option<[f64; 2]>,
    last_seq: Option<u64>,
    frames: u64,
    total_compute_s: f64,
}

/// What the tracking thread is handed: the new frame, and for the methods
/// that read colour, the newest colour frame (or why there is none).
struct TrackJob {
    frame: Frame,
    colour: Option<Result<Frame, DriverError>>,
}

/// What it answers.
struct Tracked {
    /// (seen, confidence), `None` while still selecting the start
    /// cross-section, or why the frame could not be used.
    outcome: Result<Option<(bool, f64)>, String>,
    position_px: Option<[f64; 2]>,
    compute_s: f64,
    wants_colour: bool,
}

/// The tracking itself, owned by the worker thread: the chosen method's
/// state from frame to frame.
struct TrackerCore {
    method: Method,
    cluster_distance_px: f64,
    template_size_px: usize,
    search_radius_px: f64,
    candidates: usize,
    min_cluster_px: usize,
    /// Refine the selected centre onto the dark lumen (an improvement on the
    /// paper's selection, which takes what the screen shows).
    center_on_lumen: bool,
    tracker: VesselTracker,
    doppler: DopplerDetector,
    template: Option<TemplateState>,
    fused: Option<FusedTracker>,
    /// Dark regions around the template's estimate (its confidence).
    lumen_check: LumenFinder,
    lumens: Vec<Lumen>,
    /// The colour frame the fused method used last.
    colour_seq: Option<u64>,
    selection: Option<Selection>,
    scores: ScoreMap,
}

impl TrackVessel {
    fn kind(&self) -> Method {
        match self.method.as_str() {
            "template" => Method::Template,
            "fused" => Method::Fused,
            _ => Method::Doppler,
        }
    }

    /// The chosen method's tracker onto its thread.
    fn spawn(&mut self) -> Result<(), String> {
        let count = |n: u64| usize::try_from(n).unwrap_or(usize::MAX);
        let mut core = TrackerCore {
            method: self.kind(),
            cluster_distance_px: self.cluster_distance,
            template_size_px: self.template_size.round().max(1.0) as usize,
            search_radius_px: self.search_radius,
            candidates: count(self.candidates).max(1),
            min_cluster_px: count(self.min_cluster_pixels),
            center_on_lumen: self.template_center == "lumen",
            tracker: VesselTracker::new(self.max_jump),
            doppler: DopplerDetector::new(),
            template: None,
            fused: None,
            lumen_check: LumenFinder::new(),
            lumens: Vec::new(),
            colour_seq: None,
            selection: None,
            scores: ScoreMap::default(),
        };
        self.wants_colour = core.wants_colour();
        let worker = Worker::spawn("track_vessel", 0.0, move |job: TrackJob, _: &Cancel| {
            let t0 = Instant::now();
            let outcome = core.process(&job.frame, job.colour);
            Tracked {
                outcome,
                position_px: core.position_px(),
                compute_s: t0.elapsed().as_secs_f64(),
                wants_colour: core.wants_colour(),
            }
        })
        .map_err(|e| format!("track_vessel: cannot start its tracking thread: {e}"))?;
        self.worker = Some(worker);
        Ok(())
    }

    /// The tracking thread (`spawn` started it).
    fn worker(&mut self, cx: &mut Context<Rig>) -> Result<&mut Worker<TrackJob, Tracked>, Status> {
        match self.worker.as_mut() {
            Some(worker) => Ok(worker),
            None => {
                cx.log("track_vessel: its tracking thread was not started");
                Err(Status::Failure)
            }
        }
    }

    fn fail(&self, cx: &mut Context<Rig>, why: impl std::fmt::Display) -> Status {
        cx.log(format!("track_vessel: {why}"));
        Status::Failure
    }

    /// Status when nothing new landed.
    fn settled(&self) -> Status {
        if self.position_px.is_some() { Status::Success } else { Status::Running }
    }

    /// Hand the newest frame to the worker when it is new and the worker idle.
    fn hand_over(&mut self, cx: &mut Context<Rig>) -> Result<(), Status> {
        if self.worker(cx)?.busy() {
            return Ok(());
        }
        let Some(probe) = cx.world.drivers.probe() else { return Err(self.fail(cx, "the rig has no probe")) };
        let frame = match self.kind() {
            Method::Doppler => probe.latest_doppler(),
            Method::Template | Method::Fused => probe.latest_bmode(),
        };
        let frame = match frame {
            Ok(f) => f,
            Err(DriverError::Silent { .. }) => return Ok(()),
            Err(e) => return Err(self.fail(cx, e)),
        };
        if self.last_seq == Some(frame.stamp.seq) {
            return Ok(());
        }
        self.last_seq = Some(frame.stamp.seq);
        let colour = self.wants_colour.then(|| probe.latest_doppler());
        if let Err(e) = self.worker(cx)?.submit(cx.now, TrackJob { frame, colour }) {
            return Err(self.fail(cx, e));
        }
        Ok(())
    }

    fn write(&self, cx: &mut Context<Rig>, visible: bool, confidence: f64) -> Result<(), String> {
        if let Some(p) = self.position_px {
            cx.bb.set(self.center, Value::ImagePoint(p))?;
        }
        cx.bb.set(self.visible, Value::Bool(visible))?;
        cx.bb.set(self.confidence, Value::Quantity(Quantity::plain(confidence)))?;
        let mean_s = self.total_compute_s / self.frames.max(1) as f64;
        cx.bb.set(self.time, Value::Quantity(Quantity::new(mean_s, Dim::TIME)))
    }
}

impl TrackerCore {
    /// The current estimate of whichever method runs.
    fn position_px(&self) -> Option<[f64; 2]> {
        match &self.fused {
            Some(f) => f.position_px(),
            None => self.tracker.position_px(),
        }
    }

    /// Colour is read by the fused method on every frame, and by the
    /// template method while it selects its start cross-section.
    fn wants_colour(&self) -> bool {
        match self.method {
            Method::Doppler => false,
            Method::Template => self.template.is_none(),
            Method::Fused => true,
        }
    }

    /// One new frame: candidates by the method, then Algorithm 1.
    fn process(
        &mut self,
        frame: &Frame,
        colour: Option<Result<Frame, DriverError>>,
    ) -> Result<Option<(bool, f64)>, String> {
        match self.method {
            Method::Doppler => self.doppler_candidates(frame).map(|c| {
                // Algorithm 1 has no confidence of its own: a candidate accepted is all it knows.
                let u = self.tracker.update(c);
                Some((u.accepted, if u.accepted { 1.0 } else { 0.0 }))
            }),
            Method::Template => self.template_candidates(frame, colour).map(|c| {
                c.map(|c| {
                    let u = self.tracker.update(c);
                    (u.accepted, if u.accepted { self.lumen_evidence(frame) } else { 0.0 })
                })
            }),
            Method::Fused => self.fused_step(frame, colour),
        }
    }

    /// Candidates `C_v` (vessel centres, px) of a colour Doppler frame.
    fn doppler_candidates(&mut self, frame: &Frame) -> Result<Vec<[f64; 2]>, String> {
        let rgb = RgbImage::from_frame(&frame.image).map_err(|e| format!("Doppler frame: {e}"))?;
        let clusters = self
            .doppler
            .candidates(&rgb, self.cluster_distance_px, self.min_cluster_px)
            .map_err(|e| format!("Doppler frame: {e}"))?;
        Ok(clusters.iter().map(|c| c.centroid_px).collect())
    }

    /// One step of the start cross-section's selection (see the type's
    /// doc): looks at the newest colour frame and keeps the largest red
    /// cluster seen, scaled to the B-mode size. Returns the selected centre
    /// once [`SELECTION_S`] of B-mode frames have passed (or at once when
    /// the scanner has no Doppler), else `None`.
    fn select_cross_section(
        &mut self,
        colour: Option<&Result<Frame, DriverError>>,
        frame: &Frame,
        width: usize,
        height: usize,
    ) -> Option<[f64; 2]> {
        let centre = [width as f64 / 2.0, height as f64 / 2.0];
        let sel = self.selection.get_or_insert(Selection { start_s: frame.stamp.t_s, best: None, doppler_seq: None });
        let elapsed = frame.stamp.t_s - sel.start_s;
        let Some(colour) = colour else { return Some(centre) };
        match colour {
            Ok(d) if self.selection.as_ref().is_some_and(|s| s.doppler_seq != Some(d.stamp.seq)) => {
                let (dw, dh) = (d.image.width as f64, d.image.height as f64);
                let largest = RgbImage::from_frame(&d.image)
                    .ok()
                    .and_then(|rgb| self.doppler.candidates(&rgb, self.cluster_distance_px, self.min_cluster_px).ok())
                    .and_then(|c| c.first().copied());
                if let Some(sel) = self.selection.as_mut() {
                    sel.doppler_seq = Some(d.stamp.seq);
                    if let Some(c) = largest
                        && dw > 0.0
                        && dh > 0.0
                        && sel.best.is_none_or(|(a, _)| c.area > a)
                    {
                        sel.best = Some((
                            c.area,
                            [c.centroid_px[0] * width as f64 / dw, c.centroid_px[1] * height as f64 / dh],
                        ));
                    }
                }
            }
            Ok(_) | Err(DriverError::Silent { .. }) => {}
            // No colour Doppler on this scanner: the image centre.
            Err(_) => return Some(self.selection.as_ref().and_then(|s| s.best).map_or(centre, |b| b.1)),
        }
        let best = self.selection.as_ref().and_then(|s| s.best);
        (elapsed >= SELECTION_S).then(|| best.map_or(centre, |b| b.1))
    }

    /// Candidates `C_v` (vessel centres, px) of a B-mode frame by eq. 8,
    /// within `search_radius` of the last position; selects the start
    /// cross-section and cuts the template first (`None` while selecting).
    fn template_candidates(
        &mut self,
        frame: &Frame,
        colour: Option<Result<Frame, DriverError>>,
    ) -> Result<Option<Vec<[f64; 2]>>, String> {
        let gray = GrayImage::from_frame(&frame.image).map_err(|e| format!("B-mode frame: {e}"))?;
        let (w, h) = (gray.width, gray.height);
        if self.template.is_none() {
            let s = self.template_size_px;
            if s > w || s > h {
                return Err(format!("the {w}x{h} px frame is smaller than the {s} px template"));
            }
            let Some(flow) = self.select_cross_section(colour.as_ref(), frame, w, h) else { return Ok(None) };
            // The flow's centroid lies in the lumen but, with fragmented
            // flow, off its centre; `template_center: lumen` moves the
            // selection onto the dark lumen around it.
            let seed =
                if self.center_on_lumen { template::lumen_center(&gray, flow, s / 2).unwrap_or(flow) } else { flow };
            let rect = Rect::centered(seed, (s, s), (w, h))
                .ok_or_else(|| format!("the {w}x{h} px frame is smaller than the {s} px template"))?;
            let t = Template::cut(&gray, rect).map_err(|e| format!("cannot select the cross-section: {e}"))?;
            self.tracker = VesselTracker::starting_at(self.tracker.max_jump_px(), seed);
            self.template = Some(TemplateState {
                matcher: NccMatcher::new(t),
                center_offset_px: [seed[0] - rect.x as f64, seed[1] - rect.y as f64],
            });
        }
        let last = self.tracker.position_px().unwrap_or([w as f64 / 2.0, h as f64 / 2.0]);
        let Some(ts) = self.template.as_mut() else { return Ok(None) };
        let (tw, th) = (ts.matcher.template().width, ts.matcher.template().height);
        let off = ts.center_offset_px;
        let region = Rect::search_window(last, self.search_radius_px, (tw, th), off, (w, h))
            .ok_or_else(|| format!("the {w}x{h} px frame is smaller than the {tw}x{th} px template"))?;
        ts.matcher.match_region(&gray, region, &mut self.scores).map_err(|e| format!("B-mode frame: {e}"))?;
        let min_sep = tw.min(th) as f64 / 4.0;
        let candidates = ranked_candidates(&self.scores, self.candidates, min_sep)
            .iter()
            .map(|c| [c.position_px[0] + off[0], c.position_px[1] + off[1]])
            .collect();
        Ok(Some(candidates))
    }

    /// The template method's confidence: whether its estimate lies in a
    /// dark lumen of the B-mode frame (the lumen's contrast), else 0. The
    /// NCC peak's own sharpness (peak-to-sidelobe ratio) was measured and
    /// rejected: on the artery its median was 3.5-4.2, slid into tissue
    /// 2.2-2.9, and a template cut from tissue at the start (no flow to
    /// select from) matches tissue as sharply as an artery.
    fn lumen_evidence(&mut self, frame: &Frame) -> f64 {
        let (Some(at), Ok(gray)) = (self.tracker.position_px(), GrayImage::from_frame(&frame.image)) else {
            return 0.0;
        };
        self.lumen_check.find_around(&gray, at, 120.0, &mut self.lumens);
        // A region wider than an artery and its vein together is the
        // femur's shadow or a coupling loss at the image edge.
        match self.lumen_check.region_at(at).map(|i| self.lumens[i]) {
            Some(l) if l.radius_px <= MAX_LUMEN_RADIUS_PX => l.contrast,
            _ => 0.0,
        }
    }

    /// The red clusters of the newest colour frame, in B-mode pixels, when
    /// it is one the fused method has not used yet.
    fn new_red_flow(&mut self, colour: Option<Frame>, width: usize, height: usize) -> Option<Vec<RedFlow>> {
        let colour = colour?;
        if self.colour_seq == Some(colour.stamp.seq) || colour.image.width == 0 || colour.image.height == 0 {
            return None;
        }
        self.colour_seq = Some(colour.stamp.seq);
        let rgb = RgbImage::from_frame(&colour.image).ok()?;
        let clusters = self.doppler.candidates(&rgb, self.cluster_distance_px, self.min_cluster_px).ok()?;
        let (sx, sy) = (width as f64 / colour.image.width as f64, height as f64 / colour.image.height as f64);
        Some(
            clusters
                .iter()
                .map(|c| RedFlow {
                    center_px: [c.centroid_px[0] * sx, c.centroid_px[1] * sy],
                    area_px: c.area as f64 * sx * sy,
                })
                .collect(),
        )
    }

    /// One B-mode frame of the fused method: the start-up selection first
    /// (`None` meanwhile), then a fused update: (seen, confidence).
    fn fused_step(
        &mut self,
        frame: &Frame,
        colour: Option<Result<Frame, DriverError>>,
    ) -> Result<Option<(bool, f64)>, String> {
        let gray = GrayImage::from_frame(&frame.image).map_err(|e| format!("B-mode frame: {e}"))?;
        let (w, h) = (gray.width, gray.height);
        if self.fused.is_none() {
            let Some(start) = self.select_cross_section(colour.as_ref(), frame, w, h) else { return Ok(None) };
            let seen_flow = self.selection.as_ref().is_some_and(|s| s.best.is_some());
            let confirmed = if seen_flow { frame.stamp.t_s } else { f64::NEG_INFINITY };
            self.fused = Some(FusedTracker::start(&gray, self.tracker.max_jump_px(), start, confirmed));
        }
        let red = self.new_red_flow(colour.and_then(Result::ok), w, h);
        let Some(f) = self.fused.as_mut() else { return Ok(None) };
        let u = f.update(&gray, red.as_deref(), frame.stamp.t_s);
        Ok(Some((u.source != FixSource::Held, u.confidence)))
    }
}

impl Skill<Rig> for TrackVessel {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        if let Err(status) = self.hand_over(cx) {
            return status;
        }
        let taken = match self.worker(cx) {
            Ok(worker) => worker.take(cx),
            Err(status) => return status,
        };
        let tracked = match taken {
            Ok(Some(t)) => t,
            Ok(None) => return self.settled(),
            Err(e) => return self.fail(cx, e),
        };
        self.wants_colour = tracked.wants_colour;
        let (seen, confidence) = match tracked.outcome {
            Ok(Some(r)) => r,
            // Still selecting the start cross-section.
            Ok(None) => return Status::Running,
            Err(why) => return self.fail(cx, why),
        };
        self.position_px = tracked.position_px;
        self.total_compute_s += tracked.compute_s;
        self.frames += 1;
        if let Err(why) = self.write(cx, seen, confidence) {
            return self.fail(cx, why);
        }
        self.settled()
    }

    /// A frame in flight when the leaf is halted is dropped (its work may
    /// have moved the tracker on; the next frame's result carries that).
    fn halt(&mut self, _cx: &mut Context<Rig>) {
        if let Some(worker) = &mut self.worker {
            worker.cancel();
        }
    }
}

/// How long a condition's evidence has been missing, against a bound: the
/// time since it last held (counted from the first tick when it never did).
/// The loss guards `vessel_visible` and `tracking_confident` share it.
struct MissingFor {
    last_held_s: f64,
    missing_s: f64,
}

impl Default for MissingFor {
    /// Never held yet.
    fn default() -> Self {
        MissingFor { last_held_s: f64::NAN, missing_s: 0.0 }
    }
}

impl MissingFor {
    fn tick(&mut self, now: f64, holds: bool, bound_s: f64) -> Status {
        if self.last_held_s.is_nan() || holds {
            self.last_held_s = now;
        }
        self.missing_s = now - self.last_held_s;
        if self.missing_s <= bound_s { Status::Success } else { Status::Failure }
    }

    fn measurement(&self, bound_s: f64) -> Option<Measurement> {
        Some(Measurement {
            measured: Quantity::new(self.missing_s, Dim::TIME),
            limit: Quantity::new(bound_s, Dim::TIME),
        })
    }
}

/// Holds while the tracked vessel was seen within the last `lost_for_at_most`
///
/// The guard "vessel lost for longer than a bound". Reads
/// `vessel_visible`; measured is the time since it was last true.
#[derive(Declared)]
#[skill(name = "vessel_visible", condition, measures = "vessel unseen for")]
pub struct VesselVisible {
    /// Longest time the vessel may go unseen
    #[param(unit = TIME, default = "1 s", range("0 s", "60 s"))]
    lost_for_at_most: f64,
    /// Written by track_vessel
    #[read(name = VESSEL_VISIBLE, ty = ValueType::Bool)]
    slot: Slot,
    lost: MissingFor,
}

impl Skill<Rig> for VesselVisible {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let seen = matches!(cx.bb.get(self.slot), Some(Value::Bool(true)));
        self.lost.tick(cx.now, seen, self.lost_for_at_most)
    }

    fn measurement(&self) -> Option<Measurement> {
        self.lost.measurement(self.lost_for_at_most)
    }
}

/// Holds while the tracker had a fix of at least `min` confidence within the last `for_at_most`
///
/// The guard "no confident fix for longer than a bound" (issue 11): a
/// track that slid off the artery, onto tissue or the vein, loses its
/// confidence before it loses its candidates. Measured is the time since
/// the last fix of at least `min`.
#[derive(Declared)]
#[skill(name = "tracking_confident", condition, measures = "no confident fix for")]
pub struct TrackingConfident {
    /// Lowest confidence that counts as a fix
    #[param(unit = NONE, default = "0.5", range("0", "1"))]
    min: f64,
    /// Longest time without a confident fix
    #[param(unit = TIME, default = "2 s", range("0 s", "60 s"))]
    for_at_most: f64,
    /// Written by track_vessel
    #[read(name = TRACKING_CONFIDENCE, ty = ValueType::Quantity(Dim::NONE))]
    slot: Slot,
    unsure: MissingFor,
}

impl Skill<Rig> for TrackingConfident {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let confident = cx.bb.get(self.slot).and_then(Value::as_quantity).is_some_and(|q| q.si >= self.min);
        self.unsure.tick(cx.now, confident, self.for_at_most)
    }

    fn measurement(&self) -> Option<Measurement> {
        self.unsure.measurement(self.for_at_most)
    }
}
