//! Probe calibration, seed 002 "System calibration", eq. 1-6:
//! bT_vol = bT_f fT_p pT_vol, with the simplified pT_vol,smp.
//!
//! bT_f comes from the encoders, fT_p from the probe holder's CAD (the arm
//! driver's `t_flange_probe`), and pT_vol,smp from the scanner's image size
//! and spacing, "assuming that the volume is located in the center under the
//! probe" (eq. 6), with the one unknown, the sign relating the image's x
//! axis to the probe's transverse axis, found as the paper does: move the
//! probe a small distance transversely and see which way the tracked vessel
//! moves in the image. For the 2D probe of this rig the transverse axis is
//! the probe's x (the array); the paper's 3D probe uses p_y for the same
//! test (R_1 / R_2 of the paper).
//!
//! A patient drifting about as fast as the test move (2-3 mm of drift with
//! periods down to 5 s) can shift the vessel more than the move does, both
//! ways within one out-and-back, and the displacement then reads the wrong
//! sign or none (campaign B patients 8, 33, 140, 155). So each start and stop
//! of the test moves is also read as `center_vessel` reads its own (see
//! [`crate::navigation::kink`]): the step of the vessel's image velocity
//! against the probe's, which drift does not fake. When a tracker gives a
//! fix every frame and those steps agree clearly, they decide the sign; a
//! tracker too sparse for a velocity (the paper's Doppler, once a
//! heartbeat) gets the paper's displacement test unchanged.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::Registry;
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Context, Declared, Skill, Status};

use crate::Rig;
use crate::contact::LATERAL_VELOCITY;
use crate::navigation::{
    FLIP_LLR, IMAGE_X_LOG_ODDS, MOVING_WINDOW_S, SPIN_UP_S, T_PROBE_IMAGE, VESSEL_CENTER, kink, new_fix,
};

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<KnownCalibration>()?;
    r.add::<Calibrate>()
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Next {
    Out,
    Measure,
    Done,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Settle {
        until_s: f64,
        next: Next,
    },
    /// Moving by `dir` (+1 out, -1 back) until `distance` from the start.
    Move {
        dir: f64,
        target_m: f64,
    },
}

impl Default for Phase {
    fn default() -> Self {
        Phase::Settle { until_s: 0.0, next: Next::Out }
    }
}

/// Find the image frame in the probe frame (seed 002 eq. 1-6) with a small transverse move while tracking the vessel
#[derive(Declared)]
#[skill(name = "calibrate_probe", needs = "arm", needs = "probe", moves_in_contact)]
struct Calibrate {
    /// Transverse test move
    #[param(unit = LENGTH, default = "4 mm", range("0.5 mm", "20 mm"))]
    distance: f64,
    /// Speed of the test move
    ///
    /// Slow enough that the paper's Doppler tracker, which sees the artery
    /// once a heartbeat, updates during the move and its settle (at 5 mm/s
    /// it often held a stale position: measured).
    #[param(unit = SPEED, default = "2 mm/s", range("0.1 mm/s", "20 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// Wait after each move so the tracker sees new frames
    #[param(unit = TIME, default = "400 ms", range("0 s", "5 s"))]
    settle: f64,
    /// Tracked vessel centre
    #[read(name = VESSEL_CENTER, ty = ValueType::ImagePoint)]
    center: Slot,
    /// Image frame (top-left pixel corner) in the probe frame: pT_vol,smp
    #[write(name = T_PROBE_IMAGE, ty = ValueType::Pose)]
    out: Slot,
    /// Evidence of the test moves' starts and stops for image x along +probe x (log-likelihood ratio)
    #[write(name = IMAGE_X_LOG_ODDS, ty = ValueType::Quantity(Dim::NONE))]
    evidence: Slot,
    /// Set-point for the compliant controller
    #[write(name = LATERAL_VELOCITY, ty = ValueType::Quantity(Dim::SPEED))]
    lateral: Slot,
    /// Set by `start`, as is every field below.
    phase: Phase,
    /// Vessel column before the move, after it, and its change by the move.
    u0: f64,
    u1: f64,
    du: f64,
    /// Out-and-back tests so far and the sum of their shifts.
    tests: u32,
    sum_du: f64,
    /// Probe position at the start and the transverse axis (base frame).
    x0: Vector3<f64>,
    axis: Vector3<f64>,
    /// When the current settle or move began, s.
    since_s: f64,
    /// The last tracked centre seen, to take each new fix once.
    last_seen: Option<[f64; 2]>,
    /// New fixes (t, column) of the current settle, and (t, column, probe x
    /// m) of the current or last leg, past the controller's spin-up.
    still: Vec<(f64, f64)>,
    leg: Vec<(f64, f64, f64)>,
    /// The current leg's start has been read.
    leg_judged: bool,
    /// Log-likelihood ratio of "image x along +probe x" from the starts and
    /// stops read so far, and how many.
    llr: f64,
    kinks: u32,
}

