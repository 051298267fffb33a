//! The planning family (seed 000, TCAR): the robotic sweep, the vessel's
//! 3D reconstruction, its centre line, the catheter's path, and the
//! registration of the pre-operative model to the patient.

pub mod sweep;

use sonotree_engine::Registry;

use crate::Rig;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    sweep::register(r)
}
