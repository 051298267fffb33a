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
//! go, until the tracker sees the tip within `tolerance` of the target
//! along the path and `max_offset` across it (the tip rides on the lumen's
//! near wall, [`at_target`]), and fails if the tip passes the target or
//! that takes more than `max_overshoot`.
//!
//! Where the lumen descends (the ICA runs deeper past the bulb), the
//! magnet's pull toward itself, about 2.3 mN at 140 mm, has a component back
//! along the lumen: 0.15 mN on a 1 in 15 slope, most of the 0.5 mN that a
//! 10 mm lead gives. Seed 000 does not say how it drives a tip down such a
//! lumen; here the probe leans in its image plane when the tip lags
//! ([`lean_for_trail`]), which carries the magnet, 140 mm up the beam,
//! ahead of the point it images (4 deg: 10 mm, 0.3 mN more along a 1 in
//! 15 slope) while the tip stays in the image.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sonotree_engine::blackboard::Slot;
use sonotree_engine::event::Measurement;
use sonotree_engine::skill::Registry;
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Context, Declared, Skill, Status};

use super::detection::{TEMPLATE_REACH_BEHIND_M, TIP_LENGTH_M};
use crate::Rig;
use crate::motion::{LAST_SAFE_POSE, PoseServo, encoder_pose, hold_arm};
use crate::planning::catheter_path::arc_lengths;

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
    r.add::<CatheterVisible>()?;
    r.add::<FollowTrajectory>()
}

/// The latest verdict: (frame, seen).
fn verdict(bb: &sonotree_engine::blackboard::Blackboard, frame: Slot, seen: Slot) -> Option<(u64, bool)> {
    let f = bb.get(frame)?.as_quantity()?.si;
    let Value::Bool(s) = bb.get(seen)? else { return None };
    (f.is_finite() && f >= 0.0).then_some((f as u64, *s))
}

/// Holds while the catheter tracker has not missed the tip in more than `lost_for_at_most` frames in a row
///
/// Fails after more than `lost_for_at_most` (to the nearest whole frame)
/// judged frames in a row without the tip, or `max_gap` without a verdict.
#[derive(Declared)]
#[skill(name = "catheter_visible", guards_against = advances_catheter, measures = "catheter unseen for")]
struct CatheterVisible {
    /// Consecutive frames without the tip that are tolerated (seed 000: n = 5)
    #[param(unit = FRAMES, default = "5 frames", range("1 frames", "100 frames"))]
    lost_for_at_most: f64,
    /// Longest time without a verdict of the tracker
    #[param(unit = TIME, default = "1 s", range("10 ms", "10 s"))]
    max_gap: f64,
    /// The tracker's verdict
    #[read(name = CATHETER_SEEN, ty = ValueType::Bool)]
    seen: Slot,
    /// The frame of the verdict
    #[read(name = CATHETER_FRAME, ty = ValueType::Quantity(Dim::FRAMES))]
    frame: Slot,
    last_frame: Option<u64>,
    last_verdict_s: Option<f64>,
    /// The tick it was last asked on: a gap means its guard was off (a
    /// rollback ran) and the count starts again.
    last_tick: Option<u64>,
    lost: u64,
    /// The count as of the last answer (what a violation reports).
    reported: u64,
}

impl CatheterVisible {
    fn max_lost(&self) -> u64 {
        self.lost_for_at_most.round() as u64
    }
}

impl Skill<Rig> for CatheterVisible {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        if self.last_tick.is_some_and(|t| cx.tick > t + 1) {
            self.lost = 0;
            self.last_verdict_s = None;
        }
        self.last_tick = Some(cx.tick);
        let since = *self.last_verdict_s.get_or_insert(cx.now);
        if let Some((frame, seen)) = verdict(cx.bb, self.frame, self.seen)
            && self.last_frame != Some(frame)
        {
            self.last_frame = Some(frame);
            self.last_verdict_s = Some(cx.now);
            self.lost = if seen { 0 } else { self.lost + 1 };
        }
        if cx.now - self.last_verdict_s.unwrap_or(since) > self.max_gap {
            cx.log(format!("no catheter verdict for {:.2} s", cx.now - since));
            return Status::Failure;
        }
        if self.lost > self.max_lost() {
            // The guard reacts (a rollback): when asked again, the count
            // starts over (the frames before the rollback are judged).
            self.reported = self.lost;
            self.lost = 0;
            self.last_verdict_s = None;
            return Status::Failure;
        }
        self.reported = self.lost;
        Status::Success
    }

    fn halt(&mut self, _cx: &mut Context<Rig>) {
        self.last_verdict_s = None;
    }

    fn measurement(&self) -> Option<Measurement> {
        Some(Measurement {
            measured: Quantity::new(self.reported as f64, Dim::FRAMES),
            limit: Quantity::new(self.max_lost() as f64, Dim::FRAMES),
        })
    }
}

