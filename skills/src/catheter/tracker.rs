//! `detect_catheter`: seed 000's 2-player tracker ([`super::detection`]) on
//! every new B-mode frame, its verdict on the blackboard for the insertion
//! (`follow_trajectory`) and its guard (`catheter_visible`). The detector
//! runs on a worker thread (a frame takes about 2 ms); under the simulated
//! clock its verdict lands on the tick of its frame.

use nalgebra::Point3;
use sonotree_drivers::Frame;
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::Registry;
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Cancel, Context, Declared, Skill, Status, Worker};

use super::detection::{CatheterDetector, Detection};
use super::insertion::{CATHETER_FRAME, CATHETER_PATH, CATHETER_SEEN, CATHETER_TIP_PX};
use crate::Rig;
use crate::perception::FramePacer;
use crate::perception::template::GrayImage;

/// The detector's probability on its latest frame.
pub const CATHETER_PROBABILITY: &str = "catheter_probability";

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<DetectCatheter>()
}

struct Job {
    frame: Frame,
    depth_m: Option<f64>,
}

/// The detector's thread: a frame in, its sequence number and verdict out.
type DetectorThread = Worker<Job, (u64, Result<Detection, String>)>;

/// Look for the catheter's tip in every new B-mode frame: template match, then the logistic-regression classifier (seed 000's 2-player tracker)
#[derive(Declared)]
#[skill(name = "detect_catheter", needs = "arm", needs = "probe", prepare = Self::spawn)]
struct DetectCatheter {
    /// Which side of the image the catheter advances toward (follow_trajectory lays the array along the path, forward to the right)
    #[param(choice("right", "left"), default = "right")]
    forward: String,
    /// The path: the tip is looked for within 6 mm of its depth under the probe
    #[read(name = CATHETER_PATH, ty = ValueType::Points, optional)]
    path: Slot,
    /// The classifier's verdict on the latest frame
    #[write(name = CATHETER_SEEN, ty = ValueType::Bool)]
    seen: Slot,
    /// The tip's forward end in that frame, when seen
    #[write(name = CATHETER_TIP_PX, ty = ValueType::ImagePoint)]
    tip: Slot,
    /// Sequence number of that frame
    #[write(name = CATHETER_FRAME, ty = ValueType::Quantity(Dim::FRAMES))]
    frame: Slot,
    /// The classifier's probability
    #[write(name = CATHETER_PROBABILITY, ty = ValueType::Quantity(Dim::NONE))]
    probability: Slot,
    /// Every frame (no period): the tracker's verdicts are what the guard counts.
    pacer: FramePacer,
    /// The detector's thread, started when the procedure is loaded.
    worker: Option<DetectorThread>,
}

impl DetectCatheter {
    /// Load the detector, set to the `forward` side, onto its thread.
    fn spawn(&mut self) -> Result<(), String> {
        let mut detector = CatheterDetector::new();
        detector.set_forward_right(self.forward == "right");
        let worker = Worker::spawn("detect_catheter", 0.0, move |job: Job, _: &Cancel| {
            let seq = job.frame.stamp.seq;
            let found = GrayImage::from_frame(&job.frame.image).map_err(|e| e.to_string()).map(|image| {
                detector.set_expected_depth(job.depth_m);
                detector.detect(&image, job.frame.image.spacing_m)
            });
            (seq, found)
        })
        .map_err(|e| format!("detect_catheter: cannot start its thread: {e}"))?;
        self.worker = Some(worker);
        Ok(())
    }

    fn worker(&mut self) -> Result<&mut DetectorThread, String> {
        self.worker.as_mut().ok_or_else(|| "its thread was not started".to_string())
    }

    /// Depth below the face of the path point nearest the probe's axis.
    fn expected_depth(&self, cx: &mut Context<Rig>) -> Option<f64> {
        let Some(Value::Points(path)) = cx.bb.get(self.path).cloned() else { return None };
        let pose = cx.world.drivers.arm()?.t_base_probe().ok()?;
        let inv = pose.inverse();
        path.iter()
            .map(|p| inv * p)
            .min_by(|a, b| (a.x * a.x + a.y * a.y).total_cmp(&(b.x * b.x + b.y * b.y)))
            .map(|p: Point3<f64>| p.z)
    }

    fn step(&mut self, cx: &mut Context<Rig>) -> Result<(), String> {
        if !self.worker()?.busy() {
            let Some(frame) = self.pacer.next(cx, 0.0)? else { return Ok(()) };
            let depth_m = self.expected_depth(cx);
            self.worker()?.submit(cx.now, Job { frame, depth_m }).map_err(|e| e.to_string())?;
        }
        let Some((seq, found)) = self.worker()?.take(cx).map_err(|e| e.to_string())? else { return Ok(()) };
        let d = found?;
        cx.bb.set(self.seen, Value::Bool(d.seen))?;
        if d.seen {
            cx.bb.set(self.tip, Value::ImagePoint(d.tip_px))?;
        }
        cx.bb.set(self.probability, Value::Quantity(Quantity::new(d.probability, Dim::NONE)))?;
        cx.bb.set(self.frame, Value::Quantity(Quantity::new(seq as f64, Dim::FRAMES)))?;
        Ok(())
    }
}

impl Skill<Rig> for DetectCatheter {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match self.step(cx) {
            Ok(()) => Status::Running,
            Err(e) => {
                cx.log(format!("detect_catheter: {e}"));
                Status::Failure
            }
        }
    }

    fn halt(&mut self, _cx: &mut Context<Rig>) {
        if let Some(worker) = &mut self.worker {
            worker.cancel();
        }
    }
}
