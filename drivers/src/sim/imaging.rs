//! Shared machinery of B-mode and Doppler synthesis: the image plane placed in
//! the phantom, per-column tissue intervals (parry ray casts, one per column
//! instead of per pixel), coupling, layers and bones, the tissue deformation
//! under the probe ([`super::tissue`]), and the vessel / inclusion maps
//! rasterised into reusable buffers (no per-pixel allocation). Vessels are
//! drawn where the deformed tissue puts them, with their lumen pulsing
//! ([`super::flow`]) and squeezed by the stress under the probe.

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d_f64::shape::Segment;
use rayon::prelude::*;

use super::catheter::CatheterEcho;
use super::flow;
use super::isa::{Isa, compiled_for_isa};
use super::phantom::{Bone, Inclusion, Phantom, Vessel};
use super::scenario::{ProbeSpec, TissueSpec};
use super::tissue::{self, Deformation};
use crate::ImageGeometry;

/// What a frame is synthesised from besides the pose: the instant (for the
/// pulse) and the state of the contact (for the deformation and coupling).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameState {
    pub t_s: f64,
    /// Normal contact force, N.
    pub normal_force_n: f64,
    /// Coupling gap of the gel film now (it thins over a long scan), m.
    pub coupling_gap_m: f64,
    /// Probe velocity over the tissue, probe frame, m/s (flash artefacts).
    pub velocity_probe: Vector3<f64>,
    /// A catheter in the phantom (its echo), phantom frame.
    pub catheter: Option<CatheterEcho>,
}

/// Per pixel: the nearest vessel and where the pixel lies in its lumen.
#[derive(Debug, Clone, Default)]
pub struct VesselMap {
    /// Distance to the nearest lumen boundary, m (< 0 inside).
    pub sd: Vec<f32>,
    /// Distance from the centreline over the lumen radius.
    pub rel: Vec<f32>,
    /// 1 + index of that vessel, 0 for none nearby.
    pub id: Vec<u8>,
    /// The vessel's segment there.
    pub seg: Vec<u16>,
    /// The wall's thickness there, m: it varies around the vessel and along
    /// it (an eccentric intima-media), as healthy and diseased walls do.
    pub wall: Vec<f32>,
    /// How squarely the beam meets the wall there, 0 (grazing) to 255 (normal):
    /// walls reflect specularly, so lateral walls are dim.
    pub facing: Vec<u8>,
}

impl VesselMap {
    /// Size every map for `n` pixels; the bands that draw them start from
    /// [`VesselRows::clear`], so nothing is written twice.
    fn resize(&mut self, n: usize) {
        self.sd.resize(n, f32::INFINITY);
        self.rel.resize(n, f32::INFINITY);
        self.id.resize(n, 0);
        self.seg.resize(n, 0);
        self.facing.resize(n, 0);
        self.wall.resize(n, 0.0);
    }
}

/// Per-pixel maps of the current image plane, reused between frames.
#[derive(Debug, Clone, Default)]
pub struct PlaneMaps {
    /// What the vessel maps' pixel loop is compiled for.
    pub isa: Isa,
    pub width: usize,
    pub height: usize,
    /// Per column: where the tissue starts along the beam before deformation
    /// (negative when the face is pressed in), m from the face.
    pub col_entry_m: Vec<f32>,
    /// Per column: depth below the surface where the fat ends and the fascia
    /// starts, m.
    pub col_fat_m: Vec<f32>,
    /// Per column: waviness of the fat septa there, m (they run roughly
    /// parallel to the skin).
    pub col_septa_m: Vec<f32>,
    /// Per column: depths below the surface of the intermuscular septa there,
    /// m (infinite where a septum does not reach).
    pub col_septa_deep_m: Vec<[f32; MAX_SEPTA]>,
    /// Per column: where a bone starts along the beam (rigid), m; infinite
    /// when the beam meets none.
    pub col_bone_m: Vec<f32>,
    /// Per column: acoustic coupling, 0 (air) to 1 (pressed in).
    pub coupling: Vec<f32>,
    /// Per pixel: how far above the pixel its tissue lay before the probe
    /// pressed (the deformation), m.
    pub shift_m: Vec<f32>,
    /// The vessels in the image plane (B-mode).
    pub vessels: VesselMap,
    /// The vessels where the colour lines look: steered out of the plane by
    /// the Doppler steering angle, the colour samples the tissue at
    /// elevation `depth * tan(steer)` (shown at its depth in the image).
    pub doppler_vessels: VesselMap,
    /// Per pixel: echogenicity factor of inclusions (1 outside).
    pub inclusion_echo: Vec<f32>,
    /// Per pixel: the catheter's echo, added to the echo after the lumen's
    /// (its shadow goes into `inclusion_echo`); empty when no catheter
    /// crosses the slab.
    pub catheter_echo: Vec<f32>,
    /// Per vessel and segment: cosine between the flow direction and a
    /// Doppler beam steered out of the plane by the probe's steering angle
    /// (positive: flow toward the probe).
    pub flow_cos: Vec<Vec<f32>>,
    /// Whether `doppler_vessels` belong to this plane (drawn when a colour
    /// frame first needs them: most B-mode frames have no colour partner).
    pub doppler_ready: bool,
    t_probe_phantom: Isometry3<f64>,
    /// Arterial pressure phase of this frame, 0 (diastole) .. 1 (systole).
    pub pressure: f64,
    pub deformation: Deformation,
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

/// Margin beyond the wall band rasterised around a vessel, m: the widest
/// blur of a boundary (twice the lateral cell away from the focus).
const NEAR: f64 = 0.8e-3;
/// The deformation field is evaluated on a grid this coarse (columns, rows)
/// and interpolated: it varies on the scale of millimetres.
const SHIFT_GRID: (usize, usize) = (16, 24);
/// Width over which a coupling edge fades across the array, m.
const COUPLING_EDGE_M: f64 = 1.5e-3;

/// A moving average of `radius` columns each side (edges clamped).
fn blur_columns(values: &mut [f32], radius: usize) {
    if radius == 0 || values.is_empty() {
        return;
    }
    let n = values.len();
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0.0f32);
    for v in values.iter() {
        prefix.push(prefix.last().copied().unwrap_or(0.0) + v);
    }
    for (u, v) in values.iter_mut().enumerate() {
        let (lo, hi) = (u.saturating_sub(radius), (u + radius + 1).min(n));
        *v = (prefix[hi] - prefix[lo]) / (hi - lo) as f32;
    }
}

