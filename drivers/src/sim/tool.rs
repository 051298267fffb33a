//! Seed 004's second arm: a dVRK PSM holding an electrosurgical pick-up
//! tool with an IMU (§III.A), the electrosurgical unit that drives it
//! (§III.E), and the landmark frame both arms are co-registered on (§III.C).
//!
//! - The tool arm is a [`SimArm`] of its own, with its base somewhere the
//!   skills do not know: the setup joints' estimate is off by centimetres
//!   (seed 004, citing the dVRK wiki: +-5 cm), so only the landmarks tell.
//! - The tip is a ball of [`TIP_RADIUS_M`]; pressed into the tissue it
//!   meets a linear stiffness, whose force loads the arm's compliant wrist.
//! - The ESU is voltage-limited: it delivers its power setting into a load
//!   up to U_max^2 / P_des and less into a higher one. The load is the
//!   tip's spreading resistance rho / (4 a) over its contact disc of radius
//!   a = sqrt(2 R d) at depth d, plus the return path; with the tip off the
//!   tissue only a leakage current flows. So r_P is near 1 in contact, falls
//!   as the contact lightens and is a few per cent in air, as seed 004's
//!   Fig. 5 shows; U and I carry a few per cent of noise.
//! - Marking burns the surface wherever the output is on and the tip is in
//!   contact or within the arc gap above it ("the ESU will also mark the
//!   tissue surface if slightly above"); ground truth keeps the track.
//! - A landmark touch reads the tip where the operator placed it, through
//!   that arm's kinematics: the true landmark plus the touch's error.

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Vector3};

use super::arm::SimArm;
use super::phantom::Phantom;
use super::rng::SimRng;
use super::scenario::ArmSpec;
use super::sensors::{SimImu, Stream};
use crate::{DriverError, Esu, EsuReading, LandmarkFrame, Wrench};

/// The marking tip's radius, m.
pub const TIP_RADIUS_M: f64 = 1e-3;
/// Above the surface the ESU still arcs and burns within this gap, m.
pub const ARC_GAP_M: f64 = 0.2e-3;
/// Burnt points closer than this to the last one are not kept again, m.
const BURN_SPACING_M: f64 = 0.2e-3;

/// The tool rig of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolSpec {
    /// The tool arm; its `t_flange_probe` is the tool tip on the flange, its
    /// start is in the phantom frame, and its `probe_mass_kg` and
    /// `cable_pull_n` (probe arm's base frame) load the tool, like the probe arm's.
    pub arm: ArmSpec,
    /// True pose of the tool arm's base in the probe arm's base frame.
    pub t_base_toolbase: Isometry3<f64>,
    /// Tissue stiffness under the tip, N/m.
    pub tip_stiffness_n_per_m: f64,
    /// ESU power setting, W, and its voltage limit, V.
    pub power_w: f64,
    pub max_voltage_v: f64,
    /// Tissue resistivity, ohm m (liver at 500 kHz: a few), and the return path, ohm.
    pub resistivity_ohm_m: f64,
    pub return_ohm: f64,
    /// Relative noise of the ESU's voltage and current readings.
    pub esu_noise: f64,
    /// The landmark frame's landmarks in the phantom frame, m.
    pub landmarks_phantom: Vec<Point3<f64>>,
    /// Error of one landmark touch, m (one standard deviation per axis).
    pub touch_noise_m: f64,
}

/// The live state of the tool rig.
#[derive(Debug, Clone)]
pub struct SimTool {
    pub spec: ToolSpec,
    pub arm: SimArm,
    pub imu: SimImu,
    /// Voltage, current, and whether the output was on when they were sampled.
    esu: Stream<(f64, f64, bool)>,
    pub esu_on: bool,
    /// ESU output forced to read as no contact (fault).
    pub esu_blind: bool,
    /// Tangential force pushing the tip down the slope while it touches (fault), N.
    pub slip_n: f64,
    /// Faults: no new tool IMU or ESU readings; NaN readings.
    pub imu_silent: bool,
    pub imu_nan: bool,
    pub esu_silent: bool,
    pub esu_nan: bool,
    rng: SimRng,
    /// Tip penetration below the surface, m (negative above it).
    pub penetration_m: f64,
    /// Where marking burnt the surface, base frame of the probe arm.
    pub burnt: Vec<Point3<f64>>,
    pub t_base_phantom: Isometry3<f64>,
    /// The probe arm as it stood when the world was built: its kinematics
    /// for its landmark touches.
    pub probe_arm: Option<SimArm>,
    /// The tissue's push on the tip now (its normal force and a skid), base
    /// frame of the tool arm: what the arm's joint torques estimate.
    contact_wrench: Wrench,
    /// The noise of that estimate, drawn apart from the rig's other noise.
    wrench_rng: SimRng,
}

