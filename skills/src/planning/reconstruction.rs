//! Compounding posed lumen masks into a voxel volume (seed 000 §II.C, Fig. 3b):
//! each segmented image is mapped by its pose into the ultrasound frame of the
//! first image (the paper's frame at t0), the images are stacked into a grid
//! and the result is smoothed by a 3D Gaussian filter.
//!
//! The sweep's images are farther apart (0.3-1 mm) than the voxels (0.25-0.5
//! mm), so plain stacking would leave empty voxel layers between images. The
//! reconstruction is therefore a normalised convolution: every observed pixel
//! (lumen 1, background 0) is splatted trilinearly into per-voxel `sum` and
//! `weight` accumulators, both are smoothed by the same Gaussian (the paper's
//! smoothing step), and a voxel's value is `sum / weight`, the smoothed
//! fraction of lumen among the observations near it. Where no observation is
//! near (weight below a floor) the value is 0, "not lumen".
//!
//! Voxel layout everywhere in this module: voxel `(i, j, k)` is
//! `data[i + dims[0] * (j + dims[1] * k)]` ([`voxel_index`]), and its centre is
//! `t_base_volume * ((i + 0.5) sx, (j + 0.5) sy, (k + 0.5) sz)`
//! ([`voxel_centre`]).

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Vector3};
use sonotree_engine::value::Volume;

/// Most voxels [`reconstruct`] allocates (256³): it needs three `f32` arrays
/// of this size, 200 MB at the cap. A sweep of a carotid bifurcation (about
/// 40 x 40 x 60 mm at 0.25 mm) needs 6 M.
pub const MAX_VOXELS: usize = 1 << 24;

/// A voxel's smoothed observation weight must reach this fraction of the
/// largest one for its value to count; below it the voxel is unobserved (0).
/// With one image nearby this is 2.4 σ away from it.
const WEIGHT_FLOOR_FRACTION: f32 = 0.05;

/// A mask pixel in the lumen.
pub const LUMEN: u8 = 1;
/// A mask pixel that shows nothing (under a decoupled part of the probe's
/// face): it is no observation, of lumen or of background.
pub const UNOBSERVED: u8 = 2;

/// One segmented B-mode image and where it was taken.
///
/// Row-major, [`LUMEN`], [`UNOBSERVED`], anything else background. Image frame: origin at the
/// top-left pixel's corner, x along the columns, y along the rows (depth), z =
/// x × y (the plane's normal); pixel `(u, v)`'s centre is at `((u + 0.5) sx,
/// (v + 0.5) sy, 0)`.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskSlice {
    /// Pose of the image frame in the robot base frame.
    pub t_base_image: Isometry3<f64>,
    pub width: u32,
    pub height: u32,
    /// Pixel size (x across the columns, y in depth), in metres.
    pub spacing_m: [f64; 2],
    pub mask: Arc<[u8]>,
}

impl MaskSlice {
    /// A slice, or `None` when the mask does not match the dimensions or a
    /// spacing is not positive.
    pub fn new(
        t_base_image: Isometry3<f64>,
        width: u32,
        height: u32,
        spacing_m: [f64; 2],
        mask: Arc<[u8]>,
    ) -> Option<MaskSlice> {
        let s = MaskSlice { t_base_image, width, height, spacing_m, mask };
        s.is_valid().then_some(s)
    }

    fn is_valid(&self) -> bool {
        (self.width as usize).checked_mul(self.height as usize) == Some(self.mask.len())
            && self.spacing_m.iter().all(|s| *s > 0.0 && s.is_finite())
            && self.t_base_image.translation.vector.iter().all(|x| x.is_finite())
            && self.t_base_image.rotation.coords.iter().all(|x| x.is_finite())
    }
}

/// The index in `Volume::data` of voxel `(i, j, k)`: `i + dims[0] * (j +
/// dims[1] * k)`; `None` outside the grid.
pub fn voxel_index(dims: [usize; 3], i: usize, j: usize, k: usize) -> Option<usize> {
    (i < dims[0] && j < dims[1] && k < dims[2]).then(|| i + dims[0] * (j + dims[1] * k))
}