/// The probe's pose for path point `k`: over the point at `height` above
/// it along the beam, the array along the chord from the tip's tail (its
/// forward end `behind_m` back along the path, the magnets
/// [`TIP_LENGTH_M`] behind that) to the point. With the tip trailing the
/// magnet by `behind_m` (the friction against the magnet's pull), that
/// plane holds the point under the magnet and the whole magnetic tip, even
/// where the path turns: at the bifurcation a tangent-aligned plane swings
/// off the tip still in the common trunk, and a chord from the tip's
/// forward end cuts the tip obliquely, its tail in the trunk's wall, where
/// the tracker no longer sees it. Seed 000 aligns the probe longitudinally
/// on the vessel; this is that alignment, taken over the catheter's length
/// in view.
fn probe_pose(
    path: &[Point3<f64>],
    arc: &[f64],
    k: usize,
    beam: &Vector3<f64>,
    height: f64,
    behind_m: f64,
    lean_rad: f64,
) -> Isometry3<f64> {
    let back = arc[k] - behind_m.max(MIN_CHORD_M) - TIP_LENGTH_M;
    let a = arc.partition_point(|&s| s < back).min(k.saturating_sub(1));
    let ahead = (k + 4).min(path.len() - 1);
    let along = path[ahead] - path[a];
    let x = (along - beam * along.dot(beam)).try_normalize(1e-9).unwrap_or_else(Vector3::x);
    // Leaning about the image's normal, pivoting on the imaged point: the
    // beam tilts back, the probe's top (the magnet) forward along x.
    let (sin, cos) = lean_rad.sin_cos();
    let (x, beam) = (x * cos + beam * sin, beam * cos - x * sin);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, beam.cross(&x), beam]));
    Isometry3::from_parts(
        Translation3::from(path[k].coords - beam * height),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// How far the probe leans for a tip seen `behind_m` behind the point it
/// images: not at all up to half of `max_trail_m` (a tip following on a
/// level lumen trails 3-4 mm), then in proportion, `max_lean_rad` at
/// `max_trail_m`. The lean falls again as the tip catches up, so it cannot
/// drive the tip past the point; a tip that runs ahead leans nothing.
fn lean_for_trail(behind_m: f64, max_trail_m: f64, max_lean_rad: f64) -> f64 {
    let from = max_trail_m / 2.0;
    max_lean_rad * ((behind_m - from) / (max_trail_m - from).max(1e-6)).clamp(0.0, 1.0)
}

/// Where a tip seen near the path's end stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AtTarget {
    Reached,
    /// Beyond the target by more than the tolerance: it will not come back.
    Passed,
    NotYet,
}

/// The tip seen `behind` the target along the image's columns (negative:
/// beyond it) and `off` from it in all, m: the magnet presses the tip on the
/// lumen's near wall, so it crosses the target's cross-section off the
/// centre line. Reached when within `tolerance` along the path and
/// `max_offset` across it; also returns the distance across.
fn at_target(behind: f64, off: f64, tolerance: f64, max_offset: f64) -> (AtTarget, f64) {
    let across = (off * off - behind * behind).max(0.0).sqrt();
    let verdict = if behind.abs() <= tolerance && across <= max_offset {
        AtTarget::Reached
    } else if behind < -tolerance {
        AtTarget::Passed
    } else {
        AtTarget::NotYet
    };
    (verdict, across)
}

/// The shortest chord the probe is aligned along, m (the planner's path
/// is smooth over a few millimetres).
const MIN_CHORD_M: f64 = 2e-3;
/// The longest trail of the tip used for the alignment, m.
const MAX_CHORD_M: f64 = 15e-3;
/// What counts as the tip advancing along the path, m.
const TIP_PROGRESS_M: f64 = 0.5e-3;
/// Image kept behind the tracker's template on a trailing tip, m.
const IN_VIEW_MARGIN_M: f64 = 0.5e-3;
/// A change of lean worth moving the probe for while it holds, rad.
const LEAN_STEP_RAD: f64 = 0.5 * std::f64::consts::PI / 180.0;

