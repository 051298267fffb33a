//! The planning family's skills, each a thin wrapper that gathers its
//! inputs from the blackboard, runs one of this module's algorithms on a
//! worker thread (the tree keeps ticking, the guards keep watching), and
//! publishes the result:
//!
//! - `reconstruct_volume`: the sweep's images segmented (the lumen masks of
//!   `segment_vessel`'s segmentation) and stacked by pose (§II.C);
//! - `extract_centerline`: the lumen's skeleton (§II.D);
//! - `plan_catheter_path`: Algorithm 1, from an insertion point on the
//!   common trunk to the target in a branch;
//! - `register_to_model`: ICP of an intra-operative sub-scan onto the
//!   pre-operative model, then the sub-volume's inertia axes (eq. 2-7) for
//!   the probe's longitudinal alignment (§II.E).
//!
//! Seed 000 picks the insertion and target points by hand in a GUI. A YAML
//! procedure names them instead, anatomically: the insertion a distance
//! before the bifurcation on the widest arm (the common carotid), the target
//! the entrance of the stenosis beyond it (the branch narrowed most).

use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::{FileParam, Registry};
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::{PosedImage, Value, Volume};
use sonotree_engine::{Cancel, Context, Declared, Skill, Status, Worker};

use super::catheter_path::{arc_lengths, densify, plan_catheter_path, stenosis_entrance};
use super::centerline::{UnionFind, branch_paths, centerline_graph, select_branch, skeleton};
use super::reconstruction::{
    LUMEN, MaskSlice, inside_points, keep_largest_lumen, reconstruct, surface_points, voxel_centre, voxel_index,
};
use super::registration::{icp, inertia_axes_of_points};
use super::spatial::{PointGrid, auto_cell};
use super::sweep::SCAN;
use crate::Rig;
use crate::catheter::insertion::CATHETER_PATH;
use crate::perception::model::{SegmentationModel, lumen_mask};
use crate::perception::segmentation::segment_with_mask;
use crate::perception::template::GrayImage;

/// Spacing of the branches' radius profiles, m.
const PROFILE_STEP_M: f64 = 0.5e-3;

/// Entries of the planning family.
pub const VOLUME: &str = "volume";
pub const SURFACE: &str = "surface";
pub const CENTERLINE: &str = "centerline";
pub const PLANNED_PATH: &str = "planned_path";
pub const MODEL_SURFACE: &str = "model_surface";
pub const INSERTION_POSE: &str = "insertion_pose";
pub const VESSEL_AXIS: &str = "vessel_axis";
pub const VESSEL_RADIUS: &str = "vessel_radius";
pub const REGISTRATION: &str = "registration";

/// The iso-level of a lumen in a reconstructed volume (fraction of lumen).
const LEVEL: f32 = 0.5;

/// A computation off the control thread: inputs from the blackboard, a pure
/// function of them, outputs to the blackboard. Its skill's `start`, `tick`
/// and `halt` are [`start`], [`tick`] and [`halt`].
trait Job: 'static {
    type Input: Send + 'static;
    type Output: Send + 'static;
    const NAME: &'static str;
    /// The worker thread, started when the procedure is loaded ([`spawn`]).
    fn worker(&mut self) -> &mut Option<JobWorker<Self>>;
    fn gather(&self, cx: &mut Context<Rig>) -> Result<Self::Input, String>;
    fn compute(input: Self::Input) -> Result<Self::Output, String>;
    /// Write the outputs; the line to log.
    fn publish(&self, cx: &mut Context<Rig>, out: Self::Output) -> Result<String, String>;
}

type JobWorker<J> = Worker<<J as Job>::Input, Result<<J as Job>::Output, String>>;

/// Start a job's worker thread.
fn spawn<J: Job>(job: &mut J) -> Result<(), String> {
    let worker = Worker::spawn(J::NAME, 0.0, |input, _: &Cancel| J::compute(input))
        .map_err(|e| format!("cannot start the {} worker: {e}", J::NAME))?;
    *job.worker() = Some(worker);
    Ok(())
}

fn fail<J: Job>(cx: &mut Context<Rig>, why: String) -> Status {
    cx.log(format!("{}: {why}", J::NAME));
    Status::Failure
}

const NOT_STARTED: &str = "its worker was not started";

