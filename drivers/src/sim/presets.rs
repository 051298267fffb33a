//! The shipped scenarios as Rust presets (the YAML files under scenarios/
//! describe the same worlds).
//!
//! - [`femoral_leg`] 1..=7: seven volunteer thighs (seed 002): superficial
//!   femoral artery 15-30 mm deep, radius 3-4 mm, gently curving over 20 cm,
//!   femoral vein alongside; KUKA iiwa 14; cylindrical thigh surface.
//! - [`hepatic_branched`]: the branched vessel phantom of seed 003 on a convex
//!   surface, scanned by the dVRK PSM.
//! - [`tcar_carotid`]: the carotid phantom of seed 000 (CCA into ECA and ICA,
//!   60 % ICA stenosis), under seed 000's Mitsubishi RV-3SB with the magnet.
//! - [`liver_tumor`]: the liver-like tumour phantom of seed 004 (95 x 95 mm
//!   convex surface, 15-18 mm tumours 5-10 mm deep), dVRK PSM.
//! - [`liver_tumor_peak`], [`liver_tumor_left`], [`liver_tumor_right`]: seed
//!   004's three phantoms for the margin study, one tumour each: near the
//!   peak of the surface, and low on two opposite sides.

use std::f64::consts::PI;

use super::catheter::{CatheterSpec, MagnetSpec};
use super::scenario::*;
use super::tool::ToolSpec;

/// Names accepted by [`by_name`].
pub const NAMES: &[&str] = &[
    "femoral_leg_1",
    "femoral_leg_2",
    "femoral_leg_3",
    "femoral_leg_4",
    "femoral_leg_5",
    "femoral_leg_6",
    "femoral_leg_7",
    "hepatic_branched",
    "tcar_carotid",
    "liver_tumor",
    "liver_tumor_peak",
    "liver_tumor_left",
    "liver_tumor_right",
];

/// A preset by name (see [`NAMES`]).
pub fn by_name(name: &str) -> Option<ScenarioSpec> {
    match name {
        "hepatic_branched" => Some(hepatic_branched()),
        "tcar_carotid" => Some(tcar_carotid()),
        "liver_tumor" => Some(liver_tumor()),
        "liver_tumor_peak" => Some(liver_tumor_peak()),
        "liver_tumor_left" => Some(liver_tumor_left()),
        "liver_tumor_right" => Some(liver_tumor_right()),
        _ => {
            let n: usize = name.strip_prefix("femoral_leg_")?.parse().ok()?;
            (1..=7).contains(&n).then(|| femoral_leg(n))
        }
    }
}

/// The dVRK rigs: no force/torque sensor (the PSM's own joint-torque estimate
/// is `Arm::external_wrench`), an FSR under the probe holder and an IMU.
pub const PSM_DEVICES: &[Device] = &[Device::Arm, Device::Probe, Device::Fsr, Device::Imu];

/// Seed 004's rig: the dVRK's probe arm, a stereo camera over the organ, the
/// second arm with its IMU and electrosurgical unit, and the landmark frame.
pub const MARKING_DEVICES: &[Device] = &[
    Device::Arm,
    Device::Probe,
    Device::Fsr,
    Device::Imu,
    Device::Camera,
    Device::ToolArm,
    Device::ToolImu,
    Device::Esu,
    Device::Landmarks,
];

/// Probe pointing straight down (beam along phantom -z, array along phantom
/// x) at (x, y) with the face `above_m` over the crest plane.
pub fn probe_down(x: f64, y: f64, above_m: f64) -> PoseSpec {
    PoseSpec::new([x, y, above_m], [PI, 0.0, 0.0])
}

fn base(name: &str, phantom: PhantomSpec, arm: ArmSpec, probe: ProbeSpec) -> ScenarioSpec {
    ScenarioSpec {
        name: name.to_string(),
        seed: 1,
        period_s: 0.004,
        phantom,
        t_base_phantom: None,
        arm,
        probe,
        contact: ContactSpec::default(),
        sensors: SensorSpec::default(),
        faults: Vec::new(),
        motion: MotionSpec::default(),
        devices: None,
        target: None,
        catheter: None,
        patient_shift: None,
        tool: None,
    }
}

