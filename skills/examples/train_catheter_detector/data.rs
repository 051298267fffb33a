//! Frames for the catheter detector from the simulator, labelled from its
//! ground truth (seed 000 §II.F: "two datasets, each composed by 250 images,
//! were acquired by letting the system follow the automatic vessel centered
//! trajectory in open-loop with and without the catheter").
//!
//! Shared by the training example and the detector's unit tests (which
//! include this file by path), so it uses only the simulator and nalgebra,
//! never the skills crate. The ground truth is read here for the labels only.

#![allow(dead_code)]

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sonotree_drivers::sim::rng::SimRng;
use sonotree_drivers::sim::tissue::Deformation;
use sonotree_drivers::sim::{PoseSpec, ScenarioSpec, SimWorld, presets};
use sonotree_drivers::{Drivers, GroundTruth};

/// A frame counts as showing the tip when its whole axis (the forward end
/// and the tail) lies within this of the image plane, m, and at least half of
/// it is in the image: the tip is 2 mm across, so the plane then cuts the tip
/// itself all along (seed 000's catheter: 2 mm outer diameter).
pub const IN_SLAB_M: f64 = 1e-3;
/// Frames whose tip lies partly between [`IN_SLAB_M`] and this off the plane
/// are ambiguous (the elevational beam still shows much of the tip's echo):
/// the data sets leave them out rather than call them either.
pub const AMBIGUOUS_M: f64 = 2e-3;
/// Length of the magnetic tip, m (the simulator's `CatheterSpec::seed000`).
pub const TIP_LENGTH_M: f64 = 6e-3;

/// One patient: how the carotid preset is varied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anatomy {
    /// The scenario seed (speckle, noise, sticky spots).
    pub seed: u64,
    /// Depth of the CCA's centre line below the skin, m (preset: 20 mm).
    pub depth_m: f64,
    /// Every lumen radius times this (preset CCA: 3.5 mm).
    pub radius_scale: f64,
    /// Scanner gain, grey levels of unit backscatter (preset: 95).
    pub gain_grey: f64,
    /// Electronic noise, grey levels (preset: 6).
    pub noise_grey: f64,
    /// Attenuation after TGC, dB/cm (preset: 0.5).
    pub attenuation_db_per_cm: f64,
    /// Subcutaneous fat, m (preset: 3 mm).
    pub fat_m: f64,
}

impl Anatomy {
    /// A patient drawn from `rng`: CCA 14-28 mm deep, radius 2.9-4.1 mm,
    /// gain 70-120, noise 3-10 grey, attenuation 0.3-0.9 dB/cm, fat 1.5-6 mm.
    pub fn draw(rng: &mut SimRng, seed: u64) -> Anatomy {
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
        Anatomy {
            seed,
            depth_m: u(0.014, 0.028),
            radius_scale: u(0.83, 1.17),
            gain_grey: u(70.0, 120.0),
            noise_grey: u(3.0, 10.0),
            attenuation_db_per_cm: u(0.3, 0.9),
            fat_m: u(0.0015, 0.006),
        }
    }

    /// The TCAR preset with this anatomy; the catheter in from the start
    /// (no patient shift), its tip `at` (vessel, arc length along it), or no
    /// catheter at all.
    pub fn scenario(&self, catheter_at: Option<(&str, f64)>) -> ScenarioSpec {
        let mut s = presets::tcar_carotid();
        s.seed = self.seed;
        s.patient_shift = None;
        match (&mut s.catheter, catheter_at) {
            (Some(c), Some((vessel, at))) => {
                c.vessel = vessel.to_string();
                c.insert_at_m = at;
            }
            _ => s.catheter = None,
        }
        let dz = self.depth_m - 0.02;
        for v in &mut s.phantom.vessels {
            for p in &mut v.points_m {
                p[2] -= dz;
            }
            for r in &mut v.radii_m {
                *r *= self.radius_scale;
            }
        }
        s.probe.gain_grey = self.gain_grey;
        s.probe.noise_grey = self.noise_grey;
        s.phantom.attenuation_db_per_cm = self.attenuation_db_per_cm;
        s.phantom.tissue.fat_m = self.fat_m;
        s
    }
}

/// The vessel-centred trajectory: the CCA's centre line into the ICA's
/// (phantom frame), by arc length.
#[derive(Debug, Clone)]
pub struct Centerline {
    points: Vec<Point3<f64>>,
    arc: Vec<f64>,
}

impl Centerline {
    pub fn of(spec: &ScenarioSpec) -> Option<Centerline> {
        let pts = |name: &str| spec.phantom.vessels.iter().find(|v| v.name == name).map(|v| v.points_m.clone());
        let mut points: Vec<Point3<f64>> = Vec::new();
        for p in pts("cca")?.into_iter().chain(pts("ica")?) {
            let p = Point3::from(p);
            if points.last().is_none_or(|q| (p - q).norm() > 1e-6) {
                points.push(p);
            }
        }
        let mut arc = vec![0.0];
        for w in points.windows(2) {
            arc.push(arc.last().copied().unwrap_or(0.0) + (w[1] - w[0]).norm());
        }
        Some(Centerline { points, arc })
    }