/// Smallest image shift that decides the sign, px.
const MIN_SHIFT_PX: f64 = 2.0;

/// Out-and-back tests averaged at most when the patient's motion blurs them.
const MAX_TESTS: u32 = 3;

impl Calibrate {
    fn set_speed(&self, cx: &mut Context<Rig>, v: f64) {
        let _ = cx.bb.set(self.lateral, Value::Quantity(Quantity::new(v, Dim::SPEED)));
    }

    fn vessel_u(&self, cx: &Context<Rig>) -> Option<f64> {
        match cx.bb.get(self.center) {
            Some(Value::ImagePoint([u, _])) => Some(*u),
            _ => None,
        }
    }

    /// Record a new fix of the tracker, outside the spin-up after a start
    /// or stop (the first settle follows no move and is taken whole).
    fn sample(&mut self, cx: &mut Context<Rig>) {
        let Some(c) = new_fix(cx, self.center, &mut self.last_seen) else { return };
        let first = self.tests == 0 && matches!(self.phase, Phase::Settle { next: Next::Out, .. });
        if cx.now < self.since_s + SPIN_UP_S && !first {
            return;
        }
        match self.phase {
            Phase::Settle { .. } => self.still.push((cx.now, c[0])),
            Phase::Move { .. } => {
                let Some(Ok(p)) = cx.world.drivers.arm().map(|a| a.t_base_probe()) else { return };
                self.leg.push((cx.now, c[0], (p.translation.vector - self.x0).dot(&self.axis)));
            }
        }
    }

    /// Read one start (the leg's first window) or stop (its last).
    fn read_kink(&mut self, cx: &mut Context<Rig>, start: bool) {
        let Some(spacing) = cx.world.drivers.probe().map(|p| p.geometry().spacing_m[0]) else { return };
        let (Some(first), Some(last)) = (self.leg.first(), self.leg.last()) else { return };
        let (t0, t1) = (first.0, last.0);
        let window: Vec<_> = self
            .leg
            .iter()
            .copied()
            .filter(|m| if start { m.0 <= t0 + MOVING_WINDOW_S } else { m.0 >= t1 - MOVING_WINDOW_S })
            .collect();
        if let Some(k) = kink(&self.still, &window, spacing) {
            self.llr += k.llr;
            self.kinks += 1;
        }
    }

    /// Stop, and publish the calibration of `sign` (+1: image x along +probe
    /// x) with the evidence its starts and stops gave (whatever decided the
    /// sign) for `center_vessel` to go on from; false without a probe.
    fn publish(&mut self, cx: &mut Context<Rig>, sign: f64) -> bool {
        self.set_speed(cx, 0.0);
        let Some(t) = self.result(cx, sign) else { return false };
        let _ = cx.bb.set(self.out, Value::Pose(t));
        let _ = cx.bb.set(self.evidence, Value::Quantity(Quantity::plain(self.llr)));
        true
    }

