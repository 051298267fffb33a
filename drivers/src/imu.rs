//! An IMU on the probe (seed 003: Bosch BNO055, gravity vector only).

use nalgebra::Vector3;

use crate::{DriverError, Stamp};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuReading {
    pub stamp: Stamp,
    /// Gravity in the probe frame, m/s^2 (points down: about (0, 0, 9.81) when
    /// the beam points straight down), as the BNO055 gravity output.
    pub gravity_probe: Vector3<f64>,
    /// Angular rate of the probe in the probe frame, rad/s.
    pub angular_rate_probe: Vector3<f64>,
}

pub trait Imu {
    fn reading(&mut self) -> Result<ImuReading, DriverError>;
    /// Sample rate, Hz.
    fn rate_hz(&self) -> f64;
}
