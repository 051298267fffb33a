//! Tissue mechanics under the probe: a quasi-static elastic half-space loaded
//! by the probe face, in plane strain across the array.
//!
//! The face is cut into [`GROUPS`] strips across the array; strip j presses
//! the surface in by its own indentation delta_j (its penetration below the
//! undeformed surface). The vertical displacement at lateral position x and
//! depth d is the superposition of uniform strip loads (Boussinesq/Flamant,
//! plane strain), whose shape is the angle the strip subtends from (x, d):
//!
//! ```text
//! u(x, d) = sum_j delta_j K_j(x, d),  K_j = (atan((c_j + h - x) / d) - atan((c_j - h - x) / d)) / pi
//! ```
//!
//! so u equals the indentation at the face and decays as the strip's angle
//! shrinks with depth. The same kernel times the contact pressure gives the
//! vertical stress that squeezes vessels: a vein flattens shut once that
//! stress exceeds its pressure plus a collapse pressure; an artery, whose
//! pressure is far higher, only flattens a little. Lateral displacement and
//! layer-dependent stiffness are left out: the vertical field is what moves
//! structures in a transverse image.

use nalgebra::{Isometry3, Point3};

use super::phantom::Phantom;
use super::scenario::{ProbeSpec, TissueSpec, VesselKind};

/// Strips across the face.
pub const GROUPS: usize = 8;

/// The deformation under the probe at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Deformation {
    /// Per strip: indentation below the undeformed surface, m (>= 0).
    delta_m: [f64; GROUPS],
    /// Per strip: its centre across the array, probe frame, m.
    center_m: [f64; GROUPS],
    half_width_m: f64,
    /// Mean contact pressure under the loaded face, Pa.
    pub pressure_pa: f64,
}

/// The fraction of a strip's load felt at a point, from the angles
/// atan(dx / d) of the strip's two edges seen from it (dx the edge's
/// lateral offset, d the point's depth).
#[inline]
fn strip(angle_lo: f64, angle_hi: f64) -> f64 {
    (angle_hi - angle_lo) / std::f64::consts::PI
}

impl Default for Deformation {
    fn default() -> Self {
        Deformation::none()
    }
}

impl Deformation {
    /// No load: nothing moves.
    pub fn none() -> Deformation {
        Deformation { delta_m: [0.0; GROUPS], center_m: [0.0; GROUPS], half_width_m: 0.0, pressure_pa: 0.0 }
    }

    /// The field for a probe at `t_phantom_probe` pressing with `normal_force_n`.
    pub fn new(phantom: &Phantom, t_phantom_probe: &Isometry3<f64>, probe: &ProbeSpec, normal_force_n: f64) -> Self {
        let w = probe.width_m;
        let half = w / (2 * GROUPS) as f64;
        let mut d = Deformation::none();
        d.half_width_m = half;
        let mut loaded = 0;
        for j in 0..GROUPS {
            let x = -w / 2.0 + (2 * j + 1) as f64 * half;
            d.center_m[j] = x;
            let face = t_phantom_probe * Point3::new(x, 0.0, 0.0);
            let pen = phantom.penetration(&face).map_or(0.0, |(p, _)| p.max(0.0));
            d.delta_m[j] = pen;
            if pen > 0.0 {
                loaded += 1;
            }
        }
        if loaded > 0 && normal_force_n > 0.0 {
            let area = loaded as f64 * 2.0 * half * probe.face_thickness_m.max(1e-3);
            d.pressure_pa = normal_force_n / area;
        }
        d
    }

    /// Whether anything is displaced.
    pub fn is_loaded(&self) -> bool {
        self.delta_m.iter().any(|&v| v > 0.0)
    }

    /// The deepest indentation under the face, m.
    pub fn max_indentation(&self) -> f64 {
        self.delta_m.iter().copied().fold(0.0, f64::max)
    }

    /// Indentation of the surface under lateral position x (probe frame), m.
    pub fn indentation_at(&self, x: f64) -> f64 {
        let j = ((x + GROUPS as f64 * self.half_width_m) / (2.0 * self.half_width_m)).floor();
        if j < 0.0 || j >= GROUPS as f64 { 0.0 } else { self.delta_m[j as usize] }
    }

    /// The loaded strips' kernels at (x, d), each weighted by `weight` of its
    /// indentation.
    fn superpose(&self, x: f64, d: f64, weight: impl Fn(f64) -> f64) -> f64 {
        let h = self.half_width_m;
        let d = d.max(1e-5);
        // Neighbouring loaded strips share an edge: its angle is taken once
        // when the two ratios are the same number (the sum is bit for bit
        // what it was with an atan per edge).
        let mut last_hi: Option<(f64, f64)> = None;
        let mut sum = 0.0;
        for j in 0..GROUPS {
            if self.delta_m[j] > 0.0 {
                let c = self.center_m[j] - x;
                let lo_ratio = (c - h) / d;
                let lo = match last_hi {
                    Some((ratio, angle)) if ratio.to_bits() == lo_ratio.to_bits() => angle,
                    _ => lo_ratio.atan(),
                };
                let hi_ratio = (c + h) / d;
                let hi = hi_ratio.atan();
                last_hi = Some((hi_ratio, hi));
                sum += weight(self.delta_m[j]) * strip(lo, hi);
            }
        }
        sum
    }

