//! Vessel instance segmentation in B-mode (seed 003, "Vessel segmentation"):
//! the paper segments the lumen with a U-Net, then fits an ellipse to each
//! contour with OpenCV, keeping instances of at least 20 px diameter. A
//! classical segmentation stands in for the U-Net here, behind the same
//! output (issue 18 brings the learned model):
//!
//! 1. the image is averaged over [`CELL`] x [`CELL`] cells (speckle averages
//!    out, an anechoic lumen stays dark);
//! 2. the tissue level is the median cell of the coupled columns (those
//!    under a decoupled part of the face are dark from the face down; the
//!    feature is [`super::coupling`]'s);
//! 3. cells darker than [`DARK_FRACTION`] of it are lumen candidates; their
//!    4-connected groups are the instances. A lumen is dark with tissue
//!    above and below it; a shadow is dark from the face down. So a group
//!    is dropped unless most of its columns have tissue right above and
//!    below it ([`CLOSED_SHARE`]), or when it is smaller than the minimum;
//!    it is marked `cut` when it touches the image's edge (a cut lumen has
//!    no trustworthy centre, so it is never followed, but it still shows a
//!    branch coming in);
//! 4. each instance's ellipse comes from its second moments (for a filled
//!    ellipse the semi-axes are twice the square roots of the covariance's
//!    eigenvalues), like OpenCV's `fitEllipse` on the contour.

use sonotree_drivers::Frame;
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::{FileParam, Registry};
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Cancel, Context, Declared, Skill, Status, Worker};

use super::coupling::DECOUPLED_GREY;
use super::lumen::{CELL, cell_means};
use super::model::SegmentationModel;
use super::template::GrayImage;
use super::{FramePacer, VESSEL_CENTER, VESSEL_VISIBLE};
use crate::Rig;
use crate::navigation::SCANNED;
use crate::planning::reconstruction::{LUMEN, UNOBSERVED};

/// A cell is lumen below this fraction of the tissue median (the cells are
/// the lumen finder's, [`CELL`] px square).
pub const DARK_FRACTION: f64 = 0.45;
/// The mask's boundary lies where the grey crosses this fraction of the
/// tissue median: halfway between an anechoic lumen (about a tenth of the
/// tissue's grey) and the tissue, the half-maximum edge. [`DARK_FRACTION`]
/// is lower: it decides that a cell is lumen at all, and a blurred wall
/// must not join a lumen to the dark tissue beside it.
pub const EDGE_FRACTION: f64 = 0.55;
/// Share of a lumen's columns that must have tissue right above and below it.
pub const CLOSED_SHARE: f64 = 0.5;

/// One segmented vessel cross-section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VesselInstance {
    /// Ellipse centre (column, row), px.
    pub center_px: [f64; 2],
    /// Semi-axes (major, minor), px.
    pub semi_axes_px: [f64; 2],
    /// Angle of the major axis from image x, rad.
    pub angle_rad: f64,
    /// Area, px^2.
    pub area_px: f64,
    /// Area seen to be lumen, px^2: in its closed columns (tissue bounds it
    /// above and below; the shadow a region runs into is open), of the cells
    /// dark against their own column's tissue too (a dark band down a
    /// fading edge is no darker than the faded tissue beside it).
    pub lumen_area_px: f64,
    /// 1 - lumen grey / tissue grey.
    pub contrast: f64,
    /// Touches the image's edge.
    pub cut: bool,
    /// Bounding box of its cells (left, top, right, bottom), px.
    pub bounds_px: [f64; 4],
}

impl VesselInstance {
    /// Whether the point (column, row) lies in its bounding box.
    pub fn covers(&self, p: [f64; 2]) -> bool {
        let [l, t, r, b] = self.bounds_px;
        (l..=r).contains(&p[0]) && (t..=b).contains(&p[1])
    }

    /// Whether it may be the lumen `last` was on the frame before: its
    /// centre within `max_jump_px` of that one's, or (merged with a branch,
    /// its centre moved toward the branch's) a region spanning that place.
    pub fn continues(&self, last: &VesselInstance, max_jump_px: f64) -> bool {
        dist(self.center_px, last.center_px) <= max_jump_px || self.covers(last.center_px)
    }

    /// Whether its bounding box and `bounds_px` (left, top, right, bottom)
    /// overlap.
    pub fn reaches_into(&self, bounds_px: [f64; 4]) -> bool {
        let [l, t, r, b] = self.bounds_px;
        l <= bounds_px[2] && bounds_px[0] <= r && t <= bounds_px[3] && bounds_px[1] <= b
    }

    /// Diameter of the circle of the same area, px.
    pub fn diameter_px(&self) -> f64 {
        2.0 * (self.area_px / std::f64::consts::PI).sqrt()
    }
}

/// The vessel instances of a B-mode frame, largest first; none smaller than
/// `min_diameter_px` (seed 003: 20 px).
pub fn segment(image: &GrayImage, min_diameter_px: f64) -> Vec<VesselInstance> {
    segment_with_mask(image, min_diameter_px, None)
}