/// The centre of voxel `(i, j, k)` in the base frame:
/// `t_base_volume * ((i + 0.5) sx, (j + 0.5) sy, (k + 0.5) sz)`.
pub fn voxel_centre(v: &Volume, i: usize, j: usize, k: usize) -> Point3<f64> {
    v.t_base_volume * local_centre(v.spacing_m, i, j, k)
}

/// The centre of voxel `(i, j, k)` in the volume's own frame.
fn local_centre(s: [f64; 3], i: usize, j: usize, k: usize) -> Point3<f64> {
    Point3::new((i as f64 + 0.5) * s[0], (j as f64 + 0.5) * s[1], (k as f64 + 0.5) * s[2])
}

/// Whether the data matches the dimensions and the spacing is usable.
pub(crate) fn volume_is_valid(v: &Volume) -> bool {
    v.dims.iter().try_fold(1usize, |acc, &n| acc.checked_mul(n)) == Some(v.data.len())
        && v.spacing_m.iter().all(|s| *s > 0.0 && s.is_finite())
}

/// Compounds `slices` into a volume of isotropic voxels of `voxel_m`, axis
/// aligned with the first slice's image frame (§II.C: images mapped into the
/// US frame at t0), bounding the lumen pixels of all slices plus `margin_m`.
/// Values are in [0, 1], the Gaussian-smoothed (`sigma_m`, 0 for none)
/// fraction of lumen among nearby observations; see the module doc.
///
/// `None` when there is no slice or no lumen pixel, a slice is malformed, a
/// parameter is not finite and positive (`sigma_m`, `margin_m` may be 0), or
/// the grid would exceed [`MAX_VOXELS`].
pub fn reconstruct(slices: &[MaskSlice], voxel_m: f64, sigma_m: f64, margin_m: f64) -> Option<Volume> {
    let first = slices.first()?;
    let usable = voxel_m > 0.0
        && voxel_m.is_finite()
        && sigma_m >= 0.0
        && sigma_m.is_finite()
        && margin_m >= 0.0
        && margin_m.is_finite();
    if !usable || !slices.iter().all(MaskSlice::is_valid) {
        return None;
    }
    let t_first_base = first.t_base_image.inverse();
    let rows: Vec<SliceRows> = slices.iter().map(|s| SliceRows::new(s, &(t_first_base * s.t_base_image))).collect();

    // Bounds of the lumen pixel centres: per row, the lumen lies between its
    // first and last lumen pixel, and the map is affine, so those two suffice.
    let mut lo = Point3::from(Vector3::repeat(f64::INFINITY));
    let mut hi = Point3::from(Vector3::repeat(f64::NEG_INFINITY));
    for (s, r) in slices.iter().zip(&rows) {
        for (v, row) in s.mask.chunks_exact(s.width as usize).enumerate() {
            let (Some(a), Some(b)) = (row.iter().position(|&m| m == LUMEN), row.iter().rposition(|&m| m == LUMEN))
            else {
                continue;
            };
            for u in [a, b] {
                let p = r.pixel(u, v);
                lo = lo.inf(&p);
                hi = hi.sup(&p);
            }
        }
    }
    if lo.x > hi.x {
        return None;
    }
    lo -= Vector3::repeat(margin_m);
    hi += Vector3::repeat(margin_m);
    let mut dims = [0usize; 3];
    for d in 0..3 {
        let n = ((hi[d] - lo[d]) / voxel_m).ceil().max(1.0);
        if n.is_nan() || n > MAX_VOXELS as f64 {
            return None;
        }
        dims[d] = n as usize;
    }
    let n_voxels = dims.iter().try_fold(1usize, |acc, &n| acc.checked_mul(n)).filter(|&n| n <= MAX_VOXELS)?;

    let mut sum = vec![0f32; n_voxels];
    let mut weight = vec![0f32; n_voxels];
    let box_hi = lo + Vector3::from(dims.map(|n| n as f64 * voxel_m));
    for (s, r) in slices.iter().zip(&rows) {
        for (v, row) in s.mask.chunks_exact(s.width as usize).enumerate() {
            let start = r.origin + r.dv * v as f64;
            let Some((u0, u1)) = clip_row(&start, &r.du, s.width as usize, &lo, &box_hi) else { continue };
            for (u, &m) in row.iter().enumerate().take(u1 + 1).skip(u0) {
                if m == UNOBSERVED {
                    continue;
                }
                let g = (start + r.du * u as f64 - lo) / voxel_m - Vector3::repeat(0.5);
                splat(&mut sum, &mut weight, dims, &g, if m == LUMEN { 1.0 } else { 0.0 });
            }
        }
    }

    let sigma_vox = sigma_m / voxel_m;
    if sigma_vox > 0.0 {
        let kernel = gaussian_kernel(sigma_vox);
        sum = blur(sum, dims, &kernel);
        weight = blur(weight, dims, &kernel);
    }
    let floor = weight.iter().fold(0f32, |m, &w| m.max(w)) * WEIGHT_FLOOR_FRACTION;
    let data: Vec<f32> = sum
        .iter()
        .zip(&weight)
        .map(|(&s, &w)| if w > floor && w > 0.0 { (s / w).clamp(0.0, 1.0) } else { 0.0 })
        .collect();

    Some(Volume {
        dims,
        spacing_m: [voxel_m; 3],
        t_base_volume: first.t_base_image * Isometry3::translation(lo.x, lo.y, lo.z),
        data: data.into(),
    })
}

