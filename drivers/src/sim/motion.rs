//! Patient motion: a slow random drift (lateral and rotational), occasional
//! twitches and breathing, as a displacement of the phantom in its own frame.
//!
//! Every component is smooth (sums of sinusoids, raised-cosine twitches, a
//! sin^2 breath), so the contact force the motion causes is what a force
//! controller would feel, not the damping spike of a step. The vertical step
//! of the `probe_lifted` fault stays available as an explicit fault.

use std::f64::consts::{PI, TAU};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::rng::SimRng;
use super::scenario::MotionSpec;

/// Sinusoids summed per drift axis, and their periods relative to the slowest.
const DRIFT_PERIODS: [f64; 4] = [1.0, 0.62, 0.41, 0.27];
/// Twitches are drawn for this long; later ones repeat the pattern.
const HORIZON_S: f64 = 3600.0;

#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    spec: MotionSpec,
    /// Per axis (x, y, rotation about z): (amplitude, angular frequency, phase) per sinusoid.
    drift: [[(f64, f64, f64); 4]; 3],
    /// Twitches: start time and direction (unit, in the surface plane).
    twitches: Vec<(f64, Vector3<f64>)>,
}

impl Motion {
    /// The motion of a scenario; its draws come from their own generator so
    /// that motion and sensor noise do not shift each other.
    pub fn new(spec: &MotionSpec, seed: u64) -> Motion {
        let mut rng = SimRng::new(seed ^ 0x4D6F_7469_6F6E_2121);
        let k = DRIFT_PERIODS.len() as f64;
        let period = spec.drift_period_s.max(0.1);
        let mut drift = [[(0.0, 0.0, 0.0); 4]; 3];
        for (axis, sinusoids) in drift.iter_mut().enumerate() {
            // Equal amplitudes whose summed variance is the spec's.
            let std = match axis {
                0 => spec.drift_m,
                1 => 0.5 * spec.drift_m,
                _ => spec.drift_rotation_rad,
            };
            let amp = std * (2.0 / k).sqrt();
            for (s, rel) in sinusoids.iter_mut().zip(DRIFT_PERIODS) {
                *s = (amp, TAU / (period * rel), TAU * rng.uniform());
            }
        }
        let mut twitches = Vec::new();
        if spec.twitch_every_s > 0.0 && spec.twitch_m > 0.0 {
            let mut t = 0.0;
            loop {
                t += -spec.twitch_every_s * (1.0 - rng.uniform()).ln();
                if t > HORIZON_S {
                    break;
                }
                let a = TAU * rng.uniform();
                twitches.push((t, Vector3::new(a.cos(), 0.3 * a.sin(), 0.0)));
            }
        }
        Motion { spec: *spec, drift, twitches }
    }

    /// Whether the patient moves at all.
    pub fn is_still(&self) -> bool {
        let s = &self.spec;
        s.drift_m == 0.0 && s.drift_rotation_rad == 0.0 && self.twitches.is_empty() && s.breathing_m == 0.0
    }

    /// The phantom's displacement at `t_s`, in the phantom frame.
    pub fn displacement(&self, t_s: f64) -> Isometry3<f64> {
        if self.is_still() {
            return Isometry3::identity();
        }
        let sum = |axis: usize| -> f64 {
            // Relative to t = 0, so the patient starts where the scenario puts it.
            self.drift[axis].iter().map(|&(a, w, p)| a * ((w * t_s + p).sin() - p.sin())).sum()
        };
        let mut offset = Vector3::new(sum(0), sum(1), 0.0);
        let s = &self.spec;
        let d = s.twitch_duration_s.max(0.02);
        let local = t_s.rem_euclid(HORIZON_S);
        for &(t0, dir) in &self.twitches {
            if local >= t0 && local < t0 + d {
                offset += dir * s.twitch_m * 0.5 * (1.0 - (TAU * (local - t0) / d).cos());
            }
        }
        if s.breathing_m > 0.0 {
            let b = s.breathing_m * (PI * t_s * s.breathing_rate_hz).sin().powi(2);
            offset += Vector3::new(0.0, b, 0.15 * b);
        }
        Isometry3::from_parts(Translation3::from(offset), UnitQuaternion::from_euler_angles(0.0, 0.0, sum(2)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drift_has_its_spread_twitches_return_and_breathing_swings() {
        let spec = MotionSpec { drift_m: 0.002, twitch_every_s: 20.0, twitch_m: 0.003, ..MotionSpec::default() };
        let m = Motion::new(&spec, 1);
        assert_eq!(m.displacement(0.0).translation.vector.norm(), 0.0);
        let xs: Vec<f64> = (0..4000).map(|i| m.displacement(i as f64 * 0.5).translation.x).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        assert!(std > 0.001 && std < 0.004, "drift std {std}");
        // Smooth: no jump between two 4 ms steps beyond the raised cosine's
        // steepest slope (A pi / D) plus the drift's.
        let jump = (0..50_000)
            .map(|i| {
                (m.displacement((i + 1) as f64 * 0.004).translation.vector
                    - m.displacement(i as f64 * 0.004).translation.vector)
                    .norm()
            })
            .fold(0.0, f64::max);
        let bound = (0.003 * std::f64::consts::PI / spec.twitch_duration_s + 0.001) * 0.004;
        assert!(jump < bound, "largest step {jump} (bound {bound})");
        let breath =
            Motion::new(&MotionSpec { breathing_m: 0.015, breathing_rate_hz: 0.25, ..MotionSpec::default() }, 1);
        assert!((breath.displacement(2.0).translation.y - 0.015).abs() < 1e-9);
        assert!(breath.displacement(4.0).translation.y.abs() < 1e-9);
    }
}
