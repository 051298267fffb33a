//! Moving along and across the vessel through the compliant controller's
//! set-points (see `contact::couple`): `advance` out of the image plane,
//! `center_vessel` across it (seed 002 "Vessel centering"), and the
//! condition `vessel_centered`.
//!
//! These skills never command the arm: they publish probe-frame velocities
//! on the blackboard, and measure their progress on the encoder pose.

use nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::Registry;
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Context, Declared, Skill, Status};

use crate::Rig;
use crate::contact::{FORWARD_VELOCITY, LATERAL_VELOCITY};
use crate::motion::encoder_pose;

pub const VESSEL_CENTER: &str = "vessel_center";
pub const T_PROBE_IMAGE: &str = "t_probe_image";
pub const SCANNED: &str = "scanned";
pub const CORRECTIVE_MOVES: &str = "corrective_moves";
/// The calibration's evidence for its image-x sign: the log-likelihood ratio
/// of "image x along +probe x" that `calibrate_probe` read from its test
/// moves' starts and stops, where `center_vessel` goes on adding its own.
pub const IMAGE_X_LOG_ODDS: &str = "image_x_log_odds";

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<Advance>()?;
    r.add::<CenterVessel>()?;
    r.add::<VesselCentered>()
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

/// Move the probe out of the image plane by `step` at `speed`, in contact
#[derive(Declared)]
#[skill(name = "advance", needs = "arm", moves_in_contact)]
struct Advance {
    /// Distance to advance
    #[param(unit = LENGTH, default = "1 mm", range("0.01 mm", "100 mm"))]
    step: f64,
    /// Advance speed
    #[param(unit = SPEED, default = "5 mm/s", range("0.1 mm/s", "50 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// Along +y or -y of the probe
    #[param(choice("forward", "backward"), default = "forward")]
    direction: String,
    /// Distance advanced so far
    #[read(name = SCANNED, ty = ValueType::Quantity(Dim::LENGTH), optional)]
    scanned_so_far: Slot,
    /// Distance advanced so far, plus this step
    #[write(name = SCANNED, ty = ValueType::Quantity(Dim::LENGTH))]
    scanned: Slot,
    /// Set-point for the compliant controller
    #[write(name = FORWARD_VELOCITY, ty = ValueType::Quantity(Dim::SPEED))]
    forward: Slot,
    /// Start position, direction (base frame) and time.
    start: Option<(Vector3<f64>, Vector3<f64>, f64)>,
}

impl Advance {
    /// +1 forward, -1 backward.
    fn sign(&self) -> f64 {
        if self.direction == "forward" { 1.0 } else { -1.0 }
    }

    fn progress(&self, pose: &Isometry3<f64>) -> f64 {
        self.start.map(|(p0, dir, _)| (pose.translation.vector - p0).dot(&dir)).unwrap_or(0.0)
    }

    fn finish(&mut self, cx: &mut Context<Rig>) {
        publish(cx, self.forward, 0.0);
        if let Ok(pose) = encoder_pose(cx) {
            let done = self.progress(&pose);
            let so_far = cx.bb.get(self.scanned_so_far).and_then(Value::as_quantity).map(|q| q.si).unwrap_or(0.0);
            let _ = cx.bb.set(self.scanned, Value::Quantity(Quantity::new(so_far + done, Dim::LENGTH)));
        }
        self.start = None;
    }
}

