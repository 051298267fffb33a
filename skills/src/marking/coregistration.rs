//! Arm co-registration from touched landmarks (seed 004 §III.C, eq. 8): the
//! landmarks of a 3D-printed frame are placed so that the vector between some
//! pairs is an axis of the reference (phantom) frame; touching them with an
//! arm's tooltip measures those axes in the arm's base frame, which gives the
//! rotation, and eq. 8 then the origin.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use thiserror::Error;

/// A pair's reference vector may leave its axis by at most this fraction of
/// its length (the landmarks' design puts them on the axis).
const OFF_AXIS_FRACTION: f64 = 1e-3;

/// The measured axes must be at least this far from parallel (sin of the angle).
const MIN_AXES_SIN: f64 = 0.1;

/// An axis of the reference frame that a pair of landmarks lies along.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    X,
    Y,
}

impl Axis {
    fn unit(self) -> Vector3<f64> {
        match self {
            Axis::X => Vector3::x(),
            Axis::Y => Vector3::y(),
        }
    }
}

/// An arm's base frame relative to the reference frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coregistration {
    /// Maps reference coordinates into the arm's base frame (`T_PSM^REF`).
    pub t_psm_ref: Isometry3<f64>,
    /// The fiducial registration error: RMS of `|p_psm − T p_ref|` over the
    /// landmarks (the paper reports 0.65 ± 0.21 mm).
    pub fre_m: f64,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum CoregError {
    #[error("{reference} reference landmarks but {measured} measured ones")]
    LengthMismatch { reference: usize, measured: usize },
    #[error("co-registration needs at least 3 landmarks, got {0}")]
    TooFewLandmarks(usize),
    #[error("landmark {0} is not finite")]
    NonFinite(usize),
    #[error("axis pair ({0}, {1}) names a landmark that does not exist")]
    BadIndex(usize, usize),
    #[error("no landmark pair measures the reference frame's {0:?} axis")]
    MissingAxis(Axis),
    #[error("landmarks {0} and {1} are not along the reference {2:?} axis in the reference frame")]
    NotAlongAxis(usize, usize, Axis),
    #[error("the measured {0:?} axis vanishes (its pairs' vectors cancel)")]
    DegenerateAxis(Axis),
    #[error("the measured x and y axes are almost parallel: the landmarks were touched wrongly")]
    ParallelAxes,
}