struct Run {
    /// The path, extended along its last direction past its end as the
    /// final approach needs, and its arc length.
    path: Vec<Point3<f64>>,
    arc: Vec<f64>,
    /// The planned path's last point (the target) and its index.
    target: Point3<f64>,
    end: usize,
    beam: Vector3<f64>,
    /// Point index being approached or judged.
    k: usize,
    servo: Option<PoseServo>,
    /// At point k (its pose) since this frame: a verdict on a later frame counts.
    judged_after: Option<u64>,
    at: Isometry3<f64>,
    /// How far the tip trails the point under the magnet, as last seen, m.
    behind_m: f64,
    /// `max_trail`, or less where the image is too narrow for it.
    max_trail_m: f64,
    /// The probe's lean in its image plane, rad ([`lean_for_trail`]).
    lean_rad: f64,
}

/// Carry the magnet along the catheter's path, moving on to the next point only when the tracker sees the tip (seed 000)
#[derive(Declared)]
#[skill(name = "follow_trajectory", needs = "arm", needs = "probe", moves_in_contact, advances_catheter)]
struct FollowTrajectory {
    /// Speed between path points
    #[param(unit = SPEED, default = "2 mm/s", range("0.1 mm/s", "20 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// How close to the target, along the path, the tip must be seen to finish
    #[param(unit = LENGTH, default = "1.5 mm", range("0.2 mm", "10 mm"))]
    tolerance: f64,
    /// How far off the path's centre line the tip may be seen there (the magnet presses it on the lumen's near wall)
    #[param(unit = LENGTH, default = "2.5 mm", range("0.2 mm", "10 mm"))]
    max_offset: f64,
    /// How far past the path's end the magnet may go to bring the tip to the target
    #[param(unit = LENGTH, default = "15 mm", range("0 mm", "40 mm"))]
    max_overshoot: f64,
    /// A tip seen farther behind the magnet's point is not following: hold until it catches up (at most what keeps the whole tip in the image)
    #[param(unit = LENGTH, default = "10 mm", range("1 mm", "30 mm"))]
    max_trail: f64,
    /// How far the probe may lean in its image plane, carrying the magnet ahead of a tip that lags (a lumen that descends); 0 deg: never
    #[param(unit = ANGLE, default = "6 deg", range("0 deg", "10 deg"))]
    max_lean: f64,
    /// Fail when the tip, seen, has not advanced along the path for this long (stuck)
    #[param(unit = TIME, default = "10 s", range("0.5 s", "120 s"))]
    stall_timeout: f64,
    /// Step past the path's end (seed 000: l = 0.25 mm)
    #[param(unit = LENGTH, default = "0.25 mm", range("0.05 mm", "5 mm"))]
    step: f64,
    /// The registered path, insertion first
    #[read(name = CATHETER_PATH, ty = ValueType::Points)]
    path: Slot,
    /// The tracker's verdict
    #[read(name = CATHETER_SEEN, ty = ValueType::Bool)]
    seen: Slot,
    /// The frame of the verdict
    #[read(name = CATHETER_FRAME, ty = ValueType::Quantity(Dim::FRAMES))]
    frame: Slot,
    /// Where the tracker sees the tip
    #[read(name = CATHETER_TIP_PX, ty = ValueType::ImagePoint)]
    tip_px: Slot,
    /// The last pose where the tip was seen following
    #[write(name = LAST_SAFE_POSE, ty = ValueType::Pose)]
    safe: Slot,
    /// Path length declared safe
    #[write(name = CATHETER_PROGRESS, ty = ValueType::Quantity(Dim::LENGTH))]
    safe_progress: Slot,
    /// The probe's height over the path and its beam, from the first start:
    /// kept across the retries after a rollback so that it cannot creep.
    height: Option<(f64, Vector3<f64>)>,
    /// The farthest the tip has been seen along the path (m) and when it
    /// got there, likewise kept across the retries.
    progress: Option<(f64, f64)>,
    run: Option<Run>,
}

impl FollowTrajectory {
    fn fail(&mut self, cx: &mut Context<Rig>, why: String) -> Status {
        cx.log(format!("follow_trajectory: {why}"));
        hold_arm(cx);
        self.run = None;
        Status::Failure
    }