impl Skill<Rig> for Advance {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        match encoder_pose(cx) {
            Ok(p) => {
                let dir = p.rotation * Vector3::y() * self.sign();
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
        let pose = match encoder_pose(cx) {
            Ok(p) => p,
            Err(e) => {
                cx.log(format!("advance: {e}"));
                self.finish(cx);
                return Status::Failure;
            }
        };
        let done = self.progress(&pose);
        if done >= self.step - 1e-5 {
            self.finish(cx);
            return Status::Success;
        }
        let speed = self.speed;
        if cx.now - t0 > 3.0 * self.step / speed + 1.0 {
            cx.log(format!(
                "advance: moved {:.2} of {:.2} mm in time; is `couple` running to carry out the motion?",
                done * 1e3,
                self.step * 1e3
            ));
            self.finish(cx);
            return Status::Failure;
        }
        // Slow down over the last period so as not to overshoot the step.
        let v = speed.min((self.step - done) / cx.period.max(1e-6)) * self.sign();
        publish(cx, self.forward, v);
        Status::Running
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        self.finish(cx);
    }
}

/// Move the probe across the vessel until its centre is within `until` of the image centre (seed 002, with the proposed hysteresis)
///
/// Seed 002 "Vessel centering": a corrective move across the vessel. Used
/// after `vessel_centered { tolerance: e_thr }` fails, it moves until the
/// offset is below `until` = e_thr,ad; with `until` = e_thr it behaves as
/// the paper's study (stop as soon as below the threshold), with a smaller
/// `until` it is the hysteresis the paper proposes as future work.
///
/// The move's direction rests on the sign of image x that `calibrate_probe`
/// read from one small test move; a patient drifting as fast as that move
/// (2-3 mm of drift, periods down to 5 s: campaign patients 8, 33, 155) can
/// reverse it, and every corrective move then pushes the artery out of the
/// image. So with `look` > 0 the moves check the sign on their own starts
/// and stops: the vessel's image velocity while the probe is still
/// laterally (the drift alone) and while it moves (the drift plus the move)
/// differ by the move's own image velocity, -v/spacing when image x runs
/// along +probe x, +v/spacing otherwise. The drift's velocity changes
/// little within the second around a start or stop, the probe's steps, so
/// drift alone cannot fake it. Until the evidence (a log-likelihood ratio
/// over every start and stop since the calibration) has settled, a move
/// goes in short pulses with a look between them, so that a wrong sign is
/// caught within a pulse or two rather than after the artery has left the
/// image; when the evidence contradicts the calibration clearly, the sign
/// is flipped, with a log line. `look: 0 s` is the paper's centring as
/// published (no check, one continuous move).
#[derive(Declared)]
#[skill(name = "center_vessel", needs = "probe", needs = "arm", moves_in_contact)]
struct CenterVessel {
    /// Stop correcting below this offset (e_thr,ad)
    #[param(unit = PIXELS, default = "20 px", range("0 px", "500 px"))]
    until: f64,
    /// Largest lateral speed
    #[param(unit = SPEED, default = "3 mm/s", range("0.1 mm/s", "20 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// Fail when not centred after this long
    #[param(unit = TIME, default = "10 s", range("0.1 s", "120 s"))]
    max_time: f64,
    /// Watch the still vessel this long before a move, to check the calibrated sign (0 s: seed 002's centring, no check)
    #[param(unit = TIME, default = "400 ms", range("0 s", "2 s"))]
    look: f64,
    /// Tracked vessel centre
    #[read(name = VESSEL_CENTER, ty = ValueType::ImagePoint)]
    center: Slot,
    /// Image frame in the probe frame (calibrate_probe)
    #[read(name = T_PROBE_IMAGE, ty = ValueType::Pose)]
    calib: Slot,
    /// Corrective moves so far
    #[read(name = CORRECTIVE_MOVES, ty = ValueType::Quantity(Dim::NONE), optional)]
    moves_so_far: Slot,
    /// The calibration's evidence for its sign
    #[read(name = IMAGE_X_LOG_ODDS, ty = ValueType::Quantity(Dim::NONE), optional)]
    calib_evidence: Slot,
    /// Corrective moves so far, plus this one
    #[write(name = CORRECTIVE_MOVES, ty = ValueType::Quantity(Dim::NONE))]
    moves: Slot,
    /// Set-point for the compliant controller
    #[write(name = LATERAL_VELOCITY, ty = ValueType::Quantity(Dim::SPEED))]
    lateral: Slot,
    /// The calibration with its image-x sign flipped, when the moves contradict it
    #[write(name = T_PROBE_IMAGE, ty = ValueType::Pose)]
    repaired_calib: Slot,
    /// Set by `start`, as are the fields below but `sign`.
    started_s: f64,
    phase: Phase,
    /// Probe position and transverse axis (base frame) at the start.
    origin: Option<(Vector3<f64>, Vector3<f64>)>,
    /// The last tracked centre seen, to take each new fix once.
    last_seen: Option<[f64; 2]>,
    /// New fixes (t, column) while still, and (t, column, probe x m) while
    /// moving at speed; `before` is the last pulse, judged again on its stop.
    still: Vec<(f64, f64)>,
    moving: Vec<(f64, f64, f64)>,
    before: Vec<(f64, f64, f64)>,
    sign: SignCheck,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Still laterally since `since_s`, watching the drift.
    Look { since_s: f64 },
    /// Moving since `since_s`; `pulse` ends the move once its start is judged.
    Move { since_s: f64, pulse: bool },
}

impl Default for Phase {
    fn default() -> Self {
        Phase::Look { since_s: 0.0 }
    }
}

/// Lateral speed per metre of offset, 1/s (a proportional approach that
/// slows down as the vessel nears the centre).
const CENTERING_GAIN: f64 = 1.5;

/// Fixes this soon after the probe starts or stops are left out of its
/// velocity: the compliant controller is still changing speed, s.
pub(crate) const SPIN_UP_S: f64 = 0.15;
/// A pulse's moving window is judged once it spans this long, s.
pub(crate) const MOVING_WINDOW_S: f64 = 0.4;
/// Fewest fixes in each window (a tracker that updates once a heartbeat,
/// the paper's Doppler, gives too few and is not judged).
pub(crate) const MIN_FIXES: usize = 5;
/// Lateral acceleration of a patient's drift that the evidence allows for
/// between the two windows, one standard deviation, m/s^2 (the population's
/// 3 mm drift, with sinusoids down to 5.4 s, has 2.3 mm/s^2).
const DRIFT_ACCEL: f64 = 2.5e-3;
/// Evidence of one start or stop is capped at this log-likelihood ratio, so
/// that one glitch (a tracker jump) cannot flip the sign alone: a flip
/// takes at least two starts or stops that agree.
const KINK_LLR_CAP: f64 = 5.0;
/// Sparse looks in a row after which a tracker is taken as too sparse to check.
const SPARSE_LOOKS: u32 = 2;
/// Evidence against the calibration that flips its sign (about 1000 : 1).
pub(crate) const FLIP_LLR: f64 = 7.0;
/// Evidence for the sign in use beyond which moves are no longer pulsed.
const SETTLED_LLR: f64 = 20.0;

/// The accumulated evidence about the sign of image x.
#[derive(Debug, Default, Clone, Copy)]
struct SignCheck {
    /// Log-likelihood ratio of "image x along +probe x" against "-probe x".
    llr: f64,
    /// The calibration the evidence was gathered under: a new one
    /// (calibrate_probe ran again) starts afresh.
    calib: Option<Isometry3<f64>>,
    /// Starts and stops judged.
    judged: u32,
    /// Looks in a row that saw too few fixes to judge: after
    /// SPARSE_LOOKS of them (a tracker that updates once a heartbeat, the
    /// paper's Doppler) moves go without a look.
    sparse_looks: u32,
}

/// Least-squares slope of y over x and its standard error; None with fewer
/// than MIN_FIXES points or no spread.
fn slope(points: impl Iterator<Item = (f64, f64)> + Clone) -> Option<(f64, f64)> {
    let n = points.clone().count();
    if n < MIN_FIXES {
        return None;
    }
    let (mx, my) = points.clone().fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    let (mx, my) = (mx / n as f64, my / n as f64);
    let sxx: f64 = points.clone().map(|(x, _)| (x - mx).powi(2)).sum();
    if sxx <= 1e-12 {
        return None;
    }
    let b = points.clone().map(|(x, y)| (x - mx) * (y - my)).sum::<f64>() / sxx;
    let rss: f64 = points.map(|(x, y)| (y - my - b * (x - mx)).powi(2)).sum();
    let se = (rss / (n as f64 - 2.0) / sxx).sqrt();
    Some((b, se))
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    sum / n.max(1) as f64
}

/// A start or stop of a lateral move, as evidence about the sign of image x.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Kink {
    /// Log-likelihood ratio of "image x along +probe x" against "-probe x".
    pub llr: f64,
    /// The vessel's image velocity while moving and while still, px/s.
    pub moving_px_s: f64,
    pub still_px_s: f64,
    /// The move's own image velocity if image x ran along +probe x, px/s.
    pub expected_px_s: f64,
}

