//! The plain description of a simulated world: phantom, arm, probe, contact,
//! sensors, faults and seed. SI units everywhere; a field whose unit is not
//! obvious says it in its name. The YAML scenario loader fills this struct;
//! [`super::presets`] builds the shipped scenarios.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use super::catheter::{CatheterSpec, MagnetSpec};
use super::kinematics::{Chain, Joint, JointType};
use crate::ArmLimits;
pub use crate::VesselKind;

/// A pose as position and roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseSpec {
    pub xyz_m: [f64; 3],
    pub rpy_rad: [f64; 3],
}

impl PoseSpec {
    pub fn new(xyz_m: [f64; 3], rpy_rad: [f64; 3]) -> PoseSpec {
        PoseSpec { xyz_m, rpy_rad }
    }

    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.xyz_m;
        let [r, p, yaw] = self.rpy_rad;
        Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, p, yaw))
    }

    pub fn from_isometry(t: &Isometry3<f64>) -> PoseSpec {
        let (r, p, y) = t.rotation.euler_angles();
        let v = t.translation.vector;
        PoseSpec { xyz_m: [v.x, v.y, v.z], rpy_rad: [r, p, y] }
    }
}

/// The phantom's top surface. Its crest is at phantom z = 0; tissue lies
/// below (z < 0). Phantom x, y span the block; z points out of the tissue.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SurfaceSpec {
    Plane,
    /// Convex cylinder with its axis along phantom y (a leg, a neck).
    Cylinder {
        radius_m: f64,
    },
    /// Convex spherical cap (a liver lobe).
    Sphere {
        radius_m: f64,
    },
}

/// A vessel as a tube around a centreline polyline. A branch is its own
/// vessel whose first point lies on the parent's centreline.
#[derive(Debug, Clone, PartialEq)]
pub struct VesselSpec {
    pub name: String,
    pub kind: VesselKind,
    /// Centreline points, phantom frame, m (at least 2).
    pub points_m: Vec<[f64; 3]>,
    /// Lumen radius at each point, m (same length as `points_m`); a stenosis
    /// is a dip in this profile.
    pub radii_m: Vec<f64>,
    /// Bright wall band outside the lumen, m (its mean).
    pub wall_thickness_m: f64,
    /// The wall is thicker on one side by up to this fraction (an eccentric
    /// intima-media or soft plaque), the side turning along the vessel.
    pub wall_eccentricity: f64,
    /// Peak flow speed on the axis, m/s, where the lumen has its reference
    /// (first point's) radius; blood flows from the first point to the last.
    pub peak_velocity_m_per_s: f64,
    /// Radius change from diastole to systole as a fraction of the radius
    /// (femoral artery about 0.05; veins 0).
    pub distension: f64,
    /// Narrowings applied to `radii_m` when the phantom is built.
    pub stenoses: Vec<StenosisSpec>,
}

/// A stenosis: the lumen narrowed by `degree` (fraction of the diameter) with
/// a cosine profile `length_m` long, centred `at_m` along the centreline from
/// its first point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StenosisSpec {
    pub at_m: f64,
    pub degree: f64,
    pub length_m: f64,
}

/// A bone (femur, rib) as a tube around a centreline: a bright cortex that
/// reflects nearly all the sound, with an acoustic shadow behind it.
#[derive(Debug, Clone, PartialEq)]
pub struct BoneSpec {
    pub name: String,
    /// Centreline, phantom frame, m.
    pub points_m: Vec<[f64; 3]>,
    pub radius_m: f64,
}

/// The layers under the skin and the tissue mechanics (seed 002's thigh, seed
/// 003's liver). Depths are measured along the beam below the local surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TissueSpec {
    /// Bright dermis at the top, m.
    pub skin_m: f64,
    /// Subcutaneous fat (hypoechoic, with bright septa), mean thickness, m.
    pub fat_m: f64,
    /// How much the fat thickness varies over the surface, m (smooth field).
    pub fat_variation_m: f64,
    /// Bright fascia between fat and muscle, m.
    pub fascia_m: f64,
    /// Contrast of the muscle fibre texture (0: plain speckle).
    pub striation: f64,
    /// Fibres run along phantom y (the leg); their length, m.
    pub fibre_length_m: f64,
    /// Intermuscular septa: bright fascial planes between muscles, each
    /// winding in depth and tilt along the leg, with muscles of different
    /// brightness on either side (at most 3).
    pub intermuscular: u32,
    /// Blood pressure in the veins, Pa (about 10 mmHg supine).
    pub venous_pressure_pa: f64,
    /// Mean arterial pressure, Pa (about 90 mmHg); pulse pressure is a third of it.
    pub arterial_pressure_pa: f64,
    /// External pressure above the venous pressure that flattens a vein shut, Pa.
    pub vein_collapse_pa: f64,
}

