//! Learned segmentation in-process (issue 18): an ONNX model run by tract
//! (pure Rust, no native library), behind the same outputs as the classical
//! segmentation ([`super::segmentation`]): seed 003 segments the lumen with a
//! U-Net, and a site brings its own trained model as ONNX, the format every
//! framework exports.
//!
//! The contract a model must meet, checked when the procedure loads (so that
//! `sonotree check` refuses a wrong model at its line):
//! - one input, float32 `[1, 1, H, W]` with H and W fixed: the grey frame
//!   resampled to H x W by area averaging ([`resample_area`]), grey / 255;
//! - one output, float32 `[1, 1, h, w]` with h <= H and w <= W: the
//!   probability that each cell of an h x w grid over the frame is lumen.
//!
//! tools/models/train_segmentation.py trains the shipped models
//! (models/vessel_unet.onnx, models/carotid_unet.onnx) on labelled simulator
//! frames and writes them. The coupling classifier ([`CouplingModel`], seed
//! 003's DC-Net, models/coupling_dcnet.onnx) has a contract of its own, and
//! tools/models/train_coupling.py trains it.

use sonotree_engine::skill::FileParam;
use tract_onnx::prelude::*;

use super::lumen::neighbours4;
use super::segmentation::VesselInstance;
use super::template::GrayImage;

/// Smallest input side a segmentation model may take, px.
const MIN_INPUT_SIDE: usize = 16;
/// A cell is lumen above this probability.
const LUMEN_PROBABILITY: f32 = 0.5;

/// A loaded, checked segmentation model and the buffers it runs in.
pub struct SegmentationModel {
    runner: Runner,
    /// Input (H, W) and output (h, w) sizes.
    input: (usize, usize),
    output: (usize, usize),
    resampler: AreaResampler,
    /// The last frame's output, kept so its buffer is reused.
    probabilities: Vec<f32>,
}

impl std::fmt::Debug for SegmentationModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SegmentationModel").field("input", &self.input).field("output", &self.output).finish()
    }
}

/// The concrete dims of a shape, or None where one is symbolic.
fn dims(shape: &ShapeFact) -> Vec<Option<usize>> {
    shape.iter().map(|d| d.as_i64().and_then(|d| usize::try_from(d).ok())).collect()
}

fn show(dims: &[Option<usize>]) -> String {
    let d: Vec<String> = dims.iter().map(|d| d.map_or("?".into(), |d| d.to_string())).collect();
    format!("[{}]", d.join(", "))
}

/// A checked ONNX model made runnable, and what its check found.
struct Planned<T> {
    state: TypedSimpleState,
    found: T,
}

/// A planned model and its input tensor, allocated once and written in
/// place frame after frame; the output is copied into the caller's buffer.
/// What still allocates on a frame is tract's own: each node of the plan
/// returns its outputs in new tensors (tract 0.23 keeps no arena on the
/// CPU), the same number on every frame and freed within it
/// (skills/tests/model_allocations.rs counts them).
struct Runner {
    state: TypedSimpleState,
    /// The state holds clones of it only while it runs ([`Runner::run`]
    /// resets the turn after), so it is ours to write between runs.
    input: Arc<Tensor>,
}

impl Runner {
    fn new(state: TypedSimpleState, shape: &[usize]) -> Result<Runner, String> {
        let input = Tensor::zero::<f32>(shape).map_err(|e| e.to_string())?;
        Ok(Runner { state, input: Arc::new(input) })
    }

    /// The input as last written (row-major).
    fn input(&self) -> &[f32] {
        self.input.to_plain_array_view::<f32>().ok().and_then(|v| v.to_slice()).unwrap_or(&[])
    }

    /// The input, to write the next frame into.
    fn input_mut(&mut self) -> Result<&mut [f32], String> {
        let tensor = Arc::get_mut(&mut self.input).ok_or("the model's input is still held by its last run")?;
        let view = tensor.to_plain_array_view_mut::<f32>().map_err(|e| e.to_string())?;
        view.into_slice().ok_or_else(|| "the model's input is not contiguous".into())
    }

