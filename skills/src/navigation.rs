//! Moving along and across the vessel through the compliant controller's
//! set-points (see `contact::couple`): `advance` out of the image plane,
//! `center_vessel` across it (seed 002 "Vessel centering"), and the
//! condition `vessel_centered`.
//!
//! These skills never command the arm: they publish probe-frame velocities
//! on the blackboard, and measure their progress on the encoder pose.

use nalgebra::{Isometry3, Vector3};
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::{Manifest, ParamSpec, Registry};
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::{Value, ValueType};
use sonotree_engine::{Context, Skill, Status};

use crate::Rig;
use crate::contact::{FORWARD_VELOCITY, LATERAL_VELOCITY};

pub const VESSEL_CENTER: &str = "vessel_center";
pub const T_PROBE_IMAGE: &str = "t_probe_image";
pub const SCANNED: &str = "scanned";
pub const CORRECTIVE_MOVES: &str = "corrective_moves";

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    let speed = ValueType::Quantity(Dim::SPEED);
    r.register(
        Manifest::new("advance", "Move the probe out of the image plane by `step` at `speed`, in contact")
            .param(
                ParamSpec::quantity("step", Dim::LENGTH, "Distance to advance")
                    .default("1 mm")
                    .range("0.01 mm", "100 mm"),
            )
            .param(
                ParamSpec::quantity("speed", Dim::SPEED, "Advance speed")
                    .default("5 mm/s")
                    .range("0.1 mm/s", "50 mm/s")
                    .capped_by("max_speed"),
            )
            .param(
                ParamSpec::choice("direction", &["forward", "backward"], "Along +y or -y of the probe")
                    .default("forward"),
            )
            .reads_optional(SCANNED, ValueType::Quantity(Dim::LENGTH), "Distance advanced so far")
            .writes(SCANNED, ValueType::Quantity(Dim::LENGTH), "Distance advanced so far, plus this step")
            .writes(FORWARD_VELOCITY, speed, "Set-point for the compliant controller")
            .needs("arm")
            .moves_in_contact(),
        |p, ports| {
            let sign = if p.text("direction")? == "forward" { 1.0 } else { -1.0 };
            Ok(Box::new(Advance {
                step_m: p.si("step")?,
                speed_mps: p.si("speed")? * sign,
                scanned: ports.slot(SCANNED)?,
                forward: ports.slot(FORWARD_VELOCITY)?,
                start: None,
            }))
        },
    )?;
    r.register(
        Manifest::new(
            "center_vessel",
            "Move the probe across the vessel until its centre is within `until` of the image centre (seed 002, with the proposed hysteresis)",
        )
        .param(
            ParamSpec::quantity("until", Dim::PIXELS, "Stop correcting below this offset (e_thr,ad)")
                .default("20 px")
                .range("0 px", "500 px"),
        )
        .param(
            ParamSpec::quantity("speed", Dim::SPEED, "Largest lateral speed")
                .default("3 mm/s")
                .range("0.1 mm/s", "20 mm/s")
                .capped_by("max_speed"),
        )
        .param(
            ParamSpec::quantity("max_time", Dim::TIME, "Fail when not centred after this long")
                .default("10 s")
                .range("0.1 s", "120 s"),
        )
        .reads(VESSEL_CENTER, ValueType::ImagePoint, "Tracked vessel centre")
        .reads(T_PROBE_IMAGE, ValueType::Pose, "Image frame in the probe frame (calibrate_probe)")
        .reads_optional(CORRECTIVE_MOVES, ValueType::Quantity(Dim::NONE), "Corrective moves so far")
        .writes(CORRECTIVE_MOVES, ValueType::Quantity(Dim::NONE), "Corrective moves so far, plus this one")
        .writes(LATERAL_VELOCITY, speed, "Set-point for the compliant controller")
        .needs("probe")
        .moves_in_contact(),
        |p, ports| {
            Ok(Box::new(CenterVessel {
                until_px: p.si("until")?,
                speed_mps: p.si("speed")?,
                max_time_s: p.si("max_time")?,
                center: ports.slot(VESSEL_CENTER)?,
                calib: ports.slot(T_PROBE_IMAGE)?,
                moves: ports.slot(CORRECTIVE_MOVES)?,
                lateral: ports.slot(LATERAL_VELOCITY)?,
                started_s: 0.0,
            }))
        },
    )?;
    r.register(
        Manifest::new(
            "vessel_centered",
            "Holds while the tracked vessel centre is within `tolerance` of the image centre (e_thr)",
        )
        .param(
            ParamSpec::quantity("tolerance", Dim::PIXELS, "Largest offset e_thr")
                .default("50 px")
                .range("0 px", "500 px"),
        )
        .reads(VESSEL_CENTER, ValueType::ImagePoint, "Tracked vessel centre")
        .needs("probe")
        .condition()
        .measures("vessel off centre by"),
        |p, ports| {
            Ok(Box::new(VesselCentered {
                tolerance_px: p.si("tolerance")?,
                center: ports.slot(VESSEL_CENTER)?,
                last_px: 0.0,
            }))
        },
    )
}

