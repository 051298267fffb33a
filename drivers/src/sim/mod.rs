//! The simulator backend: a deterministic world stepped at a fixed period.
//!
//! Every random draw comes from one [`rng::SimRng`] seeded by the scenario's
//! seed (tissue speckle keys, per-step sensor noise, per-frame image noise and
//! Doppler fragmentation, in a fixed order), so the same scenario and seed give
//! bit-identical frames and readings.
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
pub mod contact;
pub mod doppler;
pub mod faults;
pub mod imaging;
pub mod kinematics;
pub mod output;
pub mod phantom;
pub mod presets;
pub mod rng;
pub mod scenario;
pub mod sensors;
pub mod world;

pub use scenario::{
    ArmModel, ArmSpec, ContactSpec, Device, FaultKind, FaultSpec, InclusionSpec, PhantomSpec, PoseSpec, ProbeSpec,
    ScenarioSpec, SensorSpec, SurfaceSpec, VesselSpec,
};
pub use world::{SimProbe, SimWorld};

/// A scenario the simulator cannot build.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("invalid scenario: {0}")]
    Invalid(String),
    #[error("the probe start pose is out of the arm's reach ({0})")]
    StartUnreachable(String),
}

#[cfg(test)]
mod tests;
