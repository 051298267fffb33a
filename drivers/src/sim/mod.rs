//! The simulator backend: a deterministic world stepped at a fixed period.
//!
//! Every random draw is fixed by the scenario's seed: the world's
//! [`rng::SimRng`] draws the tissue speckle key and the per-step sensor noise
//! in a fixed order; each frame's image noise and Doppler fragmentation come
//! from a generator seeded by (seed, stream, frame sequence number). Frames are
//! synthesised lazily, when first read, so the same scenario and seed give
//! bit-identical frames and readings whichever frames a consumer reads.
//!
//! Scenario files (YAML under `scenarios/`) are read by [`scenario_file`].
//!
//! ```no_run
//! use sonotree_drivers::Drivers;
//! use sonotree_drivers::sim::{SimWorld, presets};
//! let mut world = SimWorld::new(presets::femoral_leg(1)).expect("preset is valid");
//! world.step(0.04);
//! let frame = world.probe().expect("sim has a probe").latest_bmode();
//! ```

pub mod arm;
pub mod bmode;
pub mod camera;
pub mod catheter;
pub mod contact;
pub mod doppler;
pub mod faults;
pub mod flow;
pub mod imaging;
pub mod isa;
pub mod kinematics;
mod lattice_rows;
pub mod motion;
pub mod output;
pub mod phantom;
pub mod presets;
pub mod probe;
pub mod rng;
pub mod scenario;
pub mod scenario_file;
pub mod sensors;
pub mod tissue;
pub mod tool;
pub mod world;

pub use catheter::{CatheterSpec, MagnetSpec};
pub use probe::SimProbe;
pub use scenario::{
    ArmModel, ArmSpec, BoneSpec, ContactSpec, Device, DopplerSpec, FaultKind, FaultSpec, InclusionSpec, MotionSpec,
    PatientShift, PhantomSpec, PoseSpec, ProbeSpec, ScenarioSpec, SensorSpec, StenosisSpec, SurfaceSpec, TissueSpec,
    VesselSpec,
};
pub use scenario_file::{
    find_scenarios_dir, load_scenario, parse_scenario, resolve_scenario, scenario_names, world_from_file,
    world_from_name,
};
pub use world::SimWorld;

/// A scenario the simulator cannot build.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("invalid scenario: {0}")]
    Invalid(String),
    #[error("the probe start pose is out of the arm's reach ({0})")]
    StartUnreachable(String),
}

#[cfg(test)]
mod physics_tests;
#[cfg(test)]
mod tests;
