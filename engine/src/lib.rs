//! sonotree-engine: the behaviour-tree procedure engine. It knows trees,
//! units, blackboards, guards and time; it knows nothing about ultrasound.

pub mod blackboard;
pub mod builtins;
pub mod diag;
pub mod event;
pub mod hazards;
pub mod limits;
pub mod load;
pub mod run;
pub mod skill;
pub mod tree;
pub mod units;
pub mod value;
pub mod work;
pub mod yaml;

pub use load::{LoadOptions, Procedure, load_file, load_str};
pub use run::{Clock, MonotonicClock, Outcome, Runner, SimClock, TickTiming};
pub use skill::{Context, Declared, Manifest, ParamSpec, Registry, Skill};
/// The derive of [`Declared`]: a skill's manifest and constructor from its struct.
pub use sonotree_macros::Declared;
pub use tree::Status;
pub use work::{Cancel, Worker, WorkerError};