/// Height of the surface above the crest plane at (x, y) (<= 0).
pub fn surface_z(surface: SurfaceSpec, x: f64, y: f64) -> f64 {
    match surface {
        SurfaceSpec::Plane => 0.0,
        SurfaceSpec::Cylinder { radius_m: r } => (r * r - x * x).max(0.0).sqrt() - r,
        SurfaceSpec::Sphere { radius_m: r } => (r * r - x * x - y * y).max(0.0).sqrt() - r,
    }
}

/// A vessel whose points are given as (x, y, depth below the local surface).
fn vessel(name: &str, kind: VesselKind, surface: SurfaceSpec, xyd: &[[f64; 3]], radii: Vec<f64>, v: f64) -> VesselSpec {
    VesselSpec {
        name: name.to_string(),
        kind,
        points_m: xyd.iter().map(|&[x, y, d]| [x, y, surface_z(surface, x, y) - d]).collect(),
        radii_m: radii,
        wall_thickness_m: 0.6e-3,
        peak_velocity_m_per_s: v,
        distension: if kind == VesselKind::Artery { 0.05 } else { 0.0 },
        wall_eccentricity: if kind == VesselKind::Artery { 0.5 } else { 0.2 },
        stenoses: Vec::new(),
    }
}

/// Volunteer `n` (1..=7, others wrap): thigh with the superficial femoral
/// artery and vein along phantom y over 22 cm. The probe starts transverse
/// over the artery near the groin (y = +100 mm), 5 mm above the skin, facing
/// down the leg.
///
/// Anatomy that changes along the leg, as in seed 002's volunteers: the
/// artery tapers by about 12 % and dives; the vein runs medial to it at the
/// groin and passes behind it down the thigh (the adductor canal), so what
/// surrounds the artery in the image changes over the scan; the fat layer
/// varies; the femur lies lateral and deep, its shadow at the bottom of the
/// image; the profunda femoris branches off at the start and dives away. Blood flows from the first centreline point to the last: the
/// artery's points run from the groin down, the vein's up.
pub fn femoral_leg(n: usize) -> ScenarioSpec {
    let i = (n.max(1) - 1) % 7;
    // Per volunteer: artery depth at the groin and at the knee end (m),
    // radius (m), lateral sway amplitude (m), sway periods over the leg,
    // thigh radius (m).
    const LEGS: [(f64, f64, f64, f64, f64, f64); 7] = [
        (0.016, 0.022, 0.0031, 0.006, 0.6, 0.085),
        (0.020, 0.027, 0.0035, 0.009, 0.5, 0.095),
        (0.018, 0.015, 0.0030, 0.004, 0.8, 0.080),
        (0.024, 0.030, 0.0038, 0.008, 0.45, 0.110),
        (0.015, 0.019, 0.0033, 0.010, 0.7, 0.075),
        (0.026, 0.021, 0.0040, 0.005, 0.55, 0.120),
        (0.021, 0.028, 0.0036, 0.007, 0.65, 0.100),
    ];
    let (d_groin, d_knee, r, sway, periods, thigh) = LEGS[i];
    let surface = SurfaceSpec::Cylinder { radius_m: thigh };
    let (y_groin, y_knee) = (0.11, -0.11);
    let steps = 44;
    let rv = r * 1.3;
    let mut art = Vec::new();
    let mut art_r = Vec::new();
    let mut vein = Vec::new();
    for k in 0..=steps {
        // f: 0 at the groin, 1 at the knee end.
        let f = k as f64 / steps as f64;
        let y = y_groin + (y_knee - y_groin) * f;
        let x = sway * (2.0 * PI * periods * (1.0 - f) + i as f64).sin() - sway * (i as f64).sin();
        let d = d_groin + (d_knee - d_groin) * f;
        art.push([x, y, d]);
        art_r.push(r * (1.0 - 0.12 * f));
        // The vein: medial (+x) and a little deeper at the groin, behind the
        // artery further down.
        let behind = (f / 0.6).min(1.0);
        let gap = r + rv + 1.5e-3;
        vein.push([x + gap * (1.0 - behind) + 1.0e-3 * behind, y, d + 3e-3 * (1.0 - behind) + (gap + 0.5e-3) * behind]);
    }
    vein.reverse();
    // The profunda femoris: seed 002's scans start at the bifurcation of the
    // common femoral artery, so it leaves the artery just above the start
    // and dives posterolaterally, diverging over the first centimetres.
    let (bx, by, bd) = (art[1][0], art[1][1], art[1][2]);
    let profunda: Vec<[f64; 3]> = (0..=8)
        .map(|k| {
            let s = 0.01 * k as f64;
            let diverge = s.min(0.05);
            [bx + 0.25 * diverge + 0.05 * s, by - s, bd + 0.45 * diverge + 0.05 * s]
        })
        .collect();
    let femur_depth = d_groin + 0.024;
    let femur: Vec<[f64; 3]> = [y_groin + 0.01, y_knee - 0.01]
        .iter()
        .map(|&y| [0.022, y, surface_z(surface, 0.022, y) - femur_depth])
        .collect();
    let phantom = PhantomSpec {
        size_m: [0.14, 0.24, 0.08],
        surface,
        vessels: vec![
            vessel("femoral_artery", VesselKind::Artery, surface, &art, art_r, 0.7),
            vessel("femoral_vein", VesselKind::Vein, surface, &vein, vec![rv; steps + 1], 0.18),
            vessel("profunda_femoris", VesselKind::Artery, surface, &profunda, vec![0.8 * r; 9], 0.6),
        ],
        inclusions: vec![],
        attenuation_db_per_cm: 0.6,
        heart_rate_hz: 1.0 + 0.05 * i as f64,
        tissue: TissueSpec { fat_m: (0.35 * d_groin).min(0.008), ..TissueSpec::default() },
        bones: vec![BoneSpec { name: "femur".into(), points_m: femur.to_vec(), radius_m: 0.012 }],
    };
    // The probe's +y (elevation) points along phantom -y, so starting near
    // the groin leaves 21 cm of artery ahead for a 20 cm scan "forward".
    let start = probe_down(art[2][0], art[2][1], 0.005);
    let mut s = base(
        &format!("femoral_leg_{}", i + 1),
        phantom,
        ArmSpec::new(ArmModel::KukaIiwa14, start),
        // Seed 002 scans with a matrix probe in X-plane mode.
        ProbeSpec { xplane: true, ..ProbeSpec::default() },
    );
    // The colour lines steered 20 deg toward the groin, so the artery's
    // flow (down the leg) comes toward the probe: red, as in seed 002.
    s.probe.doppler.steer_elevation_rad = -20f64.to_radians();
    // Seed 002 took the colour frames from the scanner's screen through a
    // frame grabber: display and capture delay them by about 80 ms.
    s.probe.doppler.latency_s = 0.08;
    s.contact.stiffening_m = 0.008;
    s.contact.gel_half_life_m = 0.6;
    // A volunteer lying still, as still as people lie: a slow millimetre of drift.
    s.motion = MotionSpec { drift_m: 0.001, drift_rotation_rad: 0.5f64.to_radians(), ..MotionSpec::default() };
    s.seed = 100 + i as u64;
    s
}

