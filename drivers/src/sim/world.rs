//! The simulated world: phantom, arm, probe, contact and sensors advanced
//! together at a fixed period; implements [`Drivers`] and [`GroundTruth`].

use std::sync::Arc;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::SimError;
use super::arm::{ContactStiffness, SimArm};
use super::camera::SimCamera;
use super::catheter::Catheter;
use super::contact::{ContactState, Friction, contact, coupled_columns};
use super::faults::{self, Active};
use super::imaging::{FrameState, lumen, pressure_now, vessels_meet};
use super::kinematics::{Chain, ik};
use super::motion::Motion;
use super::phantom::Phantom;
use super::probe::SimProbe;
use super::rng::SimRng;
use super::rng::hash3;
use super::scenario::{ArmSpec, Device, PoseSpec, ScenarioSpec, SurfaceSpec};
use super::sensors::{SimForce, SimFsr, SimImu, Stream};
use super::tissue::Deformation;
use super::tool::SimTool;
use crate::{
    Arm, ArmLimits, Drivers, Esu, ForceSensor, Fsr, GroundTruth, Imu, LandmarkFrame, Probe, SurfaceCamera,
    SurfaceShape, TruthFacts, VesselFacts, VesselSection, VesselTruth, Wrench, capability,
};

/// Keeps the frame-noise seeds apart from other uses of the scenario seed.
const FRAME_KEY_SALT: u64 = 0xF4A3_E5B1_0C6D_2917;
/// Keeps each run's homing and pick-up draws apart from the other uses of the scenario seed.
const RUN_DRAW_SALT: u64 = 0x40E1_9A55_D2C7_0B13;

/// Standard gravity, m/s^2, along phantom -z.
const G: f64 = 9.81;

/// A simulated rig and the world it touches.
#[derive(Debug, Clone)]
pub struct SimWorld {
    spec: ScenarioSpec,
    phantom: Arc<Phantom>,
    t_base_phantom: Isometry3<f64>,
    rng: SimRng,
    tick: u64,
    target_s: f64,
    arm: SimArm,
    probe: SimProbe,
    force: SimForce,
    fsr: SimFsr,
    imu: SimImu,
    camera: SimCamera,
    tool: Option<SimTool>,
    contact: ContactState,
    friction: Friction,
    load: Wrench,
    wrench_true: Wrench,
    prev_rotation: UnitQuaternion<f64>,
    /// The probe over the tissue at the previous step (its velocity comes from it).
    previous_pose: Option<Isometry3<f64>>,
    /// The last B-mode instants (time, probe over the tissue, frame state),
    /// newest last: a Doppler frame shows the one nearest its latency ago.
    bmode_instants: std::collections::VecDeque<(f64, Isometry3<f64>, FrameState)>,
    /// Per vessel, whether it branches off another ([`Phantom::is_branch`]):
    /// only a branch can meet its parent at a bifurcation.
    branches: Vec<bool>,
    /// Per vessel, whether it meets another as the latest B-mode instant
    /// draws them (a branch at its bifurcation: [`vessels_meet`]); computed
    /// once per frame instant, not at every step that asks for the truth,
    /// and only on a phantom with a branch.
    meets_in_frame: Vec<bool>,
    /// How far the probe has slid in contact, m (the gel thins).
    travel_in_contact_m: f64,
    motion: Motion,
    active: Active,
    devices: Vec<Device>,
    catheter: Option<Catheter>,
    /// The catheter is in the vessel (after the patient shift, if any).
    catheter_inserted: bool,
    shift: ShiftState,
}

/// Where the patient shift stands: contact and off-skin time, and how far it has gone (0..1).
#[derive(Debug, Clone, Copy, Default)]
struct ShiftState {
    in_contact_s: f64,
    off_skin_s: f64,
    progress: f64,
}

fn positive(what: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(SimError::Invalid(format!("{what} must be a positive number, got {v}")))
    }
}

/// The phantom placed level under a probe pose: phantom z against the beam,
/// x along the array, crest 10 mm beyond the face.
pub fn phantom_under(t_base_probe: &Isometry3<f64>) -> Isometry3<f64> {
    let r = t_base_probe.rotation.to_rotation_matrix();
    let x = r.matrix().column(0).into_owned();
    let z = -r.matrix().column(2).into_owned();
    let y = z.cross(&x);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let origin = t_base_probe.translation.vector - z * 0.01;
    Isometry3::from_parts(Translation3::from(origin), UnitQuaternion::from_rotation_matrix(&rot))
}

