//! Population files: distributions of the femoral scan's scenario factors,
//! and the patients sampled from them.
//!
//! A population file is YAML read with the engine's spanned reader, unit
//! parser and diagnostics (as scenario files are), so every problem is
//! reported at its `file:line:col` in one pass. A factor is a constant
//! (`12 mm`, `doppler`), `{ uniform: [lo, hi] }`, `{ log_uniform: [lo, hi] }`
//! or `{ choice: { a: weight, b: weight } }` (also `choice: [a, b]`, equal
//! weights); a rate is a fraction (`15 %`). See
//! `scenarios/populations/femoral.yaml` for every key.
//!
//! Sampling: patient `i` of a campaign with seed `S` draws each factor from
//! its own generator, seeded by (S, i, the factor's name). So a patient does
//! not depend on which other patients a shard runs, nor on the other
//! factors, and adding a factor to a population leaves the others' draws as
//! they were.

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::sync::Arc;

use serde_json::{Map, Value as Json, json};
use sonotree_drivers::sim::presets;
use sonotree_drivers::sim::rng::{hash3, splitmix64};
use sonotree_engine::diag::{Diagnostic, Diagnostics, Loc, did_you_mean};
use sonotree_engine::units::{Dim, parse_quantity};
use sonotree_engine::yaml::{self, Node, Yaml};

/// How a factor's numbers are read and written: dimension, the unit the
/// scenario file and campaign.json use, and its size in SI.
#[derive(Debug, Clone, Copy)]
struct Unit {
    dim: Dim,
    unit: &'static str,
    scale: f64,
}

const MM: Unit = Unit { dim: Dim::LENGTH, unit: "mm", scale: 1e-3 };
const S: Unit = Unit { dim: Dim::TIME, unit: "s", scale: 1.0 };
const MS: Unit = Unit { dim: Dim::TIME, unit: "ms", scale: 1e-3 };
const N: Unit = Unit { dim: Dim::FORCE, unit: "N", scale: 1.0 };
const HZ: Unit = Unit { dim: Dim::FREQUENCY, unit: "Hz", scale: 1.0 };
const MM_S: Unit = Unit { dim: Dim::SPEED, unit: "mm/s", scale: 1e-3 };
const N_M: Unit = Unit { dim: Dim::STIFFNESS, unit: "N/m", scale: 1.0 };
const PLAIN: Unit = Unit { dim: Dim::NONE, unit: "", scale: 1.0 };

/// What a key of the file holds.
#[derive(Debug, Clone, Copy)]
enum Kind {
    /// A number with this unit (negative allowed when `signed`).
    Num { unit: Unit, signed: bool },
    /// A fraction 0..=1, constant.
    Rate,
    /// One of these words.
    Word(&'static [&'static str]),
}

const fn num(unit: Unit) -> Kind {
    Kind::Num { unit, signed: false }
}

const PATHS: &[&str] = &["gentle", "s_shaped", "tortuous"];
const SKINS: &[&str] = &["cylinder", "plane"];
const DEVICES: &[&str] = &["arm", "probe", "force"];

/// The patient factors under `factors:`, in draw order; with their documentation.
const FACTORS: &[(&str, Kind)] = &[
    ("preset", Kind::Word(presets::NAMES)),
    ("tracker", Kind::Word(&[])),
    ("artery_depth", num(MM)),
    ("depth_change", Kind::Num { unit: MM, signed: true }),
    ("artery_radius", num(MM)),
    ("path", Kind::Word(PATHS)),
    ("sway", num(MM)),
    ("sway_phase", Kind::Num { unit: PLAIN, signed: true }),
    ("profunda", Kind::Rate),
    ("skin", Kind::Word(SKINS)),
    ("thigh_radius", num(MM)),
    ("fat", num(MM)),
    ("stiffness", num(N_M)),
    ("noise_grey", num(PLAIN)),
    ("attenuation_db_per_cm", num(PLAIN)),
    ("peak_velocity", num(MM_S)),
    ("heart_rate", num(HZ)),
    ("drift", num(MM)),
    ("twitch_rate", Kind::Rate),
    ("twitch", num(MM)),
    ("twitch_every", num(S)),
];

/// The factors that are rates of a yes/no draw.
const RATES: &[&str] = &["profunda", "twitch_rate"];

/// `stenosis:` and `occlusion:`.
const LESION: &[(&str, Kind)] = &[("rate", Kind::Rate), ("degree", num(PLAIN)), ("at", num(MM)), ("length", num(MM))];

const FAULT_KINDS: &[&str] = &["force_spike", "drop_frames", "nan", "silent", "probe_lifted"];

const FORCE_SPIKE: &[(&str, Kind)] = &[("weight", num(PLAIN)), ("force", num(N)), ("duration", num(MS))];
const DROP_FRAMES: &[(&str, Kind)] = &[("weight", num(PLAIN)), ("periods", num(PLAIN))];
const PROBE_LIFTED: &[(&str, Kind)] = &[("weight", num(PLAIN)), ("height", num(MM)), ("duration", num(S))];
const NAN: &[(&str, Kind)] = &[("weight", num(PLAIN)), ("device", Kind::Word(DEVICES)), ("duration", num(MS))];
const SILENT: &[(&str, Kind)] =
    &[("weight", num(PLAIN)), ("device", Kind::Word(DEVICES)), ("forever", Kind::Rate), ("duration", num(S))];

