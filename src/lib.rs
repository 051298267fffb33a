//! The sonotree application: what the CLI does beyond the engine, skills,
//! drivers and recordings (sonotree-record: MCAP and replay): run reports and
//! their metrics, plots, schemas and graphs, campaigns over populations of
//! patients, and the studio (a local web app to check and edit procedures). A library so that benchmarks and tests use the same code as
//! `sonotree` itself.

pub mod campaign;
pub mod coupling_score;
pub mod driver;
pub mod frames;
pub mod graph;
pub mod hazards;
pub mod metrics;
pub mod plot;
pub mod report;
pub mod schema;
pub mod segmentation_score;
pub mod studio;
pub mod summary;

/// The rig's backend (the simulator, the IPC link, a replay), unwrapped from
/// the recorder when the run is recorded.
pub fn backend(rig: &sonotree_skills::Rig) -> &dyn std::any::Any {
    let any: &dyn std::any::Any = rig.drivers.as_ref();
    match any.downcast_ref::<sonotree_drivers::record::RecordingDrivers>() {
        Some(r) => r.inner(),
        None => any,
    }
}

/// Exit codes of the command line.
pub mod exit {
    pub const OK: u8 = 0;
    /// The procedure failed (or was interrupted, or hit its time limit).
    pub const FAILED: u8 = 1;
    /// Invalid input: a procedure, scenario, argument or rig that cannot be used.
    pub const INVALID: u8 = 2;
    /// A procedure guard (under `guards:`) aborted the run. A `guard:` in the
    /// tree that trips fails its subtree: FAILED, unless the tree recovers.
    pub const GUARD: u8 = 3;
}
