//! Vessel Doppler signal (seed 002, "Vessel doppler signal" and Appendix A):
//! the colour Doppler frame is converted to HSV, the red (arterial) flow is
//! kept by thresholds (eq. 9-11: H in the red band, S in [50, 255], V in
//! [20, 255]), the red areas are found as connected components, sorted by size
//! and merged into clusters within `T_cl` (50 px), and the centroids of the
//! merged clusters, largest first, are the vessel candidates `C_v`.
//!
//! Hue follows OpenCV's 8-bit convention (H in [0, 180), degrees / 2), so the
//! red band is H in [0, 10] or [170, 180]. Blue (venous) flow has H near 120
//! and never passes the mask: the artery is picked even with the vein beside it.

use super::template::{PerceptionError, Rect};

/// Saturation band of arterial flow (eq. 10).
pub const RED_S: (u8, u8) = (50, 255);
/// Value band of arterial flow (eq. 11).
pub const RED_V: (u8, u8) = (20, 255);
/// Red hue, lower band (OpenCV H: degrees / 2).
pub const RED_H_LOW: (u8, u8) = (0, 10);
/// Red hue, upper band (wraps at 180).
pub const RED_H_HIGH: (u8, u8) = (170, 180);

/// A colour image borrowed from a frame: row-major RGB, 3 bytes per pixel.
#[derive(Debug, Clone, Copy)]
pub struct RgbImage<'a> {
    pub width: usize,
    pub height: usize,
    pub pixels: &'a [u8],
}

impl<'a> RgbImage<'a> {
    pub fn new(width: usize, height: usize, pixels: &'a [u8]) -> Result<Self, PerceptionError> {
        if width.checked_mul(height).and_then(|n| n.checked_mul(3)) != Some(pixels.len()) {
            return Err(PerceptionError::BufferSize { width, height, channels: 3, len: pixels.len() });
        }
        Ok(RgbImage { width, height, pixels })
    }

    /// A colour Doppler frame as delivered by a probe driver; fails on grey frames.
    pub fn from_frame(image: &'a sonotree_engine::value::Image) -> Result<Self, PerceptionError> {
        if image.channels != 3 {
            return Err(PerceptionError::Channels { expected: 3, found: image.channels as usize });
        }
        RgbImage::new(image.width as usize, image.height as usize, &image.data)
    }
}

const HSV_SHIFT: u32 = 12;

/// OpenCV's fixed-point division tables for 8-bit RGB -> HSV (H range 180):
/// `s_div[v] = round(255 * 4096 / v)`, `h_div[d] = round(180 * 4096 / (6 d))`.
struct HsvTables {
    s_div: [i32; 256],
    h_div: [i32; 256],
}

const TABLES: HsvTables = {
    let mut s_div = [0i32; 256];
    let mut h_div = [0i32; 256];
    let mut i = 1;
    while i < 256 {
        // Rounded integer division, as OpenCV's saturate_cast of the double.
        let n = 255i64 << HSV_SHIFT;
        s_div[i] = ((2 * n + i as i64) / (2 * i as i64)) as i32;
        let m = 180i64 << HSV_SHIFT;
        h_div[i] = ((2 * m + 6 * i as i64) / (12 * i as i64)) as i32;
        i += 1;
    }
    HsvTables { s_div, h_div }
};

/// RGB -> HSV as OpenCV's `cvtColor(COLOR_RGB2HSV)` computes it for 8-bit
/// images (same fixed-point tables and rounding): H in [0, 180), S and V in
/// [0, 255].
#[inline]
pub fn rgb_to_hsv(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let (r, g, b) = (r as i32, g as i32, b as i32);
    let v = r.max(g).max(b);
    let vmin = r.min(g).min(b);
    let diff = v - vmin;
    let half = 1 << (HSV_SHIFT - 1);
    let s = (diff * TABLES.s_div[v as usize] + half) >> HSV_SHIFT;
    let h = if v == r {
        g - b
    } else if v == g {
        b - r + 2 * diff
    } else {
        r - g + 4 * diff
    };
    let mut h = (h * TABLES.h_div[diff as usize] + half) >> HSV_SHIFT;
    if h < 0 {
        h += 180;
    }
    (h as u8, s as u8, v as u8)
}

