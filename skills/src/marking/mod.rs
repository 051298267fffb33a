//! The marking family (seed 004, tumor margin marking, §III.C-§III.G): the
//! tumour scan, and the geometry between a stereo camera's surface cloud, the
//! scan's point set and the trajectory a second arm marks on the organ.
//!
//! - [`tumor`]: the hypoechoic tumour in a B-mode frame;
//! - [`scan`]: the skills `segment_tumor` and `scan_tumor` (three passes);
//! - [`plan`]: the skills `capture_surface` and `plan_margin`;
//! - [`tool`]: the marking arm's skills `coregister_arms`, `mark` and the
//!   energy guard `tool_outside_margin`;
//! - [`surface`]: the organ surface as a point cloud with PCA normals
//!   (§III.D), its closest point and projection along a direction (eq. 23-25);
//! - [`margin`]: the tumour's convex hull with outward normals, the margin
//!   (eq. 11-14), its projection onto the surface (DPP / CPP, §III.G), the
//!   planar hull trajectory and the areas of the metrics (§III.I);
//! - [`coregistration`]: the arms' frames from touched landmarks (eq. 8).
//!
//! The geometry modules are pure functions of their inputs (no driver, no
//! blackboard); points are in metres, in one frame (the probe arm's base).

pub mod coregistration;
pub mod margin;
pub mod plan;
pub mod scan;
pub mod surface;
pub mod tool;
pub mod tumor;

use sonotree_engine::Registry;

use crate::Rig;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    scan::register(r)?;
    plan::register(r)?;
    tool::register(r)
}