impl TissueSpec {
    /// A homogeneous block: no layers (phantoms).
    pub fn homogeneous() -> TissueSpec {
        TissueSpec {
            skin_m: 0.0,
            fat_m: 0.0,
            fat_variation_m: 0.0,
            fascia_m: 0.0,
            striation: 0.0,
            ..TissueSpec::default()
        }
    }
}

impl Default for TissueSpec {
    /// A thigh: 1.5 mm skin, 6 +- 2 mm fat, 0.6 mm fascia, striated muscle
    /// in compartments split by two septa.
    fn default() -> Self {
        TissueSpec {
            skin_m: 1.5e-3,
            fat_m: 6e-3,
            fat_variation_m: 2e-3,
            fascia_m: 0.6e-3,
            striation: 0.6,
            fibre_length_m: 4e-3,
            intermuscular: 2,
            venous_pressure_pa: 1300.0,
            arterial_pressure_pa: 12_000.0,
            vein_collapse_pa: 2500.0,
        }
    }
}

/// Patient motion: a slow random drift, occasional twitches and breathing,
/// all smooth so that the contact force they cause is the one a controller
/// would feel. Displacements are of the phantom in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionSpec {
    /// Standard deviation of the lateral (phantom x) drift, m.
    pub drift_m: f64,
    /// Standard deviation of the drift's rotation about the surface normal, rad.
    pub drift_rotation_rad: f64,
    /// Time scale of the drift, s (its slowest component).
    pub drift_period_s: f64,
    /// Mean time between twitches, s (0: none).
    pub twitch_every_s: f64,
    /// Twitch amplitude, m (out and back within `twitch_duration_s`).
    pub twitch_m: f64,
    pub twitch_duration_s: f64,
    /// Breathing excursion along phantom y (cranio-caudal), m (0: none).
    pub breathing_m: f64,
    pub breathing_rate_hz: f64,
}

impl Default for MotionSpec {
    /// Still: no motion.
    fn default() -> Self {
        MotionSpec {
            drift_m: 0.0,
            drift_rotation_rad: 0.0,
            drift_period_s: 20.0,
            twitch_every_s: 0.0,
            twitch_m: 0.0,
            twitch_duration_s: 0.3,
            breathing_m: 0.0,
            breathing_rate_hz: 0.25,
        }
    }
}