    fn fail(&mut self, cx: &mut Context<Rig>, why: &str) -> Status {
        self.set_speed(cx, 0.0);
        cx.log(format!("calibrate_probe: {why}"));
        Status::Failure
    }

    /// The sign read from the starts and stops (`sign` +1: image x along
    /// +probe x), whatever the displacement test says.
    fn conclude(&mut self, cx: &mut Context<Rig>, sign: f64, out: f64, back: f64) -> Status {
        if !self.publish(cx, sign) {
            return self.fail(cx, "no probe geometry");
        }
        let disagrees =
            if (self.du < 0.0) != (sign > 0.0) { " (the patient's motion outweighed the move)" } else { "" };
        cx.log(format!(
            "calibrate_probe: image x along {}probe x, from the vessel's velocity at {} starts and stops of \
             the test moves (log-odds {:.1}); the displacement read {:.1} px ({out:.1} px out, {back:.1} px back){disagrees}",
            if sign > 0.0 { "+" } else { "-" },
            self.kinks,
            self.llr.abs(),
            self.du,
        ));
        Status::Success
    }

    /// Eq. 3-6 for a 2D image: the image x axis is +-probe x (the sign from
    /// the test move), image y is the probe's beam (z), and the origin is the
    /// top-left pixel corner, half the image width off the probe centre.
    /// `sign` is +1 for image x along +probe x. Moving the probe by +x
    /// (probe) moves a fixed vessel by -x in the probe frame: with the image
    /// x along +probe x the vessel's column decreases.
    fn result(&self, cx: &mut Context<Rig>, sign: f64) -> Option<Isometry3<f64>> {
        let g = cx.world.drivers.probe()?.geometry();
        let x = Vector3::x() * sign;
        let y = Vector3::z();
        let z = x.cross(&y);
        let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let origin = Translation3::new(-sign * g.width_m / 2.0, 0.0, 0.0);
        Some(Isometry3::from_parts(origin, UnitQuaternion::from_rotation_matrix(&r)))
    }
}

