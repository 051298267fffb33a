//! The organ surface as the stereo camera sees it (seed 004 §III.D): a noisy
//! point cloud (~3 mm spacing after downsampling), a PCA normal per point over
//! a 10 mm ball, the closest point "found by interpolation" and the projection
//! of a point along a direction (appendix IX, eq. 23-25).

use nalgebra::{Matrix3, Point3, SymmetricEigen, Unit, Vector3};
use thiserror::Error;

use super::margin::plane_coordinates;
use crate::planning::spatial::PointGrid;

/// How many of a query's nearest cloud points blend their tangent planes in
/// [`SurfaceCloud::closest`]: enough to smooth the steps between neighbouring
/// PCA planes, few enough to stay local (a ring of neighbours at 3 mm).
const BLEND_NEIGHBOURS: usize = 8;

/// Iterations of the closest-point search: each re-centres the blend on the
/// foot found so far; on a 150 mm sphere two already agree to a micrometre.
const CLOSEST_ITERATIONS: usize = 3;

/// How far past the cloud's last row a point may lie and still count as on
/// the organ, in spacings ([`SurfaceCloud::lies_past_edge`]).
pub const PAST_EDGE_SPACINGS: f64 = 0.5;

/// Below this |n·v| the line of [`SurfaceCloud::project_along`] is taken as
/// parallel to the tangent plane.
const PARALLEL_COS: f64 = 1e-3;
const PROJECT_STEP_M: f64 = 1e-6;
const PROJECT_ITERATIONS: usize = 20;

/// A point on the surface with its unit normal (oriented towards the camera).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    pub point: Point3<f64>,
    pub normal: Unit<Vector3<f64>>,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum SurfaceError {
    #[error("the surface cloud is empty")]
    Empty,
    #[error("the surface cloud has {0} points, more than the grid can index")]
    TooManyPoints(usize),
    #[error("surface point {index} is not finite: {point:?}")]
    NonFinitePoint { index: usize, point: [f64; 3] },
    #[error("the view direction is not finite: {0:?}")]
    NonFiniteView([f64; 3]),
    #[error("the normal radius must be positive and finite, got {0} m")]
    BadRadius(f64),
    #[error(
        "surface point {index} has {count} cloud points within {radius_m} m; a PCA plane needs at least 3 \
         (is the radius smaller than the cloud's spacing?)"
    )]
    SparseNeighbourhood { index: usize, count: usize, radius_m: f64 },
    #[error("the neighbourhood of surface point {index} is degenerate (its points are collinear or coincide)")]
    DegenerateNeighbourhood { index: usize },
}

/// The surface cloud with, for every point, the plane PCA fits to its
/// neighbourhood: the neighbourhood's centroid and its normal.
pub struct SurfaceCloud {
    points: Vec<Point3<f64>>,
    /// Unit normals, `normals[i]·view > 0`.
    normals: Vec<Unit<Vector3<f64>>>,
    /// The centroid of each point's neighbourhood: the local plane's point.
    centroids: Vec<Point3<f64>>,
    view: Unit<Vector3<f64>>,
    grid: PointGrid,
}

impl std::fmt::Debug for SurfaceCloud {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SurfaceCloud").field("points", &self.points.len()).field("view", &self.view).finish()
    }
}