/// The keys of each fault kind under `faults: kinds:`.
fn fault_keys(kind: &str) -> &'static [(&'static str, Kind)] {
    match kind {
        "force_spike" => FORCE_SPIKE,
        "drop_frames" => DROP_FRAMES,
        "probe_lifted" => PROBE_LIFTED,
        "nan" => NAN,
        _ => SILENT,
    }
}

/// A distribution of one factor.
#[derive(Debug, Clone, PartialEq)]
pub enum Dist {
    Const(f64),
    Uniform(f64, f64),
    LogUniform(f64, f64),
    Words(Vec<(String, f64)>),
}

/// A factor as the file gives it: its distribution and how it is written.
#[derive(Debug, Clone)]
struct Factor {
    dist: Dist,
    unit: Unit,
}

type Group = BTreeMap<String, Factor>;

/// A population, checked.
#[derive(Debug, Clone)]
pub struct Population {
    pub name: String,
    factors: Group,
    stenosis: Option<Group>,
    occlusion: Option<Group>,
    fault_rate: f64,
    fault_at: Option<Factor>,
    fault_kinds: Vec<(String, Group)>,
}

/// One sampled value: a number in its unit (mm, s, ...; "" for a plain one), or a word.
#[derive(Debug, Clone, PartialEq)]
enum Sample {
    Num(f64, &'static str),
    Word(String),
}

/// One patient's draws, recorded as they are made.
struct Drawn<'a> {
    pop: &'a Population,
    seed: u64,
    index: u64,
    factors: Map<String, Json>,
}

impl Drawn<'_> {
    /// A number factor (recorded as `name_unit`), or `default` when the population leaves it out.
    fn num(&mut self, key: &str, default: f64) -> f64 {
        match self.pop.get(&self.pop.factors, key, self.seed, self.index, "") {
            // A rate is the population's, not the patient's: the draw it decides is recorded.
            Some(Sample::Num(x, _))
                if matches!(self.pop.factors.get(key).map(|f| &f.dist), Some(Dist::Const(_)))
                    && RATES.contains(&key) =>
            {
                x
            }
            Some(Sample::Num(x, unit)) => {
                let name =
                    if unit.is_empty() { key.to_string() } else { format!("{key}_{}", unit.replace('/', "_per_")) };
                self.factors.insert(name, json!(x));
                x
            }
            _ => default,
        }
    }

    fn word(&mut self, key: &str, default: &str) -> String {
        match self.pop.get(&self.pop.factors, key, self.seed, self.index, "") {
            Some(Sample::Word(w)) => {
                self.factors.insert(key.to_string(), json!(w));
                w
            }
            _ => default.to_string(),
        }
    }

    /// Yes with probability `rate`, from a draw of its own; recorded.
    fn chance(&mut self, key: &str, rate: f64) -> bool {
        let hit = Draw::new(self.seed, self.index, key).unit() < rate;
        self.factors.insert(key.to_string(), json!(hit));
        hit
    }
}

/// A fault a patient gets.
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    pub kind: String,
    pub at_s: f64,
    /// `None`: forever (a silent device that never comes back).
    pub duration_s: Option<f64>,
    pub device: Option<String>,
    /// Its entry under the scenario's `faults:`.
    pub(super) yaml: String,
}

/// One patient: the factors drawn, the scenario file they make, and what a
/// sonographer could scan.
#[derive(Debug, Clone)]
pub struct Patient {
    pub index: u64,
    /// The simulator seed of the run.
    pub seed: u64,
    /// Factor name (with its unit, e.g. `artery_depth_mm`) -> value.
    pub factors: Map<String, Json>,
    pub tracker: Option<String>,
    pub fault: Option<Fault>,
    /// Why a sonographer could not scan this leg (empty: scannable).
    pub unscannable: Vec<String>,
    pub scenario_yaml: String,
}

/// A generator of one factor of one patient.
struct Draw(u64);

