//! The vessel lumen in B-mode (issue 11, the fused tracker): blood is
//! anechoic, so a lumen is a compact region much darker than the tissue
//! around it. Speckle has dark pixels everywhere, so the image is first
//! averaged over cells of [`CELL`] x [`CELL`] pixels (speckle averages out,
//! a lumen of a few millimetres stays dark), and the dark regions are the
//! 4-connected groups of cells below [`DARK_FRACTION`] of the window's
//! median cell (the tissue level).
//!
//! This is what a sonographer follows between colour bursts: the artery's
//! dark circle. It cannot tell an artery from a vein (both are dark); the
//! fused tracker ([`super::fused`]) takes that from the colour Doppler.

use super::template::{GrayImage, Rect};

/// Side of the averaging cell, px (0.4 mm at 0.1 mm/px: below the lumen of
/// a 65 % stenosis of a 7 mm artery, above the speckle grain).
pub const CELL: usize = 4;

/// A cell is lumen when its mean grey is below this fraction of the
/// window's median cell.
pub const DARK_FRACTION: f64 = 0.45;

/// Smallest lumen, cells (3 cells, about 1 mm across).
pub const MIN_CELLS: usize = 3;

/// The mean grey of each [`CELL`] x [`CELL`] cell of the `cells` (columns,
/// rows) grid whose top-left pixel is `origin`, row by row, into `out`. The
/// grid must lie inside the image.
pub fn cell_means(image: &GrayImage, origin: (usize, usize), cells: (usize, usize), out: &mut Vec<f32>) {
    let ((x0, y0), (cw, ch)) = (origin, cells);
    out.clear();
    for cy in 0..ch {
        for cx in 0..cw {
            let mut sum = 0u32;
            for y in 0..CELL {
                let start = (y0 + cy * CELL + y) * image.width + x0 + cx * CELL;
                sum += image.pixels[start..start + CELL].iter().map(|&p| p as u32).sum::<u32>();
            }
            out.push(sum as f32 / (CELL * CELL) as f32);
        }
    }
}

/// A dark, compact region of a B-mode window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lumen {
    /// Darkness-weighted centroid (column, row), image px: partial cells at
    /// the edge weigh less, which gives sub-cell precision.
    pub center_px: [f64; 2],
    /// Area, px^2.
    pub area_px: f64,
    /// Radius of the disc of the same area, px.
    pub radius_px: f64,
    /// 1 - mean grey inside / tissue level: 1 for a black lumen, 0 for none.
    pub contrast: f64,
}

/// Dark-region search with its buffers kept between frames.
#[derive(Debug, Default)]
pub struct LumenFinder {
    /// The last window searched: its origin (px), size (cells) and threshold.
    origin: (usize, usize),
    grid: (usize, usize),
    threshold: f32,
    cells: Vec<f32>,
    sorted: Vec<f32>,
    seen: Vec<bool>,
    stack: Vec<usize>,
    /// Per cell of the last window: the index of its region in the output, or `u32::MAX`.
    labels: Vec<u32>,
    members: Vec<usize>,
}

impl LumenFinder {
    pub fn new() -> Self {
        Self::default()
    }