/// The job's inputs, gathered from the blackboard, handed to its worker.
fn start<J: Job>(job: &mut J, cx: &mut Context<Rig>) -> Status {
    let input = match job.gather(cx) {
        Ok(i) => i,
        Err(e) => return fail::<J>(cx, e),
    };
    let Some(worker) = job.worker().as_mut() else { return fail::<J>(cx, NOT_STARTED.into()) };
    if let Err(e) = worker.submit(cx.now, input) {
        return fail::<J>(cx, e.to_string());
    }
    tick(job, cx)
}

/// Running until the worker answers, then its outputs published.
fn tick<J: Job>(job: &mut J, cx: &mut Context<Rig>) -> Status {
    let Some(worker) = job.worker().as_mut() else { return fail::<J>(cx, NOT_STARTED.into()) };
    match worker.take(cx) {
        Ok(None) => Status::Running,
        Ok(Some(Ok(out))) => match job.publish(cx, out) {
            Ok(line) => {
                cx.log(format!("{}: {line}", J::NAME));
                Status::Success
            }
            Err(e) => fail::<J>(cx, e),
        },
        Ok(Some(Err(e))) => fail::<J>(cx, e),
        Err(e) => fail::<J>(cx, e.to_string()),
    }
}

fn halt<J: Job>(job: &mut J) {
    if let Some(worker) = job.worker() {
        worker.cancel();
    }
}

/// A job is a skill through [`start`], [`tick`] and [`halt`] (a blanket
/// impl over `Job` would break the orphan rule).
macro_rules! job_skill {
    ($($job:ty),*) => {$(
        impl Skill<Rig> for $job {
            fn start(&mut self, cx: &mut Context<Rig>) -> Status {
                start(self, cx)
            }
            fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
                tick(self, cx)
            }
            fn halt(&mut self, _cx: &mut Context<Rig>) {
                halt(self);
            }
        }
    )*};
}

job_skill!(Reconstruct, Centerline, Plan, Register);

fn points(cx: &Context<Rig>, slot: Slot, what: &str) -> Result<Arc<[Point3<f64>]>, String> {
    match cx.bb.get(slot) {
        Some(Value::Points(p)) if !p.is_empty() => Ok(p.clone()),
        Some(Value::Points(_)) => Err(format!("the {what} is empty")),
        _ => Err(format!("no {what} on the blackboard")),
    }
}

fn volume(cx: &Context<Rig>, slot: Slot) -> Result<Arc<Volume>, String> {
    match cx.bb.get(slot) {
        Some(Value::Volume(v)) => Ok(v.clone()),
        _ => Err("no reconstructed volume on the blackboard".into()),
    }
}

fn scan(cx: &Context<Rig>, slot: Slot) -> Result<Arc<[PosedImage]>, String> {
    match cx.bb.get(slot) {
        Some(Value::PosedImages(s)) if !s.is_empty() => Ok(s.clone()),
        _ => Err("no sweep images on the blackboard".into()),
    }
}

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<Reconstruct>()?;
    r.add::<Centerline>()?;
    r.add::<Plan>()?;
    r.add::<Register>()
}

/// Segment every image of a sweep and stack the lumen masks by pose into a smoothed voxel volume (seed 000 §II.C)
#[derive(Declared)]
#[skill(name = "reconstruct_volume", needs = "probe", prepare = Self::prepare)]
struct Reconstruct {
    /// Voxel size
    #[param(unit = LENGTH, default = "0.3 mm", range("0.05 mm", "2 mm"))]
    voxel: f64,
    /// Standard deviation of the 3D Gaussian
    #[param(unit = LENGTH, default = "0.4 mm", range("0 mm", "3 mm"))]
    smoothing: f64,
    /// Smallest lumen kept by the segmentation
    #[param(unit = LENGTH, default = "1.5 mm", range("0.2 mm", "20 mm"))]
    min_diameter: f64,
    /// Segment with this ONNX model (seed 000's VGG-UNet; models/carotid_unet.onnx) instead of the classical method; relative to the procedure
    #[param(file)]
    model: Option<FileParam>,
    /// The sweep's images and poses
    #[read(name = SCAN, ty = ValueType::PosedImages)]
    scan: Slot,
    /// Fraction of lumen per voxel
    #[write(name = VOLUME, ty = ValueType::Volume)]
    volume: Slot,
    /// The lumen's surface (iso-level 0.5), base frame
    #[write(name = SURFACE, ty = ValueType::Points)]
    surface: Slot,
    worker: Option<JobWorker<Self>>,
    /// The model, loaded when the procedure loads; the worker runs it.
    segmenter: Option<Arc<Mutex<SegmentationModel>>>,
}

