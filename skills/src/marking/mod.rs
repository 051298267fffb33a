//! The marking family (seed 004, tumor margin marking, §III.C-§III.G): the
//! pure geometry between a stereo camera's surface cloud, an ultrasound scan
//! of a tumor and the trajectory a second arm marks on the organ.
//!
//! - [`surface`]: the organ surface as a point cloud with PCA normals
//!   (§III.D), its closest point and projection along a direction (eq. 23-25);
//! - [`margin`]: the tumor's convex hull with outward normals, the margin
//!   (eq. 11-14), its projection onto the surface (DPP / CPP, §III.G), the
//!   planar hull trajectory and the areas of the metrics (§III.I);
//! - [`coregistration`]: the arms' frames from touched landmarks (eq. 8).
//!
//! The modules are pure functions of their inputs (no driver, no
//! blackboard); points are in metres, in one frame (the probe arm's base).

pub mod coregistration;
pub mod margin;
pub mod surface;