/// Seed 003: straight main vessel; a branch leaves about 45 mm down it at
/// about 65 deg, curves until roughly parallel, then bends down about 15 deg;
/// 4-6 mm diameter; convex surface. The probe starts over the branch's
/// parallel section, 5 mm above the surface.
pub fn hepatic_branched() -> ScenarioSpec {
    let surface = SurfaceSpec::Sphere { radius_m: 0.14 };
    let depth = 0.018;
    let (y_start, y_end) = (-0.06, 0.06);
    let main: Vec<[f64; 3]> = (0..=12).map(|k| [-0.02, y_start + 0.01 * k as f64, depth]).collect();
    // Branch: from the main vessel at y_start + 45 mm, heading 65 deg off the
    // main axis toward +x, turning back to parallel over 30 mm of arc, running
    // parallel, then bending down by 15 deg over the last 25 mm.
    let mut branch = Vec::new();
    let (mut x, mut y, mut d) = (-0.02, y_start + 0.045, depth);
    let ds = 0.0025;
    for k in 0..=36 {
        branch.push([x, y, d]);
        let s = k as f64 * ds;
        let heading = 65f64.to_radians() * (1.0 - s / 0.03).max(0.0);
        let dip = if s > 0.065 { 15f64.to_radians() * ((s - 0.065) / 0.01).min(1.0) } else { 0.0 };
        x += ds * heading.sin() * dip.cos();
        y += ds * heading.cos() * dip.cos();
        d += ds * dip.sin();
        if y > y_end {
            break;
        }
    }
    let nb = branch.len();
    let phantom = PhantomSpec {
        size_m: [0.12, 0.15, 0.07],
        surface,
        vessels: vec![
            vessel("main", VesselKind::Vein, surface, &main, vec![0.0028; main.len()], 0.15),
            vessel(
                "branch",
                VesselKind::Vein,
                surface,
                &branch,
                (0..nb).map(|k| 0.0026 - 0.0006 * k as f64 / nb as f64).collect(),
                0.15,
            ),
        ],
        inclusions: vec![],
        attenuation_db_per_cm: 0.5,
        heart_rate_hz: 1.0,
        // A gel block: parenchyma without layers, and vessel channels moulded
        // into the gel that stay open under the 3.5 N seed 003 allows (a
        // collapse pressure far above the probe's few kPa).
        tissue: TissueSpec { vein_collapse_pa: 60_000.0, ..TissueSpec::homogeneous() },
        bones: vec![],
    };
    let last = branch[nb.saturating_sub(6)];
    let start = PoseSpec::new([last[0], last[1], surface_z(surface, last[0], last[1]) + 0.005], [PI, 0.0, 0.0]);
    let mut s = base("hepatic_branched", phantom, hepatic_psm_probe(start), ProbeSpec::sized(0.025, 0.04, 512, 512));
    s.probe.doppler_rate_hz = 0.0;
    s.contact.friction = BLOCK_FRICTION;
    s.sensors.imu_tilt_bias_rad = IMU_TILT_BIAS_RAD;
    s.sensors.imu_rate_hz = IMU_RATE_HZ;
    // The scan follows the branch to where it leaves the main vessel.
    s.target = Some("branch".into());
    s.seed = 300;
    s.devices = Some(PSM_DEVICES.to_vec());
    s
}

