//! Blood pressure and flow over the heart cycle, and along a vessel.
//!
//! - Arterial pressure: a fast systolic upstroke, a dicrotic notch and a slow
//!   diastolic decay; it drives the wall's distension (the radius pulses at
//!   the heart rate).
//! - Femoral artery velocity: the triphasic waveform of a healthy peripheral
//!   artery (forward systolic peak, brief reverse flow in early diastole, a
//!   small forward wave, then near stand-still), so colour appears in bursts.
//! - Venous velocity: phasic with breathing (it slows in inspiration).
//! - Along the vessel: continuity, mean velocity times lumen area is the flow
//!   rate, so a stenosis speeds the blood up (a jet) and, once it is severe,
//!   throttles the flow rate of the whole vessel (collaterals carry the rest).

use std::f64::consts::TAU;

/// Arterial pressure over the cycle, 0 (end-diastole) to 1 (systolic peak).
pub fn pressure_wave(phase: f64) -> f64 {
    let p = phase.rem_euclid(1.0);
    let rise = 0.12;
    if p < rise {
        // Upstroke: a half cosine from 0 to 1.
        0.5 * (1.0 - (std::f64::consts::PI * p / rise).cos())
    } else {
        // Decay with a dicrotic bump around 0.35.
        let decay = (-(p - rise) / 0.35).exp();
        let notch = 0.12 * (-((p - 0.36) / 0.04).powi(2)).exp();
        ((decay - (-(1.0 - rise) / 0.35f64).exp()) / (1.0 - (-(1.0 - rise) / 0.35f64).exp()) + notch).min(1.0)
    }
}

/// Femoral artery axial velocity over the cycle, relative to its peak: the
/// triphasic waveform (peak 1 at phase 0.12, reverse -0.25 at 0.3, forward
/// 0.15 at 0.45).
pub fn femoral_velocity(phase: f64) -> f64 {
    let p = phase.rem_euclid(1.0);
    let g = |c: f64, s: f64| (-((p - c) / s).powi(2)).exp();
    0.02 + g(0.12, 0.05) - 0.25 * g(0.3, 0.045) + 0.15 * g(0.45, 0.05)
}

/// Venous velocity relative to its peak: phasic with breathing at `breath_hz`.
pub fn venous_velocity(t_s: f64, breath_hz: f64) -> f64 {
    0.6 + 0.35 * (TAU * t_s * breath_hz.max(0.05)).sin()
}

/// The fraction of the normal flow rate that passes a vessel whose narrowest
/// lumen is `min_over_ref` of its reference radius: a stenosis under 50 % of
/// the diameter does not limit the flow; beyond, the rate falls to the 15 %
/// that collaterals leave at occlusion.
pub fn flow_fraction(min_over_ref: f64) -> f64 {
    let degree = 1.0 - min_over_ref.clamp(0.0, 1.0);
    if degree <= 0.5 { 1.0 } else { 1.0 - 0.85 * ((degree - 0.5) / 0.5).powf(1.5) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waveforms_have_their_shape() {
        assert!(pressure_wave(0.0) < 0.01 && (pressure_wave(0.12) - 1.0).abs() < 0.01);
        assert!(pressure_wave(0.9) < 0.1);
        assert!((femoral_velocity(0.12) - 1.0).abs() < 0.05);
        assert!(femoral_velocity(0.3) < -0.2, "reverse flow in early diastole");
        assert!(femoral_velocity(0.8).abs() < 0.05);
        assert_eq!(flow_fraction(0.7), 1.0);
        assert!(flow_fraction(0.0) < 0.2);
    }
}