/// An ellipsoidal inclusion (tumour).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InclusionSpec {
    /// Centre and orientation in the phantom frame.
    pub pose: PoseSpec,
    /// Semi-axes along the inclusion's own x, y, z, m.
    pub semi_axes_m: [f64; 3],
    /// Backscatter relative to the tissue (< 1 is hypoechoic).
    pub echogenicity: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PhantomSpec {
    /// Block extent: x and y centred on the origin, z the depth below the crest, m.
    pub size_m: [f64; 3],
    pub surface: SurfaceSpec,
    pub vessels: Vec<VesselSpec>,
    pub inclusions: Vec<InclusionSpec>,
    /// Round-trip attenuation after time-gain compensation, dB/cm of depth.
    pub attenuation_db_per_cm: f64,
    /// Heart rate driving arterial pulsatility, Hz.
    pub heart_rate_hz: f64,
    /// Layers and mechanics of the tissue.
    pub tissue: TissueSpec,
    pub bones: Vec<BoneSpec>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ArmModel {
    /// 7-DoF KUKA LBR iiwa 14 R820 (standard DH, media flange 0.126 m).
    KukaIiwa14,
    /// 6-DoF UR5-like arm (standard DH).
    Ur5,
    /// dVRK patient side manipulator: remote centre of motion at the base
    /// origin, insertion joint, 3-DoF wrist (modified DH from the dVRK manual).
    DvrkPsm,
    /// 6-DoF Mitsubishi RV-3SB, seed 000's arm (standard DH: a 350 mm base
    /// column with a 95 mm shoulder offset, 245 mm upper arm, 135 mm elbow
    /// offset, 270 mm forearm, 85 mm to the flange; the manufacturer's
    /// joint ranges and speeds, as the ARTE toolbox lists them).
    MitsubishiRv3sb,
}

fn deg(v: &[f64]) -> Vec<f64> {
    v.iter().map(|d| d.to_radians()).collect()
}

impl ArmModel {
    /// Every model, as scenario files name them ([`ArmModel::name`]).
    pub const ALL: [ArmModel; 4] = [ArmModel::KukaIiwa14, ArmModel::Ur5, ArmModel::DvrkPsm, ArmModel::MitsubishiRv3sb];

    pub fn chain(self) -> Chain {
        use JointType::{Prismatic as P, Revolute as R};
        use std::f64::consts::FRAC_PI_2 as H;
        match self {
            ArmModel::KukaIiwa14 => Chain {
                joints: vec![
                    Joint::standard(R, 0.0, -H, 0.36, 0.0),
                    Joint::standard(R, 0.0, H, 0.0, 0.0),
                    Joint::standard(R, 0.0, H, 0.42, 0.0),
                    Joint::standard(R, 0.0, -H, 0.0, 0.0),
                    Joint::standard(R, 0.0, -H, 0.40, 0.0),
                    Joint::standard(R, 0.0, H, 0.0, 0.0),
                    Joint::standard(R, 0.0, 0.0, 0.126, 0.0),
                ],
                t_last_flange: Isometry3::identity(),
            },
            ArmModel::Ur5 => Chain {
                joints: vec![
                    Joint::standard(R, 0.0, H, 0.089159, 0.0),
                    Joint::standard(R, -0.425, 0.0, 0.0, 0.0),
                    Joint::standard(R, -0.39225, 0.0, 0.0, 0.0),
                    Joint::standard(R, 0.0, H, 0.10915, 0.0),
                    Joint::standard(R, 0.0, -H, 0.09465, 0.0),
                    Joint::standard(R, 0.0, 0.0, 0.0823, 0.0),
                ],
                t_last_flange: Isometry3::identity(),
            },
            ArmModel::MitsubishiRv3sb => Chain {
                joints: vec![
                    Joint::standard(R, 0.095, -H, 0.350, 0.0),
                    Joint::standard(R, 0.245, 0.0, 0.0, -H),
                    Joint::standard(R, 0.135, -H, 0.0, 0.0),
                    Joint::standard(R, 0.0, H, 0.270, 0.0),
                    Joint::standard(R, 0.0, -H, 0.0, 0.0),
                    Joint::standard(R, 0.0, 0.0, 0.085, 0.0),
                ],
                t_last_flange: Isometry3::identity(),
            },
            ArmModel::DvrkPsm => Chain {
                joints: vec![
                    Joint::modified(R, 0.0, H, 0.0, H),
                    Joint::modified(R, 0.0, -H, 0.0, -H),
                    Joint::modified(P, 0.0, H, -0.4318, 0.0),
                    Joint::modified(R, 0.0, 0.0, 0.4162, 0.0),
                    Joint::modified(R, 0.0, -H, 0.0, -H),
                    Joint::modified(R, 0.0091, -H, 0.0, -H),
                ],
                // dVRK tool-tip offset: tip z along the jaws, 10.2 mm beyond the wrist.
                t_last_flange: Isometry3::from_parts(
                    Translation3::new(0.0, 0.0, 0.0102),
                    UnitQuaternion::from_matrix(&nalgebra::Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0)),
                ),
            },
        }
    }

    /// Manufacturer-like limits.
    pub fn limits(self) -> ArmLimits {
        match self {
            ArmModel::KukaIiwa14 => {
                let q = deg(&[170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0]);
                ArmLimits {
                    q_min: q.iter().map(|v| -v).collect(),
                    q_max: q,
                    qd_max: deg(&[85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0]),
                    max_linear_speed: 0.25,
                    max_angular_speed: 1.0,
                }
            }
            ArmModel::Ur5 => {
                let q = deg(&[360.0; 6]);
                ArmLimits {
                    q_min: q.iter().map(|v| -v).collect(),
                    q_max: q,
                    qd_max: deg(&[180.0; 6]),
                    max_linear_speed: 0.25,
                    max_angular_speed: 1.0,
                }
            }
            ArmModel::MitsubishiRv3sb => ArmLimits {
                q_min: deg(&[-170.0, -90.0, -20.0, -160.0, -120.0, -360.0]),
                q_max: deg(&[170.0, 135.0, 171.0, 160.0, 120.0, 360.0]),
                qd_max: deg(&[250.0, 187.0, 250.0, 412.0, 412.0, 660.0]),
                max_linear_speed: 0.25,
                max_angular_speed: 1.0,
            },
            ArmModel::DvrkPsm => ArmLimits {
                q_min: vec![-1.6, -0.93, 0.0, -4.5, -1.57, -1.57],
                q_max: vec![1.6, 0.93, 0.24, 4.5, 1.57, 1.57],
                qd_max: vec![1.0, 1.0, 0.1, 2.0, 2.0, 2.0],
                max_linear_speed: 0.05,
                max_angular_speed: 0.8,
            },
        }
    }

    /// A configuration with the probe (flange z) pointing down (base -z for the
    /// serial arms; for the PSM, along the shaft into the body).
    pub fn home(self) -> Vec<f64> {
        match self {
            ArmModel::KukaIiwa14 => deg(&[0.0, 30.0, 0.0, -80.0, 0.0, 70.0, 0.0]),
            ArmModel::Ur5 => deg(&[0.0, -90.0, 90.0, -90.0, -90.0, 0.0]),
            ArmModel::MitsubishiRv3sb => deg(&[0.0, 0.0, 45.0, 0.0, 45.0, 0.0]),
            ArmModel::DvrkPsm => vec![0.0, 0.0, 0.12, 0.0, 0.0, 0.0],
        }
    }

    /// Default probe mounting on the flange: a holder putting the probe face
    /// 0.15 m beyond the flange (serial arms), or 15 mm beyond and 20 mm beside
    /// the PSM jaws; beam along flange z.
    pub fn default_t_flange_probe(self) -> PoseSpec {
        match self {
            ArmModel::KukaIiwa14 | ArmModel::Ur5 | ArmModel::MitsubishiRv3sb => {
                PoseSpec::new([0.0, 0.0, 0.15], [0.0; 3])
            }
            // The pick-up interface holds the probe beside the jaws (seed 003),
            // so contact and weight load the wrist joints.
            ArmModel::DvrkPsm => PoseSpec::new([0.0, 0.02, 0.015], [0.0; 3]),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ArmModel::KukaIiwa14 => "kuka_iiwa14",
            ArmModel::Ur5 => "ur5",
            ArmModel::DvrkPsm => "dvrk_psm",
            ArmModel::MitsubishiRv3sb => "mitsubishi_rv3sb",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ArmSpec {
    pub model: ArmModel,
    /// Probe mounting on the flange (what `Arm::t_flange_probe` reports).
    pub t_flange_probe: PoseSpec,
    /// Where the probe starts, in the phantom frame (reached by IK from the
    /// model's home configuration when the world is built).
    pub start_probe_in_phantom: PoseSpec,
    /// Play of the last three joints, rad (dead band width). Seed 003.
    pub backlash_rad: [f64; 3],
    /// Load-dependent deflection of the last three joints, rad per N m of
    /// joint torque. Seed 003.
    pub compliance_rad_per_nm: [f64; 3],
    /// Probe mass hanging on the flange (gravity load), kg.
    pub probe_mass_kg: f64,
    /// Zero error of the last three joints' encoders, rad: a worn
    /// instrument's tendons stretch, so "even without external loads, the
    /// orientation of the instrument is not accurately determined" (seed
    /// 003). The encoders read the true angle plus this.
    pub wrist_encoder_offset_rad: [f64; 3],
    /// The probe cable's pull on the probe, base frame, N: seed 003 names
    /// it ("our probe will create a larger pull on the end-effector") as a
    /// load on the compliant wrist that the encoders do not see.
    pub cable_pull_n: [f64; 3],
    /// Zero error of the first three joints (rad, or m for a prismatic
    /// joint such as the PSM's insertion): what homing and a kinematic
    /// calibration leave. Seed 004 takes these joints as accurate and fuses
    /// only the wrist with the IMU, and still finds the scanned tumour about
    /// 3 mm off, "likely caused by the inaccurate kinematics of the PSM, even
    /// after IMU fusion" (§IV). The encoders read the true value plus this.
    pub proximal_offset: [f64; 3],
    /// How far those zeros wander from one homing to the next (standard
    /// deviation, rad, or m for a prismatic joint): each run homes anew,
    /// drawing its zero errors about `proximal_offset` from its seed.
    pub homing_sd: [f64; 3],
    /// The held device (probe or tool) truly sits this far from its nominal
    /// mounting `t_flange_probe`, which is all the skills know of it: seed
    /// 004's probe and marking tool are pick-up devices held in the forceps'
    /// jaws, which seat them a little differently at every pick-up. Zero
    /// unless drawn with `grasp_sd`.
    pub grasp: PoseSpec,
    /// How far that seat wanders from one pick-up to the next (standard
    /// deviation per axis: translation m, rotation rad): each run picks its
    /// devices up anew and draws its own `grasp`.
    pub grasp_sd: [f64; 2],
    /// Load-dependent deflection of the first three joints, per unit of
    /// their joint load (rad per N m, or m per N for a prismatic joint): the
    /// cables and the parallelogram of a PSM give under the contact force
    /// like the wrist does, and neither encoders nor gravity see it.
    pub proximal_compliance: [f64; 3],
    /// The joint servos: the motors follow the controller's setpoint with
    /// this time constant, s (0: at once)...
    pub servo_lag_s: f64,
    /// ...and the first three stop this far short of it (rad, or m for a
    /// prismatic joint): the static friction of a cable-driven arm holds a
    /// joint whose position error the PID's small integral has not yet
    /// wound up against it, so a PSM's joints rest a little off their
    /// setpoints and creep after a moving one.
    pub servo_deadband: [f64; 3],
    /// A twist or joint-velocity command not renewed for this long decays to
    /// hold, s (0 disables the watchdog).
    pub command_timeout_s: f64,
    /// A permanent magnet on the flange beside the probe (seed 000).
    pub magnet: Option<MagnetSpec>,
}

impl ArmSpec {
    /// An arm with the model's defaults: no play or compliance except on the
    /// PSM (3 deg backlash, 1 rad/Nm), probe 0.2 kg (serial) / 0.1 kg (PSM).
    pub fn new(model: ArmModel, start_probe_in_phantom: PoseSpec) -> ArmSpec {
        let psm = model == ArmModel::DvrkPsm;
        ArmSpec {
            model,
            t_flange_probe: model.default_t_flange_probe(),
            start_probe_in_phantom,
            backlash_rad: if psm { [3f64.to_radians(); 3] } else { [0.0; 3] },
            compliance_rad_per_nm: if psm { [1.0; 3] } else { [0.0; 3] },
            probe_mass_kg: if psm { 0.1 } else { 0.2 },
            cable_pull_n: [0.0; 3],
            wrist_encoder_offset_rad: [0.0; 3],
            proximal_offset: [0.0; 3],
            homing_sd: [0.0; 3],
            grasp: PoseSpec::new([0.0; 3], [0.0; 3]),
            grasp_sd: [0.0; 2],
            proximal_compliance: [0.0; 3],
            servo_lag_s: 0.0,
            servo_deadband: [0.0; 3],
            command_timeout_s: 0.5,
            magnet: None,
        }
    }
}

/// A linear array probe and its scanner settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProbeSpec {
    pub width_px: u32,
    pub height_px: u32,
    /// Field of view across the array, m.
    pub width_m: f64,
    /// Imaging depth, m.
    pub depth_m: f64,
    /// Elevational length of the probe face (for contact), m.
    pub face_thickness_m: f64,
    pub bmode_rate_hz: f64,
    /// 0 disables colour Doppler.
    pub doppler_rate_hz: f64,
    /// Speckle grain (lateral, axial, elevational), m.
    pub speckle_cell_m: [f64; 3],
    /// Grey level of unit backscatter at the face.
    pub gain_grey: f64,
    /// Electronic noise, grey levels (peak of a triangular distribution).
    pub noise_grey: f64,
    /// A matrix probe with X-plane imaging (seed 002's XL14-3): the Doppler
    /// stream comes with a longitudinal plane (`Probe::latest_xplane`).
    pub xplane: bool,
    /// Depth of the lateral (transmit) and elevational (lens) focus, m.
    pub focus_m: f64,
    pub elevation_focus_m: f64,
    /// Beam widening away from the focus: the resolution cell grows by this
    /// fraction per focal depth of distance from the focus.
    pub beam_spread: f64,
    pub doppler: DopplerSpec,
}

/// The scanner's colour Doppler settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DopplerSpec {
    /// Colour box as fractions of the image: [left, right, top, bottom].
    pub box_frac: [f64; 4],
    /// Velocity scale (the Nyquist limit), m/s: faster flow aliases.
    pub scale_m_per_s: f64,
    /// Wall filter: slower axial velocities show no colour, m/s.
    pub wall_filter_m_per_s: f64,
    /// Steering of the colour lines out of the image plane (a matrix probe)
    /// or in it (a linear array), rad: the Doppler angle comes from it.
    pub steer_elevation_rad: f64,
    /// Colour gain: sensitivity at the face relative to the detection threshold.
    pub gain: f64,
    /// Blood echo attenuation of the Doppler signal, dB/cm of depth (round trip).
    pub attenuation_db_per_cm: f64,
    /// Size of the colour resolution cell, px (colour is coarser than B-mode).
    pub cell_px: u32,
    /// Colour persistence: earlier frames whose colour may still show, fading.
    pub persistence: u32,
    /// The colour frame arrives this long after the instant it shows (a
    /// frame grabber on the scanner's screen, as seed 002 used), s: it shows
    /// the B-mode instant nearest this long ago.
    pub latency_s: f64,
}

impl Default for DopplerSpec {
    /// Seed 002's femoral settings: 20 deg elevational steering on the matrix
    /// probe, a 40 cm/s scale, a 3 cm/s wall filter.
    fn default() -> Self {
        DopplerSpec {
            box_frac: [0.1, 0.9, 0.0, 0.8],
            scale_m_per_s: 0.4,
            wall_filter_m_per_s: 0.03,
            steer_elevation_rad: 20f64.to_radians(),
            gain: 1.8,
            attenuation_db_per_cm: 1.5,
            cell_px: 4,
            persistence: 1,
            latency_s: 0.0,
        }
    }
}

impl ProbeSpec {
    /// Linear array with square pixels of `spacing_m` (seed 002: 38 mm x 50 mm
    /// at 0.098 mm/px).
    pub fn linear(width_m: f64, depth_m: f64, spacing_m: f64) -> ProbeSpec {
        let spacing = if spacing_m > 0.0 { spacing_m } else { 0.098e-3 };
        ProbeSpec {
            width_px: (width_m / spacing).round().max(1.0) as u32,
            height_px: (depth_m / spacing).round().max(1.0) as u32,
            width_m,
            depth_m,
            face_thickness_m: 0.008,
            bmode_rate_hz: 25.0,
            doppler_rate_hz: 10.0,
            speckle_cell_m: [0.3e-3, 0.15e-3, 0.6e-3],
            gain_grey: 95.0,
            noise_grey: 6.0,
            xplane: false,
            focus_m: 0.6 * depth_m,
            elevation_focus_m: 0.02,
            beam_spread: 0.6,
            doppler: DopplerSpec::default(),
        }
    }

    /// A `width_px` x `height_px` image over the given field of view.
    pub fn sized(width_m: f64, depth_m: f64, width_px: u32, height_px: u32) -> ProbeSpec {
        ProbeSpec {
            width_px: width_px.max(1),
            height_px: height_px.max(1),
            ..ProbeSpec::linear(width_m, depth_m, 0.098e-3)
        }
    }
}

impl Default for ProbeSpec {
    /// Seed 002: 38 mm wide, 50 mm deep, 0.098 mm/px, 25 Hz B-mode, 10 Hz Doppler.
    fn default() -> Self {
        ProbeSpec::linear(0.038, 0.05, 0.098e-3)
    }
}

/// Tissue contact: a spring-damper along the surface normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactSpec {
    /// Normal stiffness for the whole face pressed in uniformly, N/m.
    pub stiffness_n_per_m: f64,
    /// Normal damping, N s/m.
    pub damping_n_s_per_m: f64,
    /// A column couples acoustically when its face point is within this gap of
    /// the surface (a film of gel), m; coupling fades over the gap.
    pub coupling_gap_m: f64,
    /// Tissue stiffens with indentation: the stiffness doubles at this
    /// indentation, m (0: linear).
    pub stiffening_m: f64,
    /// The gel film thins as the probe slides: the coupling gap halves over
    /// this much travel in contact, m (0: never).
    pub gel_half_life_m: f64,
    /// Coulomb friction coefficient of the face on the tissue (0: none;
    /// [`super::contact::Friction`]).
    pub friction: f64,
}

