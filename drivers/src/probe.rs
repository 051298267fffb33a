//! An ultrasound probe and its scanner: B-mode and colour Doppler frames.

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use sonotree_engine::value::Image;

use crate::{DriverError, Stamp};

/// A frame as the scanner delivers it.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Acquisition time and frame sequence number (per stream); an unchanged
    /// `seq` means no new frame since the last call.
    pub stamp: Stamp,
    /// B-mode: grey, 1 channel. Doppler: RGB, 3 channels (colour flow over grey).
    pub image: Arc<Image>,
}

/// Size and placement of the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageGeometry {
    pub width_px: u32,
    pub height_px: u32,
    /// Pixel size (x across the array, y in depth), m.
    pub spacing_m: [f64; 2],
    /// Image width across the array, m.
    pub width_m: f64,
    /// Imaging depth, m.
    pub depth_m: f64,
}

impl ImageGeometry {
    /// Pose of the image frame in the probe frame: origin at the top-left pixel
    /// corner (x = -width/2 at the face), image x = probe x, image y = probe z
    /// (depth), image z = -probe y.
    pub fn t_probe_image(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(-self.width_m / 2.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
        )
    }

    /// Centre of pixel (u, v) (column, row; may be fractional) in the probe frame.
    pub fn pixel_to_probe(&self, u: f64, v: f64) -> Point3<f64> {
        Point3::new((u + 0.5) * self.spacing_m[0] - self.width_m / 2.0, 0.0, (v + 0.5) * self.spacing_m[1])
    }

    /// The (column, row) whose centre is nearest the in-plane point `p_probe`
    /// (its elevation y is ignored); fractional.
    pub fn probe_to_pixel(&self, p_probe: &Point3<f64>) -> [f64; 2] {
        [(p_probe.x + self.width_m / 2.0) / self.spacing_m[0] - 0.5, p_probe.z / self.spacing_m[1] - 0.5]
    }
}

pub trait Probe {
    fn geometry(&self) -> ImageGeometry;
    /// B-mode frame rate, Hz.
    fn bmode_rate_hz(&self) -> f64;
    /// Doppler frame rate, Hz (0 when the scanner has no colour Doppler).
    fn doppler_rate_hz(&self) -> f64;
    /// The newest B-mode frame.
    fn latest_bmode(&mut self) -> Result<Frame, DriverError>;
    /// The stamp of the newest B-mode frame, without its pixels: what a
    /// liveness check needs (a simulator need not render the frame for it).
    fn latest_bmode_stamp(&mut self) -> Result<Stamp, DriverError> {
        self.latest_bmode().map(|f| f.stamp)
    }
    /// The newest colour Doppler frame (RGB).
    fn latest_doppler(&mut self) -> Result<Frame, DriverError>;
    /// The newest X-plane pair of a matrix probe (seed 002 records Doppler
    /// in X-plane mode at 10 Hz): the colour Doppler cross-section (the same
    /// frame as `latest_doppler`) and the longitudinal plane, rotated 90 deg
    /// about the beam axis, with the same stamp. Linear arrays have none.
    fn latest_xplane(&mut self) -> Result<(Frame, Frame), DriverError> {
        Err(DriverError::NotAvailable { device: "probe", what: "X-plane imaging" })
    }
}
