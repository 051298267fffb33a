//! Tumour segmentation in B-mode (seed 004 §III.F). The paper segments the
//! hypoechoic PAM bead with a U-Net; `segment_tumor: { model: FILE }` runs
//! such a network ([`section_of_probabilities`], issue 18), and by default a
//! classical segmentation stands in for it, behind the same output:
//!
//! 1. the image is averaged over the lumen finder's [`CELL`] x [`CELL`]
//!    cells and then over a [`SMOOTH`]-cell box: a tumour is darker tissue,
//!    not an anechoic lumen, so its speckle must be averaged further before
//!    it stands out;
//! 2. the tissue level is, row band by row band, the upper quantile
//!    ([`TISSUE_QUANTILE`]) of the coupled columns' cells (the attenuation dims deeper rows; a column under a
//!    decoupled part of the face is dark from the face down and is left out),
//!    scaled column by column by that column's gain, its quantile against
//!    the typical column's (a partly coupled face fades towards its
//!    decoupled side);
//! 3. cells darker than `dark_fraction` of their band's level are tumour
//!    candidates; their 4-connected groups are the candidates. A group that
//!    reaches the face is a shadow and is dropped. A group that lies mostly
//!    beside a decoupled column is the coupling's fading edge and is dropped
//!    too; a tumour that only reaches that edge is kept, without boundary
//!    points there. The largest remaining group of at least the minimum
//!    size that stays clear of the image's sides is the tumour; without one,
//!    the largest that reaches a side is returned as `cut`: a tumour the
//!    probe passes beside, whose centre says where to move but whose
//!    boundary is not the tumour's (crossing the two-lobed study phantom,
//!    one seed 004 did not scan, a centimetre aside, the probe saw it only
//!    so, and passed it by);
//! 4. its boundary is where the smoothed grey crosses the threshold,
//!    interpolated between each boundary cell and its outside neighbour (a
//!    box filter's output crosses the half-way level at a step edge, so the
//!    boundary is not biased in or out); where the tumour leaves the image
//!    there is no boundary.

use super::super::perception::coupling::DECOUPLED_GREY;
use super::super::perception::lumen::{CELL, cell_means, neighbours4};
use super::super::perception::model::{SegmentationModel, kept_groups};
use super::super::perception::template::GrayImage;

/// Half-width of the smoothing box, cells (5 x 5 cells: 2 mm at 0.1 mm/px).
const SMOOTH: usize = 2;
/// Half-height of the row band whose upper quantile is the tissue level, cells.
const BAND: usize = 10;
/// The tissue level of a band or a column is this quantile of its smoothed
/// cells, not their median: a 20 mm tumour fills two thirds of a 30 mm
/// image's width over its middle rows and half its columns' depth, where a
/// median is dragged towards the tumour's own grey. (Smoothed cells spread
/// little, so the quantile stays near the tissue's mean.)
const TISSUE_QUANTILE: f64 = 0.7;
/// A group with more than this share of its cells within [`EDGE_CELLS`] of
/// a decoupled column is the coupling's fading edge, not a tumour.
const EDGE_SHARE: f64 = 0.3;
const EDGE_CELLS: usize = 3;

/// One tumour cross-section in an image.
#[derive(Debug, Clone, PartialEq)]
pub struct TumorSection {
    /// Centre of its cells (column, row), px.
    pub center_px: [f64; 2],
    /// Boundary points (column, row), px.
    pub boundary_px: Vec<[f64; 2]>,
    /// Area, px^2.
    pub area_px: f64,
    /// It reaches the image's side: only part of it is in view.
    pub cut: bool,
    /// The cells it was found in, for painting its mask ([`Self::paint`]).
    pub cells: Cells,
}

/// Cells of a grid over the frame: `grid` (columns, rows) of `cell_px`
/// (width, height) each, and the indices (row-major) of the members.
#[derive(Debug, Clone, PartialEq)]
pub struct Cells {
    pub grid: (usize, usize),
    pub cell_px: [f64; 2],
    pub members: Vec<usize>,
}

impl Cells {
    /// Centre of cell `i` (column, row), px.
    fn centre(&self, i: usize) -> [f64; 2] {
        let [cw, ch] = self.cell_px;
        [((i % self.grid.0) as f64 + 0.5) * cw, ((i / self.grid.0) as f64 + 0.5) * ch]
    }