/// What one column's ray finds (see [`PlaneMaps`]'s per-column maps).
struct Column {
    coupling: f32,
    entry: f32,
    fat: f32,
    septa: f32,
    septa_deep: [f32; MAX_SEPTA],
    bone: f32,
}

/// Intermuscular septa a phantom may have.
pub const MAX_SEPTA: usize = 3;
/// Salt of the fat-thickness field (fixed: anatomy is not noise).
const FAT_KEY: u64 = 0x6A09_E667_F3BC_C908;

/// The beam's pressure wave at `t_s` for the phantom's heart rate.
pub fn pressure_now(phantom: &Phantom, t_s: f64) -> f64 {
    flow::pressure_wave(t_s * phantom.heart_rate_hz)
}

/// Lumen shape of segment `s` of `vessel` in a plane pressed by `def`: the
/// radius at each end (pulsing with `pressure`) and the (lateral, vertical)
/// squeeze at lateral x and depth d below the undeformed surface.
pub fn lumen(
    vessel: &Vessel,
    s: usize,
    pressure: f64,
    tissue: &TissueSpec,
    def: &Deformation,
    x: f64,
    d: f64,
) -> (f64, f64, (f64, f64)) {
    let scale = vessel.pulse_scale(pressure);
    let p_art = tissue.arterial_pressure_pa * (0.8 + 0.4 * pressure);
    let sq = tissue::squeeze(vessel.kind, def.stress(x, d), p_art, tissue);
    (vessel.radii[s] * scale, vessel.radii[s + 1] * scale, sq)
}

impl PlaneMaps {
    /// Recompute all maps for a probe at `t_phantom_probe` in the frame state `fs`.
    pub fn update(&mut self, phantom: &Phantom, spec: &ProbeSpec, t_phantom_probe: &Isometry3<f64>, fs: &FrameState) {
        let g = geometry(spec);
        let (w, h) = (g.width_px as usize, g.height_px as usize);
        let n = w * h;
        self.width = w;
        self.height = h;
        self.pressure = pressure_now(phantom, fs.t_s);
        let def = Deformation::new(phantom, t_phantom_probe, spec, fs.normal_force_n);
        self.deformation = def;

        let [sx, sy] = g.spacing_m;
        let rot = t_phantom_probe.rotation;
        self.p00 = t_phantom_probe * g.pixel_to_probe(0.0, 0.0);
        self.du = rot * Vector3::new(sx, 0.0, 0.0);
        self.dv = rot * Vector3::new(0.0, 0.0, sy);
        let beam = rot * Vector3::z();
        let col_x = |u: usize| (u as f64 + 0.5) * sx - g.width_m / 2.0;

        // The deformation, on a coarse grid then bilinear per pixel; rows on
        // rayon's threads (each row alone: the same bytes on any number). The
        // inclusions' echo starts at 1 in the same pass. The buffers are
        // written whole, so they are only resized, not cleared.
        self.shift_m.resize(n, 0.0);
        self.inclusion_echo.resize(n, 1.0);
        let (gu, gv) = SHIFT_GRID;
        let (nu, nv) = (w.div_ceil(gu) + 1, h.div_ceil(gv) + 1);
        let across: [f32; SHIFT_GRID.0] = std::array::from_fn(|k| k as f32 / gu as f32);
        let grid: Vec<f32> = if def.is_loaded() {
            (0..nu * nv)
                .into_par_iter()
                .map(|k| def.shift(col_x((k % nu) * gu), ((k / nu) * gv) as f64 * sy) as f32)
                .collect()
        } else {
            Vec::new()
        };
        self.shift_m
            .par_chunks_mut(w.max(1))
            .zip(self.inclusion_echo.par_chunks_mut(w.max(1)))
            .enumerate()
            .with_min_len(16)
            .for_each_init(
                || vec![0f32; nu],
                |line, (v, (shifts, echoes))| {
                    echoes.fill(1.0);
                    if grid.is_empty() {
                        shifts.fill(0.0);
                        return;
                    }
                    // Down the rows first (one line of grid values per row), then
                    // across the columns.
                    let (j, fv) = (v / gv, (v % gv) as f32 / gv as f32);
                    for (i, x) in line.iter_mut().enumerate() {
                        *x = grid[j * nu + i] * (1.0 - fv) + grid[(j + 1) * nu + i] * fv;
                    }
                    for (i, cells) in shifts.chunks_mut(gu).enumerate() {
                        let (a, b) = (line[i], line[i + 1]);
                        for (shift, fu) in cells.iter_mut().zip(&across) {
                            *shift = a * (1.0 - fu) + b * fu;
                        }
                    }
                },
            );

        // One ray per column through the tissue (parry), the coupling of the
        // face there, the layers and any bone; columns on rayon's threads.
        let max = g.depth_m + 0.01;
        let gap = fs.coupling_gap_m.max(1e-6);
        let columns: Vec<Column> = (0..w)
            .into_par_iter()
            .map(|u| {
                let face = t_phantom_probe * Point3::new(col_x(u), 0.0, 0.0);
                let pen = phantom.penetration(&face).map(|(p, _)| p);
                // Coupled when pressed in; fading over the gel gap; air beyond.
                let c = pen.map_or(0.0, |p| ((p + gap) / (1.5 * gap)).clamp(0.0, 1.0));
                let interval = phantom.ray_interval(&face, &beam, max);
                let entry = match (pen, interval) {
                    (Some(p), _) if p > 0.0 => -p,
                    (_, Some((t0, _))) => t0,
                    _ => f64::INFINITY,
                };
                let surface_point = face + beam * entry.max(0.0).min(max);
                let fat = phantom.fat_thickness(surface_point.x, surface_point.y, FAT_KEY);
                let wave = 0.6e-3 * (surface_point.x / 4e-3 + surface_point.y / 9e-3).sin();
                let bone =
                    phantom.bones.iter().filter_map(|b| bone_entry(b, &face, &beam, max)).fold(f64::INFINITY, f64::min);
                Column {
                    coupling: (c * c * (3.0 - 2.0 * c)) as f32,
                    entry: entry as f32,
                    fat: (phantom.tissue.skin_m + fat) as f32,
                    septa: wave as f32,
                    septa_deep: phantom.septa_depths(surface_point.x, surface_point.y),
                    bone: bone as f32,
                }
            })
            .collect();
        self.coupling.clear();
        self.coupling.extend(columns.iter().map(|c| c.coupling));
        self.col_entry_m.clear();
        self.col_entry_m.extend(columns.iter().map(|c| c.entry));
        self.col_fat_m.clear();
        self.col_fat_m.extend(columns.iter().map(|c| c.fat));
        self.col_septa_m.clear();
        self.col_septa_m.extend(columns.iter().map(|c| c.septa));
        self.col_septa_deep_m.clear();
        self.col_septa_deep_m.extend(columns.iter().map(|c| c.septa_deep));
        self.col_bone_m.clear();
        self.col_bone_m.extend(columns.iter().map(|c| c.bone));

        // Each element's beam spans about a millimetre of the face, so a
        // coupling edge fades over that width rather than at one column.
        blur_columns(&mut self.coupling, (COUPLING_EDGE_M / sx / 2.0).round() as usize);

        let t_probe_phantom = t_phantom_probe.inverse();
        let steer = spec.doppler.steer_elevation_rad;
        // The Doppler beam, probe frame, pointing into the tissue.
        let doppler_beam = Vector3::new(0.0, steer.sin(), steer.cos());
        let max_shift = def.max_indentation();
        self.flow_cos.resize(phantom.vessels.len(), Vec::new());
        for (k, vessel) in phantom.vessels.iter().enumerate() {
            let pts = vessel.points.iter().map(|p| t_probe_phantom * p);
            let cosines = &mut self.flow_cos[k];
            cosines.clear();
            let pts: Vec<Point3<f64>> = pts.collect();
            cosines.extend(pts.windows(2).map(|ab| {
                // Flow from point a to b; toward the probe is against the beam.
                (-(ab[1] - ab[0]).normalize().dot(&doppler_beam)) as f32
            }));
        }
        self.t_probe_phantom = t_probe_phantom;
        self.doppler_ready = false;
        let raster = Raster { phantom, g: &g, def: &def, pressure: self.pressure, t_probe_phantom: &t_probe_phantom };
        raster.vessels(self.isa, &self.shift_m, 0.0, &mut self.vessels);

        let inclusion_echo = &mut self.inclusion_echo;
        for_inclusion_pixels(phantom, &t_probe_phantom, &g, &self.shift_m, max_shift, |i, inc, s| {
            // Soft 10 % rim so the boundary is not a hard step.
            let edge = ((1.0 - s) / 0.1).min(1.0);
            let e = (1.0 + (inc.echogenicity - 1.0) * edge) as f32;
            inclusion_echo[i] = inclusion_echo[i].min(e);
        });
        self.catheter_echo.clear();
        if let Some(c) = &fs.catheter {
            self.rasterise_catheter(c, spec, &g, &t_probe_phantom);
        }
    }