    /// Run on the input and copy the one output into `out`; an output that
    /// is not finite is an error.
    fn run(&mut self, out: &mut Vec<f32>) -> Result<(), String> {
        let result = self.state.run(tvec!(TValue::from_const(self.input.clone())));
        let copied = result.map_err(|e| format!("the model failed on a frame: {e}")).and_then(|outputs| {
            let view = outputs[0].to_plain_array_view::<f32>().map_err(|e| e.to_string())?;
            out.clear();
            out.extend(view.iter().copied());
            Ok(())
        });
        // Drop the state's values (its clones of the input among them).
        self.state.reset_turn().map_err(|e| e.to_string())?;
        copied?;
        if out.iter().any(|x| !x.is_finite()) {
            return Err("the model gave a non-finite output".into());
        }
        Ok(())
    }
}

/// Parse `file` (the bytes the loader read and hashed) as an ONNX model
/// with one input and one output, both float32, let `check` accept their
/// shapes (its error says what the skill needs), and plan it. The model is
/// self-contained: weights kept in external data files would not be in the
/// hash, so they are not read. An error, never a panic, for a file tract
/// cannot read: a panic in the parser is caught and reported as a corrupt
/// file.
fn load_checked<T>(
    file: &FileParam,
    what: &str,
    check: impl FnOnce(&[Option<usize>], &[Option<usize>]) -> Result<T, String>,
) -> Result<Planned<T>, String> {
    let shown = file.path.display();
    let inner = || -> Result<Planned<T>, String> {
        let model = tract_onnx::onnx()
            .model_for_read(&mut &file.bytes[..])
            .map_err(|e| format!("not an ONNX model tract can read ({})", root_cause(&e)))?;
        let (inputs, outputs) = (model.inputs.len(), model.outputs.len());
        if inputs != 1 || outputs != 1 {
            return Err(format!("it has {inputs} inputs and {outputs} outputs; {what} has one of each"));
        }
        let model = model.into_typed().map_err(|e| format!("its graph does not type-check ({})", root_cause(&e)))?;
        let (input, output) =
            (model.input_fact(0).map_err(|e| e.to_string())?, model.output_fact(0).map_err(|e| e.to_string())?);
        let found = check(&dims(&input.shape), &dims(&output.shape))?;
        for (side, dt) in [("input", input.datum_type), ("output", output.datum_type)] {
            if dt != f32::datum_type() {
                return Err(format!("its {side} is {dt:?}; the skill exchanges float32 with it"));
            }
        }
        let plan = model
            .into_optimized()
            .and_then(|m| m.into_runnable())
            .map_err(|e| format!("tract cannot plan it ({})", root_cause(&e)))?;
        let state = plan.spawn().map_err(|e| format!("tract cannot run it ({})", root_cause(&e)))?;
        Ok(Planned { state, found })
    };
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(inner)) {
        Ok(Ok(m)) => Ok(m),
        Ok(Err(e)) => Err(format!("model {shown}: {e}")),
        Err(_) => Err(format!("model {shown}: not a model tract can read (its parser failed on the file)")),
    }
}

impl SegmentationModel {
    /// Load `file`, check it against the contract above and make it
    /// runnable. The error says what is wrong and what the skill needs.
    pub fn load(file: &FileParam) -> Result<SegmentationModel, String> {
        let Planned { state, found: (input, output) } =
            load_checked(file, "a segmentation model", |input_dims, output_dims| {
                let wanted = "one grey frame, float32 [1, 1, H, W] with H and W fixed (at least 16)";
                let (h, w) = match input_dims {
                    [Some(1), Some(1), Some(h), Some(w)] if *h >= MIN_INPUT_SIDE && *w >= MIN_INPUT_SIDE => (*h, *w),
                    _ => return Err(format!("its input is {}; the skill gives it {wanted}", show(input_dims))),
                };
                match output_dims {
                    [Some(1), Some(1), Some(oh), Some(ow)] if *oh <= h && *ow <= w && *oh > 0 && *ow > 0 => {
                        Ok(((h, w), (*oh, *ow)))
                    }
                    _ => Err(format!(
                        "its output is {}; the skill reads one lumen probability map, float32 [1, 1, h, w] \
                         with h <= {h} and w <= {w}",
                        show(output_dims)
                    )),
                }
            })?;
        Ok(SegmentationModel {
            runner: Runner::new(state, &[1, 1, input.0, input.1])?,
            input,
            output,
            probabilities: Vec::with_capacity(output.0 * output.1),
            resampler: AreaResampler::default(),
        })
    }