impl Draw {
    fn new(seed: u64, index: u64, key: &str) -> Draw {
        // FNV-1a of the key, mixed with the seed and the index.
        let h = key.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
        // Mixed through the simulator's lattice hash, so that neighbouring
        // indices and seeds start far apart (a splitmix stream steps by a
        // constant: seeds that differ by multiples of it would share draws).
        Draw(hash3(index as i64, h as i64, 0x5eed, seed))
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (splitmix64(&mut self.0) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The run seed of patient `index`.
pub fn run_seed(seed: u64, index: u64) -> u64 {
    let mut d = Draw::new(seed, index, "run seed");
    splitmix64(&mut d.0) >> 1
}

/// Three decimals: what the scenario files and campaign.json hold, so the
/// file is exactly the patient recorded.
fn round3(x: f64) -> f64 {
    (x * 1e3).round() / 1e3
}

impl Factor {
    /// A number in the factor's unit (mm, s, ...), rounded; a word's weight-drawn choice.
    fn draw(&self, d: &mut Draw) -> Sample {
        let x = match &self.dist {
            Dist::Const(x) => *x,
            Dist::Uniform(lo, hi) => lo + (hi - lo) * d.unit(),
            Dist::LogUniform(lo, hi) => (lo.ln() + (hi.ln() - lo.ln()) * d.unit()).exp(),
            Dist::Words(ws) => {
                let total: f64 = ws.iter().map(|w| w.1).sum();
                let mut r = d.unit() * total;
                for (w, weight) in ws {
                    if r < *weight {
                        return Sample::Word(w.clone());
                    }
                    r -= weight;
                }
                // Rounding left r at the total: the last word.
                return Sample::Word(ws.last().map(|w| w.0.clone()).unwrap_or_default());
            }
        };
        Sample::Num(round3(x / self.unit.scale), self.unit.unit)
    }
}

impl Population {
    fn get(&self, group: &Group, key: &str, seed: u64, index: u64, prefix: &str) -> Option<Sample> {
        let f = group.get(key)?;
        Some(f.draw(&mut Draw::new(seed, index, &format!("{prefix}{key}"))))
    }

    /// Patient `index` of the campaign with seed `seed`; `scan_length_mm`
    /// is the procedure's, to tell which lesions lie on the scanned part.
    pub fn patient(&self, seed: u64, index: u64, scan_length_mm: f64) -> Patient {
        let mut d = Drawn { pop: self, seed, index, factors: Map::new() };
        let depth = d.num("artery_depth", 20.0);
        let change = d.num("depth_change", 4.0);
        let radius = d.num("artery_radius", 3.4);
        let sway = d.num("sway", 6.0);
        let phase = d.num("sway_phase", 1.0);
        let thigh = d.num("thigh_radius", 90.0);
        let fat = d.num("fat", 6.0);
        let stiffness = d.num("stiffness", 1000.0);
        let noise = d.num("noise_grey", 6.0);
        let attenuation = d.num("attenuation_db_per_cm", 0.6);
        let velocity = d.num("peak_velocity", 700.0);
        let heart = d.num("heart_rate", 1.0);
        let drift = d.num("drift", 1.0);
        let twitch_rate = d.num("twitch_rate", 0.0);
        let twitch = d.num("twitch", 2.0);
        let twitch_every = d.num("twitch_every", 15.0);
        let profunda_rate = d.num("profunda", 1.0);
        let preset = d.word("preset", "femoral_leg_1");
        let path = d.word("path", "gentle");
        let skin = d.word("skin", "cylinder");
        let tracker = self.factors.contains_key("tracker").then(|| d.word("tracker", "doppler"));
        let profunda = d.chance("has_profunda", profunda_rate);
        let twitches = d.chance("twitches", twitch_rate);
        let mut lesions = Vec::new();
        for (name, group) in [("stenosis", &self.stenosis), ("occlusion", &self.occlusion)] {
            let Some(g) = group else { continue };
            let rate = match self.get(g, "rate", seed, index, name) {
                Some(Sample::Num(r, _)) => r,
                _ => 0.0,
            };
            if !d.chance(&format!("has_{name}"), rate) {
                continue;
            }
            let mut lesion = [0.0, 0.0, 20.0];
            for (k, key) in ["degree", "at", "length"].iter().enumerate() {
                if let Some(Sample::Num(x, unit)) = self.get(g, key, seed, index, &format!("{name}.")) {
                    lesion[k] = x;
                    let key = if unit.is_empty() { format!("{name}_{key}") } else { format!("{name}_{key}_{unit}") };
                    d.factors.insert(key, json!(x));
                }
            }
            lesions.push(lesion);
        }
        let mut factors = d.factors;
        let fault = self.fault(seed, index, &mut factors);
        let run = run_seed(seed, index);
        let geometry = Geometry {
            depth,
            change,
            radius,
            sway,
            phase,
            periods: match path.as_str() {
                "s_shaped" => 1.0,
                "tortuous" => 2.0,
                _ => 0.6,
            },
        };
        // What a sonographer needs: the artery in the image over the scan
        // (depth and lumen within the 50 mm image, 5 mm kept for the probe's
        // indentation) and a lumen not occluded where the scan goes.
        let mut unscannable = Vec::new();
        let scan = (START_ALONG_MM, START_ALONG_MM + scan_length_mm);
        let deepest = (0..=STEPS)
            .map(|k| k as f64 / STEPS as f64)
            .filter(|f| (scan.0..=scan.1).contains(&(f * LEG_MM)))
            .map(|f| depth + change * f)
            .fold(depth, f64::max);
        if deepest + radius > IMAGE_DEPTH_MM - 5.0 {
            unscannable.push(format!("artery {deepest:.1} mm deep, below the image"));
        }
        for [degree, at, length] in &lesions {
            let on_scan = at + length / 2.0 >= scan.0 && at - length / 2.0 <= scan.1;
            if *degree >= 0.9 && on_scan {
                unscannable.push(format!("occluded ({:.0} %) at {at:.0} mm", degree * 100.0));
            }
        }
        factors.insert("scannable".into(), json!(unscannable.is_empty()));
        let yaml = scenario_yaml(&ScenarioParts {
            index,
            seed: run,
            preset: &preset,
            geometry,
            profunda,
            skin: &skin,
            thigh,
            fat,
            stiffness,
            noise,
            attenuation,
            velocity,
            heart,
            drift,
            twitch: twitches.then_some((twitch, twitch_every)),
            lesions: &lesions,
            fault: fault.as_ref(),
        });
        Patient { index, seed: run, factors, tracker, fault, unscannable, scenario_yaml: yaml }
    }

    /// Whether patient `index` gets a fault, and which.
    fn fault(&self, seed: u64, index: u64, factors: &mut Map<String, Json>) -> Option<Fault> {
        let hit = Draw::new(seed, index, "faults.rate").unit() < self.fault_rate;
        if !hit || self.fault_kinds.is_empty() {
            factors.insert("fault".into(), Json::Null);
            return None;
        }
        let weight = |g: &Group| match g.get("weight").map(|f| &f.dist) {
            Some(Dist::Const(w)) => *w,
            _ => 1.0,
        };
        let total: f64 = self.fault_kinds.iter().map(|(_, g)| weight(g)).sum();
        let mut r = Draw::new(seed, index, "faults.kind").unit() * total;
        let (kind, g) = self
            .fault_kinds
            .iter()
            .find(|(_, g)| {
                let w = weight(g);
                let pick = r < w;
                r -= w;
                pick
            })
            .or(self.fault_kinds.last())?;
        let at_s = match self.fault_at.as_ref().map(|f| f.draw(&mut Draw::new(seed, index, "faults.at"))) {
            Some(Sample::Num(x, _)) => x,
            _ => 10.0,
        };
        let pre = format!("faults.{kind}.");
        let num = |k: &str| match self.get(g, k, seed, index, &pre) {
            Some(Sample::Num(x, _)) => Some(x),
            _ => None,
        };
        let device = match self.get(g, "device", seed, index, &pre) {
            Some(Sample::Word(w)) => Some(w),
            _ => None,
        };
        let duration_s = match kind.as_str() {
            "force_spike" | "nan" => Some(num("duration").unwrap_or(200.0) / 1e3),
            // B-mode periods at the femoral probe's 25 Hz.
            "drop_frames" => Some(num("periods").unwrap_or(25.0).round().max(1.0) / 25.0),
            "silent" => {
                let forever = num("forever").unwrap_or(0.0);
                if Draw::new(seed, index, "faults.silent.is_forever").unit() < forever {
                    None
                } else {
                    Some(num("duration").unwrap_or(1.0))
                }
            }
            _ => Some(num("duration").unwrap_or(1.0)),
        };
        let device = match kind.as_str() {
            "nan" | "silent" => Some(device.unwrap_or_else(|| "force".into())),
            _ => None,
        };
        let mut f = Map::new();
        f.insert("kind".into(), json!(kind));
        f.insert("at_s".into(), json!(at_s));
        let dur = duration_s.map_or("forever".to_string(), |d| format!("{} s", round3(d)));
        let dev = device.as_deref().unwrap_or("force");
        let body = match kind.as_str() {
            "force_spike" => {
                let force = num("force").unwrap_or(25.0);
                f.insert("force_n".into(), json!(force));
                format!("force_spike: {{ force: {force} N, duration: {dur} }}")
            }
            "drop_frames" => {
                let periods = num("periods").unwrap_or(25.0).round().max(1.0);
                f.insert("periods".into(), json!(periods));
                format!("drop_frames: {{ periods: {periods} }}")
            }
            "probe_lifted" => {
                let height = num("height").unwrap_or(10.0);
                f.insert("height_mm".into(), json!(height));
                format!("probe_lifted: {{ height: {height} mm, duration: {dur} }}")
            }
            k => format!("{k}: {{ device: {dev}, duration: {dur} }}"),
        };
        if kind != "drop_frames" {
            f.insert("duration_s".into(), json!(duration_s.map(round3)));
        }
        if let Some(d) = &device {
            f.insert("device".into(), json!(d));
        }
        factors.insert("fault".into(), Json::Object(f));
        Some(Fault {
            kind: kind.clone(),
            at_s,
            duration_s,
            device,
            yaml: format!("faults:\n  - at: {at_s} s\n    {body}\n"),
        })
    }
}

/// Where the scan starts along the artery, mm from its groin end: the
/// probe starts over its third centreline point, as the presets do.
const START_ALONG_MM: f64 = 10.0;
/// The leg's length, mm (the presets' 22 cm).
const LEG_MM: f64 = 220.0;
const STEPS: usize = 44;
/// The femoral probe's image depth, mm.
const IMAGE_DEPTH_MM: f64 = 50.0;

/// The artery's course, mm.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    depth: f64,
    change: f64,
    radius: f64,
    sway: f64,
    phase: f64,
    periods: f64,
}

impl Geometry {
    /// Centreline points (x, y, depth) and radii, groin first, as the presets build them.
    fn artery(&self) -> (Vec<[f64; 3]>, Vec<f64>) {
        (0..=STEPS)
            .map(|k| {
                let f = k as f64 / STEPS as f64;
                let y = LEG_MM / 2.0 - LEG_MM * f;
                let x = self.sway * ((2.0 * PI * self.periods * f + self.phase).sin() - self.phase.sin());
                ([x, y, self.depth + self.change * f], self.radius * (1.0 - 0.12 * f))
            })
            .unzip()
    }
}

struct ScenarioParts<'a> {
    index: u64,
    seed: u64,
    preset: &'a str,
    geometry: Geometry,
    profunda: bool,
    skin: &'a str,
    thigh: f64,
    fat: f64,
    stiffness: f64,
    noise: f64,
    attenuation: f64,
    velocity: f64,
    heart: f64,
    drift: f64,
    twitch: Option<(f64, f64)>,
    /// [degree, at mm, length mm].
    lesions: &'a [[f64; 3]],
    fault: Option<&'a Fault>,
}

fn pt(p: [f64; 3]) -> String {
    format!("\"{:.2}, {:.2}, {:.2} mm\"", p[0], p[1], p[2])
}

/// The patient as a scenario file: the preset's leg (tissue, arm, probe)
/// with this patient's artery, vein, profunda, femur, skin, tissue, flow,
/// imaging, motion and fault.
fn scenario_yaml(p: &ScenarioParts) -> String {
    let g = p.geometry;
    let (art, radii) = g.artery();
    let mut y = String::new();
    // Writing to a String cannot fail: the results of writeln! are ignored.
    let _ = writeln!(y, "# Patient {} of a campaign: written by `sonotree campaign`.", p.index);
    let _ = writeln!(y, "scenario: patient_{:05}", p.index);
    let _ = writeln!(y, "preset: {}", p.preset);
    let _ = writeln!(y, "seed: {}", p.seed);
    let _ = writeln!(y, "target: femoral_artery");
    let _ = writeln!(y, "arm:\n  start: {{ x: {:.2} mm, y: {:.2} mm, above: 5 mm }}", art[2][0], art[2][1]);
    let _ = writeln!(y, "phantom:");
    match p.skin {
        "plane" => {
            let _ = writeln!(y, "  surface: plane");
        }
        _ => {
            let _ = writeln!(y, "  surface: {{ cylinder: {} mm }}", p.thigh);
        }
    }
    let _ = writeln!(y, "  attenuation_db_per_cm: {}", p.attenuation);
    let _ = writeln!(y, "  heart_rate: {} Hz", p.heart);
    let _ = writeln!(y, "  tissue: {{ fat: {} mm }}", p.fat);
    // The femur lateral and below the deepest point of the artery.
    let femur_depth = g.depth.max(g.depth + g.change) + 26.0;
    let _ = writeln!(
        y,
        "  bones:\n    - {{ name: femur, centerline: [{}, {}], radius: 12 mm }}",
        pt([24.0, LEG_MM / 2.0 + 10.0, femur_depth]),
        pt([24.0, -LEG_MM / 2.0 - 10.0, femur_depth])
    );
    let _ = writeln!(y, "  vessels:\n    - name: femoral_artery");
    let _ = writeln!(y, "      centerline: [{}]", art.iter().map(|p| pt(*p)).collect::<Vec<_>>().join(", "));
    let _ = writeln!(y, "      radii: [{}]", radii.iter().map(|r| format!("{r:.3} mm")).collect::<Vec<_>>().join(", "));
    let _ = writeln!(y, "      peak_velocity: {} mm/s", p.velocity);
    if !p.lesions.is_empty() {
        let _ = writeln!(y, "      stenosis:");
        for [degree, at, length] in p.lesions {
            let _ = writeln!(y, "        - {{ at: {at} mm, degree: {degree}, length: {length} mm }}");
        }
    }
    // The vein: medial to the artery at the groin, behind it further down (as the presets).
    let rv = 1.3 * g.radius;
    let gap = g.radius + rv + 1.5;
    let mut vein: Vec<[f64; 3]> = art
        .iter()
        .enumerate()
        .map(|(k, a)| {
            let f = k as f64 / STEPS as f64;
            let behind = (f / 0.6).min(1.0);
            [a[0] + gap * (1.0 - behind) + behind, a[1], a[2] + 3.0 * (1.0 - behind) + (gap + 0.5) * behind]
        })
        .collect();
    vein.reverse();
    let _ = writeln!(y, "    - name: femoral_vein");
    let _ = writeln!(y, "      centerline: [{}]", vein.iter().map(|p| pt(*p)).collect::<Vec<_>>().join(", "));
    let _ = writeln!(y, "      radius: {rv:.3} mm");
    if p.profunda {
        // Off the artery just above the start, diving posterolaterally.
        let b = art[1];
        let pts: Vec<String> = (0..=8)
            .map(|k| {
                let s = 10.0 * k as f64;
                let diverge = s.min(50.0);
                pt([b[0] + 0.25 * diverge + 0.05 * s, b[1] - s, b[2] + 0.45 * diverge + 0.05 * s])
            })
            .collect();
        let _ = writeln!(y, "    - name: profunda_femoris\n      centerline: [{}]", pts.join(", "));
        let _ = writeln!(y, "      radius: {:.3} mm", 0.8 * g.radius);
    } else {
        let _ = writeln!(y, "    - {{ name: profunda_femoris, remove: true }}");
    }
    let _ = writeln!(y, "contact: {{ stiffness: {} N/m }}", p.stiffness);
    let _ = writeln!(y, "probe: {{ noise_grey: {} }}", p.noise);
    match p.twitch {
        Some((size, every)) => {
            let _ = writeln!(y, "motion: {{ drift: {} mm, twitch: {size} mm, twitch_every: {every} s }}", p.drift);
        }
        None => {
            let _ = writeln!(y, "motion: {{ drift: {} mm }}", p.drift);
        }
    }
    if let Some(f) = p.fault {
        y += &f.yaml;
    }
    y
}

// ---------------------------------------------------------------- parsing

/// Read and check a population file.
pub fn load(path: &std::path::Path) -> Result<(Population, String), Diagnostics> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| {
        Diagnostics(vec![Diagnostic::new(
            &Loc { file: name.as_str().into(), line: 0, col: 0 },
            format!("cannot read population file: {e}"),
        )])
    })?;
    parse(&name, &text).map(|p| (p, text))
}