    fn begin(&mut self, cx: &mut Context<Rig>) -> Result<(), String> {
        let Some(Value::Points(path)) = cx.bb.get(self.path).cloned() else {
            return Err("no catheter path on the blackboard".into());
        };
        if path.len() < 2 {
            return Err("the catheter path has fewer than two points".into());
        }
        let now = encoder_pose(cx)?;
        let (height, beam) = *self.height.get_or_insert_with(|| {
            let beam = now.rotation * Vector3::z();
            ((now.translation.vector - path[0].coords).dot(&-beam), beam)
        });
        // A tip trailing farther than this leaves the tracker's view, tail first.
        let width_m = cx.world.drivers.probe().ok_or("no probe")?.geometry().width_m;
        let max_trail_m =
            self.max_trail.min(width_m / 2.0 - TEMPLATE_REACH_BEHIND_M - IN_VIEW_MARGIN_M).max(MIN_CHORD_M);
        let arc = arc_lengths(&path);
        // Resume at the point the probe images (after a rollback, the last
        // safe one), `height` down its beam, leaning or not.
        let imaged = Point3::from(now.translation.vector + now.rotation * Vector3::z() * height);
        let k = (0..path.len())
            .min_by(|&a, &b| (path[a] - imaged).norm().total_cmp(&(path[b] - imaged).norm()))
            .unwrap_or(0);
        let lean_rad = (now.rotation * Vector3::z()).angle(&beam);
        let end = path.len() - 1;
        let target = path[end];
        self.run = Some(Run {
            path: path.to_vec(),
            arc,
            target,
            end,
            beam,
            k,
            servo: None,
            judged_after: None,
            at: now,
            behind_m: MIN_CHORD_M,
            max_trail_m,
            lean_rad,
        });
        Ok(())
    }

    /// Where the tracker sees the tip relative to a point: along the image
    /// columns (m, positive when the tip has not reached it) and in all (m).
    fn tip_relative(&self, cx: &mut Context<Rig>, point: &Point3<f64>) -> Result<Option<(f64, f64)>, String> {
        let Some(Value::ImagePoint(tip)) = cx.bb.get(self.tip_px).cloned() else { return Ok(None) };
        let pose = encoder_pose(cx)?;
        let g = cx.world.drivers.probe().ok_or("no probe")?.geometry();
        let t = g.probe_to_pixel(&(pose.inverse() * point));
        let [sx, sy] = g.spacing_m;
        let (du, dv) = ((t[0] - tip[0]) * sx, (t[1] - tip[1]) * sy);
        Ok(Some((du, (du * du + dv * dv).sqrt())))
    }