impl SurfaceCloud {
    /// Fits a plane to the cloud points within `radius_m` of each point
    /// (§III.D: PCA over a 10 mm radius): the normal is the eigenvector of the
    /// smallest eigenvalue of the neighbourhood's covariance, turned to have a
    /// positive dot product with `view` (from the surface towards the camera).
    pub fn new(
        points: Vec<Point3<f64>>,
        view: Unit<Vector3<f64>>,
        radius_m: f64,
    ) -> Result<SurfaceCloud, SurfaceError> {
        if points.is_empty() {
            return Err(SurfaceError::Empty);
        }
        if let Some(index) = points.iter().position(|p| !p.coords.iter().all(|x| x.is_finite())) {
            let p = points[index];
            return Err(SurfaceError::NonFinitePoint { index, point: [p.x, p.y, p.z] });
        }
        if !view.iter().all(|x| x.is_finite()) {
            return Err(SurfaceError::NonFiniteView([view.x, view.y, view.z]));
        }
        if !(radius_m > 0.0 && radius_m.is_finite()) {
            return Err(SurfaceError::BadRadius(radius_m));
        }
        // Cells of the radius: a ball query visits at most 27 cells. The
        // points are finite and non-empty, so only the count can refuse.
        let grid = PointGrid::new(&points, radius_m).ok_or(SurfaceError::TooManyPoints(points.len()))?;
        let mut normals = Vec::with_capacity(points.len());
        let mut centroids = Vec::with_capacity(points.len());
        let mut neighbours: Vec<Point3<f64>> = Vec::new();
        for (index, p) in points.iter().enumerate() {
            neighbours.clear();
            grid.for_each_within(p, radius_m, |_, q, _| neighbours.push(*q));
            if neighbours.len() < 3 {
                return Err(SurfaceError::SparseNeighbourhood { index, count: neighbours.len(), radius_m });
            }
            let (centroid, normal) = pca_plane(&neighbours).ok_or(SurfaceError::DegenerateNeighbourhood { index })?;
            let normal = if normal.dot(&view) < 0.0 { -normal } else { normal };
            normals.push(normal);
            centroids.push(centroid);
        }
        Ok(SurfaceCloud { points, normals, centroids, view, grid })
    }

    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    /// The PCA normal of each point, in the order of [`Self::points`].
    pub fn normals(&self) -> &[Unit<Vector3<f64>>] {
        &self.normals
    }

    pub fn view(&self) -> Unit<Vector3<f64>> {
        self.view
    }

    /// The cloud's spacing: the median distance from a point to its nearest
    /// neighbour (every point has two within the normal radius).
    pub fn spacing(&self) -> f64 {
        let mut nearest: Vec<f64> = self
            .points
            .iter()
            .map(|p| {
                let mut best = f64::INFINITY;
                self.grid.for_each_within(p, self.grid.cell_m(), |_, _, d2| {
                    if d2 > 0.0 {
                        best = best.min(d2);
                    }
                });
                best.sqrt()
            })
            .collect();
        nearest.sort_by(f64::total_cmp);
        // `new` refuses an empty cloud: the middle exists.
        nearest[nearest.len() / 2]
    }

    /// Whether `p` (on the surface) lies past the edge of what the camera
    /// saw, given the cloud's [`spacing`](Self::spacing): more than
    /// [`PAST_EDGE_SPACINGS`] of a spacing beyond its last row, where the
    /// organ's edge lies on average (between that row and the next, which
    /// found no surface). Within two spacings of `p` no angle wider than a
    /// half turn plus twice atan(PAST_EDGE_SPACINGS) may be empty: on a
    /// straight row that is where a point stands that far past it.
    pub fn lies_past_edge(&self, p: &Point3<f64>, spacing: f64) -> bool {
        let limit = std::f64::consts::PI + 2.0 * PAST_EDGE_SPACINGS.atan();
        self.widest_gap(p, 2.0 * spacing) > limit
    }

    /// The widest angle about `p` (rad), in the surface's tangent plane
    /// there, in which no cloud point lies within `radius_m`: small where
    /// the cloud surrounds `p`, half a turn on the edge of what the camera
    /// saw, more past it, a whole turn with no point near.
    pub fn widest_gap(&self, p: &Point3<f64>, radius_m: f64) -> f64 {
        let tangent = plane_coordinates(p, &self.closest(p).normal);
        let mut angles = Vec::new();
        self.grid.for_each_within(p, radius_m, |_, q, _| {
            let [a, b] = tangent.to_plane(q);
            if a.hypot(b) > 1e-9 {
                angles.push(b.atan2(a));
            }
        });
        angles.sort_by(f64::total_cmp);
        let (Some(first), Some(last)) = (angles.first(), angles.last()) else { return std::f64::consts::TAU };
        let around = first + std::f64::consts::TAU - last;
        angles.windows(2).map(|w| w[1] - w[0]).fold(around, f64::max)
    }