/// The evidence of a still window (t, column) and a moving one (t, column,
/// probe position along its x, m) on either side of a start or stop: the
/// image velocity steps by -v/spacing under "+probe x", +v/spacing under
/// "-probe x", give or take the fits' errors and what the drift's
/// acceleration can change between the windows. None when either window
/// has too few fixes or the probe hardly moved.
pub(crate) fn kink(still: &[(f64, f64)], moving: &[(f64, f64, f64)], spacing_m: f64) -> Option<Kink> {
    let (b, se_b) = slope(still.iter().copied())?;
    let (w, se_w) = slope(moving.iter().map(|m| (m.0, m.1)))?;
    let (v, _) = slope(moving.iter().map(|m| (m.0, m.2)))?;
    let expected = -v / spacing_m.max(1e-9);
    if expected.abs() < 10.0 {
        return None;
    }
    let gap = mean(moving.iter().map(|m| m.0)) - mean(still.iter().map(|s| s.0));
    let drift_px = DRIFT_ACCEL * gap.abs() / spacing_m.max(1e-9);
    // z is +1 under "+probe x", -1 under "-probe x", each give or take s.
    let z = (w - b) / expected;
    let s = (se_b * se_b + se_w * se_w + drift_px * drift_px).sqrt() / expected.abs();
    let llr = (2.0 * z / (s * s).max(1e-9)).clamp(-KINK_LLR_CAP, KINK_LLR_CAP);
    Some(Kink { llr, moving_px_s: w, still_px_s: b, expected_px_s: expected })
}