fn publish(cx: &mut Context<Rig>, slot: Slot, v_mps: f64) {
    // Declared as a speed by the manifest: cannot be refused.
    let _ = cx.bb.set(slot, Value::Quantity(Quantity::new(v_mps, Dim::SPEED)));
}

/// Offset of the vessel from the image's centre column, px (positive right).
fn offset_px(cx: &mut Context<Rig>, center: Slot) -> Option<f64> {
    let Some(Value::ImagePoint([u, _])) = cx.bb.get(center).cloned() else { return None };
    let width = cx.world.drivers.probe()?.geometry().width_px as f64;
    Some(u - (width - 1.0) / 2.0)
}

struct Advance {
    step_m: f64,
    /// Signed: negative is backward.
    speed_mps: f64,
    scanned: Slot,
    forward: Slot,
    /// Start position, direction (base frame) and time.
    start: Option<(Vector3<f64>, Vector3<f64>, f64)>,
}

impl Advance {
    fn probe_pose(cx: &mut Context<Rig>) -> Result<Isometry3<f64>, String> {
        let arm = cx.world.drivers.arm().ok_or("no arm")?;
        arm.t_base_probe().map_err(|e| format!("cannot read the arm pose: {e}"))
    }

    fn progress(&self, pose: &Isometry3<f64>) -> f64 {
        self.start.map(|(p0, dir, _)| (pose.translation.vector - p0).dot(&dir)).unwrap_or(0.0)
    }

    fn finish(&mut self, cx: &mut Context<Rig>) {
        publish(cx, self.forward, 0.0);
        if let Ok(pose) = Self::probe_pose(cx) {
            let done = self.progress(&pose);
            let so_far = cx.bb.get(self.scanned).and_then(Value::as_quantity).map(|q| q.si).unwrap_or(0.0);
            let _ = cx.bb.set(self.scanned, Value::Quantity(Quantity::new(so_far + done, Dim::LENGTH)));
        }
        self.start = None;
    }
}