/// Seed 000: common carotid artery splitting into the external and internal
/// carotid arteries; 60 % diameter stenosis of the ICA just past the bulb.
/// Plane top (a box phantom). The probe starts transverse over the CCA,
/// 40 mm before the bifurcation; the arm carries seed 000's magnet, a
/// catheter waits in the CCA, and the neck moves between the pre-operative
/// sweep and the operation.
pub fn tcar_carotid() -> ScenarioSpec {
    let surface = SurfaceSpec::Plane;
    let bif_y = 0.01;
    let cca: Vec<[f64; 3]> = (0..=7).map(|k| [0.0, -0.06 + (bif_y + 0.06) * k as f64 / 7.0, 0.02]).collect();
    let r_cca = 0.0035;
    let mut ica = Vec::new();
    let mut ica_r = Vec::new();
    let mut eca = Vec::new();
    for k in 0..=16 {
        let s = k as f64 * 0.003; // arc along the branch
        let spread = (s / 0.015).min(1.0);
        // Seed 000's phantom is moulded from a CAD model: the branches leave
        // nearly level (1 mm deeper and shallower over their first 15 mm).
        // A branch that dives steeply is out of reach of a magnet held above
        // it: its pull up outweighs its drag along the dive, and the tip
        // stops at the junction (the insertion then fails, 'catheter lost').
        ica.push([0.0035 * spread + 0.25 * s * spread, bif_y + s, 0.02 + 0.001 * spread]);
        eca.push([-0.003 * spread - 0.2 * s * spread, bif_y + s, 0.02 - 0.001 * spread]);
        // ICA: bulb (3.2 mm) then a 60 % diameter stenosis centred 15 mm past
        // the bifurcation, 8 mm long (cosine-shaped).
        let bulb = 0.0032;
        let sten = ((s - 0.015).abs() / 0.004).min(1.0);
        let narrowing = 0.6 * 0.5 * (1.0 + (PI * sten).cos());
        ica_r.push((if s < 0.01 { bulb } else { 0.0028 }) * (1.0 - narrowing));
    }
    let phantom = PhantomSpec {
        size_m: [0.08, 0.15, 0.06],
        surface,
        vessels: vec![
            vessel("cca", VesselKind::Artery, surface, &cca, vec![r_cca; cca.len()], 0.6),
            vessel("ica", VesselKind::Artery, surface, &ica, ica_r, 0.6),
            vessel("eca", VesselKind::Artery, surface, &eca, vec![0.0022; 17], 0.5),
        ],
        inclusions: vec![],
        attenuation_db_per_cm: 0.5,
        heart_rate_hz: 1.1,
        // The neck: thin fat over the sternocleidomastoid.
        tissue: TissueSpec { fat_m: 0.003, fat_variation_m: 0.001, ..TissueSpec::default() },
        bones: vec![],
    };
    // Transverse over the CCA 40 mm before the bifurcation, the slice's
    // normal (probe y) toward the head: a sweep along it crosses the bifurcation.
    let start = PoseSpec::new([0.0, bif_y - 0.04, 0.005], [PI, 0.0, PI]);
    // Seed 000's arm: the 6-DoF Mitsubishi RV-3SB.
    let mut arm = ArmSpec::new(ArmModel::MitsubishiRv3sb, start);
    arm.magnet = Some(MagnetSpec::seed000(&arm.t_flange_probe.to_isometry()));
    let mut s = base("tcar_carotid", phantom, arm, ProbeSpec::default());
    s.seed = 0;
    s.target = Some("ica".into());
    // The sheath enters the CCA 25 mm before the bifurcation (its first
    // point is 70 mm before it).
    s.catheter = Some(CatheterSpec { insert_at_m: 0.045, ..CatheterSpec::seed000("cca") });
    // Between the sweep and the operation the neck turns 8 deg and moves 4 mm.
    s.patient_shift = Some(PatientShift::new([0.003, -0.002, 0.0], [0.0, 0.0, 8f64.to_radians()]));
    s
}