/// The tracked centre in `center` if it changed since `last_seen` (each
/// fix of the tracker taken once), remembered there.
pub(crate) fn new_fix(cx: &Context<Rig>, center: Slot, last_seen: &mut Option<[f64; 2]>) -> Option<[f64; 2]> {
    let Some(Value::ImagePoint(c)) = cx.bb.get(center) else { return None };
    if *last_seen == Some(*c) {
        return None;
    }
    *last_seen = Some(*c);
    Some(*c)
}

/// The image x axis's direction along probe x: +1 or -1.
fn image_x_sign(t: &Isometry3<f64>) -> f64 {
    if (t.rotation * Vector3::x()).x >= 0.0 { 1.0 } else { -1.0 }
}

/// The same image frame with its x axis reversed: the image's top-left
/// corner moves to what was its top-right (the image spans `width_m`).
fn flipped(t: &Isometry3<f64>, width_m: f64) -> Isometry3<f64> {
    let x = t.rotation * Vector3::x();
    let y = t.rotation * Vector3::y();
    let nx = -x;
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[nx, y, nx.cross(&y)]));
    let origin = t.translation.vector + x * width_m;
    Isometry3::from_parts(origin.into(), UnitQuaternion::from_rotation_matrix(&r))
}

impl CenterVessel {
    /// The probe's position along its transverse axis since the start, m.
    fn probe_x(&self, cx: &mut Context<Rig>) -> Option<f64> {
        let (p0, axis) = self.origin?;
        let p = cx.world.drivers.arm()?.t_base_probe().ok()?;
        Some((p.translation.vector - p0).dot(&axis))
    }

    fn checking(&self) -> bool {
        self.look > 0.0
            && self.origin.is_some()
            && self.sign.sparse_looks < SPARSE_LOOKS
            && self.sign.llr.abs() < SETTLED_LLR
    }