    /// The closest point on the surface, "found by interpolation" (§III.D):
    /// `p` projected onto the tangent planes of its nearest cloud points by
    /// eq. 25 and the projections blended. Eq. 25 as extracted swaps the
    /// query and the plane point; what holds is `x_proj = x_a + (n·(x_p − x_a)) n`
    /// for the query `x_a` and the plane through `x_p` (the neighbourhood's
    /// centroid) with normal `n`.
    ///
    /// One plane, that of the nearest cloud point, would make the surface a
    /// patchwork with steps of a tenth of a millimetre between neighbouring
    /// planes on a noisy cloud, on which [`Self::project_along`] oscillates
    /// instead of converging. So the planes of the `BLEND_NEIGHBOURS` nearest
    /// points are blended with weights `(1 − d²/d_next²)²` (`d_next` the
    /// distance of the next nearest point), which vanish as a point leaves the
    /// set: the surface is continuous. The search is centred on the foot found
    /// so far and repeated, so the blend is that of the foot's neighbours, not
    /// of a point far below the surface.
    ///
    /// A non-finite `p` has no closest point: the result is `p` itself (not
    /// finite) with the view as normal, as f64 arithmetic would propagate it.
    pub fn closest(&self, p: &Point3<f64>) -> SurfacePoint {
        let mut foot = SurfacePoint { point: *p, normal: self.view };
        if !p.coords.iter().all(|x| x.is_finite()) {
            return foot;
        }
        let mut centre = *p;
        for _ in 0..CLOSEST_ITERATIONS {
            let Some(blend) = self.blend_planes(&centre, p) else { return foot };
            foot = blend;
            centre = foot.point;
        }
        foot
    }

    /// The projection of `p` along `v` onto the surface (appendix IX,
    /// eq. 23-24): the line `p + σ v` meets the tangent plane at the closest
    /// surface point of the current estimate; the meeting point is the next
    /// estimate, until it moves less than 1 µm (at most 20 iterations). As
    /// extracted, eq. 24 again swaps the query and the plane point and puts
    /// `n` where `v` belongs; what holds is
    /// `σ = n·(x_p − x_a) / (n·v)`, `x_proj = x_a + σ v`.
    ///
    /// `None` when the line is parallel to a tangent plane (|n·v| < 1e-3), or
    /// when the estimate does not settle.
    pub fn project_along(&self, p: &Point3<f64>, v: &Unit<Vector3<f64>>) -> Option<SurfacePoint> {
        if !p.coords.iter().chain(v.iter()).all(|x| x.is_finite()) {
            return None;
        }
        let mut estimate = *p;
        for _ in 0..PROJECT_ITERATIONS {
            let plane = self.closest(&estimate);
            let cos = plane.normal.dot(v);
            if cos.abs() < PARALLEL_COS {
                return None;
            }
            let sigma = plane.normal.dot(&(plane.point - p)) / cos;
            let next = p + v.into_inner() * sigma;
            let step = (next - estimate).norm();
            estimate = next;
            if step < PROJECT_STEP_M {
                return Some(SurfacePoint { point: estimate, normal: plane.normal });
            }
        }
        None
    }

    /// `p` projected (eq. 25) onto the planes of the cloud points nearest to
    /// `centre`, blended; `None` only if the grid finds no point (it always
    /// does for a finite `centre` and a non-empty cloud).
    fn blend_planes(&self, centre: &Point3<f64>, p: &Point3<f64>) -> Option<SurfacePoint> {
        let (_, nearest_d2) = self.grid.nearest(centre, f64::INFINITY)?;
        // The nearest `BLEND_NEIGHBOURS + 1` points: grow a ball until it holds them.
        let wanted = (BLEND_NEIGHBOURS + 1).min(self.points.len());
        let mut radius = nearest_d2.sqrt() + self.grid.cell_m();
        let mut found: Vec<(f64, usize)> = Vec::new();
        loop {
            found.clear();
            self.grid.for_each_within(centre, radius, |i, _, d2| found.push((d2, i)));
            if found.len() >= wanted || found.len() == self.points.len() {
                break;
            }
            radius *= 2.0;
        }
        found.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        found.truncate(wanted);
        // With fewer points than the blend wants, the farthest one bounds the
        // kernel (and gets no weight) as the next nearest would.
        let (blended, support_d2) = if found.len() > BLEND_NEIGHBOURS {
            (&found[..BLEND_NEIGHBOURS], found[BLEND_NEIGHBOURS].0)
        } else {
            let last = found.last()?.0;
            (&found[..], last * (1.0 + 1e-9))
        };
        let weight = |d2: f64| if support_d2 > 0.0 { (1.0 - d2 / support_d2).max(0.0).powi(2) } else { 0.0 };
        let mut total = 0.0;
        let mut point = Vector3::zeros();
        let mut normal = Vector3::zeros();
        for &(d2, i) in blended {
            let w = weight(d2);
            point += w * plane_projection(p, &self.centroids[i], &self.normals[i]).coords;
            normal += w * self.normals[i].into_inner();
            total += w;
        }
        if total <= 0.0 {
            // Coincident points (all at the same distance): the nearest plane.
            let i = blended.first()?.1;
            return Some(SurfacePoint {
                point: plane_projection(p, &self.centroids[i], &self.normals[i]),
                normal: self.normals[i],
            });
        }
        let normal = Unit::try_new(normal, 1e-12).unwrap_or(self.normals[blended[0].1]);
        Some(SurfacePoint { point: Point3::from(point / total), normal })
    }
}

