//! The stereo camera of seed 004 (§III.D): a depth camera 13 cm above the
//! phantom, registered by ArUco markers to the landmark frame, which is
//! fixed to the mould: a capture is in the phantom's frame.
//!
//! A capture casts one ray per grid point (the paper downsampled its cloud
//! to a 3 mm grid) from the camera centre to the surface and returns the
//! hit, moved along the ray by the camera's depth bias and noise, and then
//! by the registration's error (one rigid error per seed: the calibration
//! was done once). Rays that meet the block's side walls return those
//! points, as a real camera would; that is where seed 004 saw its worst
//! normals.

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::phantom::Phantom;
use super::rng::SimRng;
use super::scenario::SensorSpec;
use crate::{DriverError, Stamp, SurfaceCamera, SurfaceScan};

/// The camera's height above the phantom's crest, m (seed 004: about 13 cm).
const CAMERA_HEIGHT_M: f64 = 0.13;
const NOISE_SALT: u64 = 0x5EED_CA3E_A000_0004;

#[derive(Debug, Clone)]
pub struct SimCamera {
    phantom: Arc<Phantom>,
    noise_m: f64,
    bias_m: f64,
    spacing_m: f64,
    seed: u64,
    /// The registration's error: the true phantom-to-reported transform.
    t_reported_phantom: Isometry3<f64>,
    seq: u64,
    last_s: f64,
    /// Set by the world every step.
    pub now_s: f64,
    pub silent: bool,
    pub nan: bool,
}

impl SimCamera {
    pub fn new(phantom: Arc<Phantom>, sensors: &SensorSpec, seed: u64) -> SimCamera {
        let mut rng = SimRng::new(seed ^ NOISE_SALT);
        let (sigma_t, sigma_r) = sensors.camera_registration_error;
        let dt = Vector3::new(rng.gauss(sigma_t), rng.gauss(sigma_t), rng.gauss(sigma_t));
        let dr = Vector3::new(rng.gauss(sigma_r), rng.gauss(sigma_r), rng.gauss(sigma_r));
        SimCamera {
            phantom,
            noise_m: sensors.camera_noise_m,
            bias_m: sensors.camera_bias_m,
            spacing_m: sensors.camera_spacing_m.max(0.5e-3),
            seed,
            t_reported_phantom: Isometry3::from_parts(Translation3::from(dt), UnitQuaternion::from_scaled_axis(dr)),
            seq: 0,
            last_s: 0.0,
            now_s: 0.0,
            silent: false,
            nan: false,
        }
    }
}

impl SurfaceCamera for SimCamera {
    fn capture(&mut self) -> Result<SurfaceScan, DriverError> {
        if self.silent {
            return Err(DriverError::Silent {
                device: "camera",
                last_s: self.last_s,
                silent_for_s: self.now_s - self.last_s,
            });
        }
        if self.nan {
            return Err(DriverError::NonFinite { device: "camera", what: "point cloud" });
        }
        self.seq += 1;
        self.last_s = self.now_s;
        let mut rng = SimRng::new(self.seed ^ NOISE_SALT ^ self.seq.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let size = self.phantom.size;
        let eye = Point3::new(0.0, 0.0, CAMERA_HEIGHT_M);
        let t_reported_phantom = self.t_reported_phantom;
        // The grid's phase moves with every capture, as a camera's
        // downsampling grid does against a surface it did not choose.
        let phase = [rng.uniform() * self.spacing_m, rng.uniform() * self.spacing_m];
        let nx = (size.x / self.spacing_m).floor() as i64;
        let ny = (size.y / self.spacing_m).floor() as i64;
        let mut points = Vec::with_capacity(((nx + 1) * (ny + 1)) as usize);
        for i in 0..=nx {
            for j in 0..=ny {
                let aim = Point3::new(
                    -size.x / 2.0 + phase[0] + i as f64 * self.spacing_m,
                    -size.y / 2.0 + phase[1] + j as f64 * self.spacing_m,
                    0.0,
                );
                let dir = (aim - eye).normalize();
                let Some((t0, _)) = self.phantom.ray_interval(&eye, &dir, 2.0 * CAMERA_HEIGHT_M + size.z) else {
                    continue;
                };
                let depth = t0 + self.bias_m + rng.gauss(self.noise_m);
                points.push(t_reported_phantom * (eye + dir * depth));
            }
        }
        let view_ref = t_reported_phantom.rotation * self.phantom.up();
        Ok(SurfaceScan { stamp: Stamp { t_s: self.now_s, seq: self.seq }, points_ref: points, view_ref })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::presets;

    #[test]
    fn the_cloud_lies_on_the_surface_within_the_noise_and_a_silent_camera_says_so() {
        let spec = presets::liver_tumor();
        let phantom = Arc::new(Phantom::new(&spec.phantom).unwrap());
        let mut cam = SimCamera::new(phantom.clone(), &spec.sensors, 3);
        let scan = cam.capture().unwrap();
        assert!(scan.points_ref.len() > 700, "{} points", scan.points_ref.len());
        // Distance along the normal to the true surface (phantom frame; the
        // registration error moves points by under a few mm at most).
        let t_phantom_reported = cam.t_reported_phantom.inverse();
        let depths: Vec<f64> = scan
            .points_ref
            .iter()
            .filter_map(|p| phantom.penetration(&(t_phantom_reported * p)).map(|(d, _)| d))
            .collect();
        let rms = (depths.iter().map(|d| d * d).sum::<f64>() / depths.len() as f64).sqrt();
        assert!(rms > 0.5e-3 && rms < 1.3e-3, "rms {rms}");
        assert_eq!(scan.stamp.seq, 1);
        cam.silent = true;
        assert!(matches!(cam.capture(), Err(DriverError::Silent { .. })));
        cam.silent = false;
        cam.nan = true;
        assert!(matches!(cam.capture(), Err(DriverError::NonFinite { .. })));
    }
}