    /// Output grid (rows, columns).
    pub fn output_size(&self) -> (usize, usize) {
        self.output
    }

    /// The model's input for the last frame given to [`Self::probabilities`]
    /// ([1, 1, H, W], row-major): for checking tract against another runtime.
    pub fn last_input(&self) -> &[f32] {
        self.runner.input()
    }

    /// Input size (rows, columns).
    pub fn input_size(&self) -> (usize, usize) {
        self.input
    }

    /// The lumen probability of each output cell (row-major, `output_size`).
    pub fn probabilities(&mut self, image: &GrayImage) -> Result<&[f32], String> {
        let (h, w) = self.input;
        let input = self.runner.input_mut()?;
        self.resampler.resample(image.pixels, (image.width, image.height), (w, h), input);
        input.iter_mut().for_each(|p| *p /= 255.0);
        self.runner.run(&mut self.probabilities)?;
        Ok(&self.probabilities)
    }

    /// The vessel instances of a frame: [`instances`] of its probabilities.
    pub fn segment(&mut self, image: &GrayImage, min_diameter_px: f64) -> Result<Vec<VesselInstance>, String> {
        let grid = self.output;
        let p = self.probabilities(image)?;
        Ok(instances(p, grid, image, min_diameter_px))
    }
}

/// Smallest slice side a coupling model may take, px.
const MIN_SLICE_SIDE: usize = 4;

/// A loaded, checked coupling classifier (seed 003's DC-Net) and its buffers.
///
/// Its contract, checked when the procedure loads:
/// - one input, float32 `[S, 1, H, W]`, all fixed: the frame cut into S
///   overlapping slices as [`slice_windows`] cuts it, each resampled to
///   H x W by area averaging, grey / 255;
/// - one output, float32 `[S, 2]`: per slice the softmax over (coupled,
///   decoupled); the second is the slice's decoupling, 0 to 1, as the
///   paper reads its softmax.
pub struct CouplingModel {
    /// Its input: the slices, resampled, one after the other (S x H x W).
    runner: Runner,
    /// Slices, and each slice's input (H, W).
    slices: usize,
    input: (usize, usize),
    /// The frame width the windows are for, the windows, and the one
    /// being resampled.
    windows: (usize, Vec<(usize, usize)>),
    window: Vec<u8>,
    resampler: AreaResampler,
    output: Vec<f32>,
    /// Each slice's decoupling, for the last frame.
    decoupling: Vec<f64>,
}

impl std::fmt::Debug for CouplingModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CouplingModel").field("slices", &self.slices).field("input", &self.input).finish()
    }
}

/// The column windows (first column, width) of `n` overlapping slices over
/// `width` columns, left to right: slice i starts at floor(i s), s = width /
/// (n + 1), and all are round(2 s) wide, so each holds half of each
/// neighbour (seed 003) and all resample alike (the last is moved in, if
/// rounding would take it past the edge). tools/models/train_coupling.py
/// cuts its training slices the same way.
pub fn slice_windows(width: usize, n: usize) -> Vec<(usize, usize)> {
    let step = width as f64 / (n.max(1) + 1) as f64;
    let w = ((2.0 * step).round() as usize).clamp(1, width.max(1));
    (0..n).map(|i| (((i as f64 * step) as usize).min(width.saturating_sub(w)), w)).collect()
}