/// Whether a pixel is arterial flow: red hue band, S and V within eq. 10-11.
#[inline]
pub fn is_red_flow(r: u8, g: u8, b: u8) -> bool {
    // Fast rejection: a red hue (H <= 20 deg or >= 340 deg) needs R to be the
    // largest channel, and V = R must reach the V band; grey pixels have S = 0.
    if r < g || r < b || r < RED_V.0 {
        return false;
    }
    // S = 255 (V - min) / V >= 50 needs 255 (R - min) >= 49.5 R; grey and
    // pale pixels (the bulk of a frame) stop here.
    let diff = r as u32 - g.min(b) as u32;
    if 255 * diff < 49 * r as u32 {
        return false;
    }
    let (h, s, v) = rgb_to_hsv(r, g, b);
    let hue = (RED_H_LOW.0..=RED_H_LOW.1).contains(&h) || (RED_H_HIGH.0..=RED_H_HIGH.1).contains(&h);
    hue && (RED_S.0..=RED_S.1).contains(&s) && (RED_V.0..=RED_V.1).contains(&v)
}

/// The red-flow mask (255 where [`is_red_flow`], else 0), one byte per pixel,
/// as `cv2.inRange` on the HSV image over the two red bands gives it.
pub fn red_mask(img: &RgbImage, mask: &mut Vec<u8>) {
    mask.resize(img.pixels.len() / 3, 0);
    for (m, p) in mask.iter_mut().zip(img.pixels.chunks_exact(3)) {
        *m = if is_red_flow(p[0], p[1], p[2]) { 255 } else { 0 };
    }
}

/// A connected red area: pixel count, centroid (column, row) and bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    pub area: usize,
    pub centroid_px: [f64; 2],
    pub bbox: Rect,
}

/// A horizontal run of mask pixels `[x0, x1)` in row `y`.
#[derive(Debug, Clone, Copy)]
struct Run {
    y: usize,
    x0: usize,
    x1: usize,
}

/// Connected components of a mask, 8-connected (OpenCV's default), with
/// their statistics; run-based union-find, buffers kept between frames.
#[derive(Debug, Default)]
pub struct Labeller {
    runs: Vec<Run>,
    parent: Vec<u32>,
    acc: Vec<(usize, f64, f64, usize, usize, usize, usize)>,
    root_slot: Vec<u32>,
}