/// Check a population given as text; `file` names it in diagnostics.
pub fn parse(file: &str, text: &str) -> Result<Population, Diagnostics> {
    let fname: Arc<str> = file.into();
    let doc = yaml::parse(&fname, text).map_err(|d| Diagnostics(vec![d]))?;
    let mut cx = Cx::default();
    let pop = cx.population(file, &doc);
    match pop {
        Some(p) if cx.diags.is_empty() => Ok(p),
        _ => Err(cx.diags.sorted()),
    }
}

#[derive(Default)]
struct Cx {
    diags: Diagnostics,
}

const TOP: &[&str] = &["population", "description", "factors", "stenosis", "occlusion", "faults"];

impl Cx {
    fn err(&mut self, loc: &Loc, msg: impl Into<String>) -> &mut Diagnostic {
        self.diags.error(loc, msg)
    }

    fn map<'a>(&mut self, node: &'a Node, what: &str, allowed: &[&str]) -> &'a [(yaml::Key, Node)] {
        node.fields(what, allowed, &mut self.diags)
    }

    fn population(&mut self, file: &str, doc: &Node) -> Option<Population> {
        if doc.as_map().is_none() {
            self.err(&doc.loc, format!("a population file is a mapping, found {}", doc.describe())).hint =
                Some("population: femoral\nfactors:\n  artery_depth: { uniform: [12 mm, 36 mm] }".into());
            return None;
        }
        let mut pop = Population {
            name: std::path::Path::new(file).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
            factors: Group::new(),
            stenosis: None,
            occlusion: None,
            fault_rate: 0.0,
            fault_at: None,
            fault_kinds: vec![],
        };
        for (k, v) in self.map(doc, "population file", TOP) {
            match k.name.as_str() {
                "population" => match v.as_str() {
                    Some(s) => pop.name = s.to_string(),
                    None => {
                        self.err(&v.loc, "'population' needs a name");
                    }
                },
                "description" => {}
                "factors" => pop.factors = self.group(v, "factors", FACTORS),
                "stenosis" => pop.stenosis = Some(self.group(v, "stenosis", LESION)),
                "occlusion" => pop.occlusion = Some(self.group(v, "occlusion", LESION)),
                "faults" => self.faults(v, &mut pop),
                _ => {}
            }
        }
        for (name, g) in [("stenosis", &pop.stenosis), ("occlusion", &pop.occlusion)] {
            if let Some(Factor { dist, .. }) = g.as_ref().and_then(|g| g.get("degree"))
                && !dist_within(dist, 0.0, 1.0)
            {
                let loc = doc.get(name).and_then(|n| n.get("degree")).map(|n| n.loc.clone()).unwrap_or(doc.loc.clone());
                self.err(&loc, format!("a {name} degree is a fraction from 0 to 1 (or 0 % to 100 %)"));
            }
        }
        Some(pop)
    }

    fn faults(&mut self, v: &Node, pop: &mut Population) {
        for (k, val) in self.map(v, "faults", &["rate", "at", "kinds"]) {
            match k.name.as_str() {
                "rate" => {
                    if let Some(r) = self.rate(val, "rate") {
                        pop.fault_rate = r;
                    }
                }
                "at" => pop.fault_at = self.factor(val, "at", num(S)),
                "kinds" => {
                    for (kk, body) in self.map(val, "kinds", FAULT_KINDS) {
                        if FAULT_KINDS.contains(&kk.name.as_str()) {
                            let g = self.group(body, &kk.name, fault_keys(&kk.name));
                            pop.fault_kinds.push((kk.name.clone(), g));
                        }
                    }
                }
                _ => {}
            }
        }
    }

    fn group(&mut self, v: &Node, what: &str, keys: &[(&str, Kind)]) -> Group {
        let names: Vec<&str> = keys.iter().map(|k| k.0).collect();
        let mut g = Group::new();
        for (k, val) in self.map(v, what, &names) {
            let Some((_, kind)) = keys.iter().find(|(n, _)| *n == k.name) else { continue };
            if let Some(f) = self.factor(val, &k.name, *kind) {
                g.insert(k.name.clone(), f);
            }
        }
        g
    }

    /// A rate: a constant fraction.
    fn rate(&mut self, v: &Node, name: &str) -> Option<f64> {
        let x = self.number(v, name, PLAIN, true)?;
        if (0.0..=1.0).contains(&x) {
            Some(x)
        } else {
            self.err(&v.loc, format!("'{name}' is a rate from 0 to 1 (or 0 % to 100 %)"));
            None
        }
    }

    /// A number of `unit`'s dimension, in SI.
    fn number(&mut self, v: &Node, name: &str, unit: Unit, signed: bool) -> Option<f64> {
        let Some(text) = v.scalar_text().filter(|_| !matches!(v.value, Yaml::Bool(_))) else {
            self.err(&v.loc, format!("'{name}' needs a number, found {}", v.describe())).hint =
                Some(if unit.unit.is_empty() { "e.g. 0.5".into() } else { format!("e.g. 5 {}", unit.unit) });
            return None;
        };
        let x = match parse_quantity(&text) {
            Ok(q) if q.dim == unit.dim => q.si,
            Ok(q) if q.dim.is_none() => {
                self.err(&v.loc, format!("'{name}: {text}' has no unit (write {text} {})", unit.unit)).hint =
                    Some(format!("'{name}' is a {}", unit.dim));
                return None;
            }
            Ok(q) => {
                let want = if unit.dim.is_none() { "a plain number".to_string() } else { format!("a {}", unit.dim) };
                self.err(&v.loc, format!("'{name}' is {want}, found a {} ({q})", q.dim)).hint =
                    Some(if unit.unit.is_empty() {
                        "write the number alone".into()
                    } else {
                        format!("write it in {}", unit.unit)
                    });
                return None;
            }
            Err(e) => {
                self.err(&v.loc, format!("'{name}': {e}"));
                return None;
            }
        };
        if !signed && x < 0.0 {
            self.err(&v.loc, format!("'{name}' must be zero or positive, got {text}"));
            return None;
        }
        Some(x)
    }

    /// A constant, `{ uniform: [lo, hi] }`, `{ log_uniform: [lo, hi] }` or `{ choice: ... }`.
    fn factor(&mut self, v: &Node, name: &str, kind: Kind) -> Option<Factor> {
        let (unit, signed) = match kind {
            Kind::Num { unit, signed } => (unit, signed),
            Kind::Rate => return self.rate(v, name).map(|r| Factor { dist: Dist::Const(r), unit: PLAIN }),
            Kind::Word(options) => {
                return self.words(v, name, options).map(|w| Factor { dist: Dist::Words(w), unit: PLAIN });
            }
        };
        let Some(map) = v.as_map() else {
            return self.number(v, name, unit, signed).map(|x| Factor { dist: Dist::Const(x), unit });
        };
        let forms = ["uniform", "log_uniform"];
        let [(k, range)] = map else {
            self.err(
                &v.loc,
                format!("'{name}' is a number or one of {{ uniform: [lo, hi] }}, {{ log_uniform: [lo, hi] }}"),
            );
            return None;
        };
        if !forms.contains(&k.name.as_str()) {
            let hint = did_you_mean(&k.name, forms.iter().copied())
                .map(|s| format!("did you mean '{s}'?"))
                .unwrap_or_else(|| "uniform or log_uniform".into());
            self.err(&k.loc, format!("unknown distribution '{}' for '{name}'", k.name)).hint = Some(hint);
            return None;
        }
        let Some([lo, hi]) = range.as_seq() else {
            self.err(&range.loc, format!("`{}:` takes [lo, hi]", k.name)).hint =
                Some(format!("e.g. {}: [10 {u}, 20 {u}]", k.name, u = unit.unit));
            return None;
        };
        let (lo_v, hi_v) = (self.number(lo, name, unit, signed), self.number(hi, name, unit, signed));
        let (lo_v, hi_v) = (lo_v?, hi_v?);
        if lo_v > hi_v {
            self.err(&range.loc, format!("'{name}': the low end is above the high end"));
            return None;
        }
        if k.name == "log_uniform" {
            if lo_v <= 0.0 {
                self.err(&lo.loc, format!("'{name}': log_uniform needs a positive low end"));
                return None;
            }
            return Some(Factor { dist: Dist::LogUniform(lo_v, hi_v), unit });
        }
        Some(Factor { dist: Dist::Uniform(lo_v, hi_v), unit })
    }

    /// A word, `{ choice: { a: weight, ... } }` or `{ choice: [a, b] }`.
    fn words(&mut self, v: &Node, name: &str, options: &[&str]) -> Option<Vec<(String, f64)>> {
        let check = |cx: &mut Cx, w: &str, loc: &Loc| -> bool {
            if options.is_empty() || options.contains(&w) {
                return true;
            }
            let hint = did_you_mean(w, options.iter().copied())
                .map(|s| format!("did you mean '{s}'?"))
                .unwrap_or_else(|| format!("one of: {}", options.join(", ")));
            cx.err(loc, format!("unknown {name} '{w}'")).hint = Some(hint);
            false
        };
        if let Some(w) = v.scalar_text().filter(|_| v.as_map().is_none()) {
            return check(self, &w, &v.loc).then(|| vec![(w, 1.0)]);
        }
        let choice = match v.as_map() {
            Some([(k, c)]) if k.name == "choice" => c,
            _ => {
                self.err(&v.loc, format!("'{name}' is a word or {{ choice: {{ a: 1, b: 2 }} }}"));
                return None;
            }
        };
        let mut out = Vec::new();
        let mut ok = true;
        if let Some(list) = choice.as_seq() {
            for item in list {
                match item.scalar_text() {
                    Some(w) if check(self, &w, &item.loc) => out.push((w, 1.0)),
                    Some(_) => ok = false,
                    None => {
                        self.err(&item.loc, format!("a choice of '{name}' is a word"));
                        ok = false;
                    }
                }
            }
        } else if let Some(map) = choice.as_map() {
            for (k, w) in map {
                ok &= check(self, &k.name, &k.loc);
                match self.number(w, &format!("{name}: {}", k.name), PLAIN, false) {
                    Some(x) => out.push((k.name.clone(), x)),
                    None => ok = false,
                }
            }
        } else {
            self.err(&choice.loc, "`choice:` is a list of words or a mapping of word: weight");
            return None;
        }
        if ok && out.iter().map(|w| w.1).sum::<f64>() <= 0.0 {
            self.err(&choice.loc, format!("'{name}': the choice needs a positive weight"));
            return None;
        }
        ok.then_some(out)
    }
}