    /// The section these cells are, with its boundary: centred on the
    /// mean of their centres, their area.
    fn section(self, boundary_px: Vec<[f64; 2]>, cut: bool) -> TumorSection {
        let n = self.members.len() as f64;
        let center_px = self.members.iter().fold([0.0, 0.0], |acc, &i| {
            let c = self.centre(i);
            [acc[0] + c[0] / n, acc[1] + c[1] / n]
        });
        let area_px = n * self.cell_px[0] * self.cell_px[1];
        TumorSection { center_px, boundary_px, area_px, cut, cells: self }
    }
}

/// The point a share `s` of the way from `a` to `b`.
fn between(a: [f64; 2], b: [f64; 2], s: f64) -> [f64; 2] {
    [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])]
}

impl TumorSection {
    /// Diameter of the circle of the same area, px.
    pub fn diameter_px(&self) -> f64 {
        2.0 * (self.area_px / std::f64::consts::PI).sqrt()
    }

    /// Its mask over a `width` x `height` frame (one byte per pixel,
    /// `value` in the tumour, 0 elsewhere): each pixel takes its cell's.
    pub fn paint(&self, width: usize, height: usize, value: u8, mask: &mut Vec<u8>) {
        mask.clear();
        mask.resize(width * height, 0);
        let Cells { grid: (gw, _), cell_px: [cw, ch], members } = &self.cells;
        for &c in members {
            let (x0, y0) = (((c % gw) as f64 * cw) as usize, ((c / gw) as f64 * ch) as usize);
            let (x1, y1) = ((((c % gw) + 1) as f64 * cw) as usize, (((c / gw) + 1) as f64 * ch) as usize);
            for y in y0..y1.min(height) {
                mask[y * width + x0.min(width)..y * width + x1.min(width)].fill(value);
            }
        }
    }
}

/// The tumour in a B-mode frame, if one of at least `min_diameter_px`
/// (equivalent circle) is darker than `dark_fraction` of the tissue around it.
pub fn segment_tumor(image: &GrayImage, min_diameter_px: f64, dark_fraction: f64) -> Option<TumorSection> {
    let (cw, ch) = (image.width / CELL, image.height / CELL);
    if cw < 2 * SMOOTH + 3 || ch < 2 * SMOOTH + 3 {
        return None;
    }
    let mut raw = Vec::with_capacity(cw * ch);
    cell_means(image, (0, 0), (cw, ch), &mut raw);
    let smooth = box_filter(&raw, cw, ch, SMOOTH);

    let coupled: Vec<bool> = (0..cw)
        .map(|cx| {
            let col: Vec<f32> = (0..(ch / 2).max(1)).map(|cy| raw[cy * cw + cx]).collect();
            median(col).is_some_and(|m| m as f64 > DECOUPLED_GREY)
        })
        .collect();
    let levels: Vec<f32> = (0..ch)
        .map(|cy| {
            let rows = cy.saturating_sub(BAND)..(cy + BAND + 1).min(ch);
            let band: Vec<f32> = rows
                .flat_map(|r| (0..cw).filter(|&c| coupled[c]).map(move |c| (r, c)))
                .map(|(r, c)| smooth[r * cw + c])
                .collect();
            quantile(band, TISSUE_QUANTILE).unwrap_or(0.0)
        })
        .collect();
    // A partly coupled face fades towards its decoupled side column by
    // column: each column's gain is its tissue quantile over the whole depth
    // (a tumour fills only part of it) against the coupled columns' median
    // of those, averaged over the smoothing box's width like the cells it scales.
    let column_levels: Vec<f32> = (0..cw)
        .map(|c| quantile((0..ch).map(|r| smooth[r * cw + c]).collect(), TISSUE_QUANTILE).unwrap_or(0.0))
        .collect();
    let typical = median((0..cw).filter(|&c| coupled[c]).map(|c| column_levels[c]).collect()).unwrap_or(0.0);
    let gain_raw: Vec<f64> =
        column_levels.iter().map(|&m| if typical > 0.0 { (m / typical).clamp(0.2, 1.5) as f64 } else { 1.0 }).collect();
    let gain: Vec<f64> = (0..cw)
        .map(|c| {
            let (a, b) = (c.saturating_sub(SMOOTH), (c + SMOOTH + 1).min(cw));
            gain_raw[a..b].iter().sum::<f64>() / (b - a) as f64
        })
        .collect();
    let threshold = |i: usize| (dark_fraction * levels[i / cw] as f64 * gain[i % cw]) as f32;
    let dark = |i: usize| coupled[i % cw] && levels[i / cw] as f64 > DECOUPLED_GREY && smooth[i] < threshold(i);

    // Columns within EDGE_CELLS of a decoupled one: the coupling's fading edge.
    let near_decoupled: Vec<bool> =
        (0..cw).map(|c| (c.saturating_sub(EDGE_CELLS)..(c + EDGE_CELLS + 1).min(cw)).any(|k| !coupled[k])).collect();
    let min_cells = std::f64::consts::PI * (min_diameter_px / 2.0).powi(2) / (CELL * CELL) as f64;
    let mut seen = vec![false; cw * ch];
    // The largest whole group, and the largest that reaches a side.
    let mut best: Option<Vec<usize>> = None;
    let mut best_cut: Option<Vec<usize>> = None;
    let mut stack = Vec::new();
    for start in 0..cw * ch {
        if seen[start] || !dark(start) {
            continue;
        }
        let mut members = Vec::new();
        let (mut touches_face, mut touches_side) = (false, false);
        let mut beside_decoupled = 0;
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            members.push(i);
            let (x, y) = (i % cw, i / cw);
            touches_face |= y <= SMOOTH;
            touches_side |= x <= SMOOTH || x + SMOOTH + 1 >= cw;
            beside_decoupled += usize::from(near_decoupled[x]);
            for n in neighbours4(i, cw, ch) {
                if !seen[n] && dark(n) {
                    seen[n] = true;
                    stack.push(n);
                }
            }
        }
        let fading_edge = beside_decoupled as f64 > EDGE_SHARE * members.len() as f64;
        if touches_face || fading_edge || (members.len() as f64) < min_cells {
            continue;
        }
        let slot = if touches_side { &mut best_cut } else { &mut best };
        if slot.as_ref().is_none_or(|b| members.len() > b.len()) {
            *slot = Some(members);
        }
    }
    let cut = best.is_none();
    let members = best.or(best_cut)?;
    let mut inside = vec![false; cw * ch];
    for &i in &members {
        inside[i] = true;
    }
    let cells = Cells { grid: (cw, ch), cell_px: [CELL as f64; 2], members };
    let mut boundary_px = Vec::new();
    for &i in &cells.members {
        for n in neighbours4(i, cw, ch) {
            // Against a decoupled column the boundary is the coupling's, not the tumour's.
            if inside[n] || near_decoupled[n % cw] {
                continue;
            }
            let (v_in, v_out, thr) = (smooth[i] as f64, smooth[n] as f64, threshold(i) as f64);
            let s = if v_out > v_in { ((thr - v_in) / (v_out - v_in)).clamp(0.0, 1.0) } else { 0.5 };
            boundary_px.push(between(cells.centre(i), cells.centre(n), s));
        }
    }
    Some(cells.section(boundary_px, cut))
}