/// A slice's pixel centres in the first slice's frame:
/// `origin + u du + v dv`.
struct SliceRows {
    origin: Point3<f64>,
    du: Vector3<f64>,
    dv: Vector3<f64>,
}

impl SliceRows {
    fn new(s: &MaskSlice, t_first_image: &Isometry3<f64>) -> SliceRows {
        let [sx, sy] = s.spacing_m;
        SliceRows {
            origin: t_first_image * Point3::new(0.5 * sx, 0.5 * sy, 0.0),
            du: t_first_image.rotation * Vector3::new(sx, 0.0, 0.0),
            dv: t_first_image.rotation * Vector3::new(0.0, sy, 0.0),
        }
    }

    fn pixel(&self, u: usize, v: usize) -> Point3<f64> {
        self.origin + self.du * u as f64 + self.dv * v as f64
    }
}

/// The columns `u0..=u1` of a row `start + u du` (u in 0..width) inside the
/// box `[lo, hi)`; `None` when the row misses it.
fn clip_row(
    start: &Point3<f64>,
    du: &Vector3<f64>,
    width: usize,
    lo: &Point3<f64>,
    hi: &Point3<f64>,
) -> Option<(usize, usize)> {
    let (mut a, mut b) = (0.0f64, width as f64 - 1.0);
    for d in 0..3 {
        if du[d].abs() < 1e-15 {
            if start[d] < lo[d] || start[d] >= hi[d] {
                return None;
            }
            continue;
        }
        let (t0, t1) = ((lo[d] - start[d]) / du[d], (hi[d] - start[d]) / du[d]);
        a = a.max(t0.min(t1));
        b = b.min(t0.max(t1));
    }
    let (u0, u1) = (a.ceil(), b.floor());
    (u0 <= u1 && b >= 0.0).then_some((u0.max(0.0) as usize, u1 as usize))
}

/// Adds `value` (and weight 1) trilinearly to the 8 voxels around the grid
/// position `g` (in voxel-centre coordinates: voxel `i`'s centre is at `i`).
fn splat(sum: &mut [f32], weight: &mut [f32], dims: [usize; 3], g: &Vector3<f64>, value: f32) {
    let base = g.map(f64::floor);
    let f = g - base;
    for dz in 0..2 {
        let k = base.z as i64 + dz;
        if k < 0 || k >= dims[2] as i64 {
            continue;
        }
        let wz = if dz == 0 { 1.0 - f.z } else { f.z };
        for dy in 0..2 {
            let j = base.y as i64 + dy;
            if j < 0 || j >= dims[1] as i64 {
                continue;
            }
            let wy = wz * if dy == 0 { 1.0 - f.y } else { f.y };
            for dx in 0..2 {
                let i = base.x as i64 + dx;
                if i < 0 || i >= dims[0] as i64 {
                    continue;
                }
                let w = (wy * if dx == 0 { 1.0 - f.x } else { f.x }) as f32;
                let c = i as usize + dims[0] * (j as usize + dims[1] * k as usize);
                sum[c] += w * value;
                weight[c] += w;
            }
        }
    }
}