fn dist_within(d: &Dist, lo: f64, hi: f64) -> bool {
    match d {
        Dist::Const(x) => (lo..=hi).contains(x),
        Dist::Uniform(a, b) | Dist::LogUniform(a, b) => (lo..=hi).contains(a) && (lo..=hi).contains(b),
        Dist::Words(_) => true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "population: t\nfactors:\n  artery_depth: { uniform: [12 mm, 30 mm] }\n  path: { choice: { gentle: 3, tortuous: 1 } }\nstenosis: { rate: 50 %, degree: { uniform: [30 %, 95 %] }, at: { uniform: [20 mm, 60 mm] }, length: 20 mm }\nfaults:\n  rate: 50 %\n  at: { uniform: [4 s, 8 s] }\n  kinds:\n    force_spike: { force: { uniform: [15 N, 30 N] }, duration: 200 ms }\n    silent: { device: { choice: [arm, probe] }, forever: 50 %, duration: 1 s }\n";

    #[test]
    fn a_patient_depends_only_on_the_seed_and_its_index() {
        let p = parse("t.yaml", SMALL).expect("valid");
        for i in 0..20 {
            let a = p.patient(7, i, 30.0);
            let b = p.patient(7, i, 30.0);
            assert_eq!(a.scenario_yaml, b.scenario_yaml);
            assert_eq!(a.factors, b.factors);
        }
        assert_ne!(p.patient(7, 0, 30.0).factors, p.patient(8, 0, 30.0).factors);
    }

    #[test]
    fn every_sampled_patient_is_a_valid_scenario() {
        let p = parse("t.yaml", SMALL).expect("valid");
        for i in 0..30 {
            let pat = p.patient(3, i, 30.0);
            if let Err(d) = sonotree_drivers::sim::parse_scenario("p.yaml", &pat.scenario_yaml) {
                panic!("patient {i}: {d}\n{}", pat.scenario_yaml);
            }
        }
    }

    #[test]
    fn the_shipped_population_builds_a_world_for_every_patient() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/populations/femoral.yaml");
        let (p, _) = load(&path).unwrap_or_else(|d| panic!("{d}"));
        let (mut faults, mut unscannable) = (0, 0);
        for i in 0..500 {
            let pat = p.patient(1, i, 200.0);
            let spec = sonotree_drivers::sim::parse_scenario("p.yaml", &pat.scenario_yaml)
                .unwrap_or_else(|d| panic!("patient {i}: {d}\n{}", pat.scenario_yaml));
            if let Err(e) = sonotree_drivers::sim::SimWorld::new(spec) {
                panic!("patient {i}: {e}\n{}", pat.scenario_yaml);
            }
            faults += pat.fault.is_some() as usize;
            unscannable += !pat.unscannable.is_empty() as usize;
        }
        // 10 % with a fault, and most legs scannable.
        assert!((30..=70).contains(&faults), "{faults} of 500 with a fault");
        assert!(unscannable < 75, "{unscannable} of 500 unscannable");
    }

    #[test]
    fn errors_point_at_the_line() {
        let bad = "population: t\nfactors:\n  artery_depth: { uniform: [12, 30 mm] }\n  pathh: gentle\n  skin: { choice: { cylindre: 1 } }\nfaults: { rate: 150 % }\n";
        let d = parse("bad.yaml", bad).expect_err("invalid").to_string();
        assert!(d.contains("bad.yaml:3:") && d.contains("has no unit"), "{d}");
        assert!(d.contains("bad.yaml:4:3: unknown key 'pathh'") && d.contains("did you mean 'path'"), "{d}");
        assert!(d.contains("bad.yaml:5:") && d.contains("cylinder"), "{d}");
        assert!(d.contains("bad.yaml:6:") && d.contains("rate from 0 to 1"), "{d}");
    }
}