    /// Record a new fix of the tracker (once per fix), outside the spin-up
    /// after a start or stop.
    fn sample(&mut self, cx: &mut Context<Rig>) {
        let Some(c) = new_fix(cx, self.center, &mut self.last_seen) else { return };
        match self.phase {
            Phase::Look { since_s } if cx.now >= since_s + SPIN_UP_S || self.before.is_empty() => {
                self.still.push((cx.now, c[0]))
            }
            Phase::Move { since_s, .. } if cx.now >= since_s + SPIN_UP_S => {
                if let Some(x) = self.probe_x(cx) {
                    self.moving.push((cx.now, c[0], x));
                }
            }
            _ => {}
        }
    }

    /// One start or stop as evidence: the step of the image velocity
    /// between a still and a moving window against the probe's step.
    fn judge(&mut self, cx: &mut Context<Rig>, moving: &[(f64, f64, f64)], what: &str) {
        let Some(spacing) = cx.world.drivers.probe().map(|p| p.geometry().spacing_m[0]) else { return };
        let Some(Kink { llr, moving_px_s: w, still_px_s: b, expected_px_s: expected }) =
            kink(&self.still, moving, spacing)
        else {
            return;
        };
        self.sign.llr = (self.sign.llr + llr).clamp(-2.0 * SETTLED_LLR, 2.0 * SETTLED_LLR);
        self.sign.judged += 1;
        let Some(Value::Pose(t)) = cx.bb.get(self.calib).cloned() else { return };
        let current = image_x_sign(&t);
        if current * self.sign.llr >= -FLIP_LLR {
            return;
        }
        let Some(width_m) = cx.world.drivers.probe().map(|p| p.geometry().width_m) else { return };
        let repaired = flipped(&t, width_m);
        let _ = cx.bb.set(self.repaired_calib, Value::Pose(repaired));
        self.sign.calib = Some(repaired);
        let along = |s: f64| if s > 0.0 { "+" } else { "-" };
        cx.log(format!(
            "center_vessel: at a move's {what} the vessel went {w:.0} px/s moving and {b:.0} px/s still, \
             where image x along {}probe x predicts a difference of {:.0}: over {} starts and stops the \
             evidence (log-odds {:.1}) contradicts the calibration; image x along {}probe x now",
            along(current),
            current * expected,
            self.sign.judged,
            self.sign.llr.abs(),
            along(-current)
        ));
    }

    fn stop(&mut self, cx: &mut Context<Rig>, status: Status) -> Status {
        publish(cx, self.lateral, 0.0);
        status
    }
}