impl CouplingModel {
    /// Load `file`, check it against the contract above and make it runnable.
    pub fn load(file: &FileParam) -> Result<CouplingModel, String> {
        let Planned { state, found: (slices, input) } =
            load_checked(file, "a coupling classifier", |input_dims, output_dims| {
                let (s, h, w) = match input_dims {
                    [Some(s), Some(1), Some(h), Some(w)] if *s > 0 && *h >= MIN_SLICE_SIDE && *w >= MIN_SLICE_SIDE => {
                        (*s, *h, *w)
                    }
                    _ => {
                        return Err(format!(
                            "its input is {}; the skill gives it the frame's slices, float32 [S, 1, H, W] \
                             with S, H and W fixed (H and W at least 4)",
                            show(input_dims)
                        ));
                    }
                };
                match output_dims {
                    [Some(n), Some(2)] if *n == s => Ok((s, (h, w))),
                    _ => Err(format!(
                        "its output is {}; the skill reads a softmax over (coupled, decoupled) per slice, \
                         float32 [{s}, 2]",
                        show(output_dims)
                    )),
                }
            })?;
        Ok(CouplingModel {
            runner: Runner::new(state, &[slices, 1, input.0, input.1])?,
            slices,
            input,
            windows: (0, vec![]),
            window: vec![],
            resampler: AreaResampler::default(),
            output: Vec::with_capacity(2 * slices),
            decoupling: Vec::with_capacity(slices),
        })
    }

    /// Slices per frame, and each slice's input size (rows, columns).
    pub fn slices(&self) -> usize {
        self.slices
    }
    pub fn input_size(&self) -> (usize, usize) {
        self.input
    }

    /// The model's input for the last frame given to [`Self::decoupling`]
    /// ([S, 1, H, W], row-major).
    pub fn last_input(&self) -> &[f32] {
        self.runner.input()
    }

    /// Each slice's decoupling, 0 (coupled) to 1, left to right (what
    /// [`super::coupling::slice_coupling`] gives by the classical method).
    pub fn decoupling(&mut self, image: &GrayImage) -> Result<&[f64], String> {
        let (h, w) = self.input;
        if image.width == 0 || image.height == 0 {
            return Err("the frame is empty".into());
        }
        if self.windows.0 != image.width {
            self.windows = (image.width, slice_windows(image.width, self.slices));
        }
        let input = self.runner.input_mut()?;
        for (&(x0, width), slice) in self.windows.1.iter().zip(input.chunks_exact_mut(h * w)) {
            self.window.clear();
            for row in image.pixels.chunks_exact(image.width) {
                self.window.extend_from_slice(&row[x0..x0 + width]);
            }
            self.resampler.resample(&self.window, (width, image.height), (w, h), slice);
            slice.iter_mut().for_each(|p| *p /= 255.0);
        }
        self.runner.run(&mut self.output)?;
        Ok(self.decoupled())
    }

    /// [`Self::decoupling`] of slices already cut and resampled
    /// ([S, 1, H, W], as [`Self::last_input`] gives them): inference alone.
    pub fn decoupling_of_input(&mut self, slices: &[f32]) -> Result<&[f64], String> {
        let input = self.runner.input_mut()?;
        if slices.len() != input.len() {
            let (h, w) = self.input;
            return Err(format!("{} values given; the model takes {} x {h} x {w}", slices.len(), self.slices));
        }
        input.copy_from_slice(slices);
        self.runner.run(&mut self.output)?;
        Ok(self.decoupled())
    }

    /// The softmax's decoupled column.
    fn decoupled(&mut self) -> &[f64] {
        self.decoupling.clear();
        self.decoupling.extend(self.output.chunks_exact(2).map(|p| f64::from(p[1]).clamp(0.0, 1.0)));
        &self.decoupling
    }
}

fn root_cause(e: &TractError) -> String {
    e.root_cause().to_string()
}

/// Resample a `from` (width, height) grey image to `to` (width, height) by
/// area averaging: each output pixel the mean of the input pixels its
/// footprint covers, with fractional weights at its edges (what the
/// training script does, tools/models/train_segmentation.py `resample`).
pub fn resample_area(pixels: &[u8], from: (usize, usize), to: (usize, usize), out: &mut Vec<f32>) {
    out.clear();
    out.resize(to.0 * to.1, 0.0);
    AreaResampler::default().resample(pixels, from, to, out);
}

