//! The ultrasound-based registration routine (seed 000 §II.E): the centre
//! of mass, principal axes and radius of a reconstructed vessel portion
//! (eq. 2-7), and point-to-point ICP aligning an intra-operative sub-volume
//! with the pre-operative model.

use nalgebra::{Isometry3, Matrix3, Point3, SVD, SymmetricEigen, Translation3, Unit, UnitQuaternion, Vector3, Vector6};
use sonotree_engine::value::Volume;

use super::reconstruction::volume_is_valid;
use super::spatial::PointGrid;

/// The mass distribution of a vessel portion (eq. 2-7), in the base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct InertiaAxes {
    /// Eq. 2: the number of lumen voxels (or points); unit mass each.
    pub mass: f64,
    /// Eq. 3-5: the centre of mass.
    pub com: Point3<f64>,
    /// The longitudinal axis: the eigenvector of the distinct eigenvalue.
    /// Its sign is such that its largest component is positive.
    pub axis: Unit<Vector3<f64>>,
    /// The transverse axes; `(axis, transverse[0], transverse[1])` is right-handed.
    pub transverse: [Unit<Vector3<f64>>; 2],
    /// Eigenvalues of the inertia tensor about the centre of mass (kg·m² for
    /// unit masses, i.e. m² per voxel): `[axial, transverse[0], transverse[1]]`.
    pub eigenvalues: [f64; 3],
    /// Eq. 7: `sqrt(2 λ_axial / mass)`, the radius of the solid cylinder
    /// with this axial moment (`I_axial = m r² / 2`).
    pub radius_m: f64,
}

/// Eq. 2-7 over the voxels of `v` with value at least `level` (the paper's
/// binary V: those count 1, the rest 0). Positions are voxel centres in
/// metres (index times spacing), so anisotropic voxels are weighed right, and
/// the result is expressed in the base frame (a rigid map leaves the
/// eigenvalues unchanged and rotates the axes).
///
/// `None` for a malformed volume, fewer than two lumen voxels, or a tensor
/// without a defined axis; see [`inertia_axes_of_points`].
pub fn inertia_axes(v: &Volume, level: f32) -> Option<InertiaAxes> {
    if !volume_is_valid(v) {
        return None;
    }
    let [nx, ny, _] = v.dims;
    let s = v.spacing_m;
    let mut m = Moments::default();
    for (c, _) in v.data.iter().enumerate().filter(|(_, x)| **x >= level) {
        let (i, j, k) = (c % nx, (c / nx) % ny, c / (nx * ny));
        m.add(&Point3::new((i as f64 + 0.5) * s[0], (j as f64 + 0.5) * s[1], (k as f64 + 0.5) * s[2]));
    }
    m.axes(&v.t_base_volume)
}

/// Eq. 2-7 for a point cloud, unit mass per point (the lumen's interior
/// points, e.g. [`super::reconstruction::inside_points`], not its surface:
/// eq. 7 assumes a solid cylinder).
///
/// The longitudinal axis is the eigenvector of the eigenvalue that stands
/// apart from the other two (§II.E: "two should be equal"): of the sorted
/// eigenvalues, the lowest when it is farther from the middle one than the
/// highest is, else the highest. A tube longer than √3 r has its axial moment
/// lowest (`m r²/2 < m (3r² + L²)/12`), a short wide slab highest, so taking
/// always the lowest would fail on a thin sweep. The radius is eq. 7 with that
/// axial eigenvalue, exact for a solid cylinder of any length.
///
/// `None` when there are fewer than two points, a coordinate is not finite,
/// or the tensor is zero (all points coincide) or cannot be decomposed.
pub fn inertia_axes_of_points(points: &[Point3<f64>]) -> Option<InertiaAxes> {
    let mut m = Moments::default();
    for p in points {
        m.add(p);
    }
    m.axes(&Isometry3::identity())
}

/// Running sums for eq. 2-6, relative to the first point for precision.
#[derive(Default)]
struct Moments {
    n: f64,
    origin: Option<Point3<f64>>,
    s1: Vector3<f64>,
    s2: Matrix3<f64>,
    finite: bool,
}