/// What arm `which` brings to this run, each from a generator of its own so
/// that the world's other draws stay where they were: its homing (the first
/// three joints' zeros drawn about `proximal_offset` with
/// [`ArmSpec::homing_sd`]) and its device's seat in the jaws (drawn about
/// `grasp` with [`ArmSpec::grasp_sd`]).
fn draw_this_run(arm: &mut ArmSpec, seed: u64, which: i64) {
    if arm.homing_sd != [0.0; 3] {
        let mut rng = SimRng::new(hash3(which, 0, 0, seed ^ RUN_DRAW_SALT));
        for (zero, sd) in arm.proximal_offset.iter_mut().zip(arm.homing_sd) {
            *zero += rng.gauss(sd);
        }
    }
    if arm.grasp_sd != [0.0; 2] {
        let mut rng = SimRng::new(hash3(which, 1, 0, seed ^ RUN_DRAW_SALT));
        let [sd_m, sd_rad] = arm.grasp_sd;
        let drawn = |rng: &mut SimRng, sd: f64| Vector3::new(rng.gauss(sd), rng.gauss(sd), rng.gauss(sd));
        let (dt, dr) = (drawn(&mut rng, sd_m), drawn(&mut rng, sd_rad));
        let seat = Isometry3::from_parts(Translation3::from(dt), UnitQuaternion::from_scaled_axis(dr));
        arm.grasp = PoseSpec::from_isometry(&(arm.grasp.to_isometry() * seat));
    }
}

/// The joints that put `t_flange_tool` at `target`, solved from `home`, or
/// by how much the best solution misses it. A target turned half a turn
/// about the beam from home can stall the solver: when it misses from home
/// it tries again from home with the last joint turned either way.
fn solve_start(
    chain: &Chain,
    limits: &ArmLimits,
    t_flange_tool: &Isometry3<f64>,
    target: &Isometry3<f64>,
    home: &[f64],
) -> Result<Vec<f64>, String> {
    let solve = |from: &[f64]| ik(chain, t_flange_tool, target, from, &limits.q_min, &limits.q_max, 500);
    let missed = |(_, ep, ea): &(Vec<f64>, f64, f64)| *ep > 1e-5 || *ea > 1e-4;
    let mut best = solve(home);
    for turn in [std::f64::consts::PI, -std::f64::consts::PI] {
        if missed(&best) {
            let mut from = home.to_vec();
            if let Some(last) = from.last_mut() {
                *last += turn;
            }
            let other = solve(&from);
            if other.1 + other.2 < best.1 + best.2 {
                best = other;
            }
        }
    }
    if missed(&best) {
        return Err(format!("misses by {:.2} mm and {:.2} deg", best.1 * 1e3, best.2.to_degrees()));
    }
    Ok(best.0)
}

