//! `detect_catheter`: seed 000's 2-player tracker ([`super::detection`]) on
//! every new B-mode frame, its verdict on the blackboard for the insertion
//! (`follow_trajectory`) and its guard (`catheter_visible`). The detector
//! runs on a worker thread (a frame takes about 2 ms); under the simulated
//! clock its verdict lands on the tick of its frame.

use nalgebra::Point3;
use sonotree_drivers::Frame;
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::{Manifest, ParamSpec, Params, Ports, Registry};
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::{Value, ValueType};
use sonotree_engine::{Cancel, Context, Skill, Status, Worker};

use super::detection::{CatheterDetector, Detection};
use super::insertion::{CATHETER_FRAME, CATHETER_PATH, CATHETER_SEEN, CATHETER_TIP_PX};
use crate::Rig;
use crate::perception::FramePacer;
use crate::perception::template::GrayImage;

/// The detector's probability on its latest frame.
pub const CATHETER_PROBABILITY: &str = "catheter_probability";

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.register(
        Manifest::new(
            "detect_catheter",
            "Look for the catheter's tip in every new B-mode frame: template match, then the logistic-regression classifier (seed 000's 2-player tracker)",
        )
        .param(
            ParamSpec::choice(
                "forward",
                &["right", "left"],
                "Which side of the image the catheter advances toward (follow_trajectory lays the array along the path, forward to the right)",
            )
            .default("right"),
        )
        .reads_optional(CATHETER_PATH, ValueType::Points, "The path: the tip is looked for within 6 mm of its depth under the probe")
        .writes(CATHETER_SEEN, ValueType::Bool, "The classifier's verdict on the latest frame")
        .writes(CATHETER_TIP_PX, ValueType::ImagePoint, "The tip's forward end in that frame, when seen")
        .writes(CATHETER_FRAME, ValueType::Quantity(Dim::FRAMES), "Sequence number of that frame")
        .writes(CATHETER_PROBABILITY, ValueType::Quantity(Dim::NONE), "The classifier's probability")
        .needs("arm")
        .needs("probe"),
        DetectCatheter::create,
    )
}

struct Job {
    frame: Frame,
    depth_m: Option<f64>,
}

struct DetectCatheter {
    pacer: FramePacer,
    path: Slot,
    seen: Slot,
    tip: Slot,
    frame: Slot,
    probability: Slot,
    worker: Worker<Job, (u64, Result<Detection, String>)>,
}

impl DetectCatheter {
    fn create(p: &Params, ports: &Ports) -> Result<Box<dyn Skill<Rig>>, String> {
        let forward_right = p.text("forward")? == "right";
        let mut detector = CatheterDetector::new();
        detector.set_forward_right(forward_right);
        let worker = Worker::spawn("detect_catheter", 0.0, move |job: Job, _: &Cancel| {
            let seq = job.frame.stamp.seq;
            let found = GrayImage::from_frame(&job.frame.image).map_err(|e| e.to_string()).map(|image| {
                detector.set_expected_depth(job.depth_m);
                detector.detect(&image, job.frame.image.spacing_m)
            });
            (seq, found)
        })
        .map_err(|e| format!("detect_catheter: cannot start its thread: {e}"))?;
        Ok(Box::new(DetectCatheter {
            // Every frame: the tracker's verdicts are what the guard counts.
            pacer: FramePacer::new(0.0),
            path: ports.slot(CATHETER_PATH)?,
            seen: ports.slot(CATHETER_SEEN)?,
            tip: ports.slot(CATHETER_TIP_PX)?,
            frame: ports.slot(CATHETER_FRAME)?,
            probability: ports.slot(CATHETER_PROBABILITY)?,
            worker,
        }))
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
        if !self.worker.busy() {
            let Some(frame) = self.pacer.next(cx)? else { return Ok(()) };
            let depth_m = self.expected_depth(cx);
            self.worker.submit(cx.now, Job { frame, depth_m }).map_err(|e| e.to_string())?;
        }
        let Some((seq, found)) = self.worker.take(cx).map_err(|e| e.to_string())? else { return Ok(()) };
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
        self.worker.cancel();
    }
}