    fn step(&mut self, cx: &mut Context<Rig>) -> Result<Status, String> {
        let run = self.run.as_mut().ok_or("not started")?;
        let pose = encoder_pose(cx)?;
        if let Some(after) = run.judged_after {
            let Some((frame, seen)) = verdict(cx.bb, self.frame, self.seen) else {
                return Ok(Status::Running);
            };
            if frame <= after {
                return Ok(Status::Running);
            }
            if !seen {
                // Hold: the catheter_visible guard decides when to go back.
                run.judged_after = Some(frame);
                return Ok(Status::Running);
            }
            // Seen: if it follows, this point's pose is safe; on to the next.
            let (k, at, end) = (run.k, run.at, run.end);
            let under = run.path[k];
            let trail = self.tip_relative(cx, &under)?.map(|(behind, _)| behind);
            let run = self.run.as_mut().ok_or("not started")?;
            let (max_trail_m, stall_timeout_s) = (run.max_trail_m, self.stall_timeout);
            if let Some(behind) = trail {
                run.behind_m = behind.clamp(MIN_CHORD_M, MAX_CHORD_M);
                // The tip's own progress along the path, kept across the
                // rollbacks: a tip that gains nothing for `stall_timeout`,
                // lost and found again or not, is stuck.
                let tip_arc = run.arc[k] - behind;
                let progress = self.progress.get_or_insert((tip_arc, cx.now));
                if tip_arc > progress.0 + TIP_PROGRESS_M {
                    *progress = (tip_arc, cx.now);
                }
                if cx.now - progress.1 > stall_timeout_s {
                    return Err(format!(
                        "the catheter has stopped following the magnet (stuck?): its tip, seen {:.1} mm behind the magnet's point, has not advanced for {:.0} s",
                        behind * 1e3,
                        cx.now - progress.1
                    ));
                }
                let lean = lean_for_trail(behind, max_trail_m, self.max_lean);
                let relean = (lean - run.lean_rad).abs() >= LEAN_STEP_RAD;
                if relean {
                    run.lean_rad = lean;
                }
                if behind > max_trail_m {
                    // Seen but not following: hold until it catches up (the
                    // magnet's pull on it grows with the trail), leaning
                    // over the same point as the trail grows.
                    if relean {
                        run.judged_after = None;
                        return self.move_to_point(cx, pose);
                    }
                    run.judged_after = Some(frame);
                    return Ok(Status::Running);
                }
            }
            cx.bb.set(self.safe, Value::Pose(at))?;
            let done = run.arc[k.min(end)];
            cx.bb.set(self.safe_progress, Value::Quantity(Quantity::new(done, Dim::LENGTH)))?;
            run.judged_after = None;
            // The tip may reach the target before the magnet reaches the
            // path's end (where the lumen rises toward the magnet it runs
            // ahead of it): judged once the magnet is within `max_trail` of
            // the end, never farther (a tip that far ahead would be a
            // mistaken match, not the tip).
            let (target, beyond_end, max_trail_m) = {
                let run = self.run.as_ref().ok_or("not started")?;
                (run.target, run.arc[k] - run.arc[end], run.max_trail_m)
            };
            let tip = if beyond_end >= -max_trail_m { self.tip_relative(cx, &target)? } else { None };
            if let Some((behind, off)) = tip {
                let (verdict, across) = at_target(behind, off, self.tolerance, self.max_offset);
                let seen_at = format!(
                    "the tip is seen {:.1} mm {} the target along the path and {:.1} mm off its centre line, the magnet {:.1} mm {} the path's end",
                    behind.abs() * 1e3,
                    if behind >= 0.0 { "before" } else { "beyond" },
                    across * 1e3,
                    beyond_end.abs() * 1e3,
                    if beyond_end >= 0.0 { "past" } else { "short of" }
                );
                match verdict {
                    AtTarget::Reached => {
                        cx.log(seen_at);
                        self.run = None;
                        return Ok(Status::Success);
                    }
                    AtTarget::Passed => return Err(format!("the tip has passed the target: {seen_at}")),
                    AtTarget::NotYet => {}
                }
            }
            if k >= end {
                let Some((_, off)) = tip else { return Ok(Status::Running) };
                if beyond_end >= self.max_overshoot {
                    return Err(format!(
                        "the tip is still {:.1} mm from the target with the magnet {:.0} mm past the path's end",
                        off * 1e3,
                        self.max_overshoot * 1e3
                    ));
                }
                // One step further along the path's last direction.
                let run = self.run.as_mut().ok_or("not started")?;
                let n = run.path.len();
                let dir = (run.path[n - 1] - run.path[n.saturating_sub(9)])
                    .try_normalize(1e-12)
                    .ok_or("the path has no direction at its end")?;
                let next = run.path[n - 1] + dir * self.step;
                run.path.push(next);
                let s = run.arc[n - 1] + self.step;
                run.arc.push(s);
            }
            let run = self.run.as_mut().ok_or("not started")?;
            run.k += 1;
        }
        self.move_to_point(cx, pose)
    }