impl SimTool {
    /// A tool rig in a world stepping at `period_s`, its IMU at `imu_rate_hz`
    /// (0 Hz: every step).
    pub fn new(spec: ToolSpec, q0: Vec<f64>, (period_s, imu_rate_hz): (f64, f64), quiet: u32, seed: u64) -> SimTool {
        SimTool {
            arm: SimArm::named("tool_arm", &spec.arm, q0, period_s, quiet),
            imu: SimImu::new("tool_imu", imu_rate_hz, period_s, quiet),
            esu: Stream::new("esu", period_s, quiet),
            esu_on: false,
            esu_blind: false,
            slip_n: 0.0,
            imu_silent: false,
            imu_nan: false,
            esu_silent: false,
            esu_nan: false,
            rng: SimRng::new(seed ^ 0x7001_E5D0_0000_0004),
            penetration_m: -1.0,
            burnt: Vec::new(),
            t_base_phantom: Isometry3::identity(),
            probe_arm: None,
            contact_wrench: Wrench::default(),
            wrench_rng: SimRng::new(seed ^ 0x7001_F0CE_0000_0004),
            spec,
        }
    }

    /// The tip's true pose in the probe arm's base frame.
    pub fn t_base_tip_true(&self) -> Isometry3<f64> {
        self.spec.t_base_toolbase * self.arm.t_base_flange_true() * self.arm.t_flange_probe_true()
    }

    /// The arm's joint-torque estimate of the push on the tip, with noise of
    /// `noise_n` per axis (the dVRK's estimate from its motor currents,
    /// gravity compensated).
    pub fn wrench_estimate(&mut self, noise_n: f64) -> Wrench {
        let r = &mut self.wrench_rng;
        let noise = Vector3::new(r.gauss(noise_n), r.gauss(noise_n), r.gauss(noise_n));
        let measured = Wrench { force: self.contact_wrench.force + noise, torque: Vector3::zeros() };
        self.arm.estimate_wrench(&measured)
    }

    /// Down the surface's slope at the tip (the tool arm's base frame), for
    /// a surface of normal `n`; the tool's x where the surface is level.
    fn slip_direction(&self, n: &Vector3<f64>) -> Vector3<f64> {
        let down = self.spec.t_base_toolbase.rotation.inverse() * -Vector3::z();
        let along = down - n * n.dot(&down);
        along.try_normalize(1e-3).unwrap_or_else(|| {
            let x = self.arm.t_base_flange_true().rotation * self.arm.t_flange_probe_true().rotation * Vector3::x();
            (x - n * n.dot(&x)).try_normalize(1e-9).unwrap_or_else(Vector3::x)
        })
    }