    /// Per pixel, whether it lies inside one of the phantom's inclusions (a
    /// tumour) as these maps show it: the same ellipsoids in the same
    /// deformed tissue as the echo, for the frames' labels.
    pub fn inclusion_mask(&self, phantom: &Phantom, spec: &ProbeSpec) -> Vec<bool> {
        let g = geometry(spec);
        let mut mask = vec![false; self.width * self.height];
        let max_shift = self.deformation.max_indentation();
        for_inclusion_pixels(phantom, &self.t_probe_phantom, &g, &self.shift_m, max_shift, |i, _, _| mask[i] = true);
        mask
    }

    /// The catheter in the slab: its magnetic tip a bright solid echo with a
    /// shadow beneath (the magnets reflect nearly all of the beam), the tube
    /// behind it two bright walls. The elevational beam sees it while the
    /// tube lies within about a beam half-width of the plane.
    fn rasterise_catheter(
        &mut self,
        c: &CatheterEcho,
        spec: &ProbeSpec,
        g: &ImageGeometry,
        t_probe_phantom: &Isometry3<f64>,
    ) {
        let (w, h) = (self.width, self.height);
        let [sx, sy] = g.spacing_m;
        let r = c.radius_m;
        let widen =
            |z: f64| 1.0 + spec.beam_spread * (z - spec.elevation_focus_m).abs() / spec.elevation_focus_m.max(1e-3);
        let visibility = |y: f64, z: f64| {
            let half = (1.5 * spec.speckle_cell_m[2] * widen(z)).max(0.3e-3);
            let out = (y.abs() - r).max(0.0) / half;
            (-out * out).exp()
        };
        let tip = t_probe_phantom * c.tip;
        let body: Vec<Point3<f64>> = c.body.iter().map(|p| t_probe_phantom * p).collect();
        let near = |p: &Point3<f64>| p.y.abs() < r + 4e-3;
        if !near(&tip) && !body.iter().any(near) {
            return;
        }
        let max_shift = self.deformation.max_indentation();
        let mut echo = vec![0f32; w * h];
        let mut any = false;
        let segments = std::iter::once((tip, body[0], true)).chain(body.windows(2).map(|ab| (ab[0], ab[1], false)));
        for (a, b, magnetic) in segments {
            if !(near(&a) || near(&b)) || (b - a).norm() < 1e-6 {
                continue;
            }
            let reach = r + 0.5e-3;
            let to_u = |x: f64| (x + g.width_m / 2.0) / sx - 0.5;
            let Some((u0, u1)) = clamp_range(to_u(a.x.min(b.x) - reach), to_u(a.x.max(b.x) + reach), w) else {
                continue;
            };
            let (z0, z1) = (a.z.min(b.z) - reach, a.z.max(b.z) + reach + max_shift);
            let Some((v0, v1)) = clamp_range(z0 / sy - 0.5, z1 / sy - 0.5, h) else {
                continue;
            };
            let ab = b - a;
            let len2 = ab.norm_squared().max(1e-18);
            for v in v0..=v1 {
                let z = (v as f64 + 0.5) * sy;
                for u in u0..=u1 {
                    let i = v * w + u;
                    let x = (u as f64 + 0.5) * sx - g.width_m / 2.0;
                    let p = Point3::new(x, 0.0, z - self.shift_m[i] as f64);
                    let f = ((p - a).dot(&ab) / len2).clamp(0.0, 1.0);
                    let q = a + ab * f;
                    let d = ((p.x - q.x).powi(2) + (p.z - q.z).powi(2)).sqrt();
                    let vis = visibility(q.y, q.z);
                    let e = if magnetic && d < r {
                        TIP_ECHO * vis
                    } else if !magnetic && f > 0.0 && f < 1.0 && (d - r).abs() < TUBE_WALL_M {
                        // The walls along the tube (not rings round its joints).
                        TUBE_ECHO * vis
                    } else {
                        continue;
                    };
                    echo[i] = echo[i].max(e as f32);
                    any = true;
                }
            }
            if magnetic {
                // The shadow: every column the tip covers, below its far side.
                for k in 0..=8 {
                    let q = a + ab * (k as f64 / 8.0);
                    let vis = visibility(q.y, q.z);
                    let Some((c0, c1)) = clamp_range(to_u(q.x - r), to_u(q.x + r), w) else { continue };
                    let first = (((q.z + r + max_shift) / sy).ceil().max(0.0) as usize).min(h);
                    for v in first..h {
                        for u in c0..=c1 {
                            let i = v * w + u;
                            let dark = (1.0 - (1.0 - TIP_SHADOW) * vis) as f32;
                            self.inclusion_echo[i] = self.inclusion_echo[i].min(dark);
                        }
                    }
                }
            }
        }
        if any {
            self.catheter_echo = echo;
        }
    }
}