/// A normalised Gaussian of standard deviation `sigma_vox` (voxels), cut at 3 σ.
fn gaussian_kernel(sigma_vox: f64) -> Vec<f32> {
    let r = (3.0 * sigma_vox).ceil().max(1.0) as i64;
    let w: Vec<f64> = (-r..=r).map(|t| (-(t * t) as f64 / (2.0 * sigma_vox * sigma_vox)).exp()).collect();
    let total: f64 = w.iter().sum();
    w.iter().map(|x| (x / total) as f32).collect()
}

/// The separable 3D convolution of `data` with `kernel` along x, y and z;
/// zero outside the grid (no observation there), which the normalised
/// convolution's ratio compensates.
fn blur(data: Vec<f32>, dims: [usize; 3], kernel: &[f32]) -> Vec<f32> {
    let [nx, ny, nz] = dims;
    let x = blur_axis(&data, kernel, ny * nz, nx, 1);
    let y = blur_axis(&x, kernel, nz, ny, nx);
    blur_axis(&y, kernel, 1, nz, nx * ny)
}

/// Convolution along one axis of a grid seen as `outer` blocks of `n` rows
/// of `stride` contiguous values: row `a` of the output is the kernel-weighted
/// sum of rows `a - r ..= a + r`, so the inner loop runs over contiguous
/// memory (except along x, where `stride` is 1).
fn blur_axis(src: &[f32], kernel: &[f32], outer: usize, n: usize, stride: usize) -> Vec<f32> {
    let r = kernel.len() / 2;
    let mut dst = vec![0f32; src.len()];
    for o in 0..outer {
        let block = o * n * stride;
        for a in 0..n {
            let out = block + a * stride;
            let lo = a.saturating_sub(r);
            let hi = (a + r).min(n - 1);
            for b in lo..=hi {
                let w = kernel[b + r - a];
                let inp = block + b * stride;
                if stride == 1 {
                    dst[out] += w * src[inp];
                } else {
                    for (d, s) in dst[out..out + stride].iter_mut().zip(&src[inp..inp + stride]) {
                        *d += w * s;
                    }
                }
            }
        }
    }
    dst
}

/// The 6 face neighbours of voxel index `at` in a grid of `dims` (none past an edge).
fn neighbours6([nx, ny, nz]: [usize; 3], at: usize) -> [Option<usize>; 6] {
    let (i, j, k) = (at % nx, (at / nx) % ny, at / (nx * ny));
    [
        (i > 0).then(|| at - 1),
        (i + 1 < nx).then(|| at + 1),
        (j > 0).then(|| at - nx),
        (j + 1 < ny).then(|| at + nx),
        (k > 0).then(|| at - nx * ny),
        (k + 1 < nz).then(|| at + nx * ny),
    ]
}

/// The volume with only its largest lumen kept: the largest 6-connected
/// group of voxels at or above `level`, every other voxel set to 0. A vessel
/// tree is one connected lumen; what a per-image segmentation mistakes for
/// lumen elsewhere (hypoechoic fat under the skin, a shadow) is scattered
/// in small groups that do not reach it. `None` when no voxel is lumen.
pub fn keep_largest_lumen(v: &Volume, level: f32) -> Option<Volume> {
    let [nx, ny, nz] = v.dims;
    let n = nx * ny * nz;
    if v.data.len() != n {
        return None;
    }
    let mut label = vec![0u32; n];
    let mut sizes = vec![0usize];
    let mut stack = Vec::new();
    for start in 0..n {
        if label[start] != 0 || v.data[start] < level {
            continue;
        }
        let id = sizes.len() as u32;
        sizes.push(0);
        label[start] = id;
        stack.push(start);
        while let Some(at) = stack.pop() {
            sizes[id as usize] += 1;
            for b in neighbours6(v.dims, at).into_iter().flatten() {
                if label[b] == 0 && v.data[b] >= level {
                    label[b] = id;
                    stack.push(b);
                }
            }
        }
    }
    let largest = (1..sizes.len()).max_by_key(|&l| sizes[l])? as u32;
    // Keep the largest group's voxels and their sub-level neighbours' values
    // (the iso-surface interpolates across them); zero the rest.
    let data: Vec<f32> = (0..n)
        .map(|at| {
            if label[at] == largest {
                return v.data[at];
            }
            if label[at] != 0 {
                return 0.0;
            }
            let touches = neighbours6(v.dims, at).into_iter().flatten().any(|b| label[b] == largest);
            if touches { v.data[at] } else { 0.0 }
        })
        .collect();
    Some(Volume { dims: v.dims, spacing_m: v.spacing_m, t_base_volume: v.t_base_volume, data: data.into() })
}

