//! Magnetic catheter insertion (seed 000 §II.F, §III.C): the arm carries
//! the magnet along the planned path, and the catheter tracker's binary
//! verdict drives it, the "variable structure binary feedback":
//!
//! - `follow_trajectory` steps the probe (and the magnet beside it) through
//!   the path's points; at each one it waits for the tracker's verdict on a
//!   frame taken there, declares the pose safe ([`LAST_SAFE_POSE`]) and
//!   moves on when the tip is seen, and holds when it is not;
//! - "after n consecutive frames without it, go back to the most recent safe
//!   pose" is not hidden in the skill: it is the procedure's
//!   `guard: { while: { catheter_visible: { lost_for_at_most: 5 frames } },
//!   on_violation: { rollback: {} }, then: retry }`, which a clinician reads
//!   and tunes; [`CatheterVisible`] counts the frames.
//!
//! At the end of the path the magnet has dragged the tip to a few
//! millimetres behind it (the friction in the lumen against the magnet's
//! restoring force). Seed 000 stops there (3.3 mm tip-to-target error); here
//! the probe goes on along the path's last direction, in the same stop and
//! go, until the tracker sees the tip within `tolerance` of the target in
//! the image, and fails if that takes more than `max_overshoot`.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sonotree_engine::blackboard::Slot;
use sonotree_engine::event::Measurement;
use sonotree_engine::skill::{Hazard, Manifest, ParamSpec, Registry};
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::{Value, ValueType};
use sonotree_engine::{Context, Skill, Status};

use crate::Rig;
use crate::motion::{LAST_SAFE_POSE, PoseServo};

/// The planned path of the catheter's tip, base frame, insertion first.
pub const CATHETER_PATH: &str = "catheter_path";
/// The tracker's verdict on its latest frame (written by `detect_catheter`).
pub const CATHETER_SEEN: &str = "catheter_seen";
/// The tip's forward end in that frame, px.
pub const CATHETER_TIP_PX: &str = "catheter_tip_px";
/// Sequence number of the frame of the latest verdict.
pub const CATHETER_FRAME: &str = "catheter_frame";
/// How far along the path the probe has been declared safe, m.
pub const CATHETER_PROGRESS: &str = "catheter_progress";

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.register(
        Manifest::new(
            "catheter_visible",
            "Holds while the catheter tracker has not missed the tip in more than `lost_for_at_most` frames in a row",
        )
        .param(
            ParamSpec::quantity("lost_for_at_most", Dim::FRAMES, "Consecutive frames without the tip that are tolerated (seed 000: n = 5)")
                .default("5 frames")
                .range("1 frames", "100 frames"),
        )
        .param(
            ParamSpec::quantity("max_gap", Dim::TIME, "Longest time without a verdict of the tracker")
                .default("1 s")
                .range("10 ms", "10 s"),
        )
        .reads(CATHETER_SEEN, ValueType::Bool, "The tracker's verdict")
        .reads(CATHETER_FRAME, ValueType::Quantity(Dim::FRAMES), "The frame of the verdict")
        .guards_against(Hazard::AdvancesCatheter)
        .condition()
        .measures("catheter unseen for"),
        |p, ports| {
            Ok(Box::new(CatheterVisible {
                max_lost: p.si("lost_for_at_most")?.round() as u64,
                max_gap_s: p.si("max_gap")?,
                seen: ports.slot(CATHETER_SEEN)?,
                frame: ports.slot(CATHETER_FRAME)?,
                last_frame: None,
                last_verdict_s: None,
                last_tick: None,
                lost: 0,
            }))
        },
    )?;
    r.register(
        Manifest::new(
            "follow_trajectory",
            "Carry the magnet along the catheter's path, moving on to the next point only when the tracker sees the tip (seed 000)",
        )
        .param(
            ParamSpec::quantity("speed", Dim::SPEED, "Speed between path points")
                .default("2 mm/s")
                .range("0.1 mm/s", "20 mm/s")
                .capped_by("max_speed"),
        )
        .param(
            ParamSpec::quantity("tolerance", Dim::LENGTH, "How close to the target the tip must be seen to finish")
                .default("1.5 mm")
                .range("0.2 mm", "10 mm"),
        )
        .param(
            ParamSpec::quantity("max_overshoot", Dim::LENGTH, "How far past the path's end the magnet may go to bring the tip to the target")
                .default("15 mm")
                .range("0 mm", "40 mm"),
        )
        .param(
            ParamSpec::quantity("step", Dim::LENGTH, "Step past the path's end (seed 000: l = 0.25 mm)")
                .default("0.25 mm")
                .range("0.05 mm", "5 mm"),
        )
        .reads(CATHETER_PATH, ValueType::Points, "The registered path, insertion first")
        .reads(CATHETER_SEEN, ValueType::Bool, "The tracker's verdict")
        .reads(CATHETER_FRAME, ValueType::Quantity(Dim::FRAMES), "The frame of the verdict")
        .reads(CATHETER_TIP_PX, ValueType::ImagePoint, "Where the tracker sees the tip")
        .writes(LAST_SAFE_POSE, ValueType::Pose, "The last pose where the tip was seen following")
        .writes(CATHETER_PROGRESS, ValueType::Quantity(Dim::LENGTH), "Path length declared safe")
        .needs("arm")
        .needs("probe")
        .moves_in_contact()
        .advances_catheter(),
        |p, ports| {
            Ok(Box::new(FollowTrajectory {
                speed_mps: p.si("speed")?,
                tolerance_m: p.si("tolerance")?,
                max_overshoot_m: p.si("max_overshoot")?,
                step_m: p.si("step")?,
                slots: FollowSlots {
                    path: ports.slot(CATHETER_PATH)?,
                    seen: ports.slot(CATHETER_SEEN)?,
                    frame: ports.slot(CATHETER_FRAME)?,
                    tip_px: ports.slot(CATHETER_TIP_PX)?,
                    safe: ports.slot(LAST_SAFE_POSE)?,
                    progress: ports.slot(CATHETER_PROGRESS)?,
                },
                run: None,
            }))
        },
    )
}