    /// Servo to point k's pose; once there, judge the next frame.
    fn move_to_point(&mut self, cx: &mut Context<Rig>, pose: Isometry3<f64>) -> Result<Status, String> {
        let run = self.run.as_mut().ok_or("not started")?;
        let (height, _) = self.height.ok_or("not started")?;
        if run.servo.is_none() {
            let target = probe_pose(&run.path, &run.arc, run.k, &run.beam, height, run.behind_m, run.lean_rad);
            run.at = target;
            run.servo = Some(PoseServo::new(pose, target, self.speed, cx.now));
        }
        let servo = run.servo.as_mut().ok_or("not started")?;
        if servo.tick(cx)? {
            run.servo = None;
            let frame = verdict(cx.bb, self.frame, self.seen).map_or(0, |(f, _)| f);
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
        hold_arm(cx);
        self.run = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tip_reaches_the_target_within_the_tolerance_along_and_the_offset_across() {
        let (tol, max_off) = (1.5e-3, 2.5e-3);
        // 1 mm before it, 2 mm over its centre line (on the wall): reached.
        let (v, across) = at_target(1e-3, 5e-6f64.sqrt(), tol, max_off);
        assert_eq!(v, AtTarget::Reached);
        assert!((across - 2e-3).abs() < 1e-9, "{across}");
        // Just beyond it, likewise.
        assert_eq!(at_target(-1e-3, 5e-6f64.sqrt(), tol, max_off).0, AtTarget::Reached);
        // 3 mm before: not yet; 3 mm off the centre line: not yet either.
        assert_eq!(at_target(3e-3, 3e-3, tol, max_off).0, AtTarget::NotYet);
        assert_eq!(at_target(0.5e-3, (0.25e-6f64 + 9e-6).sqrt(), tol, max_off).0, AtTarget::NotYet);
        // 2 mm beyond, whatever the offset: passed.
        assert_eq!(at_target(-2e-3, 2e-3, tol, max_off).0, AtTarget::Passed);
        assert_eq!(at_target(-2e-3, 5e-3, tol, max_off).0, AtTarget::Passed);
    }

    #[test]
    fn the_probe_rides_over_the_path_with_the_whole_trailing_tip_in_its_plane() {
        // A path along +y that turns toward +x after 5 mm.
        let path: Vec<Point3<f64>> = (0..80)
            .map(|i| {
                let y = i as f64 * 0.25e-3;
                Point3::new(if y > 0.005 { 0.5 * (y - 0.005) } else { 0.0 }, y, -0.02)
            })
            .collect();
        let arc = arc_lengths(&path);
        let beam = Vector3::new(0.0, 0.0, -1.0);
        for k in [0, 10, 79] {
            let p = probe_pose(&path, &arc, k, &beam, 0.022, 4e-3, 0.0);
            // Over the point at the height, beam unchanged.
            let face = p.translation.vector;
            assert!((face.x - path[k].x).abs() < 1e-12 && (face.y - path[k].y).abs() < 1e-12, "{face}");
            assert!((face.z - 0.002).abs() < 1e-12);
            assert!((p.rotation * Vector3::z() - beam).norm() < 1e-9);
        }
        // On the straight part the array lies along +y.
        let straight = probe_pose(&path, &arc, 10, &beam, 0.022, 4e-3, 0.0);
        assert!((straight.rotation * Vector3::x() - Vector3::y()).norm() < 1e-9);
        // The tip trails 4 mm: its forward end 4 mm back along the path, its
        // tail TIP_LENGTH_M further. Wholly past the turn, and astride it
        // (tail in the trunk, forward end in the branch), the plane holds the
        // tail and keeps the forward end within the 1 mm the tracker needs.
        let off_plane = |k: usize, s: f64| {
            let pose = probe_pose(&path, &arc, k, &beam, 0.022, 4e-3, 0.0);
            let i = arc.partition_point(|&a| a < arc[k] - s);
            (path[i] - path[k]).dot(&(pose.rotation * Vector3::y())).abs()
        };
        for k in [79, 48] {
            let (forward, tail) = (off_plane(k, 4e-3), off_plane(k, 4e-3 + TIP_LENGTH_M));
            assert!(tail < 0.1e-3, "point {k}: the tail is {:.2} mm off the plane", tail * 1e3);
            assert!(forward < 1e-3, "point {k}: the forward end is {:.2} mm off the plane", forward * 1e3);
        }
    }

    #[test]
    fn a_lagging_tip_leans_the_probe_so_the_magnet_leads_the_imaged_point() {
        let path: Vec<Point3<f64>> = (0..80).map(|i| Point3::new(0.0, i as f64 * 0.25e-3, -0.02)).collect();
        let arc = arc_lengths(&path);
        let beam = Vector3::new(0.0, 0.0, -1.0);
        let (max_trail, max_lean) = (10e-3, 6f64.to_radians());
        assert_eq!(lean_for_trail(3e-3, max_trail, max_lean), 0.0);
        assert_eq!(lean_for_trail(-2e-3, max_trail, max_lean), 0.0);
        assert!((lean_for_trail(7.5e-3, max_trail, max_lean) - max_lean / 2.0).abs() < 1e-12);
        assert_eq!(lean_for_trail(14e-3, max_trail, max_lean), max_lean);
        let (k, height, lean) = (40, 0.022, 4f64.to_radians());
        let pose = probe_pose(&path, &arc, k, &beam, height, 4e-3, lean);
        // The beam still passes through the point, `height` from the face...
        let imaged = pose.translation.vector + pose.rotation * Vector3::z() * height;
        assert!((imaged - path[k].coords).norm() < 1e-12);
        // ...and the image plane still holds the path.
        let normal = pose.rotation * Vector3::y();
        assert!(path.iter().all(|p| (p - path[k]).dot(&normal).abs() < 1e-12));
        // The magnet, 120 mm behind the face, leads the point by (height + 120 mm) sin(lean).
        let magnet = pose * Point3::new(0.0, 0.0, -0.12);
        let lead = (magnet - path[k]).dot(&Vector3::y());
        assert!((lead - (height + 0.12) * lean.sin()).abs() < 1e-12, "{lead}");
    }
}
