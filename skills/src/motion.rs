//! Probe motion through the arm's Cartesian velocity interface: `retract`
//! (away from the skin along the beam axis) and `hold`.
//!
//! Progress is measured on the encoder pose (forward kinematics), the only
//! pose a real arm reports. Velocity commands are renewed every tick; the
//! arm's watchdog holds position if they stop (a halted skill also holds).

use nalgebra::{Isometry3, Vector3};
use sonotree_drivers::Twist;
use sonotree_engine::skill::{Manifest, ParamSpec, Registry};
use sonotree_engine::units::Dim;
use sonotree_engine::{Context, Skill, Status};

use crate::Rig;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.register(
        Manifest::new("retract", "Lift the probe off the skin along its beam axis")
            .param(
                ParamSpec::quantity("distance", Dim::LENGTH, "How far to lift")
                    .default("20 mm")
                    .range("1 mm", "200 mm"),
            )
            .param(
                ParamSpec::quantity("speed", Dim::SPEED, "Lift speed")
                    .default("10 mm/s")
                    .range("0.1 mm/s", "100 mm/s")
                    .capped_by("max_speed"),
            )
            .needs("arm"),
        |p, _| Ok(Box::new(Linear::new(p.si("distance")?, p.si("speed")?, -Vector3::z()))),
    )?;
    r.register(Manifest::new("hold", "Stop the arm and hold its position").needs("arm"), |_, _| Ok(Box::new(Hold)))
}

/// Straight-line probe motion along an axis of the probe frame.
struct Linear {
    distance_m: f64,
    speed_mps: f64,
    axis_probe: Vector3<f64>,
    start: Option<(Isometry3<f64>, Vector3<f64>, f64)>,
}

impl Linear {
    fn new(distance_m: f64, speed_mps: f64, axis_probe: Vector3<f64>) -> Self {
        Linear { distance_m, speed_mps, axis_probe, start: None }
    }

    fn progress(&self, pose: &Isometry3<f64>) -> f64 {
        match &self.start {
            Some((p0, dir, _)) => (pose.translation.vector - p0.translation.vector).dot(dir),
            None => 0.0,
        }
    }

    fn stop(&mut self, cx: &mut Context<Rig>) -> Result<f64, String> {
        let arm = cx.world.drivers.arm().ok_or("no arm")?;
        arm.hold().map_err(|e| e.to_string())?;
        let pose = arm.t_base_probe().map_err(|e| e.to_string())?;
        Ok(self.progress(&pose))
    }

    fn fail(&mut self, cx: &mut Context<Rig>, why: String) -> Status {
        cx.log(why);
        if let Some(arm) = cx.world.drivers.arm() {
            let _ = arm.hold();
        }
        self.start = None;
        Status::Failure
    }
}

impl Skill<Rig> for Linear {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm".into()) };
        match arm.t_base_probe() {
            Ok(p0) => {
                let dir = p0.rotation * self.axis_probe;
                self.start = Some((p0, dir, cx.now));
                self.tick(cx)
            }
            Err(e) => self.fail(cx, format!("cannot read the arm pose: {e}")),
        }
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some((_, dir, t0)) = self.start else { return self.fail(cx, "not started".into()) };
        let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm".into()) };
        let pose = match arm.t_base_probe() {
            Ok(p) => p,
            Err(e) => return self.fail(cx, format!("cannot read the arm pose: {e}")),
        };
        let done = self.progress(&pose);
        if done >= self.distance_m - 1e-5 {
            return match self.stop(cx) {
                Ok(_) => {
                    self.start = None;
                    Status::Success
                }
                Err(e) => self.fail(cx, e),
            };
        }
        // Three times the nominal duration (plus a second) without arriving
        // means the arm is blocked: fail rather than push on.
        if cx.now - t0 > 3.0 * self.distance_m / self.speed_mps + 1.0 {
            return self.fail(cx, format!("moved {:.1} of {:.1} mm in time", done * 1e3, self.distance_m * 1e3));
        }
        // Slow down over the last period so as not to overshoot.
        let speed = self.speed_mps.min((self.distance_m - done) / cx.period.max(1e-6));
        let twist = Twist { linear: dir * speed, angular: Vector3::zeros() };
        match cx.world.drivers.arm().map(|a| a.servo_twist(twist)) {
            Some(Ok(())) => Status::Running,
            Some(Err(e)) => self.fail(cx, format!("arm refused the motion: {e}")),
            None => self.fail(cx, "no arm".into()),
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        let _ = self.stop(cx);
        self.start = None;
    }
}

struct Hold;

impl Skill<Rig> for Hold {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match cx.world.drivers.arm().map(|a| a.hold()) {
            Some(Ok(())) => Status::Success,
            Some(Err(e)) => {
                cx.log(format!("hold: {e}"));
                Status::Failure
            }
            None => Status::Failure,
        }
    }
}