/// The iso-surface of `v` at `level` as points: wherever the level is
/// crossed between two neighbouring voxel centres (along x, y or z), the
/// linearly interpolated crossing, in the base frame. Sub-voxel accurate;
/// the points are not evenly spaced (denser where the surface is oblique to
/// the grid). Empty for a malformed volume.
pub fn surface_points(v: &Volume, level: f32) -> Vec<Point3<f64>> {
    if !volume_is_valid(v) || !level.is_finite() {
        return vec![];
    }
    let [nx, ny, nz] = v.dims;
    let s = v.spacing_m;
    let steps = [
        (1, Vector3::new(s[0], 0.0, 0.0)),
        (nx, Vector3::new(0.0, s[1], 0.0)),
        (nx * ny, Vector3::new(0.0, 0.0, s[2])),
    ];
    let mut out = Vec::new();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let c = i + nx * (j + ny * k);
                let a = v.data[c];
                let can = [i + 1 < nx, j + 1 < ny, k + 1 < nz];
                for (d, &(step, offset)) in steps.iter().enumerate() {
                    if !can[d] {
                        continue;
                    }
                    let b = v.data[c + step];
                    if (a >= level) != (b >= level) {
                        let t = f64::from((level - a) / (b - a));
                        out.push(v.t_base_volume * (local_centre(s, i, j, k) + offset * t));
                    }
                }
            }
        }
    }
    out
}

