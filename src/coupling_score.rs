//! `sonotree score-coupling DIR`: the per-slice coupling `coupling_quality`
//! gives (classical, or a model with `--model`) scored against the
//! simulator's true coupling, on the frames `sonotree run --frames DIR
//! --labels` writes (`NAME.png` with `NAME_coupling.png`, one row, each
//! column's coupling, 255 coupled). Every slice of every frame is scored; a
//! slice is truly decoupled when its columns' mean coupling is under a half
//! (its grey is then more air gap than tissue), and classified decoupled
//! when its decoupling is above a half. Beside the slices, what the planner
//! does with them: c_COM (seed 003 eq. 3) and its |c_COM| < 0.1 "well
//! coupled" decision, against the same from the true slices (issue 18).

use std::path::Path;

use sonotree_engine::skill::FileParam;
use sonotree_skills::perception::coupling::{SLICES, c_com, slice_coupling};
use sonotree_skills::perception::model::{CouplingModel, slice_windows};
use sonotree_skills::perception::template::GrayImage;

use crate::segmentation_score::{by_directory, labelled_frames, read_grey_png};

/// seed 003: |c_COM| under this is well coupled.
const WELL_COUPLED_COM: f64 = 0.1;

/// One frame's score.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FrameScore {
    pub frame: String,
    /// Slices truly decoupled, classified decoupled, and both.
    pub slices: usize,
    pub truly_decoupled: usize,
    pub classified_decoupled: usize,
    pub both_decoupled: usize,
    /// Slices classified right.
    pub correct: usize,
    /// c_COM from the classification and from the true slices.
    pub com: f64,
    pub true_com: f64,
}

/// Per group of frames (a run's directory), and in all.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GroupScore {
    pub group: String,
    pub frames: usize,
    pub slices: usize,
    /// Fraction of the slices truly decoupled.
    pub decoupled_fraction: f64,
    /// Slices classified right, of all; of the truly decoupled; of the coupled.
    pub accuracy: f64,
    pub sensitivity: Option<f64>,
    pub specificity: Option<f64>,
    /// Mean |c_COM - true c_COM|.
    pub com_error_mean: f64,
    /// Frames whose "well coupled" (|c_COM| < 0.1) decision matches the truth's.
    pub decision_agreement: f64,
}

fn group_score(group: &str, frames: &[&FrameScore]) -> GroupScore {
    let sum = |f: fn(&FrameScore) -> usize| frames.iter().map(|s| f(s)).sum::<usize>();
    let (slices, truly, classified, both, correct) = (
        sum(|f| f.slices),
        sum(|f| f.truly_decoupled),
        sum(|f| f.classified_decoupled),
        sum(|f| f.both_decoupled),
        sum(|f| f.correct),
    );
    let coupled = slices - truly;
    let ratio = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
    let n = frames.len().max(1) as f64;
    GroupScore {
        group: group.to_string(),
        frames: frames.len(),
        slices,
        decoupled_fraction: ratio(truly, slices),
        accuracy: ratio(correct, slices),
        sensitivity: (truly > 0).then(|| ratio(both, truly)),
        specificity: (coupled > 0).then(|| ratio(coupled - (classified - both), coupled)),
        com_error_mean: frames.iter().map(|f| (f.com - f.true_com).abs()).sum::<f64>() / n,
        decision_agreement: frames
            .iter()
            .filter(|f| (f.com.abs() < WELL_COUPLED_COM) == (f.true_com.abs() < WELL_COUPLED_COM))
            .count() as f64
            / n,
    }
}

/// Score every labelled frame under `dir`; with `model`, that model's
/// classification, else the classical one.
pub fn score(dir: &Path, model: Option<&Path>) -> Result<Vec<FrameScore>, String> {
    let mut pairs = vec![];
    labelled_frames(dir, "_coupling.png", &mut pairs).map_err(|e| format!("{}: {e}", dir.display()))?;
    if pairs.is_empty() {
        return Err(format!(
            "{}: no labelled frames (NAME.png with NAME_coupling.png; `sonotree run --frames DIR --labels` writes them)",
            dir.display()
        ));
    }
    let mut model = model.map(|p| FileParam::read(p).and_then(|f| CouplingModel::load(&f))).transpose()?;
    pairs
        .iter()
        .map(|(frame, truth)| {
            let (w, h, pixels) = read_grey_png(frame)?;
            let (tw, th, columns) = read_grey_png(truth)?;
            if (tw, th) != (w, 1) {
                return Err(format!("{}: its coupling row is {tw} x {th}, the frame {w} wide", frame.display()));
            }
            let image = GrayImage::new(w, h, &pixels).map_err(|e| e.to_string())?;
            let decoupling = match &mut model {
                Some(m) => m.decoupling(&image)?.to_vec(),
                None => slice_coupling(&image, SLICES),
            };
            let truly: Vec<bool> = slice_windows(w, decoupling.len())
                .into_iter()
                .map(|(x0, sw)| {
                    columns[x0..x0 + sw].iter().map(|&c| f64::from(c) / 255.0).sum::<f64>() / (sw as f64) < 0.5
                })
                .collect();
            let classified: Vec<bool> = decoupling.iter().map(|&d| d > 0.5).collect();
            let count = |f: &dyn Fn(usize) -> bool| (0..truly.len()).filter(|&i| f(i)).count();
            let true_slices: Vec<f64> = truly.iter().map(|&t| f64::from(u8::from(t))).collect();
            Ok(FrameScore {
                frame: frame.strip_prefix(dir).unwrap_or(frame).display().to_string(),
                slices: truly.len(),
                truly_decoupled: count(&|i| truly[i]),
                classified_decoupled: count(&|i| classified[i]),
                both_decoupled: count(&|i| truly[i] && classified[i]),
                correct: count(&|i| truly[i] == classified[i]),
                com: c_com(&decoupling),
                true_com: c_com(&true_slices),
            })
        })
        .collect()
}

/// Scores by group (the frame's directory) and the whole set last.
pub fn summarise(frames: &[FrameScore]) -> Vec<GroupScore> {
    by_directory(frames, |f| &f.frame, group_score)
}

/// The summary as a markdown table.
pub fn table(groups: &[GroupScore]) -> String {
    let mut out = String::from(
        "| frames of | frames | slices | decoupled | accuracy per slice | sensitivity | specificity | \
         mean abs c_COM error | well-coupled decision agrees |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    for g in groups {
        out.push_str(&format!(
            "| {} | {} | {} | {:.3} | {:.4} | {} | {} | {:.4} | {:.3} |\n",
            g.group,
            g.frames,
            g.slices,
            g.decoupled_fraction,
            g.accuracy,
            opt(g.sensitivity),
            opt(g.specificity),
            g.com_error_mean,
            g.decision_agreement
        ));
    }
    out
}