/// [`segment`], and the lumen mask of the instances it keeps into `mask`
/// (one byte per pixel, [`LUMEN`] in a lumen, [`UNOBSERVED`] in the columns
/// under a decoupled part of the face and in the dark regions reaching into
/// them, where nothing can be told apart): the kept cells and their neighbours
/// refined to the pixel by the cell means interpolated bilinearly against
/// [`EDGE_FRACTION`] of the tissue level, so that the boundary falls between
/// cells where the grey crosses it (seed 000 reconstructs the vessel from
/// such masks).
pub fn segment_with_mask(
    image: &GrayImage,
    min_diameter_px: f64,
    mut mask: Option<&mut Vec<u8>>,
) -> Vec<VesselInstance> {
    if let Some(m) = mask.as_deref_mut() {
        m.clear();
        m.resize(image.width * image.height, 0);
    }
    let (cw, ch) = (image.width / CELL, image.height / CELL);
    if cw < 3 || ch < 3 {
        return vec![];
    }
    let mut cells = Vec::with_capacity(cw * ch);
    cell_means(image, (0, 0), (cw, ch), &mut cells);

    // Per cell column the median over the upper half of the depth: coupled
    // above DECOUPLED_GREY.
    let column_grey: Vec<f64> = (0..cw)
        .map(|cx| {
            let mut col: Vec<f32> = (0..(ch / 2).max(1)).map(|cy| cells[cy * cw + cx]).collect();
            let mid = col.len() / 2;
            *col.select_nth_unstable_by(mid, f32::total_cmp).1 as f64
        })
        .collect();
    let coupled: Vec<bool> = column_grey.iter().map(|&g| g > DECOUPLED_GREY).collect();
    let mut tissue: Vec<f32> = (0..cw * ch).filter(|&i| coupled[i % cw]).map(|i| cells[i]).collect();
    if tissue.is_empty() {
        return vec![];
    }
    let mid = tissue.len() / 2;
    let level = *tissue.select_nth_unstable_by(mid, f32::total_cmp).1 as f64;
    if level < 4.0 {
        return vec![];
    }
    let threshold = (DARK_FRACTION * level) as f32;
    // Lumen seen as lumen: dark against its own column's tissue too. Where
    // the image fades (a lifting or attenuated edge) the tissue itself falls
    // below the threshold cell by cell, and a region runs down the edge; a
    // lumen there stays dark against the faded tissue beside it.
    let lumen_cell = |i: usize| {
        let g = column_grey[i % cw];
        coupled[i % cw] && (cells[i] as f64) < DARK_FRACTION * g
    };
    let dark = |i: usize| cells[i] < threshold;
    // Per cell column: the group's top and bottom cell rows, and whether
    // tissue closes it there.
    let mut extent: Vec<(usize, usize)> = vec![(usize::MAX, 0); cw];
    let mut closed_column = vec![false; cw];
    let mut columns: Vec<usize> = Vec::new();

    let mut seen = vec![false; cw * ch];
    let mut stack = Vec::new();
    let mut out = Vec::new();
    let mut members = Vec::new();
    let mut kept = vec![false; if mask.is_some() { cw * ch } else { 0 }];
    // Cells that show nothing: the decoupled columns, and the dark regions
    // reaching into them.
    let mut unseen: Vec<bool> = if mask.is_some() { (0..cw * ch).map(|i| !coupled[i % cw]).collect() } else { vec![] };
    for start in 0..cw * ch {
        if seen[start] || !dark(start) {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let (mut n, mut grey, mut at_edge, mut in_shadow) = (0usize, 0.0, false, false);
        let (mut bx0, mut by0, mut bx1, mut by1) = (usize::MAX, usize::MAX, 0, 0);
        columns.clear();
        members.clear();
        let (mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        while let Some(i) = stack.pop() {
            members.push(i);
            let (cx, cy) = (i % cw, i / cw);
            n += 1;
            grey += cells[i] as f64;
            let (x, y) = (cx as f64, cy as f64);
            (sx, sy, sxx, sxy, syy) = (sx + x, sy + y, sxx + x * x, sxy + x * y, syy + y * y);
            at_edge |= cx == 0 || cy == 0 || cx + 1 == cw || cy + 1 == ch;
            in_shadow |= !coupled[cx];
            (bx0, by0, bx1, by1) = (bx0.min(cx), by0.min(cy), bx1.max(cx), by1.max(cy));
            if extent[cx].0 == usize::MAX {
                columns.push(cx);
                extent[cx] = (cy, cy);
            }
            extent[cx] = (extent[cx].0.min(cy), extent[cx].1.max(cy));
            let neighbours = [
                (cx > 0).then(|| i - 1),
                (cx + 1 < cw).then(|| i + 1),
                (cy > 0).then(|| i - cw),
                (cy + 1 < ch).then(|| i + cw),
            ];
            for j in neighbours.into_iter().flatten() {
                if !seen[j] && dark(j) {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        let area_px = (n * CELL * CELL) as f64;
        let mut closed = 0usize;
        for &cx in &columns {
            let (top, bottom) = extent[cx];
            closed_column[cx] =
                top > 0 && bottom + 1 < ch && !dark((top - 1) * cw + cx) && !dark((bottom + 1) * cw + cx);
            closed += usize::from(closed_column[cx]);
            extent[cx] = (usize::MAX, 0);
        }
        let lumen_cells = members.iter().filter(|&&i| closed_column[i % cw] && lumen_cell(i)).count();
        for &cx in &columns {
            closed_column[cx] = false;
        }
        // A dark region that reaches into a decoupled column runs into the
        // shadow of a decoupled part of the face: how far a lumen in it
        // extends cannot be seen, so the mask holds none of it as observed
        // (a decoupled edge joined to the lumen beside it was reconstructed
        // as a wall of lumen 50 mm deep). It may still be an instance: the
        // vessel is there, and followers take it (dropping it lost the
        // hepatic vessel beside a lifted edge in 9 of 20 scans).
        if in_shadow && !unseen.is_empty() {
            for &i in &members {
                unseen[i] = true;
            }
        }
        if (closed as f64) < CLOSED_SHARE * columns.len() as f64
            || 2.0 * (area_px / std::f64::consts::PI).sqrt() < min_diameter_px
        {
            continue;
        }
        if !kept.is_empty() && !in_shadow {
            for &i in &members {
                kept[i] = true;
            }
        }
        let nf = n as f64;
        let (mx, my) = (sx / nf, sy / nf);
        // Covariance in cells, with each cell's own spread (1/12).
        let (vxx, vxy, vyy) = (sxx / nf - mx * mx + 1.0 / 12.0, sxy / nf - mx * my, syy / nf - my * my + 1.0 / 12.0);
        let tr = vxx + vyy;
        let disc = ((vxx - vyy).powi(2) / 4.0 + vxy * vxy).sqrt();
        let (l1, l2) = (tr / 2.0 + disc, (tr / 2.0 - disc).max(0.0));
        let cell = CELL as f64;
        let half = (cell - 1.0) / 2.0;
        out.push(VesselInstance {
            center_px: [mx * cell + half, my * cell + half],
            semi_axes_px: [2.0 * l1.sqrt() * cell, 2.0 * l2.sqrt() * cell],
            angle_rad: 0.5 * (2.0 * vxy).atan2(vxx - vyy),
            area_px,
            lumen_area_px: (lumen_cells * CELL * CELL) as f64,
            contrast: (1.0 - grey / nf / level).clamp(0.0, 1.0),
            cut: at_edge,
            bounds_px: [
                (bx0 * CELL) as f64,
                (by0 * CELL) as f64,
                ((bx1 + 1) * CELL) as f64 - 1.0,
                ((by1 + 1) * CELL) as f64 - 1.0,
            ],
        });
    }
    out.sort_by(|a, b| b.area_px.total_cmp(&a.area_px));
    if let Some(m) = mask {
        refine_mask(image.width, (cw, ch), &cells, &kept, (EDGE_FRACTION * level) as f32, m);
        for i in (0..cw * ch).filter(|&i| unseen[i]) {
            let (cx, cy) = (i % cw, i / cw);
            for py in cy * CELL..(cy + 1) * CELL {
                m[py * image.width + cx * CELL..py * image.width + (cx + 1) * CELL].fill(UNOBSERVED);
            }
        }
    }
    out
}

/// Pixels of kept cells and of their neighbours, where the bilinear
/// interpolation of the cell means (cell centres at `CELL * c + (CELL - 1) / 2`)
/// is below `threshold`.
fn refine_mask(width: usize, (cw, ch): (usize, usize), cells: &[f32], kept: &[bool], threshold: f32, mask: &mut [u8]) {
    let half = (CELL as f32 - 1.0) / 2.0;
    let near_kept = |cx: usize, cy: usize| {
        let (x0, x1, y0, y1) = (cx.saturating_sub(1), (cx + 1).min(cw - 1), cy.saturating_sub(1), (cy + 1).min(ch - 1));
        (y0..=y1).any(|y| (x0..=x1).any(|x| kept[y * cw + x]))
    };
    for cy in 0..ch {
        for cx in 0..cw {
            if !near_kept(cx, cy) {
                continue;
            }
            for py in cy * CELL..(cy + 1) * CELL {
                for px in cx * CELL..(cx + 1) * CELL {
                    let fx = ((px as f32 - half) / CELL as f32).clamp(0.0, (cw - 1) as f32);
                    let fy = ((py as f32 - half) / CELL as f32).clamp(0.0, (ch - 1) as f32);
                    let (ix, iy) = ((fx as usize).min(cw.saturating_sub(2)), (fy as usize).min(ch.saturating_sub(2)));
                    let (ax, ay) = (fx - ix as f32, fy - iy as f32);
                    let at = |x: usize, y: usize| cells[(y.min(ch - 1)) * cw + x.min(cw - 1)];
                    let top = at(ix, iy) * (1.0 - ax) + at(ix + 1, iy) * ax;
                    let bottom = at(ix, iy + 1) * (1.0 - ax) + at(ix + 1, iy + 1) * ax;
                    if top * (1.0 - ay) + bottom * ay < threshold {
                        mask[py * width + px] = LUMEN;
                    }
                }
            }
        }
    }
}

/// Blackboard entries written by `segment_vessel`.
pub const VESSEL_DIAMETER: &str = "vessel_diameter";
pub const VESSEL_INSTANCES: &str = "vessel_instances";
/// Increases with every segmented frame: a new sample for `fit_centerline`.
pub const VESSEL_FRAME: &str = "vessel_frame";
pub const BIFURCATION: &str = "bifurcation";

/// A second lumen seen within this many segmented frames still counts when
/// the followed one merges with it (a branch at the image's fading edge
/// comes and goes, and comes into view shortly before the junction).
const BRANCH_MEMORY: u32 = 8;
/// A second lumen counts as a branch from this share of the followed one's
/// lumen: the parent, cut by the image's edge as it comes into view, shows
/// part of its section beside a followed lumen stretched by a heading off
/// its line (a quarter of it on seed 003's steep branch). The slivers and
/// streaks down a fading edge show next to none
/// ([`VesselInstance::lumen_area_px`]).
const BRANCH_AREA: f64 = 0.25;
/// Segmented frames in a row (2 s at 8 Hz) a lumen must have been followed
/// before its merging counts as the bifurcation.
const FOLLOWED_FRAMES: u32 = 16;
/// A followed lumen that becomes, from one segmented frame to the next, a
/// region cut by the image's edge with this many times its lumen
/// ([`VesselInstance::lumen_area_px`]) has merged with a vessel coming in
/// from the side. From frame to frame a lumen's area varies by some 5 %, and
/// one cut by the edge shrinks; the dark band down a fading edge that joins
/// a lumen adds no lumen, or eats into it (0.84-0.95 of it, where by area
/// alone the region was 8 times the lumen), while a parent joining in the
/// fading edge added 16-49 % on seed 003's phantoms.
const MERGED_FROM_EDGE: f64 = 1.15;
/// A followed lumen has merged with the second one only when it has taken
/// in at least this share of the second one's lumen (beyond its own on the
/// frame before). Without it, a small second lumen (a quarter of the
/// followed one: [`BRANCH_AREA`]) let the followed lumen alone pass the
/// pair's 80 %: on a raw-kinematics scan its region joined a fading edge's
/// dark band (that reached the second one's place) with no lumen gained,
/// 14 mm before the branch's root, and the run succeeded there.
const MERGED_SHARE: f64 = 0.5;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<SegmentVessel>()?;
    r.add::<BifurcationReached>()
}

/// Holds once segment_vessel has seen the branch merge with the followed vessel
#[derive(Declared)]
#[skill(name = "bifurcation_reached", condition)]
struct BifurcationReached {
    /// From segment_vessel
    #[read(name = BIFURCATION, ty = ValueType::Bool)]
    seen: Slot,
}

impl Skill<Rig> for BifurcationReached {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        if matches!(cx.bb.get(self.seen), Some(Value::Bool(true))) { Status::Success } else { Status::Failure }
    }
}

/// The segmentation's thread: a frame in, the frame and its instances out.
type SegmentationThread = Worker<Frame, (Frame, Result<Vec<VesselInstance>, String>)>;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Follow {
    Nearest,
    Left,
    Right,
}

/// Segment the vessel lumens of the newest B-mode frame, fit their ellipses and follow one of them (seed 003)
///
/// Every `period`, the newest B-mode frame is segmented
/// ([`segment`]) and one instance followed: the one nearest the last centre
/// within `max_jump`, or the one under the probe when there is no last
/// centre (always, before the scan advances: `scanned` absent or 0; of the
/// lumens at least half the largest's size, the one nearest the image's
/// lateral centre); with a
/// branch in view, the left or right one if `follow` says so. The
/// bifurcation, watched for once the scan advances (`scanned` > 0) and the
/// lumen has been followed for [`FOLLOWED_FRAMES`]: a second lumen seen within the last [`BRANCH_MEMORY`]
/// segmented frames, then the two merging into one (one instance where
/// there were two, covering both places and holding most of both); or the
/// followed lumen becoming at once a region that the image's edge cuts with
/// [`MERGED_FROM_EDGE`] times its lumen (the parent seen only as it joins);
/// sizes in lumen seen as lumen ([`VesselInstance::lumen_area_px`]). The merge is what a
/// sonographer sees; the lumens' walls part them until they join, and the
/// 4 px cells of [`segment`] resolve a wall. Runs until halted; fails on frames it cannot use.
#[derive(Declared)]
#[skill(name = "segment_vessel", needs = "probe", prepare = Self::spawn)]
pub struct SegmentVessel {
    /// Segment a frame this often (seed 003's U-Net ran at 7-8 fps)
    #[param(unit = TIME, default = "125 ms", range("1 ms", "2 s"))]
    period: f64,
    /// Smaller instances are ignored (seed 003: 20 px)
    #[param(unit = PIXELS, default = "20 px", range("1 px", "500 px"))]
    min_diameter: f64,
    /// Largest move of the followed vessel between segmented frames
    #[param(unit = PIXELS, default = "80 px", range("1 px", "1000 px"))]
    max_jump: f64,
    /// With two vessels in the image (a branch): stay on the one nearest the last centre, or take the left or right one
    #[param(choice("nearest", "left", "right"), default = "nearest")]
    follow: String,
    /// Segment with this ONNX model (seed 003's U-Net; models/vessel_unet.onnx, tools/models/) instead of the classical method; relative to the procedure
    #[param(file)]
    model: Option<FileParam>,
    /// Distance advanced: the bifurcation is watched for once it is above 0
    #[read(name = SCANNED, ty = ValueType::Quantity(Dim::LENGTH), optional)]
    scanned: Slot,
    /// Centre of the followed vessel (column, row), px
    #[write(name = VESSEL_CENTER, ty = ValueType::ImagePoint)]
    center: Slot,
    /// The last segmented frame showed the followed vessel
    #[write(name = VESSEL_VISIBLE, ty = ValueType::Bool)]
    visible: Slot,
    /// Diameter of the followed vessel (the circle of its area)
    #[write(name = VESSEL_DIAMETER, ty = ValueType::Quantity(Dim::LENGTH))]
    diameter: Slot,
    /// Vessel instances in the last segmented frame (cut ones included)
    #[write(name = VESSEL_INSTANCES, ty = ValueType::Quantity(Dim::NONE))]
    instances: Slot,
    /// Segmented frames so far
    #[write(name = VESSEL_FRAME, ty = ValueType::Quantity(Dim::NONE))]
    frame: Slot,
    /// A second vessel was seen and has merged with the followed one
    #[write(name = BIFURCATION, ty = ValueType::Bool)]
    merged: Slot,
    pacer: FramePacer,
    last: Option<VesselInstance>,
    frames: u64,
    /// Segmented frames in a row in which the followed lumen was found
    /// whole, and in which it was not; whether it has been followed for
    /// [`FOLLOWED_FRAMES`] and not lost for more than [`BRANCH_MEMORY`] since.
    followed_frames: u32,
    missed_frames: u32,
    followed_long: bool,
    bifurcation: BifurcationWatch,
    /// The segmentation itself ([`segment`], pure) runs on a worker, so a
    /// real-time control loop never waits for it (issue 13); what the
    /// result means for the followed vessel is decided on the tick it lands.
    /// Started when the procedure is loaded.
    worker: Option<SegmentationThread>,
}

impl SegmentVessel {
    /// Start the segmentation's thread, for instances of `min_diameter` or more.
    fn spawn(&mut self) -> Result<(), String> {
        let min_diameter_px = self.min_diameter;
        // The model is loaded and checked here, when the procedure loads, so
        // that a wrong one is refused at its line before anything moves.
        let mut model = self.model.as_ref().map(SegmentationModel::load).transpose()?;
        let worker = Worker::spawn("segment_vessel", 0.0, move |frame: Frame, _: &Cancel| {
            let found =
                GrayImage::from_frame(&frame.image).map_err(|e| e.to_string()).and_then(|image| match &mut model {
                    Some(m) => m.segment(&image, min_diameter_px),
                    None => Ok(segment(&image, min_diameter_px)),
                });
            (frame, found)
        })
        .map_err(|e| format!("segment_vessel: cannot start its thread: {e}"))?;
        self.worker = Some(worker);
        Ok(())
    }

    fn side(&self) -> Follow {
        match self.follow.as_str() {
            "left" => Follow::Left,
            "right" => Follow::Right,
            _ => Follow::Nearest,
        }
    }

    /// The instance to follow among the whole (not cut) ones of `found`
    /// (largest first).
    fn choose(&self, found: &[VesselInstance], width_px: usize) -> Option<VesselInstance> {
        choose(found, self.side(), self.last, self.max_jump, width_px as f64 / 2.0)
    }
}

/// Watches for the branch merging into the followed vessel (the rule of
/// [`SegmentVessel`]); cut instances count here (a branch comes in from the
/// image's edge, and the merged lumen may reach it).
#[derive(Debug, Clone, Default)]
struct BifurcationWatch {
    /// Segmented frames since a second lumen was last seen (None: never).
    since_branch: Option<u32>,
    /// Lumen of the two instances when last seen apart, px^2.
    pair_area_px: f64,
    /// And of the second one alone, px^2.
    other_area_px: f64,
    /// Where the second one was then: its bounding box, px. Not its centre:
    /// a lumen at a fading edge joins the dark band down the image, and
    /// the centre of that region is the band's, not the lumen's.
    other_bounds_px: [f64; 4],
    seen: bool,
}

impl BifurcationWatch {
    /// One segmented frame: `found`, with `last` the followed lumen as it
    /// was on the frame before; only a lumen followed for a while
    /// (`followed_long`) can merge: one just found may be joining a shadow's
    /// edge. Returns whether the bifurcation is seen now.
    fn watch(&mut self, last: &VesselInstance, followed_long: bool, found: &[VesselInstance], max_jump: f64) -> bool {
        // (A whole lumen has closed columns; without any, nothing to compare.)
        if !followed_long || last.lumen_area_px <= 0.0 {
            return self.seen;
        }
        // The followed lumen: near where it was, or (merged with the branch,
        // its centre moved toward the branch's, and an ellipse fitted to the
        // union a poor outline) a region spanning that place.
        let Some(c) = found
            .iter()
            .filter(|f| f.continues(last, max_jump))
            .min_by(|a, b| dist(a.center_px, last.center_px).total_cmp(&dist(b.center_px, last.center_px)))
            .copied()
        else {
            return self.seen;
        };
        // Merged: the lumen covering the followed one's place holds most of
        // both and reaches into the second one's place too, where a second
        // lumen was seen lately; or it is a region several times its size that the
        // image's edge cuts (the parent seen only as it joins). Sizes are of
        // what is seen to be lumen (`lumen_area_px`): at a fading edge the
        // dark band down the image joins a lumen beside it, and by its area
        // alone that was a merge 15-35 mm before the branch's root.
        let recent = self.since_branch.is_some_and(|n| n < BRANCH_MEMORY);
        let grown = c.lumen_area_px - last.lumen_area_px;
        let merged = recent
            && c.lumen_area_px > 0.8 * self.pair_area_px
            && grown > MERGED_SHARE * self.other_area_px
            && c.reaches_into(self.other_bounds_px);
        let joined_from_edge = c.cut && c.lumen_area_px > MERGED_FROM_EDGE * last.lumen_area_px;
        if merged || joined_from_edge {
            self.seen = true;
        }
        // A branch: a lumen of a share of the followed one's.
        let other = found
            .iter()
            .filter(|f| f.center_px != c.center_px && f.lumen_area_px >= BRANCH_AREA * last.lumen_area_px)
            .min_by(|a, b| dist(a.center_px, c.center_px).total_cmp(&dist(b.center_px, c.center_px)));
        match other {
            Some(o) if !merged => {
                self.since_branch = Some(0);
                self.pair_area_px = c.lumen_area_px + o.lumen_area_px;
                self.other_area_px = o.lumen_area_px;
                self.other_bounds_px = o.bounds_px;
            }
            _ => self.since_branch = self.since_branch.map(|n| n.saturating_add(1)),
        }
        self.seen
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn fail(cx: &mut Context<Rig>, why: impl std::fmt::Display) -> Status {
    cx.log(format!("segment_vessel: {why}"));
    Status::Failure
}

impl Skill<Rig> for SegmentVessel {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(worker) = self.worker.as_mut() else { return fail(cx, "its thread was not started") };
        if !worker.busy() {
            match self.pacer.next(cx, self.period) {
                Ok(Some(frame)) => {
                    if let Err(e) = worker.submit(cx.now, frame) {
                        return fail(cx, e);
                    }
                }
                Ok(None) => return Status::Running,
                Err(e) => return fail(cx, e),
            }
        }
        let (frame, found) = match worker.take(cx) {
            Ok(Some((frame, Ok(found)))) => (frame, found),
            Ok(Some((_, Err(e)))) => return fail(cx, e),
            Ok(None) => return Status::Running,
            Err(e) => return fail(cx, e),
        };
        let scanning = cx.bb.get(self.scanned).and_then(Value::as_quantity).is_some_and(|q| q.si > 0.0);
        // Before the scan advances, the probe is still coming down and a
        // half-coupled face shows passing dark blobs: no prior is kept, the
        // vessel under the probe is the one (see [`choose`]).
        if !scanning {
            self.last = None;
        }
        let chosen = self.choose(&found, frame.image.width as usize);
        // A side rule may move the track onto another vessel: that one has
        // not been followed for long, whatever the one before had.
        if let (Some(c), Some(last)) = (chosen, self.last)
            && !c.continues(&last, self.max_jump)
        {
            self.followed_frames = 0;
            self.followed_long = false;
        }
        let before = self.bifurcation.seen;
        // Before the scan advances lumens join shadows' edges: nothing to
        // watch.
        if let (true, Some(last)) = (scanning, self.last) {
            self.bifurcation.watch(&last, self.followed_long, &found, self.max_jump);
        }
        if self.bifurcation.seen && !before {
            cx.log(format!(
                "segment_vessel: bifurcation: the followed lumen has merged with the second one ({:.0} px^2, {} instances)",
                self.bifurcation.pair_area_px,
                found.len()
            ));
        }
        self.frames += 1;
        let [center, visible, diameter, count, frames, bifurcation] =
            [self.center, self.visible, self.diameter, self.instances, self.frame, self.merged];
        // Every value below has the type the manifest declares: no refusal.
        if let Some(c) = chosen {
            let mean_spacing = (frame.image.spacing_m[0] * frame.image.spacing_m[1]).sqrt();
            let _ = cx.bb.set(center, Value::ImagePoint(c.center_px));
            let _ = cx.bb.set(diameter, Value::Quantity(Quantity::new(c.diameter_px() * mean_spacing, Dim::LENGTH)));
            self.last = Some(c);
        }
        // Followed long enough to merge; forgotten once lost for a while.
        if chosen.is_some() {
            self.followed_frames = self.followed_frames.saturating_add(1);
            self.missed_frames = 0;
            self.followed_long |= self.followed_frames >= FOLLOWED_FRAMES;
        } else {
            self.followed_frames = 0;
            self.missed_frames = self.missed_frames.saturating_add(1);
            if self.missed_frames > BRANCH_MEMORY {
                self.followed_long = false;
            }
        }
        let _ = cx.bb.set(visible, Value::Bool(chosen.is_some()));
        let _ = cx.bb.set(count, Value::Quantity(Quantity::new(found.len() as f64, Dim::NONE)));
        let _ = cx.bb.set(frames, Value::Quantity(Quantity::new(self.frames as f64, Dim::NONE)));
        let _ = cx.bb.set(bifurcation, Value::Bool(self.bifurcation.seen));
        Status::Running
    }

    fn halt(&mut self, _cx: &mut Context<Rig>) {
        if let Some(worker) = &mut self.worker {
            worker.cancel();
        }
    }
}

/// The vessel to follow among the whole (not cut) instances found: with
/// two in view, the one on the side `follow` names; else the one nearest
/// `last` within `max_jump_px`; with no prior, the vessel under the probe
/// (where the operator placed it): of the lumens at least
/// [`UNDER_PROBE_SHARE`] of the largest's area, the one nearest the image's
/// lateral centre `centre_x_px`. The share keeps a dark blob of a
/// half-coupled face out; a vessel of about the size of one beside it (a
/// branch running along its parent) is not the larger one by default.
fn choose(
    found: &[VesselInstance],
    follow: Follow,
    last: Option<VesselInstance>,
    max_jump_px: f64,
    centre_x_px: f64,
) -> Option<VesselInstance> {
    let whole: Vec<VesselInstance> = found.iter().filter(|f| !f.cut).copied().collect();
    // A side rule chooses between two vessels: a dark region beside the
    // followed one with next to no lumen (a fading edge's band, a shadow) is
    // not a branch, by the bifurcation watch's own rule ([`BRANCH_AREA`]).
    // Without it `right` took a region of 48 px^2 of lumen beside a lumen of
    // 6,400, and its growth at the image's edge then read as the merge.
    let largest_lumen = whole.iter().map(|f| f.lumen_area_px).fold(0.0, f64::max);
    let vessels: Vec<VesselInstance> =
        whole.iter().filter(|f| f.lumen_area_px >= BRANCH_AREA * largest_lumen).copied().collect();
    let by_x = |pick_left: bool| {
        vessels.iter().take(2).copied().min_by(|a, b| {
            let o = a.center_px[0].total_cmp(&b.center_px[0]);
            if pick_left { o } else { o.reverse() }
        })
    };
    match (follow, vessels.len() >= 2, last) {
        (Follow::Left, true, _) => by_x(true),
        (Follow::Right, true, _) => by_x(false),
        (_, _, Some(last)) => whole
            .iter()
            .copied()
            .map(|f| (dist(f.center_px, last.center_px), f))
            .filter(|(d, _)| *d <= max_jump_px)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, f)| f),
        (_, _, None) => {
            let largest = whole.iter().map(|f| f.area_px).fold(0.0, f64::max);
            whole
                .iter()
                .filter(|f| f.area_px >= UNDER_PROBE_SHARE * largest)
                .min_by(|a, b| (a.center_px[0] - centre_x_px).abs().total_cmp(&(b.center_px[0] - centre_x_px).abs()))
                .copied()
        }
    }
}

/// With no vessel followed yet, lumens of at least this share of the
/// largest's area may be the one under the probe.
const UNDER_PROBE_SHARE: f64 = 0.5;

#[cfg(test)]
mod tests {
    use super::*;

    /// Tissue speckle (60-180) with black ellipses (centre, semi-axes) and
    /// the columns from `dark_from` on decoupled (black).
    fn frame(w: usize, h: usize, ellipses: &[([f64; 2], [f64; 2])], dark_from: usize) -> Vec<u8> {
        let mut s = 0x2545_f491_4f6c_dd1du64;
        (0..w * h)
            .map(|i| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let inside =
                    ellipses.iter().any(|(c, a)| ((x - c[0]) / a[0]).powi(2) + ((y - c[1]) / a[1]).powi(2) < 1.0);
                if inside || i % w >= dark_from { (s >> 61) as u8 } else { 60 + (s >> 57) as u8 }
            })
            .collect()
    }

    #[test]
    fn ellipses_are_found_with_centre_axes_and_order() {
        let (w, h) = (512, 400);
        let px = frame(w, h, &[([200.0, 180.0], [60.0, 35.0]), ([400.0, 260.0], [20.0, 20.0])], w);
        let found = segment(&GrayImage::new(w, h, &px).unwrap(), 20.0);
        assert_eq!(found.len(), 2, "{found:?}");
        assert!(found.iter().all(|f| !f.cut));
        let big = found[0];
        assert!((big.center_px[0] - 200.0).abs() < 2.0 && (big.center_px[1] - 180.0).abs() < 2.0, "{big:?}");
        assert!((big.semi_axes_px[0] - 60.0).abs() < 6.0 && (big.semi_axes_px[1] - 35.0).abs() < 6.0, "{big:?}");
        assert!(big.angle_rad.abs() < 0.1 && big.contrast > 0.8);
        assert!((found[1].center_px[0] - 400.0).abs() < 2.0);
        // Below the minimum diameter: gone.
        assert_eq!(segment(&GrayImage::new(w, h, &px).unwrap(), 50.0).len(), 1);
    }

    #[test]
    fn decoupled_columns_and_cut_lumens_are_not_vessels() {
        let (w, h) = (512, 400);
        // Right third decoupled; one lumen inside the coupled part, one
        // merging with the shadow, one cut by the left edge.
        let px = frame(
            w,
            h,
            &[([150.0, 150.0], [40.0, 30.0]), ([330.0, 150.0], [40.0, 30.0]), ([10.0, 300.0], [40.0, 30.0])],
            340,
        );
        let found = segment(&GrayImage::new(w, h, &px).unwrap(), 20.0);
        let whole: Vec<_> = found.iter().filter(|f| !f.cut).collect();
        assert_eq!((found.len(), whole.len()), (2, 1), "the one at the shadow is gone: {found:?}");
        assert!((whole[0].center_px[0] - 150.0).abs() < 2.0);
        assert!(found.iter().any(|f| f.cut && f.center_px[0] < 40.0), "the cut one is kept, marked: {found:?}");
        // Speckle alone, or all decoupled: nothing.
        let px = frame(w, h, &[], w);
        assert!(segment(&GrayImage::new(w, h, &px).unwrap(), 20.0).is_empty());
        let px = frame(w, h, &[([150.0, 150.0], [40.0, 30.0])], 0);
        assert!(segment(&GrayImage::new(w, h, &px).unwrap(), 20.0).is_empty());
    }

    #[test]
    fn a_decoupled_edge_joined_to_a_dark_layer_and_a_lumen_is_unobserved_not_lumen() {
        let (w, h) = (512, 400);
        // The right 72 columns decoupled. A dark layer under the face (rows
        // 20-40, tissue above and below it, so its columns are closed) runs
        // into them, and so does a lumen; another lumen stands free. Before,
        // the layer's closed columns carried the whole region (layer, edge
        // and lumen) into the mask: a wall of lumen the image's depth.
        let mut px = frame(w, h, &[([150.0, 150.0], [30.0, 30.0]), ([430.0, 200.0], [30.0, 30.0])], 440);
        for y in 20..40 {
            for x in 250..440 {
                px[y * w + x] = 3;
            }
        }
        let mut mask = Vec::new();
        let found = segment_with_mask(&GrayImage::new(w, h, &px).unwrap(), 20.0, Some(&mut mask));
        assert!(found.iter().any(|f| (f.center_px[0] - 150.0).abs() < 2.0 && !f.cut), "the free lumen: {found:?}");
        let at = |x: usize, y: usize| mask[y * w + x];
        assert_eq!(at(150, 150), LUMEN);
        assert_eq!(at(480, 300), UNOBSERVED, "the decoupled edge shows nothing");
        assert_eq!(at(420, 200), UNOBSERVED, "nor the lumen it swallowed");
        assert_eq!(at(300, 30), UNOBSERVED, "nor the layer joined to it");
        assert_eq!(at(300, 300), 0, "tissue is background");
        assert!((0..h).all(|y| at(500, y) != LUMEN), "no lumen down the edge");
    }

    /// Tissue speckle (60-180) with black ellipses, dimming linearly from
    /// column `fade_from` to 30 % 200 columns on (a face lifting off there,
    /// or attenuated), where tissue cells fall below the dark threshold one
    /// by one; the top and bottom 16 rows keep their grey, which closes the
    /// dark band's columns as the rows of tissue bright under the face and
    /// at depth do in the simulator's frames.
    fn fading_frame(w: usize, h: usize, ellipses: &[([f64; 2], [f64; 2])], fade_from: usize) -> Vec<u8> {
        frame(w, h, ellipses, w)
            .into_iter()
            .enumerate()
            .map(|(i, g)| {
                let (x, y) = (i % w, i / w);
                let fading = (16..h - 16).contains(&y);
                let gain = if fading { 1.0 - 0.7 * (x.saturating_sub(fade_from) as f64 / 200.0).min(1.0) } else { 1.0 };
                (g as f64 * gain) as u8
            })
            .collect()
    }

    /// The watch, after following `followed` (found alone) for a while,
    /// then given each of `frames` in turn; whether it saw the bifurcation.
    fn watched(w: usize, h: usize, followed: &[u8], frames: &[Vec<u8>]) -> bool {
        let seg = |px: &[u8]| segment(&GrayImage::new(w, h, px).unwrap(), 20.0);
        let first = seg(followed);
        let mut last = choose(&first, Follow::Nearest, None, 80.0, 256.0).expect("the followed lumen");
        let mut watch = BifurcationWatch::default();
        for _ in 0..4 {
            assert!(!watch.watch(&last, true, &first, 80.0), "following alone is no bifurcation");
        }
        frames.iter().any(|px| {
            let found = seg(px);
            let seen = watch.watch(&last, true, &found, 80.0);
            last = choose(&found, Follow::Nearest, Some(last), 80.0, 256.0).unwrap_or(last);
            seen
        })
    }

    #[test]
    fn the_bifurcation_is_a_merge_of_lumens_not_a_fading_edge_joining_one() {
        let (w, h) = (512, 400);
        let lumen = ([300.0, 200.0], [45.0, 30.0]);
        let followed = frame(w, h, &[lumen], w);
        // The right edge fades and its dark band comes to join the lumen (by
        // area alone, a region cut by the edge of several times the lumen,
        // which was a merge): no bifurcation.
        let fading: Vec<Vec<u8>> = [320, 260, 200, 150].map(|from| fading_frame(w, h, &[lumen], from)).into();
        let at_last = segment(&GrayImage::new(w, h, &fading[3]).unwrap(), 20.0);
        let area = std::f64::consts::PI * 45.0 * 30.0;
        assert!(
            at_last.iter().any(|f| f.cut && f.covers(lumen.0) && f.area_px > 2.5 * area),
            "the band has joined the lumen: {at_last:?}"
        );
        assert!(!watched(w, h, &followed, &fading), "a fading edge is no branch");
        // A second lumen beside it, then the two joined: the bifurcation.
        let second = ([430.0, 205.0], [40.0, 30.0]);
        let apart = frame(w, h, &[lumen, second], w);
        let joined = frame(w, h, &[lumen, second, ([365.0, 202.0], [30.0, 20.0])], w);
        assert!(watched(w, h, &followed, &[apart.clone(), apart, joined]), "two lumens merged");
        // The parent seen only as it joins, from the image's edge.
        let parent = frame(w, h, &[lumen, ([440.0, 205.0], [110.0, 32.0])], w);
        assert!(watched(w, h, &followed, &[parent]), "the parent came in from the edge");
        // The second lumen first seen in a decoupled edge, joined to its
        // dark band (a region down the image's height, whose centre is the
        // band's), then the face couples and the two are seen merged: the
        // bifurcation (study run fused_2 missed it by 3 px when the merge
        // had to cover the region's centre).
        let high = ([300.0, 110.0], [45.0, 30.0]);
        let followed_high = frame(w, h, &[high], w);
        let second_high = ([430.0, 112.0], [40.0, 30.0]);
        // (The reverberation under the face and the depth's tissue keep
        // their grey, as in the simulator's frames.)
        let mut in_the_edge = frame(w, h, &[high, second_high], w);
        for y in 16..h - 16 {
            in_the_edge[y * w + 440..(y + 1) * w].fill(3);
        }
        let with_band = segment(&GrayImage::new(w, h, &in_the_edge).unwrap(), 20.0);
        assert!(
            with_band.iter().any(|f| f.cut && !f.covers([365.0, 150.0]) && f.center_px[1] > 150.0),
            "the second lumen and the band are one region, centred below the lumens: {with_band:?}"
        );
        let merged_high = frame(w, h, &[high, second_high, ([365.0, 111.0], [30.0, 20.0])], w);
        assert!(watched(w, h, &followed_high, &[in_the_edge, merged_high]), "merged after the edge coupled");
    }

    #[test]
    fn a_followed_lumen_that_joins_a_fading_band_has_not_merged_with_a_small_second_one() {
        // Raw-kinematics study run 1 with friction, 14 mm before the branch's
        // root: the parent cut by the image's left edge (a quarter of the
        // followed lumen), then the followed lumen's region joined the left
        // edge's dark band, reaching the parent's place, with no lumen gained.
        let lumen = |center_px: [f64; 2], lumen_area_px: f64, bounds_px: [f64; 4], cut: bool| VesselInstance {
            center_px,
            semi_axes_px: [60.0, 30.0],
            angle_rad: 0.0,
            area_px: lumen_area_px,
            lumen_area_px,
            contrast: 0.9,
            cut,
            bounds_px,
        };
        let followed = lumen([215.0, 228.0], 6272.0, [148.0, 196.0, 283.0, 259.0], false);
        let parent = lumen([20.0, 250.0], 1536.0, [0.0, 200.0, 43.0, 303.0], true);
        let mut watch = BifurcationWatch::default();
        assert!(!watch.watch(&followed, true, &[followed, parent], 80.0));
        let joined_band = lumen([160.0, 260.0], 6528.0, [0.0, 24.0, 323.0, 511.0], true);
        assert!(!watch.watch(&followed, true, &[joined_band], 80.0), "no lumen was gained");
        // The same region holding most of the parent's lumen too: merged.
        let merged = lumen([160.0, 250.0], 7500.0, [0.0, 190.0, 323.0, 303.0], true);
        assert!(watch.watch(&followed, true, &[merged], 80.0));
    }

    #[test]
    fn follow_picks_the_side_with_two_vessels_in_view_and_the_nearest_otherwise() {
        let (w, h) = (512, 400);
        // A larger vessel on the right, a smaller one on the left.
        let px = frame(w, h, &[([130.0, 200.0], [30.0, 28.0]), ([380.0, 210.0], [45.0, 40.0])], w);
        let found = segment(&GrayImage::new(w, h, &px).unwrap(), 20.0);
        assert_eq!(found.len(), 2, "{found:?}");
        let x = |f: Option<VesselInstance>| f.map(|f| f.center_px[0].round());
        let (left, right) = (Some(130.0), Some(380.0));
        assert_eq!(x(choose(&found, Follow::Left, None, 80.0, 256.0)), left);
        assert_eq!(x(choose(&found, Follow::Right, None, 80.0, 256.0)), right);
        // `left` wins over the prior: the branch is chosen, not the track.
        assert_eq!(x(choose(&found, Follow::Left, Some(found[0]), 80.0, 256.0)), left);
        // Nearest: the one within max_jump of where the vessel was, else none;
        // with no prior the one under the probe: the right one, as the left
        // is under half its size.
        let near_left = VesselInstance { center_px: [150.0, 190.0], ..found[0] };
        assert_eq!(x(choose(&found, Follow::Nearest, Some(near_left), 80.0, 256.0)), left);
        assert_eq!(x(choose(&found, Follow::Nearest, Some(near_left), 10.0, 256.0)), None);
        assert_eq!(x(choose(&found, Follow::Nearest, None, 80.0, 256.0)), right);
        // Two of about one size: the one nearer the image's centre, the smaller.
        let similar =
            [found[0], VesselInstance { center_px: [300.0, 200.0], area_px: 0.9 * found[0].area_px, ..found[0] }];
        assert_eq!(x(choose(&similar, Follow::Nearest, None, 80.0, 256.0)), Some(300.0));
        // One vessel in view (the right one; found[0] is the larger): a
        // side rule does not apply, the prior does.
        let one = [found[0]];
        assert_eq!(x(choose(&one, Follow::Left, Some(near_left), 80.0, 256.0)), None);
        assert_eq!(x(choose(&one, Follow::Left, None, 80.0, 256.0)), right);
        // A dark region with next to no lumen on the right of the followed
        // vessel (a fading band) is not a second vessel: the prior holds.
        let band =
            VesselInstance { center_px: [480.0, 390.0], lumen_area_px: 0.01 * found[1].lumen_area_px, ..found[1] };
        let with_band = [found[1], band];
        assert_eq!(x(choose(&with_band, Follow::Right, Some(found[1]), 80.0, 256.0)), left);
    }
}