/// Echo of the catheter's magnetic tip (muscle is about 1).
const TIP_ECHO: f64 = 2.5;
/// What the beam keeps beneath the tip.
const TIP_SHADOW: f64 = 0.45;
/// Echo of the catheter tube's walls.
const TUBE_ECHO: f64 = 0.9;
/// Half-thickness of a tube wall's echo, m.
const TUBE_WALL_M: f64 = 0.2e-3;

/// What rasterising vessels into a plane needs.
struct Raster<'a> {
    phantom: &'a Phantom,
    g: &'a ImageGeometry,
    def: &'a Deformation,
    pressure: f64,
    t_probe_phantom: &'a Isometry3<f64>,
}

/// One vessel segment's share of a plane: its geometry in the probe frame
/// and the pixel box it can reach.
struct SegmentBox {
    /// 1 + the vessel's index, and the segment.
    id: u8,
    seg: u16,
    a: Point3<f64>,
    ab: Vector3<f64>,
    /// 1 / |ab|^2.
    inv_l2: f64,
    /// Lumen radius at each end, and the squeeze (lateral, vertical).
    ra: f64,
    rb: f64,
    inv_lat: f64,
    inv_vert: f64,
    wall: f64,
    ecc: f64,
    ecc_dir: (f64, f64),
    /// Pixel box, inclusive.
    u: (usize, usize),
    v: (usize, usize),
    /// How far the segment stays from the sampled surface (0 if it crosses it), m.
    plane_gap: f64,
    /// A pixel whose nearest boundary so far is at most this far (m) cannot
    /// be nearer this segment's: the pixel is at least `plane_gap` shrunk by
    /// the shear (see [`Raster::segment_boxes`]) from the segment, so outside
    /// its lumen boundary by no less than that minus `max(ra, rb)`.
    nearer_than: f32,
}

/// [`SegmentBox::may_draw_avx2`]'s answer: which pixels the segment may
/// draw, which of those had no NaN, and for those the squeezed offset's
/// lateral and vertical parts, its squared length and the radius.
#[derive(Default)]
struct NearLanes {
    keep: u32,
    ordered: u32,
    ox: [f64; 4],
    oz: [f64; 4],
    d2: [f64; 4],
    r: [f64; 4],
}