/// The latest verdict: (frame, seen).
fn verdict(bb: &sonotree_engine::blackboard::Blackboard, frame: Slot, seen: Slot) -> Option<(u64, bool)> {
    let f = bb.get(frame)?.as_quantity()?.si;
    let Value::Bool(s) = bb.get(seen)? else { return None };
    (f.is_finite() && f >= 0.0).then_some((f as u64, *s))
}

/// `catheter_visible`: fails after more than `max_lost` judged frames in a
/// row without the tip, or `max_gap` without a verdict.
struct CatheterVisible {
    max_lost: u64,
    max_gap_s: f64,
    seen: Slot,
    frame: Slot,
    last_frame: Option<u64>,
    last_verdict_s: Option<f64>,
    /// The tick it was last asked on: a gap means its guard was off (a
    /// rollback ran) and the count starts again.
    last_tick: Option<u64>,
    lost: u64,
}

impl Skill<Rig> for CatheterVisible {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        if self.last_tick.is_some_and(|t| cx.tick > t + 1) {
            self.lost = 0;
            self.last_verdict_s = None;
        }
        self.last_tick = Some(cx.tick);
        let since = *self.last_verdict_s.get_or_insert(cx.now);
        if let Some((frame, seen)) = verdict(cx.bb, self.frame, self.seen) {
            if self.last_frame != Some(frame) {
                self.last_frame = Some(frame);
                self.last_verdict_s = Some(cx.now);
                self.lost = if seen { 0 } else { self.lost + 1 };
            }
        }
        if cx.now - self.last_verdict_s.unwrap_or(since) > self.max_gap_s {
            cx.log(format!("no catheter verdict for {:.2} s", cx.now - since));
            return Status::Failure;
        }
        if self.lost > self.max_lost { Status::Failure } else { Status::Success }
    }

    fn halt(&mut self, _cx: &mut Context<Rig>) {
        self.last_verdict_s = None;
    }

    fn measurement(&self) -> Option<Measurement> {
        Some(Measurement {
            measured: Quantity::new(self.lost as f64, Dim::FRAMES),
            limit: Quantity::new(self.max_lost as f64, Dim::FRAMES),
        })
    }
}

struct FollowSlots {
    path: Slot,
    seen: Slot,
    frame: Slot,
    tip_px: Slot,
    safe: Slot,
    progress: Slot,
}

