//! A force-sensitive resistor under the probe face (seed 003: used to cap the
//! normal force, e.g. lift off above 3.5 N). Scalar, drifting, not calibrated
//! to better than a few tenths of a newton.

use crate::{DriverError, Stamp};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FsrReading {
    pub stamp: Stamp,
    /// Normal force, N (>= 0 apart from drift and noise).
    pub force_n: f64,
}

pub trait Fsr {
    fn force(&mut self) -> Result<FsrReading, DriverError>;
    /// Sample rate, Hz.
    fn rate_hz(&self) -> f64;
}