impl SimWorld {
    /// Build the world; the arm starts with the probe at
    /// `spec.arm.start_probe_in_phantom` (solved by IK from the model's home).
    pub fn new(spec: ScenarioSpec) -> Result<SimWorld, SimError> {
        positive("period_s", spec.period_s)?;
        positive("probe width_m", spec.probe.width_m)?;
        positive("probe depth_m", spec.probe.depth_m)?;
        positive("probe bmode_rate_hz", spec.probe.bmode_rate_hz)?;
        if !(spec.probe.doppler_rate_hz >= 0.0 && spec.probe.doppler_rate_hz.is_finite()) {
            return Err(SimError::Invalid("probe doppler_rate_hz must be 0 (none) or positive".into()));
        }
        if spec.probe.width_px == 0
            || spec.probe.height_px == 0
            || spec.probe.width_px > 4096
            || spec.probe.height_px > 4096
        {
            return Err(SimError::Invalid("probe images must have 1 to 4096 pixels per side".into()));
        }
        let c = spec.contact;
        let s = spec.sensors;
        for (what, v) in [
            ("contact stiffness_n_per_m", c.stiffness_n_per_m),
            ("contact damping_n_s_per_m", c.damping_n_s_per_m),
            ("contact coupling_gap_m", c.coupling_gap_m),
            ("probe face_thickness_m", spec.probe.face_thickness_m),
            ("probe gain_grey", spec.probe.gain_grey),
            ("probe noise_grey", spec.probe.noise_grey),
            ("sensors force_noise_n", s.force_noise_n),
            ("sensors torque_noise_nm", s.torque_noise_nm),
            ("sensors fsr_noise_n", s.fsr_noise_n),
            ("sensors imu_gravity_noise_mps2", s.imu_gravity_noise_mps2),
            ("sensors imu_gyro_noise_rad_per_s", s.imu_gyro_noise_rad_per_s),
            ("arm probe_mass_kg", spec.arm.probe_mass_kg),
        ]
        .into_iter()
        .chain(spec.arm.homing_sd.map(|sd| ("arm homing_sd", sd)))
        .chain(spec.tool.iter().flat_map(|t| t.arm.homing_sd.map(|sd| ("tool_arm homing_sd", sd))))
        .chain(spec.arm.grasp_sd.map(|sd| ("arm grasp_sd", sd)))
        .chain(spec.tool.iter().flat_map(|t| t.arm.grasp_sd.map(|sd| ("tool_arm grasp_sd", sd))))
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SimError::Invalid(format!("{what} must be zero or a positive number, got {v}")));
            }
        }
        let arms = std::iter::once(&spec.arm).chain(spec.tool.as_ref().map(|t| &t.arm));
        let finite = arms.into_iter().all(|arm| {
            arm.cable_pull_n
                .iter()
                .chain(&arm.wrist_encoder_offset_rad)
                .chain(&arm.proximal_offset)
                .chain(&arm.proximal_compliance)
                .chain(&arm.backlash_rad)
                .chain(&arm.compliance_rad_per_nm)
                .chain(&arm.servo_deadband)
                .chain([arm.servo_lag_s].iter())
                .all(|v| v.is_finite())
        }) && s
            .force_bias_probe_n
            .iter()
            .chain([s.fsr_drift_n_per_s, s.fsr_gain, s.imu_tilt_bias_rad].iter())
            .all(|v| v.is_finite());
        if !finite {
            return Err(SimError::Invalid(
                "sensor bias, drift and gain, and an arm's cable pull, play, give, zero errors and servo must be finite numbers"
                    .into(),
            ));
        }
        let mut spec = spec;
        draw_this_run(&mut spec.arm, spec.seed, 0);
        if let Some(tool) = &mut spec.tool {
            draw_this_run(&mut tool.arm, spec.seed, 1);
        }
        for f in &spec.faults {
            if !f.at_s.is_finite() {
                return Err(SimError::Invalid(format!("fault time {} is not a finite number", f.at_s)));
            }
        }
        positive("speckle cell", spec.probe.speckle_cell_m.iter().copied().fold(f64::INFINITY, f64::min))?;
        let phantom = Arc::new(Phantom::new(&spec.phantom)?);
        let model = spec.arm.model;
        let chain = model.chain();
        let limits = model.limits();
        let t_flange_probe = spec.arm.t_flange_probe.to_isometry();
        let home = model.home();
        let t_base_phantom = match spec.t_base_phantom {
            Some(p) => p.to_isometry(),
            None => phantom_under(&(chain.fk(&home) * t_flange_probe)),
        };
        let start = t_base_phantom * spec.arm.start_probe_in_phantom.to_isometry();
        let q0 = solve_start(&chain, &limits, &t_flange_probe, &start, &home)
            .map_err(|e| SimError::StartUnreachable(format!("best joint solution {e}")))?;
        let mut rng = SimRng::new(spec.seed);
        let speckle_key = rng.next_u64();
        let p = spec.period_s;
        let quiet = spec.sensors.silent_after_periods;
        let arm = SimArm::new(&spec.arm, q0, p, quiet);
        let probe =
            SimProbe::new(spec.probe, phantom.clone(), speckle_key, hash3(0, 0, 0, spec.seed ^ FRAME_KEY_SALT), quiet);
        let prev_rotation = arm.t_base_flange_true().rotation * t_flange_probe.rotation;
        let catheter = match &spec.catheter {
            Some(c) => {
                if spec.arm.magnet.is_none() {
                    return Err(SimError::Invalid("a catheter needs a magnet on the arm (arm: magnet:)".into()));
                }
                Some(Catheter::new(c, &phantom, spec.seed).map_err(SimError::Invalid)?)
            }
            None => None,
        };
        if let Some(sh) = &spec.patient_shift {
            let times = [sh.scanned_s, sh.off_skin_s, sh.duration_s];
            let finite = sh.translation_m.iter().chain(&sh.rotation_rad).chain(&times).all(|v| v.is_finite());
            if !finite || sh.duration_s <= 0.0 || sh.scanned_s < 0.0 || sh.off_skin_s < 0.0 {
                return Err(SimError::Invalid("patient_shift needs finite values and a positive duration".into()));
            }
        }
        let tool = match &spec.tool {
            Some(ts) => {
                let chain = ts.arm.model.chain();
                let limits = ts.arm.model.limits();
                let home = ts.arm.model.home();
                let target =
                    ts.t_base_toolbase.inverse() * t_base_phantom * ts.arm.start_probe_in_phantom.to_isometry();
                let t_flange_tip = ts.arm.t_flange_probe.to_isometry();
                let q0 = solve_start(&chain, &limits, &t_flange_tip, &target, &home)
                    .map_err(|e| SimError::StartUnreachable(format!("the tool arm's best joint solution {e}")))?;
                Some(SimTool::new(ts.clone(), q0, (p, spec.sensors.imu_rate_hz), quiet, spec.seed))
            }
            None => None,
        };
        let catheter_inserted = spec.patient_shift.is_none();
        let (spec_motion, spec_seed) = (spec.motion, spec.seed);
        let mut world = SimWorld {
            force: SimForce { stream: Stream::new("force", p, quiet) },
            fsr: SimFsr { stream: Stream::new("fsr", p, quiet), drift_n: 0.0 },
            imu: SimImu::new("imu", spec.sensors.imu_rate_hz, p, quiet),
            camera: SimCamera::new(phantom.clone(), &spec.sensors, spec.seed),
            tool,
            devices: spec
                .devices
                .clone()
                .unwrap_or_else(|| vec![Device::Arm, Device::Probe, Device::Force, Device::Fsr, Device::Imu]),
            spec,
            branches: (0..phantom.vessels.len()).map(|k| phantom.is_branch(k)).collect(),
            phantom,
            t_base_phantom,
            rng,
            tick: 0,
            target_s: 0.0,
            arm,
            probe,
            contact: ContactState::default(),
            friction: Friction::default(),
            load: Wrench::default(),
            wrench_true: Wrench::default(),
            prev_rotation,
            previous_pose: None,
            bmode_instants: std::collections::VecDeque::new(),
            meets_in_frame: Vec::new(),
            travel_in_contact_m: 0.0,
            motion: Motion::new(&spec_motion, spec_seed),
            active: Active::default(),
            catheter,
            catheter_inserted,
            shift: ShiftState::default(),
        };
        if let Some(tool) = world.tool.as_mut() {
            tool.probe_arm = Some(world.arm.clone());
        }
        world.update(0.0);
        Ok(world)
    }

    /// Restrict the rig to these devices (e.g. the PSM rigs have no F/T sensor).
    pub fn with_devices(mut self, devices: &[Device]) -> SimWorld {
        self.devices = devices.to_vec();
        self.spec.devices = Some(devices.to_vec());
        self
    }

    /// Render the probe's frames on a thread of their own as they are
    /// acquired (real-time runs: the control loop never waits for a frame).
    pub fn render_frames_on_thread(&mut self) -> std::io::Result<()> {
        self.probe.render_on_thread()
    }

    /// Render the frames from now on with their pixel loops compiled for
    /// `isa` ([`super::isa`]: the same frames on any).
    pub fn set_render_isa(&mut self, isa: super::isa::Isa) {
        self.probe.set_isa(isa);
    }

    /// The newest B-mode frame, its true lumen mask and its columns'
    /// coupling ([`SimProbe::bmode_truth`]): for training and scoring a
    /// segmentation or a coupling classifier, never for a skill.
    pub fn bmode_truth(&mut self) -> Result<super::probe::BmodeTruth, crate::DriverError> {
        self.probe.bmode_truth()
    }

    pub fn spec(&self) -> &ScenarioSpec {
        &self.spec
    }

    pub fn phantom(&self) -> &Phantom {
        &self.phantom
    }

    /// The simulated arm (for tests and tools: its true state is also here).
    pub fn sim_arm(&self) -> &SimArm {
        &self.arm
    }

    fn has(&self, d: Device) -> bool {
        self.devices.contains(&d)
    }

    /// Where the phantom is now: its pose, moved by the patient's motion and
    /// by a `probe_lifted` fault.
    fn t_base_phantom_now(&self) -> Isometry3<f64> {
        let t = self.tick as f64 * self.spec.period_s;
        self.t_base_phantom
            * self.shift_now()
            * self.motion.displacement(t)
            * Isometry3::translation(0.0, 0.0, -self.active.lift_m)
    }

    /// The patient shift as far as it has gone.
    fn shift_now(&self) -> Isometry3<f64> {
        match &self.spec.patient_shift {
            Some(sh) if self.shift.progress > 0.0 => {
                let p = self.shift.progress;
                let [r, pi, y] = sh.rotation_rad;
                let rot = UnitQuaternion::from_euler_angles(r, pi, y);
                Isometry3::from_parts(
                    Translation3::from(Vector3::from(sh.translation_m) * p),
                    UnitQuaternion::from_scaled_axis(rot.scaled_axis() * p),
                )
            }
            _ => Isometry3::identity(),
        }
    }

    /// The patient shift's trigger and ramp, then the catheter's insertion.
    fn advance_shift(&mut self, dt: f64) {
        let Some(sh) = self.spec.patient_shift else { return };
        if self.shift.progress > 0.0 {
            self.shift.progress = (self.shift.progress + dt / sh.duration_s).min(1.0);
        } else if self.contact.normal_force_n > 0.05 {
            self.shift.in_contact_s += dt;
            self.shift.off_skin_s = 0.0;
        } else if self.shift.in_contact_s >= sh.scanned_s {
            self.shift.off_skin_s += dt;
            if self.shift.off_skin_s >= sh.off_skin_s {
                self.shift.progress = (dt / sh.duration_s).clamp(1e-9, 1.0);
            }
        }
        if self.shift.progress >= 1.0 {
            self.catheter_inserted = true;
        }
    }

    /// The catheter one step on, dragged by the arm's magnet.
    fn advance_catheter(&mut self, dt: f64) {
        let (Some(magnet), true) = (self.spec.arm.magnet, self.catheter_inserted) else { return };
        let t_phantom_magnet =
            self.t_base_phantom_now().inverse() * self.arm.t_base_flange_true() * magnet.t_flange_magnet;
        let (stuck, pull) = (self.active.catheter_stuck, self.active.catheter_pull_m_per_s);
        if let Some(c) = &mut self.catheter {
            c.step(dt, &t_phantom_magnet, magnet.moment_a_m2, stuck, pull);
        }
    }

    /// The gel film's coupling gap now: it halves over every
    /// `gel_half_life_m` slid in contact.
    fn coupling_gap_now(&self) -> f64 {
        let c = self.spec.contact;
        if c.gel_half_life_m > 0.0 {
            c.coupling_gap_m * 0.5f64.powf(self.travel_in_contact_m / c.gel_half_life_m)
        } else {
            c.coupling_gap_m
        }
    }

    /// The deformation under the probe now (for the ground truth).
    fn deformation_now(&self, t_phantom_probe: &Isometry3<f64>) -> Deformation {
        Deformation::new(&self.phantom, t_phantom_probe, &self.spec.probe, self.contact.normal_force_n)
    }

    /// How the probe's contact stiffens as the arm gives (base frame), for
    /// its give to be solved against; none out of contact.
    fn contact_stiffness(&self) -> Option<ContactStiffness> {
        let c = &self.contact;
        if c.stiffness_n_per_m <= 0.0 {
            return None;
        }
        let r = self.t_base_phantom.rotation;
        let (n, lever) = (r * c.normal_phantom, r * c.lever_phantom);
        let m = lever.cross(&n);
        Some(ContactStiffness {
            direction: nalgebra::Vector6::new(n.x, n.y, n.z, m.x, m.y, m.z),
            stiffness_n_per_m: c.stiffness_n_per_m,
        })
    }

    /// One world period (or the initial evaluation at t = 0 when dt = 0).
    fn update(&mut self, dt: f64) {
        let t = self.tick as f64 * self.spec.period_s;
        self.active = faults::active(&self.spec.faults, t, 1.0 / self.spec.probe.bmode_rate_hz);
        self.arm.silent = self.active.silent(Device::Arm);
        if dt > 0.0 {
            let (load, stiffness) = (self.load, self.contact_stiffness());
            self.arm.advance(t, dt, &load, stiffness.as_ref());
        } else {
            self.arm.advance(t, 0.0, &Wrench::default(), None);
        }
        self.force.stream.set_now(t);
        self.fsr.stream.set_now(t);
        self.imu.stream.set_now(t);
        self.probe.bmode.set_now(t);
        self.probe.doppler.set_now(t);
        self.probe.corrupt = self.active.nan(Device::Probe);
        let t_base_phantom_now = self.t_base_phantom_now();
        self.camera.now_s = t;
        self.camera.silent = self.active.silent(Device::Camera);
        self.camera.nan = self.active.nan(Device::Camera);
        let imu_noise = self.spec.sensors.imu_gravity_noise_mps2;
        let active = self.active;
        if let Some(tool) = &mut self.tool {
            tool.arm.silent = active.silent(Device::ToolArm);
            tool.esu_blind = active.esu_blind;
            tool.slip_n = active.tool_slip_n;
            tool.imu_silent = active.silent(Device::ToolImu);
            tool.imu_nan = active.nan(Device::ToolImu);
            tool.esu_silent = active.silent(Device::Esu);
            tool.esu_nan = active.nan(Device::Esu);
            tool.step(t, dt, &self.phantom, t_base_phantom_now, imu_noise);
            if !active.silent(Device::ToolArm) {
                let q = if active.nan(Device::ToolArm) {
                    vec![f64::NAN; tool.arm.q_motor.len()]
                } else {
                    tool.arm.q_motor.clone()
                };
                tool.arm.joints.push(t, q);
                let w = tool.wrench_estimate(self.spec.sensors.force_noise_n);
                let nan = Wrench { force: Vector3::repeat(f64::NAN), torque: Vector3::repeat(f64::NAN) };
                tool.arm.wrench.push(t, if active.nan(Device::ToolArm) { nan } else { w });
            }
        }

        let t_base_probe = self.t_base_probe_true();
        let t_phantom_probe = self.t_base_phantom_now().inverse() * t_base_probe;
        let prev_pen = self.contact.penetration_m;
        self.contact = contact(&self.phantom, &t_phantom_probe, &self.spec.probe, &self.spec.contact, prev_pen, dt);
        self.friction.apply(&mut self.contact, &t_phantom_probe, &self.spec.contact);
        let r_bph = self.t_base_phantom.rotation;
        self.wrench_true =
            Wrench { force: r_bph * self.contact.force_phantom, torque: r_bph * self.contact.torque_phantom };
        let g_base = r_bph * Vector3::new(0.0, 0.0, -G);
        self.load = Wrench {
            force: self.wrench_true.force
                + g_base * self.spec.arm.probe_mass_kg
                + Vector3::from(self.spec.arm.cable_pull_n),
            torque: self.wrench_true.torque,
        };

        // Sensors, noise drawn in a fixed order every period.
        let sens = self.spec.sensors;
        let r_bp = t_base_probe.rotation;
        let beam = r_bp * Vector3::z();
        let draw3 = |rng: &mut SimRng, s: f64| Vector3::new(rng.gauss(s), rng.gauss(s), rng.gauss(s));
        let fnoise = draw3(&mut self.rng, sens.force_noise_n);
        let tnoise = draw3(&mut self.rng, sens.torque_noise_nm);
        let fsr_noise = self.rng.gauss(sens.fsr_noise_n);
        let gnoise = draw3(&mut self.rng, sens.imu_gravity_noise_mps2);
        let wnoise = draw3(&mut self.rng, sens.imu_gyro_noise_rad_per_s);

        let spike = -beam * self.active.spike_n;
        let measured = Wrench {
            force: self.wrench_true.force + r_bp * Vector3::from(sens.force_bias_probe_n) + fnoise + spike,
            torque: self.wrench_true.torque + tnoise,
        };
        let estimate = self.arm.estimate_wrench(&measured);
        let nan_w = Wrench { force: Vector3::repeat(f64::NAN), torque: Vector3::repeat(f64::NAN) };
        if !self.active.silent(Device::Arm) {
            let nan = self.active.nan(Device::Arm);
            let q = if nan { vec![f64::NAN; self.arm.q_motor.len()] } else { self.arm.q_motor.clone() };
            self.arm.joints.push(t, q);
            self.arm.wrench.push(t, if nan { nan_w } else { estimate });
        }
        if !self.active.silent(Device::Force) {
            self.force.stream.push(t, if self.active.nan(Device::Force) { nan_w } else { estimate });
        }
        self.fsr.drift_n += sens.fsr_drift_n_per_s * dt;
        if !self.active.silent(Device::Fsr) {
            let f = sens.fsr_gain * self.contact.normal_force_n + self.fsr.drift_n + fsr_noise + self.active.spike_n;
            self.fsr.stream.push(t, if self.active.nan(Device::Fsr) { f64::NAN } else { f });
        }
        let imu_tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), sens.imu_tilt_bias_rad);
        let g_probe = imu_tilt * (r_bp.inverse() * g_base) + gnoise;
        let omega = if dt > 0.0 { (self.prev_rotation.inverse() * r_bp).scaled_axis() / dt } else { Vector3::zeros() };
        self.prev_rotation = r_bp;
        if self.imu.sampler.due(t) && !self.active.silent(Device::Imu) {
            let v = if self.active.nan(Device::Imu) {
                (Vector3::repeat(f64::NAN), Vector3::repeat(f64::NAN))
            } else {
                (g_probe, omega + wnoise)
            };
            self.imu.stream.push(t, v);
        }

        // The probe over the tissue: velocity (for Doppler flash) and travel in
        // contact (the gel thins).
        let velocity_probe = match (self.previous_pose, dt > 0.0) {
            (Some(prev), true) => {
                let v = (t_phantom_probe.translation.vector - prev.translation.vector) / dt;
                if self.contact.penetration_m > 0.0 {
                    self.travel_in_contact_m += v.norm() * dt;
                }
                t_phantom_probe.rotation.inverse() * v
            }
            _ => Vector3::zeros(),
        };
        self.advance_shift(dt);
        self.advance_catheter(dt);
        let catheter = self.catheter.as_ref().filter(|_| self.catheter_inserted).map(Catheter::echo);
        let state = FrameState {
            t_s: t,
            normal_force_n: self.contact.normal_force_n,
            coupling_gap_m: self.coupling_gap_now(),
            velocity_probe,
            catheter,
        };
        // Frames due at this instant: recorded with the probe pose, synthesised
        // when read (see [`SimProbe`]).
        let ps = self.spec.probe;
        let bmode_due = t + 1e-9 >= self.probe.next_bmode as f64 / ps.bmode_rate_hz;
        let doppler_due = ps.doppler_rate_hz > 0.0 && t + 1e-9 >= self.probe.next_doppler as f64 / ps.doppler_rate_hz;
        self.previous_pose = Some(t_phantom_probe);
        // A colour frame shows the B-mode instant nearest to
        // `doppler.latency_s` ago (seed 002 grabbed the colour from the
        // scanner's screen), with the colour measured at that instant: a
        // scanner in colour mode interleaves colour and B-mode lines, and the
        // grey of a colour frame is a B-mode frame (so the simulator renders
        // it once for both, [`SimProbe::grey`]).
        let latency = ps.doppler.latency_s.max(0.0);
        if bmode_due {
            if self.branches.contains(&true) {
                let def = self.deformation_now(&t_phantom_probe);
                let pressure = pressure_now(&self.phantom, t);
                let (g, branches) = (self.probe.geometry, &self.branches);
                self.meets_in_frame =
                    vessels_meet(&self.phantom, &g, &def, pressure, &t_phantom_probe.inverse(), |k| {
                        branches.get(k) == Some(&true)
                    });
            }
            self.bmode_instants.push_back((t, t_phantom_probe, state));
            let keep_s = latency + 2.0 / ps.bmode_rate_hz;
            while self.bmode_instants.front().is_some_and(|(t0, _, _)| *t0 < t - keep_s - 1e-9) {
                self.bmode_instants.pop_front();
            }
        }
        let shown = t - latency;
        let (doppler_pose, doppler_state) = self
            .bmode_instants
            .iter()
            .min_by(|a, b| (a.0 - shown).abs().total_cmp(&(b.0 - shown).abs()))
            .map_or((t_phantom_probe, state), |&(_, pose, state)| (pose, state));
        let produce = !self.active.drop_frames && !self.active.silent(Device::Probe);
        if bmode_due {
            self.probe.next_bmode += 1;
            if produce {
                self.probe.bmode_acquired(t, t_phantom_probe, state);
            }
        }
        if doppler_due {
            self.probe.next_doppler += 1;
            if produce {
                self.probe.doppler_acquired(t, doppler_pose, doppler_state);
            }
        }
    }
}