impl Moments {
    fn add(&mut self, p: &Point3<f64>) {
        let o = *self.origin.get_or_insert_with(|| {
            self.finite = true;
            *p
        });
        let r = p - o;
        self.finite &= r.iter().all(|x| x.is_finite());
        self.n += 1.0;
        self.s1 += r;
        self.s2 += r * r.transpose();
    }

    /// The axes of the accumulated points, mapped by `t` (local → base).
    fn axes(&self, t: &Isometry3<f64>) -> Option<InertiaAxes> {
        let origin = self.origin?;
        if self.n < 2.0 || !self.finite {
            return None;
        }
        let mean = self.s1 / self.n;
        // Second moment about the centre of mass, S = Σ r rᵀ; eq. 6 is
        // I = tr(S) E − S (its diagonal Σ (y² + z²), off-diagonal −Σ x y).
        let s = self.s2 - mean * mean.transpose() * self.n;
        let inertia = Matrix3::identity() * s.trace() - s;
        let eig = SymmetricEigen::try_new(inertia, 1e-15, 0)?;
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        let l = order.map(|i| eig.eigenvalues[i]);
        if !l.iter().all(|x| x.is_finite()) || l[2] <= 0.0 {
            return None;
        }
        let (a, t0) = if l[1] - l[0] > l[2] - l[1] { (order[0], order[1]) } else { (order[2], order[0]) };
        let axis = canonical(t.rotation * eig.eigenvectors.column(a).into_owned())?;
        let t0v = canonical(t.rotation * eig.eigenvectors.column(t0).into_owned())?;
        // Re-orthogonalise against the axis and complete a right-handed frame.
        let t0v = Unit::try_new(t0v.into_inner() - axis.into_inner() * axis.dot(&t0v), 1e-9)?;
        let t1v = Unit::new_normalize(axis.cross(&t0v));
        let (la, lt0) = (eig.eigenvalues[a], eig.eigenvalues[t0]);
        let lt1 = eig.eigenvalues[3 - a - t0];
        Some(InertiaAxes {
            mass: self.n,
            com: t * (origin + mean),
            axis,
            transverse: [t0v, t1v],
            eigenvalues: [la, lt0, lt1],
            radius_m: (2.0 * la.max(0.0) / self.n).sqrt(),
        })
    }
}

/// A unit vector with its largest-magnitude component made positive, so
/// that an eigenvector's arbitrary sign does not flip between calls.
fn canonical(v: Vector3<f64>) -> Option<Unit<Vector3<f64>>> {
    let i = v.iamax();
    Unit::try_new(if v[i] < 0.0 { -v } else { v }, 1e-12)
}

/// What [`icp`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpResult {
    /// Maps source points onto the target: `target ≈ t_target_source * source`.
    pub t_target_source: Isometry3<f64>,
    /// Root-mean-square distance of the accepted pairs at the result.
    pub rms_m: f64,
    /// Rigid updates made (at most `max_iterations`).
    pub iterations: usize,
    /// Fraction of the source points paired (within `max_pair_distance_m`) at the result.
    pub inlier_fraction: f64,
}

/// The update below which ICP has converged: the paired source centroid
/// moves less than this (m) and the rotation is smaller than this (rad).
const ICP_TOLERANCE: f64 = 1e-7;