    pub fn length(&self) -> f64 {
        self.arc.last().copied().unwrap_or(0.0)
    }

    /// Point and unit tangent at arc length `s`.
    pub fn at(&self, s: f64) -> (Point3<f64>, Vector3<f64>) {
        let n = self.points.len();
        let s = s.clamp(0.0, self.length());
        let k = self.arc.partition_point(|&a| a <= s).clamp(1, n - 1);
        let (a, b) = (self.points[k - 1], self.points[k]);
        let f = ((s - self.arc[k - 1]) / (self.arc[k] - self.arc[k - 1]).max(1e-12)).clamp(0.0, 1.0);
        (a + (b - a) * f, (b - a).normalize())
    }

    /// The probe in longitudinal view over arc length `s`, phantom frame:
    /// the array (probe x) along the vessel's horizontal heading, the beam
    /// straight down, the face `press_m` into the (plane) skin.
    pub fn probe_pose(&self, s: f64, press_m: f64) -> Isometry3<f64> {
        let (c, t) = self.at(s);
        let x = Vector3::new(t.x, t.y, 0.0).try_normalize(1e-9).unwrap_or(Vector3::y());
        let z = Vector3::new(0.0, 0.0, -1.0);
        let y = z.cross(&x);
        let rot =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z])));
        Isometry3::from_parts(Translation3::new(c.x, c.y, -press_m), rot)
    }
}

/// One open-loop pass along the trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pass {
    pub anatomy: Anatomy,
    /// Where the catheter's tip starts: in the CCA or the ICA, arc length
    /// along it, m; `None`: no catheter.
    pub catheter_at: Option<(&'static str, f64)>,
    /// Where the probe starts, arc length along the trajectory, m.
    pub start_m: f64,
    /// Probe indentation into the skin, m.
    pub press_m: f64,
    /// Probe speed along the trajectory, m/s.
    pub speed_m_per_s: f64,
    /// Frames kept, one every `every` B-mode frames.
    pub frames: usize,
    pub every: usize,
}

/// A labelled frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
    pub spacing_m: [f64; 2],
    /// The tip is in the image and in the slab.
    pub positive: bool,
    /// Where the true tip is, when a catheter is in.
    pub truth: Option<TipTruth>,
}

/// How a catheter frame is called: the whole magnetic tip within
/// [`IN_SLAB_M`] of the plane and at least half of it in the image
/// (positive); all of it [`AMBIGUOUS_M`] or more off the plane, or wholly out
/// of the image (negative); anything between (ambiguous: a tip crossing the
/// plane obliquely shows as a short blob, a tip at the edge as part of one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Call {
    Positive,
    Negative,
    Ambiguous,
}

/// Where the true tip is relative to the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipTruth {
    /// The forward end (column, row), fractional pixels, as drawn (the
    /// tissue's deformation applied).
    pub forward_px: [f64; 2],
    /// The tail (where the magnets end), likewise.
    pub tail_px: [f64; 2],
    /// Distances of the forward end and the tail from the image plane, m.
    pub elevation_m: [f64; 2],
}

/// The call for a tip in a `width` x `height` image.
pub fn call(t: &TipTruth, width: usize, height: usize, spacing_m: [f64; 2]) -> Call {
    let r_px = 1e-3 / spacing_m[0];
    let (lo, hi) = (t.forward_px[0].min(t.tail_px[0]), t.forward_px[0].max(t.tail_px[0]));
    let len = (hi - lo).max(1e-9);
    // The share of the tip's axis inside the image's columns.
    let shown = ((hi.min(width as f64) - lo.max(0.0)).max(0.0)) / len;
    let rows = |y: f64| y >= 0.0 && y < height as f64;
    let row_inside = rows(t.forward_px[1]) && rows(t.tail_px[1]);
    let clear_out = !(rows(t.forward_px[1]) || rows(t.tail_px[1])) || lo > width as f64 + r_px || hi < -r_px;
    let [e0, e1] = t.elevation_m.map(f64::abs);
    if e0.max(e1) < IN_SLAB_M && row_inside && shown >= 0.5 {
        Call::Positive
    } else if e0.min(e1) >= AMBIGUOUS_M || clear_out {
        Call::Negative
    } else {
        Call::Ambiguous
    }
}