impl Drivers for SimWorld {
    /// Advance by `dt` in whole world periods (the remainder carries over).
    fn step(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        self.target_s += dt;
        let p = self.spec.period_s;
        while (self.tick + 1) as f64 * p <= self.target_s + 1e-9 * p {
            self.tick += 1;
            self.update(p);
        }
    }

    fn time_s(&self) -> f64 {
        self.tick as f64 * self.spec.period_s
    }

    fn arm(&mut self) -> Option<&mut dyn Arm> {
        if self.has(Device::Arm) { Some(&mut self.arm) } else { None }
    }
    fn probe(&mut self) -> Option<&mut dyn Probe> {
        if self.has(Device::Probe) { Some(&mut self.probe) } else { None }
    }
    fn force(&mut self) -> Option<&mut dyn ForceSensor> {
        if self.has(Device::Force) { Some(&mut self.force) } else { None }
    }
    fn fsr(&mut self) -> Option<&mut dyn Fsr> {
        if self.has(Device::Fsr) { Some(&mut self.fsr) } else { None }
    }
    fn imu(&mut self) -> Option<&mut dyn Imu> {
        if self.has(Device::Imu) { Some(&mut self.imu) } else { None }
    }
    fn camera(&mut self) -> Option<&mut dyn SurfaceCamera> {
        if self.has(Device::Camera) { Some(&mut self.camera) } else { None }
    }
    fn tool_arm(&mut self) -> Option<&mut dyn Arm> {
        if self.has(Device::ToolArm) { self.tool.as_mut().map(|t| &mut t.arm as &mut dyn Arm) } else { None }
    }
    fn tool_imu(&mut self) -> Option<&mut dyn Imu> {
        if self.has(Device::ToolImu) { self.tool.as_mut().map(|t| &mut t.imu as &mut dyn Imu) } else { None }
    }
    fn esu(&mut self) -> Option<&mut dyn Esu> {
        if self.has(Device::Esu) { self.tool.as_mut().map(|t| t as &mut dyn Esu) } else { None }
    }
    fn landmarks(&mut self) -> Option<&mut dyn LandmarkFrame> {
        if self.has(Device::Landmarks) { self.tool.as_mut().map(|t| t as &mut dyn LandmarkFrame) } else { None }
    }