impl Skill<Rig> for Advance {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        match Self::probe_pose(cx) {
            Ok(p) => {
                let dir = p.rotation * Vector3::y() * self.speed_mps.signum();
                self.start = Some((p.translation.vector, dir, cx.now));
                self.tick(cx)
            }
            Err(e) => {
                cx.log(format!("advance: {e}"));
                Status::Failure
            }
        }
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some((_, _, t0)) = self.start else { return Status::Failure };
        let pose = match Self::probe_pose(cx) {
            Ok(p) => p,
            Err(e) => {
                cx.log(format!("advance: {e}"));
                self.finish(cx);
                return Status::Failure;
            }
        };
        let done = self.progress(&pose);
        if done >= self.step_m - 1e-5 {
            self.finish(cx);
            return Status::Success;
        }
        let speed = self.speed_mps.abs();
        if cx.now - t0 > 3.0 * self.step_m / speed + 1.0 {
            cx.log(format!(
                "advance: moved {:.2} of {:.2} mm in time; is `couple` running to carry out the motion?",
                done * 1e3,
                self.step_m * 1e3
            ));
            self.finish(cx);
            return Status::Failure;
        }
        // Slow down over the last period so as not to overshoot the step.
        let v = speed.min((self.step_m - done) / cx.period.max(1e-6)) * self.speed_mps.signum();
        publish(cx, self.forward, v);
        Status::Running
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        self.finish(cx);
    }
}

/// Seed 002 "Vessel centering": a corrective move across the vessel. Used
/// after `vessel_centered { tolerance: e_thr }` fails, it moves until the
/// offset is below `until` = e_thr,ad; with `until` = e_thr it behaves as
/// the paper's study (stop as soon as below the threshold), with a smaller
/// `until` it is the hysteresis the paper proposes as future work.
struct CenterVessel {
    until_px: f64,
    speed_mps: f64,
    max_time_s: f64,
    center: Slot,
    calib: Slot,
    moves: Slot,
    lateral: Slot,
    started_s: f64,
}

/// Lateral speed per metre of offset, 1/s (a proportional approach that
/// slows down as the vessel nears the centre).
const CENTERING_GAIN: f64 = 1.5;

impl Skill<Rig> for CenterVessel {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.started_s = cx.now;
        let n = cx.bb.get(self.moves).and_then(Value::as_quantity).map(|q| q.si).unwrap_or(0.0);
        let _ = cx.bb.set(self.moves, Value::Quantity(Quantity::plain(n + 1.0)));
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(e_px) = offset_px(cx, self.center) else {
            cx.log("center_vessel: no tracked vessel centre or no probe");
            publish(cx, self.lateral, 0.0);
            return Status::Failure;
        };
        if e_px.abs() <= self.until_px {
            publish(cx, self.lateral, 0.0);
            return Status::Success;
        }
        if cx.now - self.started_s > self.max_time_s {
            cx.log(format!("center_vessel: still {e_px:.0} px off centre after {:.1} s", self.max_time_s));
            publish(cx, self.lateral, 0.0);
            return Status::Failure;
        }
        let Some(Value::Pose(t_probe_image)) = cx.bb.get(self.calib).cloned() else {
            cx.log("center_vessel: the probe is not calibrated (run calibrate_probe first)");
            publish(cx, self.lateral, 0.0);
            return Status::Failure;
        };
        let Some(spacing) = cx.world.drivers.probe().map(|p| p.geometry().spacing_m[0]) else {
            return Status::Failure;
        };
        // The vessel sits at +e along the image x axis; move the probe there.
        let toward = t_probe_image.rotation * Vector3::x() * (e_px * spacing);
        let v = (toward.x * CENTERING_GAIN).clamp(-self.speed_mps, self.speed_mps);
        publish(cx, self.lateral, v);
        Status::Running
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        publish(cx, self.lateral, 0.0);
    }
}

struct VesselCentered {
    tolerance_px: f64,
    center: Slot,
    last_px: f64,
}

impl Skill<Rig> for VesselCentered {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match offset_px(cx, self.center) {
            Some(e) => {
                self.last_px = e.abs();
                if self.last_px <= self.tolerance_px { Status::Success } else { Status::Failure }
            }
            None => {
                self.last_px = f64::NAN;
                Status::Failure
            }
        }
    }

    fn measurement(&self) -> Option<sonotree_engine::event::Measurement> {
        Some(sonotree_engine::event::Measurement {
            measured: Quantity::new(self.last_px, Dim::PIXELS),
            limit: Quantity::new(self.tolerance_px, Dim::PIXELS),
        })
    }
}
