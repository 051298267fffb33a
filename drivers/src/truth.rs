//! What really happened in a simulated world. Only the run report's metric code
//! reads this; skills never get it.
//!
//! A world in another process (`sonotree driver sim`) publishes the same
//! truth on its rig's `truth/*` services (sonotree-ipc's `truth` module),
//! where the CLI's metrics mirror it: [`GroundTruth::facts`] once, the rest
//! after every step.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::ImageGeometry;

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
    /// The vessel, a branch, meets another in the latest B-mode frame, lumen
    /// and wall, as the frame draws them (deformed, squeezed, pulsing): its
    /// plane cut where the two join, at the bifurcation's carina. The same
    /// for every section of one vessel; false for a vessel that branches
    /// off none.
    pub meets_another: bool,
}

/// What stays the same over a run: the probe's imaging, the scenario's
/// scored target, and the phantom's vessels and inclusions in the phantom's
/// own frame. With [`GroundTruth::t_base_phantom`] of an instant they give
/// that instant's [`GroundTruth::vessels`] and [`GroundTruth::inclusions`]
/// (the phantom moves as one body: breathing, patient motion, a lift), which
/// is how a mirror of the truth in another process rebuilds them, bit for bit.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthFacts {
    pub geometry: ImageGeometry,
    /// The probe's B-mode frame rate, Hz.
    pub bmode_rate_hz: f64,
    /// The vessel the scenario names as the one to track (`target:`).
    pub target: Option<String>,
    /// In the order of [`GroundTruth::vessels`].
    pub vessels: Vec<VesselFacts>,
    /// Inclusions: centre pose in the phantom frame and semi-axes, m.
    pub inclusions: Vec<(Isometry3<f64>, Vector3<f64>)>,
    /// The phantom's upper surface, in its own frame.
    pub surface: SurfaceShape,
}

/// The shape of a phantom's upper surface in the phantom frame: its crest
/// at the origin, the outward normal there along +z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SurfaceShape {
    Plane,
    /// A cylinder of this radius whose axis runs along phantom y.
    Cylinder {
        radius_m: f64,
    },
    /// A sphere of this radius centred `radius_m` below the crest.
    Sphere {
        radius_m: f64,
    },
}

impl SurfaceShape {
    /// The surface point closest to `p` (phantom frame) and the outward
    /// normal there. Exact for these shapes; a point on the axis or at the
    /// centre takes the crest's normal.
    pub fn closest(&self, p: &Point3<f64>) -> (Point3<f64>, Vector3<f64>) {
        let towards = |centre: Point3<f64>, radius: f64, mut d: Vector3<f64>| {
            if d.norm() < 1e-12 {
                d = Vector3::z();
            }
            let n = d.normalize();
            (centre + n * radius, n)
        };
        match *self {
            SurfaceShape::Plane => (Point3::new(p.x, p.y, 0.0), Vector3::z()),
            SurfaceShape::Cylinder { radius_m } => {
                let axis = Point3::new(0.0, p.y, -radius_m);
                towards(axis, radius_m, Vector3::new(p.x, 0.0, p.z + radius_m))
            }
            SurfaceShape::Sphere { radius_m } => {
                let centre = Point3::new(0.0, 0.0, -radius_m);
                towards(centre, radius_m, p - centre)
            }
        }
    }
}

/// A vessel as the scenario describes it and the phantom builds it.
#[derive(Debug, Clone, PartialEq)]
pub struct VesselFacts {
    pub name: String,
    pub kind: VesselKind,
    /// The narrowest radius the scenario gives, before any stenosis, m.
    pub nominal_radius_m: f64,
    /// Wall thickness as the scenario gives it, m.
    pub wall_thickness_m: f64,
    /// Centreline points, phantom frame, m (resampled where a stenosis is).
    pub centerline_phantom: Vec<Point3<f64>>,
    /// Lumen radius at each point, stenoses applied, m.
    pub radii_m: Vec<f64>,
}

pub trait GroundTruth {
    /// What stays the same over the run (see [`TruthFacts`]).
    fn facts(&self) -> TruthFacts;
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
    /// All vessels of the phantom, where the phantom is now.
    fn vessels(&self) -> Vec<VesselTruth>;
    /// Vessel cross-sections in the plane of the probe's current pose.
    fn vessel_sections(&self) -> Vec<VesselSection>;
    /// Inclusions (tumours): centre in the base frame and semi-axes (m).
    fn inclusions(&self) -> Vec<(Isometry3<f64>, Vector3<f64>)>;
    /// Pose of the phantom in the base frame (with any fault displacement).
    fn t_base_phantom(&self) -> Isometry3<f64>;
    /// The catheter's tip (base frame) and the name of the vessel it is in,
    /// once a catheter is inserted.
    fn catheter_tip(&self) -> Option<(nalgebra::Point3<f64>, String)> {
        None
    }
    /// The tool tip's true pose in the tool arm's base frame (seed 004), if
    /// the rig has a tool arm.
    fn tool_tip_true(&self) -> Option<Isometry3<f64>> {
        None
    }
    /// The tool arm's base in the probe arm's base frame.
    fn t_base_toolbase_true(&self) -> Option<Isometry3<f64>> {
        None
    }
    /// Where the electrosurgical tool burnt the surface, base frame.
    fn burnt_track(&self) -> Vec<Point3<f64>> {
        Vec::new()
    }
}