/// The tumour in a frame as `segment_tumor` finds it: by `model`'s
/// probability map ([`section_of_probabilities`]) when there is one, else
/// by the classical method ([`segment_tumor`], `dark_fraction`). The skill
/// and `sonotree score-segmentation --target tumor` both run this.
pub fn find_tumor(
    model: Option<&mut SegmentationModel>,
    image: &GrayImage,
    min_diameter_px: f64,
    dark_fraction: f64,
) -> Result<Option<TumorSection>, String> {
    match model {
        Some(m) => {
            let grid = m.output_size();
            Ok(section_of_probabilities(m.probabilities(image)?, grid, image, min_diameter_px))
        }
        None => Ok(segment_tumor(image, min_diameter_px, dark_fraction)),
    }
}

/// A cell is tumour above this probability.
const TUMOR_PROBABILITY: f32 = 0.5;

/// The tumour of a segmentation model's probability map `p` on a `grid`
/// (rows, columns) over `image` (the model's contract is the lumen
/// segmentation's, [`crate::perception::model`]), by the classical
/// method's rules: the largest 4-connected group of tumour cells of at
/// least `min_diameter_px` that stays clear of the image's sides, else the
/// largest that reaches one (`cut`). Its boundary is where the probability
/// crosses a half, interpolated between each boundary cell's centre and its
/// outside neighbour's; none where the tumour leaves the image or meets a
/// decoupled column (the boundary there is the coupling's).
pub fn section_of_probabilities(
    p: &[f32],
    grid: (usize, usize),
    image: &GrayImage,
    min_diameter_px: f64,
) -> Option<TumorSection> {
    let (gh, gw) = grid;
    let (sx, sy) = (image.width as f64 / gw as f64, image.height as f64 / gh as f64);
    let tumour: Vec<bool> = p.iter().map(|&x| x > TUMOR_PROBABILITY).collect();
    // A grid column is decoupled when the median of its upper half is as
    // dark as the air gap (the classical rule, on the column's pixels).
    let decoupled: Vec<bool> = (0..gw)
        .map(|gx| {
            let x = (((gx as f64 + 0.5) * sx) as usize).min(image.width - 1);
            let upper: Vec<f32> =
                (0..(image.height / 2).max(1)).map(|y| image.pixels[y * image.width + x] as f32).collect();
            median(upper).is_none_or(|m| m as f64 <= DECOUPLED_GREY)
        })
        .collect();
    let (mut best, mut best_cut): (Option<Vec<usize>>, Option<Vec<usize>>) = (None, None);
    for members in kept_groups(&tumour, grid, sx * sy, min_diameter_px) {
        let touches_side = members.iter().any(|&i| i % gw == 0 || i % gw + 1 == gw);
        let slot = if touches_side { &mut best_cut } else { &mut best };
        if slot.as_ref().is_none_or(|b| members.len() > b.len()) {
            *slot = Some(members);
        }
    }
    let cut = best.is_none();
    let members = best.or(best_cut)?;
    let cells = Cells { grid: (gw, gh), cell_px: [sx, sy], members };
    let near_decoupled = |gx: usize| (gx.saturating_sub(1)..(gx + 2).min(gw)).any(|k| decoupled[k]);
    let mut boundary_px = Vec::new();
    for &i in &cells.members {
        for n in neighbours4(i, gw, gh) {
            if tumour[n] || near_decoupled(n % gw) {
                continue;
            }
            let (p_in, p_out) = (p[i] as f64, p[n] as f64);
            let s = if p_in > p_out { ((p_in - 0.5) / (p_in - p_out)).clamp(0.0, 1.0) } else { 0.5 };
            boundary_px.push(between(cells.centre(i), cells.centre(n), s));
        }
    }
    Some(cells.section(boundary_px, cut))
}