    /// The dark regions of `window` (clipped to the image) into `out`, in
    /// raster order of their first cell. A window under 3 x 3 cells, or of
    /// black tissue (no signal to compare with), has none.
    pub fn find(&mut self, image: &GrayImage, window: Rect, out: &mut Vec<Lumen>) {
        out.clear();
        self.grid = (0, 0);
        let x0 = window.x.min(image.width);
        let y0 = window.y.min(image.height);
        let cw = (window.width.min(image.width - x0)) / CELL;
        let ch = (window.height.min(image.height - y0)) / CELL;
        if cw < 3 || ch < 3 {
            return;
        }
        cell_means(image, (x0, y0), (cw, ch), &mut self.cells);
        self.sorted.clear();
        self.sorted.extend_from_slice(&self.cells);
        let mid = self.sorted.len() / 2;
        let tissue = *self.sorted.select_nth_unstable_by(mid, f32::total_cmp).1 as f64;
        if tissue < 4.0 {
            return;
        }
        let threshold = (DARK_FRACTION * tissue) as f32;
        (self.origin, self.grid, self.threshold) = ((x0, y0), (cw, ch), threshold);
        self.seen.clear();
        self.seen.resize(cw * ch, false);
        self.labels.clear();
        self.labels.resize(cw * ch, u32::MAX);
        for start in 0..cw * ch {
            if self.seen[start] || self.cells[start] >= threshold {
                continue;
            }
            self.seen[start] = true;
            self.stack.clear();
            self.stack.push(start);
            self.members.clear();
            let (mut n, mut w_sum, mut wx, mut wy, mut grey) = (0usize, 0.0, 0.0, 0.0, 0.0);
            while let Some(i) = self.stack.pop() {
                self.members.push(i);
                let (cx, cy) = (i % cw, i / cw);
                let v = self.cells[i];
                let w = (threshold - v) as f64;
                n += 1;
                w_sum += w;
                wx += w * cx as f64;
                wy += w * cy as f64;
                grey += v as f64;
                for j in neighbours4(i, cw, ch) {
                    if !self.seen[j] && self.cells[j] < threshold {
                        self.seen[j] = true;
                        self.stack.push(j);
                    }
                }
            }
            if n < MIN_CELLS || w_sum <= 0.0 {
                continue;
            }
            for &i in &self.members {
                self.labels[i] = out.len() as u32;
            }
            let half = (CELL as f64 - 1.0) / 2.0;
            let area_px = (n * CELL * CELL) as f64;
            out.push(Lumen {
                center_px: [
                    x0 as f64 + (wx / w_sum) * CELL as f64 + half,
                    y0 as f64 + (wy / w_sum) * CELL as f64 + half,
                ],
                area_px,
                radius_px: (area_px / std::f64::consts::PI).sqrt(),
                contrast: (1.0 - grey / n as f64 / tissue).clamp(0.0, 1.0),
            });
        }
    }
}

impl LumenFinder {
    /// [`LumenFinder::find`] over the square window of half side `half` px
    /// around `at` (clipped to the image).
    pub fn find_around(&mut self, image: &GrayImage, at: [f64; 2], half: f64, out: &mut Vec<Lumen>) {
        let side = (2.0 * half).ceil() as usize;
        let window = Rect {
            x: (at[0] - half).max(0.0) as usize,
            y: (at[1] - half).max(0.0) as usize,
            width: side,
            height: side,
        };
        self.find(image, window, out);
    }

    /// The index (in the last `find`'s output) of the dark region that the
    /// cell at `at`, or one of its 8 neighbours, belongs to.
    pub fn region_at(&self, at: [f64; 2]) -> Option<usize> {
        let (cw, ch) = self.grid;
        let cx = ((at[0] - self.origin.0 as f64) / CELL as f64).floor();
        let cy = ((at[1] - self.origin.1 as f64) / CELL as f64).floor();
        if !(cx.is_finite() && cy.is_finite()) {
            return None;
        }
        let mut found = None;
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (x, y) = (cx as i64 + dx, cy as i64 + dy);
                if x < 0 || y < 0 || x >= cw as i64 || y >= ch as i64 {
                    continue;
                }
                let label = self.labels[y as usize * cw + x as usize];
                if label != u32::MAX && (dx, dy) == (0, 0) {
                    return Some(label as usize);
                }
                if label != u32::MAX {
                    found = found.or(Some(label as usize));
                }
            }
        }
        found
    }

    /// The darkness-weighted centroid of the dark cells of the last window
    /// within `radius_px` of `at`, moved there and recomputed a few times
    /// (a mean shift): it settles on the dark disc `at` lies in, even when
    /// that disc touches another (an artery against its vein merges into
    /// one dark region whose centroid is neither). `None` without dark cells.
    pub fn disc_center(&self, at: [f64; 2], radius_px: f64) -> Option<[f64; 2]> {
        let (cw, ch) = self.grid;
        let half = (CELL as f64 - 1.0) / 2.0;
        let mut c = at;
        for _ in 0..4 {
            let (mut w_sum, mut wx, mut wy) = (0.0, 0.0, 0.0);
            for cy in 0..ch {
                for cx in 0..cw {
                    let v = self.cells[cy * cw + cx];
                    if v >= self.threshold {
                        continue;
                    }
                    let px = self.origin.0 as f64 + (cx * CELL) as f64 + half;
                    let py = self.origin.1 as f64 + (cy * CELL) as f64 + half;
                    if (px - c[0]).powi(2) + (py - c[1]).powi(2) <= radius_px * radius_px {
                        let w = (self.threshold - v) as f64;
                        w_sum += w;
                        wx += w * px;
                        wy += w * py;
                    }
                }
            }
            if w_sum <= 0.0 {
                return None;
            }
            c = [wx / w_sum, wy / w_sum];
        }
        Some(c)
    }
}

