//! An electrosurgical unit whose output is read live (seed 004 §III.E: a
//! Valleylab Force FX-8, its two DB-15 ports read by a Teensy): the output
//! voltage and current, from which the power ratio r_P = P_out / P_des
//! (eq. 9-10) tells tool-tissue contact without a force sensor.

use crate::{DriverError, Stamp};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EsuReading {
    pub stamp: Stamp,
    /// Output voltage, V (RMS).
    pub voltage_v: f64,
    /// Output current, A (RMS).
    pub current_a: f64,
    /// The power setting, W.
    pub power_set_w: f64,
    /// The output is on.
    pub active: bool,
}

impl EsuReading {
    /// Eq. 10: r_P = U I / P_des (0 with the output off or no setting).
    pub fn power_ratio(&self) -> f64 {
        if self.active && self.power_set_w > 0.0 { self.voltage_v * self.current_a / self.power_set_w } else { 0.0 }
    }
}

pub trait Esu {
    fn reading(&mut self) -> Result<EsuReading, DriverError>;
    /// Switch the output on or off.
    fn set_output(&mut self, on: bool) -> Result<(), DriverError>;
    fn rate_hz(&self) -> f64;
}

/// The landmark frame both arms touch for their co-registration (seed 004
/// §III.C): its landmarks' positions in the frame's own coordinates (from
/// its design), and, for each arm, the tool tip's position in that arm's
/// base frame when the operator has placed it on a landmark.
pub trait LandmarkFrame {
    /// The landmarks in the frame's coordinates, m.
    fn design(&self) -> Vec<nalgebra::Point3<f64>>;
    /// The tip of `arm` (0: the probe arm, 1: the tool arm) on landmark
    /// `index`, as that arm's kinematics read it, its base frame, m.
    fn touch(&mut self, arm: usize, index: usize) -> Result<nalgebra::Point3<f64>, DriverError>;
}
