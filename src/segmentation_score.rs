//! `sonotree score-segmentation DIR`: the lumen segmentation `segment_vessel`
//! runs, or with `--target tumor` the tumour's of `segment_tumor` (classical,
//! or a model with `--model`), scored against true masks, frame by frame, by
//! the Dice coefficient. The frames are those `sonotree run --frames DIR
//! --labels` writes (`NAME.png` and `NAME_lumen.png` or `NAME_tumor.png`), so a
//! trained model and the classical method are compared on the same frames,
//! through the same code the skill runs (issue 18). Every frame is scored;
//! what no image shows (a decoupled column, a bone's shadow: the mask's
//! unseen label) counts neither way, and a frame whose lumen lies wholly
//! there is a frame without a lumen (where segmenting one is a false lumen).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sonotree_drivers::sim::probe::{LUMEN_LABEL, UNSEEN_LABEL};
use sonotree_engine::skill::FileParam;
use sonotree_skills::marking::tumor::find_tumor;
use sonotree_skills::perception::model::{SegmentationModel, lumen_mask};
use sonotree_skills::perception::segmentation::segment_with_mask;
use sonotree_skills::perception::template::GrayImage;
use sonotree_skills::planning::reconstruction::LUMEN;

/// What is segmented and scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Target {
    /// The vessels' lumen (`segment_vessel`), against `NAME_lumen.png`.
    Lumen,
    /// The tumour (`segment_tumor`, its default dark fraction), against `NAME_tumor.png`.
    Tumor,
}

/// `segment_tumor`'s default: a cell is tumour below this fraction of the
/// tissue's grey.
const TUMOR_DARK_FRACTION: f64 = 0.7;

/// One frame's score.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FrameScore {
    pub frame: String,
    /// Pixels in the true lumen, in the segmented one, in both.
    pub truth_px: u64,
    pub segmented_px: u64,
    pub overlap_px: u64,
}

impl FrameScore {
    /// 2 |A n B| / (|A| + |B|); `None` when neither has a lumen.
    pub fn dice(&self) -> Option<f64> {
        let total = self.truth_px + self.segmented_px;
        (total > 0).then(|| 2.0 * self.overlap_px as f64 / total as f64)
    }
}

/// Per group of frames (the directory they are in: one run), and in all.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GroupScore {
    pub group: String,
    pub frames: usize,
    /// Frames with a true lumen: their Dice's mean and standard deviation.
    pub with_lumen: usize,
    pub dice_mean: f64,
    pub dice_std: f64,
    /// Dice of all the group's pixels at once.
    pub dice_pooled: f64,
    /// Frames without a true lumen in which a lumen was segmented.
    pub false_lumen_frames: usize,
}

fn group_score(group: &str, frames: &[&FrameScore]) -> GroupScore {
    let dice: Vec<f64> = frames.iter().filter(|f| f.truth_px > 0).filter_map(|f| f.dice()).collect();
    let n = dice.len().max(1) as f64;
    let mean = dice.iter().sum::<f64>() / n;
    let std = (dice.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n).sqrt();
    let (overlap, total) =
        frames.iter().fold((0u64, 0u64), |(o, t), f| (o + f.overlap_px, t + f.truth_px + f.segmented_px));
    GroupScore {
        group: group.to_string(),
        frames: frames.len(),
        with_lumen: dice.len(),
        dice_mean: mean,
        dice_std: std,
        dice_pooled: if total > 0 { 2.0 * overlap as f64 / total as f64 } else { 1.0 },
        false_lumen_frames: frames.iter().filter(|f| f.truth_px == 0 && f.segmented_px > 0).count(),
    }
}

/// The labelled frames under `dir` (recursively), in name order: (frame,
/// label) paths, the label being `NAME{suffix}` beside `NAME.png`.
pub(crate) fn labelled_frames(dir: &Path, suffix: &str, out: &mut Vec<(PathBuf, PathBuf)>) -> std::io::Result<()> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)?.map(|e| e.map(|e| e.path())).collect::<Result<_, _>>()?;
    entries.sort();
    for p in entries {
        if p.is_dir() {
            labelled_frames(&p, suffix, out)?;
        } else if let Some(stem) = p.to_str().and_then(|s| s.strip_suffix(suffix)) {
            out.push((PathBuf::from(format!("{stem}.png")), p));
        }
    }
    Ok(())
}

/// An 8-bit grey PNG: (width, height, pixels).
pub fn read_grey_png(path: &Path) -> Result<(usize, usize, Vec<u8>), String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut reader =
        png::Decoder::new(std::io::BufReader::new(file)).read_info().map_err(|e| format!("{}: {e}", path.display()))?;
    let mut buf = vec![0; reader.output_buffer_size().ok_or_else(|| format!("{}: too large", path.display()))?];
    let info = reader.next_frame(&mut buf).map_err(|e| format!("{}: {e}", path.display()))?;
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Eight {
        return Err(format!("{}: not an 8-bit grey PNG", path.display()));
    }
    buf.truncate(info.buffer_size());
    Ok((info.width as usize, info.height as usize, buf))
}

