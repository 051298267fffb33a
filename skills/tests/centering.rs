//! The sign check of `center_vessel` against the simulated femoral legs
//! under heavy patient drift (3 mm): a calibration with the wrong image-x
//! sign is repaired within the first corrective moves, and a right one is
//! never flipped by the drift alone. The ground truth (the simulated probe's
//! image x runs along +probe x: `ImageGeometry::probe_to_pixel`) is used to
//! check, never by the skills.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sonotree_drivers::sim::{SimWorld, presets};
use sonotree_engine::limits::SiteLimits;
use sonotree_engine::run::{Outcome, Runner, SimClock};
use sonotree_engine::value::Value;
use sonotree_engine::{Procedure, load_str};
use sonotree_skills::{Rig, registry};

const SCAN: &str = r#"
procedure: centering
requires: [arm, probe, force]
guards:
  - force_below: { max: 9 N }
tree:
  parallel:
    success: 1
    children:
      - couple: { force: 5 N }
      - sequence:
          - wait: 2 s
          - parallel:
              success: 1
              children:
                - repeat_until:
                    condition: { check: { key: scanned, at_least: 60 mm } }
                    do: { track_vessel: { method: fused, max_jump: 50 px } }
                - sequence:
                    - wait: 1 s
                    - calibrate_probe: {}
                    - set: { key: scanned, value: 0 mm }
                    - repeat_until:
                        condition: { check: { key: scanned, at_least: 60 mm } }
                        do:
                          reactive_sequence:
                            - fallback:
                                - vessel_centered: { tolerance: 50 px }
                                - center_vessel: { until: 20 px }
                            - advance: { step: 1 mm, speed: 6 mm/s }
"#;

fn procedure(yaml: &str) -> Procedure<Rig> {
    let site = SiteLimits::parse("site.yaml", "site: t\nlimits:\n  max_force: 10 N\n  max_speed: 20 mm/s\n").unwrap();
    load_str(Path::new("centering.yaml"), yaml, &registry(), &site, &[]).unwrap_or_else(|d| panic!("{d}"))
}

/// `calibrate_probe`'s image frame for a sign of image x (+1: along +probe x).
fn image_frame(sign: f64, width_m: f64) -> Isometry3<f64> {
    let x = Vector3::x() * sign;
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, Vector3::z(), x.cross(&Vector3::z())]));
    Isometry3::from_parts(Translation3::new(-sign * width_m / 2.0, 0.0, 0.0), UnitQuaternion::from_rotation_matrix(&r))
}

fn sign_of(t: &Isometry3<f64>) -> f64 {
    (t.rotation * Vector3::x()).x.signum()
}

struct Run {
    outcome: Outcome,
    /// The image-x sign in use at the end.
    sign: f64,
    logs: Vec<String>,
}

/// Scan 60 mm of leg `leg` with 3 mm of drift; once `calibrate_probe` has
/// written its frame, it is replaced by the one with image-x sign `sign`
/// (whatever the test read), as a calibration that read that sign would.
fn scan_with_sign(leg: usize, seed: u64, sign: f64) -> Run {
    let mut spec = presets::femoral_leg(leg);
    spec.seed = seed;
    spec.motion.drift_m = 0.003;
    let world = SimWorld::new(spec).expect("world");
    let g = sonotree_drivers::sim::imaging::geometry(&world.spec().probe);
    // The simulated probe's image x runs along +probe x.
    let truth = (g.probe_to_pixel(&Point3::new(1e-3, 0.0, 0.02))[0]
        - g.probe_to_pixel(&Point3::new(0.0, 0.0, 0.02))[0])
        .signum();
    assert_eq!(truth, 1.0);
    let mut rig = Rig::new(Box::new(world));
    let period = 0.002;
    let mut r = Runner::new(procedure(SCAN), period);
    let mut replaced = false;
    let outcome = loop {
        if let Some(o) = r.step(&mut rig, &mut SimClock) {
            break o;
        }
        rig.drivers.step(period);
        let bb = &mut r.procedure.tree.bb;
        if !replaced
            && let Some(slot) = bb.slot("t_probe_image")
            && bb.get(slot).is_some()
        {
            bb.set(slot, Value::Pose(image_frame(sign, g.width_m))).expect("a pose");
            replaced = true;
        }
        assert!(r.now() < 120.0, "the scan should end");
    };
    let bb = &r.procedure.tree.bb;
    let sign = match bb.slot("t_probe_image").and_then(|s| bb.get(s)) {
        Some(Value::Pose(t)) => sign_of(t),
        other => panic!("no calibration at the end: {other:?}"),
    };
    let logs = r.events.iter().map(|e| format!("{e:?}")).collect();
    Run { outcome, sign, logs }
}

fn flips(run: &Run) -> usize {
    run.logs.iter().filter(|l| l.contains("contradicts the calibration")).count()
}

#[test]
fn a_wrong_sign_is_repaired_within_the_first_moves_under_heavy_drift() {
    for (leg, seed) in [(1, 11), (5, 12)] {
        let run = scan_with_sign(leg, seed, -1.0);
        assert_eq!(run.outcome, Outcome::Success, "leg {leg}: {:#?}", run.logs);
        assert_eq!(run.sign, 1.0, "leg {leg}: repaired: {:#?}", run.logs);
        assert_eq!(flips(&run), 1, "leg {leg}: flipped once: {:#?}", run.logs);
        // Repaired by the first moves: the log names at most a few starts and stops.
        let log = run.logs.iter().find(|l| l.contains("contradicts the calibration")).unwrap();
        let n: u32 = log.split("over ").nth(1).and_then(|s| s.split(' ').next()).and_then(|s| s.parse().ok()).unwrap();
        assert!(n <= 4, "leg {leg}: after {n} starts and stops: {log}");
    }
}

#[test]
fn a_right_sign_is_never_flipped_by_drift_alone() {
    for (leg, seed) in [(2, 21), (3, 22), (7, 23)] {
        let run = scan_with_sign(leg, seed, 1.0);
        assert_eq!(run.outcome, Outcome::Success, "leg {leg}: {:#?}", run.logs);
        assert_eq!((run.sign, flips(&run)), (1.0, 0), "leg {leg}: {:#?}", run.logs);
    }
}