/// Point-to-point ICP (§II.E): pairs every source point, mapped by the
/// current estimate, with its nearest target point (a uniform grid over the
/// target, so each iteration is about O(N) rather than O(N·M)), drops pairs
/// farther apart than `max_pair_distance_m` (outliers and the parts of the
/// source the target does not cover), and composes the best rigid fit of the
/// pairs (Kabsch, [`kabsch`]) onto the estimate; stops after
/// `max_iterations` updates or once an update moves the paired centroid by
/// less than 1e-7 m and rotates by less than 1e-7 rad. Point-to-point ICP
/// converges linearly (its updates shrink by a near-constant ratio), so
/// when two successive updates agree in direction the rest of their
/// geometric series is applied at once (an acceleration after Besl & McKay),
/// which halves the iterations.
///
/// ICP converges to the nearest local minimum: `initial` must bring the
/// source within about a vessel radius of its place (e.g. from the
/// inertia axes and the probe's pose). Nearest-point pairing also snaps to
/// sample positions: two clouds sampled on the same lattice (the surface of
/// one volume, shifted) can lock in a lattice step off, while clouds from
/// different reconstructions (the use here) register to a few hundredths of
/// a millimetre. `None` when either cloud is empty or
/// not finite, `max_pair_distance_m` is not positive, fewer than 3 pairs are
/// found at some iteration, or a fit cannot be computed.
pub fn icp(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    initial: Isometry3<f64>,
    max_iterations: usize,
    max_pair_distance_m: f64,
) -> Option<IcpResult> {
    if source.is_empty()
        || max_pair_distance_m.is_nan()
        || max_pair_distance_m <= 0.0
        || !source.iter().all(|p| p.coords.iter().all(|x| x.is_finite()))
    {
        return None;
    }
    let grid = PointGrid::for_search(target)?;
    let pair = |t: &Isometry3<f64>, pairs: &mut Vec<(Point3<f64>, Point3<f64>)>| {
        pairs.clear();
        for s in source {
            let p = t * s;
            if let Some((i, _)) = grid.nearest(&p, max_pair_distance_m) {
                pairs.push((p, target[i]));
            }
        }
    };
    // The source's size, which makes rotations and translations comparable.
    let n = source.len() as f64;
    let c = source.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let size = (source.iter().map(|p| (p.coords - c).norm_squared()).sum::<f64>() / n).sqrt().max(1e-6);
    let mut t = initial;
    let mut pairs = Vec::with_capacity(source.len());
    let mut iterations = 0;
    let mut previous: Option<Vector6<f64>> = None;
    while iterations < max_iterations {
        pair(&t, &mut pairs);
        let fit = rigid_fit(&pairs)?;
        t = fit.delta * t;
        iterations += 1;
        let rotation = fit.delta.rotation.scaled_axis();
        if fit.moved.norm() < ICP_TOLERANCE && rotation.norm() < ICP_TOLERANCE {
            break;
        }
        // Acceleration, in the spirit of Besl & McKay's (1992), which
        // extrapolates the registration along the direction its updates keep:
        // updates shrinking by a ratio ρ in one direction sum to ρ / (1 − ρ)
        // times the last one, applied at once (at most 10 times).
        let update = Vector6::new(
            rotation.x * size,
            rotation.y * size,
            rotation.z * size,
            fit.moved.x,
            fit.moved.y,
            fit.moved.z,
        );
        match previous {
            Some(p) if update.dot(&p) > ACCELERATE_COS * update.norm() * p.norm() && update.norm() < p.norm() => {
                let ratio = update.norm() / p.norm();
                let f = (ratio / (1.0 - ratio)).min(MAX_EXTRAPOLATION);
                let at = fit.centroid + fit.moved;
                let ahead =
                    Isometry3::translation(at.x + f * fit.moved.x, at.y + f * fit.moved.y, at.z + f * fit.moved.z)
                        * Isometry3::rotation(rotation * f)
                        * Isometry3::translation(-at.x, -at.y, -at.z);
                t = ahead * t;
                previous = None;
            }
            _ => previous = Some(update),
        }
    }
    pair(&t, &mut pairs);
    if pairs.is_empty() {
        return None;
    }
    let sq: f64 = pairs.iter().map(|(a, b)| (a - b).norm_squared()).sum();
    Some(IcpResult {
        t_target_source: t,
        rms_m: (sq / pairs.len() as f64).sqrt(),
        iterations,
        inlier_fraction: pairs.len() as f64 / source.len() as f64,
    })
}

/// Two successive updates agreeing within 10° trigger the extrapolation.
const ACCELERATE_COS: f64 = 0.984_807_753_012_208; // cos 10°

/// The extrapolation goes at most this many times the last update ahead.
const MAX_EXTRAPOLATION: f64 = 10.0;

/// A rigid fit of pairs and what it does to the pairs' source centroid.
struct RigidFit {
    delta: Isometry3<f64>,
    /// The centroid of the pairs' source points.
    centroid: Point3<f64>,
    /// How far `delta` moves it (to the target points' centroid).
    moved: Vector3<f64>,
}