/// The intraoperative probe of seeds 003 and 004 (the same pick-up probe
/// with its IMU, on the same lab's dVRK PSM) on a worn instrument: more
/// play and a softer wrist than the defaults, so the encoder kinematics err
/// by millimetres and degrees. Calibrated so that encoder kinematics err as
/// seed 003 measured them (reconstruction 7.19 +- 6.24 mm, image normal
/// 5.48 +- 4.64 deg; see the README's hepatic study): the probe hangs 30 mm
/// below the jaws, its cable pulls half a newton sideways, and the worn
/// wrist's encoders are a few degrees off their zero.
fn worn_psm_probe(start: PoseSpec) -> ArmSpec {
    let mut arm = ArmSpec::new(ArmModel::DvrkPsm, start);
    arm.backlash_rad = [4f64.to_radians(); 3];
    arm.compliance_rad_per_nm = [2.0; 3];
    arm.probe_mass_kg = 0.15;
    arm.t_flange_probe = PoseSpec::new([0.0, 0.02, 0.03], [0.0; 3]);
    arm.cable_pull_n = [0.0, 0.5, 0.0];
    arm.wrist_encoder_offset_rad = [1f64.to_radians(), 4f64.to_radians(), -(4f64.to_radians())];
    arm
}

/// [`worn_psm_probe`] calibrated to the spread of seed 003's errors as well
/// as their means: its quartiles of the encoder reconstruction's distance
/// to the IR-tracked one are 4.71 / 6.76 / 9.4 mm, and those of the fused
/// one 1.98 / 2.57 / 3.1 mm. With 4 deg of play and the wrist encoders 4
/// deg off their zero, the means were right but the spreads half seed
/// 003's (6.66 / 7.20 / 8.56 and 2.15 / 2.48 / 2.75 mm: an error nearly
/// constant, which a constant offset is); with 8 deg of play and 3 deg off
/// zero (and the IMU at 100 Hz) they are 5.27 / 7.78 / 9.43 and 1.97 / 2.28
/// / 2.56 mm (README, hepatic study). Seed 004's marking rig keeps [`worn_psm_probe`], on
/// which its own figures (FRE, controller error) were calibrated.
fn hepatic_psm_probe(start: PoseSpec) -> ArmSpec {
    let mut arm = worn_psm_probe(start);
    arm.backlash_rad = [8f64.to_radians(); 3];
    arm.wrist_encoder_offset_rad = [1f64.to_radians(), 3f64.to_radians(), -(3f64.to_radians())];
    arm
}

/// The probe's face on a water-wetted elastomer training block (seed 003
/// scans a BLUEPHANTOM block with water on it): wet rubber on a smooth
/// polymer lens slides at mu 0.2-0.5 at the millimetres per second of a
/// scan (boundary, not hydrodynamic, lubrication); taken mid-range.
const BLOCK_FRICTION: f64 = 0.3;

/// The BNO055's gravity output in that probe, good to about a degree.
const IMU_TILT_BIAS_RAD: f64 = 0.8f64.to_radians();
/// And its rate: the BNO055 fuses at 100 Hz at most (its datasheet's
/// fusion output rate), where the world steps at 1 kHz.
const IMU_RATE_HZ: f64 = 100.0;