impl SegmentBox {
    /// Of pixels `u .. u + 4` of a row at depth `z_img` (their nearest
    /// boundary so far `sd`, their tissue shift `shift`), which this segment
    /// may draw (a bit per pixel): the others are skipped by the same tests,
    /// on the same numbers, as `Raster::draw_rows_any`'s (its nearest-so-far
    /// bound, then the squared distance against the nearest boundary plus
    /// the radius), computed in f64 lanes in the same order, so the map is
    /// the same bytes. A lane with a NaN is kept and left to the scalar
    /// code; the other kept lanes carry the numbers it would compute next.
    ///
    /// # Safety
    /// The CPU must have AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn may_draw_avx2(
        &self,
        u: usize,
        z_img: f64,
        [sx, half_width]: [f64; 2],
        shear: f64,
        sd: &[f32],
        shift: &[f32],
    ) -> NearLanes {
        use std::arch::x86_64::*;
        let set = _mm256_set1_pd;
        // SAFETY: both slices hold four values (the caller's).
        let (sd32, shift32) = unsafe { (_mm_loadu_ps(sd.as_ptr()), _mm_loadu_ps(shift.as_ptr())) };
        let near = _mm_movemask_ps(_mm_cmp_ps::<_CMP_LE_OQ>(sd32, _mm_set1_ps(self.nearer_than)));
        if near == 0b1111 {
            return NearLanes::default();
        }
        let column = _mm256_set_pd(u as f64 + 3.0, u as f64 + 2.0, u as f64 + 1.0, u as f64);
        let x = _mm256_sub_pd(_mm256_mul_pd(_mm256_add_pd(column, set(0.5)), set(sx)), set(half_width));
        let z = _mm256_sub_pd(set(z_img), _mm256_cvtps_pd(shift32));
        let y = _mm256_mul_pd(z, set(shear));
        // squeezed_offset: t = clamp((p - a) . ab / |ab|^2, 0, 1), off = p - (a + ab t).
        let (a, ab) = (self.a, self.ab);
        let (dx, dy, dz) = (_mm256_sub_pd(x, set(a.x)), _mm256_sub_pd(y, set(a.y)), _mm256_sub_pd(z, set(a.z)));
        let dot = _mm256_add_pd(
            _mm256_add_pd(_mm256_mul_pd(dx, set(ab.x)), _mm256_mul_pd(dy, set(ab.y))),
            _mm256_mul_pd(dz, set(ab.z)),
        );
        let t = _mm256_max_pd(_mm256_min_pd(_mm256_mul_pd(dot, set(self.inv_l2)), set(1.0)), set(0.0));
        let off = |p: __m256d, a: f64, ab: f64| _mm256_sub_pd(p, _mm256_add_pd(set(a), _mm256_mul_pd(set(ab), t)));
        let ox = _mm256_mul_pd(off(x, a.x, ab.x), set(self.inv_lat));
        let oy = off(y, a.y, ab.y);
        let oz = _mm256_mul_pd(off(z, a.z, ab.z), set(self.inv_vert));
        let r = _mm256_add_pd(set(self.ra), _mm256_mul_pd(set(self.rb - self.ra), t));
        let d2 = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(ox, ox), _mm256_mul_pd(oy, oy)), _mm256_mul_pd(oz, oz));
        let best = _mm256_add_pd(_mm256_cvtps_pd(sd32), r);
        let far = _mm256_or_pd(
            _mm256_cmp_pd::<_CMP_LE_OQ>(best, set(0.0)),
            _mm256_cmp_pd::<_CMP_GE_OQ>(d2, _mm256_mul_pd(_mm256_mul_pd(best, best), set(1.0 + 1e-6))),
        );
        // Kept: not near, not far, or with a NaN (unordered compares are false).
        let ordered = _mm256_cmp_pd::<_CMP_ORD_Q>(d2, best);
        let skipped = _mm256_movemask_pd(_mm256_and_pd(far, ordered)) | near;
        let store = |v: __m256d| {
            let mut a = [0.0; 4];
            // SAFETY: `a` holds the 32 bytes stored.
            unsafe { _mm256_storeu_pd(a.as_mut_ptr(), v) };
            a
        };
        NearLanes {
            keep: (!skipped & 0b1111) as u32,
            ordered: _mm256_movemask_pd(ordered) as u32,
            ox: store(ox),
            oz: store(oz),
            d2: store(d2),
            r: store(r),
        }
    }

    /// Where `p` (probe frame) lies against this segment's lumen, squeezed
    /// about its centre (wider, flatter): the offset from the segment with
    /// its lateral and vertical parts scaled by the squeeze, and the lumen
    /// radius there. Inside the lumen when the offset is shorter.
    fn squeezed_offset(&self, p: &Point3<f64>) -> (f64, f64, f64, f64) {
        let t = ((p - self.a).dot(&self.ab) * self.inv_l2).clamp(0.0, 1.0);
        let off = p - (self.a + self.ab * t);
        (off.x * self.inv_lat, off.y, off.z * self.inv_vert, self.ra + (self.rb - self.ra) * t)
    }

    /// The wall's thickness on the side a squeezed offset points to (its
    /// thick side turns along the vessel), m.
    #[inline(always)]
    fn wall_toward(&self, ox: f64, oz: f64) -> f64 {
        let per_in_plane = 1.0 / (ox * ox + oz * oz).sqrt().max(1e-9);
        let toward = (ox * self.ecc_dir.0 + oz * self.ecc_dir.1) * per_in_plane;
        (self.wall * (1.0 + self.ecc * toward)).max(1e-5)
    }

    /// The farthest from this segment a point it [`holds`](Self::holds) can
    /// lie, m: the lumen and the wall's thick side, unsqueezed.
    fn reach(&self) -> f64 {
        (self.ra.max(self.rb) + self.wall * (1.0 + self.ecc.abs()) + 1e-5) / self.inv_lat.min(self.inv_vert).min(1.0)
    }

    /// Whether a point this segment holds can lie within `gap` of one `other` holds.
    fn may_meet(&self, other: &SegmentBox, gap: f64) -> bool {
        let segment = |b: &SegmentBox| Segment::new(b.a, b.a + b.ab);
        let identity = Isometry3::identity();
        // Segment to segment is always supported; were it not, they might meet.
        let apart = parry3d_f64::query::distance(&identity, &segment(self), &identity, &segment(other)).unwrap_or(0.0);
        apart <= self.reach() + other.reach() + gap
    }

    /// Is pixel (u, v) in the box, where the maps draw this segment?
    fn covers(&self, u: usize, v: usize) -> bool {
        (self.u.0..=self.u.1).contains(&u) && (self.v.0..=self.v.1).contains(&v)
    }

    /// Is `p` (probe frame) in the vessel, lumen or wall, as drawn here?
    fn holds(&self, p: &Point3<f64>) -> bool {
        let (ox, oy, oz, r) = self.squeezed_offset(p);
        (ox * ox + oy * oy + oz * oz).sqrt() - r < self.wall_toward(ox, oz)
    }
}

/// Whether each vessel meets another in the image plane, lumen and wall, as
/// the B-mode draws them (deformed by the probe, squeezed and pulsing, on
/// the pixel grid, as [`PlaneMaps`] draws them): a pixel of its lumen or
/// wall lies in another vessel too, or next to one that does. Then the
/// image cuts the bifurcation: the two vessels' walls meet at the carina
/// before their lumens join, and their lumens are at most the two walls
/// apart (1.2 mm in seed 003's phantom), a seam the lateral resolution
/// blurs and the lateral walls' weak specular echo hardly shows. The
/// tissue's shift at each pixel is the maps' own: the deformation on the
/// [`SHIFT_GRID`] nodes, interpolated as [`PlaneMaps::update`] does (the
/// exact field at every pixel cost 32 arctangents a pixel, 14 % of a
/// femoral run, whose profunda is a branch). Tested for the vessels
/// `wanted` says; the others, and a vessel with no segment near the image:
/// false.
pub(super) fn vessels_meet(
    phantom: &Phantom,
    g: &ImageGeometry,
    def: &Deformation,
    pressure: f64,
    t_probe_phantom: &Isometry3<f64>,
    wanted: impl Fn(usize) -> bool,
) -> Vec<bool> {
    let raster = Raster { phantom, g, def, pressure, t_probe_phantom };
    let boxes = raster.segment_boxes(0.0);
    (0..phantom.vessels.len()).map(|k| wanted(k) && raster.vessel_meets(&boxes, k)).collect()
}

/// The tissue's shift over a block of pixels as [`PlaneMaps::update`] draws
/// it: the deformation at the [`SHIFT_GRID`] nodes around the block, then
/// down the rows and across the columns, in the same `f32` arithmetic.
pub(super) struct DrawnShift {
    /// The nodes, rows `j0..`, columns `i0..`, `ni` a row; empty when nothing is loaded.
    nodes: Vec<f32>,
    i0: usize,
    j0: usize,
    ni: usize,
}

impl DrawnShift {
    pub(super) fn new(
        def: &Deformation,
        g: &ImageGeometry,
        (u0, u1): (usize, usize),
        (v0, v1): (usize, usize),
    ) -> DrawnShift {
        let (gu, gv) = SHIFT_GRID;
        let (i0, j0) = (u0 / gu, v0 / gv);
        let (ni, nj) = (u1 / gu + 2 - i0, v1 / gv + 2 - j0);
        let [sx, sy] = g.spacing_m;
        let col_x = |u: usize| (u as f64 + 0.5) * sx - g.width_m / 2.0;
        let nodes = if def.is_loaded() {
            (0..ni * nj)
                .map(|k| {
                    let (i, j) = (i0 + k % ni, j0 + k / ni);
                    def.shift(col_x(i * gu), (j * gv) as f64 * sy) as f32
                })
                .collect()
        } else {
            Vec::new()
        };
        DrawnShift { nodes, i0, j0, ni }
    }