fn median(v: Vec<f32>) -> Option<f32> {
    quantile(v, 0.5)
}

fn quantile(mut v: Vec<f32>, q: f64) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    Some(*v.select_nth_unstable_by(k, f32::total_cmp).1)
}

/// Mean over the (2r+1)^2 box around each cell, clipped at the edges.
fn box_filter(v: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut rows = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r + 1).min(w));
            rows[y * w + x] = v[y * w + a..y * w + b].iter().sum::<f32>() / (b - a) as f32;
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r + 1).min(h));
        for x in 0..w {
            out[y * w + x] = (a..b).map(|yy| rows[yy * w + x]).sum::<f32>() / (b - a) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A speckled image (uniform grey 60-140) with a disc of a third of the
    /// grey at (cx, cy), radius r px.
    fn phantom_image(w: usize, h: usize, cx: f64, cy: f64, r: f64) -> Vec<u8> {
        let mut state = 12345u64;
        let mut rand = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 33) % 81) as f64
        };
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                let g = 60.0 + rand();
                let inside = (x - cx).powi(2) + (y - cy).powi(2) < r * r;
                (if inside { g * 0.4 } else { g }) as u8
            })
            .collect()
    }

    #[test]
    fn a_dark_disc_is_found_with_its_boundary_on_the_circle() {
        let (w, h) = (300, 400);
        let px = phantom_image(w, h, 140.0, 180.0, 60.0);
        let img = GrayImage::new(w, h, &px).unwrap();
        let t = segment_tumor(&img, 30.0, 0.7).expect("the disc is found");
        assert!((t.center_px[0] - 140.0).abs() < 3.0 && (t.center_px[1] - 180.0).abs() < 3.0, "{:?}", t.center_px);
        let radii: Vec<f64> =
            t.boundary_px.iter().map(|p| ((p[0] - 140.0).powi(2) + (p[1] - 180.0).powi(2)).sqrt()).collect();
        let mean = radii.iter().sum::<f64>() / radii.len() as f64;
        assert!((mean - 60.0).abs() < 2.0, "mean boundary radius {mean} px");
        assert!(radii.iter().all(|r| (r - 60.0).abs() < 8.0), "{radii:?}");
        assert!((t.diameter_px() - 120.0).abs() < 10.0, "{}", t.diameter_px());
        assert!(!t.cut);
    }

    #[test]
    fn a_disc_cut_by_the_side_is_returned_cut_with_no_boundary_on_the_side() {
        let (w, h) = (300, 400);
        let px = phantom_image(w, h, 20.0, 180.0, 60.0);
        let t = segment_tumor(&GrayImage::new(w, h, &px).unwrap(), 30.0, 0.7).expect("the cut disc");
        assert!(t.cut && t.center_px[0] < 40.0, "{:?}", t.center_px);
        // Its boundary is the circle's, none along the side.
        let off_circle = |p: &&[f64; 2]| (((p[0] - 20.0).powi(2) + (p[1] - 180.0).powi(2)).sqrt() - 60.0).abs() > 8.0;
        assert!(!t.boundary_px.is_empty() && !t.boundary_px.iter().any(|p| off_circle(&p)), "{:?}", t.boundary_px);
        // With a whole one in view as well, the whole one is the tumour.
        let mut both = px.clone();
        for (i, g) in phantom_image(w, h, 200.0, 180.0, 40.0).into_iter().enumerate() {
            if i % w > 130 {
                both[i] = g;
            }
        }
        let t = segment_tumor(&GrayImage::new(w, h, &both).unwrap(), 30.0, 0.7).expect("the whole disc");
        assert!(!t.cut && (t.center_px[0] - 200.0).abs() < 3.0, "{:?}", t.center_px);
    }

    #[test]
    fn plain_tissue_and_a_shadow_from_the_face_are_no_tumour() {
        let (w, h) = (300, 400);
        let px = phantom_image(w, h, 0.0, 0.0, 0.0);
        assert!(segment_tumor(&GrayImage::new(w, h, &px).unwrap(), 30.0, 0.7).is_none());
        // A dark band from the face down (a column under a half-coupled face
        // that is still brighter than decoupled).
        let mut shadow = px.clone();
        for y in 0..h {
            for x in 100..160 {
                shadow[y * w + x] = (shadow[y * w + x] as f64 * 0.45) as u8;
            }
        }
        assert!(segment_tumor(&GrayImage::new(w, h, &shadow).unwrap(), 30.0, 0.7).is_none());
    }

    /// A model's probability map: a disc of radius `r` cells at (cx, cy)
    /// cells on a `gw` x `gh` grid, the probability falling from 1 to 0 over
    /// one cell across its edge (so it crosses a half on the circle).
    fn disc_map(gw: usize, gh: usize, cx: f64, cy: f64, r: f64) -> Vec<f32> {
        (0..gw * gh)
            .map(|i| {
                let d = (((i % gw) as f64 + 0.5 - cx).powi(2) + ((i / gw) as f64 + 0.5 - cy).powi(2)).sqrt();
                (0.5 - (d - r)).clamp(0.0, 1.0) as f32
            })
            .collect()
    }

    #[test]
    fn a_probability_disc_is_the_tumour_with_its_boundary_on_the_circle_and_its_mask() {
        // 128 x 128 cells over a 512 x 512 frame of tissue grey: 4 px cells.
        let (w, h, g) = (512, 512, 128);
        let tissue = vec![100u8; w * h];
        let img = GrayImage::new(w, h, &tissue).unwrap();
        let p = disc_map(g, g, 60.0, 50.0, 15.0);
        let t = section_of_probabilities(&p, (g, g), &img, 30.0).expect("the disc");
        assert!(!t.cut);
        assert!((t.center_px[0] - 240.0).abs() < 2.0 && (t.center_px[1] - 200.0).abs() < 2.0, "{:?}", t.center_px);
        let radii: Vec<f64> =
            t.boundary_px.iter().map(|b| ((b[0] - 240.0).powi(2) + (b[1] - 200.0).powi(2)).sqrt()).collect();
        assert!(radii.iter().all(|r| (r - 60.0).abs() < 3.0), "boundary radii (px) {radii:?}");
        assert!((t.diameter_px() - 120.0).abs() < 4.0, "{}", t.diameter_px());
        let mut mask = vec![];
        t.paint(w, h, 255, &mut mask);
        assert_eq!(mask[200 * w + 240], 255);
        assert_eq!(mask[200 * w + 320], 0);
        let painted = mask.iter().filter(|&&m| m == 255).count() as f64;
        assert!((painted - t.area_px).abs() < 1.0, "{painted} px painted, area {}", t.area_px);
        // Smaller than the minimum: none; at the image's side: cut.
        assert!(section_of_probabilities(&p, (g, g), &img, 130.0).is_none());
        let side = section_of_probabilities(&disc_map(g, g, 5.0, 50.0, 15.0), (g, g), &img, 30.0).expect("cut");
        assert!(side.cut);
        // Beside a decoupled (black) band, no boundary along it.
        let mut half = tissue.clone();
        for y in 0..h {
            half[y * w + 300..(y + 1) * w].fill(0);
        }
        let beside = section_of_probabilities(&p, (g, g), &GrayImage::new(w, h, &half).unwrap(), 30.0).unwrap();
        assert!(beside.boundary_px.iter().all(|b| b[0] < 296.0), "no boundary at the coupling's edge");
        assert!(beside.boundary_px.len() < t.boundary_px.len());
    }
}