impl Labeller {
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            let p = parent[i as usize];
            parent[i as usize] = parent[p as usize];
            i = p;
        }
        i
    }

    fn union(parent: &mut [u32], a: u32, b: u32) {
        let (ra, rb) = (Self::find(parent, a), Self::find(parent, b));
        if ra != rb {
            // The older run stays the root, so labels follow raster order.
            let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
            parent[hi as usize] = lo;
        }
    }

    /// The components of `mask` (non-zero = foreground), `width` x `height`,
    /// into `out` in raster order of their first pixel.
    pub fn components(
        &mut self,
        mask: &[u8],
        width: usize,
        height: usize,
        out: &mut Vec<Blob>,
    ) -> Result<(), PerceptionError> {
        if width.checked_mul(height) != Some(mask.len()) {
            return Err(PerceptionError::BufferSize { width, height, channels: 1, len: mask.len() });
        }
        self.runs.clear();
        self.parent.clear();
        out.clear();
        let mut prev = 0..0;
        for y in 0..height {
            let row = &mask[y * width..(y + 1) * width];
            let start = self.runs.len();
            let mut x = 0;
            while x < width {
                if row[x] == 0 {
                    // Skip empty stretches eight pixels at a time.
                    while x + 8 <= width && row[x..x + 8].iter().all(|&v| v == 0) {
                        x += 8;
                    }
                    while x < width && row[x] == 0 {
                        x += 1;
                    }
                    continue;
                }
                let x0 = x;
                while x < width && row[x] != 0 {
                    x += 1;
                }
                let id = self.runs.len() as u32;
                self.runs.push(Run { y, x0, x1: x });
                self.parent.push(id);
            }
            // 8-connectivity: a run touches a run of the row above when their
            // column ranges overlap after widening by one pixel.
            let cur = start..self.runs.len();
            let mut j = prev.start;
            for i in cur.clone() {
                let r = self.runs[i];
                while j < prev.end && self.runs[j].x1 < r.x0 {
                    j += 1;
                }
                let mut k = j;
                while k < prev.end && self.runs[k].x0 <= r.x1 {
                    Self::union(&mut self.parent, i as u32, k as u32);
                    k += 1;
                }
            }
            prev = cur;
        }
        self.acc.clear();
        self.root_slot.clear();
        self.root_slot.resize(self.runs.len(), u32::MAX);
        for i in 0..self.runs.len() {
            let root = Self::find(&mut self.parent, i as u32) as usize;
            let r = self.runs[i];
            if self.root_slot[root] == u32::MAX {
                self.root_slot[root] = self.acc.len() as u32;
                self.acc.push((0, 0.0, 0.0, usize::MAX, usize::MAX, 0, 0));
            }
            let a = &mut self.acc[self.root_slot[root] as usize];
            let n = r.x1 - r.x0;
            a.0 += n;
            // Sum of the columns x0..x1.
            a.1 += (r.x0 + r.x1 - 1) as f64 * n as f64 / 2.0;
            a.2 += (r.y * n) as f64;
            a.3 = a.3.min(r.x0);
            a.4 = a.4.min(r.y);
            a.5 = a.5.max(r.x1);
            a.6 = a.6.max(r.y + 1);
        }
        out.extend(self.acc.iter().map(|&(n, sx, sy, x0, y0, x1, y1)| Blob {
            area: n,
            centroid_px: [sx / n as f64, sy / n as f64],
            bbox: Rect { x: x0, y: y0, width: x1 - x0, height: y1 - y0 },
        }));
        Ok(())
    }
}

/// A merged cluster of red areas: total area, area-weighted centroid and how
/// many areas it holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cluster {
    pub area: usize,
    pub centroid_px: [f64; 2],
    pub blobs: usize,
}

/// Appendix A of seed 002: the areas sorted by size in descending order; the
/// largest unmerged area seeds a cluster and takes in every other unmerged
/// area whose centroid lies closer than `t_cl_px` to the seed's centre; the
/// cluster's centroid is redetermined (area-weighted); repeat with the next
/// largest unmerged area. Clusters are returned largest first (`C_v,1`, the
/// most likely vessel position, first).
pub fn merge_blobs(blobs: &[Blob], t_cl_px: f64) -> Vec<Cluster> {
    let mut order: Vec<usize> = (0..blobs.len()).collect();
    order.sort_by(|&a, &b| blobs[b].area.cmp(&blobs[a].area).then(a.cmp(&b)));
    let mut used = vec![false; blobs.len()];
    let mut out = Vec::new();
    for (n, &seed) in order.iter().enumerate() {
        if used[seed] {
            continue;
        }
        used[seed] = true;
        let c = blobs[seed].centroid_px;
        let mut area = blobs[seed].area;
        let (mut sx, mut sy) = (c[0] * area as f64, c[1] * area as f64);
        let mut count = 1;
        for &other in &order[n + 1..] {
            if used[other] {
                continue;
            }
            let o = blobs[other].centroid_px;
            if ((o[0] - c[0]).powi(2) + (o[1] - c[1]).powi(2)).sqrt() < t_cl_px {
                used[other] = true;
                let a = blobs[other].area;
                area += a;
                sx += o[0] * a as f64;
                sy += o[1] * a as f64;
                count += 1;
            }
        }
        out.push(Cluster { area, centroid_px: [sx / area as f64, sy / area as f64], blobs: count });
    }
    out.sort_by_key(|c| std::cmp::Reverse(c.area));
    out
}

/// The Doppler candidate pipeline of one frame with its buffers kept between
/// frames: red mask, components, merge; clusters smaller than
/// `min_cluster_px` (flash artefacts, a few pixels of noise) are dropped.
#[derive(Debug, Default)]
pub struct DopplerDetector {
    mask: Vec<u8>,
    labeller: Labeller,
    blobs: Vec<Blob>,
}

