//! sonotree-skills: the skills procedures compose, one module per family.
//! Skills act through the driver traits of `sonotree-drivers` and never see
//! which backend (simulator, IPC, replay) serves them, nor any ground truth.

pub mod calibration;
pub mod catheter;
pub mod contact;
pub mod following;
pub mod kinematics;
pub mod marking;
pub mod motion;
pub mod navigation;
pub mod perception;
pub mod planning;
pub mod safety;

/// docs/adding-a-skill.md's worked example, compiled and run as a doctest.
#[cfg(doctest)]
#[doc = include_str!("../../docs/adding-a-skill.md")]
pub struct AddingASkill;

use sonotree_drivers::Drivers;
use sonotree_engine::Registry;

/// The world skills act on: the rig's drivers.
pub struct Rig {
    pub drivers: Box<dyn Drivers>,
}

impl Rig {
    pub fn new(drivers: Box<dyn Drivers>) -> Self {
        Rig { drivers }
    }
}

/// A rig with no devices: runs procedures made of engine built-ins only.
pub struct NoDevices {
    t_s: f64,
}

impl NoDevices {
    pub fn rig() -> Rig {
        Rig::new(Box::new(NoDevices { t_s: 0.0 }))
    }
}

impl Drivers for NoDevices {
    fn step(&mut self, dt: f64) {
        self.t_s += dt;
    }
    fn time_s(&self) -> f64 {
        self.t_s
    }
    fn capabilities(&self) -> Vec<&'static str> {
        vec![]
    }
}

type Family = fn(&mut Registry<Rig>) -> Result<(), String>;

/// Each family's registration, one per module.
const FAMILIES: [Family; 11] = [
    safety::register,
    calibration::register,
    contact::register,
    kinematics::register,
    motion::register,
    navigation::register,
    following::register,
    perception::register,
    planning::register,
    catheter::register,
    marking::register,
];

/// Every skill of sonotree.
pub fn registry() -> Registry<Rig> {
    let mut r = Registry::new();
    for f in FAMILIES {
        // A registration error is a bug in a manifest of this crate; the
        // test `every_manifest_registers` makes sure none ships.
        if let Err(e) = f(&mut r) {
            eprintln!("internal error: {e}");
        }
    }
    r
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_manifest_registers() {
        let mut r = sonotree_engine::Registry::new();
        for f in super::FAMILIES {
            f(&mut r).unwrap();
        }
        assert_eq!(r.names().count(), 50, "{:?}", r.names().collect::<Vec<_>>());
    }
}