    /// One world step: contact, the load on the arm, the ESU's output and
    /// the burn. `phantom` and `t_base_phantom` are the world's now.
    pub fn step(&mut self, t: f64, dt: f64, phantom: &Arc<Phantom>, t_base_phantom: Isometry3<f64>, imu_noise: f64) {
        self.t_base_phantom = t_base_phantom;
        let tip = self.t_base_tip_true();
        let tip_phantom = t_base_phantom.inverse() * Point3::from(tip.translation.vector);
        let (pen, normal_phantom) = phantom.penetration(&tip_phantom).unwrap_or((-1.0, Vector3::z()));
        // The ball's lowest point touches when its centre is a radius above.
        self.penetration_m = pen + TIP_RADIUS_M;
        let force_n = self.spec.tip_stiffness_n_per_m * self.penetration_m.max(0.0);
        // Load on the tool (in the tool arm's base): the tissue pushes the tip out.
        let n_toolbase = self.spec.t_base_toolbase.rotation.inverse() * (t_base_phantom.rotation * normal_phantom);
        // The tool's weight and its cable's pull load the wrist as the probe's do.
        let gravity = Vector3::new(0.0, 0.0, -9.81) * self.spec.arm.probe_mass_kg;
        let cable = self.spec.t_base_toolbase.rotation.inverse() * Vector3::from(self.spec.arm.cable_pull_n);
        let slip = if self.slip_n > 0.0 && self.penetration_m > 0.0 {
            self.slip_direction(&n_toolbase) * self.slip_n
        } else {
            Vector3::zeros()
        };
        let contact = n_toolbase * force_n + slip;
        self.contact_wrench = Wrench { force: contact, torque: Vector3::zeros() };
        let load = Wrench { force: contact + gravity + cable, torque: Vector3::zeros() };
        self.arm.advance(t, dt, &load, None);
        // Gravity in the tool frame (the PSM bases are level: -z).
        let r_toolbase_tip = self.arm.t_base_flange_true().rotation * self.arm.t_flange_probe_true().rotation;
        let g_base = self.spec.t_base_toolbase.rotation.inverse() * Vector3::new(0.0, 0.0, -9.81);
        let noise = Vector3::new(self.rng.gauss(imu_noise), self.rng.gauss(imu_noise), self.rng.gauss(imu_noise));
        self.imu.stream.set_now(t);
        if self.imu.sampler.due(t) && !self.imu_silent {
            let g = if self.imu_nan { Vector3::repeat(f64::NAN) } else { r_toolbase_tip.inverse() * g_base + noise };
            self.imu.stream.push(t, (g, Vector3::zeros()));
        }
        // The ESU's output.
        let (u, i) = if self.esu_on {
            let s = &self.spec;
            let load_ohm = if self.penetration_m > 0.0 {
                let a = (2.0 * TIP_RADIUS_M * self.penetration_m).sqrt().max(1e-6);
                s.resistivity_ohm_m / (4.0 * a) + s.return_ohm
            } else {
                // Leakage: about 2 % of the setting.
                s.max_voltage_v * s.max_voltage_v / (0.02 * s.power_w)
            };
            let load_ohm = if self.esu_blind { load_ohm * 1e3 } else { load_ohm };
            let u = (s.power_w * load_ohm).sqrt().min(s.max_voltage_v);
            let (nu, ni) = (1.0 + self.rng.gauss(s.esu_noise), 1.0 + self.rng.gauss(s.esu_noise));
            (u * nu, u / load_ohm * ni)
        } else {
            (0.0, 0.0)
        };
        self.esu.set_now(t);
        if !self.esu_silent {
            self.esu.push(t, if self.esu_nan { (f64::NAN, f64::NAN, self.esu_on) } else { (u, i, self.esu_on) });
        }
        if self.esu_on && self.penetration_m > -ARC_GAP_M {
            let foot = tip_phantom - normal_phantom * pen;
            let burnt = t_base_phantom * foot;
            if self.burnt.last().is_none_or(|b| (b - burnt).norm() >= BURN_SPACING_M) {
                self.burnt.push(burnt);
            }
        }
    }
}

impl Esu for SimTool {
    fn reading(&mut self) -> Result<EsuReading, DriverError> {
        // The output's state as sampled with the voltage and current: a
        // switch takes effect in the next sample, as on the real unit's readout.
        let (stamp, (u, i, active)) = self.esu.get()?;
        crate::error::check_finite("esu", "voltage / current", [u, i].iter())?;
        Ok(EsuReading { stamp, voltage_v: u, current_a: i, power_set_w: self.spec.power_w, active })
    }
    fn set_output(&mut self, on: bool) -> Result<(), DriverError> {
        self.esu_on = on;
        Ok(())
    }
    fn rate_hz(&self) -> f64 {
        1.0 / self.esu.period_s
    }
}

impl LandmarkFrame for SimTool {
    fn design(&self) -> Vec<Point3<f64>> {
        // The frame is built around the mould, so its coordinates are the
        // phantom's (seed 004's T_PH), which is also where the camera's
        // ArUco markers put its cloud.
        self.spec.landmarks_phantom.clone()
    }
    fn touch(&mut self, arm: usize, index: usize) -> Result<Point3<f64>, DriverError> {
        let p = self.spec.landmarks_phantom.get(index).ok_or(DriverError::InvalidCommand {
            device: "landmarks",
            detail: format!("no landmark {index} (the frame has {})", self.spec.landmarks_phantom.len()),
        })?;
        let in_base = self.t_base_phantom * p;
        // What the arm's kinematics read with its tip truly on the landmark.
        let reading = |a: &SimArm, p: Point3<f64>| a.encoder_reading_at(&p, &a.t_base_flange_true().rotation);
        let read_in_arm = match arm {
            0 => self.probe_arm.as_ref().map_or(in_base, |a| reading(a, in_base)),
            1 => reading(&self.arm, self.spec.t_base_toolbase.inverse() * in_base),
            _ => {
                return Err(DriverError::InvalidCommand {
                    device: "landmarks",
                    detail: format!("no arm {arm} (0: probe arm, 1: tool arm)"),
                });
            }
        };
        let s = self.spec.touch_noise_m;
        Ok(read_in_arm + Vector3::new(self.rng.gauss(s), self.rng.gauss(s), self.rng.gauss(s)))
    }
}
