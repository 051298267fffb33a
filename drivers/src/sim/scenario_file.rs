//! Scenario files: YAML under `scenarios/`, read with the procedure loader's
//! YAML reader, unit parser and diagnostics, so that a scenario author gets the
//! same rules and messages as a procedure author: every physical value carries
//! its unit ("30 mm", "4 N", "25 Hz"), a bare number where a unit is needed is
//! an error (`'depth: 20' has no unit (write 20 mm)`), an unknown key gets a
//! did-you-mean hint, and every problem is reported in one pass at its
//! `file:line:col`.
//!
//! A scenario starts from a preset (one of [`presets::NAMES`]) and overrides
//! what it says; everything else stays as the preset has it.
//!
//! ```yaml
//! scenario: femoral_volunteer_1_force_spike   # optional; defaults to the file stem
//! description: a knock on the probe mid-scan   # optional, free text
//! preset: femoral_leg_1                        # required
//! seed: 7                                      # integer; fixes every noise draw
//! period: 4 ms                                 # world step
//! devices: [arm, probe, force, fsr, imu]       # the rig (default: the preset's)
//! target: femoral_artery                       # the tracked vessel the report scores (default: the first artery)
//! phantom_pose: { xyz: [0 mm, 0 mm, 0 mm], rpy: [0 deg, 0 deg, 0 deg] }  # in the robot base
//! phantom:
//!   size: [140 mm, 240 mm, 80 mm]              # x, y, depth of the block
//!   surface: { cylinder: 85 mm }               # plane | { cylinder: R } | { sphere: R }
//!   attenuation_db_per_cm: 0.6
//!   heart_rate: 1.1 Hz
//!   vessels:                                   # merged by name with the preset's
//!     - name: femoral_artery                   # existing: the fields given override
//!       radius: 3.5 mm
//!     - name: side_branch                      # new: kind, centerline and radius needed
//!       kind: artery                           # artery | vein
//!       centerline: ["0, -20, 18 mm", "10, 0, 20 mm"]  # x, y, depth below the surface
//!       radii: [2 mm, 1.8 mm]                  # or radius: (one for all points)
//!       wall: 0.6 mm
//!       peak_velocity: 500 mm/s
//!     - { name: femoral_vein, remove: true }
//!   inclusions:                                # replaces the preset's inclusions
//!     - center: [0 mm, 10 mm, 14 mm]           # x, y, depth of the centre below the surface
//!       diameter: 16 mm                        # or semi_axes: [8 mm, 7 mm, 7.5 mm]
//!       rpy: [0 deg, 0 deg, 17 deg]
//!       echogenicity: 0.4                      # backscatter relative to tissue
//! arm:
//!   model: kuka_iiwa14                         # kuka_iiwa14 | ur5 | dvrk_psm | mitsubishi_rv3sb (resets the arm's defaults)
//!   start: { x: 0 mm, y: -100 mm, above: 5 mm }  # probe pointing down, 5 mm over the surface
//!   # heading: 10 deg turns the beam-down probe about the vertical, tilt:
//!   # 10 deg tilts it in its image plane (about the phantom's y)
//!   # or start: { xyz: [...], rpy: [...] } in the phantom frame
//!   flange_probe: { xyz: [0 mm, 0 mm, 150 mm], rpy: [0 deg, 0 deg, 0 deg] }
//!   backlash: 3 deg                            # or one per wrist joint: [3 deg, 3 deg, 4 deg]
//!   compliance: 1 rad/Nm                       # likewise
//!   probe_mass: 200 g
//!   cable_pull: [0 N, 0.5 N, 0 N]              # base frame, on the probe (seed 003)
//!   encoder_offset: [1 deg, 2 deg, -2 deg]     # wrist encoders' zero error (seed 003)
//!   proximal_offset: [0.2 deg, -0.2 deg, 1 mm] # first three joints' zero error (mm for the PSM's insertion)
//!   homing_sd: [0.3 deg, 0.3 deg, 1 mm]       # how far it wanders between homings (each run draws its own)
//!   grasp_sd: [1 mm, 1 deg]                    # how far a pick-up device's seat in the jaws wanders (likewise)
//!   proximal_compliance: [0.03 rad/Nm, 0.03 rad/Nm, 0.5 mm/N]  # and their give under load
//!   servo_lag: 20 ms                           # the motors after the setpoint
//!   servo_deadband: [0.1 deg, 0.1 deg, 0.2 mm] # and where friction holds them short of it
//!   command_timeout: 500 ms
//! tool_arm:                                    # the marking rig's tool arm: the same wear and servo keys
//!   proximal_offset: [-0.2 deg, 0.3 deg, -1 mm]
//! probe:
//!   width: 38 mm
//!   depth: 50 mm
//!   spacing: 0.098 mm                          # sets the pixel counts from width and depth
//!   pixels: [388 px, 510 px]                   # or give them directly (after spacing wins)
//!   face_thickness: 8 mm
//!   bmode_rate: 25 Hz
//!   doppler_rate: 10 Hz                        # 0 Hz: no colour Doppler
//!   speckle_cell: [0.3 mm, 0.15 mm, 0.6 mm]    # lateral, axial, elevational
//!   gain_grey: 95
//!   noise_grey: 6
//!   xplane: true          # matrix probe: Doppler with its longitudinal plane
//! contact: { stiffness: 1000 N/m, damping: 20 N*s/m, coupling_gap: 0.3 mm, friction: 0.3 }
//! sensors:
//!   force_bias: [0 N, 0 N, 0.4 N]              # probe frame
//!   force_noise: 0.3 N
//!   torque_noise: 0.01 Nm
//!   fsr_noise: 0.05 N
//!   fsr_drift: 0.005 N/s
//!   fsr_gain: 1
//!   imu_gravity_noise: 0.05 m/s^2
//!   imu_tilt_bias: 1 deg                       # gravity output tilted about probe x
//!   imu_rate: 100 Hz                           # IMU output rate (0 Hz: every world step)
//!   imu_gyro_noise: 0.005 rad/s
//!   silent_after_periods: 5
//! faults:                                      # each: `at:` and exactly one kind
//!   - at: 5 s
//!     force_spike: { force: 25 N, duration: 200 ms }
//!   - at: 8 s
//!     drop_frames: { periods: 40 }             # B-mode frame periods (or "40 frames")
//!   - at: 12 s
//!     probe_lifted: { height: 10 mm, duration: 1 s }
//!   - at: 14 s
//!     nan: { device: force, duration: 500 ms }
//!   - at: 16 s
//!     silent: { device: arm, duration: forever }   # or a duration
//! ```
//!
//! A three-component value is a list of quantities (`[1 mm, 2 mm, 3 mm]`) or
//! one string with the unit once at the end (`"1, 2, 3 mm"`), handy for long
//! centrelines. Depths of vessel points and inclusion centres are measured
//! below the phantom surface at that (x, y), for the surface this file ends up
//! with; the preset's own vessels keep the depths they were built with.
//!
//! Devices: the femoral and carotid presets (KUKA iiwa) have all five devices;
//! the dVRK PSM presets (hepatic, liver) have no force/torque sensor, only the
//! arm's own joint-torque estimate (`Arm::external_wrench`), an FSR and an IMU.
//! A `devices:` list replaces the preset's.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use sonotree_engine::diag::{Diagnostic, Diagnostics, Loc, did_you_mean};
use sonotree_engine::units::{Dim, fmt_num, parse_quantity};
use sonotree_engine::yaml::{self, Key, Node, Yaml};

use super::catheter::{CatheterSpec, MagnetSpec};
use super::imaging::MAX_SEPTA;
use super::kinematics::JointType;
use super::presets::{self, surface_z};
use super::scenario::*;
use super::world::SimWorld;

/// A unit as a scenario field expects it: its dimension and the unit hints show.
#[derive(Debug, Clone, Copy)]
struct Unit {
    dim: Dim,
    example: &'static str,
}