impl Skill<Rig> for Calibrate {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm") };
        match arm.t_base_probe() {
            Ok(p) => {
                self.x0 = p.translation.vector;
                self.axis = p.rotation * Vector3::x();
            }
            Err(e) => return self.fail(cx, &format!("cannot read the arm pose: {e}")),
        }
        self.phase = Phase::Settle { until_s: cx.now + self.settle, next: Next::Out };
        (self.tests, self.sum_du) = (0, 0.0);
        (self.since_s, self.last_seen, self.leg_judged, self.llr, self.kinks) = (cx.now, None, false, 0.0, 0);
        self.still.clear();
        self.leg.clear();
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        self.sample(cx);
        match self.phase {
            Phase::Settle { until_s, next } => {
                if cx.now < until_s {
                    return Status::Running;
                }
                let Some(u) = self.vessel_u(cx) else { return self.fail(cx, "no tracked vessel to calibrate on") };
                // The last leg's stop; the settle's fixes then serve the
                // next leg's start.
                if !self.leg.is_empty() {
                    self.read_kink(cx, false);
                }
                (self.leg_judged, self.since_s) = (false, cx.now);
                self.leg.clear();
                match next {
                    Next::Out => {
                        self.u0 = u;
                        self.phase = Phase::Move { dir: 1.0, target_m: self.distance };
                    }
                    Next::Measure => {
                        self.u1 = u;
                        self.phase = Phase::Move { dir: -1.0, target_m: 0.0 };
                    }
                    Next::Done => {
                        // Out and back: the patient's own motion over the
                        // test (a drift) shifts both legs the same way, the
                        // probe's move opposite ways, so half the difference
                        // is the move's alone.
                        let (out, back) = (self.u1 - self.u0, u - self.u1);
                        self.sum_du += (out - back) / 2.0;
                        self.tests += 1;
                        self.du = self.sum_du / self.tests as f64;
                        if self.llr.abs() >= FLIP_LLR {
                            return self.conclude(cx, self.llr.signum(), out, back);
                        }
                        // A drift that changes speed within the test is not
                        // cancelled: a shift well below the move's own
                        // (the move over the pixel spacing) repeats the test
                        // and averages, up to MAX_TESTS times.
                        let expected_px = cx
                            .world
                            .drivers
                            .probe()
                            .map_or(0.0, |p| self.distance / p.geometry().spacing_m[0].max(1e-9));
                        if self.du.abs() < 0.5 * expected_px && self.tests < MAX_TESTS {
                            cx.log(format!(
                                "calibrate_probe: the vessel moved {out:.1} px out and {back:.1} px back, \
                                 expected about {expected_px:.0}: the patient moved; testing again"
                            ));
                            self.u0 = u;
                            self.phase = Phase::Move { dir: 1.0, target_m: self.distance };
                            return self.tick(cx);
                        }
                        if self.du.abs() < MIN_SHIFT_PX {
                            return self.fail(
                                cx,
                                &format!(
                                    "the vessel moved {:.1} px on average over {} out-and-back tests \
                                     (expected about {expected_px:.0}): no sign to read",
                                    self.du, self.tests
                                ),
                            );
                        }
                        if !self.publish(cx, if self.du < 0.0 { 1.0 } else { -1.0 }) {
                            return self.fail(cx, "no probe geometry");
                        }
                        cx.log(format!(
                            "calibrate_probe: vessel moved {:.1} px; image x along {}probe x",
                            self.du,
                            if self.du < 0.0 { "+" } else { "-" }
                        ));
                        return Status::Success;
                    }
                }
                self.tick(cx)
            }
            Phase::Move { dir, target_m } => {
                let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm") };
                let at = match arm.t_base_probe() {
                    Ok(p) => (p.translation.vector - self.x0).dot(&self.axis),
                    Err(e) => return self.fail(cx, &format!("cannot read the arm pose: {e}")),
                };
                let left = (target_m - at) * dir;
                let span = self.leg.last().map_or(0.0, |l| l.0) - self.leg.first().map_or(0.0, |f| f.0);
                if !self.leg_judged && (span >= MOVING_WINDOW_S || left <= 1e-5) {
                    self.read_kink(cx, true);
                    self.leg_judged = true;
                }
                if left <= 1e-5 {
                    self.set_speed(cx, 0.0);
                    let next = if dir > 0.0 { Next::Measure } else { Next::Done };
                    self.phase = Phase::Settle { until_s: cx.now + self.settle, next };
                    self.since_s = cx.now;
                    self.still.clear();
                    return Status::Running;
                }
                let v = self.speed.min(left / cx.period.max(1e-6)) * dir;
                self.set_speed(cx, v);
                Status::Running
            }
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        self.set_speed(cx, 0.0);
    }
}

/// Publish the image frame in the probe frame as calibrated beforehand and reported by the scanner's geometry (seed 003: a cross-wire phantom)
///
/// A rig whose probe mounting was calibrated offline (seed 003 registers
/// image and end effector with a cross-wire phantom and ICP) has no need of
/// seed 002's test move; the driver's geometry carries the result.
#[derive(Declared)]
#[skill(name = "known_calibration", needs = "probe")]
struct KnownCalibration {
    /// Image frame in the probe frame
    #[write(name = T_PROBE_IMAGE, ty = ValueType::Pose)]
    calib: Slot,
}

impl Skill<Rig> for KnownCalibration {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(probe) = cx.world.drivers.probe() else {
            cx.log("known_calibration: no probe");
            return Status::Failure;
        };
        let t = probe.geometry().t_probe_image();
        // Declared as a pose: no refusal.
        let _ = cx.bb.set(self.calib, Value::Pose(t));
        Status::Success
    }
}