impl Skill<Rig> for CenterVessel {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.started_s = cx.now;
        let n = cx.bb.get(self.moves_so_far).and_then(Value::as_quantity).map(|q| q.si).unwrap_or(0.0);
        let _ = cx.bb.set(self.moves, Value::Quantity(Quantity::plain(n + 1.0)));
        // A new calibration starts the evidence afresh.
        let calib = match cx.bb.get(self.calib) {
            Some(Value::Pose(t)) => Some(*t),
            _ => None,
        };
        if calib != self.sign.calib {
            // The evidence starts from what the calibration read, so that a
            // glitch or two after a clear calibration cannot flip it
            // (campaign seed 1 patient 178: a sign read at log-odds 21 was
            // flipped by two moves at a stenosis, and centring failed).
            let prior = cx.bb.get(self.calib_evidence).and_then(Value::as_quantity).map_or(0.0, |q| q.si);
            let llr = if prior.is_finite() { prior.clamp(-2.0 * SETTLED_LLR, 2.0 * SETTLED_LLR) } else { 0.0 };
            self.sign = SignCheck { calib, llr, ..SignCheck::default() };
        }
        self.origin = cx
            .world
            .drivers
            .arm()
            .and_then(|a| a.t_base_probe().ok())
            .map(|p| (p.translation.vector, p.rotation * Vector3::x()));
        self.still.clear();
        self.moving.clear();
        self.before.clear();
        self.last_seen = None;
        self.phase = match self.checking() {
            true => Phase::Look { since_s: cx.now },
            false => Phase::Move { since_s: cx.now, pulse: false },
        };
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(e_px) = offset_px(cx, self.center) else {
            cx.log("center_vessel: no tracked vessel centre or no probe");
            return self.stop(cx, Status::Failure);
        };
        if self.look > 0.0 {
            self.sample(cx);
        }
        if e_px.abs() <= self.until {
            return self.stop(cx, Status::Success);
        }
        if cx.now - self.started_s > self.max_time {
            cx.log(format!("center_vessel: still {e_px:.0} px off centre after {:.1} s", self.max_time));
            return self.stop(cx, Status::Failure);
        }
        if !matches!(cx.bb.get(self.calib), Some(Value::Pose(_))) {
            cx.log("center_vessel: the probe is not calibrated (run calibrate_probe first)");
            return self.stop(cx, Status::Failure);
        }
        let Some(spacing) = cx.world.drivers.probe().map(|p| p.geometry().spacing_m[0]) else {
            return self.stop(cx, Status::Failure);
        };
        match self.phase {
            Phase::Look { since_s } => {
                if cx.now - since_s < self.look {
                    return self.stop(cx, Status::Running);
                }
                // The last pulse's stop, then this pulse's start (below).
                let before = std::mem::take(&mut self.before);
                if !before.is_empty() {
                    self.judge(cx, &before, "stop");
                }
                self.moving.clear();
                // A tracker too sparse to give a velocity (one fix a
                // heartbeat) is not checked: the move goes in one, and after
                // SPARSE_LOOKS such looks the moves start without one.
                self.sign.sparse_looks = if self.still.len() < MIN_FIXES { self.sign.sparse_looks + 1 } else { 0 };
                let pulse = self.checking() && self.still.len() >= MIN_FIXES;
                self.phase = Phase::Move { since_s: cx.now, pulse };
            }
            Phase::Move { since_s, pulse: true } => {
                let span = self.moving.last().map_or(0.0, |l| l.0) - self.moving.first().map_or(0.0, |f| f.0);
                if span >= MOVING_WINDOW_S || cx.now - since_s > SPIN_UP_S + 3.0 * MOVING_WINDOW_S {
                    let moving = std::mem::take(&mut self.moving);
                    self.judge(cx, &moving, "start");
                    self.still.clear();
                    if self.checking() {
                        self.before = moving;
                        self.phase = Phase::Look { since_s: cx.now };
                        return self.stop(cx, Status::Running);
                    }
                    self.phase = Phase::Move { since_s, pulse: false };
                }
            }
            Phase::Move { pulse: false, .. } => {}
        }
        let Some(Value::Pose(t_probe_image)) = cx.bb.get(self.calib).cloned() else {
            return self.stop(cx, Status::Failure);
        };
        // The vessel sits at +e along the image x axis; move the probe there.
        let toward = t_probe_image.rotation * Vector3::x() * (e_px * spacing);
        let v = (toward.x * CENTERING_GAIN).clamp(-self.speed, self.speed);
        publish(cx, self.lateral, v);
        Status::Running
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        self.stop(cx, Status::Failure);
    }
}

/// Holds while the tracked vessel centre is within `tolerance` of the image centre (e_thr)
#[derive(Declared)]
#[skill(name = "vessel_centered", needs = "probe", condition, measures = "vessel off centre by")]
struct VesselCentered {
    /// Largest offset e_thr
    #[param(unit = PIXELS, default = "50 px", range("0 px", "500 px"))]
    tolerance: f64,
    /// Tracked vessel centre
    #[read(name = VESSEL_CENTER, ty = ValueType::ImagePoint)]
    center: Slot,
    last_px: f64,
}

impl Skill<Rig> for VesselCentered {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match offset_px(cx, self.center) {
            Some(e) => {
                self.last_px = e.abs();
                if self.last_px <= self.tolerance { Status::Success } else { Status::Failure }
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
            limit: Quantity::new(self.tolerance, Dim::PIXELS),
        })
    }
}