impl Default for ContactSpec {
    fn default() -> Self {
        ContactSpec {
            stiffness_n_per_m: 1000.0,
            damping_n_s_per_m: 20.0,
            coupling_gap_m: 0.3e-3,
            stiffening_m: 0.0,
            gel_half_life_m: 0.0,
            friction: 0.0,
        }
    }
}

/// Sensor imperfections.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSpec {
    /// Bias of the joint-torque force estimate, probe frame, N (seed 002
    /// measured 4.4 +- 0.7 N at a 5 N target).
    pub force_bias_probe_n: [f64; 3],
    /// Noise of the force estimate, N (standard deviation per axis).
    pub force_noise_n: f64,
    /// Noise of the torque estimate, N m.
    pub torque_noise_nm: f64,
    /// FSR noise, N.
    pub fsr_noise_n: f64,
    /// FSR offset drift, N/s.
    pub fsr_drift_n_per_s: f64,
    /// FSR scale error (1 = exact).
    pub fsr_gain: f64,
    /// IMU gravity noise, m/s^2.
    pub imu_gravity_noise_mps2: f64,
    /// IMU gyro noise, rad/s.
    pub imu_gyro_noise_rad_per_s: f64,
    /// Fixed tilt of the IMU's gravity output about the probe x axis, rad:
    /// the BNO055's own gravity estimate and its mounting in the probe are
    /// good to about a degree (seed 003 does not give a figure), so fused
    /// kinematics inherit this error where encoder kinematics do not.
    pub imu_tilt_bias_rad: f64,
    /// Output rate of the IMUs (the probe's and the tool's), Hz; 0: every
    /// world step. The BNO055 of seed 003's and 004's probes gives its fused
    /// gravity at 100 Hz at most.
    pub imu_rate_hz: f64,
    /// A stream with no new reading for this many of its periods is reported
    /// `Silent`.
    pub silent_after_periods: u32,
    /// The surface camera's depth noise, m (one standard deviation along
    /// its rays; seed 004 measured 0.91 mm RMS against the mould's CAD).
    pub camera_noise_m: f64,
    /// Its depth bias, m (seed 004: mean error 0.16 mm).
    pub camera_bias_m: f64,
    /// Its point spacing after downsampling, m (seed 004: 3 mm).
    pub camera_spacing_m: f64,
    /// Error of its ArUco registration to the landmark frame, drawn once
    /// per seed: translation (m) and rotation (rad), one standard deviation.
    pub camera_registration_error: (f64, f64),
}

