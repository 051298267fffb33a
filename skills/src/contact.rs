//! Making contact: `approach` moves the probe along its beam axis until the
//! measured contact force reaches a target, then holds. The force-regulated
//! coupling of seed 002 (eq. 7) builds on this in `couple`.

use nalgebra::Vector3;
use sonotree_drivers::Twist;
use sonotree_engine::skill::{Manifest, ParamSpec, Registry};
use sonotree_engine::units::Dim;
use sonotree_engine::{Context, Skill, Status};

use crate::Rig;
use crate::safety::contact_force_n;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.register(
        Manifest::new("approach", "Move the probe along its beam until the contact force reaches `force`, then hold")
            .param(
                ParamSpec::quantity("force", Dim::FORCE, "Contact force to reach")
                    .default("3 N")
                    .range("0.2 N", "20 N")
                    .capped_by("max_force"),
            )
            .param(
                ParamSpec::quantity("speed", Dim::SPEED, "Approach speed")
                    .default("2 mm/s")
                    .range("0.1 mm/s", "20 mm/s")
                    .capped_by("max_speed"),
            )
            .param(
                ParamSpec::quantity("max_travel", Dim::LENGTH, "Give up after moving this far without contact")
                    .default("30 mm")
                    .range("1 mm", "200 mm"),
            )
            .needs("arm")
            .moves_in_contact(),
        |p, _| {
            Ok(Box::new(Approach {
                force_n: p.si("force")?,
                speed_mps: p.si("speed")?,
                max_travel_m: p.si("max_travel")?,
                start: None,
            }))
        },
    )
}

struct Approach {
    force_n: f64,
    speed_mps: f64,
    max_travel_m: f64,
    /// Start position and beam direction, base frame.
    start: Option<(Vector3<f64>, Vector3<f64>)>,
}

impl Approach {
    fn fail(&mut self, cx: &mut Context<Rig>, why: String) -> Status {
        cx.log(format!("approach: {why}"));
        if let Some(a) = cx.world.drivers.arm() {
            let _ = a.hold();
        }
        self.start = None;
        Status::Failure
    }
}

impl Skill<Rig> for Approach {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm".into()) };
        match arm.t_base_probe() {
            Ok(p) => {
                self.start = Some((p.translation.vector, p.rotation * Vector3::z()));
                self.tick(cx)
            }
            Err(e) => self.fail(cx, format!("cannot read the arm pose: {e}")),
        }
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some((p0, beam)) = self.start else { return self.fail(cx, "not started".into()) };
        let force = match contact_force_n(cx.world) {
            Ok(f) => f,
            Err(e) => return self.fail(cx, e),
        };
        if force >= self.force_n {
            return match cx.world.drivers.arm().map(|a| a.hold()) {
                Some(Ok(())) => {
                    self.start = None;
                    Status::Success
                }
                Some(Err(e)) => self.fail(cx, e.to_string()),
                None => self.fail(cx, "no arm".into()),
            };
        }
        let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm".into()) };
        let travelled = match arm.t_base_probe() {
            Ok(p) => (p.translation.vector - p0).dot(&beam),
            Err(e) => return self.fail(cx, format!("cannot read the arm pose: {e}")),
        };
        if travelled > self.max_travel_m {
            return self.fail(cx, format!("no contact after {:.1} mm", travelled * 1e3));
        }
        // Slow down as the force builds so as not to overshoot the target:
        // full speed in free space, a fifth of it at the target.
        let scale = 1.0 - 0.8 * (force / self.force_n).clamp(0.0, 1.0);
        let twist = Twist { linear: beam * self.speed_mps * scale, angular: Vector3::zeros() };
        match arm.servo_twist(twist) {
            Ok(()) => Status::Running,
            Err(e) => self.fail(cx, format!("arm refused the motion: {e}")),
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        if let Some(a) = cx.world.drivers.arm() {
            let _ = a.hold();
        }
        self.start = None;
    }
}