/// `T_PSM^REF` from landmarks known in the reference frame (`p_ref`) and
/// touched by the arm (`p_psm`, same order), §III.C and eq. 8.
///
/// Each `(i, j, axis)` of `axis_pairs` says that `p_ref[j] − p_ref[i]` lies
/// along `axis` (either way: the sign is read from `p_ref`); the measured
/// `p_psm[j] − p_psm[i]` is that axis in the arm frame. The measured vectors
/// of an axis are summed before normalising, so a long baseline, whose
/// direction is less affected by the touch error, weighs more than a short
/// one. "Adjusted both axes to result in perpendicular axes": here
/// symmetrically, each rotated by half the excess about their common normal
/// (both are measured alike, neither is the better); z = x × y. Then eq. 8:
/// `p = (1/n) Σ (p_psm_j − R p_ref_j)`, the least-squares origin given `R`.
pub fn coregister(
    p_ref: &[Point3<f64>],
    p_psm: &[Point3<f64>],
    axis_pairs: &[(usize, usize, Axis)],
) -> Result<Coregistration, CoregError> {
    if p_ref.len() != p_psm.len() {
        return Err(CoregError::LengthMismatch { reference: p_ref.len(), measured: p_psm.len() });
    }
    let n = p_ref.len();
    if n < 3 {
        return Err(CoregError::TooFewLandmarks(n));
    }
    let finite = |p: &Point3<f64>| p.coords.iter().all(|x| x.is_finite());
    if let Some(j) = (0..n).find(|&j| !finite(&p_ref[j]) || !finite(&p_psm[j])) {
        return Err(CoregError::NonFinite(j));
    }
    let mut sums = [Vector3::zeros(), Vector3::zeros()];
    let mut counts = [0usize; 2];
    for &(i, j, axis) in axis_pairs {
        if i >= n || j >= n {
            return Err(CoregError::BadIndex(i, j));
        }
        let reference = p_ref[j] - p_ref[i];
        let along = reference.dot(&axis.unit());
        // Finite inputs (checked above): `along` is finite.
        if along == 0.0 || (reference - axis.unit() * along).norm() > OFF_AXIS_FRACTION * along.abs() {
            return Err(CoregError::NotAlongAxis(i, j, axis));
        }
        let slot = axis as usize;
        sums[slot] += (p_psm[j] - p_psm[i]) * along.signum();
        counts[slot] += 1;
    }
    let axis_of = |axis: Axis| {
        let slot = axis as usize;
        if counts[slot] == 0 {
            return Err(CoregError::MissingAxis(axis));
        }
        nalgebra::Unit::try_new(sums[slot], 1e-12).ok_or(CoregError::DegenerateAxis(axis))
    };
    let (x, y) = (axis_of(Axis::X)?, axis_of(Axis::Y)?);
    if x.cross(&y).norm() < MIN_AXES_SIN {
        return Err(CoregError::ParallelAxes);
    }
    // Symmetric orthogonalisation: the bisector and its perpendicular in the
    // x-y plane are exact; x and y are put at ±45° from the bisector.
    let bisector = (x.into_inner() + y.into_inner()).normalize();
    let across = (x.into_inner() - y.into_inner()).normalize();
    let x_axis = (bisector + across).normalize();
    let y_axis = (bisector - across).normalize();
    let z_axis = x_axis.cross(&y_axis);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_axis, y_axis, z_axis]));
    // Eq. 8.
    let origin = (0..n).fold(Vector3::zeros(), |s, j| s + (p_psm[j].coords - rotation * p_ref[j].coords)) / n as f64;
    let t_psm_ref = Isometry3::from_parts(Translation3::from(origin), UnitQuaternion::from_rotation_matrix(&rotation));
    let fre_m = ((0..n).map(|j| (p_psm[j] - t_psm_ref * p_ref[j]).norm_squared()).sum::<f64>() / n as f64).sqrt();
    Ok(Coregistration { t_psm_ref, fre_m })
}

