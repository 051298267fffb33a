//! Phantom geometry: a tissue block under a plane or convex top surface, tubes
//! for vessels, ellipsoids for inclusions. The block and the plane / sphere
//! surfaces are parry3d-f64 shapes (ray casts for the per-column tissue
//! intervals, point projection for contact); the cylinder, tubes and
//! ellipsoids use direct math.

use nalgebra::{Isometry3, Point3, Translation3, Unit, Vector3};
use parry3d_f64::query::{PointQuery, Ray, RayCast};
use parry3d_f64::shape::{Ball, Cuboid, HalfSpace};

use super::SimError;
use super::scenario::{PhantomSpec, StenosisSpec, SurfaceSpec, TissueSpec, VesselKind};

/// The convex solid whose boundary is the top surface.
#[derive(Debug, Clone)]
enum SurfaceSolid {
    Plane(HalfSpace),
    /// Analytic (parry's cylinder queries go through GJK, too slow per column):
    /// axis along phantom y through (0, 0, -radius).
    Cylinder {
        radius: f64,
    },
    Sphere(Ball, Isometry3<f64>),
}

impl SurfaceSolid {
    fn cast(&self, ray: &Ray, max: f64) -> Option<f64> {
        match self {
            SurfaceSolid::Plane(s) => s.cast_local_ray(ray, max, true),
            SurfaceSolid::Cylinder { radius } => {
                // Solid x^2 + (z + R)^2 <= R^2 in the xz plane.
                let (ox, oz) = (ray.origin.x, ray.origin.z + radius);
                let (dx, dz) = (ray.dir.x, ray.dir.z);
                let c = ox * ox + oz * oz - radius * radius;
                if c <= 0.0 {
                    return Some(0.0);
                }
                let a = dx * dx + dz * dz;
                let b = ox * dx + oz * dz;
                let disc = b * b - a * c;
                if a <= 0.0 || b >= 0.0 || disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                (t <= max).then_some(t)
            }
            SurfaceSolid::Sphere(s, t) => s.cast_ray(t, ray, max, true),
        }
    }

    /// (closest boundary point, p is inside).
    fn project(&self, p: &Point3<f64>) -> (Point3<f64>, bool) {
        let pr = match self {
            SurfaceSolid::Plane(s) => s.project_local_point(p, false),
            SurfaceSolid::Cylinder { radius } => {
                let (x, z) = (p.x, p.z + radius);
                let rho = (x * x + z * z).sqrt();
                let (nx, nz) = if rho > 1e-12 { (x / rho, z / rho) } else { (0.0, 1.0) };
                let q = Point3::new(nx * radius, p.y, nz * radius - radius);
                return (q, rho <= *radius);
            }
            SurfaceSolid::Sphere(s, t) => s.project_point(t, p, false),
        };
        (pr.point, pr.is_inside)
    }

    /// Outward normal of the surface near p (analytic, used when p lies on it).
    fn normal_at(&self, p: &Point3<f64>) -> Vector3<f64> {
        match self {
            SurfaceSolid::Plane(_) => Vector3::z(),
            SurfaceSolid::Cylinder { radius } => {
                Vector3::new(p.x, 0.0, p.z + radius).try_normalize(1e-12).unwrap_or_else(Vector3::z)
            }
            SurfaceSolid::Sphere(_, t) => {
                (p - t.translation.vector).coords.try_normalize(1e-12).unwrap_or_else(Vector3::z)
            }
        }
    }
}

/// A vessel, phantom frame.
#[derive(Debug, Clone)]
pub struct Vessel {
    pub name: String,
    pub kind: VesselKind,
    pub points: Vec<Point3<f64>>,
    pub radii: Vec<f64>,
    pub wall: f64,
    pub peak_velocity: f64,
    /// Arc length of each point from the first, m.
    pub arc_m: Vec<f64>,
    /// Radius the peak velocity refers to (the first point's, before any stenosis), m.
    pub reference_radius: f64,
    /// Fraction of the normal flow rate that the narrowest point lets through.
    pub flow_fraction: f64,
    pub distension: f64,
    /// Peak eccentricity of the wall thickness (0: even all round).
    pub wall_eccentricity: f64,
}