const MM: Unit = Unit { dim: Dim::LENGTH, example: "mm" };
const S: Unit = Unit { dim: Dim::TIME, example: "s" };
const DEG: Unit = Unit { dim: Dim::ANGLE, example: "deg" };
const HZ: Unit = Unit { dim: Dim::FREQUENCY, example: "Hz" };
const N: Unit = Unit { dim: Dim::FORCE, example: "N" };
const NM: Unit = Unit { dim: Dim::TORQUE, example: "Nm" };
const KG: Unit = Unit { dim: Dim::MASS, example: "g" };
const PX: Unit = Unit { dim: Dim::PIXELS, example: "px" };
const SPEED: Unit = Unit { dim: Dim::SPEED, example: "mm/s" };
const STIFFNESS: Unit = Unit { dim: Dim::STIFFNESS, example: "N/m" };
const DAMPING: Unit = Unit { dim: Dim::DAMPING, example: "N*s/m" };
/// rad per N m: kg^-1 m^-2 s^2 rad.
const COMPLIANCE: Unit = Unit { dim: Dim([-1, -2, 2, 1, 0, 0]), example: "rad/Nm" };
/// m per N: kg^-1 s^2.
const LINEAR_COMPLIANCE: Unit = Unit { dim: Dim([-1, 0, 2, 0, 0, 0]), example: "mm/N" };
/// N/s: kg m s^-3.
const FORCE_RATE: Unit = Unit { dim: Dim([1, 1, -3, 0, 0, 0]), example: "N/s" };
/// m/s^2.
const ACCEL: Unit = Unit { dim: Dim([0, 1, -2, 0, 0, 0]), example: "m/s^2" };
const ANGULAR_SPEED: Unit = Unit { dim: Dim::ANGULAR_SPEED, example: "rad/s" };
const PRESSURE: Unit = Unit { dim: Dim::PRESSURE, example: "mmHg" };

/// The largest coefficient of friction a scenario may give.
const MAX_FRICTION: f64 = 2.0;

const TOP_KEYS: &[&str] = &[
    "scenario",
    "description",
    "preset",
    "seed",
    "period",
    "devices",
    "phantom_pose",
    "phantom",
    "arm",
    "tool_arm",
    "probe",
    "contact",
    "sensors",
    "faults",
    "motion",
    "target",
    "patient_shift",
    "catheter",
];
/// The keys of `arm:` and `tool_arm:` for what wears or bends in an arm.
const WORN_ARM_KEYS: &[&str] = &[
    "backlash",
    "compliance",
    "cable_pull",
    "encoder_offset",
    "proximal_offset",
    "homing_sd",
    "grasp_sd",
    "proximal_compliance",
    "servo_lag",
    "servo_deadband",
];
const DEVICE_NAMES: &[&str] =
    &["arm", "probe", "force", "fsr", "imu", "camera", "tool_arm", "tool_imu", "esu", "landmarks"];
const FAULT_KINDS: &[&str] = &[
    "force_spike",
    "drop_frames",
    "probe_lifted",
    "nan",
    "silent",
    "catheter_stuck",
    "catheter_pulled_back",
    "esu_no_contact",
    "tool_slip",
];

/// Read and check a scenario file.
pub fn load_scenario(path: &Path) -> Result<ScenarioSpec, Diagnostics> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| {
        Diagnostics(vec![Diagnostic::new(
            &Loc { file: name.as_str().into(), line: 0, col: 0 },
            format!("cannot read scenario file: {e}"),
        )])
    })?;
    parse_scenario(&name, &text)
}

/// Check a scenario given as text; `file` names it in diagnostics and gives
/// the default scenario name (its stem).
pub fn parse_scenario(file: &str, text: &str) -> Result<ScenarioSpec, Diagnostics> {
    let fname: Arc<str> = file.into();
    let doc = yaml::parse(&fname, text).map_err(|d| Diagnostics(vec![d]))?;
    let mut cx = Cx::default();
    let spec = cx.scenario(file, &doc);
    match spec {
        Some(s) if cx.diags.is_empty() => Ok(s),
        _ => Err(cx.diags.sorted()),
    }
}

/// Build the world a scenario file describes; `seed_override` replaces the
/// file's seed (the CLI's `--seed`). Errors of the world itself (an
/// unreachable start pose, say) are reported at the file.
pub fn world_from_file(path: &Path, seed_override: Option<u64>) -> Result<SimWorld, Diagnostics> {
    let mut spec = load_scenario(path)?;
    if let Some(seed) = seed_override {
        spec.seed = seed;
    }
    SimWorld::new(spec).map_err(|e| {
        Diagnostics(vec![
            Diagnostic::new(&Loc { file: path.display().to_string().into(), line: 1, col: 1 }, e.to_string())
                .hint("change the preset's overrides (start pose, probe, phantom) so the world can be built"),
        ])
    })
}

/// The scenarios directory for `start` (a file or directory): `scenarios/` in
/// it or in the nearest directory above.
pub fn find_scenarios_dir(start: &Path) -> Option<PathBuf> {
    let start = start.canonicalize().ok()?;
    let mut dir = if start.is_dir() { Some(start.as_path()) } else { start.parent() };
    while let Some(d) = dir {
        let candidate = d.join("scenarios");
        if candidate.is_dir() {
            return Some(candidate);
        }
        dir = d.parent();
    }
    None
}

/// Names (file stems) of the `.yaml` scenarios in `dir`, sorted.
pub fn scenario_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "yaml" || x == "yml"))
        .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .collect();
    names.sort();
    names
}

/// The file of a scenario given by name (`femoral_volunteer_1`, looked up as
/// `scenarios/NAME.yaml` from `start` upwards, e.g. the procedure's file) or by
/// path (anything with a `/` or ending in `.yaml` / `.yml`, taken as written).
pub fn resolve_scenario(name: &str, start: &Path) -> Result<PathBuf, Diagnostic> {
    let here = Loc { file: format!("scenario '{name}'").into(), line: 0, col: 0 };
    let looks_like_path = name.contains('/') || name.ends_with(".yaml") || name.ends_with(".yml");
    if looks_like_path {
        let p = PathBuf::from(name);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(Diagnostic::new(&here, format!("no scenario file {name}")).hint("check the path"))
        };
    }
    let Some(dir) = find_scenarios_dir(start) else {
        return Err(Diagnostic::new(&here, format!("no scenarios/ directory in {} or above it", start.display()))
            .hint("run from the project, or give the scenario's path"));
    };
    for ext in ["yaml", "yml"] {
        let p = dir.join(format!("{name}.{ext}"));
        if p.is_file() {
            return Ok(p);
        }
    }
    let names = scenario_names(&dir);
    let hint = did_you_mean(name, names.iter().map(String::as_str))
        .map(|s| format!("did you mean '{s}'?"))
        .unwrap_or_else(|| format!("the scenarios in {} are: {}", dir.display(), names.join(", ")));
    Err(Diagnostic::new(&here, format!("unknown scenario '{name}'")).hint(hint))
}

/// Resolve a scenario by name or path (see [`resolve_scenario`]) and build its
/// world: what `sonotree run --scenario NAME --seed N` needs in one call.
pub fn world_from_name(name: &str, start: &Path, seed_override: Option<u64>) -> Result<SimWorld, Diagnostics> {
    let path = resolve_scenario(name, start).map_err(|d| Diagnostics(vec![d]))?;
    world_from_file(&path, seed_override)
}

/// The walker: collects diagnostics while filling the spec.
#[derive(Default)]
struct Cx {
    diags: Diagnostics,
}

/// A three-component value's parts: (value SI, location) each.
type Vec3 = [f64; 3];

impl Cx {
    fn err(&mut self, loc: &Loc, msg: impl Into<String>) -> &mut Diagnostic {
        self.diags.error(loc, msg)
    }