/// Arm b's base frame in arm a's: `T_PSMa^PSMb = T_PSMa^REF (T_PSMb^REF)⁻¹`,
/// which maps a point touched by arm b into arm a's coordinates.
pub fn relative(a: &Coregistration, b: &Coregistration) -> Isometry3<f64> {
    a.t_psm_ref * b.t_psm_ref.inverse()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::marking::surface::tests::Rng;

    type AxisPairs = Vec<(usize, usize, Axis)>;

    /// A frame of 8 landmarks at the corners of an 80 x 60 x 20 mm box;
    /// the x pairs along its x edges, the y pairs along its y edges.
    fn frame() -> (Vec<Point3<f64>>, AxisPairs) {
        let mut points = Vec::new();
        for z in [0.0, 0.02] {
            for y in [0.0, 0.06] {
                for x in [0.0, 0.08] {
                    points.push(Point3::new(x, y, z));
                }
            }
        }
        let pairs = vec![
            (0, 1, Axis::X),
            (2, 3, Axis::X),
            (4, 5, Axis::X),
            (7, 6, Axis::X),
            (0, 2, Axis::Y),
            (1, 3, Axis::Y),
            (4, 6, Axis::Y),
            (5, 7, Axis::Y),
        ];
        (points, pairs)
    }

    fn truth(angle_z_deg: f64, tilt_deg: f64, t: Vector3<f64>) -> Isometry3<f64> {
        let r = UnitQuaternion::from_euler_angles(tilt_deg.to_radians(), -0.6 * tilt_deg.to_radians(), 0.0)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle_z_deg.to_radians());
        Isometry3::from_parts(Translation3::from(t), r)
    }

    fn touched(t: &Isometry3<f64>, p_ref: &[Point3<f64>], noise_m: f64, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = Rng(seed);
        p_ref.iter().map(|p| t * p + Vector3::new(rng.gauss(), rng.gauss(), rng.gauss()) * noise_m).collect()
    }

    #[test]
    fn eq8_recovers_a_known_transform_from_noisy_landmarks() {
        let (p_ref, pairs) = frame();
        let t = truth(20.0, 3.0, Vector3::new(0.05, -0.02, 0.03));
        let noise_m = 0.2e-3;
        let mut worst_deg: f64 = 0.0;
        let mut worst_mm: f64 = 0.0;
        let mut fres = Vec::new();
        for seed in 1..=10 {
            let p_psm = touched(&t, &p_ref, noise_m, seed);
            let c = coregister(&p_ref, &p_psm, &pairs).unwrap();
            worst_deg = worst_deg.max(c.t_psm_ref.rotation.angle_to(&t.rotation).to_degrees());
            worst_mm = worst_mm.max((c.t_psm_ref.translation.vector - t.translation.vector).norm() * 1e3);
            fres.push(c.fre_m);
        }
        let fre_mean = fres.iter().sum::<f64>() / fres.len() as f64;
        eprintln!(
            "eq. 8 over 10 seeds: rotation <= {worst_deg:.3} deg, translation <= {worst_mm:.3} mm, FRE mean {:.3} mm",
            fre_mean * 1e3
        );
        assert!(worst_deg < 0.5);
        assert!(worst_mm < 0.5);
        // The noise of a 3D touch is sqrt(3) * 0.2 mm = 0.35 mm RMS; the fit
        // absorbs a little of it.
        assert!((0.2e-3..0.45e-3).contains(&fre_mean), "{fre_mean}");

        // Noise-free: exact.
        let exact = coregister(&p_ref, &touched(&t, &p_ref, 0.0, 1), &pairs).unwrap();
        assert!(exact.t_psm_ref.rotation.angle_to(&t.rotation) < 1e-12);
        assert!((exact.t_psm_ref.translation.vector - t.translation.vector).norm() < 1e-12);
        assert!(exact.fre_m < 1e-12);
    }

    #[test]
    fn relative_maps_one_arms_points_into_the_others() {
        let (p_ref, pairs) = frame();
        let ta = truth(20.0, 3.0, Vector3::new(0.05, -0.02, 0.03));
        let tb = truth(-35.0, -2.0, Vector3::new(-0.10, 0.04, 0.01));
        let a = coregister(&p_ref, &touched(&ta, &p_ref, 0.0, 1), &pairs).unwrap();
        let b = coregister(&p_ref, &touched(&tb, &p_ref, 0.0, 1), &pairs).unwrap();
        let ab = relative(&a, &b);
        let q = Point3::new(0.01, 0.02, 0.03);
        assert!((ab * (tb * q) - ta * q).norm() < 1e-12);
    }

    #[test]
    fn bad_landmarks_are_errors() {
        let (p_ref, pairs) = frame();
        let p_psm = p_ref.clone();
        assert_eq!(
            coregister(&p_ref, &p_psm[..7], &pairs),
            Err(CoregError::LengthMismatch { reference: 8, measured: 7 })
        );
        assert_eq!(coregister(&p_ref[..2], &p_psm[..2], &pairs), Err(CoregError::TooFewLandmarks(2)));
        let only_x: Vec<_> = pairs.iter().copied().filter(|p| p.2 == Axis::X).collect();
        assert_eq!(coregister(&p_ref, &p_psm, &only_x), Err(CoregError::MissingAxis(Axis::Y)));
        assert_eq!(coregister(&p_ref, &p_psm, &[(0, 9, Axis::X)]), Err(CoregError::BadIndex(0, 9)));
        assert_eq!(coregister(&p_ref, &p_psm, &[(0, 3, Axis::X)]), Err(CoregError::NotAlongAxis(0, 3, Axis::X)));
        // The arm touched the y landmarks where the x ones are.
        let mut wrong = p_psm.clone();
        wrong[2] = p_psm[1];
        assert_eq!(coregister(&p_ref, &wrong, &[(0, 1, Axis::X), (0, 2, Axis::Y)]), Err(CoregError::ParallelAxes));
        wrong[2] = p_psm[0];
        assert_eq!(
            coregister(&p_ref, &wrong, &[(0, 1, Axis::X), (0, 2, Axis::Y)]),
            Err(CoregError::DegenerateAxis(Axis::Y))
        );
        let mut nan = p_psm.clone();
        nan[4].x = f64::NAN;
        assert_eq!(coregister(&p_ref, &nan, &pairs), Err(CoregError::NonFinite(4)));
        assert!(CoregError::MissingAxis(Axis::Y).to_string().contains("Y axis"));
    }
}