impl Vessel {
    /// Radius scale at `pressure` (0 end-diastole .. 1 systole): the wall
    /// distends with the pulse, about its mean.
    pub fn pulse_scale(&self, pressure: f64) -> f64 {
        1.0 + self.distension * (pressure - 0.35)
    }

    /// How eccentric the wall is along segment `seg` (0: even) and the
    /// in-plane direction (x, z) of its thick side: a smooth function of the
    /// arc length, so the wall's look changes over centimetres of scan.
    pub fn wall_eccentricity(&self, seg: usize) -> (f64, (f64, f64)) {
        let s = self.arc_m.get(seg).copied().unwrap_or(0.0);
        let ecc = self.wall_eccentricity * (0.6 + 0.4 * (s / 0.037 + 1.3).sin());
        let angle = s / 0.05 * std::f64::consts::TAU * 0.5 + 0.7;
        (ecc, (angle.cos(), angle.sin()))
    }

    /// Mean axial velocity on the centreline of segment `seg` at full flow
    /// (the waveform's peak), by continuity from the reference radius, m/s.
    pub fn peak_velocity_at(&self, seg: usize) -> f64 {
        let r = 0.5 * (self.radii[seg] + self.radii[(seg + 1).min(self.radii.len() - 1)]);
        let jet = (self.reference_radius / r.max(1e-5)).powi(2);
        (self.peak_velocity * self.flow_fraction * jet).min(6.0)
    }
}

/// A bone, phantom frame.
#[derive(Debug, Clone)]
pub struct Bone {
    pub points: Vec<Point3<f64>>,
    pub radius: f64,
}

/// Resample a centreline so that no segment is longer than `max_step`, with
/// radii interpolated (a stenosis needs points inside it).
fn resample(points: &[Point3<f64>], radii: &[f64], max_step: f64) -> (Vec<Point3<f64>>, Vec<f64>) {
    let mut p = vec![points[0]];
    let mut r = vec![radii[0]];
    for k in 1..points.len() {
        let (a, b) = (points[k - 1], points[k]);
        let n = ((b - a).norm() / max_step).ceil().max(1.0) as usize;
        for i in 1..=n {
            let f = i as f64 / n as f64;
            p.push(a + (b - a) * f);
            r.push(radii[k - 1] + (radii[k] - radii[k - 1]) * f);
        }
    }
    (p, r)
}

fn arc_lengths(points: &[Point3<f64>]) -> Vec<f64> {
    let mut s = vec![0.0];
    for k in 1..points.len() {
        s.push(s[k - 1] + (points[k] - points[k - 1]).norm());
    }
    s
}

/// Narrow the radii by each stenosis (cosine profile over its length).
fn apply_stenoses(arc: &[f64], radii: &mut [f64], stenoses: &[StenosisSpec]) {
    for st in stenoses {
        for (r, &s) in radii.iter_mut().zip(arc) {
            let x = (s - st.at_m).abs() / (st.length_m / 2.0).max(1e-4);
            if x < 1.0 {
                let dip = st.degree.clamp(0.0, 0.98) * 0.5 * (1.0 + (std::f64::consts::PI * x).cos());
                *r *= 1.0 - dip;
            }
        }
    }
}

/// An ellipsoid, phantom frame.
#[derive(Debug, Clone)]
pub struct Inclusion {
    pub t_phantom_inclusion: Isometry3<f64>,
    pub semi_axes: Vector3<f64>,
    pub echogenicity: f64,
}

#[derive(Debug, Clone)]
pub struct Phantom {
    pub size: Vector3<f64>,
    surface: SurfaceSolid,
    block: Cuboid,
    t_phantom_block: Isometry3<f64>,
    pub vessels: Vec<Vessel>,
    pub inclusions: Vec<Inclusion>,
    pub attenuation_db_per_cm: f64,
    pub heart_rate_hz: f64,
    pub tissue: TissueSpec,
    pub bones: Vec<Bone>,
}

fn positive(what: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(SimError::Invalid(format!("{what} must be a positive number, got {v}")))
    }
}