/// The 4-neighbours of cell `i` of a `w` x `h` grid (row-major): left,
/// right, above, below, those inside the grid.
pub(crate) fn neighbours4(i: usize, w: usize, h: usize) -> impl Iterator<Item = usize> {
    let (x, y) = (i % w, i / w);
    [(x > 0).then(|| i - 1), (x + 1 < w).then(|| i + 1), (y > 0).then(|| i - w), (y + 1 < h).then(|| i + w)]
        .into_iter()
        .flatten()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn image(w: usize, h: usize, discs: &[([f64; 2], f64)]) -> Vec<u8> {
        tissue_with_discs(w, h, discs, 0x2545_f491_4f6c_dd1d)
    }

    /// Speckle-like tissue (grey 60-180, xorshift from `state`) with
    /// black discs (centre, radius px); the fused tracker's tests use it too.
    pub(crate) fn tissue_with_discs(w: usize, h: usize, discs: &[([f64; 2], f64)], state: u64) -> Vec<u8> {
        let mut s = state;
        (0..w * h)
            .map(|i| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let inside = discs.iter().any(|(c, r)| (x - c[0]).powi(2) + (y - c[1]).powi(2) < r * r);
                if inside { (s >> 61) as u8 } else { 60 + (s >> 57) as u8 }
            })
            .collect()
    }

    #[test]
    fn discs_are_found_with_their_centre_and_size() {
        let (w, h) = (200, 160);
        let px = image(w, h, &[([70.3, 60.0], 30.0), ([150.0, 110.0], 10.0)]);
        let img = GrayImage::new(w, h, &px).unwrap();
        let mut found = Vec::new();
        LumenFinder::new().find(&img, img.rect(), &mut found);
        assert_eq!(found.len(), 2, "{found:?}");
        let big = found.iter().find(|l| l.radius_px > 20.0).unwrap();
        assert!((big.center_px[0] - 70.3).abs() < 1.0 && (big.center_px[1] - 60.0).abs() < 1.0, "{big:?}");
        assert!((big.radius_px - 30.0).abs() < 3.0 && big.contrast > 0.9, "{big:?}");
        let small = found.iter().find(|l| l.radius_px < 20.0).unwrap();
        assert!((small.center_px[0] - 150.0).abs() < 1.5 && (small.center_px[1] - 110.0).abs() < 1.5, "{small:?}");
    }

    #[test]
    fn touching_discs_are_one_region_but_each_has_its_own_centre() {
        let (w, h) = (220, 140);
        let px = image(w, h, &[([80.0, 70.0], 28.0), ([134.0, 74.0], 28.0)]);
        let img = GrayImage::new(w, h, &px).unwrap();
        let mut f = LumenFinder::new();
        let mut found = Vec::new();
        f.find(&img, img.rect(), &mut found);
        assert_eq!(found.len(), 1, "merged: {found:?}");
        assert_eq!(f.region_at([134.0, 74.0]), Some(0));
        assert_eq!(f.region_at([10.0, 10.0]), None);
        let left = f.disc_center([88.0, 66.0], 28.0).unwrap();
        assert!((left[0] - 80.0).abs() < 3.0 && (left[1] - 70.0).abs() < 2.0, "{left:?}");
        let right = f.disc_center([128.0, 74.0], 28.0).unwrap();
        assert!((right[0] - 134.0).abs() < 3.0, "{right:?}");
    }

    #[test]
    fn speckle_alone_has_no_lumen_and_a_window_clips_to_the_image() {
        let (w, h) = (120, 120);
        let px = image(w, h, &[]);
        let img = GrayImage::new(w, h, &px).unwrap();
        let mut found = Vec::new();
        let mut f = LumenFinder::new();
        f.find(&img, img.rect(), &mut found);
        assert!(found.is_empty(), "{found:?}");
        let px = image(w, h, &[([110.0, 60.0], 15.0)]);
        let img = GrayImage::new(w, h, &px).unwrap();
        f.find(&img, Rect { x: 80, y: 20, width: 400, height: 80 }, &mut found);
        assert_eq!(found.len(), 1);
        assert!(found[0].center_px[0] < 110.0, "cut by the image edge, its centre moves in: {found:?}");
        f.find(&img, Rect { x: 500, y: 0, width: 10, height: 10 }, &mut found);
        assert!(found.is_empty());
    }
}