/// The centres of the voxels whose value is at least `level`, in the base
/// frame. Empty for a malformed volume.
pub fn inside_points(v: &Volume, level: f32) -> Vec<Point3<f64>> {
    if !volume_is_valid(v) {
        return vec![];
    }
    let [nx, ny, _] = v.dims;
    v.data
        .iter()
        .enumerate()
        .filter(|(_, x)| **x >= level)
        .map(|(c, _)| voxel_centre(v, c % nx, (c / nx) % ny, c / (nx * ny)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, UnitQuaternion};
    use std::time::Instant;

    const R: f64 = 3.5e-3;
    const PX: f64 = 1e-4;

    /// A mask rasterised from `inside` at each pixel centre of an image posed at `pose`.
    fn rasterise(pose: Isometry3<f64>, w: u32, h: u32, inside: &dyn Fn(&Point3<f64>) -> bool) -> MaskSlice {
        let mut mask = vec![0u8; (w * h) as usize];
        for v in 0..h {
            for u in 0..w {
                let p = pose * Point3::new((u as f64 + 0.5) * PX, (v as f64 + 0.5) * PX, 0.0);
                mask[(v * w + u) as usize] = u8::from(inside(&p));
            }
        }
        MaskSlice::new(pose, w, h, [PX, PX], mask.into()).unwrap()
    }

    /// Image frame: columns along base y, rows along base -z (depth), normal
    /// along -x; rotated by `tilt` about the image's depth axis; top-left at `corner`.
    fn transverse_pose(corner: Vector3<f64>, tilt_rad: f64) -> Isometry3<f64> {
        let r = Rotation3::from_basis_unchecked(&[Vector3::y(), -Vector3::z(), -Vector3::x()]);
        let tilt = Rotation3::from_axis_angle(&Vector3::y_axis(), tilt_rad);
        Isometry3::from_parts(corner.into(), UnitQuaternion::from_rotation_matrix(&(r * tilt)))
    }

    /// The tube axis at depth 10 mm: the straight one along x through (0, 0, -10 mm).
    fn straight_distance(p: &Point3<f64>) -> f64 {
        (p.y * p.y + (p.z + 0.01) * (p.z + 0.01)).sqrt()
    }

    /// An arc of radius 30 mm in the plane z = -10 mm, through (0, 0, -10 mm), centre (0, 30 mm, -10 mm).
    fn arc_distance(p: &Point3<f64>) -> f64 {
        let q = Vector3::new(p.x, p.y - 0.03, p.z + 0.01);
        let planar = (q.x * q.x + q.y * q.y).sqrt();
        ((planar - 0.03).powi(2) + q.z * q.z).sqrt()
    }

    fn median(mut x: Vec<f64>) -> f64 {
        x.sort_by(f64::total_cmp);
        x[x.len() / 2]
    }

    /// Sweeps along x from -12 to +12 mm every 0.5 mm, images 16 x 18 mm.
    fn sweep(tilt_rad: f64, distance: &dyn Fn(&Point3<f64>) -> f64) -> Vec<MaskSlice> {
        (0..=48)
            .map(|n| {
                let x = -0.012 + n as f64 * 5e-4;
                // The tube's axis (depth 10 mm, column 8 mm) crosses every image at x.
                let corner = Vector3::new(x - 0.008 * tilt_rad.tan(), -0.008, 0.0);
                rasterise(transverse_pose(corner, tilt_rad), 160, 180, &|p| distance(p) < R)
            })
            .collect()
    }

    /// (median, 90th percentile) surface error over the sweep's interior (|x| < 9 mm).
    fn surface_error(v: &Volume, distance: &dyn Fn(&Point3<f64>) -> f64) -> (f64, f64, usize) {
        let e: Vec<f64> =
            surface_points(v, 0.5).iter().filter(|p| p.x.abs() < 0.009).map(|p| (distance(p) - R).abs()).collect();
        let n = e.len();
        let mut s = e.clone();
        s.sort_by(f64::total_cmp);
        (median(e), s[n * 9 / 10], n)
    }

    #[test]
    fn straight_tube_transverse_and_oblique_sweeps() {
        for tilt in [0.0, 30f64.to_radians()] {
            let slices = sweep(tilt, &straight_distance);
            let v = reconstruct(&slices, 2.5e-4, 4e-4, 1e-3).unwrap();
            let (med, p90, n) = surface_error(&v, &straight_distance);
            eprintln!(
                "straight tube, tilt {:.0} deg: {n} surface points, error median {:.3} mm, p90 {:.3} mm, dims {:?}",
                tilt.to_degrees(),
                med * 1e3,
                p90 * 1e3,
                v.dims
            );
            assert!(n > 1000);
            assert!(med < 2e-4 && p90 < 3e-4, "median {med}, p90 {p90}");
            // The grid is the first image's frame: its x (columns) spans the
            // tube's diameter over cos(tilt), its z the sweep, plus margins.
            let ext = v.dims.map(|n| n as f64 * 2.5e-4);
            // (The images are parallel, 0.5 mm apart along x, and the
            // columns are tilted toward x.)
            let want_x = 2.0 * R / tilt.cos() + 0.024 * tilt.sin() + 2e-3;
            let want_y = 2.0 * R + 2e-3;
            let want_z = 0.024 * tilt.cos() + 2e-3;
            for (got, want) in ext.iter().zip([want_x, want_y, want_z]) {
                assert!((got - want).abs() < 5e-4, "extent {ext:?} want {want_x} {want_y} {want_z}");
            }
            // The lumen reaches the first and last images and does not spill
            // much farther than the smoothing (2.4 sigma at the weight floor).
            let inside = inside_points(&v, 0.5);
            let (lo, hi) = crate::planning::spatial::bounds(&inside).unwrap();
            let reach = R * tilt.tan();
            assert!(lo.x > -0.012 - reach - 1.2e-3 && lo.x < -0.012 - reach + 0.2e-3, "{lo}");
            assert!(hi.x < 0.012 + reach + 1.2e-3 && hi.x > 0.012 + reach - 0.2e-3, "{hi}");
            assert!((lo.y + R).abs() < 3e-4 && (hi.y - R).abs() < 3e-4 && (lo.z + 0.01 + R).abs() < 3e-4);
        }
    }

    #[test]
    fn curved_tube_transverse_sweep() {
        let slices = sweep(0.0, &arc_distance);
        let v = reconstruct(&slices, 2.5e-4, 4e-4, 1e-3).unwrap();
        let (med, p90, n) = surface_error(&v, &arc_distance);
        eprintln!("curved tube: {n} surface points, error median {:.3} mm, p90 {:.3} mm", med * 1e3, p90 * 1e3);
        assert!(n > 1000);
        assert!(med < 2e-4 && p90 < 3e-4, "median {med}, p90 {p90}");
        // The inside voxels follow the arc: every one within the radius (plus a voxel).
        let worst = inside_points(&v, 0.5).iter().filter(|p| p.x.abs() < 0.010).map(arc_distance).fold(0.0, f64::max);
        assert!(worst < R + 2.5e-4, "{worst}");
    }

    #[test]
    fn unobserved_pixels_are_no_observation() {
        let slices = sweep(0.0, &straight_distance);
        let v = reconstruct(&slices, 2.5e-4, 4e-4, 1e-3).unwrap();
        // The middle image again, seen through a decoupled face: all of it
        // unobserved. It changes nothing.
        let mid = &slices[slices.len() / 2];
        let blind = MaskSlice { mask: vec![UNOBSERVED; mid.mask.len()].into(), ..mid.clone() };
        let mut with_blind = slices.clone();
        with_blind.push(blind.clone());
        assert_eq!(reconstruct(&with_blind, 2.5e-4, 4e-4, 1e-3).unwrap(), v);
        // As background instead, it would have cut the lumen there.
        let mut with_background = slices.clone();
        with_background.push(MaskSlice { mask: vec![0; mid.mask.len()].into(), ..blind });
        assert_ne!(reconstruct(&with_background, 2.5e-4, 4e-4, 1e-3).unwrap(), v);
    }

    #[test]
    fn degenerate_inputs() {
        assert!(reconstruct(&[], 2.5e-4, 4e-4, 1e-3).is_none());
        let empty = rasterise(Isometry3::identity(), 10, 10, &|_| false);
        assert!(reconstruct(std::slice::from_ref(&empty), 2.5e-4, 4e-4, 1e-3).is_none());
        let full = rasterise(Isometry3::identity(), 10, 10, &|_| true);
        assert!(reconstruct(std::slice::from_ref(&full), 0.0, 4e-4, 1e-3).is_none());
        assert!(reconstruct(std::slice::from_ref(&full), 1e-9, 4e-4, 1.0).is_none(), "too many voxels");
        let bad = MaskSlice { mask: vec![1u8; 3].into(), ..full.clone() };
        assert!(reconstruct(&[full.clone(), bad], 2.5e-4, 4e-4, 1e-3).is_none());
        // One image, no smoothing: a single layer of voxels, all lumen.
        let v = reconstruct(std::slice::from_ref(&full), 1e-4, 0.0, 0.0).unwrap();
        assert_eq!(v.dims[2], 1);
        assert!(inside_points(&v, 0.5).len() >= 81);
        let malformed = Volume { data: vec![0.0; 3].into(), ..v };
        assert!(surface_points(&malformed, 0.5).is_empty() && inside_points(&malformed, 0.5).is_empty());
    }

    /// A realistic sweep (150 images of 388 x 510 pixels, 0.1 mm, every 0.4 mm):
    /// prints the time; `cargo test --release -- --ignored timing` to measure.
    #[test]
    #[ignore]
    fn timing_reconstruct() {
        let slices: Vec<MaskSlice> = (0..150)
            .map(|n| {
                let corner = Vector3::new(-0.03 + n as f64 * 4e-4, -0.0194, 0.0);
                rasterise(transverse_pose(corner, 0.0), 388, 510, &|p| straight_distance(p) < R)
            })
            .collect();
        let t = Instant::now();
        let v = reconstruct(&slices, 2.5e-4, 4e-4, 1e-3).unwrap();
        eprintln!("reconstruct 150 x 388 x 510: {:.0} ms, dims {:?}", t.elapsed().as_secs_f64() * 1e3, v.dims);
        let t = Instant::now();
        let s = surface_points(&v, 0.5);
        eprintln!("surface_points: {} points in {:.0} ms", s.len(), t.elapsed().as_secs_f64() * 1e3);
    }
}