    pub(super) fn at(&self, u: usize, v: usize) -> f32 {
        if self.nodes.is_empty() {
            return 0.0;
        }
        let (gu, gv) = SHIFT_GRID;
        let (i, fu) = (u / gu - self.i0, (u % gu) as f32 / gu as f32);
        let (j, fv) = (v / gv - self.j0, (v % gv) as f32 / gv as f32);
        let down = |i: usize| self.nodes[j * self.ni + i] * (1.0 - fv) + self.nodes[(j + 1) * self.ni + i] * fv;
        let (a, b) = (down(i), down(i + 1));
        a * (1.0 - fu) + b * fu
    }
}

impl Raster<'_> {
    /// [`vessels_meet`] of vessel `k`: its pixels (its segments' boxes and
    /// a pixel around them) tested against the other vessels' segments
    /// whose boxes reach there.
    fn vessel_meets(&self, boxes: &[SegmentBox], k: usize) -> bool {
        let g = self.g;
        let (w, h) = (g.width_px as usize, g.height_px as usize);
        // The boxes hold at most 254 vessels, whose ids fit a u8.
        let Ok(id) = u8::try_from(k + 1) else { return false };
        let own: Vec<&SegmentBox> = boxes.iter().filter(|b| b.id == id).collect();
        // A pixel of this vessel next to one of another lies in one of its
        // segments' boxes and in a box of the other's grown by a pixel:
        // only where such pairs overlap is tested (and a pixel around it,
        // for the neighbours).
        let grow = |(a, b): (usize, usize), n: usize| (a.saturating_sub(1), (b + 1).min(n - 1));
        let meet =
            |a: (usize, usize), b: (usize, usize)| (a.0.max(b.0) <= a.1.min(b.1)).then(|| (a.0.max(b.0), a.1.min(b.1)));
        let join = |a: (usize, usize), b: (usize, usize)| (a.0.min(b.0), a.1.max(b.1));
        // A pixel and its neighbour sample points at most a pixel apart,
        // plus the difference of their tissue shifts (far under a pixel).
        let [sx, sy] = g.spacing_m;
        let gap = 2.0 * (sx + sy);
        let mut region: Option<((usize, usize), (usize, usize))> = None;
        let mut others: Vec<&SegmentBox> = Vec::new();
        for o in boxes.iter().filter(|b| b.id != id) {
            let (ou, ov) = (grow(o.u, w), grow(o.v, h));
            let mut pairs = own
                .iter()
                .filter(|b| b.may_meet(o, gap))
                .filter_map(|b| Some((meet(b.u, ou)?, meet(b.v, ov)?)))
                .peekable();
            if pairs.peek().is_some() {
                others.push(o);
            }
            for (us, vs) in pairs {
                region = Some(region.map_or((us, vs), |(ru, rv)| (join(ru, us), join(rv, vs))));
            }
        }
        let Some((us, vs)) = region else { return false };
        let ((u0, u1), (v0, v1)) = (grow(us, w), grow(vs, h));
        let cols = u1 - u0 + 1;
        let shift = DrawnShift::new(self.def, g, (u0, u1), (v0, v1));
        let point = |u: usize, v: usize| {
            let x = (u as f64 + 0.5) * sx - g.width_m / 2.0;
            Point3::new(x, 0.0, (v as f64 + 0.5) * sy - shift.at(u, v) as f64)
        };
        // A segment draws only the pixels of its box.
        let held = |boxes: &[&SegmentBox], u: usize, v: usize| {
            let p = point(u, v);
            boxes.iter().any(|b| b.covers(u, v) && b.holds(&p))
        };
        // The other vessels are tested only at this one's pixels and their
        // neighbours, each pixel once.
        let mut in_other: Vec<Option<bool>> = vec![None; cols * (v1 - v0 + 1)];
        for v in v0..=v1 {
            for u in u0..=u1 {
                if !held(&own, u, v) {
                    continue;
                }
                let around = [(u, v), (u.wrapping_sub(1), v), (u + 1, v), (u, v.wrapping_sub(1)), (u, v + 1)];
                for (nu, nv) in around {
                    if !(u0..=u1).contains(&nu) || !(v0..=v1).contains(&nv) {
                        continue;
                    }
                    let seen = &mut in_other[(nv - v0) * cols + (nu - u0)];
                    if *seen.get_or_insert_with(|| held(&others, nu, nv)) {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// Rows of a vessel map, as mutable slices of each field.
struct VesselRows<'m> {
    first_row: usize,
    sd: &'m mut [f32],
    rel: &'m mut [f32],
    id: &'m mut [u8],
    seg: &'m mut [u16],
    wall: &'m mut [f32],
    facing: &'m mut [u8],
}

impl VesselRows<'_> {
    /// No vessel anywhere yet. The other fields are written with `id`
    /// wherever a vessel is found and mean nothing where `id` is 0, so they
    /// keep what they held (the maps are reused between frames).
    fn clear(&mut self) {
        self.sd.fill(f32::INFINITY);
        self.id.fill(0);
    }

    /// Pixel i takes segment `b` if its boundary is nearer than the nearest
    /// so far: the segment's squeezed offset there (lateral and vertical
    /// parts), its squared length and the lumen radius.
    #[inline(always)]
    fn draw(&mut self, b: &SegmentBox, i: usize, [ox, oz, d2, r]: [f64; 4]) {
        let d = d2.sqrt();
        let sd = (d - r) as f32;
        if sd < self.sd[i] {
            self.sd[i] = sd;
            self.rel[i] = (d / r) as f32;
            self.id[i] = b.id;
            self.seg[i] = b.seg;
            let per_in_plane = 1.0 / (ox * ox + oz * oz).sqrt().max(1e-9);
            self.facing[i] = (255.0 * (oz * per_in_plane).abs()) as u8;
            self.wall[i] = b.wall_toward(ox, oz) as f32;
        }
    }
}

/// Rows per band of the vessel map drawn on one thread.
const VESSEL_BAND_ROWS: usize = 32;

impl Raster<'_> {
    /// Draw every vessel into `out`; pixel (x, z) samples the tissue at
    /// elevation `z * shear` (0: the image plane). The segments' boxes are
    /// found first, then bands of rows are drawn on rayon's threads: each
    /// pixel takes the nearest segment in the same order on any thread, so
    /// the map does not depend on the number of threads.
    fn vessels(&self, isa: Isa, shift_m: &[f32], shear: f64, out: &mut VesselMap) {
        let g = self.g;
        let (w, h) = (g.width_px as usize, g.height_px as usize);
        out.resize(w * h);
        if w == 0 || h == 0 {
            return;
        }
        let boxes = self.segment_boxes(shear);
        let band = VESSEL_BAND_ROWS * w;
        let bands: Vec<VesselRows> = out
            .sd
            .chunks_mut(band)
            .zip(out.rel.chunks_mut(band))
            .zip(out.id.chunks_mut(band))
            .zip(out.seg.chunks_mut(band))
            .zip(out.wall.chunks_mut(band))
            .zip(out.facing.chunks_mut(band))
            .enumerate()
            .map(|(b, (((((sd, rel), id), seg), wall), facing))| VesselRows {
                first_row: b * VESSEL_BAND_ROWS,
                sd,
                rel,
                id,
                seg,
                wall,
                facing,
            })
            .collect();
        bands.into_par_iter().for_each(|mut rows| self.draw_rows(isa, &boxes, shift_m, shear, isa.avx2(), &mut rows));
    }

    /// Each segment clipped to the slab the plane samples, with its pixel box.
    fn segment_boxes(&self, shear: f64) -> Vec<SegmentBox> {
        let g = self.g;
        let (w, h) = (g.width_px as usize, g.height_px as usize);
        let [sx, sy] = g.spacing_m;
        let def = self.def;
        let to_px = |x: f64, z: f64| ((x + g.width_m / 2.0) / sx - 0.5, z / sy - 0.5);
        let mut boxes = Vec::new();
        // At most 254 vessels (checked when the phantom is built), so k + 1 fits a u8.
        for (k, vessel) in self.phantom.vessels.iter().enumerate().take(254) {
            let pts: Vec<Point3<f64>> = vessel.points.iter().map(|p| self.t_probe_phantom * p).collect();
            for s in 0..pts.len() - 1 {
                let (a, b) = (pts[s], pts[s + 1]);
                let mid = nalgebra::center(&a, &b);
                let depth = mid.z + def.indentation_at(mid.x);
                let (ra, rb, (lat, vert)) = lumen(vessel, s, self.pressure, &self.phantom.tissue, def, mid.x, depth);
                let r_max = ra.max(rb);
                // The wall's eccentricity here: its thick side turns along the vessel.
                let (ecc, ecc_dir) = vessel.wall_eccentricity(s);
                let wall_max = vessel.wall * (1.0 + ecc);
                let reach = r_max * lat.max(1.0) + wall_max + NEAR;
                // Clip the segment to the slab |y - z shear| <= reach around the sampled surface.
                let (ya, yb) = (a.y - a.z * shear, b.y - b.z * shear);
                let (mut t0, mut t1) = (0.0f64, 1.0f64);
                let dy = yb - ya;
                if dy.abs() < 1e-15 {
                    if ya.abs() > reach {
                        continue;
                    }
                } else {
                    let ta = (-reach - ya) / dy;
                    let tb = (reach - ya) / dy;
                    t0 = t0.max(ta.min(tb));
                    t1 = t1.min(ta.max(tb));
                    if t0 > t1 {
                        continue;
                    }
                }
                let c0 = a + (b - a) * t0;
                let c1 = a + (b - a) * t1;
                // Box: laterally the widened lumen, vertically the flattened
                // one, where the deformation shows it.
                let lateral = r_max * lat + wall_max + NEAR;
                let vertical = r_max * vert + wall_max + NEAR;
                let (x_lo, x_hi) = (c0.x.min(c1.x) - lateral, c0.x.max(c1.x) + lateral);
                let (z_lo, z_hi) = (c0.z.min(c1.z) - vertical, c0.z.max(c1.z) + vertical);
                let (z_lo, z_hi) = (def.image_depth(mid.x, z_lo) - NEAR, def.image_depth(mid.x, z_hi) + NEAR);
                let (u0, v0) = to_px(x_lo, z_lo);
                let (u1, v1) = to_px(x_hi, z_hi);
                let Some(u) = clamp_range(u0, u1, w) else { continue };
                let Some(v) = clamp_range(v0, v1, h) else { continue };
                let ab = b - a;
                let plane_gap = if ya * yb <= 0.0 { 0.0 } else { ya.abs().min(yb.abs()) };
                // A pixel samples (x, z shear, z) and the segment's point at
                // depth z' lies y_s = y - z' shear off the sheared surface,
                // |y_s| >= plane_gap; the distance's y and (squeezed) z parts
                // are (z - z') shear - y_s and (z - z') / vert, whose squares
                // sum to at least y_s^2 / (1 + (shear vert)^2) over all z - z'.
                let gap_seen = 1.0 / (1.0 + (shear * vert).powi(2)).sqrt();
                boxes.push(SegmentBox {
                    id: (k + 1) as u8,
                    seg: s.min(u16::MAX as usize) as u16,
                    a,
                    ab,
                    inv_l2: 1.0 / ab.norm_squared().max(1e-18),
                    ra,
                    rb,
                    inv_lat: 1.0 / lat,
                    inv_vert: 1.0 / vert,
                    wall: vessel.wall,
                    ecc,
                    ecc_dir,
                    u,
                    v,
                    plane_gap,
                    nearer_than: (plane_gap * gap_seen - ra.max(rb)) as f32,
                });
            }
        }
        // The segments crossing the plane first: they are nearest for most
        // pixels, so the others' pixels mostly fail the cheap distance test.
        boxes.sort_by(|p, q| p.plane_gap.total_cmp(&q.plane_gap));
        boxes
    }

    compiled_for_isa! {
        /// Draw the boxes' pixels that fall in `rows`, nearest boundary
        /// first, compiled for `isa`.
        fn draw_rows / draw_rows_avx2 => draw_rows_any(
            &self, boxes: &[SegmentBox], shift_m: &[f32], shear: f64, simd: bool, rows: &mut VesselRows
        )
    }

    /// `simd`: four pixels at a time skip a segment in AVX2 lanes
    /// ([`SegmentBox::may_draw_avx2`]; the CPU must have it).
    #[inline(always)]
    fn draw_rows_any(&self, boxes: &[SegmentBox], shift_m: &[f32], shear: f64, simd: bool, rows: &mut VesselRows) {
        rows.clear();
        let g = self.g;
        let w = g.width_px as usize;
        let [sx, sy] = g.spacing_m;
        let (r0, r1) = (rows.first_row, rows.first_row + rows.sd.len() / w);
        for b in boxes {
            let (v0, v1) = (b.v.0.max(r0), (b.v.1 + 1).min(r1));
            for v in v0..v1 {
                let z_img = (v as f64 + 0.5) * sy;
                let visit = |rows: &mut VesselRows, u: usize| {
                    let i = (v - r0) * w + u;
                    if rows.sd[i] <= b.nearer_than {
                        return;
                    }
                    let x = (u as f64 + 0.5) * sx - g.width_m / 2.0;
                    let z = z_img - shift_m[v * w + u] as f64;
                    let p = Point3::new(x, z * shear, z);
                    let (ox, oy, oz, r) = b.squeezed_offset(&p);
                    let d2 = ox * ox + oy * oy + oz * oz;
                    // Farther than the nearest boundary found so far: no sqrt.
                    let best = rows.sd[i] as f64 + r;
                    if best <= 0.0 || d2 >= best * best * (1.0 + 1e-6) {
                        return;
                    }
                    rows.draw(b, i, [ox, oz, d2, r]);
                };
                let mut u = b.u.0;
                #[cfg(target_arch = "x86_64")]
                if simd {
                    let (row, shift_row) = ((v - r0) * w, &shift_m[v * w..(v + 1) * w]);
                    while u + 3 <= b.u.1 {
                        let (sd4, shift4) = (&rows.sd[row + u..row + u + 4], &shift_row[u..u + 4]);
                        // SAFETY: `simd` is set only where the CPU has AVX2.
                        let lanes = unsafe { b.may_draw_avx2(u, z_img, [sx, g.width_m / 2.0], shear, sd4, shift4) };
                        for lane in (0..4).filter(|l| lanes.keep & (1 << l) != 0) {
                            if lanes.ordered & (1 << lane) != 0 {
                                let numbers = [lanes.ox[lane], lanes.oz[lane], lanes.d2[lane], lanes.r[lane]];
                                rows.draw(b, row + u + lane, numbers);
                            } else {
                                visit(rows, u + lane);
                            }
                        }
                        u += 4;
                    }
                }
                let _ = simd;
                for u in u..=b.u.1 {
                    visit(rows, u);
                }
            }
        }
    }
}

impl PlaneMaps {
    /// Draw the vessels where the steered colour lines look, once per plane.
    pub fn ensure_doppler_vessels(&mut self, phantom: &Phantom, spec: &ProbeSpec) {
        if self.doppler_ready {
            return;
        }
        let g = geometry(spec);
        let raster = Raster {
            phantom,
            g: &g,
            def: &self.deformation,
            pressure: self.pressure,
            t_probe_phantom: &self.t_probe_phantom,
        };
        raster.vessels(self.isa, &self.shift_m, spec.doppler.steer_elevation_rad.tan(), &mut self.doppler_vessels);
        self.doppler_ready = true;
    }
}

/// Where the ray `origin + t dir` first meets the bone's tube, t in [0, max].
fn bone_entry(bone: &Bone, origin: &Point3<f64>, dir: &Vector3<f64>, max: f64) -> Option<f64> {
    let mut best: Option<f64> = None;
    for ab in bone.points.windows(2) {
        let (a, b) = (ab[0], ab[1]);
        let axis = (b - a).normalize();
        // Ray against an infinite cylinder, then kept within the segment.
        let w0 = origin - a;
        let d_perp = dir - axis * dir.dot(&axis);
        let w_perp = w0 - axis * w0.dot(&axis);
        let qa = d_perp.norm_squared();
        let qb = 2.0 * d_perp.dot(&w_perp);
        let qc = w_perp.norm_squared() - bone.radius * bone.radius;
        let disc = qb * qb - 4.0 * qa * qc;
        if qa < 1e-15 || disc < 0.0 {
            continue;
        }
        let t = (-qb - disc.sqrt()) / (2.0 * qa);
        if !(0.0..=max).contains(&t) {
            continue;
        }
        let along = (origin + dir * t - a).dot(&axis);
        if along >= 0.0 && along <= (b - a).norm() && best.is_none_or(|v| t < v) {
            best = Some(t);
        }
    }
    best
}

/// Every pixel of the plane inside one of the phantom's inclusions
/// (ellipsoids), the tissue displaced by `shift_m` (m, per pixel, at most
/// `max_shift` deep): `f(pixel index, inclusion, s)`, with s < 1 the
/// ellipsoid's normalised radius squared at the pixel. The echo and the
/// labels both come from here.
fn for_inclusion_pixels(
    phantom: &Phantom,
    t_probe_phantom: &Isometry3<f64>,
    g: &ImageGeometry,
    shift_m: &[f32],
    max_shift: f64,
    mut f: impl FnMut(usize, &Inclusion, f64),
) {
    let (w, h) = (g.width_px as usize, g.height_px as usize);
    let [sx, sy] = g.spacing_m;
    let to_px = |x: f64, z: f64| ((x + g.width_m / 2.0) / sx - 0.5, z / sy - 0.5);
    for inc in &phantom.inclusions {
        let t_probe_inc = t_probe_phantom * inc.t_phantom_inclusion;
        let c = t_probe_inc.translation.vector;
        let m = inc.semi_axes.max();
        if c.y.abs() > m {
            continue;
        }
        let (u0, v0) = to_px(c.x - m, c.z - m);
        let (u1, v1) = to_px(c.x + m, c.z + m + max_shift);
        let (Some((u0, u1)), Some((v0, v1))) = (clamp_range(u0, u1, w), clamp_range(v0, v1, h)) else {
            continue;
        };
        let inv = t_probe_inc.inverse();
        let a = inc.semi_axes;
        for v in v0..=v1 {
            let z = (v as f64 + 0.5) * sy;
            for u in u0..=u1 {
                let i = v * w + u;
                let x = (u as f64 + 0.5) * sx - g.width_m / 2.0;
                let q = inv * Point3::new(x, 0.0, z - shift_m[i] as f64);
                let s = (q.x / a.x).powi(2) + (q.y / a.y).powi(2) + (q.z / a.z).powi(2);
                if s < 1.0 {
                    f(i, inc, s);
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
