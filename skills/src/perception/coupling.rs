//! Probe-tissue coupling per image slice (seed 003, "Visual coupling quality
//! estimation"): poor coupling under one part of the array darkens the
//! whole image column below it, so the image is cut into 32 overlapping
//! vertical slices (each with half of each neighbour) and every slice is
//! classified coupled (0) or decoupled (1). The paper's DC-Net does the
//! classifying: `coupling_quality { model: FILE }` runs such a network
//! ([`CouplingModel`], models/coupling_dcnet.onnx); without one, a classical
//! classifier ([`slice_coupling`]) gives the same output.
//!
//! The classifier: a coupled slice shows tissue speckle down from the face;
//! a decoupled one is dark apart from the horizontal reverberation lines of
//! the air gap, which are the same in every column. So a slice's feature is
//! the median over its rows of the row mean (the lines are few rows; a
//! median ignores them), over the upper half of the depth (below that,
//! attenuation darkens coupled tissue too). The soft output is a logistic
//! of that feature around [`DECOUPLED_GREY`], so that a fading, partly
//! coupled slice gives a value between 0 and 1, as the softmax does.

use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::{FileParam, Registry};
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Context, Declared, Skill, Status};

use super::FramePacer;
use super::model::{CouplingModel, slice_windows};
use super::template::GrayImage;
use crate::Rig;

/// Slices per image (seed 003: "a compromise between resolution and performance").
pub const SLICES: usize = 32;

/// A slice whose median row grey is this dark is half decoupled (the
/// logistic's midpoint). Tissue speckle in the simulator and on a scanner
/// at its usual gain sits at 60-140; the air gap at 0-20.
pub const DECOUPLED_GREY: f64 = 30.0;
/// Width of the logistic, grey levels.
const LOGISTIC_WIDTH: f64 = 6.0;

/// The coupling of each of `n` overlapping slices, 0 (coupled) to 1
/// (decoupled), left to right, the slices as [`slice_windows`] cuts them
/// (each holds half of each neighbour; a learned classifier gets the same).
pub fn slice_coupling(image: &GrayImage, n: usize) -> Vec<f64> {
    if image.width == 0 || image.height == 0 {
        return vec![1.0; n.max(1)]; // nothing imaged: nothing coupled
    }
    let rows = (image.height / 2).max(1);
    let mut row_means = Vec::with_capacity(rows);
    slice_windows(image.width, n.max(1))
        .into_iter()
        .map(|(x0, w)| {
            row_means.clear();
            for row in image.pixels.chunks_exact(image.width).take(rows) {
                row_means.push(row[x0..x0 + w].iter().map(|&p| p as f64).sum::<f64>() / w as f64);
            }
            let mid = row_means.len() / 2;
            let median = *row_means.select_nth_unstable_by(mid, f64::total_cmp).1;
            1.0 / (1.0 + ((median - DECOUPLED_GREY) / LOGISTIC_WIDTH).exp())
        })
        .collect()
}

/// Seed 003 eq. 3, the centre of mass of the decoupling: c_COM = sum(c_i
/// d_i) / sum(|d_i|), with d_i the signed distance of slice i's centre from
/// the image centre (positive to the right). The printed equation divides
/// by sum(d_i), which is zero for slices placed symmetrically; the paper's
/// own reading ("all slices near 0 puts c_COM at the centre", a side
/// decoupling shifts it toward that side, |c_COM| < 0.1 is well coupled)
/// fits the normalisation by sum(|d_i|) used here: 0 when coupled or
/// decoupled evenly, +0.5 when the right half is fully decoupled.
pub fn c_com(slices: &[f64]) -> f64 {
    let n = slices.len();
    if n == 0 {
        return 0.0;
    }
    let centre = (n as f64 - 1.0) / 2.0;
    let (num, den) = slices.iter().enumerate().fold((0.0, 0.0), |(num, den), (i, &c)| {
        let d = i as f64 - centre;
        (num + c * d, den + d.abs())
    });
    if den > 0.0 { num / den } else { 0.0 }
}

/// The mean decoupling of all slices and of the left, middle and right
/// thirds (seed 003 uses them to press down when the whole face is off).
pub fn thirds(slices: &[f64]) -> (f64, [f64; 3]) {
    let mean = |s: &[f64]| if s.is_empty() { 0.0 } else { s.iter().sum::<f64>() / s.len() as f64 };
    let n = slices.len();
    let (a, b) = (n / 3, n - n / 3);
    (mean(slices), [mean(&slices[..a]), mean(&slices[a..b]), mean(&slices[b..])])
}

/// Blackboard entries written by `coupling_quality`.
pub const COUPLING_COM: &str = "coupling_com";
pub const COUPLING_MEAN: &str = "coupling_mean";

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<CouplingQuality>()
}

