//! Safety conditions used as guards: contact force below a limit.
//!
//! The contact force is the magnitude of the external force on the probe,
//! from a force sensor when the rig has one, else from the arm's joint-torque
//! estimate (as on the KUKA iiwa of seed 002). A missing, silent or
//! non-finite reading violates the guard: no data is never "safe".

use sonotree_engine::event::Measurement;
use sonotree_engine::skill::{Hazard, Manifest, ParamSpec, Params, Ports, Registry};
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::{Context, Skill, Status};

use crate::Rig;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.register(
        Manifest::new("force_below", "Holds while the contact force on the probe stays below `max`")
            .param(
                ParamSpec::quantity("max", Dim::FORCE, "Largest allowed contact force")
                    .range("0 N", "50 N")
                    .capped_by("max_force"),
            )
            .guards_against(Hazard::MovesInContact),
        ForceBelow::create,
    )
}

/// Magnitude of the contact force, in N, or why there is none.
pub fn contact_force_n(rig: &mut Rig) -> Result<f64, String> {
    let d = &mut rig.drivers;
    let wrench = if let Some(f) = d.force() {
        f.wrench()
    } else if let Some(a) = d.arm() {
        a.external_wrench()
    } else {
        return Err("the rig has neither a force sensor nor an arm".into());
    };
    wrench.map(|w| w.wrench_base.force.norm()).map_err(|e| e.to_string())
}

pub struct ForceBelow {
    max_n: f64,
    last_n: f64,
}

impl ForceBelow {
    fn create(p: &Params, _: &Ports) -> Result<Box<dyn Skill<Rig>>, String> {
        Ok(Box::new(ForceBelow { max_n: p.si("max")?, last_n: 0.0 }))
    }
}

impl Skill<Rig> for ForceBelow {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match contact_force_n(cx.world) {
            Ok(f) if f < self.max_n => {
                self.last_n = f;
                Status::Success
            }
            Ok(f) => {
                self.last_n = f;
                Status::Failure
            }
            Err(why) => {
                self.last_n = f64::NAN;
                cx.log(format!("force_below: {why}"));
                Status::Failure
            }
        }
    }

    fn measurement(&self) -> Option<Measurement> {
        Some(Measurement {
            measured: Quantity::new(self.last_n, Dim::FORCE),
            limit: Quantity::new(self.max_n, Dim::FORCE),
        })
    }
}