/// The rigid transform minimising `Σ |T a − b|²` over pairs `(a, b)`
/// (Kabsch / Umeyama without scale): with centred clouds and `H = Σ a bᵀ =
/// U Σ Vᵀ`, `R = V D Uᵀ` where `D` flips the axis of the smallest singular
/// value when `det(V Uᵀ) < 0`, so the result is a rotation, never a
/// reflection. Also returns how far it moves the pairs' source centroid.
/// `None` for fewer than 3 pairs or a failed decomposition.
pub fn kabsch(pairs: &[(Point3<f64>, Point3<f64>)]) -> Option<(Isometry3<f64>, f64)> {
    rigid_fit(pairs).map(|f| (f.delta, f.moved.norm()))
}

fn rigid_fit(pairs: &[(Point3<f64>, Point3<f64>)]) -> Option<RigidFit> {
    if pairs.len() < 3 {
        return None;
    }
    let n = pairs.len() as f64;
    let ca = pairs.iter().fold(Vector3::zeros(), |s, (a, _)| s + a.coords) / n;
    let cb = pairs.iter().fold(Vector3::zeros(), |s, (_, b)| s + b.coords) / n;
    let h = pairs.iter().fold(Matrix3::zeros(), |h, (a, b)| h + (a.coords - ca) * (b.coords - cb).transpose());
    if !h.iter().all(|x| x.is_finite()) {
        return None;
    }
    let svd = SVD::try_new_unordered(h, true, true, 1e-15, 0)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let v = v_t.transpose();
    let mut d = Matrix3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        let smallest = svd.singular_values.imin();
        d[(smallest, smallest)] = -1.0;
    }
    let r = v * d * u.transpose();
    let rotation = UnitQuaternion::from_matrix(&r);
    let translation = cb - rotation * ca;
    Some(RigidFit {
        delta: Isometry3::from_parts(Translation3::from(translation), rotation),
        centroid: Point3::from(ca),
        moved: cb - ca,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::synthetic::{Rng, YShape, cylinder_volume};
    use std::time::Instant;

    #[test]
    fn cylinder_axis_com_and_radius() {
        let axis = Unit::new_normalize(Vector3::new(0.4, -0.7, 0.59));
        let centre = Point3::new(0.31, -0.12, 0.05);
        // A long tube (axial eigenvalue lowest) and a short disc (highest).
        for (length, name) in [(0.02, "tube"), (0.002, "disc")] {
            let v = cylinder_volume(centre, axis, 3.5e-3, length, 2e-4);
            let a = inertia_axes(&v, 0.5).unwrap();
            let angle = a.axis.dot(&axis).abs().clamp(0.0, 1.0).acos().to_degrees();
            let com = (a.com - centre).norm();
            let dr = (a.radius_m - 3.5e-3).abs();
            eprintln!(
                "{name}: axis error {angle:.4} deg, radius {:.4} mm (error {:.4} mm), com error {:.4} mm, eigenvalues {:?}",
                a.radius_m * 1e3,
                dr * 1e3,
                com * 1e3,
                a.eigenvalues
            );
            assert!(angle < 0.5, "{angle}");
            assert!(dr < 1e-4, "{dr}");
            assert!(com < 1e-4, "{com}");
            // The frame is orthonormal and right-handed.
            assert!((a.axis.cross(&a.transverse[0]).dot(&a.transverse[1]) - 1.0).abs() < 1e-9);
            // The same from the voxel centres as points.
            let p = inertia_axes_of_points(&super::super::reconstruction::inside_points(&v, 0.5)).unwrap();
            assert!((p.radius_m - a.radius_m).abs() < 1e-9 && (p.com - a.com).norm() < 1e-9);
            assert!((p.axis.dot(&a.axis) - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn inertia_degenerate_inputs() {
        assert!(inertia_axes_of_points(&[]).is_none());
        assert!(inertia_axes_of_points(&[Point3::origin()]).is_none());
        assert!(inertia_axes_of_points(&[Point3::origin(); 5]).is_none());
        assert!(inertia_axes_of_points(&[Point3::origin(), Point3::new(f64::NAN, 0.0, 0.0)]).is_none());
        // Two points: the axis is the line through them, radius 0.
        let a = inertia_axes_of_points(&[Point3::origin(), Point3::new(0.0, 0.0, -0.01)]).unwrap();
        assert!((a.axis.z.abs() - 1.0).abs() < 1e-12 && a.radius_m < 1e-9);
    }

    #[test]
    fn kabsch_is_exact_and_never_reflects() {
        let truth = Isometry3::new(Vector3::new(0.01, -0.02, 0.005), Vector3::new(0.3, -0.2, 1.1));
        let a: Vec<Point3<f64>> =
            (0..50).map(|i| Point3::new((i as f64 * 0.37).sin(), (i as f64 * 0.11).cos(), i as f64 * 0.01)).collect();
        let pairs: Vec<_> = a.iter().map(|p| (*p, truth * p)).collect();
        let (t, _) = kabsch(&pairs).unwrap();
        assert!((t.to_homogeneous() - truth.to_homogeneous()).abs().max() < 1e-12);
        // A mirrored target: the best rotation, still a proper one.
        let mirrored: Vec<_> = a.iter().map(|p| (*p, Point3::new(p.x, p.y, -p.z))).collect();
        let (t, _) = kabsch(&mirrored).unwrap();
        assert!((t.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
        assert!(kabsch(&pairs[..2]).is_none());
    }

    #[test]
    fn icp_recovers_a_rigid_transform_of_a_y_surface() {
        let y = YShape::carotid();
        let mut rng = Rng(7);
        let target = y.surface(20_000, &mut rng, 0.0);
        // The sub-scan: the bifurcation region of an independent sampling,
        // with 0.05 mm noise, moved by 5 mm and 10 degrees.
        let b = y.bifurcation().coords;
        let turn = Unit::new_normalize(Vector3::new(0.2, 0.5, 1.0)).into_inner() * 10f64.to_radians();
        // 10 degrees about the bifurcation, then 5 mm.
        let truth = Isometry3::translation(0.003 + b.x, -0.004 + b.y, b.z)
            * Isometry3::new(Vector3::zeros(), turn)
            * Isometry3::translation(-b.x, -b.y, -b.z);
        let local = y.surface(20_000, &mut rng, 5e-5);
        let sub: Vec<Point3<f64>> =
            local.iter().filter(|p| (*p - y.bifurcation()).norm() < 0.02).map(|p| truth.inverse() * p).collect();
        let start = Instant::now();
        let r = icp(&sub, &target, Isometry3::identity(), 200, 0.01).unwrap();
        let elapsed = start.elapsed().as_secs_f64();
        // The error where it matters, on the sub-scan itself (a translation
        // error at the base's origin, 0.35 m away, would mostly be the
        // rotation error's lever).
        let dt = sub.iter().map(|p| (r.t_target_source * p - truth * p).norm()).fold(0.0, f64::max);
        let dr = (r.t_target_source.rotation.inverse() * truth.rotation).angle().to_degrees();
        eprintln!(
            "icp: {} source, {} target points, {} iterations in {:.0} ms, rms {:.3} mm, inliers {:.3}, error {:.4} mm (worst point) / {:.4} deg",
            sub.len(),
            target.len(),
            r.iterations,
            elapsed * 1e3,
            r.rms_m * 1e3,
            r.inlier_fraction,
            dt * 1e3,
            dr
        );
        assert!(dt < 1e-4 && dr < 0.1, "{dt} {dr}");
        // The rms is the sampling's: two independent samplings of ~10 points per mm².
        assert!(r.rms_m < 2.5e-4 && r.inlier_fraction > 0.99);
        // With nothing within reach there is nothing to fit.
        assert!(icp(&sub, &target, Isometry3::translation(1.0, 0.0, 0.0), 10, 0.01).is_none());
        assert!(icp(&[], &target, Isometry3::identity(), 10, 0.01).is_none());
        assert!(icp(&sub, &[], Isometry3::identity(), 10, 0.01).is_none());
    }
}