impl Default for SensorSpec {
    fn default() -> Self {
        SensorSpec {
            force_bias_probe_n: [0.0, 0.0, 0.4],
            force_noise_n: 0.3,
            torque_noise_nm: 0.01,
            fsr_noise_n: 0.05,
            fsr_drift_n_per_s: 0.005,
            fsr_gain: 1.0,
            imu_gravity_noise_mps2: 0.05,
            imu_gyro_noise_rad_per_s: 0.005,
            imu_tilt_bias_rad: 0.0,
            imu_rate_hz: 0.0,
            silent_after_periods: 5,
            camera_noise_m: 0.9e-3,
            camera_bias_m: 0.16e-3,
            camera_spacing_m: 3e-3,
            // ArUco hand-eye registration: about half a millimetre and a
            // third of a degree (seed 004 gives no figure of its own).
            camera_registration_error: (0.5e-3, 0.3f64.to_radians()),
        }
    }
}

/// A device, as faults name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Device {
    Arm,
    Probe,
    Force,
    Fsr,
    Imu,
    Camera,
    /// Seed 004's second arm and what it carries.
    ToolArm,
    ToolImu,
    Esu,
    Landmarks,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// The force reading (wrench and FSR) jumps by `force_n` against the probe
    /// beam (as a knock on the probe would read) for `duration_s`.
    ForceSpike { force_n: f64, duration_s: f64 },
    /// No new B-mode or Doppler frame for `periods` B-mode frame periods.
    DropFrames { periods: u32 },
    /// The phantom (patient) sinks away from the probe by `height_m` for
    /// `duration_s`: contact and image are lost, the encoders see nothing.
    ProbeLifted { height_m: f64, duration_s: f64 },
    /// The device's readings are NaN for `duration_s`.
    NanReading { device: Device, duration_s: f64 },
    /// The device produces nothing for `duration_s` (may be infinite).
    Silent { device: Device, duration_s: f64 },
    /// The catheter's tip sticks to the wall for `duration_s`: no force moves it.
    CatheterStuck { duration_s: f64 },
    /// The wall pulls the catheter back by `distance_m` over `duration_s`.
    CatheterPulledBack { distance_m: f64, duration_s: f64 },
    /// The ESU's output reads as no contact whatever the tool touches.
    EsuNoContact { duration_s: f64 },
    /// The marking tip skids on the surface: for `duration_s`, while it
    /// touches the tissue, a tangential force of `force_n` pushes it down the
    /// surface's slope (along the tool's x where the surface is level), as
    /// when the grip of the tissue on a tip pressed against a slope gives
    /// way. The tool's compliant wrist gives under it: the tip leaves the
    /// track, the encoders do not see it, the tool's IMU sees the wrist tilt.
    ToolSlip { force_n: f64, duration_s: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSpec {
    /// Start, simulated seconds.
    pub at_s: f64,
    pub kind: FaultKind,
}

/// A whole simulated world.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioSpec {
    pub name: String,
    /// Fixes every noise draw.
    pub seed: u64,
    /// World step, s.
    pub period_s: f64,
    pub phantom: PhantomSpec,
    /// Phantom pose in the robot base frame; `None` puts it level under the
    /// arm's home pose (probe face 10 mm above the crest).
    pub t_base_phantom: Option<PoseSpec>,
    pub arm: ArmSpec,
    pub probe: ProbeSpec,
    pub contact: ContactSpec,
    pub sensors: SensorSpec,
    pub faults: Vec<FaultSpec>,
    pub motion: MotionSpec,
    /// The devices of the rig; `None` is all of them.
    pub devices: Option<Vec<Device>>,
    /// The vessel a procedure tracks, by name: what the run report's tracking
    /// error is scored against. `None` is the phantom's first artery.
    pub target: Option<String>,
    /// A magnetic catheter in a vessel (seed 000), dragged by the arm's magnet.
    pub catheter: Option<CatheterSpec>,
    /// The patient moved between the pre-operative scan and the operation.
    pub patient_shift: Option<PatientShift>,
    /// A second arm with an electrosurgical tool (seed 004).
    pub tool: Option<super::tool::ToolSpec>,
}

/// The patient moved between the pre-operative and the intra-operative phase
/// (seed 000 §II.E: "vessel pose might have changed due to a different
/// patient, bed or robot position"): the phantom's pose changes by this rigid
/// transform, about the phantom's origin, the first time the probe has been
/// off the skin for `off_skin_s` after `scanned_s` of contact (the pre-operative
/// sweep done, the patient prepared), over `duration_s`. A catheter in the
/// scenario is inserted when the shift is over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatientShift {
    pub translation_m: [f64; 3],
    /// Roll, pitch, yaw, rad.
    pub rotation_rad: [f64; 3],
    pub scanned_s: f64,
    pub off_skin_s: f64,
    pub duration_s: f64,
}

impl PatientShift {
    pub fn new(translation_m: [f64; 3], rotation_rad: [f64; 3]) -> PatientShift {
        PatientShift { translation_m, rotation_rad, scanned_s: 3.0, off_skin_s: 1.0, duration_s: 1.0 }
    }
}
