//! Shared machinery of B-mode and Doppler synthesis: the image plane placed in
//! the phantom, per-column tissue intervals (parry ray casts, one per column
//! instead of per pixel), and the vessel / inclusion maps rasterised into
//! reusable buffers (no per-pixel allocation).

use nalgebra::{Isometry3, Point3, Vector3};

use super::phantom::{Phantom, segment_distance};
use super::scenario::ProbeSpec;
use crate::ImageGeometry;

/// Per-pixel maps of the current image plane, reused between frames.
#[derive(Debug, Clone, Default)]
pub struct PlaneMaps {
    pub width: usize,
    pub height: usize,
    /// Per column: first and last tissue row (fractional, rows); empty when
    /// the column sees no tissue.
    pub col_rows: Vec<(f64, f64)>,
    /// Per column: acoustically coupled (face within the gel gap of the surface).
    pub coupled: Vec<bool>,
    /// Per pixel: distance to the nearest lumen boundary, m (< 0 inside).
    pub vessel_sd: Vec<f32>,
    /// Per pixel: distance from the centreline over the lumen radius.
    pub vessel_rel: Vec<f32>,
    /// Per pixel: 1 + index of that vessel, 0 for none nearby.
    pub vessel_id: Vec<u8>,
    /// Per pixel: echogenicity factor of inclusions (1 outside).
    pub inclusion_echo: Vec<f32>,
    /// Pixel (0, 0) centre and the steps per column / row, phantom frame.
    pub p00: Point3<f64>,
    pub du: Vector3<f64>,
    pub dv: Vector3<f64>,
}

pub fn geometry(spec: &ProbeSpec) -> ImageGeometry {
    ImageGeometry {
        width_px: spec.width_px,
        height_px: spec.height_px,
        spacing_m: [spec.width_m / spec.width_px as f64, spec.depth_m / spec.height_px as f64],
        width_m: spec.width_m,
        depth_m: spec.depth_m,
    }
}

/// Margin beyond the wall band rasterised around a vessel, m.
const NEAR: f64 = 0.2e-3;

