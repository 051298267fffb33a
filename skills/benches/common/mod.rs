//! What the skills' benchmarks share: the simulated world their frames come from.

use nalgebra::{Isometry3, Vector3};
use sonotree_drivers::sim::{ProbeSpec, SimWorld, presets};
use sonotree_drivers::{Drivers, GroundTruth};

/// Femoral leg 1 seen through a 512 x 512 probe pressed 9 mm onto the skin
/// over the artery, half a second after it got there.
pub fn pressed_femoral_leg() -> SimWorld {
    let mut spec = presets::femoral_leg(1);
    spec.probe = ProbeSpec::sized(spec.probe.width_m, spec.probe.depth_m, 512, 512);
    let mut w = SimWorld::new(spec).expect("preset builds");
    let start = w.t_base_probe_true();
    let down = start.rotation * Vector3::z() * 0.009;
    let pose = Isometry3::from_parts((start.translation.vector + down).into(), start.rotation);
    w.arm().expect("arm").move_to_pose(pose).expect("reachable");
    w.step(0.5);
    w
}