impl Reconstruct {
    /// Load and check the model (refused at the skill's line), then start the worker.
    fn prepare(&mut self) -> Result<(), String> {
        self.segmenter = self.model.as_ref().map(SegmentationModel::load).transpose()?.map(|m| Arc::new(Mutex::new(m)));
        spawn(self)
    }
}

impl Job for Reconstruct {
    type Input = (Arc<[PosedImage]>, f64, f64, f64, Option<Arc<Mutex<SegmentationModel>>>);
    type Output = (Volume, Vec<Point3<f64>>, usize);
    const NAME: &'static str = "reconstruct_volume";

    fn worker(&mut self) -> &mut Option<JobWorker<Self>> {
        &mut self.worker
    }

    fn gather(&self, cx: &mut Context<Rig>) -> Result<Self::Input, String> {
        Ok((scan(cx, self.scan)?, self.voxel, self.smoothing, self.min_diameter, self.segmenter.clone()))
    }

    fn compute((images, voxel_m, sigma_m, min_diameter_m, model): Self::Input) -> Result<Self::Output, String> {
        let mut slices = Vec::with_capacity(images.len());
        let mut mask = Vec::new();
        let mut with_lumen = 0;
        for im in images.iter() {
            let image = &im.image;
            let gray = GrayImage::from_frame(image).map_err(|e| format!("a sweep image cannot be read: {e}"))?;
            let min_px = min_diameter_m / image.spacing_m[0];
            match &model {
                Some(m) => {
                    // The worker is the model's only user: the lock never waits.
                    let mut m = m.lock().map_err(|_| "the segmentation model's lock is poisoned")?;
                    let grid = m.output_size();
                    let p = m.probabilities(&gray)?;
                    lumen_mask(p, grid, (gray.width, gray.height), min_px, LUMEN, &mut mask);
                }
                None => {
                    segment_with_mask(&gray, min_px, Some(&mut mask));
                }
            }
            with_lumen += usize::from(mask.contains(&LUMEN));
            let slice =
                MaskSlice::new(im.t_base_image, image.width, image.height, image.spacing_m, mask.clone().into())
                    .ok_or("a sweep image has an invalid pose or size")?;
            slices.push(slice);
        }
        let v = reconstruct(&slices, voxel_m, sigma_m, 2e-3)
            .ok_or_else(|| format!("no lumen to reconstruct in {} images ({with_lumen} with a lumen)", slices.len()))?;
        let v = keep_largest_lumen(&v, LEVEL).ok_or("the reconstructed volume has no lumen")?;
        let surface = surface_points(&v, LEVEL);
        if surface.is_empty() {
            return Err("the reconstructed volume has no lumen surface".into());
        }
        Ok((v, surface, with_lumen))
    }

    fn publish(&self, cx: &mut Context<Rig>, (v, surface, with_lumen): Self::Output) -> Result<String, String> {
        let line = format!(
            "{} of the images show a lumen; volume {} x {} x {} voxels, {} surface points",
            with_lumen,
            v.dims[0],
            v.dims[1],
            v.dims[2],
            surface.len()
        );
        cx.bb.set(self.volume, Value::Volume(Arc::new(v)))?;
        cx.bb.set(self.surface, Value::Points(surface.into()))?;
        Ok(line)
    }
}

/// The skeleton of a reconstructed lumen: its centre line (seed 000 §II.D)
#[derive(Declared)]
#[skill(name = "extract_centerline", prepare = spawn::<Self>)]
struct Centerline {
    /// Radius of the contraction's neighbourhoods
    #[param(unit = LENGTH, default = "2.5 mm", range("0.3 mm", "10 mm"))]
    neighbourhood: f64,
    /// Contraction steps
    #[param(default = "12", range("1", "100"))]
    iterations: usize,
    /// Spacing of the centre line's points
    #[param(unit = LENGTH, default = "1 mm", range("0.1 mm", "5 mm"))]
    spacing: f64,
    /// The reconstructed lumen
    #[read(name = VOLUME, ty = ValueType::Volume)]
    volume: Slot,
    /// Points of the lumen's centre line, base frame
    #[write(name = CENTERLINE, ty = ValueType::Points)]
    centerline: Slot,
    worker: Option<JobWorker<Self>>,
}