    fn capabilities(&self) -> Vec<&'static str> {
        self.devices
            .iter()
            .map(|d| match d {
                Device::Arm => capability::ARM,
                Device::Probe => capability::PROBE,
                Device::Force => capability::FORCE,
                Device::Fsr => capability::FSR,
                Device::Imu => capability::IMU,
                Device::Camera => capability::CAMERA,
                Device::ToolArm => capability::TOOL_ARM,
                Device::ToolImu => capability::TOOL_IMU,
                Device::Esu => capability::ESU,
                Device::Landmarks => capability::LANDMARKS,
            })
            .collect()
    }
}

impl GroundTruth for SimWorld {
    fn facts(&self) -> TruthFacts {
        let vessels = self
            .spec
            .phantom
            .vessels
            .iter()
            .zip(&self.phantom.vessels)
            .map(|(spec, v)| VesselFacts {
                name: spec.name.clone(),
                kind: spec.kind,
                nominal_radius_m: spec.radii_m.iter().copied().fold(f64::INFINITY, f64::min),
                wall_thickness_m: spec.wall_thickness_m,
                centerline_phantom: v.points.clone(),
                radii_m: v.radii.clone(),
            })
            .collect();
        TruthFacts {
            geometry: self.probe.geometry,
            bmode_rate_hz: self.spec.probe.bmode_rate_hz,
            target: self.spec.target.clone(),
            vessels,
            inclusions: self.phantom.inclusions.iter().map(|i| (i.t_phantom_inclusion, i.semi_axes)).collect(),
            surface: match self.spec.phantom.surface {
                SurfaceSpec::Plane => SurfaceShape::Plane,
                SurfaceSpec::Cylinder { radius_m } => SurfaceShape::Cylinder { radius_m },
                SurfaceSpec::Sphere { radius_m } => SurfaceShape::Sphere { radius_m },
            },
        }
    }