/// Classify 32 overlapping slices of the newest B-mode frame as coupled or not and publish c_COM (seed 003 eq. 3)
///
/// Runs until halted, one classification per `period` on a new frame;
/// fails on frames it cannot use.
#[derive(Declared)]
#[skill(name = "coupling_quality", needs = "probe", prepare = Self::load_model)]
struct CouplingQuality {
    /// Classify a frame this often
    #[param(unit = TIME, default = "125 ms", range("1 ms", "2 s"))]
    period: f64,
    /// Classify the slices with this ONNX model (seed 003's DC-Net; models/coupling_dcnet.onnx, tools/models/) instead of the classical method; relative to the procedure
    #[param(file)]
    model: Option<FileParam>,
    /// c_COM: 0 coupled or evenly off, toward +0.5 when the right side is off
    #[write(name = COUPLING_COM, ty = ValueType::Quantity(Dim::NONE))]
    com: Slot,
    /// Mean decoupling of the slices, 0 (coupled) to 1
    #[write(name = COUPLING_MEAN, ty = ValueType::Quantity(Dim::NONE))]
    mean: Slot,
    pacer: FramePacer,
    classifier: Option<CouplingModel>,
}

impl CouplingQuality {
    /// Loaded and checked when the procedure loads, so that a wrong model is
    /// refused at its line before anything moves.
    fn load_model(&mut self) -> Result<(), String> {
        self.classifier = self.model.as_ref().map(CouplingModel::load).transpose()?;
        Ok(())
    }
}

impl Skill<Rig> for CouplingQuality {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let frame = match self.pacer.next(cx, self.period) {
            Ok(Some(f)) => f,
            Ok(None) => return Status::Running,
            Err(e) => {
                cx.log(format!("coupling_quality: {e}"));
                return Status::Failure;
            }
        };
        let classical: Vec<f64>;
        let slices = match GrayImage::from_frame(&frame.image) {
            Err(e) => Err(e.to_string()),
            Ok(image) => match &mut self.classifier {
                Some(m) => m.decoupling(&image),
                None => {
                    classical = slice_coupling(&image, SLICES);
                    Ok(&classical[..])
                }
            },
        };
        let slices = match slices {
            Ok(s) => s,
            Err(e) => {
                cx.log(format!("coupling_quality: {e}"));
                return Status::Failure;
            }
        };
        let (mean, _) = thirds(slices);
        // Both declared as plain numbers: no refusal.
        let _ = cx.bb.set(self.com, Value::Quantity(Quantity::new(c_com(slices), Dim::NONE)));
        let _ = cx.bb.set(self.mean, Value::Quantity(Quantity::new(mean, Dim::NONE)));
        Status::Running
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Speckle-like tissue (60-180) with columns from `dark_from` on black
    /// apart from a reverberation line every 40 rows.
    fn frame(w: usize, h: usize, dark_from: usize) -> Vec<u8> {
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        (0..w * h)
            .map(|i| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                let (x, y) = (i % w, i / w);
                if x >= dark_from { if y % 40 < 2 { 120 } else { (s >> 61) as u8 } } else { 60 + (s >> 57) as u8 }
            })
            .collect()
    }

    #[test]
    fn eq3_is_zero_when_coupled_and_moves_toward_the_decoupled_side() {
        let (w, h) = (256, 200);
        let coupled = frame(w, h, w);
        let c = slice_coupling(&GrayImage::new(w, h, &coupled).unwrap(), SLICES);
        assert_eq!(c.len(), SLICES);
        assert!(c.iter().all(|&v| v < 0.01), "{c:?}");
        assert!(c_com(&c).abs() < 0.01);

        // Right half off: c_COM at +0.5 (see the doc), the right third off.
        let right_off = frame(w, h, w / 2);
        let c = slice_coupling(&GrayImage::new(w, h, &right_off).unwrap(), SLICES);
        let com = c_com(&c);
        assert!((com - 0.5).abs() < 0.05, "c_COM {com}, {c:?}");
        let (mean, t) = thirds(&c);
        assert!((mean - 0.5).abs() < 0.06 && t[0] < 0.01 && t[2] > 0.95, "{mean} {t:?}");

        // The mirror image: the same magnitude, the other sign.
        let mirrored: Vec<u8> = right_off.chunks(w).flat_map(|r| r.iter().rev().copied()).collect();
        let c2 = slice_coupling(&GrayImage::new(w, h, &mirrored).unwrap(), SLICES);
        assert!((c_com(&c2) + com).abs() < 0.05);

        // A quarter off on the right: between, and past the 0.1 threshold.
        let quarter = frame(w, h, 3 * w / 4);
        let c = slice_coupling(&GrayImage::new(w, h, &quarter).unwrap(), SLICES);
        let q = c_com(&c);
        assert!(q > 0.1 && q < com, "{q}");

        // All off: c_COM back at 0, but the mean says the face is off.
        let all = frame(w, h, 0);
        let c = slice_coupling(&GrayImage::new(w, h, &all).unwrap(), SLICES);
        assert!(c_com(&c).abs() < 0.01 && thirds(&c).0 > 0.95);
    }

    #[test]
    fn eq3_by_hand() {
        // Four slices at d = -1.5, -0.5, 0.5, 1.5: only the last decoupled.
        assert!((c_com(&[0.0, 0.0, 0.0, 1.0]) - 1.5 / 4.0).abs() < 1e-12);
        assert_eq!(c_com(&[]), 0.0);
        assert_eq!(c_com(&[1.0]), 0.0);
    }
}