impl Job for Centerline {
    type Input = (Arc<Volume>, f64, usize, f64);
    type Output = Vec<Point3<f64>>;
    const NAME: &'static str = "extract_centerline";

    fn worker(&mut self) -> &mut Option<JobWorker<Self>> {
        &mut self.worker
    }

    fn gather(&self, cx: &mut Context<Rig>) -> Result<Self::Input, String> {
        Ok((volume(cx, self.volume)?, self.neighbourhood, self.iterations, self.spacing))
    }

    fn compute((v, neighbourhood_m, iterations, spacing_m): Self::Input) -> Result<Self::Output, String> {
        let inside = inside_points(&v, LEVEL);
        if inside.len() < 10 {
            return Err(format!("the volume has only {} lumen voxels", inside.len()));
        }
        let line = skeleton(&inside, neighbourhood_m, iterations, spacing_m);
        if line.len() < 3 {
            return Err("the skeleton has fewer than 3 points".into());
        }
        Ok(line)
    }

    fn publish(&self, cx: &mut Context<Rig>, line: Self::Output) -> Result<String, String> {
        let n = line.len();
        cx.bb.set(self.centerline, Value::Points(line.into()))?;
        Ok(format!("{n} centre-line points"))
    }
}

/// Algorithm 1 of seed 000: the centre line's branches, the one through insertion and target, walked at step l
#[derive(Declared)]
#[skill(name = "plan_catheter_path", prepare = spawn::<Self>)]
struct Plan {
    /// Where the catheter enters: this far before the bifurcation, on the widest arm
    #[param(unit = LENGTH, default = "25 mm", range("2 mm", "150 mm"))]
    insertion_before_bifurcation: f64,
    /// The target: the entrance of the stenosis beyond the bifurcation (where its branch has narrowed by a quarter)
    #[param(choice("stenosis_entrance"), default = "stenosis_entrance")]
    #[allow(dead_code)] // Its one choice is what `compute` does.
    target: String,
    /// Point-to-point step l
    #[param(unit = LENGTH, default = "0.25 mm", range("0.05 mm", "5 mm"))]
    step: f64,
    /// Stop within ξ of the target
    #[param(unit = LENGTH, default = "0.5 mm", range("0.01 mm", "5 mm"))]
    xi: f64,
    /// The centre line
    #[read(name = CENTERLINE, ty = ValueType::Points)]
    centerline: Slot,
    /// The lumen's surface (for its radius along the centre line)
    #[read(name = SURFACE, ty = ValueType::Points)]
    surface: Slot,
    /// The tip's path, insertion first, model frame
    #[write(name = PLANNED_PATH, ty = ValueType::Points)]
    path: Slot,
    worker: Option<JobWorker<Self>>,
}

/// What Algorithm 1 produced, for the log.
struct Planned {
    path: Vec<Point3<f64>>,
    /// The stenosis's narrowest radius over the branch's.
    narrowing: f64,
    target_past_bifurcation_m: f64,
    narrowest_m: f64,
    branches: usize,
}

/// Skeleton pieces closer than this are one vessel tree, m (a few lumen
/// radii: the contraction thins a junction away over about that length).
const BRIDGE_M: f64 = 9e-3;

/// The skeleton with its pieces joined: the contraction leaves a gap where
/// branches meet (the junction's wide lumen pulls its points apart), so the
/// pieces (points joined within `eps_m`) are joined, closest first, by
/// points along the shortest segment between them, when it is shorter than
/// `bridge_m`.
fn bridge_gaps(points: &[Point3<f64>], eps_m: f64, bridge_m: f64) -> Vec<Point3<f64>> {
    let n = points.len();
    let mut pieces = UnionFind::new(n);
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let d = (points[a] - points[b]).norm();
            if d < eps_m {
                pieces.union(a, b);
            } else if d < bridge_m {
                pairs.push((d, a, b));
            }
        }
    }
    pairs.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut out = points.to_vec();
    for (d, a, b) in pairs {
        if !pieces.union(a, b) {
            continue;
        }
        let steps = (d / (0.5 * eps_m)).ceil() as usize;
        out.extend((1..steps).map(|k| points[a] + (points[b] - points[a]) * (k as f64 / steps as f64)));
    }
    out
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}

impl Job for Plan {
    type Input = (Arc<[Point3<f64>]>, Arc<[Point3<f64>]>, f64, f64, f64);
    type Output = Planned;
    const NAME: &'static str = "plan_catheter_path";

