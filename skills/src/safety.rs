//! Safety conditions used as guards: contact force below a limit, contact
//! kept, fresh frames, live drivers (DESIGN "Safety model": stale, missing
//! or non-finite data is a guard violation, not a crash).
//!
//! The contact force is the magnitude of the external force on the probe,
//! from a force sensor when the rig has one, else from the arm's joint-torque
//! estimate (as on the KUKA iiwa of seed 002). A missing, silent or
//! non-finite reading violates the guard: no data is never "safe".

use sonotree_drivers::DriverError;
use sonotree_engine::blackboard::Slot;
use sonotree_engine::event::Measurement;
use sonotree_engine::skill::Registry;
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Context, Declared, Skill, Status};

/// The zeroed FSR reading, written by `fsr_below`.
pub const FSR_FORCE: &str = "fsr_force";
/// The FSR's offset measured off the tissue by `zero_fsr`.
pub const FSR_ZERO: &str = "fsr_zero";

use crate::Rig;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<ForceBelow>()?;
    r.add::<InContact>()?;
    r.add::<FramesFresh>()?;
    r.add::<DriversAlive>()?;
    r.add::<FsrBelow>()?;
    r.add::<ZeroFsr>()
}

/// The FSR's newest reading, N, or why there is none.
fn fsr_n(rig: &mut Rig) -> Result<f64, String> {
    let fsr = rig.drivers.fsr().ok_or("the rig has no FSR")?;
    fsr.force().map(|r| r.force_n).map_err(|e| e.to_string())
}

/// Holds while the force-sensitive resistor, less its zero offset, reads below `max` (seed 003's force limit)
///
/// A missing, silent or non-finite reading violates it.
#[derive(Declared)]
#[skill(name = "fsr_below", needs = "fsr", guards_against = moves_in_contact, measures = "FSR force")]
struct FsrBelow {
    /// Largest allowed FSR force
    #[param(unit = FORCE, range("0 N", "50 N"), capped_by = "max_force")]
    max: f64,
    /// The offset zero_fsr measured
    #[read(name = FSR_ZERO, ty = ValueType::Quantity(Dim::FORCE), optional)]
    zero: Slot,
    /// The zeroed reading
    #[write(name = FSR_FORCE, ty = ValueType::Quantity(Dim::FORCE))]
    force: Slot,
    last_n: f64,
}

impl Skill<Rig> for FsrBelow {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let zero = cx.bb.get(self.zero).and_then(Value::as_quantity).map_or(0.0, |q| q.si);
        match fsr_n(cx.world) {
            Ok(f) => {
                self.last_n = f - zero;
                // Declared as a force: no refusal.
                let _ = cx.bb.set(self.force, Value::Quantity(Quantity::new(self.last_n, Dim::FORCE)));
                if self.last_n < self.max { Status::Success } else { Status::Failure }
            }
            Err(why) => {
                self.last_n = f64::NAN;
                cx.log(format!("fsr_below: {why}"));
                Status::Failure
            }
        }
    }

    fn measurement(&self) -> Option<Measurement> {
        Some(Measurement {
            measured: Quantity::new(self.last_n, Dim::FORCE),
            limit: Quantity::new(self.max, Dim::FORCE),
        })
    }
}

/// Measure the FSR's offset with the probe off the tissue (seed 003: FSRs drift; zero before each scan)
#[derive(Declared)]
#[skill(name = "zero_fsr", needs = "fsr")]
struct ZeroFsr {
    /// Average the readings this long
    #[param(unit = TIME, default = "500 ms", range("10 ms", "10 s"))]
    duration: f64,
    /// Fail above this offset: the probe is touching something
    #[param(unit = FORCE, default = "1 N", range("0 N", "10 N"))]
    max_offset: f64,
    /// The FSR's offset
    #[write(name = FSR_ZERO, ty = ValueType::Quantity(Dim::FORCE))]
    zero: Slot,
    readings: Vec<f64>,
    started_s: f64,
}

impl Skill<Rig> for ZeroFsr {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.readings.clear();
        self.started_s = cx.now;
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match fsr_n(cx.world) {
            Ok(f) => self.readings.push(f),
            Err(why) => {
                cx.log(format!("zero_fsr: {why}"));
                return Status::Failure;
            }
        }
        if cx.now - self.started_s + 1e-9 < self.duration {
            return Status::Running;
        }
        let offset = self.readings.iter().sum::<f64>() / self.readings.len() as f64;
        if offset.abs() > self.max_offset {
            cx.log(format!(
                "zero_fsr: the FSR reads {offset:.2} N off the tissue (limit {:.2} N): is the probe touching?",
                self.max_offset
            ));
            return Status::Failure;
        }
        let _ = cx.bb.set(self.zero, Value::Quantity(Quantity::new(offset, Dim::FORCE)));
        Status::Success
    }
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

/// Holds while the contact force on the probe stays below `max`
#[derive(Declared)]
#[skill(name = "force_below", guards_against = moves_in_contact, measures = "contact force")]
struct ForceBelow {
    /// Largest allowed contact force
    #[param(unit = FORCE, range("0 N", "50 N"), capped_by = "max_force")]
    max: f64,
    last_n: f64,
}

