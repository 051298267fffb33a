//! The sonotree application: what the CLI does beyond the engine, skills
//! and drivers: run reports and their metrics, recording to MCAP and replay,
//! plots, schemas and graphs. A library so that benchmarks and tests use the
//! same code as `sonotree` itself.

pub mod frames;
pub mod graph;
pub mod mcapfile;
pub mod metrics;
pub mod plot;
pub mod rawimage;
pub mod recording;
pub mod replay;
pub mod report;
pub mod schema;
pub mod summary;
