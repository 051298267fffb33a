//! sonotree-engine: the behaviour-tree procedure engine. It knows trees,
//! units, blackboards, guards and time; it knows nothing about ultrasound.

pub mod diag;
pub mod units;
pub mod value;
