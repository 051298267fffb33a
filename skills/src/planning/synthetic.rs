//! Test fixtures: a Y-shaped vessel (a carotid-like bifurcation), a solid
//! cylinder volume and a small deterministic random generator.

use nalgebra::{Isometry3, Point3, Unit, UnitQuaternion, Vector3};
use sonotree_engine::value::Volume;

/// xorshift64*: reproducible noise without a dependency.
pub(crate) struct Rng(pub u64);

impl Rng {
    pub(crate) fn next_u64(&mut self) -> u64 {
        let mut x = self.0.max(1);
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in [0, 1).
    pub(crate) fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    pub(crate) fn normal(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * self.uniform()).cos()
    }

    pub(crate) fn unit_vector(&mut self) -> Vector3<f64> {
        loop {
            let v = Vector3::new(self.normal(), self.normal(), self.normal());
            if let Some(u) = Unit::try_new(v, 1e-9) {
                return u.into_inner();
            }
        }
    }
}

pub(crate) fn segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-300)).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}

/// A trunk splitting into two branches, the union of three capsules (tubes
/// with rounded ends) of one radius, posed in the base frame. Local frame:
/// the trunk runs along +x from `(-trunk, 0, 0)` to the bifurcation at the
/// origin, the branches leave it in the xy plane at `angles_rad` from +x.
pub(crate) struct YShape {
    pub pose: Isometry3<f64>,
    pub radius_m: f64,
    pub trunk_m: f64,
    pub branch_m: f64,
    pub angles_rad: [f64; 2],
}

impl YShape {
    /// Radius 3.5 mm, a 40 mm trunk, 25 mm branches at +20 and -15 degrees
    /// (35 degrees apart), tilted and placed 0.3 m from the base.
    pub(crate) fn carotid() -> YShape {
        YShape::with_angles(20f64.to_radians(), -15f64.to_radians())
    }

    pub(crate) fn with_angles(a: f64, b: f64) -> YShape {
        YShape {
            pose: Isometry3::from_parts(
                Vector3::new(0.32, -0.05, 0.12).into(),
                UnitQuaternion::from_euler_angles(0.4, -0.25, 0.9),
            ),
            radius_m: 3.5e-3,
            trunk_m: 0.04,
            branch_m: 0.025,
            angles_rad: [a, b],
        }
    }

    pub(crate) fn bifurcation(&self) -> Point3<f64> {
        self.pose * Point3::origin()
    }

    /// Trunk start, branch 0 end, branch 1 end.
    pub(crate) fn ends(&self) -> [Point3<f64>; 3] {
        let [a, b] = self.angles_rad;
        [
            self.pose * Point3::new(-self.trunk_m, 0.0, 0.0),
            self.pose * Point3::new(a.cos() * self.branch_m, a.sin() * self.branch_m, 0.0),
            self.pose * Point3::new(b.cos() * self.branch_m, b.sin() * self.branch_m, 0.0),
        ]
    }

    /// The three axis segments: trunk (start → bifurcation), branches (bifurcation → end).
    pub(crate) fn segments(&self) -> [(Point3<f64>, Point3<f64>); 3] {
        let [s, e0, e1] = self.ends();
        let o = self.bifurcation();
        [(s, o), (o, e0), (o, e1)]
    }

    pub(crate) fn axis_distance(&self, p: &Point3<f64>) -> f64 {
        self.segments().iter().map(|(a, b)| segment_distance(p, a, b)).fold(f64::INFINITY, f64::min)
    }

    /// Inside the union: within the radius of an axis, the tubes cut flat at
    /// their far ends (as a sweep's field of view cuts a vessel) and rounded
    /// at the bifurcation (so that the union has no notch there).
    pub(crate) fn contains(&self, p: &Point3<f64>) -> bool {
        self.within(p, self.radius_m)
    }

    fn within(&self, p: &Point3<f64>, r: f64) -> bool {
        self.segments().iter().enumerate().any(|(n, (a, b))| {
            let t = (p - a).dot(&(b - a)) / (b - a).norm_squared();
            let far_end_ok = if n == 0 { t >= 0.0 } else { t <= 1.0 };
            far_end_ok && segment_distance(p, a, b) < r
        })
    }

