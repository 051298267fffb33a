//! The catheter family (seed 000): the magnetic catheter's insertion along
//! its planned path under the tracker's binary feedback.

pub mod insertion;

use sonotree_engine::Registry;

use crate::Rig;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    insertion::register(r)
}