    fn worker(&mut self) -> &mut Option<JobWorker<Self>> {
        &mut self.worker
    }

    fn gather(&self, cx: &mut Context<Rig>) -> Result<Self::Input, String> {
        Ok((
            points(cx, self.centerline, "centre line")?,
            points(cx, self.surface, "lumen surface")?,
            self.insertion_before_bifurcation,
            self.step,
            self.xi,
        ))
    }

    fn compute((line, surface, before_m, step_m, xi_m): Self::Input) -> Result<Self::Output, String> {
        // Algorithm 1 lines 1-6: end points, bifurcation, branches. Points
        // are about one spacing apart (the median distance to the nearest
        // other); neighbours within 2.5 spacings.
        let nearest = |i: usize| {
            let others = line.iter().enumerate().filter(|&(j, _)| j != i);
            others.map(|(_, q)| (q - line[i]).norm()).fold(f64::INFINITY, f64::min)
        };
        let spacing = median((0..line.len()).map(nearest).collect()).max(1e-4);
        let line = bridge_gaps(&line, 2.5 * spacing, BRIDGE_M);
        let graph = centerline_graph(&line, 2.5 * spacing);
        let &bif = graph.bifurcations.first().ok_or_else(|| {
            format!(
                "the centre line has no bifurcation ({} of its {} points joined, {} end points)",
                graph.points.len(),
                line.len(),
                graph.end_points.len()
            )
        })?;
        let bif_point = graph.points[bif];
        let paths = branch_paths(&graph);
        // The arms: each end point's way to the bifurcation.
        let grid = PointGrid::new(&surface, auto_cell(&surface)).ok_or("the lumen surface is not usable")?;
        let radius_at = |p: &Point3<f64>| grid.nearest(p, 0.02).map_or(f64::NAN, |(_, d2)| d2.sqrt());
        let mut arms: Vec<Vec<Point3<f64>>> = Vec::new();
        for path in &paths {
            let Some(at) = path.iter().position(|p| (p - bif_point).norm() < 1e-9) else { continue };
            for arm in [path[..=at].iter().rev().copied().collect::<Vec<_>>(), path[at..].to_vec()] {
                let end = arm.last().copied();
                if arm.len() > 2 && !arms.iter().any(|a| a.last().copied() == end) {
                    arms.push(arm);
                }
            }
        }
        if arms.len() < 3 {
            return Err(format!("the centre line has {} arms at its bifurcation, not 3", arms.len()));
        }
        // The common trunk is the widest arm.
        let widths: Vec<f64> =
            arms.iter().map(|a| median(a.iter().map(radius_at).filter(|r| r.is_finite()).collect())).collect();
        let trunk = (0..arms.len()).max_by(|&a, &b| widths[a].total_cmp(&widths[b])).ok_or("no arm")?;
        let trunk_arc = arc_lengths(&arms[trunk]);
        let trunk_len = trunk_arc.last().copied().unwrap_or(0.0);
        if trunk_len < before_m {
            return Err(format!(
                "the insertion is {:.0} mm before the bifurcation but the reconstructed trunk is {:.0} mm long",
                before_m * 1e3,
                trunk_len * 1e3
            ));
        }
        let i_insert = trunk_arc.partition_point(|&s| s < before_m).min(trunk_arc.len() - 1);
        let p_insert = arms[trunk][i_insert];
        // The target: the entrance of the stenosis, on the branch narrowed
        // most (radius as the median over 1 mm of centre line).
        let mut best: Option<(f64, Point3<f64>, f64, f64)> = None;
        for (k, arm) in arms.iter().enumerate() {
            if k == trunk {
                continue;
            }
            // Measured every half millimetre: the skeleton can leave several
            // millimetres bare past the junction (bridged by one segment),
            // where a stenosis near the bulb begins.
            let arm = densify(arm, PROFILE_STEP_M);
            let arc = arc_lengths(&arm);
            let radius: Vec<f64> = (0..arm.len())
                .map(|i| {
                    median(
                        (0..arm.len())
                            .filter(|&j| (arc[j] - arc[i]).abs() <= 0.5e-3)
                            .map(|j| radius_at(&arm[j]))
                            .collect(),
                    )
                })
                .collect();
            if let Some((entrance, narrowest, narrowing)) = stenosis_entrance(&arc, &radius)
                && best.is_none_or(|(b, ..)| narrowing < b)
            {
                best = Some((narrowing, arm[entrance], arc[entrance], arc[narrowest]));
            }
        }
        let (narrowing, p_target, target_past_bifurcation_m, narrowest_m) =
            best.ok_or("no branch is long enough to hold a stenosis")?;
        // Lines 7-8: the branch through both points; 9-20: the walk.
        let b = select_branch(&paths, &p_insert, &p_target).ok_or("no branch passes insertion and target")?;
        let walk =
            plan_catheter_path(&paths[b], &p_insert, &p_target, step_m, xi_m).ok_or("Algorithm 1 found no path")?;
        Ok(Planned {
            path: walk.iter().map(|p| p.position).collect(),
            narrowing,
            target_past_bifurcation_m,
            narrowest_m,
            branches: paths.len(),
        })
    }