/// [`resample_area`] keeping its weights and row buffer between frames of
/// one size (a run's frames all have the probe's size): no weights
/// recomputed or buffer allocated per frame.
#[derive(Debug, Default)]
pub struct AreaResampler {
    sizes: Option<((usize, usize), (usize, usize))>,
    wx: Vec<Vec<(usize, f32)>>,
    wy: Vec<Vec<(usize, f32)>>,
    rows: Vec<f32>,
}

impl AreaResampler {
    /// Into `out`, which holds `to.0 * to.1` values (a model's input).
    pub fn resample(&mut self, pixels: &[u8], from: (usize, usize), to: (usize, usize), out: &mut [f32]) {
        if self.sizes != Some((from, to)) {
            self.wx = area_weights(from.0, to.0);
            self.wy = area_weights(from.1, to.1);
            self.sizes = Some((from, to));
        }
        // Rows first (each input row to the output's columns), then columns.
        self.rows.clear();
        self.rows.resize(from.1 * to.0, 0.0);
        for y in 0..from.1 {
            let row = &pixels[y * from.0..(y + 1) * from.0];
            for (ox, taps) in self.wx.iter().enumerate() {
                self.rows[y * to.0 + ox] = taps.iter().map(|&(i, wt)| wt * row[i] as f32).sum();
            }
        }
        out.fill(0.0);
        for (oy, taps) in self.wy.iter().enumerate() {
            for &(i, wt) in taps {
                let src = &self.rows[i * to.0..(i + 1) * to.0];
                for (o, s) in out[oy * to.0..(oy + 1) * to.0].iter_mut().zip(src) {
                    *o += wt * s;
                }
            }
        }
    }
}

/// Per output cell, the input indices it covers and their weights (sum 1).
fn area_weights(n_in: usize, n_out: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|o| {
            let (lo, hi) = (o as f64 * scale, (o + 1) as f64 * scale);
            let taps: Vec<(usize, f64)> = (lo.floor() as usize..(hi.ceil() as usize).min(n_in))
                .map(|i| (i, hi.min(i as f64 + 1.0) - lo.max(i as f64)))
                .filter(|&(_, w)| w > 0.0)
                .collect();
            let total: f64 = taps.iter().map(|t| t.1).sum();
            taps.into_iter().map(|(i, w)| (i, (w / total) as f32)).collect()
        })
        .collect()
}

/// The 4-connected groups of `lumen` cells on a `grid` (rows, columns) of
/// cells of `cell_area_px`, those of at least `min_diameter_px` (the
/// diameter of the circle of their area).
pub(crate) fn kept_groups(
    lumen: &[bool],
    grid: (usize, usize),
    cell_area_px: f64,
    min_diameter_px: f64,
) -> Vec<Vec<usize>> {
    let (gh, gw) = grid;
    let mut label = vec![u32::MAX; gw * gh];
    let mut groups: Vec<Vec<usize>> = vec![];
    for start in 0..gw * gh {
        if !lumen[start] || label[start] != u32::MAX {
            continue;
        }
        let id = groups.len() as u32;
        let mut cells = vec![start];
        label[start] = id;
        let mut i = 0;
        while i < cells.len() {
            let c = cells[i];
            i += 1;
            for n in neighbours4(c, gw, gh) {
                if lumen[n] && label[n] == u32::MAX {
                    label[n] = id;
                    cells.push(n);
                }
            }
        }
        groups.push(cells);
    }
    let min_cells = std::f64::consts::PI * (min_diameter_px / 2.0).powi(2) / cell_area_px;
    groups.retain(|g| g.len() as f64 >= min_cells);
    groups
}

/// The lumen mask of a probability map at a frame's pixels (`size`: width,
/// height; one byte per pixel, `value` in a lumen, 0 elsewhere), of the
/// groups [`instances`] keeps: each pixel takes its cell's.
pub fn lumen_mask(
    p: &[f32],
    grid: (usize, usize),
    size: (usize, usize),
    min_diameter_px: f64,
    value: u8,
    mask: &mut Vec<u8>,
) {
    let (gh, gw) = grid;
    let (w, h) = size;
    let lumen: Vec<bool> = p.iter().map(|&x| x > LUMEN_PROBABILITY).collect();
    let cell_area = (w as f64 / gw as f64) * (h as f64 / gh as f64);
    let mut kept = vec![false; gw * gh];
    for g in kept_groups(&lumen, grid, cell_area, min_diameter_px) {
        g.into_iter().for_each(|c| kept[c] = true);
    }
    mask.clear();
    mask.resize(w * h, 0);
    for y in 0..h {
        let gy = (y * gh / h).min(gh - 1);
        for x in 0..w {
            if kept[gy * gw + (x * gw / w).min(gw - 1)] {
                mask[y * w + x] = value;
            }
        }
    }
}

