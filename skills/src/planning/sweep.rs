//! `sweep`: the robotic swipe of seed 000 §II.C, eq. 1. The arm steps
//! through poses p_i = p_0 + Σ Δ_i from where the probe is, and at each
//! reached pose one B-mode image is stored with the pose the encoders
//! report (seed 000: "each stored image is associated to a precise spatial
//! pose p_i"). A linear swipe is one line of increments; an s-like swipe is
//! several parallel lines, each run the other way.

use nalgebra::{Isometry3, Translation3, Vector3};
use sonotree_drivers::DriverError;
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::Registry;
use sonotree_engine::value::{PosedImage, Value};
use sonotree_engine::{Context, Declared, Skill, Status};

use crate::Rig;
use crate::motion::{PoseServo, encoder_pose, hold_arm};

/// The images of a sweep and their poses (port name).
pub const SCAN: &str = "scan";

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<Sweep>()
}

/// The swipe's shape.
#[derive(Debug, Clone, Copy)]
struct SweepPlan {
    length_m: f64,
    step_m: f64,
    /// Direction of a swipe, probe frame at p_0.
    along_probe: Vector3<f64>,
    swipes: usize,
    spacing_m: f64,
}

impl SweepPlan {
    /// The poses p_i (eq. 1): p_0 followed by the accumulated increments, the
    /// swipes side by side across the swipe direction, alternating.
    fn poses(&self, p0: &Isometry3<f64>) -> Vec<Isometry3<f64>> {
        let n = (self.length_m / self.step_m).round().max(1.0) as usize;
        let across = Vector3::z().cross(&self.along_probe);
        let mut out = Vec::with_capacity((n + 1) * self.swipes);
        for k in 0..self.swipes {
            let lateral = across * (k as f64 - (self.swipes as f64 - 1.0) / 2.0) * self.spacing_m;
            for i in 0..=n {
                let i = if k % 2 == 0 { i } else { n - i };
                let offset_probe = lateral + self.along_probe * (i as f64 * self.length_m / n as f64);
                out.push(Isometry3::from_parts(Translation3::from(offset_probe), Default::default()));
            }
        }
        out.iter().map(|d| p0 * d).collect()
    }
}

struct Run {
    poses: Vec<Isometry3<f64>>,
    next: usize,
    servo: Option<PoseServo>,
    /// Arrived at pose `next` at this time; waiting for a frame taken after it.
    arrived_s: Option<f64>,
    images: Vec<PosedImage>,
}

/// Step the probe through a linear or s-like swipe and store one B-mode image per reached pose (seed 000 eq. 1)
#[derive(Declared)]
#[skill(name = "sweep", needs = "arm", needs = "probe", moves_in_contact)]
struct Sweep {
    /// Length of each swipe
    #[param(unit = LENGTH, default = "60 mm", range("1 mm", "200 mm"))]
    length: f64,
    /// Increment between stored images (|Δ_i|)
    #[param(unit = LENGTH, default = "0.5 mm", range("0.05 mm", "10 mm"))]
    step: f64,
    /// elevation: across the image plane (transverse images of a vessel under the probe's y); array: along the image columns
    #[param(choice("elevation", "array"), default = "elevation")]
    along: String,
    /// Parallel swipes; more than one is the s-like swipe
    #[param(default = "1", range("1", "9"))]
    swipes: usize,
    /// Offset between parallel swipes
    #[param(unit = LENGTH, default = "10 mm", range("0 mm", "50 mm"))]
    swipe_spacing: f64,
    /// Speed between poses
    #[param(unit = SPEED, default = "5 mm/s", range("0.1 mm/s", "50 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// One B-mode image per reached pose, with the image's pose in the base frame
    #[write(name = SCAN, ty = ValueType::PosedImages)]
    scan: Slot,
    run: Option<Run>,
}

impl Sweep {
    /// The swipe the parameters describe.
    fn plan(&self) -> SweepPlan {
        SweepPlan {
            length_m: self.length,
            step_m: self.step,
            along_probe: if self.along == "array" { Vector3::x() } else { Vector3::y() },
            swipes: self.swipes,
            spacing_m: self.swipe_spacing,
        }
    }

    fn fail(&mut self, cx: &mut Context<Rig>, why: String) -> Status {
        cx.log(format!("sweep: {why}"));
        hold_arm(cx);
        self.run = None;
        Status::Failure
    }

    fn step(&mut self, cx: &mut Context<Rig>) -> Result<Status, String> {
        let run = self.run.as_mut().ok_or("not started")?;
        let pose = encoder_pose(cx)?;
        if let Some(arrived) = run.arrived_s {
            let probe = cx.world.drivers.probe().ok_or("no probe")?;
            let frame = match probe.latest_bmode() {
                Ok(f) => f,
                // The frames_fresh guard judges a silent probe.
                Err(DriverError::Silent { .. } | DriverError::NotAvailable { .. }) => return Ok(Status::Running),
                Err(e) => return Err(format!("cannot read a frame: {e}")),
            };
            if frame.stamp.t_s < arrived - 1e-9 {
                return Ok(Status::Running);
            }
            let t_probe_image = probe.geometry().t_probe_image();
            run.images.push(PosedImage { t_base_image: pose * t_probe_image, image: frame.image });
            run.next += 1;
            run.arrived_s = None;
            if run.next == run.poses.len() {
                let n = run.images.len();
                let images = std::mem::take(&mut run.images);
                cx.bb.set(self.scan, Value::PosedImages(images.into()))?;
                cx.log(format!("sweep: {n} images stored"));
                self.run = None;
                return Ok(Status::Success);
            }
        }
        let target = run.poses[run.next];
        let servo = run.servo.get_or_insert_with(|| PoseServo::new(pose, target, self.speed, cx.now));
        if servo.tick(cx)? {
            run.servo = None;
            run.arrived_s = Some(cx.now);
        }
        Ok(Status::Running)
    }
}

impl Skill<Rig> for Sweep {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm".into()) };
        match arm.t_base_probe() {
            Ok(p0) => {
                let poses = self.plan().poses(&p0);
                self.run = Some(Run { poses, next: 0, servo: None, arrived_s: None, images: Vec::new() });
                self.tick(cx)
            }
            Err(e) => self.fail(cx, format!("cannot read the arm pose: {e}")),
        }
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match self.step(cx) {
            Ok(s) => s,
            Err(e) => self.fail(cx, e),
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        hold_arm(cx);
        self.run = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_s_like_sweep_runs_its_swipes_side_by_side_and_back() {
        let plan = SweepPlan { length_m: 0.01, step_m: 0.001, along_probe: Vector3::y(), swipes: 2, spacing_m: 0.004 };
        let p0 = Isometry3::translation(0.1, 0.2, 0.3);
        let poses = plan.poses(&p0);
        assert_eq!(poses.len(), 22);
        let at = |i: usize| poses[i].translation.vector - p0.translation.vector;
        // First swipe at x = +2 mm (z × y = -x: across is -x), forward in y.
        assert!((at(0) - Vector3::new(0.002, 0.0, 0.0)).norm() < 1e-12, "{}", at(0));
        assert!((at(10) - Vector3::new(0.002, 0.01, 0.0)).norm() < 1e-12);
        // The second comes back 4 mm over.
        assert!((at(11) - Vector3::new(-0.002, 0.01, 0.0)).norm() < 1e-12);
        assert!((at(21) - Vector3::new(-0.002, 0.0, 0.0)).norm() < 1e-12);
        // Every increment is one step.
        for i in 1..=10 {
            assert!(((at(i) - at(i - 1)).norm() - 0.001).abs() < 1e-12);
        }
    }
}