    /// `n` points uniform on the surface of the union, each moved by
    /// isotropic Gaussian noise of `noise_m`.
    pub(crate) fn surface(&self, n: usize, rng: &mut Rng, noise_m: f64) -> Vec<Point3<f64>> {
        let r = self.radius_m;
        let segs = self.segments();
        let lateral: Vec<f64> = segs.iter().map(|(a, b)| (b - a).norm() * std::f64::consts::TAU * r).collect();
        let sphere = 4.0 * std::f64::consts::PI * r * r;
        let total: f64 = lateral.iter().sum::<f64>() + sphere;
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            // Pick a tube's side or the sphere at the bifurcation by area;
            // the far ends are open.
            let mut x = rng.uniform() * total;
            let mut side = None;
            for (i, l) in lateral.iter().enumerate() {
                if x < *l {
                    side = Some(i);
                    break;
                }
                x -= l;
            }
            let p = match side {
                Some(i) => {
                    let (a, b) = segs[i];
                    let normal = Unit::new_normalize((b - a).cross(&rng.unit_vector()));
                    a + (b - a) * rng.uniform() + normal.into_inner() * r
                }
                None => self.bifurcation() + rng.unit_vector() * r,
            };
            // On the union's surface only: not inside another tube.
            if !self.within(&p, r * (1.0 - 1e-9)) {
                out.push(p + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * noise_m);
            }
        }
        out
    }

    /// A binary volume of the union (1 inside), voxels of `voxel_m` in a
    /// grid rotated against the shape.
    pub(crate) fn volume(&self, voxel_m: f64) -> Volume {
        let frame = Isometry3::from_parts(
            Vector3::new(0.3, -0.07, 0.1).into(),
            UnitQuaternion::from_euler_angles(-0.3, 0.2, 0.5),
        );
        let pad = self.radius_m + 2.0 * voxel_m;
        let mut lo = Point3::from(Vector3::repeat(f64::INFINITY));
        let mut hi = Point3::from(Vector3::repeat(f64::NEG_INFINITY));
        for p in self.ends().iter().chain(std::iter::once(&self.bifurcation())) {
            let q = frame.inverse() * p;
            lo = lo.inf(&(q - Vector3::repeat(pad)));
            hi = hi.sup(&(q + Vector3::repeat(pad)));
        }
        let dims = [0, 1, 2].map(|d| ((hi[d] - lo[d]) / voxel_m).ceil() as usize);
        let t_base_volume = frame * Isometry3::translation(lo.x, lo.y, lo.z);
        let mut data = vec![0f32; dims[0] * dims[1] * dims[2]];
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let p = t_base_volume
                        * Point3::new(
                            (i as f64 + 0.5) * voxel_m,
                            (j as f64 + 0.5) * voxel_m,
                            (k as f64 + 0.5) * voxel_m,
                        );
                    if self.contains(&p) {
                        data[i + dims[0] * (j + dims[1] * k)] = 1.0;
                    }
                }
            }
        }
        Volume { dims, spacing_m: [voxel_m; 3], t_base_volume, data: data.into() }
    }

    /// Points along the axes every `spacing_m` (the bifurcation once).
    pub(crate) fn centreline(&self, spacing_m: f64) -> Vec<Point3<f64>> {
        let mut out = vec![];
        for (n, (a, b)) in self.segments().iter().enumerate() {
            let len = (b - a).norm();
            let steps = (len / spacing_m).round() as usize;
            // The trunk includes the bifurcation, the branches start after it.
            let range = if n == 0 { 0..=steps } else { 1..=steps };
            out.extend(range.map(|s| a + (b - a) * (s as f64 / steps as f64)));
        }
        out
    }
}

/// A solid cylinder (binary volume) of `radius_m` and `length_m` centred at
/// `centre` along `axis`, in a grid of `voxel_m` rotated against the axis.
pub(crate) fn cylinder_volume(
    centre: Point3<f64>,
    axis: Unit<Vector3<f64>>,
    radius_m: f64,
    length_m: f64,
    voxel_m: f64,
) -> Volume {
    let half = 0.5 * (length_m * length_m + 4.0 * radius_m * radius_m).sqrt() + 2.0 * voxel_m;
    let n = (2.0 * half / voxel_m).ceil() as usize;
    let rot = UnitQuaternion::from_euler_angles(0.7, 0.1, -0.4);
    let t_base_volume = Isometry3::from_parts((centre.coords - rot * Vector3::repeat(half)).into(), rot);
    let mut data = vec![0f32; n * n * n];
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let p = t_base_volume
                    * Point3::new((i as f64 + 0.5) * voxel_m, (j as f64 + 0.5) * voxel_m, (k as f64 + 0.5) * voxel_m);
                let d = p - centre;
                let along = d.dot(&axis);
                if along.abs() <= 0.5 * length_m && (d - axis.into_inner() * along).norm() <= radius_m {
                    data[i + n * (j + n * k)] = 1.0;
                }
            }
        }
    }
    Volume { dims: [n; 3], spacing_m: [voxel_m; 3], t_base_volume, data: data.into() }
}