    /// The entries of a mapping, with unknown keys reported.
    fn fields<'a>(&mut self, node: &'a Node, what: &str, allowed: &[&str]) -> &'a [(Key, Node)] {
        node.fields(what, allowed, &mut self.diags)
    }

    /// A quantity of the given unit's dimension, in SI.
    fn quantity(&mut self, v: &Node, name: &str, unit: Unit) -> Option<f64> {
        let dim = unit.dim;
        let Some(text) = v.scalar_text().filter(|_| !matches!(v.value, Yaml::Bool(_))) else {
            self.err(&v.loc, format!("'{name}' needs a {dim}, found {}", v.describe())).hint =
                Some(format!("write a number and a unit, e.g. 5 {}", unit.example));
            return None;
        };
        match parse_quantity(&text) {
            Ok(q) if q.dim == dim => Some(q.si),
            Ok(q) if q.dim.is_none() => {
                let x = fmt_num(q.si);
                self.err(&v.loc, format!("'{name}: {text}' has no unit (write {x} {})", unit.example)).hint =
                    Some(format!("'{name}' is a {dim}"));
                None
            }
            Ok(q) => {
                self.err(&v.loc, format!("'{name}' is a {dim}, found a {} ({q})", q.dim)).hint =
                    Some(format!("write it in {}", unit.example));
                None
            }
            Err(e) => {
                self.err(&v.loc, format!("'{name}': {e}")).hint = Some(format!("e.g. 5 {}", unit.example));
                None
            }
        }
    }

    /// A quantity that must be > 0 (or >= 0 with `zero_ok`).
    fn positive(&mut self, v: &Node, name: &str, unit: Unit, zero_ok: bool) -> Option<f64> {
        let x = self.quantity(v, name, unit)?;
        if x > 0.0 || (zero_ok && x == 0.0) {
            Some(x)
        } else {
            let what = if zero_ok { "zero or positive" } else { "positive" };
            self.err(&v.loc, format!("'{name}' must be {what}, got {}", v.scalar_text().unwrap_or_default()));
            None
        }
    }

    /// A plain number (a ratio or a grey level): no unit, or a percentage.
    fn plain(&mut self, v: &Node, name: &str) -> Option<f64> {
        let parsed = v.scalar_text().filter(|_| !matches!(v.value, Yaml::Bool(_))).map(|t| parse_quantity(&t));
        match parsed {
            Some(Ok(q)) if q.dim.is_none() => Some(q.si),
            Some(Ok(q)) => {
                self.err(&v.loc, format!("'{name}' is a plain number, found a {} ({q})", q.dim)).hint =
                    Some("write the number alone, e.g. 0.5".into());
                None
            }
            _ => {
                self.err(&v.loc, format!("'{name}' needs a plain number, found {}", v.describe()));
                None
            }
        }
    }

    fn plain_non_negative(&mut self, v: &Node, name: &str) -> Option<f64> {
        let x = self.plain(v, name)?;
        if x < 0.0 {
            self.err(&v.loc, format!("'{name}' must be zero or positive"));
            return None;
        }
        Some(x)
    }

    /// A whole number in [0, max].
    fn count(&mut self, v: &Node, name: &str, max: i64) -> Option<i64> {
        match v.value {
            Yaml::Int(i) if (0..=max).contains(&i) => Some(i),
            _ => {
                self.err(&v.loc, format!("'{name}' needs a whole number from 0 to {max}, found {}", v.describe()));
                None
            }
        }
    }

    /// A count of pixels or frames: a whole number, with or without its unit.
    fn count_with_unit(&mut self, v: &Node, name: &str, unit: Option<Unit>, max: i64) -> Option<i64> {
        if let Yaml::Int(i) = v.value
            && (0..=max).contains(&i)
        {
            return Some(i);
        }
        let q = v.scalar_text().filter(|_| !matches!(v.value, Yaml::Bool(_))).map(|t| parse_quantity(&t));
        match (q, unit) {
            (Some(Ok(q)), Some(u)) if q.dim == u.dim && q.si.fract() == 0.0 && (0.0..=max as f64).contains(&q.si) => {
                Some(q.si as i64)
            }
            _ => {
                let u = unit.map(|u| format!(" (or '12 {}')", u.example)).unwrap_or_default();
                self.err(&v.loc, format!("'{name}' needs a whole number from 0 to {max}{u}, found {}", v.describe()));
                None
            }
        }
    }

    fn text<'a>(&mut self, v: &'a Node, name: &str) -> Option<&'a str> {
        let s = v.as_str();
        if s.is_none() {
            self.err(&v.loc, format!("'{name}' needs text, found {}", v.describe()));
        }
        s
    }

    /// One of `options`, with a did-you-mean hint.
    fn choice<'a>(&mut self, v: &Node, name: &str, options: &[&'a str]) -> Option<&'a str> {
        let t = self.text(v, name)?;
        if let Some(o) = options.iter().find(|o| **o == t) {
            return Some(o);
        }
        let hint = did_you_mean(t, options.iter().copied())
            .map(|s| format!("did you mean '{s}'?"))
            .unwrap_or_else(|| format!("one of: {}", options.join(", ")));
        self.err(&v.loc, format!("unknown {name} '{t}'")).hint = Some(hint);
        None
    }

    fn boolean(&mut self, v: &Node, name: &str) -> Option<bool> {
        match v.value {
            Yaml::Bool(b) => Some(b),
            _ => {
                self.err(&v.loc, format!("'{name}' needs true or false, found {}", v.describe()));
                None
            }
        }
    }

    /// Three quantities: `[1 mm, 2 mm, 3 mm]` or `"1, 2, 3 mm"`.
    fn vec3(&mut self, v: &Node, name: &str, unit: Unit) -> Option<Vec3> {
        if let Some(items) = v.as_seq() {
            if items.len() != 3 {
                self.err(&v.loc, format!("'{name}' needs 3 values, found {}", items.len())).hint =
                    Some(format!("e.g. [1 {u}, 2 {u}, 3 {u}]", u = unit.example));
                return None;
            }
            let xs: Vec<Option<f64>> = items.iter().map(|i| self.quantity(i, name, unit)).collect();
            return Some([xs[0]?, xs[1]?, xs[2]?]);
        }
        if let Some(t) = v.as_str().filter(|t| t.contains(',')) {
            let parts: Vec<&str> = t.split(',').map(str::trim).collect();
            let last = parts.last().copied().unwrap_or("");
            let unit_at = last.find(|c: char| c.is_alphabetic() || c == '%' || c == '/');
            let unit_text = unit_at.map(|i| last[i..].trim()).unwrap_or("");
            if parts.len() != 3 || unit_text.is_empty() {
                self.err(&v.loc, format!("'{name}: {t}' needs 3 values and a unit after the last")).hint =
                    Some(format!("e.g. \"1, 2, 3 {}\"", unit.example));
                return None;
            }
            let mut out = [0.0; 3];
            for (k, p) in parts.iter().enumerate() {
                let p = if k == 2 { p[..unit_at.unwrap_or(p.len())].trim() } else { p };
                let whole = Node { loc: v.loc.clone(), value: Yaml::Str(format!("{p} {unit_text}")) };
                out[k] = self.quantity(&whole, name, unit)?;
            }
            return Some(out);
        }
        self.err(&v.loc, format!("'{name}' needs 3 values, found {}", v.describe())).hint =
            Some(format!("e.g. [1 {u}, 2 {u}, 3 {u}] or \"1, 2, 3 {u}\"", u = unit.example));
        None
    }

    /// Three quantities, one per joint, each in its joint's unit.
    fn per_joint(&mut self, v: &Node, name: &str, units: &[Unit]) -> Option<Vec3> {
        let example = || units.iter().map(|u| format!("1 {}", u.example)).collect::<Vec<_>>().join(", ");
        let Some(items) = v.as_seq().filter(|i| i.len() == 3 && units.len() == 3) else {
            self.err(&v.loc, format!("'{name}' needs 3 values, one per joint")).hint =
                Some(format!("e.g. [{}]", example()));
            return None;
        };
        let xs: Vec<Option<f64>> =
            (0..3).map(|j| self.quantity(&items[j], &format!("{name}, joint {}", j + 1), units[j])).collect();
        Some([xs[0]?, xs[1]?, xs[2]?])
    }

    /// One quantity for all three wrist joints, or three.
    fn triple(&mut self, v: &Node, name: &str, unit: Unit) -> Option<Vec3> {
        if v.as_seq().is_some() { self.vec3(v, name, unit) } else { self.quantity(v, name, unit).map(|x| [x; 3]) }
    }

    fn pose(&mut self, v: &Node, what: &str) -> Option<PoseSpec> {
        let mut p = PoseSpec::default();
        let mut ok = true;
        for (k, val) in self.fields(v, what, &["xyz", "rpy"]) {
            match k.name.as_str() {
                "xyz" => match self.vec3(val, "xyz", MM) {
                    Some(x) => p.xyz_m = x,
                    None => ok = false,
                },
                "rpy" => match self.vec3(val, "rpy", DEG) {
                    Some(x) => p.rpy_rad = x,
                    None => ok = false,
                },
                _ => ok = false,
            }
        }
        ok.then_some(p)
    }

    fn scenario(&mut self, file: &str, doc: &Node) -> Option<ScenarioSpec> {
        if doc.as_map().is_none() {
            self.err(&doc.loc, format!("a scenario file is a mapping, found {}", doc.describe())).hint =
                Some("scenario: my_scenario\npreset: femoral_leg_1".into());
            return None;
        }
        // The preset first: everything else overrides it. A missing or unknown
        // preset is reported, and the rest is still checked against a stand-in.
        let mut failed = false;
        let preset = match doc.get("preset") {
            Some(v) => match self.choice(v, "preset", presets::NAMES) {
                Some(n) => presets::by_name(n),
                None => None,
            },
            None => {
                self.err(&doc.loc, "a scenario needs `preset:`").hint =
                    Some(format!("start from one of: {}", presets::NAMES.join(", ")));
                None
            }
        };
        let mut spec = preset.unwrap_or_else(|| {
            failed = true;
            presets::femoral_leg(1)
        });
        spec.name = Path::new(file).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let mut target = None;
        for (k, v) in self.fields(doc, "scenario file", TOP_KEYS) {
            match k.name.as_str() {
                "scenario" => {
                    if let Some(t) = v.scalar_text().filter(|t| !t.trim().is_empty()) {
                        spec.name = t;
                    } else {
                        self.err(&v.loc, "'scenario' needs a name");
                    }
                }
                "description" => {
                    self.text(v, "description");
                }
                "seed" => match v.value {
                    Yaml::Int(i) if i >= 0 => spec.seed = i as u64,
                    _ => {
                        self.err(&v.loc, format!("'seed' needs a whole number >= 0, found {}", v.describe()));
                    }
                },
                "period" => {
                    if let Some(p) = self.positive(v, "period", S, false) {
                        spec.period_s = p;
                    }
                }
                "devices" => spec.devices = self.devices(v),
                "phantom_pose" => spec.t_base_phantom = self.pose(v, "phantom_pose"),
                "phantom" => self.phantom(v, &mut spec.phantom),
                "arm" => self.arm(v, &mut spec),
                "tool_arm" => self.tool_arm(v, &mut spec),
                "probe" => self.probe(v, &mut spec.probe),
                "contact" => self.contact(v, &mut spec.contact),
                "sensors" => self.sensors(v, &mut spec.sensors),
                "faults" => spec.faults = self.faults(v),
                "motion" => self.motion(v, &mut spec.motion),
                "target" => target = Some(v),
                "patient_shift" => spec.patient_shift = self.patient_shift(v),
                "catheter" => self.catheter(v, &mut spec),
                _ => {}
            }
        }
        // After the phantom: the target may be a vessel this file adds.
        if let Some(v) = target {
            spec.target = self.target(v, &spec.phantom);
        }
        (!failed).then_some(spec)
    }

    /// `target:`, the name of one of the phantom's vessels.
    fn target(&mut self, v: &Node, ph: &PhantomSpec) -> Option<String> {
        let name = self.text(v, "target")?;
        if ph.vessels.iter().any(|x| x.name == name) {
            return Some(name.to_string());
        }
        let names: Vec<&str> = ph.vessels.iter().map(|x| x.name.as_str()).collect();
        let hint = did_you_mean(name, names.iter().copied())
            .map(|s| format!("did you mean '{s}'?"))
            .unwrap_or_else(|| format!("the phantom's vessels: {}", names.join(", ")));
        self.err(&v.loc, format!("unknown target vessel '{name}'")).hint = Some(hint);
        None
    }

    fn device(&mut self, v: &Node, name: &str) -> Option<Device> {
        Some(match self.choice(v, name, DEVICE_NAMES)? {
            "arm" => Device::Arm,
            "probe" => Device::Probe,
            "force" => Device::Force,
            "fsr" => Device::Fsr,
            "imu" => Device::Imu,
            "camera" => Device::Camera,
            "tool_arm" => Device::ToolArm,
            "tool_imu" => Device::ToolImu,
            "esu" => Device::Esu,
            _ => Device::Landmarks,
        })
    }

    fn devices(&mut self, v: &Node) -> Option<Vec<Device>> {
        let Some(items) = v.as_seq() else {
            self.err(&v.loc, format!("`devices:` is a list, found {}", v.describe())).hint =
                Some(format!("e.g. [{}]", DEVICE_NAMES.join(", ")));
            return None;
        };
        let mut out = Vec::new();
        for i in items {
            if let Some(d) = self.device(i, "device") {
                if out.contains(&d) {
                    self.err(&i.loc, format!("device '{}' is listed twice", i.as_str().unwrap_or_default()));
                } else {
                    out.push(d);
                }
            }
        }
        Some(out)
    }

    fn phantom(&mut self, v: &Node, ph: &mut PhantomSpec) {
        let keys =
            &["size", "surface", "attenuation_db_per_cm", "heart_rate", "vessels", "inclusions", "tissue", "bones"];
        let fields = self.fields(v, "phantom", keys);
        // The surface first: vessel and inclusion depths are measured below it.
        if let Some((_, s)) = fields.iter().find(|(k, _)| k.name == "surface")
            && let Some(surface) = self.surface(s)
        {
            ph.surface = surface;
        }
        for (k, val) in fields {
            match k.name.as_str() {
                "size" => {
                    if let Some(s) = self.vec3(val, "size", MM) {
                        if s.iter().all(|x| *x > 0.0) {
                            ph.size_m = s;
                        } else {
                            self.err(&val.loc, "every side of the phantom `size:` must be positive");
                        }
                    }
                }
                "attenuation_db_per_cm" => {
                    if let Some(a) = self.plain(val, "attenuation_db_per_cm") {
                        if a >= 0.0 {
                            ph.attenuation_db_per_cm = a;
                        } else {
                            self.err(&val.loc, "'attenuation_db_per_cm' must be zero or positive");
                        }
                    }
                }
                "heart_rate" => {
                    if let Some(h) = self.positive(val, "heart_rate", HZ, true) {
                        ph.heart_rate_hz = h;
                    }
                }
                "vessels" => self.vessels(val, ph),
                "tissue" => self.tissue(val, &mut ph.tissue),
                "bones" => {
                    if let Some(b) = self.bones(val, ph.surface) {
                        ph.bones = b;
                    }
                }
                "inclusions" => {
                    if let Some(list) = self.inclusions(val, ph.surface) {
                        ph.inclusions = list;
                    }
                }
                _ => {}
            }
        }
    }

    fn surface(&mut self, v: &Node) -> Option<SurfaceSpec> {
        if v.as_str() == Some("plane") {
            return Some(SurfaceSpec::Plane);
        }
        let shapes = &["cylinder", "sphere"];
        let Some(map) = v.as_map().filter(|m| m.len() == 1) else {
            self.err(&v.loc, "`surface:` is `plane`, `{ cylinder: RADIUS }` or `{ sphere: RADIUS }`").hint =
                Some("e.g. surface: { cylinder: 85 mm }".into());
            return None;
        };
        let (k, r) = &map[0];
        if !shapes.contains(&k.name.as_str()) {
            let hint = did_you_mean(&k.name, shapes.iter().copied())
                .map(|s| format!("did you mean '{s}'?"))
                .unwrap_or_else(|| "plane, cylinder or sphere".into());
            self.err(&k.loc, format!("unknown surface '{}'", k.name)).hint = Some(hint);
            return None;
        }
        let radius_m = self.positive(r, &k.name, MM, false)?;
        Some(if k.name == "cylinder" { SurfaceSpec::Cylinder { radius_m } } else { SurfaceSpec::Sphere { radius_m } })
    }

    /// `[x, y, depth]` below `surface` -> phantom-frame point.
    fn point_below(&mut self, v: &Node, name: &str, surface: SurfaceSpec) -> Option<[f64; 3]> {
        let [x, y, d] = self.vec3(v, name, MM)?;
        Some([x, y, surface_z(surface, x, y) - d])
    }

    fn vessels(&mut self, v: &Node, ph: &mut PhantomSpec) {
        let Some(items) = v.as_seq() else {
            self.err(&v.loc, format!("`vessels:` is a list, found {}", v.describe()));
            return;
        };
        let keys = &[
            "name",
            "kind",
            "centerline",
            "radius",
            "radii",
            "wall",
            "peak_velocity",
            "distension",
            "wall_eccentricity",
            "stenosis",
            "remove",
        ];
        for item in items {
            let fields = self.fields(item, "vessels", keys);
            let Some(name) = item.get("name").and_then(|n| self.text(n, "name")) else {
                if item.get("name").is_none() && item.as_map().is_some() {
                    self.err(&item.loc, "a vessel needs `name:`").hint =
                        Some("the name of a preset vessel to change, or a new one".into());
                }
                continue;
            };
            let existing = ph.vessels.iter().position(|x| x.name == name);
            if let Some(r) = item.get("remove")
                && self.boolean(r, "remove") == Some(true)
            {
                match existing {
                    Some(i) => {
                        ph.vessels.remove(i);
                    }
                    None => {
                        let names: Vec<&str> = ph.vessels.iter().map(|x| x.name.as_str()).collect();
                        let hint = did_you_mean(name, names.iter().copied())
                            .map(|s| format!("did you mean '{s}'?"))
                            .unwrap_or_else(|| format!("the phantom's vessels: {}", names.join(", ")));
                        self.err(&r.loc, format!("cannot remove '{name}': the phantom has no such vessel")).hint =
                            Some(hint);
                    }
                }
                continue;
            }
            let mut vs = match existing {
                Some(i) => ph.vessels[i].clone(),
                None => VesselSpec {
                    name: name.to_string(),
                    kind: VesselKind::Artery,
                    points_m: vec![],
                    radii_m: vec![],
                    wall_thickness_m: 0.6e-3,
                    peak_velocity_m_per_s: f64::NAN,
                    distension: 0.0,
                    wall_eccentricity: 0.0,
                    stenoses: vec![],
                },
            };
            let mut ok = true;
            let (mut radius, mut radii) = (None, None);
            for (k, val) in fields {
                match k.name.as_str() {
                    "kind" => match self.choice(val, "vessel kind", &["artery", "vein"]) {
                        Some("vein") => vs.kind = VesselKind::Vein,
                        Some(_) => vs.kind = VesselKind::Artery,
                        None => ok = false,
                    },
                    "centerline" => match val.as_seq() {
                        Some(pts) if pts.len() >= 2 => {
                            let p: Vec<_> = pts.iter().map(|p| self.point_below(p, "centerline", ph.surface)).collect();
                            match p.into_iter().collect::<Option<Vec<_>>>() {
                                Some(p) => vs.points_m = p,
                                None => ok = false,
                            }
                        }
                        _ => {
                            self.err(&val.loc, "`centerline:` is a list of at least 2 points [x, y, depth]").hint =
                                Some("e.g. centerline: [\"0, -50, 15 mm\", \"0, 50, 18 mm\"]".into());
                            ok = false;
                        }
                    },
                    "radius" => {
                        radius = self.positive(val, "radius", MM, false);
                        ok &= radius.is_some();
                    }
                    "radii" => match val.as_seq() {
                        Some(rs) => {
                            let r: Vec<_> = rs.iter().map(|r| self.positive(r, "radii", MM, false)).collect();
                            radii = r.into_iter().collect::<Option<Vec<_>>>().map(|r| (r, val.loc.clone()));
                            ok &= radii.is_some();
                        }
                        None => {
                            self.err(&val.loc, "`radii:` is a list, one radius per centerline point");
                            ok = false;
                        }
                    },
                    "wall" => match self.positive(val, "wall", MM, true) {
                        Some(w) => vs.wall_thickness_m = w,
                        None => ok = false,
                    },
                    "peak_velocity" => match self.positive(val, "peak_velocity", SPEED, true) {
                        Some(p) => vs.peak_velocity_m_per_s = p,
                        None => ok = false,
                    },
                    "wall_eccentricity" => match self.fraction(val, "wall_eccentricity") {
                        Some(e) => vs.wall_eccentricity = e,
                        None => ok = false,
                    },
                    "distension" => match self.fraction(val, "distension") {
                        Some(d) => vs.distension = d,
                        None => ok = false,
                    },
                    "stenosis" => match self.stenoses(val) {
                        Some(s) => vs.stenoses = s,
                        None => ok = false,
                    },
                    _ => {}
                }
            }
            if !ok {
                continue;
            }
            let n = vs.points_m.len();
            if n == 0 {
                self.err(&item.loc, format!("new vessel '{name}' needs `centerline:`")).hint =
                    Some("a list of [x, y, depth] points, depth below the surface".into());
                continue;
            }
            match (radius, radii) {
                (Some(_), Some((_, loc))) => {
                    self.err(&loc, "give `radius:` or `radii:`, not both");
                    continue;
                }
                (Some(r), None) => vs.radii_m = vec![r; n],
                (None, Some((r, loc))) => {
                    if r.len() != n {
                        self.err(&loc, format!("{} radii for {n} centerline points", r.len())).hint =
                            Some("give one radius per point, or `radius:` for all".into());
                        continue;
                    }
                    vs.radii_m = r;
                }
                (None, None) if existing.is_none() => {
                    self.err(&item.loc, format!("new vessel '{name}' needs `radius:` or `radii:`"));
                    continue;
                }
                (None, None) if vs.radii_m.len() != n => {
                    // A new centreline for a preset vessel: keep its mean radius.
                    let mean = vs.radii_m.iter().sum::<f64>() / vs.radii_m.len().max(1) as f64;
                    vs.radii_m = vec![mean; n];
                }
                (None, None) => {}
            }
            if vs.peak_velocity_m_per_s.is_nan() {
                vs.peak_velocity_m_per_s = if vs.kind == VesselKind::Artery { 0.6 } else { 0.15 };
            }
            match existing {
                Some(i) => ph.vessels[i] = vs,
                None => ph.vessels.push(vs),
            }
        }
    }

    fn inclusions(&mut self, v: &Node, surface: SurfaceSpec) -> Option<Vec<InclusionSpec>> {
        let Some(items) = v.as_seq() else {
            self.err(&v.loc, format!("`inclusions:` is a list, found {}", v.describe()));
            return None;
        };
        let keys = &["center", "semi_axes", "diameter", "rpy", "echogenicity"];
        let mut out = Vec::new();
        for item in items {
            let fields = self.fields(item, "inclusions", keys);
            let mut inc = InclusionSpec { pose: PoseSpec::default(), semi_axes_m: [0.0; 3], echogenicity: 0.4 };
            let (mut ok, mut centre, mut size) = (true, false, false);
            for (k, val) in fields {
                match k.name.as_str() {
                    "center" => match self.point_below(val, "center", surface) {
                        Some(p) => (inc.pose.xyz_m, centre) = (p, true),
                        None => ok = false,
                    },
                    "semi_axes" | "diameter" if size => {
                        self.err(&k.loc, "give `semi_axes:` or `diameter:`, not both");
                        ok = false;
                    }
                    "semi_axes" => match self.vec3(val, "semi_axes", MM) {
                        Some(a) if a.iter().all(|x| *x > 0.0) => (inc.semi_axes_m, size) = (a, true),
                        Some(_) => {
                            self.err(&val.loc, "every semi-axis must be positive");
                            ok = false;
                        }
                        None => ok = false,
                    },
                    "diameter" => match self.positive(val, "diameter", MM, false) {
                        Some(d) => (inc.semi_axes_m, size) = ([d / 2.0; 3], true),
                        None => ok = false,
                    },
                    "rpy" => match self.vec3(val, "rpy", DEG) {
                        Some(r) => inc.pose.rpy_rad = r,
                        None => ok = false,
                    },
                    "echogenicity" => match self.plain(val, "echogenicity") {
                        Some(e) if e >= 0.0 => inc.echogenicity = e,
                        Some(_) => {
                            self.err(&val.loc, "'echogenicity' must be zero or positive");
                            ok = false;
                        }
                        None => ok = false,
                    },
                    _ => {}
                }
            }
            if item.as_map().is_some() && (!centre || !size) {
                self.err(&item.loc, "an inclusion needs `center:` and `semi_axes:` or `diameter:`");
                ok = false;
            }
            if ok {
                out.push(inc);
            }
        }
        Some(out)
    }

    fn arm(&mut self, v: &Node, spec: &mut ScenarioSpec) {
        let mut keys = vec!["model", "start", "flange_probe", "probe_mass", "command_timeout"];
        keys.extend_from_slice(WORN_ARM_KEYS);
        let fields = self.fields(v, "arm", &keys);
        // The magnet is mounted beside the probe (seed 000): it stays there,
        // in the probe's frame, through a change of model or of flange_probe.
        let magnet_on_probe = spec.arm.magnet.as_ref().map(|m| {
            let t_probe_magnet = spec.arm.t_flange_probe.to_isometry().inverse() * m.t_flange_magnet;
            (t_probe_magnet, m.moment_a_m2)
        });
        // The model first: it resets the arm's defaults the other keys override.
        if let Some((_, m)) = fields.iter().find(|(k, _)| k.name == "model") {
            let names = ArmModel::ALL.map(ArmModel::name);
            let model =
                self.choice(m, "arm model", &names).and_then(|n| ArmModel::ALL.into_iter().find(|a| a.name() == n));
            if let Some(model) = model.filter(|m| *m != spec.arm.model) {
                spec.arm = ArmSpec::new(model, spec.arm.start_probe_in_phantom);
            }
        }
        let surface = spec.phantom.surface;
        let arm = &mut spec.arm;
        for (k, val) in fields {
            match k.name.as_str() {
                "start" => {
                    if let Some(p) = self.start(val, surface) {
                        arm.start_probe_in_phantom = p;
                    }
                }
                "flange_probe" => {
                    if let Some(p) = self.pose(val, "flange_probe") {
                        arm.t_flange_probe = p;
                    }
                }
                "probe_mass" => {
                    if let Some(m) = self.positive(val, "probe_mass", KG, true) {
                        arm.probe_mass_kg = m;
                    }
                }
                "command_timeout" => {
                    if let Some(t) = self.positive(val, "command_timeout", S, true) {
                        arm.command_timeout_s = t;
                    }
                }
                _ => self.worn_arm_key(&k.name, val, arm),
            }
        }
        if let Some((t_probe_magnet, moment_a_m2)) = magnet_on_probe {
            arm.magnet =
                Some(MagnetSpec { t_flange_magnet: arm.t_flange_probe.to_isometry() * t_probe_magnet, moment_a_m2 });
        }
    }

    /// `tool_arm:` (seed 004's marking rig): the tool arm's imperfections,
    /// with the same keys as the probe arm's.
    fn tool_arm(&mut self, v: &Node, spec: &mut ScenarioSpec) {
        let fields = self.fields(v, "tool_arm", WORN_ARM_KEYS);
        let Some(tool) = spec.tool.as_mut() else {
            self.err(&v.loc, "'tool_arm' needs a rig with a tool arm".to_string()).hint =
                Some("start from a marking preset, e.g. preset: liver_tumor_peak".into());
            return;
        };
        for (k, val) in fields {
            self.worn_arm_key(&k.name, val, &mut tool.arm);
        }
    }

    /// One of [`WORN_ARM_KEYS`]: what wears or bends in an arm.
    fn worn_arm_key(&mut self, key: &str, val: &Node, arm: &mut ArmSpec) {
        match key {
            "backlash" => {
                if let Some(b) = self.triple(val, "backlash", DEG) {
                    arm.backlash_rad = b;
                }
            }
            "compliance" => {
                if let Some(c) = self.triple(val, "compliance", COMPLIANCE) {
                    arm.compliance_rad_per_nm = c;
                }
            }
            "encoder_offset" => {
                if let Some(o) = self.triple(val, "encoder_offset", DEG) {
                    arm.wrist_encoder_offset_rad = o;
                }
            }
            "servo_lag" => {
                if let Some(t) = self.positive(val, "servo_lag", S, true) {
                    arm.servo_lag_s = t;
                }
            }
            "proximal_offset" | "homing_sd" | "proximal_compliance" | "servo_deadband" => {
                // Each joint in its own unit: a position (an angle or a
                // length), or a give (per N m or per N).
                let position = key != "proximal_compliance";
                let units: Vec<Unit> = arm
                    .model
                    .chain()
                    .joints
                    .iter()
                    .take(3)
                    .map(|j| match (j.kind, position) {
                        (JointType::Revolute, true) => DEG,
                        (JointType::Prismatic, true) => MM,
                        (JointType::Revolute, false) => COMPLIANCE,
                        (JointType::Prismatic, false) => LINEAR_COMPLIANCE,
                    })
                    .collect();
                if let Some(x) = self.per_joint(val, key, &units) {
                    match key {
                        "proximal_offset" => arm.proximal_offset = x,
                        "homing_sd" => arm.homing_sd = x,
                        "servo_deadband" => arm.servo_deadband = x,
                        _ => arm.proximal_compliance = x,
                    }
                }
            }
            "grasp_sd" => {
                let Some([t, r]) = val.as_seq().filter(|i| i.len() == 2).map(|i| [&i[0], &i[1]]) else {
                    self.err(&val.loc, "'grasp_sd' needs 2 values: the seat's translation and its rotation").hint =
                        Some("e.g. [1 mm, 1 deg]".into());
                    return;
                };
                if let (Some(t), Some(r)) =
                    (self.quantity(t, "grasp_sd, translation", MM), self.quantity(r, "grasp_sd, rotation", DEG))
                {
                    arm.grasp_sd = [t, r];
                }
            }
            "cable_pull" => {
                if let Some(f) = self.vec3(val, "cable_pull", N) {
                    arm.cable_pull_n = f;
                }
            }
            _ => {}
        }
    }

    /// `{ x, y, above }` (probe pointing down over the surface) or `{ xyz, rpy }`.
    fn start(&mut self, v: &Node, surface: SurfaceSpec) -> Option<PoseSpec> {
        if v.get("xyz").is_some() || v.get("rpy").is_some() {
            return self.pose(v, "start");
        }
        let fields = self.fields(v, "start", &["x", "y", "above", "heading", "tilt", "xyz", "rpy"]);
        let (mut x, mut y, mut above, mut heading, mut tilt) = (None, None, None, Some(0.0), Some(0.0));
        for (k, val) in fields {
            match k.name.as_str() {
                "x" => x = self.quantity(val, "x", MM),
                "y" => y = self.quantity(val, "y", MM),
                "above" => above = self.quantity(val, "above", MM),
                "heading" => heading = self.quantity(val, "heading", DEG),
                "tilt" => tilt = self.quantity(val, "tilt", DEG),
                _ => {}
            }
        }
        if v.as_map().is_some()
            && fields.iter().filter(|(k, _)| ["x", "y", "above"].contains(&k.name.as_str())).count() < 3
        {
            self.err(&v.loc, "`start:` needs x, y and above (or xyz and rpy)").hint =
                Some("e.g. start: { x: 0 mm, y: -100 mm, above: 5 mm }".into());
            return None;
        }
        let (x, y, above, heading, tilt) = (x?, y?, above?, heading?, tilt?);
        Some(PoseSpec::new([x, y, surface_z(surface, x, y) + above], [std::f64::consts::PI, tilt, heading]))
    }

    fn probe(&mut self, v: &Node, p: &mut ProbeSpec) {
        let keys = &[
            "width",
            "depth",
            "spacing",
            "pixels",
            "face_thickness",
            "bmode_rate",
            "doppler_rate",
            "speckle_cell",
            "gain_grey",
            "noise_grey",
            "xplane",
        ];
        let fields = self.fields(v, "probe", keys);
        let mut spacing = None;
        let mut pixels = None;
        for (k, val) in fields {
            match k.name.as_str() {
                "width" => set(&mut p.width_m, self.positive(val, "width", MM, false)),
                "depth" => set(&mut p.depth_m, self.positive(val, "depth", MM, false)),
                "spacing" => spacing = self.positive(val, "spacing", MM, false),
                "pixels" => match val.as_seq() {
                    Some([a, b]) => {
                        let w = self.count_with_unit(a, "pixels", Some(PX), 4096);
                        let h = self.count_with_unit(b, "pixels", Some(PX), 4096);
                        match (w, h) {
                            (Some(w), Some(h)) if w > 0 && h > 0 => pixels = Some((w as u32, h as u32)),
                            (Some(_), Some(_)) => {
                                self.err(&val.loc, "an image needs at least 1 pixel each way");
                            }
                            _ => {}
                        }
                    }
                    _ => {
                        self.err(&val.loc, "`pixels:` is [width, height], e.g. [512 px, 512 px]");
                    }
                },
                "face_thickness" => set(&mut p.face_thickness_m, self.positive(val, "face_thickness", MM, false)),
                "bmode_rate" => set(&mut p.bmode_rate_hz, self.positive(val, "bmode_rate", HZ, false)),
                "doppler_rate" => set(&mut p.doppler_rate_hz, self.positive(val, "doppler_rate", HZ, true)),
                "speckle_cell" => match self.vec3(val, "speckle_cell", MM) {
                    Some(c) if c.iter().all(|x| *x > 0.0) => p.speckle_cell_m = c,
                    Some(_) => {
                        self.err(&val.loc, "every speckle cell side must be positive");
                    }
                    None => {}
                },
                "gain_grey" => set(&mut p.gain_grey, self.plain_non_negative(val, "gain_grey")),
                "noise_grey" => set(&mut p.noise_grey, self.plain_non_negative(val, "noise_grey")),
                "xplane" => set(&mut p.xplane, self.boolean(val, "xplane")),
                _ => {}
            }
        }
        if let Some(s) = spacing {
            let (w, h) = ((p.width_m / s).round(), (p.depth_m / s).round());
            if (1.0..=4096.0).contains(&w) && (1.0..=4096.0).contains(&h) {
                (p.width_px, p.height_px) = (w as u32, h as u32);
            } else if let Some((_, sv)) = fields.iter().find(|(k, _)| k.name == "spacing") {
                self.err(&sv.loc, format!("this spacing gives a {w} x {h} pixel image; 1 to 4096 per side fit"));
            }
        }
        if let Some((w, h)) = pixels {
            (p.width_px, p.height_px) = (w, h);
        }
    }

    fn contact(&mut self, v: &Node, c: &mut ContactSpec) {
        let keys = &["stiffness", "damping", "coupling_gap", "stiffening", "gel_half_life", "friction"];
        for (k, val) in self.fields(v, "contact", keys) {
            match k.name.as_str() {
                "stiffness" => set(&mut c.stiffness_n_per_m, self.positive(val, "stiffness", STIFFNESS, true)),
                "damping" => set(&mut c.damping_n_s_per_m, self.positive(val, "damping", DAMPING, true)),
                "coupling_gap" => set(&mut c.coupling_gap_m, self.positive(val, "coupling_gap", MM, true)),
                "stiffening" => set(&mut c.stiffening_m, self.positive(val, "stiffening", MM, true)),
                "gel_half_life" => set(&mut c.gel_half_life_m, self.positive(val, "gel_half_life", MM, true)),
                "friction" => set(&mut c.friction, self.friction(val)),
                _ => {}
            }
        }
    }

    /// A coefficient of friction: a plain number from 0 to 2 (rubber on
    /// glass reaches about 1; above 2 is a typo, 30 for 0.3).
    fn friction(&mut self, v: &Node) -> Option<f64> {
        let x = self.plain_non_negative(v, "friction")?;
        if x > MAX_FRICTION {
            self.err(&v.loc, format!("'friction' is a coefficient of friction, at most {MAX_FRICTION}, found {x}"))
                .hint = Some("e.g. 0.3 for a probe on a wet elastomer, 0 for none".into());
            return None;
        }
        Some(x)
    }

    /// A plain number in [0, 1] (or a percentage).
    fn fraction(&mut self, v: &Node, name: &str) -> Option<f64> {
        let x = self.plain(v, name)?;
        if (0.0..=1.0).contains(&x) {
            Some(x)
        } else {
            self.err(&v.loc, format!("'{name}' is a fraction from 0 to 1 (or 0 % to 100 %)"));
            None
        }
    }

    /// `stenosis: { at: 120 mm, degree: 65 %, length: 20 mm }`, or a list of them.
    fn stenoses(&mut self, v: &Node) -> Option<Vec<StenosisSpec>> {
        let items: Vec<&Node> = match v.as_seq() {
            Some(list) => list.iter().collect(),
            None => vec![v],
        };
        let mut out = Vec::new();
        let mut ok = true;
        for item in items {
            let mut s = StenosisSpec { at_m: f64::NAN, degree: f64::NAN, length_m: 0.02 };
            for (k, val) in self.fields(item, "stenosis", &["at", "degree", "length"]) {
                match k.name.as_str() {
                    "at" => set(&mut s.at_m, self.positive(val, "at", MM, true)),
                    "degree" => set(&mut s.degree, self.fraction(val, "degree")),
                    "length" => set(&mut s.length_m, self.positive(val, "length", MM, false)),
                    _ => {}
                }
            }
            if s.at_m.is_nan() || s.degree.is_nan() {
                self.err(
                    &item.loc,
                    "a stenosis needs `at:` (along the centreline from its first point) and `degree:`",
                )
                .hint = Some("e.g. stenosis: { at: 120 mm, degree: 65 %, length: 20 mm }".into());
                ok = false;
            }
            out.push(s);
        }
        ok.then_some(out)
    }

    fn tissue(&mut self, v: &Node, t: &mut TissueSpec) {
        let keys = &[
            "skin",
            "fat",
            "fat_variation",
            "fascia",
            "striation",
            "fibre_length",
            "intermuscular",
            "venous_pressure",
            "arterial_pressure",
            "vein_collapse",
        ];
        for (k, val) in self.fields(v, "tissue", keys) {
            match k.name.as_str() {
                "skin" => set(&mut t.skin_m, self.positive(val, "skin", MM, true)),
                "fat" => set(&mut t.fat_m, self.positive(val, "fat", MM, true)),
                "fat_variation" => set(&mut t.fat_variation_m, self.positive(val, "fat_variation", MM, true)),
                "fascia" => set(&mut t.fascia_m, self.positive(val, "fascia", MM, true)),
                "striation" => set(&mut t.striation, self.fraction(val, "striation")),
                "fibre_length" => set(&mut t.fibre_length_m, self.positive(val, "fibre_length", MM, false)),
                "intermuscular" => {
                    if let Some(n) = self.count(val, "intermuscular", MAX_SEPTA as i64) {
                        t.intermuscular = n as u32;
                    }
                }
                "venous_pressure" => {
                    set(&mut t.venous_pressure_pa, self.positive(val, "venous_pressure", PRESSURE, true))
                }
                "arterial_pressure" => {
                    set(&mut t.arterial_pressure_pa, self.positive(val, "arterial_pressure", PRESSURE, false))
                }
                "vein_collapse" => set(&mut t.vein_collapse_pa, self.positive(val, "vein_collapse", PRESSURE, false)),
                _ => {}
            }
        }
    }

    /// `bones:` replaces the preset's: `- { name: femur, centerline: [...], radius: 12 mm }`.
    fn bones(&mut self, v: &Node, surface: SurfaceSpec) -> Option<Vec<BoneSpec>> {
        let Some(items) = v.as_seq() else {
            self.err(&v.loc, format!("`bones:` is a list, found {}", v.describe()));
            return None;
        };
        let mut out = Vec::new();
        for item in items {
            let mut b = BoneSpec { name: String::new(), points_m: vec![], radius_m: f64::NAN };
            for (k, val) in self.fields(item, "bones", &["name", "centerline", "radius"]) {
                match k.name.as_str() {
                    "name" => b.name = self.text(val, "name").unwrap_or_default().to_string(),
                    "centerline" => match val.as_seq() {
                        Some(pts) if pts.len() >= 2 => {
                            let p: Option<Vec<_>> =
                                pts.iter().map(|p| self.point_below(p, "centerline", surface)).collect();
                            b.points_m = p.unwrap_or_default();
                        }
                        _ => {
                            self.err(&val.loc, "`centerline:` is a list of at least 2 points [x, y, depth]");
                        }
                    },
                    "radius" => set(&mut b.radius_m, self.positive(val, "radius", MM, false)),
                    _ => {}
                }
            }
            if b.points_m.len() < 2 || b.radius_m.is_nan() {
                self.err(&item.loc, "a bone needs `centerline:` and `radius:`");
                continue;
            }
            out.push(b);
        }
        Some(out)
    }

    fn motion(&mut self, v: &Node, m: &mut MotionSpec) {
        let keys = &[
            "drift",
            "drift_rotation",
            "drift_period",
            "twitch_every",
            "twitch",
            "twitch_duration",
            "breathing",
            "breathing_rate",
        ];
        for (k, val) in self.fields(v, "motion", keys) {
            match k.name.as_str() {
                "drift" => set(&mut m.drift_m, self.positive(val, "drift", MM, true)),
                "drift_rotation" => set(&mut m.drift_rotation_rad, self.positive(val, "drift_rotation", DEG, true)),
                "drift_period" => set(&mut m.drift_period_s, self.positive(val, "drift_period", S, false)),
                "twitch_every" => set(&mut m.twitch_every_s, self.positive(val, "twitch_every", S, true)),
                "twitch" => set(&mut m.twitch_m, self.positive(val, "twitch", MM, true)),
                "twitch_duration" => set(&mut m.twitch_duration_s, self.positive(val, "twitch_duration", S, false)),
                "breathing" => set(&mut m.breathing_m, self.positive(val, "breathing", MM, true)),
                "breathing_rate" => set(&mut m.breathing_rate_hz, self.positive(val, "breathing_rate", HZ, false)),
                _ => {}
            }
        }
    }

    /// `patient_shift: { translation: [..] mm, rotation: [..] deg }` (roll,
    /// pitch, yaw), with optional `after_contact`, `off_skin` and `duration`.
    fn patient_shift(&mut self, v: &Node) -> Option<PatientShift> {
        let mut sh = PatientShift::new([0.0; 3], [0.0; 3]);
        let keys = &["translation", "rotation", "after_contact", "off_skin", "duration"];
        for (k, val) in self.fields(v, "patient_shift", keys) {
            match k.name.as_str() {
                "translation" => sh.translation_m = self.vec3(val, "translation", MM)?,
                "rotation" => sh.rotation_rad = self.vec3(val, "rotation", DEG)?,
                "after_contact" => set(&mut sh.scanned_s, self.positive(val, "after_contact", S, true)),
                "off_skin" => set(&mut sh.off_skin_s, self.positive(val, "off_skin", S, true)),
                "duration" => set(&mut sh.duration_s, self.positive(val, "duration", S, false)),
                _ => {}
            }
        }
        v.as_map().map(|_| sh)
    }

    /// `catheter:` overrides of the preset's catheter (or seed 000's, in `vessel`).
    fn catheter(&mut self, v: &Node, spec: &mut ScenarioSpec) {
        let keys =
            &["vessel", "insert_at", "static_friction", "kinetic_friction", "sticky_per_100mm", "sticky_friction"];
        let mut c = spec.catheter.clone().unwrap_or_else(|| CatheterSpec::seed000("cca"));
        for (k, val) in self.fields(v, "catheter", keys) {
            match k.name.as_str() {
                "vessel" => {
                    if let Some(t) = self.text(val, "vessel") {
                        if spec.phantom.vessels.iter().any(|ves| ves.name == t) {
                            c.vessel = t.to_string();
                        } else {
                            let names: Vec<&str> = spec.phantom.vessels.iter().map(|v| v.name.as_str()).collect();
                            self.err(&val.loc, format!("no vessel '{t}' in the phantom")).hint =
                                Some(format!("one of: {}", names.join(", ")));
                        }
                    }
                }
                "insert_at" => set(&mut c.insert_at_m, self.positive(val, "insert_at", MM, true)),
                "static_friction" => set(&mut c.static_friction_n, self.positive(val, "static_friction", N, true)),
                "kinetic_friction" => set(&mut c.kinetic_friction_n, self.positive(val, "kinetic_friction", N, true)),
                "sticky_per_100mm" => {
                    set(&mut c.sticky_per_m, self.plain_non_negative(val, "sticky_per_100mm").map(|x| x * 10.0))
                }
                "sticky_friction" => set(&mut c.sticky_friction_n, self.positive(val, "sticky_friction", N, true)),
                _ => {}
            }
        }
        if spec.arm.magnet.is_none() {
            spec.arm.magnet = Some(MagnetSpec::seed000(&spec.arm.t_flange_probe.to_isometry()));
        }
        spec.catheter = Some(c);
    }

    fn sensors(&mut self, v: &Node, s: &mut SensorSpec) {
        let keys = &[
            "force_bias",
            "force_noise",
            "torque_noise",
            "fsr_noise",
            "fsr_drift",
            "fsr_gain",
            "imu_gravity_noise",
            "imu_gyro_noise",
            "imu_tilt_bias",
            "imu_rate",
            "silent_after_periods",
        ];
        for (k, val) in self.fields(v, "sensors", keys) {
            match k.name.as_str() {
                "force_bias" => set(&mut s.force_bias_probe_n, self.vec3(val, "force_bias", N)),
                "force_noise" => set(&mut s.force_noise_n, self.positive(val, "force_noise", N, true)),
                "torque_noise" => set(&mut s.torque_noise_nm, self.positive(val, "torque_noise", NM, true)),
                "fsr_noise" => set(&mut s.fsr_noise_n, self.positive(val, "fsr_noise", N, true)),
                "fsr_drift" => set(&mut s.fsr_drift_n_per_s, self.quantity(val, "fsr_drift", FORCE_RATE)),
                "fsr_gain" => set(&mut s.fsr_gain, self.plain(val, "fsr_gain")),
                "imu_gravity_noise" => {
                    set(&mut s.imu_gravity_noise_mps2, self.positive(val, "imu_gravity_noise", ACCEL, true))
                }
                "imu_gyro_noise" => {
                    set(&mut s.imu_gyro_noise_rad_per_s, self.positive(val, "imu_gyro_noise", ANGULAR_SPEED, true))
                }
                "imu_tilt_bias" => set(&mut s.imu_tilt_bias_rad, self.quantity(val, "imu_tilt_bias", DEG)),
                "imu_rate" => set(&mut s.imu_rate_hz, self.positive(val, "imu_rate", HZ, true)),
                "silent_after_periods" => match self.count(val, "silent_after_periods", 1_000_000) {
                    Some(n) if n > 0 => s.silent_after_periods = n as u32,
                    Some(_) => {
                        self.err(&val.loc, "'silent_after_periods' must be at least 1");
                    }
                    None => {}
                },
                _ => {}
            }
        }
    }

    fn faults(&mut self, v: &Node) -> Vec<FaultSpec> {
        let Some(items) = v.as_seq() else {
            self.err(&v.loc, format!("`faults:` is a list, found {}", v.describe())).hint =
                Some("faults:\n  - at: 5 s\n    force_spike: { force: 25 N, duration: 200 ms }".into());
            return vec![];
        };
        let mut allowed = vec!["at"];
        allowed.extend_from_slice(FAULT_KINDS);
        let mut out = Vec::new();
        for item in items {
            let fields = self.fields(item, "faults", &allowed);
            if item.as_map().is_none() {
                continue;
            }
            let at = match item.get("at") {
                Some(a) => self.positive(a, "at", S, true),
                None => {
                    self.err(&item.loc, "a fault needs `at:` (when it starts)").hint = Some("e.g. at: 5 s".into());
                    None
                }
            };
            let kinds: Vec<&(Key, Node)> =
                fields.iter().filter(|(k, _)| FAULT_KINDS.contains(&k.name.as_str())).collect();
            let kind = match kinds.as_slice() {
                [(k, body)] => self.fault_kind(&k.name, body),
                [] => {
                    if fields.iter().all(|(k, _)| allowed.contains(&k.name.as_str())) {
                        self.err(&item.loc, "a fault needs one kind").hint =
                            Some(format!("one of: {}", FAULT_KINDS.join(", ")));
                    }
                    None
                }
                [_, (k, _), ..] => {
                    self.err(&k.loc, "one fault kind per list entry").hint =
                        Some("give each fault its own `- at: ...` entry".into());
                    None
                }
            };
            if let (Some(at_s), Some(kind)) = (at, kind) {
                out.push(FaultSpec { at_s, kind });
            }
        }
        out
    }

    fn fault_kind(&mut self, kind: &str, body: &Node) -> Option<FaultKind> {
        let keys: &[&str] = match kind {
            "force_spike" | "tool_slip" => &["force", "duration"],
            "drop_frames" => &["periods"],
            "probe_lifted" => &["height", "duration"],
            "catheter_stuck" | "esu_no_contact" => &["duration"],
            "catheter_pulled_back" => &["distance", "duration"],
            _ => &["device", "duration"],
        };
        let fields = self.fields(body, kind, keys);
        body.as_map()?;
        let mut missing = false;
        let mut need = |cx: &mut Cx, key: &str| -> Option<&Node> {
            let n = fields.iter().find(|(k, _)| k.name == key).map(|(_, v)| v);
            if n.is_none() {
                missing = true;
                cx.err(&body.loc, format!("`{kind}:` needs `{key}:`")).hint =
                    Some(format!("its keys: {}", keys.join(", ")));
            }
            n
        };
        let out = match kind {
            "force_spike" => {
                let f = need(self, "force").and_then(|v| self.quantity(v, "force", N));
                let d = need(self, "duration").and_then(|v| self.positive(v, "duration", S, true));
                FaultKind::ForceSpike { force_n: f?, duration_s: d? }
            }
            "tool_slip" => {
                let f = need(self, "force").and_then(|v| self.positive(v, "force", N, false));
                let d = need(self, "duration").and_then(|v| self.positive(v, "duration", S, false));
                FaultKind::ToolSlip { force_n: f?, duration_s: d? }
            }
            "drop_frames" => {
                let p = need(self, "periods").and_then(|v| {
                    self.count_with_unit(v, "periods", Some(Unit { dim: Dim::FRAMES, example: "frames" }), 1_000_000)
                });
                FaultKind::DropFrames { periods: p? as u32 }
            }
            "probe_lifted" => {
                let h = need(self, "height").and_then(|v| self.positive(v, "height", MM, true));
                let d = need(self, "duration").and_then(|v| self.positive(v, "duration", S, true));
                FaultKind::ProbeLifted { height_m: h?, duration_s: d? }
            }
            "catheter_stuck" => {
                let d = need(self, "duration").and_then(|v| {
                    if v.as_str() == Some("forever") {
                        Some(f64::INFINITY)
                    } else {
                        self.positive(v, "duration", S, true)
                    }
                });
                FaultKind::CatheterStuck { duration_s: d? }
            }
            "esu_no_contact" => {
                let d = need(self, "duration").and_then(|v| {
                    if v.as_str() == Some("forever") {
                        Some(f64::INFINITY)
                    } else {
                        self.positive(v, "duration", S, true)
                    }
                });
                FaultKind::EsuNoContact { duration_s: d? }
            }
            "catheter_pulled_back" => {
                let x = need(self, "distance").and_then(|v| self.positive(v, "distance", MM, true));
                let d = need(self, "duration").and_then(|v| self.positive(v, "duration", S, false));
                FaultKind::CatheterPulledBack { distance_m: x?, duration_s: d? }
            }
            _ => {
                let dev = need(self, "device").and_then(|v| self.device(v, "device"));
                let d = need(self, "duration").and_then(|v| {
                    if kind == "silent" && v.as_str() == Some("forever") {
                        Some(f64::INFINITY)
                    } else {
                        self.positive(v, "duration", S, true)
                    }
                });
                if kind == "nan" {
                    FaultKind::NanReading { device: dev?, duration_s: d? }
                } else {
                    FaultKind::Silent { device: dev?, duration_s: d? }
                }
            }
        };
        (!missing).then_some(out)
    }
}

/// Assign when the value checked out.
fn set<T>(slot: &mut T, v: Option<T>) {
    if let Some(v) = v {
        *slot = v;
    }
}
