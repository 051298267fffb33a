//! A stereo (depth) camera looking at the organ surface (seed 004 §III.D:
//! an Intel RealSense D405 about 13 cm above the phantom, standing in for a
//! stereo endoscope). Its ArUco markers are on the landmark frame the arms
//! are co-registered on (§III.D: "ArUco markers attached to the 3D-printed
//! frame used for IR tracking and arm co-registration"), so a capture is a
//! point cloud in that reference frame, with the markers' registration
//! error in it. It reaches an arm's base through that arm's co-registration
//! (eq. 8), which reads the landmarks through the same kinematics the
//! tumour scan does: an arm's error common to both cancels.

use nalgebra::{Point3, Unit, Vector3};

use crate::{DriverError, Stamp};

/// One capture of the surface.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceScan {
    pub stamp: Stamp,
    /// Surface points, landmark (reference) frame, m (downsampled to the
    /// camera's grid).
    pub points_ref: Vec<Point3<f64>>,
    /// From the surface towards the camera, landmark frame: the side the
    /// surface's outward normals face.
    pub view_ref: Unit<Vector3<f64>>,
}

pub trait SurfaceCamera {
    /// Take one point cloud of the surface in view.
    fn capture(&mut self) -> Result<SurfaceScan, DriverError>;
}