impl PlaneMaps {
    /// Recompute all maps for a probe at `t_phantom_probe`; `coupled` comes
    /// from the contact model (one flag per column).
    pub fn update(&mut self, phantom: &Phantom, spec: &ProbeSpec, t_phantom_probe: &Isometry3<f64>, coupled: &[bool]) {
        let g = geometry(spec);
        let (w, h) = (g.width_px as usize, g.height_px as usize);
        let n = w * h;
        self.width = w;
        self.height = h;
        self.vessel_sd.clear();
        self.vessel_sd.resize(n, f32::INFINITY);
        self.vessel_rel.clear();
        self.vessel_rel.resize(n, f32::INFINITY);
        self.vessel_id.clear();
        self.vessel_id.resize(n, 0);
        self.inclusion_echo.clear();
        self.inclusion_echo.resize(n, 1.0);
        self.coupled.clear();
        self.coupled.extend((0..w).map(|u| coupled.get(u).copied().unwrap_or(false)));

        let [sx, sy] = g.spacing_m;
        let rot = t_phantom_probe.rotation;
        self.p00 = t_phantom_probe * g.pixel_to_probe(0.0, 0.0);
        self.du = rot * Vector3::new(sx, 0.0, 0.0);
        self.dv = rot * Vector3::new(0.0, 0.0, sy);
        let beam = rot * Vector3::z();

        // One ray per column through the tissue (parry).
        self.col_rows.clear();
        let max = g.depth_m + 0.01;
        for u in 0..w {
            let face = t_phantom_probe * Point3::new((u as f64 + 0.5) * sx - g.width_m / 2.0, 0.0, 0.0);
            let rows = match phantom.ray_interval(&face, &beam, max) {
                Some((t0, t1)) => (t0 / sy - 0.5, t1 / sy - 0.5),
                None => (1.0, 0.0),
            };
            self.col_rows.push(rows);
        }

        let t_probe_phantom = t_phantom_probe.inverse();
        let to_px = |x: f64, z: f64| ((x + g.width_m / 2.0) / sx - 0.5, z / sy - 0.5);
        // At most 254 vessels (checked when the phantom is built), so k + 1 fits a u8.
        for (k, vessel) in phantom.vessels.iter().enumerate().take(254) {
            let pts: Vec<Point3<f64>> = vessel.points.iter().map(|p| t_probe_phantom * p).collect();
            for s in 0..pts.len() - 1 {
                let (a, b) = (pts[s], pts[s + 1]);
                let (ra, rb) = (vessel.radii[s], vessel.radii[s + 1]);
                let reach = ra.max(rb) + vessel.wall + NEAR;
                // Clip the segment to the slab |y| <= reach around the plane.
                let (mut t0, mut t1) = (0.0f64, 1.0f64);
                let dy = b.y - a.y;
                if dy.abs() < 1e-15 {
                    if a.y.abs() > reach {
                        continue;
                    }
                } else {
                    let ta = (-reach - a.y) / dy;
                    let tb = (reach - a.y) / dy;
                    t0 = t0.max(ta.min(tb));
                    t1 = t1.min(ta.max(tb));
                    if t0 > t1 {
                        continue;
                    }
                }
                let c0 = a + (b - a) * t0;
                let c1 = a + (b - a) * t1;
                let (u0, v0) = to_px(c0.x.min(c1.x) - reach, c0.z.min(c1.z) - reach);
                let (u1, v1) = to_px(c0.x.max(c1.x) + reach, c0.z.max(c1.z) + reach);
                let Some((u0, u1)) = clamp_range(u0, u1, w) else { continue };
                let Some((v0, v1)) = clamp_range(v0, v1, h) else { continue };
                for v in v0..=v1 {
                    let z = (v as f64 + 0.5) * sy;
                    for u in u0..=u1 {
                        let x = (u as f64 + 0.5) * sx - g.width_m / 2.0;
                        let (t, d) = segment_distance(&a, &b, &Point3::new(x, 0.0, z));
                        let r = ra + (rb - ra) * t;
                        let sd = (d - r) as f32;
                        let i = v * w + u;
                        if sd < self.vessel_sd[i] {
                            self.vessel_sd[i] = sd;
                            self.vessel_rel[i] = (d / r) as f32;
                            self.vessel_id[i] = (k + 1) as u8;
                        }
                    }
                }
            }
        }

        for inc in &phantom.inclusions {
            let t_probe_inc = t_probe_phantom * inc.t_phantom_inclusion;
            let c = t_probe_inc.translation.vector;
            let m = inc.semi_axes.max();
            if c.y.abs() > m {
                continue;
            }
            let (u0, v0) = to_px(c.x - m, c.z - m);
            let (u1, v1) = to_px(c.x + m, c.z + m);
            let (Some((u0, u1)), Some((v0, v1))) = (clamp_range(u0, u1, w), clamp_range(v0, v1, h)) else {
                continue;
            };
            let inv = t_probe_inc.inverse();
            let a = inc.semi_axes;
            for v in v0..=v1 {
                let z = (v as f64 + 0.5) * sy;
                for u in u0..=u1 {
                    let x = (u as f64 + 0.5) * sx - g.width_m / 2.0;
                    let q = inv * Point3::new(x, 0.0, z);
                    let s = (q.x / a.x).powi(2) + (q.y / a.y).powi(2) + (q.z / a.z).powi(2);
                    if s < 1.0 {
                        // Soft 10 % rim so the boundary is not a hard step.
                        let edge = ((1.0 - s) / 0.1).min(1.0);
                        let e = (1.0 + (inc.echogenicity - 1.0) * edge) as f32;
                        let i = v * w + u;
                        self.inclusion_echo[i] = self.inclusion_echo[i].min(e);
                    }
                }
            }
        }
    }
}

/// Integer pixel range [ceil(a), floor(b)] clipped to [0, n).
fn clamp_range(a: f64, b: f64, n: usize) -> Option<(usize, usize)> {
    if !(a.is_finite() && b.is_finite()) || n == 0 {
        return None;
    }
    let lo = a.ceil().max(0.0);
    let hi = b.floor().min(n as f64 - 1.0);
    (hi >= lo).then_some((lo as usize, hi as usize))
}

/// Rayleigh-distributed amplitudes of mean 1, indexed by a byte.
pub fn rayleigh_lut() -> [f32; 256] {
    let mut lut = [0.0f32; 256];
    let norm = (std::f64::consts::PI / 2.0).sqrt();
    for (i, v) in lut.iter_mut().enumerate() {
        let u = (i as f64 + 0.5) / 256.0;
        *v = ((-2.0 * (1.0 - u).ln()).sqrt() / norm) as f32;
    }
    lut
}