    fn publish(&self, cx: &mut Context<Rig>, p: Self::Output) -> Result<String, String> {
        let length: f64 = p.path.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        let line = format!(
            "{} points, {:.1} mm, over {} branches; the stenosis narrows its branch to {:.0} % at {:.1} mm past the bifurcation, its entrance (the target) at {:.1} mm",
            p.path.len(),
            length * 1e3,
            p.branches,
            p.narrowing * 100.0,
            p.narrowest_m * 1e3,
            p.target_past_bifurcation_m * 1e3
        );
        cx.bb.set(self.path, Value::Points(p.path.into()))?;
        Ok(line)
    }
}

/// Register an intra-operative sub-scan to the pre-operative model (ICP), then take the vessel's axis and radius from the sub-volume's inertia tensor (seed 000 eq. 2-7)
#[derive(Declared)]
#[skill(name = "register_to_model", prepare = spawn::<Self>)]
struct Register {
    /// ICP pairs farther apart are outliers
    #[param(unit = LENGTH, default = "3 mm", range("0.2 mm", "20 mm"))]
    max_pair_distance: f64,
    /// The sub-scan's surface this close to its first and last image is left out of ICP (more than the patient may have moved along the vessel)
    #[param(unit = LENGTH, default = "8 mm", range("0 mm", "30 mm"))]
    trim_ends: f64,
    /// Length of the path's start whose lumen gives the axis (the common trunk)
    #[param(unit = LENGTH, default = "20 mm", range("3 mm", "100 mm"))]
    axis_length: f64,
    /// The pre-operative lumen surface
    #[read(name = MODEL_SURFACE, ty = ValueType::Points)]
    model: Slot,
    /// The path planned on the model
    #[read(name = PLANNED_PATH, ty = ValueType::Points)]
    planned: Slot,
    /// The sub-scan's lumen surface
    #[read(name = SURFACE, ty = ValueType::Points)]
    surface: Slot,
    /// The sub-scan's volume
    #[read(name = VOLUME, ty = ValueType::Volume)]
    volume: Slot,
    /// The sub-scan's images (where the skin is)
    #[read(name = SCAN, ty = ValueType::PosedImages)]
    scan: Slot,
    /// The path on the patient
    #[write(name = CATHETER_PATH, ty = ValueType::Points)]
    path: Slot,
    /// The probe on the skin over the insertion point, along the vessel
    #[write(name = INSERTION_POSE, ty = ValueType::Pose)]
    insertion: Slot,
    /// The vessel's axis (eq. 6, the distinct eigenvalue's eigenvector)
    #[write(name = VESSEL_AXIS, ty = ValueType::Vector3)]
    axis: Slot,
    /// The vessel's radius (eq. 7)
    #[write(name = VESSEL_RADIUS, ty = ValueType::Quantity(Dim::LENGTH))]
    radius: Slot,
    /// The model's pose on the patient (ICP)
    #[write(name = REGISTRATION, ty = ValueType::Pose)]
    registration: Slot,
    worker: Option<JobWorker<Self>>,
}

struct RegisterInput {
    model: Arc<[Point3<f64>]>,
    planned: Arc<[Point3<f64>]>,
    surface: Arc<[Point3<f64>]>,
    volume: Arc<Volume>,
    /// Probe face and beam of each of the sub-scan's images, in sweep order.
    faces: Vec<(Point3<f64>, Vector3<f64>)>,
    max_pair_m: f64,
    trim_ends_m: f64,
    axis_length_m: f64,
}

struct Registered {
    path: Vec<Point3<f64>>,
    insertion: Isometry3<f64>,
    axis: Vector3<f64>,
    radius_m: f64,
    t_patient_model: Isometry3<f64>,
    /// How far the registration moves the path's start, m.
    moved_m: f64,
    rms_m: f64,
    inliers: f64,
    iterations: usize,
}