/// The probe's poses along the path: over each point at the height the
/// probe started at (along the beam), the array along the path's direction
/// there (seed 000 aligns the probe longitudinally on the vessel).
fn probe_poses(path: &[Point3<f64>], start: &Isometry3<f64>) -> Vec<Isometry3<f64>> {
    let beam = start.rotation * Vector3::z();
    let height = (start.translation.vector - path[0].coords).dot(&-beam);
    let n = path.len();
    (0..n)
        .map(|k| {
            // The direction over about 2 mm of path either side (the planner's
            // tangent is already smoothed; this keeps the turn rate low).
            let (a, b) = (k.saturating_sub(8), (k + 8).min(n - 1));
            let along = path[b] - path[a];
            let x = (along - beam * along.dot(&beam)).try_normalize(1e-9).unwrap_or(start.rotation * Vector3::x());
            let y = beam.cross(&x);
            let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, beam]));
            let at = path[k].coords - beam * height;
            Isometry3::from_parts(Translation3::from(at), UnitQuaternion::from_rotation_matrix(&rot))
        })
        .collect()
}

struct Run {
    poses: Vec<Isometry3<f64>>,
    target: Point3<f64>,
    /// Pose index being approached or judged; beyond the path the
    /// extension's poses are appended as they are needed.
    k: usize,
    servo: Option<PoseServo>,
    /// At pose k since this frame: a verdict on a later frame counts.
    judged_after: Option<u64>,
    arc: Vec<f64>,
}

struct FollowTrajectory {
    speed_mps: f64,
    tolerance_m: f64,
    max_overshoot_m: f64,
    step_m: f64,
    slots: FollowSlots,
    run: Option<Run>,
}

impl FollowTrajectory {
    fn fail(&mut self, cx: &mut Context<Rig>, why: String) -> Status {
        cx.log(format!("follow_trajectory: {why}"));
        if let Some(arm) = cx.world.drivers.arm() {
            let _ = arm.hold();
        }
        self.run = None;
        Status::Failure
    }

    fn begin(&mut self, cx: &mut Context<Rig>) -> Result<(), String> {
        let Some(Value::Points(path)) = cx.bb.get(self.slots.path).cloned() else {
            return Err("no catheter path on the blackboard".into());
        };
        if path.len() < 2 {
            return Err("the catheter path has fewer than two points".into());
        }
        let arm = cx.world.drivers.arm().ok_or("no arm")?;
        let now = arm.t_base_probe().map_err(|e| format!("cannot read the arm pose: {e}"))?;
        let poses = probe_poses(&path, &now);
        // Resume where the probe is (after a rollback, the last safe pose).
        let k = (0..poses.len())
            .min_by(|&a, &b| {
                let d = |i: usize| (poses[i].translation.vector - now.translation.vector).norm();
                d(a).total_cmp(&d(b))
            })
            .unwrap_or(0);
        let mut arc = vec![0.0];
        for w in path.windows(2) {
            arc.push(arc.last().copied().unwrap_or(0.0) + (w[1] - w[0]).norm());
        }
        let target = *path.last().ok_or("empty path")?;
        self.run = Some(Run { poses, target, k, servo: None, judged_after: None, arc });
        Ok(())
    }

    /// Where the tracker sees the tip relative to the target, in the image
    /// (m along the columns, signed: positive when the tip has not reached it; and m in all).
    fn tip_to_target(&self, cx: &mut Context<Rig>, target: &Point3<f64>) -> Result<Option<(f64, f64)>, String> {
        let Some(Value::ImagePoint(tip)) = cx.bb.get(self.slots.tip_px).cloned() else { return Ok(None) };
        let arm = cx.world.drivers.arm().ok_or("no arm")?;
        let pose = arm.t_base_probe().map_err(|e| format!("cannot read the arm pose: {e}"))?;
        let g = cx.world.drivers.probe().ok_or("no probe")?.geometry();
        let t = g.probe_to_pixel(&(pose.inverse() * target));
        let [sx, sy] = g.spacing_m;
        let (du, dv) = ((t[0] - tip[0]) * sx, (t[1] - tip[1]) * sy);
        Ok(Some((du, (du * du + dv * dv).sqrt())))
    }

