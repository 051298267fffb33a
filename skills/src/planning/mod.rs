//! The planning family (seed 000, TCAR, RA-L 2023, §II.C-II.E): the robotic
//! sweep, and the pure geometry between it and a catheter path.
//!
//! - [`sweep`]: the swipe of eq. 1, one image per reached pose (a skill);
//! - [`reconstruction`]: posed lumen masks → voxel volume (§II.C, Fig. 3b)
//!   and its iso-surface / interior as point clouds;
//! - [`centerline`]: skeleton by contraction, branch graph and branch choice
//!   (§II.D, Algorithm 1 lines 1-8);
//! - [`catheter_path`]: the walk along the chosen branch (Algorithm 1 lines
//!   9-20);
//! - [`registration`]: centre of mass, inertia axes and radius (eq. 2-7) and
//!   point-to-point ICP (§II.E);
//! - [`skills`]: the skills that run those on the blackboard's data.
//!
//! The geometry modules are pure functions of their inputs (no driver, no
//! blackboard); points are in the robot base frame, in metres.

pub mod catheter_path;
pub mod centerline;
pub mod reconstruction;
pub mod registration;
pub mod skills;
pub(crate) mod spatial;
pub mod sweep;
#[cfg(test)]
mod synthetic;

use sonotree_engine::Registry;

use crate::Rig;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    sweep::register(r)?;
    skills::register(r)
}