/// The points of a sweep's surface farther than `trim_m` inside its first
/// and last image, measured along the sweep (first face to last).
fn trim_sweep_ends(
    surface: &[Point3<f64>],
    faces: &[(Point3<f64>, Vector3<f64>)],
    trim_m: f64,
) -> Result<Vec<Point3<f64>>, String> {
    let (Some(first), Some(last)) = (faces.first(), faces.last()) else {
        return Err("the sub-scan has no images".into());
    };
    let Some(along) = (last.0 - first.0).try_normalize(1e-9) else {
        return Ok(surface.to_vec());
    };
    let length = (last.0 - first.0).norm();
    if 2.0 * trim_m >= length {
        return Err(format!(
            "the sub-scan is {:.1} mm long: trimming {:.1} mm off each end leaves nothing to register",
            length * 1e3,
            trim_m * 1e3
        ));
    }
    Ok(surface
        .iter()
        .filter(|p| {
            let s = (*p - first.0).dot(&along);
            s >= trim_m && s <= length - trim_m
        })
        .copied()
        .collect())
}

impl Job for Register {
    type Input = RegisterInput;
    type Output = Registered;
    const NAME: &'static str = "register_to_model";

    fn worker(&mut self) -> &mut Option<JobWorker<Self>> {
        &mut self.worker
    }

    fn gather(&self, cx: &mut Context<Rig>) -> Result<Self::Input, String> {
        let faces = scan(cx, self.scan)?
            .iter()
            .map(|im| (Point3::from(im.t_base_image.translation.vector), im.t_base_image.rotation * Vector3::y()))
            .collect();
        Ok(RegisterInput {
            model: points(cx, self.model, "pre-operative model surface")?,
            planned: points(cx, self.planned, "planned path")?,
            surface: points(cx, self.surface, "sub-scan surface")?,
            volume: volume(cx, self.volume)?,
            faces,
            max_pair_m: self.max_pair_distance,
            trim_ends_m: self.trim_ends,
            axis_length_m: self.axis_length,
        })
    }