impl Phantom {
    pub fn new(spec: &PhantomSpec) -> Result<Phantom, SimError> {
        let [sx, sy, sz] = spec.size_m;
        positive("phantom size x", sx)?;
        positive("phantom size y", sy)?;
        positive("phantom size z", sz)?;
        let surface = match spec.surface {
            SurfaceSpec::Plane => SurfaceSolid::Plane(HalfSpace::new(Vector3::z_axis())),
            SurfaceSpec::Cylinder { radius_m } => {
                positive("surface cylinder radius", radius_m)?;
                SurfaceSolid::Cylinder { radius: radius_m }
            }
            SurfaceSpec::Sphere { radius_m } => {
                positive("surface sphere radius", radius_m)?;
                SurfaceSolid::Sphere(Ball::new(radius_m), Isometry3::translation(0.0, 0.0, -radius_m))
            }
        };
        if spec.vessels.len() > 254 {
            return Err(SimError::Invalid(format!("at most 254 vessels, got {}", spec.vessels.len())));
        }
        let mut vessels = Vec::new();
        for v in &spec.vessels {
            if v.points_m.len() < 2 || v.points_m.len() != v.radii_m.len() {
                return Err(SimError::Invalid(format!(
                    "vessel '{}' needs at least 2 centreline points and one radius per point ({} points, {} radii)",
                    v.name,
                    v.points_m.len(),
                    v.radii_m.len()
                )));
            }
            for &r in &v.radii_m {
                positive(&format!("radius of vessel '{}'", v.name), r)?;
            }
            if !v.points_m.iter().flatten().all(|c| c.is_finite()) {
                return Err(SimError::Invalid(format!("vessel '{}' has a non-finite point", v.name)));
            }
            let mut points: Vec<Point3<f64>> = v.points_m.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect();
            let mut radii = v.radii_m.clone();
            for st in &v.stenoses {
                if !(st.at_m.is_finite() && st.length_m.is_finite() && st.length_m > 0.0 && st.degree.is_finite()) {
                    return Err(SimError::Invalid(format!(
                        "a stenosis of vessel '{}' needs a finite position, a positive length and a degree",
                        v.name
                    )));
                }
            }
            if let Some(shortest) = v.stenoses.iter().map(|s| s.length_m).reduce(f64::min) {
                (points, radii) = resample(&points, &radii, shortest / 8.0);
            }
            let arc_m = arc_lengths(&points);
            let reference_radius = radii[0];
            apply_stenoses(&arc_m, &mut radii, &v.stenoses);
            let narrowest = radii.iter().copied().fold(f64::INFINITY, f64::min);
            vessels.push(Vessel {
                name: v.name.clone(),
                kind: v.kind,
                points,
                radii,
                wall: v.wall_thickness_m.max(0.0),
                peak_velocity: v.peak_velocity_m_per_s.max(0.0),
                arc_m,
                reference_radius,
                flow_fraction: super::flow::flow_fraction(narrowest / reference_radius),
                distension: v.distension.clamp(0.0, 0.5),
                wall_eccentricity: v.wall_eccentricity.clamp(0.0, 0.9),
            });
        }
        let mut inclusions = Vec::new();
        for inc in &spec.inclusions {
            for &a in &inc.semi_axes_m {
                positive("inclusion semi-axis", a)?;
            }
            if !inc.pose.xyz_m.iter().chain(inc.pose.rpy_rad.iter()).all(|c| c.is_finite()) {
                return Err(SimError::Invalid("an inclusion has a non-finite pose".into()));
            }
            inclusions.push(Inclusion {
                t_phantom_inclusion: inc.pose.to_isometry(),
                semi_axes: Vector3::from(inc.semi_axes_m),
                echogenicity: inc.echogenicity.max(0.0),
            });
        }
        let mut bones = Vec::new();
        for b in &spec.bones {
            positive(&format!("radius of bone '{}'", b.name), b.radius_m)?;
            if b.points_m.len() < 2 || !b.points_m.iter().flatten().all(|c| c.is_finite()) {
                return Err(SimError::Invalid(format!("bone '{}' needs at least 2 finite centreline points", b.name)));
            }
            bones.push(Bone {
                points: b.points_m.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect(),
                radius: b.radius_m,
            });
        }
        let t = spec.tissue;
        for (what, v) in [
            ("tissue skin", t.skin_m),
            ("tissue fat", t.fat_m),
            ("tissue fat_variation", t.fat_variation_m),
            ("tissue fascia", t.fascia_m),
            ("tissue striation", t.striation),
            ("tissue fibre_length", t.fibre_length_m),
            ("tissue venous_pressure", t.venous_pressure_pa),
            ("tissue arterial_pressure", t.arterial_pressure_pa),
            ("tissue vein_collapse", t.vein_collapse_pa),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SimError::Invalid(format!("{what} must be zero or a positive number, got {v}")));
            }
        }
        Ok(Phantom {
            size: Vector3::new(sx, sy, sz),
            surface,
            block: Cuboid::new(Vector3::new(sx / 2.0, sy / 2.0, sz / 2.0)),
            t_phantom_block: Isometry3::from_parts(Translation3::new(0.0, 0.0, -sz / 2.0), Default::default()),
            vessels,
            inclusions,
            attenuation_db_per_cm: spec.attenuation_db_per_cm.max(0.0),
            heart_rate_hz: spec.heart_rate_hz.max(0.0),
            tissue: t,
            bones,
        })
    }

    /// Does vessel `k` branch off another: does its first point lie within
    /// another vessel, lumen or wall?
    pub fn is_branch(&self, k: usize) -> bool {
        let Some(root) = self.vessels.get(k).and_then(|v| v.points.first()) else { return false };
        self.vessels.iter().enumerate().filter(|(j, _)| *j != k).any(|(_, v)| {
            v.points.windows(2).zip(v.radii.windows(2)).any(|(ab, r)| {
                let d = ab[1] - ab[0];
                let t = ((root - ab[0]).dot(&d) / d.norm_squared().max(1e-18)).clamp(0.0, 1.0);
                (root - (ab[0] + d * t)).norm() <= r[0].max(r[1]) + v.wall
            })
        })
    }

    /// The part [t0, t1] of the ray `origin + t dir` (|dir| = 1, t in [0, max])
    /// that lies inside the tissue (block intersected with the surface solid).
    pub fn ray_interval(&self, origin: &Point3<f64>, dir: &Vector3<f64>, max: f64) -> Option<(f64, f64)> {
        let fwd = Ray::new(*origin, *dir);
        let back = Ray::new(origin + dir * max, -dir);
        let s0 = self.surface.cast(&fwd, max)?;
        let s1 = max - self.surface.cast(&back, max)?;
        let b0 = self.block.cast_ray(&self.t_phantom_block, &fwd, max, true)?;
        let b1 = max - self.block.cast_ray(&self.t_phantom_block, &back, max, true)?;
        let (t0, t1) = (s0.max(b0), s1.min(b1));
        (t1 > t0).then_some((t0, t1))
    }

    /// Penetration of point p below the surface (m, negative above it) and
    /// the outward surface normal there; `None` outside the block's footprint.
    pub fn penetration(&self, p: &Point3<f64>) -> Option<(f64, Vector3<f64>)> {
        if p.x.abs() > self.size.x / 2.0 || p.y.abs() > self.size.y / 2.0 || p.z < -self.size.z {
            return None;
        }
        let (q, inside) = self.surface.project(p);
        let d = (q - p).norm();
        let n = self.surface.normal_at(&q);
        Some((if inside { d } else { -d }, n))
    }

    /// Whether p is inside the tissue block under the surface.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        self.penetration(p).is_some_and(|(d, _)| d >= 0.0)
    }

    /// Subcutaneous fat thickness under the surface point (x, y), m: a smooth
    /// field varying over a few centimetres.
    pub fn fat_thickness(&self, x: f64, y: f64, key: u64) -> f64 {
        let t = &self.tissue;
        let n = super::rng::value_noise2(x / 0.03, y / 0.045, key) * 2.0 - 1.0;
        (t.fat_m + t.fat_variation_m * n).max(0.0)
    }

    /// Depths below the surface point (x, y) of the intermuscular septa, m
    /// (infinite where one does not reach). Septum k lies near
    /// fat + 5 mm + 9 mm k, winding +-4 mm in depth and tilting +-0.35 across
    /// the leg over some centimetres of y, and spans a lateral band that
    /// wanders too: what surrounds a deep vessel changes along the scan.
    pub fn septa_depths(&self, x: f64, y: f64) -> [f32; super::imaging::MAX_SEPTA] {
        let mut out = [f32::INFINITY; super::imaging::MAX_SEPTA];
        let t = &self.tissue;
        for (k, d) in out.iter_mut().enumerate().take(t.intermuscular as usize) {
            let kf = k as f64;
            let base = t.skin_m + t.fat_m + 0.005 + 0.009 * kf;
            let wind = 0.004 * (y / (0.023 + 0.007 * kf) + 1.7 * kf).sin();
            let tilt = 0.35 * (y / (0.031 + 0.005 * kf) + 0.4 + kf).sin();
            let centre = 0.012 * (y / 0.04 + 2.1 * kf).sin() + if k % 2 == 0 { -0.004 } else { 0.006 };
            if (x - centre).abs() < 0.016 {
                *d = (base + wind + tilt * (x - centre)).max(0.0) as f32;
            }
        }
        out
    }

    /// Unit normal of the surface crest (phantom z).
    pub fn up(&self) -> Unit<Vector3<f64>> {
        Vector3::z_axis()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::PhantomSpec;

    fn spec(surface: SurfaceSpec) -> PhantomSpec {
        PhantomSpec {
            size_m: [0.1, 0.2, 0.06],
            surface,
            vessels: vec![],
            inclusions: vec![],
            attenuation_db_per_cm: 0.5,
            heart_rate_hz: 1.0,
            tissue: TissueSpec::homogeneous(),
            bones: vec![],
        }
    }

    #[test]
    fn ray_intervals_and_penetration_follow_the_surface() {
        let flat = Phantom::new(&spec(SurfaceSpec::Plane)).unwrap();
        let down = -Vector3::z();
        let (t0, t1) = flat.ray_interval(&Point3::new(0.0, 0.0, 0.01), &down, 0.2).unwrap();
        assert!((t0 - 0.01).abs() < 1e-9 && (t1 - 0.07).abs() < 1e-9, "{t0} {t1}");
        let (d, n) = flat.penetration(&Point3::new(0.01, 0.0, -0.003)).unwrap();
        assert!((d - 0.003).abs() < 1e-12 && (n - Vector3::z()).norm() < 1e-12);
        assert!(flat.penetration(&Point3::new(0.2, 0.0, 0.0)).is_none());

        let r = 0.1;
        let cyl = Phantom::new(&spec(SurfaceSpec::Cylinder { radius_m: r })).unwrap();
        // 30 mm off the crest the surface is lower by r - sqrt(r^2 - x^2).
        let x: f64 = 0.03;
        let sag = r - (r * r - x * x).sqrt();
        let (t0, _) = cyl.ray_interval(&Point3::new(x, 0.0, 0.0), &down, 0.2).unwrap();
        assert!((t0 - sag).abs() < 1e-9, "{t0} vs {sag}");
        let (d, n) = cyl.penetration(&Point3::new(x, 0.0, 0.0)).unwrap();
        assert!(d < 0.0 && n.x > 0.0);
    }

    #[test]
    fn rejects_a_vessel_without_radii() {
        let mut s = spec(SurfaceSpec::Plane);
        s.vessels.push(crate::sim::scenario::VesselSpec {
            name: "a".into(),
            kind: VesselKind::Artery,
            points_m: vec![[0.0; 3], [0.0, 0.1, 0.0]],
            radii_m: vec![0.003],
            wall_thickness_m: 0.0005,
            peak_velocity_m_per_s: 0.5,
            distension: 0.0,
            wall_eccentricity: 0.0,
            stenoses: vec![],
        });
        assert!(matches!(Phantom::new(&s), Err(SimError::Invalid(_))));
    }
}
