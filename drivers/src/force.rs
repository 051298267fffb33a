//! A six-axis force/torque reading (a flange F/T sensor, or the arm's
//! joint-torque estimate).

use crate::{DriverError, Stamp, Wrench};

/// Force on the probe from the environment, in the base frame, torque about
/// the probe origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WrenchReading {
    pub stamp: Stamp,
    pub wrench_base: Wrench,
}

pub trait ForceSensor {
    /// Latest wrench.
    fn wrench(&mut self) -> Result<WrenchReading, DriverError>;
    /// Sample rate, Hz.
    fn rate_hz(&self) -> f64;
}
