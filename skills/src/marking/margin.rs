//! From the scanned tumor to the trajectory on the surface (seed 004 §III.G):
//! the convex hull with outward normals (eq. 11-13), the margin (eq. 14), its
//! projection onto the surface (DPP or CPP), and the projected points on the
//! outline of their planar hull in the tangent plane at the point closest to
//! the tumor. Also the areas of the metrics (§III.I) in that plane.

use std::str::FromStr;

use geo::{Area, BooleanOps, ConvexHull, Coord, LineString, MultiPoint, MultiPolygon, Point, Polygon};
use nalgebra::{Point3, Unit, Vector3};
use thiserror::Error;

use super::surface::SurfaceCloud;

/// A hull whose volume is below this fraction of its bounding box's is flat.
const FLAT_VOLUME_FRACTION: f64 = 1e-9;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum MarginError {
    #[error("{what}: no points")]
    Empty { what: &'static str },
    #[error("{what}: point {index} is not finite")]
    NonFinite { what: &'static str, index: usize },
    #[error("the tumor's convex hull needs at least 4 points not in one plane, got {0} points")]
    TooFewPoints(usize),
    #[error("the tumor's points are coplanar or collinear: their convex hull has no volume")]
    Flat,
    #[error("the convex hull failed: {0}")]
    Hull(String),
    #[error("the tumor centroid is not finite")]
    NonFiniteCentroid,
    #[error("margin point {index} does not meet the surface along the DPP direction (parallel or no convergence)")]
    ProjectionFailed { index: usize },
    #[error("the projected points' planar hull is degenerate (fewer than 3 points or collinear in the tangent plane)")]
    DegeneratePlanarHull,
    #[error(
        "unknown projection {0:?}: expected \"dpp\" (direct point projection) or \"cpp\" (closest point projection)"
    )]
    UnknownProjection(String),
}

/// A convex hull with an outward unit normal per vertex.
#[derive(Debug, Clone, PartialEq)]
pub struct Hull {
    pub vertices: Vec<Point3<f64>>,
    /// Triangles as indices into `vertices`.
    pub triangles: Vec<[u32; 3]>,
    /// The centroid of the hull's solid.
    pub centroid: Point3<f64>,
    /// `normals[i]` is the outward normal at `vertices[i]`.
    pub normals: Vec<Unit<Vector3<f64>>>,
}

