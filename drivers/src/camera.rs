//! A stereo (depth) camera looking at the organ surface (seed 004 §III.D:
//! an Intel RealSense D405 about 13 cm above the phantom, standing in for a
//! stereo endoscope). It is registered to the probe arm's base beforehand
//! (hand-eye calibration by ArUco markers), so a capture is a point cloud in
//! that base frame; the registration's error is part of what it returns.

use nalgebra::{Point3, Unit, Vector3};

use crate::{DriverError, Stamp};

/// One capture of the surface.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceScan {
    pub stamp: Stamp,
    /// Surface points, base frame, m (downsampled to the camera's grid).
    pub points_base: Vec<Point3<f64>>,
    /// From the surface towards the camera, base frame: the side the
    /// surface's outward normals face.
    pub view_base: Unit<Vector3<f64>>,
}

pub trait SurfaceCamera {
    /// Take one point cloud of the surface in view.
    fn capture(&mut self) -> Result<SurfaceScan, DriverError>;
}