    fn t_base_probe_true(&self) -> Isometry3<f64> {
        self.arm.t_base_flange_true() * self.arm.t_flange_probe_true()
    }

    fn t_base_flange_true(&self) -> Isometry3<f64> {
        self.arm.t_base_flange_true()
    }

    fn contact_force_true(&self) -> Vector3<f64> {
        self.wrench_true.force
    }

    fn normal_force_true(&self) -> f64 {
        self.contact.normal_force_n
    }

    fn coupled_fraction(&self) -> f64 {
        let mut cols = Vec::new();
        let t_phantom_probe = self.t_base_phantom_now().inverse() * self.t_base_probe_true();
        coupled_columns(&self.phantom, &t_phantom_probe, &self.spec.probe, self.coupling_gap_now(), &mut cols);
        cols.iter().filter(|&&c| c).count() as f64 / cols.len().max(1) as f64
    }

    fn vessels(&self) -> Vec<VesselTruth> {
        let t = self.t_base_phantom_now();
        self.phantom
            .vessels
            .iter()
            .map(|v| VesselTruth {
                name: v.name.clone(),
                kind: v.kind,
                centerline_base: v.points.iter().map(|p| t * p).collect(),
                radii_m: v.radii.clone(),
            })
            .collect()
    }

    /// Where each vessel crosses the image plane as the image shows it: the
    /// crossing moved by the tissue deformation under the probe, with the
    /// lumen's radius at this instant of the pulse (the semi-axes' mean when
    /// the stress squeezes it).
    fn vessel_sections(&self) -> Vec<VesselSection> {
        let t_base_phantom = self.t_base_phantom_now();
        let t_phantom_probe = t_base_phantom.inverse() * self.t_base_probe_true();
        let t_probe_phantom = t_phantom_probe.inverse();
        let def = self.deformation_now(&t_phantom_probe);
        let pressure = pressure_now(&self.phantom, self.time_s());
        let g = self.probe.geometry;
        let mut out = Vec::new();
        for (k, v) in self.phantom.vessels.iter().enumerate() {
            let pts: Vec<Point3<f64>> = v.points.iter().map(|p| t_probe_phantom * p).collect();
            for s in 0..pts.len() - 1 {
                let (a, b) = (pts[s], pts[s + 1]);
                // Crossing of the plane y = 0 (half-open so a shared point counts once).
                if (a.y <= 0.0) == (b.y <= 0.0) || a.y == b.y {
                    continue;
                }
                let f = a.y / (a.y - b.y);
                let rigid = a + (b - a) * f;
                let in_tissue = self.phantom.contains(&(t_phantom_probe * rigid));
                let depth = rigid.z + def.indentation_at(rigid.x);
                let (ra, rb, (lat, vert)) = lumen(v, s, pressure, &self.phantom.tissue, &def, rigid.x, depth);
                let c = Point3::new(rigid.x, rigid.y, def.image_depth(rigid.x, rigid.z));
                let px = g.probe_to_pixel(&c);
                let in_bounds = px[0] >= 0.0 && px[1] >= 0.0 && px[0] < g.width_px as f64 && px[1] < g.height_px as f64;
                out.push(VesselSection {
                    vessel: k,
                    kind: v.kind,
                    center_px: px,
                    center_probe: c,
                    radius_m: (ra + (rb - ra) * f) * 0.5 * (lat + vert),
                    in_image: in_bounds && in_tissue,
                    meets_another: self.meets_in_frame.get(k).copied().unwrap_or(false),
                });
            }
        }
        out
    }

    fn inclusions(&self) -> Vec<(Isometry3<f64>, Vector3<f64>)> {
        let t = self.t_base_phantom_now();
        self.phantom.inclusions.iter().map(|i| (t * i.t_phantom_inclusion, i.semi_axes)).collect()
    }

    fn t_base_phantom(&self) -> Isometry3<f64> {
        self.t_base_phantom_now()
    }

    fn catheter_tip(&self) -> Option<(Point3<f64>, String)> {
        let c = self.catheter.as_ref().filter(|_| self.catheter_inserted)?;
        Some((self.t_base_phantom_now() * c.tip(), self.phantom.vessels[c.vessel()].name.clone()))
    }

    fn tool_tip_true(&self) -> Option<Isometry3<f64>> {
        let t = self.tool.as_ref()?;
        Some(t.arm.t_base_flange_true() * t.arm.t_flange_probe_true())
    }

    fn t_base_toolbase_true(&self) -> Option<Isometry3<f64>> {
        self.tool.as_ref().map(|t| t.spec.t_base_toolbase)
    }

    fn burnt_track(&self) -> Vec<Point3<f64>> {
        self.tool.as_ref().map(|t| t.burnt.clone()).unwrap_or_default()
    }
}