impl DopplerDetector {
    pub fn new() -> Self {
        Self::default()
    }

    /// Vessel candidates `C_v` of a colour Doppler frame, largest first.
    pub fn candidates(
        &mut self,
        img: &RgbImage,
        t_cl_px: f64,
        min_cluster_px: usize,
    ) -> Result<Vec<Cluster>, PerceptionError> {
        red_mask(img, &mut self.mask);
        self.labeller.components(&self.mask, img.width, img.height, &mut self.blobs)?;
        let mut clusters = merge_blobs(&self.blobs, t_cl_px);
        clusters.retain(|c| c.area >= min_cluster_px);
        Ok(clusters)
    }

    /// The connected red areas of the last frame.
    pub fn blobs(&self) -> &[Blob] {
        &self.blobs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_matches_opencv_on_known_colours() {
        // Values from cv2.cvtColor(np.uint8([[[r, g, b]]]), cv2.COLOR_RGB2HSV).
        assert_eq!(rgb_to_hsv(255, 0, 0), (0, 255, 255));
        assert_eq!(rgb_to_hsv(0, 255, 0), (60, 255, 255));
        assert_eq!(rgb_to_hsv(0, 0, 255), (120, 255, 255));
        assert_eq!(rgb_to_hsv(128, 128, 128), (0, 0, 128));
        assert_eq!(rgb_to_hsv(0, 0, 0), (0, 0, 0));
        assert_eq!(rgb_to_hsv(255, 0, 40), (175, 255, 255));
        assert_eq!(rgb_to_hsv(200, 50, 0), (7, 255, 200));
        assert_eq!(rgb_to_hsv(200, 180, 170), (10, 38, 200));
        assert_eq!(rgb_to_hsv(37, 200, 199), (90, 208, 200));
        assert_eq!(rgb_to_hsv(1, 2, 3), (105, 170, 3));
        assert_eq!(rgb_to_hsv(250, 3, 128), (165, 252, 250));
    }

    #[test]
    fn the_mask_keeps_red_flow_and_rejects_blue_grey_and_dark() {
        assert!(is_red_flow(200, 30, 0));
        assert!(is_red_flow(150, 10, 0));
        assert!(is_red_flow(200, 0, 30), "magenta side of red (H near 175)");
        assert!(!is_red_flow(0, 30, 200), "venous blue");
        assert!(!is_red_flow(120, 120, 120), "grey tissue has S = 0");
        assert!(!is_red_flow(15, 0, 0), "V below 20");
        assert!(!is_red_flow(200, 180, 170), "pale: S below 50");
        assert!(!is_red_flow(200, 120, 0), "orange: H above 10");
    }

    #[test]
    fn components_are_8_connected_with_stats() {
        #[rustfmt::skip]
        let m: Vec<u8> = vec![
            1, 1, 0, 0, 0, 0,
            0, 0, 1, 0, 0, 1,
            0, 0, 0, 0, 0, 1,
            1, 0, 0, 0, 0, 0,
        ];
        let mut l = Labeller::default();
        let mut out = Vec::new();
        l.components(&m, 6, 4, &mut out).unwrap();
        assert_eq!(out.len(), 3, "{out:?}");
        assert_eq!(out[0].area, 3, "diagonal touch joins");
        assert_eq!(out[0].centroid_px, [1.0, 1.0 / 3.0]);
        assert_eq!(out[0].bbox, Rect { x: 0, y: 0, width: 3, height: 2 });
        assert_eq!((out[1].area, out[1].centroid_px), (2, [5.0, 1.5]));
        assert_eq!((out[2].area, out[2].centroid_px), (1, [0.0, 3.0]));
        assert!(l.components(&m, 5, 4, &mut out).is_err());
    }

    #[test]
    fn a_u_shape_joins_through_a_later_row() {
        #[rustfmt::skip]
        let m: Vec<u8> = vec![
            1, 0, 0, 1,
            1, 0, 0, 1,
            1, 1, 1, 1,
        ];
        let mut out = Vec::new();
        Labeller::default().components(&m, 4, 3, &mut out).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].area, 8);
    }
}