/// Score every labelled frame under `dir` for `target`; with `model`, that
/// model's segmentation, else the classical one; instances under
/// `min_diameter_px` are dropped as the skill drops them.
pub fn score(
    dir: &Path,
    target: Target,
    model: Option<&Path>,
    min_diameter_px: f64,
) -> Result<Vec<FrameScore>, String> {
    let mut pairs = vec![];
    let suffix = match target {
        Target::Lumen => "_lumen.png",
        Target::Tumor => "_tumor.png",
    };
    labelled_frames(dir, suffix, &mut pairs).map_err(|e| format!("{}: {e}", dir.display()))?;
    if pairs.is_empty() {
        return Err(format!(
            "{}: no labelled frames (NAME.png with NAME{suffix}; `sonotree run --frames DIR --labels` writes them)",
            dir.display()
        ));
    }
    let mut model = model.map(|p| FileParam::read(p).and_then(|f| SegmentationModel::load(&f))).transpose()?;
    let mut mask = vec![];
    pairs
        .iter()
        .map(|(frame, truth)| {
            let (w, h, pixels) = read_grey_png(frame)?;
            let (tw, th, truth) = read_grey_png(truth)?;
            if (tw, th) != (w, h) {
                return Err(format!("{}: its mask is {tw} x {th}, the frame {w} x {h}", frame.display()));
            }
            let image = GrayImage::new(w, h, &pixels).map_err(|e| e.to_string())?;
            match (target, &mut model) {
                (Target::Lumen, Some(m)) => {
                    let grid = m.output_size();
                    let p = m.probabilities(&image)?;
                    lumen_mask(p, grid, (w, h), min_diameter_px, LUMEN, &mut mask);
                }
                (Target::Lumen, None) => {
                    segment_with_mask(&image, min_diameter_px, Some(&mut mask));
                }
                (Target::Tumor, m) => {
                    // The section segment_tumor takes, cut or not.
                    match find_tumor(m.as_mut(), &image, min_diameter_px, TUMOR_DARK_FRACTION)? {
                        Some(t) => t.paint(w, h, LUMEN, &mut mask),
                        None => {
                            mask.clear();
                            mask.resize(w * h, 0);
                        }
                    }
                }
            }
            let (mut t, mut s, mut o) = (0, 0, 0);
            // What cannot be seen (a decoupled column, a bone's shadow) is
            // scored neither way: a lumen there is in no image.
            for (&m, &tr) in mask.iter().zip(&truth).filter(|(_, tr)| **tr != UNSEEN_LABEL) {
                let (seg, tru) = (m == LUMEN, tr == LUMEN_LABEL);
                t += tru as u64;
                s += seg as u64;
                o += (seg && tru) as u64;
            }
            let name = frame.strip_prefix(dir).unwrap_or(frame).display().to_string();
            Ok(FrameScore { frame: name, truth_px: t, segmented_px: s, overlap_px: o })
        })
        .collect()
}

/// Scores by group (the frame's directory) and the whole set last.
pub fn summarise(frames: &[FrameScore]) -> Vec<GroupScore> {
    by_directory(frames, |f| &f.frame, group_score)
}

/// `score` of the frames of each directory (named by `frame`: one run), in
/// name order, and of all of them last.
pub(crate) fn by_directory<F, G>(frames: &[F], frame: impl Fn(&F) -> &str, score: impl Fn(&str, &[&F]) -> G) -> Vec<G> {
    let mut groups: BTreeMap<String, Vec<&F>> = BTreeMap::new();
    for f in frames {
        let group = Path::new(frame(f)).parent().map(|p| p.display().to_string()).unwrap_or_default();
        groups.entry(group).or_default().push(f);
    }
    let mut out: Vec<G> = groups.iter().map(|(g, fs)| score(g, fs)).collect();
    out.push(score("all", &frames.iter().collect::<Vec<_>>()));
    out
}

/// The summary as a markdown table.
pub fn table(groups: &[GroupScore]) -> String {
    let mut out = String::from(
        "| frames of | frames | with a lumen | Dice (mean +- sd) | Dice (pooled) | false lumen frames |\n|---|---|---|---|---|---|\n",
    );
    for g in groups {
        out.push_str(&format!(
            "| {} | {} | {} | {:.3} +- {:.3} | {:.3} | {} |\n",
            g.group, g.frames, g.with_lumen, g.dice_mean, g.dice_std, g.dice_pooled, g.false_lumen_frames
        ));
    }
    out
}