/// Seed 004's mould: the 95 x 95 mm convex (spherical, R = 150 mm) liver surface.
const LIVER_SURFACE: SurfaceSpec = SurfaceSpec::Sphere { radius_m: 0.15 };

/// A hypoechoic tumour of diameter `diam` centred under (x, y) with its top
/// `top` below the surface: a slightly flattened, turned ellipsoid, as the
/// PAM beads shrunk in the mould were.
fn liver_tumor_inclusion(x: f64, y: f64, top: f64, diam: f64) -> InclusionSpec {
    let a = diam / 2.0;
    InclusionSpec {
        pose: PoseSpec::new([x, y, surface_z(LIVER_SURFACE, x, y) - top - a * 0.95], [0.0, 0.0, 0.3]),
        semi_axes_m: [a, a * 0.92, a * 0.95],
        echogenicity: 0.4,
    }
}

fn liver_phantom(inclusions: Vec<InclusionSpec>) -> PhantomSpec {
    PhantomSpec {
        size_m: [0.095, 0.095, 0.06],
        surface: LIVER_SURFACE,
        vessels: vec![],
        inclusions,
        attenuation_db_per_cm: 0.6,
        heart_rate_hz: 1.0,
        tissue: TissueSpec::homogeneous(),
        bones: vec![],
    }
}

fn liver_scenario(name: &str, phantom: PhantomSpec, start: PoseSpec, seed: u64) -> ScenarioSpec {
    let mut s = base(name, phantom, ArmSpec::new(ArmModel::DvrkPsm, start), ProbeSpec::linear(0.03, 0.04, 0.098e-3));
    s.probe.doppler_rate_hz = 0.0;
    s.seed = seed;
    s.devices = Some(PSM_DEVICES.to_vec());
    s
}

/// Seed 004: 95 x 95 mm convex (spherical) surface with two hypoechoic
/// tumours of 15 and 18 mm diameter whose tops lie 5-10 mm below it.
pub fn liver_tumor() -> ScenarioSpec {
    let phantom = liver_phantom(vec![
        liver_tumor_inclusion(-0.015, 0.012, 0.006, 0.015),
        liver_tumor_inclusion(0.018, -0.016, 0.009, 0.018),
    ]);
    liver_scenario("liver_tumor", phantom, probe_down(-0.015, 0.012 - 0.02, 0.005), 400)
}

/// One of seed 004's margin phantoms: a single tumour at (x, y), the probe
/// started 20 mm from it with the image normal towards it (the probe's y
/// axis points along phantom -y when it looks straight down), the stereo
/// camera over the surface, and seed 003's probe on its worn instrument
/// (seed 004 reuses that probe and IMU, §III.A).
fn liver_margin_scenario(name: &str, x: f64, y: f64, top: f64, diam: f64, seed: u64) -> ScenarioSpec {
    let phantom = liver_phantom(vec![liver_tumor_inclusion(x, y, top, diam)]);
    let mut s = liver_scenario(name, phantom, probe_down(x + 0.002, y + 0.02, 0.004), seed);
    s.arm = bench_psm(worn_psm_probe(s.arm.start_probe_in_phantom), [0.3, -0.25], 1.0e-3);
    s.arm.grasp_sd = PICK_UP_SEAT_SD;
    s.sensors.imu_tilt_bias_rad = IMU_TILT_BIAS_RAD;
    s.sensors.imu_rate_hz = IMU_RATE_HZ;
    s.devices = Some(MARKING_DEVICES.to_vec());
    s.tool = Some(marking_tool());
    s
}

/// How far a pick-up device's seat in the forceps' jaws wanders from one
/// pick-up to the next, one SD per axis: 1 mm and 1 deg (chosen before it
/// was measured against the paper). Seed 004 holds both its probe and its
/// marking tool this way and knows each only by its nominal mounting; the
/// IMU inside the device sees its tilt, not its offset.
const PICK_UP_SEAT_SD: [f64; 2] = [1e-3, PI / 180.0];

