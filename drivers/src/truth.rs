//! What really happened in a simulated world. Only the run report's metric code
//! reads this; skills never get it.

use nalgebra::{Isometry3, Point3, Vector3};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VesselKind {
    Artery,
    Vein,
}

/// A vessel's true geometry, base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct VesselTruth {
    pub name: String,
    pub kind: VesselKind,
    /// Centreline points, base frame, m.
    pub centerline_base: Vec<Point3<f64>>,
    /// Lumen radius at each point, m.
    pub radii_m: Vec<f64>,
}

/// Where a vessel's centreline crosses the current image plane.
#[derive(Debug, Clone, PartialEq)]
pub struct VesselSection {
    /// Index into [`GroundTruth::vessels`].
    pub vessel: usize,
    pub kind: VesselKind,
    /// (column, row), fractional pixels; may lie outside the image.
    pub center_px: [f64; 2],
    /// The crossing point in the probe frame, m.
    pub center_probe: Point3<f64>,
    /// Lumen radius there, m.
    pub radius_m: f64,
    /// Inside the image bounds and the tissue.
    pub in_image: bool,
}

pub trait GroundTruth {
    /// True pose of the probe (includes compliance, backlash, faults).
    fn t_base_probe_true(&self) -> Isometry3<f64>;
    /// True flange pose.
    fn t_base_flange_true(&self) -> Isometry3<f64>;
    /// True force of the tissue on the probe, base frame, N.
    fn contact_force_true(&self) -> Vector3<f64>;
    /// True normal (along the surface normal) contact force, N, >= 0.
    fn normal_force_true(&self) -> f64;
    /// Fraction of the array's columns coupled to the tissue, 0..=1.
    fn coupled_fraction(&self) -> f64;
    /// All vessels of the phantom.
    fn vessels(&self) -> Vec<VesselTruth>;
    /// Vessel cross-sections in the plane of the probe's current pose.
    fn vessel_sections(&self) -> Vec<VesselSection>;
    /// Inclusions (tumours): centre in the base frame and semi-axes (m).
    fn inclusions(&self) -> Vec<(Isometry3<f64>, Vector3<f64>)>;
    /// Pose of the phantom in the base frame (with any fault displacement).
    fn t_base_phantom(&self) -> Isometry3<f64>;
}