impl Skill<Rig> for ForceBelow {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match contact_force_n(cx.world) {
            Ok(f) if f < self.max => {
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
            limit: Quantity::new(self.max, Dim::FORCE),
        })
    }
}

/// Holds while the contact force stays at or above `min` (the probe is on the skin)
#[derive(Declared)]
#[skill(name = "in_contact", condition, measures = "contact force")]
struct InContact {
    /// Smallest force that counts as contact
    #[param(unit = FORCE, default = "1 N", range("0 N", "20 N"))]
    min: f64,
    last_n: f64,
}

impl Skill<Rig> for InContact {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        self.last_n = contact_force_n(cx.world).unwrap_or(f64::NAN);
        // NaN compares false: no reading is no contact.
        if self.last_n >= self.min { Status::Success } else { Status::Failure }
    }

    fn measurement(&self) -> Option<Measurement> {
        Some(Measurement {
            measured: Quantity::new(self.last_n, Dim::FORCE),
            limit: Quantity::new(self.min, Dim::FORCE),
        })
    }
}

/// Holds while the probe delivers new B-mode frames; fails after `max_gap` without one
///
/// Watches the B-mode frame sequence number: a frame is new when its number
/// changed. Measured: the time since the last new frame (seed 002 scans at
/// 25 Hz B-mode, so the 200 ms default is five frame periods).
#[derive(Declared)]
#[skill(name = "frames_fresh", needs = "probe", condition, measures = "no new frame for")]
struct FramesFresh {
    /// Longest time without a new frame
    #[param(unit = TIME, default = "200 ms", range("1 ms", "10 s"))]
    max_gap: f64,
    last_seq: Option<u64>,
    /// When the last new frame came (from the first tick when none came yet).
    last_new_s: Option<f64>,
    gap_s: f64,
}

impl Skill<Rig> for FramesFresh {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        // The gap counts from the first tick when no frame came yet. The
        // instance keeps its state across ticks: guard conditions are
        // restarted every tick, but `start` is `tick` here.
        let mut last_new_s = *self.last_new_s.get_or_insert(cx.now);
        let stamp = match cx.world.drivers.probe() {
            Some(p) => p.latest_bmode_stamp(),
            None => Err(DriverError::NotAvailable { device: "probe", what: "B-mode" }),
        };
        match stamp {
            Ok(s) if self.last_seq != Some(s.seq) => {
                self.last_seq = Some(s.seq);
                last_new_s = cx.now;
                self.last_new_s = Some(cx.now);
            }
            Ok(_) => {}
            // A silent scanner is the same as no new frame; the gap grows.
            Err(DriverError::Silent { .. }) => {}
            Err(_) => {
                self.gap_s = f64::INFINITY;
                return Status::Failure;
            }
        }
        self.gap_s = cx.now - last_new_s;
        if self.gap_s <= self.max_gap { Status::Success } else { Status::Failure }
    }

    fn measurement(&self) -> Option<Measurement> {
        Some(Measurement {
            measured: Quantity::new(self.gap_s, Dim::TIME),
            limit: Quantity::new(self.max_gap, Dim::TIME),
        })
    }
}

/// Holds while every device of the rig answers with finite data
///
/// Asks every device of the rig for a reading; any error (silent driver,
/// non-finite value) fails the condition, with the reason in the log.
#[derive(Declared)]
#[skill(name = "drivers_alive", condition)]
struct DriversAlive;

impl DriversAlive {
    fn first_problem(rig: &mut Rig) -> Option<DriverError> {
        let d = &mut rig.drivers;
        if let Some(a) = d.arm()
            && let Err(e) = a.joint_positions()
        {
            return Some(e);
        }
        if let Some(p) = d.probe()
            && let Err(e) = p.latest_bmode_stamp()
        {
            return Some(e);
        }
        if let Some(f) = d.force()
            && let Err(e) = f.wrench()
        {
            return Some(e);
        }
        if let Some(f) = d.fsr()
            && let Err(e) = f.force()
        {
            return Some(e);
        }
        if let Some(i) = d.imu()
            && let Err(e) = i.reading()
        {
            return Some(e);
        }
        // Seed 004's marking rig (the camera and the landmark frame answer
        // on request only: a dead one fails the skill that asks).
        if let Some(a) = d.tool_arm()
            && let Err(e) = a.joint_positions()
        {
            return Some(e);
        }
        if let Some(i) = d.tool_imu()
            && let Err(e) = i.reading()
        {
            return Some(e);
        }
        if let Some(esu) = d.esu()
            && let Err(e) = esu.reading()
        {
            return Some(e);
        }
        None
    }
}

impl Skill<Rig> for DriversAlive {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match Self::first_problem(cx.world) {
            None => Status::Success,
            Some(e) => {
                cx.log(format!("drivers_alive: {e}"));
                Status::Failure
            }
        }
    }
}