/// The tip's tail, base frame: [`TIP_LENGTH_M`] behind the forward end along
/// the lumen's centre line (into the parent vessel if need be), with the
/// forward end's offset from the centre line (as the simulator draws it).
fn tip_tail(w: &SimWorld) -> Option<Point3<f64>> {
    let (tip, name) = w.catheter_tip()?;
    let vessels = w.vessels();
    let v = vessels.iter().find(|v| v.name == name)?;
    let first = *v.centerline_base.first()?;
    let mut path: Vec<Point3<f64>> = Vec::new();
    if let Some(parent) = vessels
        .iter()
        .find(|p| p.name != v.name && p.centerline_base.last().is_some_and(|e| (e - first).norm() < 1.5e-3))
    {
        path.extend(&parent.centerline_base);
    }
    path.extend(&v.centerline_base);
    // The tip's arc length: its projection on the nearest segment.
    let (mut arc, mut best) = (0.0, (f64::INFINITY, 0.0));
    for seg in path.windows(2) {
        let ab = seg[1] - seg[0];
        let len = ab.norm();
        if len < 1e-9 {
            continue;
        }
        let f = ((tip - seg[0]).dot(&ab) / (len * len)).clamp(0.0, 1.0);
        let d = (tip - (seg[0] + ab * f)).norm();
        if d < best.0 {
            best = (d, arc + f * len);
        }
        arc += len;
    }
    let at = |s: f64| {
        let mut acc = 0.0;
        for seg in path.windows(2) {
            let len = (seg[1] - seg[0]).norm();
            if s <= acc + len && len > 1e-9 {
                return seg[0] + (seg[1] - seg[0]) * ((s - acc) / len).clamp(0.0, 1.0);
            }
            acc += len;
        }
        path[path.len() - 1]
    };
    let s = best.1;
    Some(at((s - TIP_LENGTH_M).max(0.0)) + (tip - at(s)))
}

/// The true tip in the current image: the rigid probe-frame points moved in
/// depth by the tissue's deformation under the probe, as the simulator draws
/// them.
pub fn tip_in_image(w: &mut SimWorld) -> Option<TipTruth> {
    let (tip_base, _) = w.catheter_tip()?;
    let tail_base = tip_tail(w)?;
    let t_base_probe = w.t_base_probe_true();
    let t_phantom_probe = w.t_base_phantom().inverse() * t_base_probe;
    let force = w.normal_force_true();
    let spec_probe = w.spec().probe;
    let def = Deformation::new(w.phantom(), &t_phantom_probe, &spec_probe, force);
    let g = w.probe()?.geometry();
    let project = |p_base: Point3<f64>| {
        let p = t_base_probe.inverse() * p_base;
        (g.probe_to_pixel(&Point3::new(p.x, 0.0, def.image_depth(p.x, p.z))), p.y)
    };
    let ((forward_px, e0), (tail_px, e1)) = (project(tip_base), project(tail_base));
    Some(TipTruth { forward_px, tail_px, elevation_m: [e0, e1] })
}

/// Drive one pass and keep its frames, and apart from them the ambiguous
/// ones (which the data sets leave out). `None` when the world cannot be
/// built or the arm refuses the trajectory.
pub fn acquire(pass: &Pass) -> Option<(Vec<Sample>, Vec<Sample>)> {
    let mut spec = pass.anatomy.scenario(pass.catheter_at);
    let line = Centerline::of(&spec)?;
    let start = line.probe_pose(pass.start_m, pass.press_m);
    spec.arm.start_probe_in_phantom = PoseSpec::from_isometry(&start);
    let mut w = SimWorld::new(spec).ok()?;
    let t_base_phantom = w.t_base_phantom();
    // Settle: the contact, and the tip drawn under the magnet; whole frame
    // periods, so that every step below ends on a frame.
    let period = 1.0 / w.probe()?.bmode_rate_hz();
    w.step(40.0 * period);
    let mut s = pass.start_m;
    let mut out = Vec::new();
    let mut ambiguous = Vec::new();
    let mut k = 0usize;
    let mut last_seq = None;
    while out.len() < pass.frames && k < pass.frames * pass.every * 4 {
        s += pass.speed_m_per_s * period;
        w.arm()?.move_to_pose(t_base_phantom * line.probe_pose(s, pass.press_m)).ok()?;
        w.step(period);
        k += 1;
        if !k.is_multiple_of(pass.every) {
            continue;
        }
        let frame = w.probe()?.latest_bmode().ok()?;
        // The truth of this instant belongs to the frame acquired now.
        if last_seq == Some(frame.stamp.seq) || (frame.stamp.t_s - w.time_s()).abs() > 1e-6 {
            continue;
        }
        last_seq = Some(frame.stamp.seq);
        let g = w.probe()?.geometry();
        let (width, height) = (frame.image.width as usize, frame.image.height as usize);
        let truth = tip_in_image(&mut w);
        let verdict = truth.map_or(Call::Negative, |t| call(&t, width, height, g.spacing_m));
        let sample = Sample {
            width,
            height,
            pixels: frame.image.data.to_vec(),
            spacing_m: g.spacing_m,
            positive: verdict == Call::Positive,
            truth,
        };
        if verdict == Call::Ambiguous {
            ambiguous.push(sample);
        } else {
            out.push(sample);
        }
    }
    Some((out, ambiguous))
}
