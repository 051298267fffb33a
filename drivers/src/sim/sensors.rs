//! Reading streams with stamps and liveness, and the simulated force sensor,
//! FSR and IMU that read from them.

use nalgebra::Vector3;

use crate::error::check_finite;
use crate::{DriverError, ForceSensor, Fsr, FsrReading, Imu, ImuReading, Stamp, Wrench, WrenchReading};

/// When a sensor slower than the world's step takes its next sample: at
/// `period_s` intervals from 0 (a period of 0: every step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampler {
    period_s: f64,
    next_s: f64,
}

impl Sampler {
    /// A sensor at `rate_hz`; 0 Hz: one sample every world step.
    pub fn new(rate_hz: f64) -> Sampler {
        Sampler { period_s: if rate_hz > 0.0 { 1.0 / rate_hz } else { 0.0 }, next_s: 0.0 }
    }

    /// Its period, or `step_s` when it samples every step.
    pub fn period_s(&self, step_s: f64) -> f64 {
        if self.period_s > 0.0 { self.period_s } else { step_s }
    }

    /// Whether a sample falls due at `t_s`.
    pub fn due(&mut self, t_s: f64) -> bool {
        if t_s + 1e-9 < self.next_s {
            return false;
        }
        self.next_s += self.period_s;
        // Catch up past a gap rather than sample on every step after it.
        if self.next_s + 1e-9 < t_s {
            self.next_s = t_s + self.period_s;
        }
        true
    }
}

/// The latest reading of one stream, with its freshness bound.
#[derive(Debug, Clone)]
pub struct Stream<T> {
    pub device: &'static str,
    pub period_s: f64,
    silent_after_s: f64,
    latest: Option<(Stamp, T)>,
    seq: u64,
    now_s: f64,
}

impl<T: Clone> Stream<T> {
    pub fn new(device: &'static str, period_s: f64, silent_after_periods: u32) -> Stream<T> {
        Stream {
            device,
            period_s,
            silent_after_s: period_s * silent_after_periods.max(1) as f64,
            latest: None,
            seq: 0,
            now_s: 0.0,
        }
    }

    pub fn push(&mut self, t_s: f64, value: T) {
        self.seq += 1;
        self.latest = Some((Stamp { t_s, seq: self.seq }, value));
    }

    pub fn set_now(&mut self, now_s: f64) {
        self.now_s = now_s;
    }

    /// The latest reading, or `Silent` when it is older than the bound.
    pub fn get(&self) -> Result<(Stamp, T), DriverError> {
        let last_s = self.latest.as_ref().map_or(0.0, |(s, _)| s.t_s);
        let age = self.now_s - last_s;
        match &self.latest {
            Some((s, v)) if age <= self.silent_after_s + 1e-9 => Ok((*s, v.clone())),
            None if age <= self.silent_after_s + 1e-9 => {
                Err(DriverError::NotAvailable { device: self.device, what: "a first reading" })
            }
            _ => Err(DriverError::Silent { device: self.device, last_s, silent_for_s: age }),
        }
    }

    /// Replace the value of the latest reading, keeping its stamp (a lazily
    /// produced reading filled in when first read).
    pub fn replace_latest(&mut self, value: T) {
        if let Some((_, v)) = &mut self.latest {
            *v = value;
        }
    }

    pub fn last_seq(&self) -> u64 {
        self.seq
    }
}

/// The arm's joint-torque wrench estimate offered as a force sensor.
#[derive(Debug, Clone)]
pub struct SimForce {
    pub stream: Stream<Wrench>,
}

impl ForceSensor for SimForce {
    fn wrench(&mut self) -> Result<WrenchReading, DriverError> {
        let (stamp, w) = self.stream.get()?;
        check_finite("force", "wrench", w.force.iter().chain(w.torque.iter()))?;
        Ok(WrenchReading { stamp, wrench_base: w })
    }
    fn rate_hz(&self) -> f64 {
        1.0 / self.stream.period_s
    }
}

#[derive(Debug, Clone)]
pub struct SimFsr {
    pub stream: Stream<f64>,
    /// Accumulated offset drift, N.
    pub drift_n: f64,
}

impl Fsr for SimFsr {
    fn force(&mut self) -> Result<FsrReading, DriverError> {
        let (stamp, f) = self.stream.get()?;
        check_finite("fsr", "force", [f].iter())?;
        Ok(FsrReading { stamp, force_n: f })
    }
    fn rate_hz(&self) -> f64 {
        1.0 / self.stream.period_s
    }
}

#[derive(Debug, Clone)]
pub struct SimImu {
    pub stream: Stream<(Vector3<f64>, Vector3<f64>)>,
    /// When it takes its next sample.
    pub sampler: Sampler,
}

impl SimImu {
    /// An IMU at `rate_hz` (0 Hz: every `step_s`) in a world stepping at `step_s`.
    pub fn new(device: &'static str, rate_hz: f64, step_s: f64, silent_after_periods: u32) -> SimImu {
        let sampler = Sampler::new(rate_hz);
        SimImu { stream: Stream::new(device, sampler.period_s(step_s), silent_after_periods), sampler }
    }
}

impl Imu for SimImu {
    fn reading(&mut self) -> Result<ImuReading, DriverError> {
        let (stamp, (g, w)) = self.stream.get()?;
        check_finite(self.stream.device, "gravity / angular rate", g.iter().chain(w.iter()))?;
        Ok(ImuReading { stamp, gravity_probe: g, angular_rate_probe: w })
    }
    fn rate_hz(&self) -> f64 {
        1.0 / self.stream.period_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_100_hz_imu_in_a_1_khz_world_samples_every_tenth_step_and_stays_fresh() {
        let step = 1e-3;
        let mut imu = SimImu::new("imu", 100.0, step, 5);
        let mut samples = 0;
        for k in 0..1000 {
            let t = k as f64 * step;
            imu.stream.set_now(t);
            if imu.sampler.due(t) {
                imu.stream.push(t, (Vector3::z(), Vector3::zeros()));
                samples += 1;
            }
            // Between its samples the reading is old, not silent.
            assert!(imu.stream.get().is_ok(), "at {t} s");
        }
        assert_eq!(samples, 100);
        assert_eq!(imu.rate_hz(), 100.0);
        // 0 Hz: every step.
        let mut every = Sampler::new(0.0);
        assert!((0..10).all(|k| every.due(k as f64 * step)));
    }
}