/// The vessel instances of a lumen probability map `p` on a `grid` (rows,
/// columns) over `image`: the 4-connected groups of lumen cells, largest
/// first, none smaller than `min_diameter_px`, each with its ellipse from
/// its second moments in frame pixels (as [`super::segmentation`] fits
/// them), cut when it touches the grid's edge. A network trained on true
/// lumen marks no fading band as lumen, so its whole area is lumen
/// (`lumen_area_px`); the contrast is the frame's grey inside against the
/// median outside.
pub fn instances(p: &[f32], grid: (usize, usize), image: &GrayImage, min_diameter_px: f64) -> Vec<VesselInstance> {
    let (gh, gw) = grid;
    let (sx, sy) = (image.width as f64 / gw as f64, image.height as f64 / gh as f64);
    let lumen: Vec<bool> = p.iter().map(|&x| x > LUMEN_PROBABILITY).collect();
    let groups = kept_groups(&lumen, grid, sx * sy, min_diameter_px);
    let grey_of_cell = |c: usize| -> f64 {
        let (x0, y0) = (((c % gw) as f64 * sx) as usize, ((c / gw) as f64 * sy) as usize);
        let (x1, y1) = ((x0 + sx.ceil() as usize).min(image.width), (y0 + sy.ceil() as usize).min(image.height));
        let (mut sum, mut n) = (0.0, 0usize);
        for y in y0..y1 {
            for &g in &image.pixels[y * image.width + x0..y * image.width + x1] {
                sum += g as f64;
                n += 1;
            }
        }
        if n == 0 { 0.0 } else { sum / n as f64 }
    };
    // The tissue's grey: the median of the cells outside every lumen (a
    // stride keeps it cheap; the tissue is most of the image).
    let mut outside: Vec<f64> = (0..gw * gh).step_by(7).filter(|&c| !lumen[c]).map(grey_of_cell).collect();
    let tissue = if outside.is_empty() {
        0.0
    } else {
        let mid = outside.len() / 2;
        *outside.select_nth_unstable_by(mid, f64::total_cmp).1
    };
    let cell_area = sx * sy;
    let mut found: Vec<VesselInstance> = groups
        .iter()
        .map(|cells| {
            let area_px = cells.len() as f64 * cell_area;
            let centre = |c: usize| [((c % gw) as f64 + 0.5) * sx, ((c / gw) as f64 + 0.5) * sy];
            let n = cells.len() as f64;
            let (mut mx, mut my) = (0.0, 0.0);
            for &c in cells {
                let [x, y] = centre(c);
                mx += x / n;
                my += y / n;
            }
            // A cell is a square of its own: its variance adds s^2 / 12.
            let (mut sxx, mut syy, mut sxy) = (sx * sx / 12.0, sy * sy / 12.0, 0.0);
            let (mut l, mut t, mut r, mut b) = (f64::INFINITY, f64::INFINITY, 0f64, 0f64);
            let mut cut = false;
            let mut grey = 0.0;
            for &c in cells {
                let [x, y] = centre(c);
                sxx += (x - mx).powi(2) / n;
                syy += (y - my).powi(2) / n;
                sxy += (x - mx) * (y - my) / n;
                l = l.min(x - sx / 2.0);
                t = t.min(y - sy / 2.0);
                r = r.max(x + sx / 2.0);
                b = b.max(y + sy / 2.0);
                let (gx, gy) = (c % gw, c / gw);
                cut |= gx == 0 || gy == 0 || gx + 1 == gw || gy + 1 == gh;
                grey += grey_of_cell(c) / n;
            }
            let half_trace = (sxx + syy) / 2.0;
            let root = (((sxx - syy) / 2.0).powi(2) + sxy * sxy).sqrt();
            let (major, minor) = (half_trace + root, (half_trace - root).max(0.0));
            VesselInstance {
                center_px: [mx, my],
                semi_axes_px: [2.0 * major.sqrt(), 2.0 * minor.sqrt()],
                angle_rad: 0.5 * (2.0 * sxy).atan2(sxx - syy),
                area_px,
                lumen_area_px: area_px,
                contrast: if tissue > 0.0 { (1.0 - grey / tissue).clamp(0.0, 1.0) } else { 0.0 },
                cut,
                bounds_px: [l, t, r, b],
            }
        })
        .collect();
    found.sort_by(|a, b| b.area_px.total_cmp(&a.area_px));
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_resampling_averages_what_each_output_pixel_covers() {
        // 4 x 2 -> 2 x 1: each output pixel the mean of a 2 x 2 block.
        let px = [0u8, 10, 20, 30, 40, 50, 60, 70];
        let mut out = vec![];
        resample_area(&px, (4, 2), (2, 1), &mut out);
        assert_eq!(out, vec![25.0, 45.0]);
        // 3 -> 2: the middle pixel is split half and half.
        let mut out = vec![];
        resample_area(&[0, 30, 60], (3, 1), (2, 1), &mut out);
        assert!((out[0] - 10.0).abs() < 1e-4 && (out[1] - 50.0).abs() < 1e-4, "{out:?}");
    }

    #[test]
    fn slices_are_equal_windows_inside_the_image_each_half_over_its_neighbours() {
        for width in [64usize, 256, 500, 512, 640, 33] {
            let windows = slice_windows(width, 32);
            assert_eq!(windows.len(), 32);
            let w = windows[0].1;
            let step = width as f64 / 33.0;
            assert!(windows.iter().all(|&(x0, sw)| sw == w && x0 + sw <= width), "{width}: {windows:?}");
            assert!(((w as f64) - 2.0 * step).abs() <= 0.5 + 1e-9, "{width}: {w}");
            // Starts one step apart (up to a pixel), so a slice overlaps each neighbour by half.
            for (i, &(x0, _)) in windows.iter().enumerate() {
                assert!((x0 as f64 - i as f64 * step).abs() <= 1.0, "{width}: slice {i} at {x0}");
            }
        }
    }

    #[test]
    fn a_probability_map_gives_its_lumens_largest_first_with_their_ellipses() {
        // A 32 x 32 grid over a 64 x 128 frame (cells 2 x 4 px): a disc of
        // radius 6 cells at (12, 16), and a small blob cut by the left edge.
        let (gw, gh) = (32usize, 32usize);
        let mut p = vec![0f32; gw * gh];
        for y in 0..gh {
            for x in 0..gw {
                let (dx, dy) = (x as f64 + 0.5 - 12.0, y as f64 + 0.5 - 16.0);
                if dx * dx + dy * dy <= 36.0 || (x < 2 && (2..5).contains(&y)) {
                    p[y * gw + x] = 0.9;
                }
            }
        }
        let pixels: Vec<u8> =
            (0..64 * 128).map(|i| if p[(i / 64 / 4) * gw + (i % 64) / 2] > 0.5 { 10 } else { 100 }).collect();
        let image = GrayImage::new(64, 128, &pixels).unwrap();
        let found = instances(&p, (gh, gw), &image, 1.0);
        assert_eq!(found.len(), 2);
        let disc = found[0];
        assert!((disc.center_px[0] - 24.0).abs() < 0.5 && (disc.center_px[1] - 64.0).abs() < 0.5, "{disc:?}");
        // Semi-axes: 6 cells across is 12 px; down, 24 px (the major axis).
        assert!((disc.semi_axes_px[0] - 24.0).abs() < 1.5 && (disc.semi_axes_px[1] - 12.0).abs() < 1.0, "{disc:?}");
        assert!(!disc.cut && found[1].cut);
        assert!((disc.contrast - 0.9).abs() < 0.01, "{}", disc.contrast);
        // The minimum diameter drops the small one.
        assert_eq!(instances(&p, (gh, gw), &image, 10.0).len(), 1);
    }
}