/// A PSM on seed 004's bench, beyond its worn wrist (seed 004 §IV: the
/// scanned tumour lands about 3 mm off "likely caused by the inaccurate
/// kinematics of the PSM, even after IMU fusion"), with values chosen for
/// a dVRK before they were measured against the paper:
/// - the first three joints' zero errors left after homing, `angles_deg`
///   about the remote centre and `insertion_m` along the shaft, as the
///   mean, and each run's homing wandering about it by 0.6 deg and 0.5 mm
///   (one SD): the scan, the camera's cloud and the tool all reach the
///   organ through the arms' registrations on the landmark frame, whose
///   touches read through the same errors, so most of them cancel (with
///   the camera's cloud in the true base instead, as it once was, the same
///   wander cost the plan 0.065 of its TPR: issue 16's notes);
/// - their give under load: 0.04 rad/Nm about the remote centre (1 mm at
///   2 N, 120 mm in) and 0.5 mm/N along the insertion; nothing holds the
///   shaft at the remote centre on the bench, as seed 003's trocar does;
/// - joint servos that follow their setpoint with a 20 ms lag and rest
///   within 0.1 deg (0.2 mm along the insertion) of it, held by the
///   cables' friction.
fn bench_psm(mut arm: ArmSpec, angles_deg: [f64; 2], insertion_m: f64) -> ArmSpec {
    arm.proximal_offset = [angles_deg[0].to_radians(), angles_deg[1].to_radians(), insertion_m];
    arm.homing_sd = [0.6f64.to_radians(), 0.6f64.to_radians(), 0.5e-3];
    arm.proximal_compliance = [0.04, 0.04, 0.5e-3];
    arm.servo_lag_s = 0.02;
    arm.servo_deadband = [0.1f64.to_radians(), 0.1f64.to_radians(), 0.2e-3];
    arm
}

/// Seed 004's marking rig: the second PSM 7 cm across the table from the
/// probe arm and turned to face it (where exactly is for the landmarks to
/// tell), an electrosurgical pick-up tool on a worn instrument like the
/// probe's, parked 15 mm above the surface off to one side; the ESU at
/// 30 W; a landmark frame of six divots around the mould.
fn marking_tool() -> ToolSpec {
    let mut arm = ArmSpec::new(ArmModel::DvrkPsm, PoseSpec::new([-0.03, 0.035, 0.015], [PI, 0.0, 0.0]));
    arm.backlash_rad = [4f64.to_radians(); 3];
    arm.compliance_rad_per_nm = [2.0; 3];
    arm.probe_mass_kg = 0.05;
    // The marking tip 10 mm beyond the jaws, its cable pulling a little.
    arm.t_flange_probe = PoseSpec::new([0.0, 0.0, 0.01], [0.0; 3]);
    arm.cable_pull_n = [0.2, 0.0, 0.0];
    arm.wrist_encoder_offset_rad = [(-2f64).to_radians(), 3f64.to_radians(), 2f64.to_radians()];
    let mut arm = bench_psm(arm, [-0.25, 0.3], -0.8e-3);
    arm.grasp_sd = PICK_UP_SEAT_SD;
    let corner = 0.055;
    ToolSpec {
        arm,
        t_base_toolbase: nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(0.07, 0.012, 0.004),
            nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 0.35),
        ),
        tip_stiffness_n_per_m: 300.0,
        power_w: 30.0,
        max_voltage_v: 300.0,
        resistivity_ohm_m: 3.0,
        return_ohm: 100.0,
        esu_noise: 0.03,
        landmarks_phantom: [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0), (0.0, -1.0), (0.0, 1.0)]
            .iter()
            .map(|&(a, b)| nalgebra::Point3::new(a * corner, b * corner, -0.005))
            .collect(),
        touch_noise_m: 0.35e-3,
    }
}

/// The tumour near the surface's peak (a 15 mm bead shrunk to 13 mm, 6 mm deep).
pub fn liver_tumor_peak() -> ScenarioSpec {
    liver_margin_scenario("liver_tumor_peak", 0.004, -0.003, 0.006, 0.013, 401)
}

/// Low on one side (a 17 mm bead shrunk to 14.5 mm, 7 mm deep).
pub fn liver_tumor_left() -> ScenarioSpec {
    liver_margin_scenario("liver_tumor_left", -0.025, 0.012, 0.007, 0.0145, 402)
}

/// Low on the opposite side (an 18 mm bead shrunk to 15.5 mm, 8 mm deep).
pub fn liver_tumor_right() -> ScenarioSpec {
    liver_margin_scenario("liver_tumor_right", 0.022, -0.018, 0.008, 0.0155, 403)
}
