//! Run metrics against the simulator's ground truth, for the report only.
//!
//! The metric code watches the blackboard entries the skills publish
//! (`vessel_center`, `contact_force`, `scanned`, `corrective_moves`,
//! `tracking_time`) and compares them with the simulated world's truth. A
//! metric appears only when its entries exist, so one observer serves every
//! procedure. Skills never see any of this.

use serde_json::{Map, Value as Json, json};
use sonotree_drivers::sim::SimWorld;
use sonotree_drivers::{GroundTruth, VesselKind};
use sonotree_engine::blackboard::{Blackboard, Slot};
use sonotree_engine::value::Value;
use sonotree_skills::Rig;

#[derive(Default)]
pub struct Metrics {
    slots: Option<Slots>,
    last_center: Option<[f64; 2]>,
    /// Per tracking update: distance along the scan (mm), error (px, mm).
    tracking: Vec<(f64, f64, f64)>,
    /// (t, measured force N, true normal force N) while scanning.
    force: Vec<(f64, f64, f64)>,
    tracking_ms: Vec<f64>,
    scan_start: Option<nalgebra::Vector3<f64>>,
    scan_started_s: Option<f64>,
    last_scanned: f64,
    last_progress_s: f64,
}

struct Slots {
    center: Option<Slot>,
    force: Option<Slot>,
    scanned: Option<Slot>,
    moves: Option<Slot>,
    tracking_ms: Option<Slot>,
}

fn si(bb: &Blackboard, slot: Option<Slot>) -> Option<f64> {
    slot.and_then(|s| bb.get(s)).and_then(Value::as_quantity).map(|q| q.si)
}

fn sim(rig: &Rig) -> Option<&SimWorld> {
    crate::backend(rig).downcast_ref::<SimWorld>()
}

fn mean_std(v: impl Iterator<Item = f64> + Clone) -> Option<(f64, f64)> {
    let n = v.clone().count();
    if n == 0 {
        return None;
    }
    let mean = v.clone().sum::<f64>() / n as f64;
    let var = v.map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
    Some((mean, var.sqrt()))
}

impl Metrics {
    /// Look at the world after a tick.
    pub fn observe(&mut self, now: f64, bb: &Blackboard, rig: &Rig) {
        let Some(world) = sim(rig) else { return };
        let slots = self.slots.get_or_insert_with(|| Slots {
            center: bb.slot("vessel_center"),
            force: bb.slot("contact_force"),
            scanned: bb.slot("scanned"),
            moves: bb.slot("corrective_moves"),
            tracking_ms: bb.slot("tracking_time"),
        });
        let pose = world.t_base_probe_true().translation.vector;
        let scanned = si(bb, slots.scanned).unwrap_or(0.0);
        if scanned > 0.0 && self.scan_started_s.is_none() {
            self.scan_started_s = Some(now);
        }
        // Distances along the scan count from where the probe was when the
        // scan began.
        if self.scan_started_s.is_some() && self.scan_start.is_none() {
            self.scan_start = Some(pose);
        }
        let start = self.scan_start.unwrap_or(pose);
        if scanned > self.last_scanned {
            self.last_scanned = scanned;
            self.last_progress_s = now;
        }
        let scanning = self.scan_started_s.is_some();
        if let (true, Some(f)) = (scanning, si(bb, slots.force)) {
            self.force.push((now, f, world.normal_force_true()));
        }
        let center = match slots.center.and_then(|s| bb.get(s)) {
            Some(Value::ImagePoint(c)) => *c,
            _ => return,
        };
        if self.last_center == Some(center) {
            return;
        }
        self.last_center = Some(center);
        if self.scan_started_s.is_none() {
            // Tracking before the scan (lock-on, calibration) is not scored:
            // the paper's error is over the 20 cm scan.
            return;
        }
        // Compute time of the update that moved the centre (sampled here,
        // where an update is known to have happened).
        if let Some(t) = si(bb, slots.tracking_ms) {
            self.tracking_ms.push(t * 1e3);
        }
        let spacing = world.spec().probe.width_m / world.spec().probe.width_px as f64;
        let depth_spacing = world.spec().probe.depth_m / world.spec().probe.height_px as f64;
        let artery = world
            .vessel_sections()
            .into_iter()
            .filter(|s| s.kind == VesselKind::Artery)
            .min_by(|a, b| dist(a.center_px, center).total_cmp(&dist(b.center_px, center)));
        if let Some(s) = artery {
            let du = (s.center_px[0] - center[0]) * spacing;
            let dv = (s.center_px[1] - center[1]) * depth_spacing;
            let along = (pose - start).norm();
            self.tracking.push((along * 1e3, dist(s.center_px, center), (du * du + dv * dv).sqrt() * 1e3));
        }
    }

    /// Metrics for the report, and the series behind them (for plots).
    pub fn finish(&self, bb: &Blackboard) -> (Map<String, Json>, Json) {
        let mut m = Map::new();
        // The scan ends with its last advance; after it the controller is
        // stopped and the probe lifted, which is no part of the scan.
        let scan_end = self.last_progress_s;
        let force: Vec<&(f64, f64, f64)> = self.force.iter().filter(|f| f.0 <= scan_end).collect();
        if let Some((mean, std)) = mean_std(self.tracking.iter().map(|t| t.2)) {
            m.insert("tracking_error_mean_mm".into(), json!(mean));
            m.insert("tracking_error_std_mm".into(), json!(std));
            m.insert("tracking_error_max_mm".into(), json!(self.tracking.iter().map(|t| t.2).fold(0.0, f64::max)));
            m.insert("tracking_updates".into(), json!(self.tracking.len()));
        }
        if let Some((mean, _)) = mean_std(self.tracking.iter().map(|t| t.1)) {
            m.insert("tracking_error_mean_px".into(), json!(mean));
        }
        if let Some((mean, std)) = mean_std(force.iter().map(|f| f.1)) {
            m.insert("contact_force_mean_n".into(), json!(mean));
            m.insert("contact_force_std_n".into(), json!(std));
        }
        if let Some((mean, std)) = mean_std(force.iter().map(|f| f.2)) {
            m.insert("true_contact_force_mean_n".into(), json!(mean));
            m.insert("true_contact_force_std_n".into(), json!(std));
        }
        if let Some(t0) = self.scan_started_s {
            m.insert("scan_length_mm".into(), json!(self.last_scanned * 1e3));
            m.insert("scan_time_s".into(), json!(self.last_progress_s - t0));
        }
        if let Some(n) = self.slots.as_ref().and_then(|s| si(bb, s.moves)) {
            m.insert("corrective_moves".into(), json!(n));
        }
        if let Some((mean, _)) = mean_std(self.tracking_ms.iter().copied()) {
            m.insert("tracking_ms_per_frame".into(), json!(mean));
        }
        let series = json!({
            "tracking_error": self.tracking.iter().map(|t| [t.0, t.2]).collect::<Vec<_>>(),
            "contact_force": force.iter().step_by(10).map(|f| [f.0, f.1, f.2]).collect::<Vec<_>>(),
        });
        (m, series)
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}