    /// Downward displacement of the tissue at lateral x and depth `d` below
    /// the undeformed surface, m.
    pub fn displacement(&self, x: f64, d: f64) -> f64 {
        self.superpose(x, d, |delta| delta)
    }

    /// Vertical stress at lateral x and depth d, Pa: every loaded strip
    /// carries the mean contact pressure.
    pub fn stress(&self, x: f64, d: f64) -> f64 {
        if self.pressure_pa <= 0.0 {
            return 0.0;
        }
        self.pressure_pa * self.superpose(x, d, |_| 1.0)
    }

    /// For a pixel at image depth `z_img` (from the face) and lateral x: how
    /// far above it (toward the face, along the beam) its tissue sat before
    /// the probe pressed, m. A point at rigid probe-frame depth z_mat shows at
    /// z_img = z_mat + shift.
    pub fn shift(&self, x: f64, z_img: f64) -> f64 {
        let pen = self.indentation_at(x);
        // Depth below the undeformed surface: z_img - shift + pen; one
        // fixed-point step from shift = displacement at z_img is enough (the
        // kernel is smooth on the millimetre scale of a shift).
        let s0 = self.displacement(x, z_img.max(0.0));
        self.displacement(x, (z_img - s0 + pen).max(0.0))
    }

    /// Where a tissue point at rigid probe-frame depth `z_mat` shows in the
    /// image, m from the face.
    pub fn image_depth(&self, x: f64, z_mat: f64) -> f64 {
        let pen = self.indentation_at(x);
        z_mat + self.displacement(x, (z_mat + pen).max(0.0))
    }
}

/// How a vessel's lumen is squeezed by the external stress `stress_pa`:
/// (lateral, vertical) semi-axes over the radius. `arterial_pressure_pa` is
/// the artery's pressure at this instant.
pub fn squeeze(kind: VesselKind, stress_pa: f64, arterial_pressure_pa: f64, tissue: &TissueSpec) -> (f64, f64) {
    let vertical = match kind {
        VesselKind::Vein => {
            let over = stress_pa - tissue.venous_pressure_pa;
            (1.0 - over / tissue.vein_collapse_pa.max(1.0)).clamp(0.06, 1.0)
        }
        // A transmural pressure that stays positive: a few per cent of flattening.
        VesselKind::Artery => 1.0 - 0.15 * (stress_pa / arterial_pressure_pa.max(1.0)).clamp(0.0, 1.0),
    };
    // The wall keeps its length: a flattened lumen widens, up to pi/2 of the
    // radius when shut.
    let lateral = 1.0 + (std::f64::consts::FRAC_PI_2 - 1.0) * (1.0 - vertical) / 0.94;
    (lateral, vertical)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pressed(delta: f64) -> Deformation {
        let mut d = Deformation::none();
        d.half_width_m = 0.038 / (2 * GROUPS) as f64;
        for j in 0..GROUPS {
            d.center_m[j] = -0.019 + (2 * j + 1) as f64 * d.half_width_m;
            d.delta_m[j] = delta;
        }
        d.pressure_pa = 5.0 / (0.038 * 0.008);
        d
    }

    #[test]
    fn displacement_equals_the_indentation_at_the_face_and_decays_with_depth() {
        let d = pressed(0.004);
        assert!((d.displacement(0.0, 0.0) - 0.004).abs() < 1e-5);
        // Under the centre of a 38 mm strip at 19 mm the strip subtends 90 deg: half.
        assert!((d.displacement(0.0, 0.019) - 0.002).abs() < 1e-5, "{}", d.displacement(0.0, 0.019));
        assert!(d.displacement(0.0, 0.05) < d.displacement(0.0, 0.02));
        // A structure 19 mm below the undeformed surface shows 4 - 2 = 2 mm
        // shallower than it lay (the face went 4 mm in, the tissue 2 mm down).
        let z_mat = 0.019 - 0.004;
        assert!((d.image_depth(0.0, z_mat) - (z_mat + 0.002)).abs() < 1e-4);
        // shift inverts image_depth.
        let z_img = d.image_depth(0.0, z_mat);
        assert!((z_img - d.shift(0.0, z_img) - z_mat).abs() < 2e-4);
    }

    #[test]
    fn the_vein_shuts_above_its_collapse_pressure_and_the_artery_stays_open() {
        let t = TissueSpec::default();
        let (_, open) = squeeze(VesselKind::Vein, 1000.0, 12_000.0, &t);
        assert_eq!(open, 1.0);
        let (lat, shut) = squeeze(VesselKind::Vein, t.venous_pressure_pa + t.vein_collapse_pa + 100.0, 12_000.0, &t);
        assert!(shut < 0.1 && lat > 1.5, "{shut} {lat}");
        let (_, artery) = squeeze(VesselKind::Artery, 16_000.0, 12_000.0, &t);
        assert!(artery > 0.8, "{artery}");
    }
}
