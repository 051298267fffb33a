//! Planning (seed 000, TCAR, RA-L 2023, §II.C-II.E): the pure geometry
//! between a robotic sweep and a catheter path.
//!
//! - [`reconstruction`]: posed lumen masks → voxel volume (§II.C, Fig. 3b)
//!   and its iso-surface / interior as point clouds;
//! - [`centerline`]: skeleton by contraction, branch graph and branch choice
//!   (§II.D, Algorithm 1 lines 1-8);
//! - [`catheter_path`]: the walk along the chosen branch (Algorithm 1 lines
//!   9-20);
//! - [`registration`]: centre of mass, inertia axes and radius (eq. 2-7) and
//!   point-to-point ICP (§II.E).
//!
//! Everything here is a pure function of its inputs (no driver, no
//! blackboard); points are in the robot base frame, in metres.

pub mod catheter_path;
pub mod centerline;
pub mod reconstruction;
pub mod registration;
mod spatial;
#[cfg(test)]
mod synthetic;