    fn compute(i: Self::Input) -> Result<Self::Output, String> {
        // ICP: the sub-scan's surface onto the model's; the patient moved by
        // a few millimetres and degrees, so the identity starts it. Both
        // reconstructions end where their sweeps did, fixed to the robot, not
        // the patient: where the patient moved along the vessel the
        // sub-scan's end overhangs the model's, pairs with its rim and pulls
        // the fit back toward the identity (4.8 mm along the vessel
        // registered as 1.1 mm). Its ends are left out.
        let source = trim_sweep_ends(&i.surface, &i.faces, i.trim_ends_m)?;
        let fit = icp(&source, &i.model, Isometry3::identity(), 100, i.max_pair_m).ok_or("ICP found no fit")?;
        if fit.inlier_fraction < 0.5 {
            return Err(format!("ICP paired only {:.0} % of the sub-scan with the model", fit.inlier_fraction * 100.0));
        }
        let t_patient_model = fit.t_target_source.inverse();
        let path: Vec<Point3<f64>> = i.planned.iter().map(|p| t_patient_model * p).collect();
        // Eq. 2-7 on the sub-volume's lumen around the path's first
        // `axis_length` (the common trunk), so that the branches do not tilt the axis.
        let arc = arc_lengths(&path);
        let trunk: Vec<Point3<f64>> =
            path.iter().zip(&arc).filter(|(_, s)| **s <= i.axis_length_m).map(|(p, _)| *p).collect();
        let v = &i.volume;
        let [nx, ny, nz] = v.dims;
        let mut lumen = Vec::new();
        for k in 0..nz {
            for j in 0..ny {
                for x in 0..nx {
                    let Some(n) = voxel_index(v.dims, x, j, k) else { continue };
                    if v.data.get(n).is_some_and(|&d| d >= LEVEL) {
                        let c = voxel_centre(v, x, j, k);
                        if trunk.iter().any(|p| (p - c).norm() < 6e-3) {
                            lumen.push(c);
                        }
                    }
                }
            }
        }
        let axes = inertia_axes_of_points(&lumen).ok_or("the sub-scan's trunk has too little lumen for its axes")?;
        let forward = path[path.len().min(8) - 1] - path[0];
        let axis = if axes.axis.dot(&forward) < 0.0 { -axes.axis.into_inner() } else { axes.axis.into_inner() };
        // The probe over the insertion point, at the sub-scan's skin height, along the axis.
        let (face, beam) = i
            .faces
            .iter()
            .min_by(|a, b| (a.0 - path[0]).norm().total_cmp(&(b.0 - path[0]).norm()))
            .copied()
            .ok_or("the sub-scan has no images")?;
        let height = (face - path[0]).dot(&-beam);
        let x = (axis - beam * axis.dot(&beam)).try_normalize(1e-9).ok_or("the vessel runs along the beam")?;
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, beam.cross(&x), beam]));
        let insertion = Isometry3::from_parts(
            Translation3::from(path[0].coords - beam * height),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        let moved_m = (path[0] - i.planned[0]).norm();
        Ok(Registered {
            path,
            insertion,
            axis,
            radius_m: axes.radius_m,
            t_patient_model,
            moved_m,
            rms_m: fit.rms_m,
            inliers: fit.inlier_fraction,
            iterations: fit.iterations,
        })
    }

    fn publish(&self, cx: &mut Context<Rig>, r: Self::Output) -> Result<String, String> {
        let (moved, turned) = (r.moved_m, r.t_patient_model.rotation.angle());
        let line = format!(
            "the insertion point moved {:.1} mm, the model turned {:.1} deg (ICP rms {:.2} mm, {:.0} % paired, {} iterations); vessel radius {:.2} mm",
            moved * 1e3,
            turned.to_degrees(),
            r.rms_m * 1e3,
            r.inliers * 100.0,
            r.iterations,
            r.radius_m * 1e3
        );
        cx.bb.set(self.path, Value::Points(r.path.into()))?;
        cx.bb.set(self.insertion, Value::Pose(r.insertion))?;
        cx.bb.set(self.axis, Value::Vector3(r.axis))?;
        cx.bb.set(self.radius, Value::Quantity(Quantity::new(r.radius_m, Dim::LENGTH)))?;
        cx.bb.set(self.registration, Value::Pose(r.t_patient_model))?;
        Ok(line)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gap_at_the_junction_is_bridged_once_and_far_pieces_are_left_apart() {
        // A trunk ending 6 mm short of two branches that start side by side.
        let mut pts: Vec<Point3<f64>> = (0..20).map(|i| Point3::new(0.0, -0.006 - i as f64 * 1e-3, 0.0)).collect();
        for side in [-1.0, 1.0] {
            pts.extend((0..15).map(|i| Point3::new(side * (0.0017 + i as f64 * 0.4e-3), i as f64 * 1e-3, 0.0)));
        }
        // A stray piece 30 mm away stays alone.
        pts.push(Point3::new(0.03, 0.0, 0.0));
        let joined = bridge_gaps(&pts, 2.5e-3, BRIDGE_M);
        let added = &joined[pts.len()..];
        assert!(!added.is_empty());
        // The added points lie in the junction: between the trunk's end and
        // a branch's start, and between the branches' starts.
        assert!(added.iter().all(|p| p.y > -0.006 && p.y <= 0.0 && p.x.abs() < 0.002), "{added:?}");
        let g = centerline_graph(&joined, 2.5e-3);
        assert_eq!(g.bifurcations.len(), 1, "{} end points", g.end_points.len());
    }

    #[test]
    fn the_sweeps_ends_are_trimmed_along_the_sweep_and_a_short_sweep_is_refused() {
        // A sweep of 40 mm along +y, its faces 10 mm over a tube along it.
        let faces: Vec<(Point3<f64>, Vector3<f64>)> =
            (0..=80).map(|i| (Point3::new(0.0, i as f64 * 0.5e-3, 0.0), Vector3::z())).collect();
        let surface: Vec<Point3<f64>> = (0..400).map(|i| Point3::new(3e-3, (i as f64 + 0.5) * 0.1e-3, 10e-3)).collect();
        let kept = trim_sweep_ends(&surface, &faces, 8e-3).expect("40 mm leaves 24 mm");
        assert!(kept.iter().all(|p| (8e-3..=32e-3).contains(&p.y)));
        assert_eq!(kept.len(), 240);
        assert_eq!(trim_sweep_ends(&surface, &faces, 0.0).map(|k| k.len()), Ok(400));
        let err = trim_sweep_ends(&surface, &faces, 20e-3).expect_err("nothing left");
        assert!(err.contains("leaves nothing to register"), "{err}");
    }
}