/// Eq. 25 (with the query and the plane point in their right places): the
/// foot of `query` on the plane through `on_plane` with unit normal `n`.
fn plane_projection(query: &Point3<f64>, on_plane: &Point3<f64>, n: &Unit<Vector3<f64>>) -> Point3<f64> {
    query + n.into_inner() * n.dot(&(on_plane - query))
}

/// The centroid and the unit normal (smallest principal axis) of `points`;
/// `None` when they are collinear or coincide (two eigenvalues vanish).
fn pca_plane(points: &[Point3<f64>]) -> Option<(Point3<f64>, Unit<Vector3<f64>>)> {
    let n = points.len() as f64;
    let centroid = Point3::from(points.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n);
    let covariance = points.iter().fold(Matrix3::zeros(), |s, p| {
        let d = p - centroid;
        s + d * d.transpose()
    }) / n;
    let eigen = SymmetricEigen::new(covariance);
    let mut order = [0, 1, 2];
    order.sort_unstable_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    let [smallest, middle, largest] = order.map(|i| eigen.eigenvalues[i]);
    // A plane needs two clear directions of spread.
    let spread_in_two_directions = largest > 0.0 && middle > largest * 1e-9 && smallest.is_finite();
    if !spread_in_two_directions {
        return None;
    }
    let normal = Unit::try_new(eigen.eigenvectors.column(order[0]).into_owned(), 1e-12)?;
    Some((centroid, normal))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// splitmix64 and Box-Muller: reproducible Gaussian noise, no dependency.
    pub(crate) struct Rng(pub u64);

    impl Rng {
        pub(crate) fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }

        pub(crate) fn gauss(&mut self) -> f64 {
            let (u1, u2) = (self.uniform(), self.uniform());
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        }
    }

    /// The phantom's convex surface (§III.J): a spherical cap of radius
    /// 150 mm, apex at the origin, centre 150 mm below it.
    pub(crate) const CAP_RADIUS_M: f64 = 0.150;

    pub(crate) fn cap_centre() -> Point3<f64> {
        Point3::new(0.0, 0.0, -CAP_RADIUS_M)
    }

    /// The cap sampled on a 3 mm grid over ±48 mm, each point moved along
    /// the true normal by Gaussian noise of `noise_m` RMS.
    pub(crate) fn cap_cloud(noise_m: f64, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = Rng(seed);
        let c = cap_centre();
        let mut points = Vec::new();
        for i in -16..=16 {
            for j in -16..=16 {
                let (x, y) = (i as f64 * 0.003, j as f64 * 0.003);
                let p = Point3::new(x, y, c.z + (CAP_RADIUS_M * CAP_RADIUS_M - x * x - y * y).sqrt());
                let n = (p - c).normalize();
                points.push(p + n * (noise_m * rng.gauss()));
            }
        }
        points
    }

    pub(crate) fn up() -> Unit<Vector3<f64>> {
        Vector3::z_axis()
    }

    fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        a.normalize().dot(&b.normalize()).clamp(-1.0, 1.0).acos().to_degrees()
    }

    /// The angle of a plane fitted to N points of a disc of radius rho with
    /// noise sigma along the normal: sigma / (sqrt(N) rho / 2) per axis, and
    /// its magnitude is Rayleigh distributed, mean that times sqrt(pi / 2).
    fn expected_tilt_deg(noise_m: f64, radius_m: f64, spacing_m: f64) -> f64 {
        let n = std::f64::consts::PI * radius_m * radius_m / (spacing_m * spacing_m);
        (noise_m / (n.sqrt() * radius_m / 2.0)).to_degrees()
    }

    #[test]
    fn pca_normals_on_the_noisy_cap_are_within_a_few_degrees() {
        let cloud = SurfaceCloud::new(cap_cloud(0.9e-3, 7), up(), 0.010).unwrap();
        let c = cap_centre();
        let errors: Vec<(f64, bool)> = cloud
            .points()
            .iter()
            .zip(cloud.normals())
            .map(|(p, n)| (angle_deg(&(p - c), n), p.x.abs().max(p.y.abs()) < 0.038))
            .collect();
        let mean = errors.iter().map(|e| e.0).sum::<f64>() / errors.len() as f64;
        let max = errors.iter().map(|e| e.0).fold(0.0, f64::max);
        let interior_max = errors.iter().filter(|e| e.1).map(|e| e.0).fold(0.0, f64::max);
        let sigma_deg = expected_tilt_deg(0.9e-3, 0.010, 0.003);
        eprintln!(
            "PCA normal error on the noisy cap: mean {mean:.2} deg (model {:.2}), max {interior_max:.2} deg \
             inside 10 mm of the edge, {max:.2} deg at it",
            sigma_deg * (std::f64::consts::PI / 2.0).sqrt()
        );
        // The paper measured 4.63 deg mean (16.95 deg max, at the edges) on its phantom.
        assert!(mean < 1.3 * sigma_deg * (std::f64::consts::PI / 2.0).sqrt(), "mean {mean}");
        // Rayleigh tail over ~800 interior points: sigma sqrt(2 ln 800) = 3.7 sigma.
        assert!(interior_max < 4.5 * sigma_deg, "interior max {interior_max}");
        // At the edge the neighbourhood is a half disc: twice the tilt, or so.
        assert!(max < 9.0 * sigma_deg, "max {max}");
        assert!(cloud.normals().iter().all(|n| n.z > 0.0));
    }

    #[test]
    fn closest_point_on_the_cap_is_the_radial_projection() {
        let c = cap_centre();
        let queries = [
            Point3::new(0.0, 0.0, -0.020),
            Point3::new(0.018, -0.011, -0.012),
            Point3::new(-0.025, 0.02, 0.004),
            Point3::new(0.01, 0.03, -0.03),
        ];
        // Noise-free the PCA plane lies below the sphere by the mean sagitta
        // of its 10 mm disc, rho² / (4 R) = 0.17 mm.
        let cloud = SurfaceCloud::new(cap_cloud(0.0, 11), up(), 0.010).unwrap();
        for q in &queries {
            let truth = c + (q - c).normalize() * CAP_RADIUS_M;
            let got = cloud.closest(q);
            assert!((got.point - truth).norm() < 0.2e-3, "{q:?}: {:?}", got.point - truth);
            assert!(angle_deg(&got.normal, &(truth - c)) < 0.1);
        }
        // Noisy: on the sphere to a fraction of the noise; along it, the foot
        // of a point `depth` below moves by depth x tilt of the local normal.
        let cloud = SurfaceCloud::new(cap_cloud(0.9e-3, 11), up(), 0.010).unwrap();
        let tilt_max_rad = 4.5 * expected_tilt_deg(0.9e-3, 0.010, 0.003).to_radians();
        for q in &queries {
            let truth = c + (q - c).normalize() * CAP_RADIUS_M;
            let got = cloud.closest(q);
            let radial_m = ((got.point - c).norm() - CAP_RADIUS_M).abs();
            let along_m = ((got.point - c).normalize() - (truth - c).normalize()).norm() * CAP_RADIUS_M;
            let depth_m = (truth - q).norm();
            eprintln!(
                "closest, noisy, {:.0} mm deep: off the sphere {:.3} mm, along it {:.3} mm, normal {:.2} deg",
                depth_m * 1e3,
                radial_m * 1e3,
                along_m * 1e3,
                angle_deg(&got.normal, &(truth - c))
            );
            assert!(radial_m < 0.5e-3);
            assert!(along_m < depth_m * tilt_max_rad + 0.2e-3);
        }
    }

    #[test]
    fn projection_along_a_direction_meets_the_surface() {
        let c = cap_centre();
        let cloud = SurfaceCloud::new(cap_cloud(0.0, 3), up(), 0.010).unwrap();
        let v = Unit::new_normalize(Vector3::new(0.2, -0.1, 1.0));
        let p = Point3::new(0.01, 0.005, -0.02);
        let hit = cloud.project_along(&p, &v).unwrap();
        // On the line, and on the sphere to the PCA plane's sagitta (~0.17 mm).
        assert!((hit.point - p).cross(&v).norm() < 1e-9);
        assert!(((hit.point - c).norm() - CAP_RADIUS_M).abs() < 0.2e-3);
        assert!(cloud.project_along(&Point3::new(f64::NAN, 0.0, 0.0), &v).is_none());
        assert!(!cloud.closest(&Point3::new(f64::NAN, 0.0, 0.0)).point.x.is_finite());
        // On a plane: exact, and no intersection for a line parallel to it.
        let flat: Vec<_> =
            (0..100).map(|i| Point3::new((i % 10) as f64 * 0.003, (i / 10) as f64 * 0.003, 0.01)).collect();
        let plane = SurfaceCloud::new(flat, up(), 0.010).unwrap();
        let hit = plane.project_along(&Point3::new(0.01, 0.01, 0.0), &v).unwrap();
        assert!((hit.point - (Point3::new(0.01, 0.01, 0.0) + v.into_inner() * (0.01 / v.z))).norm() < 1e-12);
        assert!(plane.project_along(&Point3::new(0.01, 0.01, 0.0), &Vector3::x_axis()).is_none());
    }

    /// The cap seen only up to x = 45 mm (the organ's edge, or the camera's
    /// view): points inside are surrounded, a point on the last column has
    /// half a turn empty beside it, points past it more; up to half a
    /// spacing past it a point counts as on the organ, farther not.
    #[test]
    fn points_past_half_a_spacing_beyond_the_clouds_edge_lie_past_it() {
        let cut: Vec<_> = cap_cloud(0.2e-3, 5).into_iter().filter(|p| p.x <= 0.0451).collect();
        let cloud = SurfaceCloud::new(cut, up(), 0.010).unwrap();
        let spacing = cloud.spacing();
        assert!((spacing - 0.003).abs() < 0.1e-3, "the grid's 3 mm, got {spacing}");
        let on_cap = |x: f64, y: f64| Point3::new(x, y, cap_centre().z + (CAP_RADIUS_M.powi(2) - x * x - y * y).sqrt());
        let gap = |x: f64, y: f64| cloud.widest_gap(&on_cap(x, y), 2.0 * spacing).to_degrees();
        let past = |x: f64, y: f64| cloud.lies_past_edge(&on_cap(x, y), spacing);
        for (x, y) in [(0.0, 0.0), (0.0124, -0.0207), (0.0435, 0.01)] {
            assert!(gap(x, y) < 100.0 && !past(x, y), "inside at ({x}, {y}): {:.0} deg", gap(x, y));
        }
        let edge = gap(0.045, 0.0015);
        assert!((165.0..195.0).contains(&edge) && !past(0.045, 0.0015), "on the last column: {edge:.0} deg");
        assert!(!past(0.046, 0.0), "a third of a spacing past: {:.0} deg", gap(0.046, 0.0));
        for beyond in [0.002, 0.003, 0.005] {
            assert!(past(0.045 + beyond, 0.0), "{beyond} m past the edge: {:.0} deg", gap(0.045 + beyond, 0.0));
        }
        assert_eq!(gap(0.08, 0.0), 360.0, "nothing near");
    }

    #[test]
    fn bad_clouds_are_errors() {
        let r = 0.010;
        assert_eq!(SurfaceCloud::new(vec![], up(), r).unwrap_err(), SurfaceError::Empty);
        let nan = vec![Point3::origin(), Point3::new(f64::NAN, 0.0, 0.0)];
        assert!(matches!(SurfaceCloud::new(nan, up(), r), Err(SurfaceError::NonFinitePoint { index: 1, .. })));
        let sparse = vec![Point3::origin(), Point3::new(0.001, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)];
        assert!(matches!(
            SurfaceCloud::new(sparse, up(), r),
            Err(SurfaceError::SparseNeighbourhood { index: 0, count: 2, .. })
        ));
        let line: Vec<_> = (0..10).map(|i| Point3::new(i as f64 * 0.001, 0.0, 0.0)).collect();
        assert!(matches!(SurfaceCloud::new(line, up(), r), Err(SurfaceError::DegenerateNeighbourhood { .. })));
        assert!(matches!(SurfaceCloud::new(cap_cloud(0.0, 1), up(), 0.0), Err(SurfaceError::BadRadius(_))));
        let err = SurfaceCloud::new(vec![Point3::origin()], up(), r).unwrap_err();
        assert!(err.to_string().contains("at least 3"), "{err}");
    }
}