/// The convex hull of the tumor's points (parry's quickhull; the paper uses
/// SciPy's) and a normal pointing away from it at each vertex, eq. 11-13.
///
/// Eq. 11 is `v_c,i = p_i − p_c` from the hull's centroid (here the centroid
/// of its solid, which does not lean towards densely sampled regions). Eq. 12
/// gives each adjacent triangle's tangents `t_0, t_1` (two of its edges), and
/// eq. 13 the part of `v_c,i` normal to them. As extracted, eq. 13 reads
/// `v + t (tᵀ v)`, which adds the tangential part back instead of removing it
/// (the sign should be `−`), and removing it along `t_0` then `t_1` would
/// only be right for orthogonal tangents. What is implemented is what eq. 13
/// means: the component of `v_c,i` normal to the face plane,
/// `n_f (n_f·v_c,i)` with `n_f = t_0 × t_1 / |t_0 × t_1|`, which points
/// outward whichever way `n_f` is turned because the centroid is inside the
/// hull. These components are averaged over the vertex's triangles (so each
/// face weighs by its distance from the centroid) and normalised. A vertex
/// all of whose triangles are slivers falls back to `v_c,i` itself.
pub fn convex_hull_with_normals(points: &[Point3<f64>]) -> Result<Hull, MarginError> {
    check_points(points, "tumor points")?;
    if points.len() < 4 {
        return Err(MarginError::TooFewPoints(points.len()));
    }
    let (lo, hi) = points.iter().fold((points[0], points[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let extent = hi - lo;
    if extent.min() <= extent.max() * 1e-9 {
        return Err(MarginError::Flat);
    }
    let (vertices, triangles) =
        parry3d_f64::transformation::try_convex_hull(points).map_err(|e| MarginError::Hull(e.to_string()))?;
    if vertices.len() < 4 || triangles.len() < 4 {
        return Err(MarginError::Flat);
    }
    let corners = |t: &[u32; 3]| t.map(|i| vertices[i as usize]);
    // The solid's centroid: tetrahedra from an inside point to each face.
    let inside = Point3::from(vertices.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / vertices.len() as f64);
    let mut volume = 0.0;
    let mut moment = Vector3::zeros();
    for t in &triangles {
        let [a, b, c] = corners(t);
        let v = (a - inside).dot(&(b - inside).cross(&(c - inside))).abs() / 6.0;
        volume += v;
        moment += v * (inside.coords + a.coords + b.coords + c.coords) / 4.0;
    }
    // Finite inputs (checked above): the volume is finite.
    if volume <= extent.x * extent.y * extent.z * FLAT_VOLUME_FRACTION {
        return Err(MarginError::Flat);
    }
    let centroid = Point3::from(moment / volume);

    let mut sums = vec![Vector3::zeros(); vertices.len()];
    for t in &triangles {
        let [a, b, c] = corners(t);
        // Eq. 12: the face's two tangents.
        let (Some(t0), Some(t1)) = (Unit::try_new(b - a, 1e-15), Unit::try_new(c - b, 1e-15)) else { continue };
        let Some(face_normal) = Unit::try_new(t0.cross(&t1), 1e-9) else { continue };
        for &i in t {
            // Eq. 11, then eq. 13: the part of v_c,i normal to the face.
            let v = vertices[i as usize] - centroid;
            sums[i as usize] += face_normal.into_inner() * face_normal.dot(&v);
        }
    }
    let normals = vertices
        .iter()
        .zip(&sums)
        .map(|(p, s)| {
            Unit::try_new(*s, 1e-15)
                .or_else(|| Unit::try_new(p - centroid, 1e-15))
                .ok_or_else(|| MarginError::Hull("a hull vertex coincides with the centroid".into()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Hull { vertices, triangles, centroid, normals })
}

/// The margin, eq. 14: each hull vertex moved out along its normal by `margin_m`.
pub fn offset(hull: &Hull, margin_m: f64) -> Vec<Point3<f64>> {
    hull.vertices.iter().zip(&hull.normals).map(|(p, n)| p + n.into_inner() * margin_m).collect()
}

/// How the margin is carried onto the surface (§III.G, Fig. 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Projection {
    /// Direct Point Projection (DPP): every point along one vector, from the
    /// tumor's centroid to its closest surface point (a segment or lobe).
    Direct,
    /// Closest Point Projection (CPP): every point to its own closest surface
    /// point (a wedge-shaped resection); larger on a convex surface.
    ClosestPoint,
}

impl FromStr for Projection {
    type Err = MarginError;

    fn from_str(s: &str) -> Result<Projection, MarginError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "dpp" => Ok(Projection::Direct),
            "cpp" => Ok(Projection::ClosestPoint),
            _ => Err(MarginError::UnknownProjection(s.to_string())),
        }
    }
}

/// The margin points on the surface, `{M_P}` (§III.G). DPP uses "a single
/// estimate of the connecting vector between the mass centroid and its
/// closest point" (§IV.A) for every point (if the centroid is on the
/// surface, that point's normal); CPP takes each point's closest point.
pub fn project(
    points: &[Point3<f64>],
    surface: &SurfaceCloud,
    method: Projection,
    tumor_centroid: &Point3<f64>,
) -> Result<Vec<Point3<f64>>, MarginError> {
    check_points(points, "margin points")?;
    if !tumor_centroid.coords.iter().all(|x| x.is_finite()) {
        return Err(MarginError::NonFiniteCentroid);
    }
    match method {
        Projection::ClosestPoint => Ok(points.iter().map(|p| surface.closest(p).point).collect()),
        Projection::Direct => {
            let ccp = surface.closest(tumor_centroid);
            let direction = Unit::try_new(ccp.point - tumor_centroid, 1e-9).unwrap_or(ccp.normal);
            points
                .iter()
                .enumerate()
                .map(|(index, p)| {
                    surface.project_along(p, &direction).map(|s| s.point).ok_or(MarginError::ProjectionFailed { index })
                })
                .collect()
        }
    }
}

/// The trajectory the marking tool follows, `{M_PCV}`.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Projected margin points on the outline, counter-clockwise seen from
    /// the camera, a closed loop (the first point is not repeated).
    pub points: Vec<Point3<f64>>,
    /// The surface point closest to the tumor's centroid, `P_CCP`.
    pub ccp: Point3<f64>,
    /// The surface normal there, `n_CCP` (towards the camera).
    pub ccp_normal: Unit<Vector3<f64>>,
}

/// The outline of the projected margin (§III.G, Fig. 6): the points of
/// `{M_P}` that are vertices of their convex hull in the tangent plane at
/// `P_CCP`, the surface point closest to the tumor's centroid.
pub fn planar_hull_trajectory(
    projected: &[Point3<f64>],
    surface: &SurfaceCloud,
    tumor_centroid: &Point3<f64>,
) -> Result<Trajectory, MarginError> {
    check_points(projected, "projected points")?;
    if !tumor_centroid.coords.iter().all(|x| x.is_finite()) {
        return Err(MarginError::NonFiniteCentroid);
    }
    let ccp = surface.closest(tumor_centroid);
    let plane = plane_coordinates(&ccp.point, &ccp.normal);
    let flat: Vec<[f64; 2]> = projected.iter().map(|p| plane.to_plane(p)).collect();
    let hull = MultiPoint::from(flat.iter().map(|&[x, y]| Point::new(x, y)).collect::<Vec<_>>()).convex_hull();
    // geo's hull is a closed ring of copies of the input coordinates.
    let mut ring: Vec<Coord<f64>> = hull.exterior().0.clone();
    if ring.len() > 1 && ring.first() == ring.last() {
        ring.pop();
    }
    let mut indices: Vec<usize> = Vec::with_capacity(ring.len());
    for c in &ring {
        let i = flat.iter().position(|&[x, y]| x == c.x && y == c.y).ok_or(MarginError::DegeneratePlanarHull)?;
        if !indices.contains(&i) {
            indices.push(i);
        }
    }
    let area = signed_area(&indices.iter().map(|&i| flat[i]).collect::<Vec<_>>());
    if indices.len() < 3 || area == 0.0 {
        return Err(MarginError::DegeneratePlanarHull);
    }
    // The plane's basis is right-handed about n_CCP, which faces the camera:
    // a positive area is counter-clockwise seen from the camera.
    if area < 0.0 {
        indices.reverse();
    }
    Ok(Trajectory { points: indices.iter().map(|&i| projected[i]).collect(), ccp: ccp.point, ccp_normal: ccp.normal })
}

/// Points along the closed loop `points` (last back to first) at equal arcs
/// of at most `step_m`: `ceil(L / step_m)` of them, starting at the first
/// point, so no gap exceeds the step and the loop closes evenly. An empty
/// loop gives none; a step that is not positive and finite, or a loop of no
/// length, gives the loop's points unchanged.
pub fn resample_loop(points: &[Point3<f64>], step_m: f64) -> Vec<Point3<f64>> {
    let n = points.len();
    let segment = |i: usize| (points[i], points[(i + 1) % n]);
    let length: f64 = (0..n).map(|i| (segment(i).1 - segment(i).0).norm()).sum();
    if n < 2 || !(step_m > 0.0 && step_m.is_finite()) || !(length > 0.0 && length.is_finite()) {
        return points.to_vec();
    }
    let count = (length / step_m).ceil().max(1.0) as usize;
    let spacing = length / count as f64;
    let mut out = Vec::with_capacity(count);
    let (mut i, mut start_s) = (0, 0.0);
    for k in 0..count {
        let s = k as f64 * spacing;
        // Walk to the segment holding arc length s.
        while i + 1 < n && start_s + (segment(i).1 - segment(i).0).norm() < s {
            start_s += (segment(i).1 - segment(i).0).norm();
            i += 1;
        }
        let (a, b) = segment(i);
        let len = (b - a).norm();
        let f = if len > 0.0 { ((s - start_s) / len).clamp(0.0, 1.0) } else { 0.0 };
        out.push(a + (b - a) * f);
    }
    out
}

/// An orthonormal frame of a plane: `u × v = normal`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFrame {
    pub origin: Point3<f64>,
    pub normal: Unit<Vector3<f64>>,
    pub u: Unit<Vector3<f64>>,
    pub v: Unit<Vector3<f64>>,
}

impl PlaneFrame {
    /// The orthogonal projection of `p` into the plane, in `(u, v)` coordinates (metres).
    pub fn to_plane(&self, p: &Point3<f64>) -> [f64; 2] {
        let d = p - self.origin;
        [d.dot(&self.u), d.dot(&self.v)]
    }

    /// The point of the plane with coordinates `q`.
    pub fn from_plane(&self, q: [f64; 2]) -> Point3<f64> {
        self.origin + self.u.into_inner() * q[0] + self.v.into_inner() * q[1]
    }
}

/// A right-handed orthonormal basis `(u, v)` of the plane through `origin`
/// with `normal` (the tangent plane of §III.G and of the metrics, §III.I):
/// `u` is the world axis least aligned with the normal, made orthogonal to it.
pub fn plane_coordinates(origin: &Point3<f64>, normal: &Unit<Vector3<f64>>) -> PlaneFrame {
    let n = normal.into_inner();
    let axis = [Vector3::x(), Vector3::y(), Vector3::z()]
        .into_iter()
        .min_by(|a, b| a.dot(&n).abs().total_cmp(&b.dot(&n).abs()))
        .unwrap_or_else(Vector3::x);
    // The least aligned axis makes an angle of at least 54.7° with n: u is well defined.
    let u = Unit::new_normalize(axis - n * n.dot(&axis));
    let v = Unit::new_normalize(n.cross(&u));
    PlaneFrame { origin: *origin, normal: *normal, u, v }
}

/// A ring in a plane as geo's polygon (closed or not, either orientation).
fn polygon(ring: &[[f64; 2]]) -> Polygon<f64> {
    Polygon::new(LineString::from(ring.iter().map(|&[x, y]| Coord { x, y }).collect::<Vec<_>>()), vec![])
}

/// The area of a ring in a plane, m²; one of fewer than 3 points has none.
pub fn plane_polygon_area(ring: &[[f64; 2]]) -> f64 {
    if ring.len() < 3 { 0.0 } else { polygon(ring).unsigned_area() }
}

/// The areas of two polygons in a plane and of their intersection, in m²
/// (§III.I: TPR = A_TP / A_GT, FDR = A_FP / A_PRED with A_TP the
/// intersection). The polygons are rings (closed or not, either
/// orientation, convex or not); one of fewer than 3 points has no area. A
/// non-finite coordinate makes all three NaN: the metric is undefined.
pub fn plane_polygon_area_overlap(a: &[[f64; 2]], b: &[[f64; 2]]) -> (f64, f64, f64) {
    if a.iter().chain(b).flatten().any(|x| !x.is_finite()) {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    if a.len() < 3 || b.len() < 3 {
        return (plane_polygon_area(a), plane_polygon_area(b), 0.0);
    }
    let (pa, pb) = (polygon(a), polygon(b));
    (pa.unsigned_area(), pb.unsigned_area(), pa.intersection(&pb).unsigned_area())
}

/// [`plane_polygon_area_overlap`] against the union of several polygons
/// (an irregular tumour made of overlapping parts): the areas of `a`, of the
/// union and of their intersection, m².
pub fn plane_union_area_overlap(a: &[[f64; 2]], parts: &[Vec<[f64; 2]>]) -> (f64, f64, f64) {
    if a.iter().chain(parts.iter().flatten()).flatten().any(|x| !x.is_finite()) {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let union = parts
        .iter()
        .filter(|r| r.len() >= 3)
        .fold(MultiPolygon::new(vec![]), |acc, r| acc.union(&MultiPolygon::new(vec![polygon(r)])));
    if a.len() < 3 {
        return (0.0, union.unsigned_area(), 0.0);
    }
    let pa = MultiPolygon::new(vec![polygon(a)]);
    (pa.unsigned_area(), union.unsigned_area(), pa.intersection(&union).unsigned_area())
}

/// The convex hull of points in a plane (geo's), as a ring without its
/// closing repeat: the outline of a point set in the metrics' tangent plane.
pub fn plane_convex_hull(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let hull = MultiPoint::from(points.iter().map(|&[x, y]| Point::new(x, y)).collect::<Vec<_>>()).convex_hull();
    let mut ring: Vec<[f64; 2]> = hull.exterior().0.iter().map(|c| [c.x, c.y]).collect();
    if ring.len() > 1 && ring.first() == ring.last() {
        ring.pop();
    }
    ring
}

/// The shoelace area of a ring, positive when counter-clockwise.
fn signed_area(ring: &[[f64; 2]]) -> f64 {
    let n = ring.len();
    (0..n).map(|i| ring[i][0] * ring[(i + 1) % n][1] - ring[(i + 1) % n][0] * ring[i][1]).sum::<f64>() / 2.0
}

fn check_points(points: &[Point3<f64>], what: &'static str) -> Result<(), MarginError> {
    if points.is_empty() {
        return Err(MarginError::Empty { what });
    }
    match points.iter().position(|p| !p.coords.iter().all(|x| x.is_finite())) {
        Some(index) => Err(MarginError::NonFinite { what, index }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::marking::surface::tests::{CAP_RADIUS_M, Rng, cap_centre, cap_cloud, up};

    /// `n` points evenly spread on the unit sphere (the golden-angle spiral).
    fn fibonacci_sphere(n: usize) -> Vec<Vector3<f64>> {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let phi = golden * i as f64;
                Vector3::new(r * phi.cos(), r * phi.sin(), z)
            })
            .collect()
    }

    fn angle_rad(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        a.normalize().dot(&b.normalize()).clamp(-1.0, 1.0).acos()
    }

    #[test]
    fn eq11_14_margin_of_a_sphere_is_a_sphere() {
        let (n, radius_m, margin_m) = (400, 7.5e-3, 7.5e-3);
        let centre = Point3::new(0.01, -0.02, 0.03);
        let points: Vec<_> = fibonacci_sphere(n).iter().map(|d| centre + d * radius_m).collect();
        let hull = convex_hull_with_normals(&points).unwrap();
        assert_eq!(hull.vertices.len(), n);
        assert!((hull.centroid - centre).norm() < 1e-6, "{:?}", hull.centroid - centre);
        // The samples are h = R sqrt(4 pi / n) apart (1.33 mm): a vertex's
        // normal, an average over faces that size, is off by less than h / R.
        let spacing_rad = (4.0 * std::f64::consts::PI / n as f64).sqrt();
        let worst_rad =
            hull.vertices.iter().zip(&hull.normals).map(|(p, n)| angle_rad(&(p - centre), n)).fold(0.0, f64::max);
        assert!(worst_rad < spacing_rad, "{worst_rad} vs {spacing_rad}");
        // A normal off by theta puts the margin point at sqrt(R² + d² + 2 R d cos theta)
        // from the centre, short of R + d by at most R d theta² / (2 (R + d)).
        let tolerance_m = radius_m * margin_m * spacing_rad.powi(2) / (2.0 * (radius_m + margin_m));
        let margin = offset(&hull, margin_m);
        let distances: Vec<f64> = margin.iter().map(|p| (p - centre).norm()).collect();
        let (lo, hi) = distances.iter().fold((f64::MAX, 0.0f64), |(lo, hi), &d| (lo.min(d), hi.max(d)));
        eprintln!(
            "sphere margin: {:.4}..{:.4} mm from the centre (tolerance {:.4} mm), worst normal {:.3} deg",
            lo * 1e3,
            hi * 1e3,
            tolerance_m * 1e3,
            worst_rad.to_degrees()
        );
        assert!(lo > radius_m + margin_m - tolerance_m - 1e-6 && hi < radius_m + margin_m + 1e-6);
        // Outward: every margin point is farther out than its vertex.
        assert!(hull.vertices.iter().zip(&hull.normals).all(|(p, n)| n.dot(&(p - centre)) > 0.99 * radius_m));
    }

    /// The distance from `q` (outside) to the ellipsoid of semi-axes `a`
    /// centred at the origin: the closest point is `a_i² q_i / (a_i² + t)`
    /// with t > 0 the root of `Σ (a_i q_i / (a_i² + t))² = 1`, by bisection.
    fn ellipsoid_distance(a: &Vector3<f64>, q: &Point3<f64>) -> f64 {
        let f = |t: f64| (0..3).map(|i| (a[i] * q[i] / (a[i] * a[i] + t)).powi(2)).sum::<f64>() - 1.0;
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if f(mid) > 0.0 { lo = mid } else { hi = mid }
        }
        let t = 0.5 * (lo + hi);
        let closest = Point3::from(Vector3::from_fn(|i, _| a[i] * a[i] * q[i] / (a[i] * a[i] + t)));
        (q - closest).norm()
    }

    #[test]
    fn eq14_margin_of_an_ellipsoid_is_at_the_margin_distance() {
        let axes = Vector3::new(9e-3, 7e-3, 5e-3);
        let margin_m = 7.5e-3;
        let points: Vec<_> = fibonacci_sphere(600).iter().map(|d| Point3::from(d.component_mul(&axes))).collect();
        let hull = convex_hull_with_normals(&points).unwrap();
        let mut worst_normal: f64 = 0.0;
        for (p, n) in hull.vertices.iter().zip(&hull.normals) {
            let truth = Vector3::from_fn(|i, _| p[i] / (axes[i] * axes[i]));
            worst_normal = worst_normal.max(angle_rad(&truth, n));
        }
        let errors: Vec<f64> =
            offset(&hull, margin_m).iter().map(|q| ellipsoid_distance(&axes, q) - margin_m).collect();
        let (lo, hi) = errors.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &e| (lo.min(e), hi.max(e)));
        eprintln!(
            "ellipsoid margin: distance - d_m in {:.4}..{:.4} mm, worst normal {:.2} deg",
            lo * 1e3,
            hi * 1e3,
            worst_normal.to_degrees()
        );
        // Moving d along a direction theta off the normal of a convex
        // surface ends between d cos(theta) and d from it.
        assert!(worst_normal < 5f64.to_radians());
        assert!(lo > -margin_m * (1.0 - worst_normal.cos()) - 1e-6, "{lo}");
        assert!(hi < 1e-6, "{hi}");
    }

    /// A tumor of radius 7.5 mm, 16 mm under the cap (its top 8.5 mm deep),
    /// off the apex, and its 7.5 mm margin.
    fn tumor_under_cap() -> (Point3<f64>, Vec<Point3<f64>>) {
        let c = cap_centre();
        let towards = Vector3::new(0.015, 0.010, CAP_RADIUS_M).normalize();
        let centre = c + towards * (CAP_RADIUS_M - 0.016);
        let points: Vec<_> = fibonacci_sphere(200).iter().map(|d| centre + d * 7.5e-3).collect();
        let hull = convex_hull_with_normals(&points).unwrap();
        (hull.centroid, offset(&hull, 7.5e-3))
    }

    #[test]
    fn cpp_on_the_cap_is_the_radial_projection() {
        let c = cap_centre();
        let (centroid, margin) = tumor_under_cap();
        let radial = |q: &Point3<f64>| c + (q - c).normalize() * CAP_RADIUS_M;
        // Noise-free: the radial projection, to the PCA plane's sagitta (0.17 mm).
        let surface = SurfaceCloud::new(cap_cloud(0.0, 5), up(), 0.010).unwrap();
        let projected = project(&margin, &surface, Projection::ClosestPoint, &centroid).unwrap();
        let max = margin.iter().zip(&projected).map(|(q, p)| (p - radial(q)).norm()).fold(0.0, f64::max);
        eprintln!("CPP vs radial projection, noise-free: max {:.3} mm", max * 1e3);
        assert!(max < 0.2e-3, "{max}");
        // Noisy (0.9 mm RMS): on the sphere to a fraction of the noise; along
        // it each foot moves by its depth (1-31 mm) times the local normal's
        // tilt (~2 deg mean, < 7 deg, see the surface's tests).
        let surface = SurfaceCloud::new(cap_cloud(0.9e-3, 5), up(), 0.010).unwrap();
        let projected = project(&margin, &surface, Projection::ClosestPoint, &centroid).unwrap();
        let (mut radial_max, mut along_mean, mut along_over_depth_max) = (0.0f64, 0.0, 0.0f64);
        for (q, p) in margin.iter().zip(&projected) {
            let truth = radial(q);
            radial_max = radial_max.max(((p - c).norm() - CAP_RADIUS_M).abs());
            let along = ((p - c).normalize() - (truth - c).normalize()).norm() * CAP_RADIUS_M;
            along_mean += along / margin.len() as f64;
            along_over_depth_max = along_over_depth_max.max(along / (truth - q).norm());
        }
        eprintln!(
            "CPP vs radial projection, noisy: off the sphere <= {:.3} mm, along it {:.3} mm mean, \
             <= {:.2} deg x depth",
            radial_max * 1e3,
            along_mean * 1e3,
            along_over_depth_max.atan().to_degrees()
        );
        assert!(radial_max < 0.5e-3);
        assert!(along_mean < 0.8e-3);
        assert!(along_over_depth_max < 7f64.to_radians().tan());
    }

    #[test]
    fn dpp_on_the_cap_shifts_every_point_alike_onto_the_surface() {
        let c = cap_centre();
        let (centroid, margin) = tumor_under_cap();
        for noise_m in [0.0, 0.9e-3] {
            let surface = SurfaceCloud::new(cap_cloud(noise_m, 9), up(), 0.010).unwrap();
            let projected = project(&margin, &surface, Projection::Direct, &centroid).unwrap();
            let direction = (surface.closest(&centroid).point - centroid).normalize();
            let mut off_sphere: f64 = 0.0;
            let mut worst_sin: f64 = 0.0;
            for (q, p) in margin.iter().zip(&projected) {
                let shift = p - q;
                assert!(shift.dot(&direction) > 0.0);
                worst_sin = worst_sin.max(shift.cross(&direction).norm() / shift.norm());
                off_sphere = off_sphere.max(((p - c).norm() - CAP_RADIUS_M).abs());
            }
            eprintln!(
                "DPP, noise {noise_m} m: off the sphere <= {:.3} mm, shifts parallel to {worst_sin:.1e}",
                off_sphere * 1e3
            );
            assert!(worst_sin < 1e-9);
            assert!(off_sphere < if noise_m == 0.0 { 0.3e-3 } else { 0.8e-3 }, "{off_sphere}");
        }
    }

    #[test]
    fn on_a_plane_dpp_and_cpp_coincide() {
        let mut rng = Rng(3);
        let plane: Vec<_> = (-16..=16)
            .flat_map(|i| (-16..=16).map(move |j| (i, j)))
            .map(|(i, j)| Point3::new(i as f64 * 0.003 + 1e-4 * rng.uniform(), j as f64 * 0.003, 0.0))
            .collect();
        let surface = SurfaceCloud::new(plane, up(), 0.010).unwrap();
        let centre = Point3::new(0.005, -0.003, -0.016);
        let points: Vec<_> = fibonacci_sphere(200).iter().map(|d| centre + d * 7.5e-3).collect();
        let hull = convex_hull_with_normals(&points).unwrap();
        let margin = offset(&hull, 7.5e-3);
        let dpp = project(&margin, &surface, Projection::Direct, &hull.centroid).unwrap();
        let cpp = project(&margin, &surface, Projection::ClosestPoint, &hull.centroid).unwrap();
        let worst = dpp.iter().zip(&cpp).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
        eprintln!("plane: DPP and CPP differ by <= {worst:.1e} m");
        assert!(worst < 1e-6);
        assert!(cpp.iter().zip(&margin).all(|(p, q)| p.z.abs() < 1e-9 && (p.xy() - q.xy()).norm() < 1e-9));
    }

    #[test]
    fn on_the_convex_cap_cpp_outlines_a_larger_area_than_dpp() {
        let (centroid, margin) = tumor_under_cap();
        let surface = SurfaceCloud::new(cap_cloud(0.0, 2), up(), 0.010).unwrap();
        let outline = |method| {
            let projected = project(&margin, &surface, method, &centroid).unwrap();
            let t = planar_hull_trajectory(&projected, &surface, &centroid).unwrap();
            assert!(t.points.iter().all(|p| projected.contains(p)));
            let frame = plane_coordinates(&t.ccp, &t.ccp_normal);
            let ring: Vec<[f64; 2]> = t.points.iter().map(|p| frame.to_plane(p)).collect();
            // Counter-clockwise seen from the camera (n_CCP faces it).
            assert!(t.ccp_normal.z > 0.0 && signed_area(&ring) > 0.0);
            ring
        };
        let (dpp, cpp) = (outline(Projection::Direct), outline(Projection::ClosestPoint));
        let (a_dpp, a_cpp, a_both) = plane_polygon_area_overlap(&dpp, &cpp);
        eprintln!(
            "planar hull areas: DPP {:.1} mm², CPP {:.1} mm² (ratio {:.3}), overlap {:.1} mm²; {} and {} outline points",
            a_dpp * 1e6,
            a_cpp * 1e6,
            a_cpp / a_dpp,
            a_both * 1e6,
            dpp.len(),
            cpp.len()
        );
        // A margin 15 mm round, 1-16 mm deep under a 150 mm sphere: CPP
        // spreads it by about R / (R - depth), ~1.06 in each direction.
        assert!(a_cpp > 1.08 * a_dpp);
        // A disc of radius ~15 mm: ~700 mm².
        assert!((5e-4..9e-4).contains(&a_dpp), "{a_dpp}");
        // DPP's outline lies inside CPP's.
        assert!(a_both > 0.99 * a_dpp);
    }

    #[test]
    fn resampled_loop_has_equal_steps_on_the_loop() {
        let square = [[0.0, 0.0], [0.01, 0.0], [0.01, 0.01], [0.0, 0.01]].map(|[x, y]| Point3::new(x, y, 0.002));
        let out = resample_loop(&square, 0.003);
        // 40 mm of loop in steps of at most 3 mm: 14 of 2.857 mm.
        assert_eq!(out.len(), 14);
        assert_eq!(out[0], square[0]);
        for k in 0..out.len() {
            let (a, b) = (out[k], out[(k + 1) % out.len()]);
            let on_edge = [a.x, a.y].iter().any(|&c| c.abs() < 1e-12 || (c - 0.01).abs() < 1e-12);
            assert!(on_edge && (a.z - 0.002).abs() < 1e-12);
            // Along an edge the chord is the arc; across a corner it is shorter.
            assert!((b - a).norm() <= 0.04 / 14.0 + 1e-12);
        }
        assert!(resample_loop(&[], 0.003).is_empty());
        assert_eq!(resample_loop(&square, 0.0), square.to_vec());
        assert_eq!(resample_loop(&square[..1], 0.003), square[..1].to_vec());
    }

    #[test]
    fn overlap_with_a_union_counts_the_shared_part_once() {
        let square = |x: f64, y: f64| vec![[x, y], [x + 1.0, y], [x + 1.0, y + 1.0], [x, y + 1.0]];
        // Two unit squares overlapping by half: a union of 1.5.
        let (a, union, both) = plane_union_area_overlap(&square(0.0, 0.0), &[square(0.0, 0.0), square(0.5, 0.0)]);
        assert!((a - 1.0).abs() < 1e-12 && (union - 1.5).abs() < 1e-12 && (both - 1.0).abs() < 1e-12);
    }

    #[test]
    fn polygon_areas_and_overlap() {
        let unit = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let shifted = unit.map(|[x, y]| [x + 0.5, y]);
        let (a, b, both) = plane_polygon_area_overlap(&unit, &shifted);
        assert!((a - 1.0).abs() < 1e-12 && (b - 1.0).abs() < 1e-12 && (both - 0.5).abs() < 1e-12);
        // A non-convex L (area 3), clockwise, against the unit square at its corner.
        let l_shape = [[0.0, 0.0], [0.0, 2.0], [1.0, 2.0], [1.0, 1.0], [2.0, 1.0], [2.0, 0.0]];
        let corner = unit.map(|[x, y]| [x + 0.5, y + 0.5]);
        let (a, _, both) = plane_polygon_area_overlap(&l_shape, &corner);
        assert!((a - 3.0).abs() < 1e-12 && (both - 0.75).abs() < 1e-12, "{a} {both}");
        assert_eq!(plane_polygon_area_overlap(&unit[..2], &unit), (0.0, 1.0, 0.0));
        assert!(plane_polygon_area_overlap(&[[f64::NAN, 0.0], [1.0, 0.0], [0.0, 1.0]], &unit).0.is_nan());
    }

    #[test]
    fn plane_frame_is_right_handed_and_round_trips() {
        let n = Unit::new_normalize(Vector3::new(0.3, -0.2, 0.9));
        let frame = plane_coordinates(&Point3::new(0.01, 0.02, 0.03), &n);
        assert!((frame.u.cross(&frame.v) - n.into_inner()).norm() < 1e-12);
        let q = [0.004, -0.007];
        let p = frame.from_plane(q) + n.into_inner() * 0.05;
        let back = frame.to_plane(&p);
        assert!((back[0] - q[0]).abs() < 1e-15 && (back[1] - q[1]).abs() < 1e-15);
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert_eq!(convex_hull_with_normals(&[]), Err(MarginError::Empty { what: "tumor points" }));
        let three = [Point3::origin(), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
        assert_eq!(convex_hull_with_normals(&three), Err(MarginError::TooFewPoints(3)));
        // Coplanar in a tilted plane, and collinear.
        let tilted: Vec<_> =
            (0..20).map(|i| Point3::new((i % 5) as f64 * 1e-3, (i / 5) as f64 * 1e-3, (i % 5) as f64 * 5e-4)).collect();
        assert_eq!(convex_hull_with_normals(&tilted), Err(MarginError::Flat));
        let line: Vec<_> = (0..6).map(|i| Point3::new(i as f64, 2.0 * i as f64, 3.0 * i as f64)).collect();
        assert_eq!(convex_hull_with_normals(&line), Err(MarginError::Flat));
        let mut nan: Vec<_> = fibonacci_sphere(10).iter().map(|d| Point3::from(*d)).collect();
        nan[3].y = f64::INFINITY;
        assert_eq!(convex_hull_with_normals(&nan), Err(MarginError::NonFinite { what: "tumor points", index: 3 }));

        assert_eq!("DPP".parse::<Projection>(), Ok(Projection::Direct));
        assert_eq!("cpp".parse::<Projection>(), Ok(Projection::ClosestPoint));
        let err = "closest".parse::<Projection>().unwrap_err();
        assert!(err.to_string().contains("\"dpp\"") && err.to_string().contains("\"closest\""), "{err}");

        let surface = SurfaceCloud::new(cap_cloud(0.0, 1), up(), 0.010).unwrap();
        let o = Point3::new(0.0, 0.0, -0.02);
        assert!(matches!(project(&[], &surface, Projection::Direct, &o), Err(MarginError::Empty { .. })));
        let far = Point3::new(f64::NAN, 0.0, 0.0);
        assert_eq!(project(&[o], &surface, Projection::Direct, &far), Err(MarginError::NonFiniteCentroid));
        let collinear: Vec<_> = (0..5).map(|i| Point3::new(i as f64 * 1e-3, 0.0, 0.0)).collect();
        assert_eq!(planar_hull_trajectory(&collinear, &surface, &o), Err(MarginError::DegeneratePlanarHull));
        assert_eq!(planar_hull_trajectory(&collinear[..1], &surface, &o), Err(MarginError::DegeneratePlanarHull));
    }
}