    fn step(&mut self, cx: &mut Context<Rig>) -> Result<Status, String> {
        let run = self.run.as_mut().ok_or("not started")?;
        let arm = cx.world.drivers.arm().ok_or("no arm")?;
        let pose = arm.t_base_probe().map_err(|e| format!("cannot read the arm pose: {e}"))?;
        if let Some(after) = run.judged_after {
            let Some((frame, seen)) = verdict(cx.bb, self.slots.frame, self.slots.seen) else { return Ok(Status::Running) };
            if frame <= after {
                return Ok(Status::Running);
            }
            if !seen {
                // Hold: the catheter_visible guard decides when to go back.
                run.judged_after = Some(frame);
                return Ok(Status::Running);
            }
            let k = run.k;
            cx.bb.set(self.slots.safe, Value::Pose(pose))?;
            let done = run.arc.get(k).copied().unwrap_or_else(|| run.arc.last().copied().unwrap_or(0.0));
            cx.bb.set(self.slots.progress, Value::Quantity(Quantity::new(done, Dim::LENGTH)))?;
            run.judged_after = None;
            let path_end = run.arc.len() - 1;
            if k >= path_end {
                let target = run.target;
                let Some((behind, off)) = self.tip_to_target(cx, &target)? else { return Ok(Status::Running) };
                let run = self.run.as_mut().ok_or("not started")?;
                if off <= self.tolerance_m || behind <= 0.0 {
                    cx.log(format!(
                        "catheter at the target: seen {:.1} mm from it, {:.1} mm past the path's end",
                        off * 1e3,
                        (k - path_end) as f64 * self.step_m * 1e3
                    ));
                    self.run = None;
                    return Ok(if off <= self.tolerance_m { Status::Success } else { Status::Failure });
                }
                if (k - path_end) as f64 * self.step_m >= self.max_overshoot_m {
                    return Err(format!(
                        "the tip is still {:.1} mm from the target {:.0} mm past the path's end",
                        off * 1e3,
                        self.max_overshoot_m * 1e3
                    ));
                }
                // One step further along the path's last direction.
                let last = run.poses[run.poses.len() - 1];
                let forward = last.rotation * Vector3::x() * self.step_m;
                run.poses.push(Isometry3::from_parts(Translation3::from(last.translation.vector + forward), last.rotation));
            }
            let run = self.run.as_mut().ok_or("not started")?;
            run.k += 1;
        }
        let run = self.run.as_mut().ok_or("not started")?;
        let target = run.poses[run.k];
        let servo = run.servo.get_or_insert_with(|| PoseServo::new(pose, target, self.speed_mps, cx.now));
        if servo.tick(cx)? {
            run.servo = None;
            let frame = verdict(cx.bb, self.slots.frame, self.slots.seen).map_or(0, |(f, _)| f);
            run.judged_after = Some(frame);
        }
        Ok(Status::Running)
    }
}

impl Skill<Rig> for FollowTrajectory {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        match self.begin(cx) {
            Ok(()) => self.tick(cx),
            Err(e) => self.fail(cx, e),
        }
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match self.step(cx) {
            Ok(s) => s,
            Err(e) => self.fail(cx, e),
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        if let Some(arm) = cx.world.drivers.arm() {
            let _ = arm.hold();
        }
        self.run = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_probe_rides_over_the_path_along_its_direction() {
        let path: Vec<Point3<f64>> = (0..40).map(|i| Point3::new(0.0, i as f64 * 0.25e-3, -0.02)).collect();
        // Probe beam down (-z), face 22 mm above the path's start.
        let start = Isometry3::from_parts(
            Translation3::new(0.001, 0.0, 0.002),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let poses = probe_poses(&path, &start);
        for (p, q) in poses.iter().zip(&path) {
            // Over the point at the start's height, beam unchanged, array along +y.
            let face = p.translation.vector;
            assert!((face.x - q.x).abs() < 1e-12 && (face.y - q.y).abs() < 1e-12, "{face}");
            assert!((face.z - 0.002).abs() < 1e-12);
            assert!((p.rotation * Vector3::z() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
            assert!((p.rotation * Vector3::x() - Vector3::y()).norm() < 1e-9);
        }
    }
}
