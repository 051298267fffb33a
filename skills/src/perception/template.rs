//! Vessel template matching (seed 002, "Vessel template matching"): the
//! operator's cross-section `T` is compared with every placement in the image
//! `I` by the normalized cross-correlation of eq. 8,
//!
//! ```text
//! C_all(x, y) = sum T(x', y') I(x + x', y + y') / sqrt( sum T(x', y')^2 * sum I(x + x', y + y')^2 )
//! ```
//!
//! (OpenCV's `TM_CCORR_NORMED`), and the best matches, sorted in decreasing
//! order, are the candidates `C_v` handed to the vessel tracker (Algorithm 1).
//!
//! Cost: the numerator is a correlation, computed as a product of spectra
//! (real 2D FFT of the region, times the conjugate template spectrum, inverse
//! FFT); the `sum I^2` of the denominator comes from an integral image of the
//! squared region, four look-ups per placement. [`ncc_direct`] is the plain
//! sum of eq. 8, kept as the reference the fast path is tested against.
//!
//! [`NccMatcher::correlation_coefficient`] computes the zero-mean variant
//! instead, the correlation coefficient (OpenCV's `TM_CCOEFF_NORMED`) that
//! seed 000's catheter tracker matches with:
//!
//! ```text
//! R(x, y) = sum T'(x', y') I'(x + x', y + y') / sqrt( sum T'^2 * sum I'^2 ),
//! T' = T - mean(T),  I' = I - mean of I over the window
//! ```
//!
//! in [-1, 1], blind to the window's brightness as well as its contrast.
//! Because `sum T' = 0`, the numerator is the correlation of `T'` with the
//! raw image (one FFT product, as above); the window's `sum I` comes from a
//! second integral image. [`ccoeff_direct`] is its reference sum.

use std::fmt;
use std::sync::Arc;

use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};

/// Why an image operation could not run on the data it was given.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PerceptionError {
    /// The pixel buffer does not hold `width * height * channels` bytes.
    BufferSize { width: usize, height: usize, channels: usize, len: usize },
    /// A grey (1 channel) or colour (3 channels) image was expected.
    Channels { expected: usize, found: usize },
    /// The image or region is smaller than the template (or empty).
    TooSmall { width: usize, height: usize, need_width: usize, need_height: usize },
    /// A rectangle does not lie inside the image.
    OutOfImage,
    /// The template has no signal (all pixels black): eq. 8 is undefined.
    BlankTemplate,
    /// The template is one grey level: the correlation coefficient is undefined.
    FlatTemplate,
    /// A pixel spacing that is not a positive finite length.
    BadSpacing,
    /// More pixels than [`MAX_TEMPLATE_PIXELS`].
    TemplateTooLarge { width: usize, height: usize },
}

/// Largest template, in pixels (256 x 256): keeps its window sums of squares
/// within `u32` (see `NccMatcher::integral_of_squares`).
pub const MAX_TEMPLATE_PIXELS: usize = 256 * 256;

impl fmt::Display for PerceptionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PerceptionError::BufferSize { width, height, channels, len } => {
                write!(
                    f,
                    "a {width}x{height} image of {channels} channel(s) needs {} bytes, got {len}",
                    width * height * channels
                )
            }
            PerceptionError::Channels { expected, found } => {
                write!(f, "expected an image of {expected} channel(s), got {found}")
            }
            PerceptionError::TooSmall { width, height, need_width, need_height } => {
                write!(f, "a {width}x{height} px region is smaller than the {need_width}x{need_height} px template")
            }
            PerceptionError::OutOfImage => f.write_str("the rectangle lies outside the image"),
            PerceptionError::BlankTemplate => f.write_str("the template is black: nothing to correlate"),
            PerceptionError::FlatTemplate => f.write_str("the template is a single grey: no pattern to correlate"),
            PerceptionError::BadSpacing => f.write_str("the pixel spacing must be a positive length"),
            PerceptionError::TemplateTooLarge { width, height } => {
                write!(f, "a {width}x{height} px template is larger than the 256x256 px supported")
            }
        }
    }
}

impl std::error::Error for PerceptionError {}

/// A grey image borrowed from a frame: row-major, one byte per pixel.
#[derive(Debug, Clone, Copy)]
pub struct GrayImage<'a> {
    pub width: usize,
    pub height: usize,
    pub pixels: &'a [u8],
}

impl<'a> GrayImage<'a> {
    /// The image, or an error when the buffer does not match the size.
    pub fn new(width: usize, height: usize, pixels: &'a [u8]) -> Result<Self, PerceptionError> {
        if width.checked_mul(height) != Some(pixels.len()) {
            return Err(PerceptionError::BufferSize { width, height, channels: 1, len: pixels.len() });
        }
        Ok(GrayImage { width, height, pixels })
    }

    /// A B-mode frame as delivered by a probe driver; fails on colour frames.
    pub fn from_frame(image: &'a sonotree_engine::value::Image) -> Result<Self, PerceptionError> {
        if image.channels != 1 {
            return Err(PerceptionError::Channels { expected: 1, found: image.channels as usize });
        }
        GrayImage::new(image.width as usize, image.height as usize, &image.data)
    }

    /// The whole image as a rectangle.
    pub fn rect(&self) -> Rect {
        Rect { x: 0, y: 0, width: self.width, height: self.height }
    }

    fn row(&self, y: usize, x: usize, len: usize) -> &[u8] {
        let start = y * self.width + x;
        &self.pixels[start..start + len]
    }
}

/// An axis-aligned rectangle of pixels: top-left corner and size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    pub x: usize,
    pub y: usize,
    pub width: usize,
    pub height: usize,
}

impl Rect {
    /// Whether the rectangle lies inside a `width` x `height` image.
    pub fn fits(&self, width: usize, height: usize) -> bool {
        self.x.checked_add(self.width).is_some_and(|r| r <= width)
            && self.y.checked_add(self.height).is_some_and(|b| b <= height)
    }

    /// The rectangle of `size` (width, height) centred as near `center_px`
    /// (column, row) as the image allows; `None` when the image is smaller.
    pub fn centered(center_px: [f64; 2], size: (usize, usize), image: (usize, usize)) -> Option<Rect> {
        let (w, h) = size;
        let (iw, ih) = image;
        if w == 0 || h == 0 || w > iw || h > ih || !center_px.iter().all(|c| c.is_finite()) {
            return None;
        }
        let place = |c: f64, len: usize, max: usize| ((c - len as f64 / 2.0).round().max(0.0) as usize).min(max - len);
        Some(Rect { x: place(center_px[0], w, iw), y: place(center_px[1], h, ih), width: w, height: h })
    }

    /// The smallest rectangle holding every placement of a `tw` x `th`
    /// template whose centre offset `off` lands within `radius_px` of
    /// `center_px`, clipped to the image.
    pub fn search_window(
        center_px: [f64; 2],
        radius_px: f64,
        (tw, th): (usize, usize),
        off: [f64; 2],
        (iw, ih): (usize, usize),
    ) -> Option<Rect> {
        if tw > iw || th > ih || !(center_px.iter().all(|c| c.is_finite()) && radius_px.is_finite()) {
            return None;
        }
        // Top-left placements from round(c - o) - r to round(c - o) + r: a
        // window of 2 r + t pixels (an FFT-friendly size for even r + t).
        let r = radius_px.round().max(0.0);
        let span = |c: f64, o: f64, t: usize, n: usize| {
            let mid = (c - o).round();
            let lo = (mid - r).clamp(0.0, (n - t) as f64) as usize;
            let hi = (mid + r).clamp(0.0, (n - t) as f64) as usize;
            (lo, hi - lo + t)
        };
        let (x, width) = span(center_px[0], off[0], tw, iw);
        let (y, height) = span(center_px[1], off[1], th, ih);
        Some(Rect { x, y, width, height })
    }
}

/// The operator-selected vessel cross-section `T` of eq. 8.
#[derive(Debug, Clone, PartialEq)]
pub struct Template {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
    /// `sum T(x', y')^2`, the template factor of eq. 8's denominator.
    pub sum_sq: f64,
}

impl Template {
    /// A template from its pixels; fails on a size mismatch or a black template.
    pub fn new(width: usize, height: usize, pixels: Vec<u8>) -> Result<Template, PerceptionError> {
        if width == 0 || height == 0 || width.checked_mul(height) != Some(pixels.len()) {
            return Err(PerceptionError::BufferSize { width, height, channels: 1, len: pixels.len() });
        }
        if width * height > MAX_TEMPLATE_PIXELS {
            return Err(PerceptionError::TemplateTooLarge { width, height });
        }
        let sum_sq: f64 = pixels.iter().map(|&p| (p as f64) * (p as f64)).sum();
        if sum_sq == 0.0 {
            return Err(PerceptionError::BlankTemplate);
        }
        Ok(Template { width, height, pixels, sum_sq })
    }

    /// Cut the template out of `image` at `rect`.
    pub fn cut(image: &GrayImage, rect: Rect) -> Result<Template, PerceptionError> {
        if !rect.fits(image.width, image.height) {
            return Err(PerceptionError::OutOfImage);
        }
        let mut px = Vec::with_capacity(rect.width * rect.height);
        for y in rect.y..rect.y + rect.height {
            px.extend_from_slice(image.row(y, rect.x, rect.width));
        }
        Template::new(rect.width, rect.height, px)
    }
}

/// `C_all` over a region: `scores[y * width + x]` is eq. 8 for the template
/// placed with its top-left corner at image pixel `(origin.0 + x, origin.1 + y)`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScoreMap {
    pub origin: (usize, usize),
    pub width: usize,
    pub height: usize,
    pub scores: Vec<f32>,
}

impl ScoreMap {
    /// Score at map position (x, y); `None` outside.
    pub fn get(&self, x: usize, y: usize) -> Option<f32> {
        (x < self.width && y < self.height).then(|| self.scores[y * self.width + x])
    }
}

fn check_region(image: &GrayImage, region: Rect, t: &Template) -> Result<(usize, usize), PerceptionError> {
    if image.width.checked_mul(image.height) != Some(image.pixels.len()) {
        return Err(PerceptionError::BufferSize {
            width: image.width,
            height: image.height,
            channels: 1,
            len: image.pixels.len(),
        });
    }
    if !region.fits(image.width, image.height) {
        return Err(PerceptionError::OutOfImage);
    }
    if region.width < t.width || region.height < t.height {
        return Err(PerceptionError::TooSmall {
            width: region.width,
            height: region.height,
            need_width: t.width,
            need_height: t.height,
        });
    }
    Ok((region.width - t.width + 1, region.height - t.height + 1))
}

/// Eq. 8 summed directly, in `f64`: the reference for [`NccMatcher`]. A
/// black image window scores 0.
pub fn ncc_direct(image: &GrayImage, region: Rect, t: &Template) -> Result<ScoreMap, PerceptionError> {
    let (sw, sh) = check_region(image, region, t)?;
    let mut scores = Vec::with_capacity(sw * sh);
    for y in 0..sh {
        for x in 0..sw {
            let (mut num, mut ii) = (0.0f64, 0.0f64);
            for ty in 0..t.height {
                let row = image.row(region.y + y + ty, region.x + x, t.width);
                let trow = &t.pixels[ty * t.width..(ty + 1) * t.width];
                for (&i, &tv) in row.iter().zip(trow) {
                    num += i as f64 * tv as f64;
                    ii += i as f64 * i as f64;
                }
            }
            let den = (t.sum_sq * ii).sqrt();
            scores.push(if den > 0.0 { (num / den) as f32 } else { 0.0 });
        }
    }
    Ok(ScoreMap { origin: (region.x, region.y), width: sw, height: sh, scores })
}

/// The correlation coefficient (`TM_CCOEFF_NORMED`) summed directly, in
/// `f64`: the reference for [`NccMatcher::correlation_coefficient`]. A
/// window of one grey scores 0.
pub fn ccoeff_direct(image: &GrayImage, region: Rect, t: &Template) -> Result<ScoreMap, PerceptionError> {
    let (sw, sh) = check_region(image, region, t)?;
    let n = (t.width * t.height) as f64;
    let t_mean = t.pixels.iter().map(|&p| p as f64).sum::<f64>() / n;
    let t_sq: f64 = t.pixels.iter().map(|&p| (p as f64 - t_mean).powi(2)).sum();
    let mut scores = Vec::with_capacity(sw * sh);
    for y in 0..sh {
        for x in 0..sw {
            let (mut num, mut s, mut ii) = (0.0f64, 0.0f64, 0.0f64);
            for ty in 0..t.height {
                let row = image.row(region.y + y + ty, region.x + x, t.width);
                let trow = &t.pixels[ty * t.width..(ty + 1) * t.width];
                for (&i, &tv) in row.iter().zip(trow) {
                    num += i as f64 * (tv as f64 - t_mean);
                    s += i as f64;
                    ii += i as f64 * i as f64;
                }
            }
            let den = (t_sq * (ii - s * s / n)).sqrt();
            scores.push(if den > 0.0 { (num / den) as f32 } else { 0.0 });
        }
    }
    Ok(ScoreMap { origin: (region.x, region.y), width: sw, height: sh, scores })
}

/// The smallest even length >= `n` whose factors are 2, 3 and 5 only (fast
/// FFT sizes).
fn fft_len(n: usize) -> usize {
    let mut m = n.max(2);
    loop {
        if m.is_multiple_of(2) {
            let mut r = m;
            for p in [2, 3, 5] {
                while r.is_multiple_of(p) {
                    r /= p;
                }
            }
            if r == 1 {
                return m;
            }
        }
        m += 1;
    }
}

/// Rows transformed together, so that the strided column writes and reads
/// touch whole cache lines (8 complex f32 = 64 bytes).
const BLOCK: usize = 8;

/// FFT plans and buffers for one padded size `nx` x `ny`, with the template
/// spectrum at that size.
struct Plan {
    nx: usize,
    ny: usize,
    r2c: Arc<dyn RealToComplex<f32>>,
    c2r: Arc<dyn ComplexToReal<f32>>,
    col_fwd: Arc<dyn Fft<f32>>,
    col_inv: Arc<dyn Fft<f32>>,
    /// conj(FFT(T)) / (nx * ny), column-major: `[k * ny + y]`.
    t_spec: Vec<Complex32>,
}

/// Normalized cross-correlation (eq. 8) of one template over image regions,
/// by FFT; keeps its plans and buffers between frames, so matching a frame
/// allocates nothing once the sizes are known. [`NccMatcher::new`] scores
/// eq. 8 (`TM_CCORR_NORMED`, in [0, 1]);
/// [`NccMatcher::correlation_coefficient`] the zero-mean variant
/// (`TM_CCOEFF_NORMED`, in [-1, 1]).
pub struct NccMatcher {
    template: Template,
    /// Score the correlation coefficient: the template's mean is taken out
    /// of its spectrum, the window's mean out of the denominator.
    zero_mean: bool,
    /// Integral image of the region's grey (zero-mean mode only), wrapping
    /// `u32` like `integral`.
    integral_sum: Vec<u32>,
    plan: Option<Plan>,
    real_planner: RealFftPlanner<f32>,
    planner: FftPlanner<f32>,
    /// Region spectrum, column-major like `Plan::t_spec`.
    spec: Vec<Complex32>,
    bufs: Buffers,
    /// Integral image of the squared region, wrapping `u32` (see
    /// [`NccMatcher::integral_of_squares`]).
    integral: Vec<u32>,
    /// Per output row: window sums of squares, then the scores' inverse norms.
    norm_row: Vec<f32>,
}

impl NccMatcher {
    pub fn new(template: Template) -> NccMatcher {
        NccMatcher {
            template,
            zero_mean: false,
            integral_sum: Vec::new(),
            plan: None,
            real_planner: RealFftPlanner::new(),
            planner: FftPlanner::new(),
            spec: Vec::new(),
            bufs: Buffers::default(),
            integral: Vec::new(),
            norm_row: Vec::new(),
        }
    }

    /// A matcher scoring the correlation coefficient (zero-mean NCC, OpenCV's
    /// `TM_CCOEFF_NORMED`) instead of eq. 8; fails on a template of a single
    /// grey, for which it is undefined.
    pub fn correlation_coefficient(template: Template) -> Result<NccMatcher, PerceptionError> {
        let first = template.pixels.first().copied();
        if template.pixels.iter().all(|&p| Some(p) == first) {
            return Err(PerceptionError::FlatTemplate);
        }
        let mut m = NccMatcher::new(template);
        m.zero_mean = true;
        Ok(m)
    }

    pub fn template(&self) -> &Template {
        &self.template
    }

    /// The template's pixel count and `sum (T - mean)^2`.
    fn template_moments(&self) -> (f64, f64) {
        let t = &self.template;
        let n = (t.width * t.height) as f64;
        let mean = t.pixels.iter().map(|&p| p as f64).sum::<f64>() / n;
        (n, (t.sum_sq - n * mean * mean).max(0.0))
    }

    /// Keep the current plan when it holds the region without wasting more
    /// than twice the area; else plan for the region.
    fn ensure_plan(&mut self, w: usize, h: usize) {
        let (fx, fy) = (fft_len(w), fft_len(h));
        if let Some(p) = &self.plan
            && p.nx >= w
            && p.ny >= h
            && p.nx * p.ny <= 2 * fx * fy
        {
            return;
        }
        let r2c = self.real_planner.plan_fft_forward(fx);
        let c2r = self.real_planner.plan_fft_inverse(fx);
        let col_fwd = self.planner.plan_fft_forward(fy);
        let col_inv = self.planner.plan_fft_inverse(fy);
        let mut plan = Plan { nx: fx, ny: fy, r2c, c2r, col_fwd, col_inv, t_spec: Vec::new() };
        let t = &self.template;
        let mut t_spec = Vec::new();
        forward(&plan, &mut self.bufs, t.width, t.height, |y| &t.pixels[y * t.width..(y + 1) * t.width], &mut t_spec);
        if self.zero_mean {
            // FFT(T - mean) = FFT(T) - mean FFT(box of ones over the template).
            let ones = vec![1u8; t.width];
            let mut box_spec = Vec::new();
            forward(&plan, &mut self.bufs, t.width, t.height, |_| &ones, &mut box_spec);
            let mean = (t.pixels.iter().map(|&p| p as f64).sum::<f64>() / (t.width * t.height) as f64) as f32;
            for (c, b) in t_spec.iter_mut().zip(&box_spec) {
                *c -= *b * mean;
            }
        }
        let scale = 1.0 / (fx * fy) as f32;
        for c in &mut t_spec {
            *c = c.conj() * scale;
        }
        plan.t_spec = t_spec;
        self.plan = Some(plan);
    }

    /// Eq. 8 for every placement of the template inside `region` of `image`,
    /// into `out` (reused between frames).
    pub fn match_region(&mut self, image: &GrayImage, region: Rect, out: &mut ScoreMap) -> Result<(), PerceptionError> {
        let (sw, sh) = check_region(image, region, &self.template)?;
        self.ensure_plan(region.width, region.height);
        // `ensure_plan` always leaves a plan; taking it out lets the buffers
        // be borrowed mutably beside it.
        let Some(plan) = self.plan.take() else { return Err(PerceptionError::OutOfImage) };
        let mut spec = std::mem::take(&mut self.spec);
        forward(
            &plan,
            &mut self.bufs,
            region.width,
            region.height,
            |y| image.row(region.y + y, region.x, region.width),
            &mut spec,
        );
        for (s, t) in spec.iter_mut().zip(&plan.t_spec) {
            *s *= *t;
        }
        plan.col_inv.process_with_scratch(&mut spec, &mut self.bufs.scratch);

        self.integral_of_squares(image, region);
        if self.zero_mean {
            self.integral_of_grey(image, region);
        }
        let (tw, th) = (self.template.width, self.template.height);
        let iw = region.width + 1;
        let t_sq = self.template.sum_sq as f32;
        let (t_n, t_sq_zero_mean) = self.template_moments();
        self.norm_row.resize(sw, 0.0);
        let (nx, ny) = (plan.nx, plan.ny);
        let nxc = nx / 2 + 1;
        out.origin = (region.x, region.y);
        out.width = sw;
        out.height = sh;
        // Every score is written below: no need to clear.
        out.scores.resize(sw * sh, 0.0);
        for y0 in (0..sh).step_by(BLOCK) {
            let bh = BLOCK.min(sh - y0);
            for k in 0..nxc {
                let col = &spec[k * ny + y0..k * ny + y0 + bh];
                for (b, c) in col.iter().enumerate() {
                    self.bufs.rows_cplx[b * nxc + k] = *c;
                }
            }
            for b in 0..bh {
                let cplx = &mut self.bufs.rows_cplx[b * nxc..(b + 1) * nxc];
                // The correlation is real: the DC and Nyquist bins have no
                // imaginary part but rounding.
                cplx[0].im = 0.0;
                cplx[nxc - 1].im = 0.0;
                let real = &mut self.bufs.rows_real[b * nx..(b + 1) * nx];
                // Cannot fail: the lengths were sized from the plan by `fit`.
                let _ = plan.c2r.process_with_scratch(cplx, real, &mut self.bufs.scratch);
                let y = y0 + b;
                let (top, bot) = (&self.integral[y * iw..], &self.integral[(y + th) * iw..]);
                let dst = &mut out.scores[y * sw..(y + 1) * sw];
                if self.zero_mean {
                    let (top_s, bot_s) = (&self.integral_sum[y * iw..], &self.integral_sum[(y + th) * iw..]);
                    for (x, (d, &num)) in dst.iter_mut().zip(&real[..sw]).enumerate() {
                        let window = |a: &[u32], b: &[u32]| {
                            b[x + tw].wrapping_add(a[x]).wrapping_sub(b[x]).wrapping_sub(a[x + tw]) as f64
                        };
                        let (s, ii) = (window(top_s, bot_s), window(top, bot));
                        // n var(I) of the window, from the exact integer
                        // sums (the difference of two large numbers).
                        let var_n = ii - s * s / t_n;
                        let den2 = t_sq_zero_mean * var_n;
                        *d = if den2 > 0.0 { (num as f64 / den2.sqrt()).clamp(-1.0, 1.0) as f32 } else { 0.0 };
                    }
                    continue;
                }
                // Window sums of I^2: exact in wrapping u32 arithmetic (see
                // `integral_of_squares`).
                for (x, n) in self.norm_row.iter_mut().enumerate() {
                    let ii = bot[x + tw].wrapping_add(top[x]).wrapping_sub(bot[x]).wrapping_sub(top[x + tw]);
                    *n = ii as f32;
                }
                for ((d, &num), &ii) in dst.iter_mut().zip(&real[..sw]).zip(&self.norm_row) {
                    let den2 = t_sq * ii;
                    let score = (num / den2.max(f32::MIN_POSITIVE).sqrt()).clamp(0.0, 1.0);
                    *d = if den2 > 0.0 { score } else { 0.0 };
                }
            }
        }
        self.spec = spec;
        self.plan = Some(plan);
        Ok(())
    }

    /// Integral image of the squared region, `(w + 1) x (h + 1)`, in
    /// wrapping `u32`: the entries themselves overflow on large regions,
    /// but a window sum `a + d - b - c` taken in the same modular arithmetic
    /// is exact whenever the true sum fits, and it does: at most
    /// `256 * 256 * 255^2 < 2^32` for the largest template (`Template::new`
    /// refuses larger ones).
    fn integral_of_squares(&mut self, image: &GrayImage, region: Rect) {
        let iw = region.width + 1;
        self.integral.resize(iw * (region.height + 1), 0);
        self.integral[..iw].fill(0);
        for y in 0..region.height {
            let mut run = 0u32;
            let row = image.row(region.y + y, region.x, region.width);
            let (prev, cur) = self.integral.split_at_mut((y + 1) * iw);
            let prev = &prev[y * iw..];
            let cur = &mut cur[..iw];
            cur[0] = 0;
            for (x, &p) in row.iter().enumerate() {
                run = run.wrapping_add(p as u32 * p as u32);
                cur[x + 1] = prev[x + 1].wrapping_add(run);
            }
        }
    }
}

impl NccMatcher {
    /// Integral image of the region's grey, `(w + 1) x (h + 1)`, in wrapping
    /// `u32` as [`NccMatcher::integral_of_squares`] (a window sum is at most
    /// `256 * 256 * 255`).
    fn integral_of_grey(&mut self, image: &GrayImage, region: Rect) {
        let iw = region.width + 1;
        self.integral_sum.resize(iw * (region.height + 1), 0);
        self.integral_sum[..iw].fill(0);
        for y in 0..region.height {
            let mut run = 0u32;
            let row = image.row(region.y + y, region.x, region.width);
            let (prev, cur) = self.integral_sum.split_at_mut((y + 1) * iw);
            let prev = &prev[y * iw..];
            let cur = &mut cur[..iw];
            cur[0] = 0;
            for (x, &p) in row.iter().enumerate() {
                run = run.wrapping_add(p as u32);
                cur[x + 1] = prev[x + 1].wrapping_add(run);
            }
        }
    }
}

/// Row buffers and FFT scratch, reused between frames.
#[derive(Default)]
struct Buffers {
    rows_real: Vec<f32>,
    rows_cplx: Vec<Complex32>,
    scratch: Vec<Complex32>,
}

impl Buffers {
    fn fit(&mut self, plan: &Plan) {
        let nxc = plan.nx / 2 + 1;
        self.rows_real.resize(BLOCK * plan.nx, 0.0);
        self.rows_cplx.resize(BLOCK * nxc, Complex32::default());
        let need = plan
            .r2c
            .get_scratch_len()
            .max(plan.c2r.get_scratch_len())
            .max(plan.col_fwd.get_inplace_scratch_len())
            .max(plan.col_inv.get_inplace_scratch_len());
        if self.scratch.len() < need {
            self.scratch.resize(need, Complex32::default());
        }
    }
}

/// 2D real FFT of a `w` x `h` image given by rows, zero-padded to the plan
/// size, into `out` (column-major, `nx / 2 + 1` columns of `ny`).
fn forward<'r>(
    plan: &Plan,
    bufs: &mut Buffers,
    w: usize,
    h: usize,
    row: impl Fn(usize) -> &'r [u8],
    out: &mut Vec<Complex32>,
) {
    let (nx, ny) = (plan.nx, plan.ny);
    let nxc = nx / 2 + 1;
    bufs.fit(plan);
    // Rows below the image are zero padding; rows above are written below.
    out.resize(nxc * ny, Complex32::default());
    if h < ny {
        for k in 0..nxc {
            out[k * ny + h..(k + 1) * ny].fill(Complex32::default());
        }
    }
    for y0 in (0..h).step_by(BLOCK) {
        let bh = BLOCK.min(h - y0);
        for b in 0..bh {
            let real = &mut bufs.rows_real[b * nx..(b + 1) * nx];
            for (d, &s) in real.iter_mut().zip(row(y0 + b)) {
                *d = s as f32;
            }
            real[w..].fill(0.0);
            let cplx = &mut bufs.rows_cplx[b * nxc..(b + 1) * nxc];
            // Cannot fail: the lengths were sized from the plan by `fit`.
            let _ = plan.r2c.process_with_scratch(real, cplx, &mut bufs.scratch);
        }
        for k in 0..nxc {
            let col = &mut out[k * ny + y0..k * ny + y0 + bh];
            for (b, c) in col.iter_mut().enumerate() {
                *c = bufs.rows_cplx[b * nxc + k];
            }
        }
    }
    plan.col_fwd.process_with_scratch(out, &mut bufs.scratch);
}

/// A possible vessel position `C_v,i`: the template's top-left corner in
/// image pixels (sub-pixel, from a parabola through the peak and its
/// neighbours) and its eq. 8 score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub position_px: [f64; 2],
    pub score: f64,
}

/// The best matches of a score map, sorted by decreasing score (`C_v` of
/// seed 002): local maxima, at least `min_separation_px` apart (a peak's
/// shoulders are not separate candidates), at most `max` of them.
pub fn ranked_candidates(map: &ScoreMap, max: usize, min_separation_px: f64) -> Vec<Candidate> {
    let (w, h) = (map.width, map.height);
    let s = |x: usize, y: usize| map.scores[y * w + x];
    let mut peaks: Vec<(f32, usize, usize)> = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let c = s(x, y);
            // Quick rejections first: most placements have a higher
            // neighbour in their own row.
            if c <= 0.0 || (x > 0 && s(x - 1, y) > c) || (x + 1 < w && s(x + 1, y) > c) {
                continue;
            }
            // A peak: no neighbour higher, and (unless alone) some neighbour
            // lower, so the inside of a flat plateau is no candidate.
            let (mut higher, mut lower, mut any) = (false, false, false);
            'n: for ny in y.saturating_sub(1)..(y + 2).min(h) {
                for nx in x.saturating_sub(1)..(x + 2).min(w) {
                    if (nx, ny) == (x, y) {
                        continue;
                    }
                    any = true;
                    let v = s(nx, ny);
                    if v > c {
                        higher = true;
                        break 'n;
                    }
                    lower |= v < c;
                }
            }
            if !higher && (lower || !any) {
                peaks.push((c, x, y));
            }
        }
    }
    peaks.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.2, a.1).cmp(&(b.2, b.1))));
    let sep2 = min_separation_px * min_separation_px;
    let mut out: Vec<Candidate> = Vec::new();
    let mut kept: Vec<(usize, usize)> = Vec::new();
    for (c, x, y) in peaks {
        if out.len() >= max {
            break;
        }
        if kept.iter().any(|&(kx, ky)| {
            let (dx, dy) = (kx as f64 - x as f64, ky as f64 - y as f64);
            dx * dx + dy * dy < sep2
        }) {
            continue;
        }
        let vertex = |l: Option<f32>, r: Option<f32>| match (l, r) {
            (Some(l), Some(r)) => {
                let den = l as f64 - 2.0 * c as f64 + r as f64;
                if den < 0.0 { (0.5 * (l as f64 - r as f64) / den).clamp(-0.5, 0.5) } else { 0.0 }
            }
            _ => 0.0,
        };
        let dx = vertex(x.checked_sub(1).and_then(|l| map.get(l, y)), map.get(x + 1, y));
        let dy = vertex(y.checked_sub(1).and_then(|u| map.get(x, u)), map.get(x, y + 1));
        kept.push((x, y));
        out.push(Candidate {
            position_px: [(map.origin.0 + x) as f64 + dx, (map.origin.1 + y) as f64 + dy],
            score: c as f64,
        });
    }
    out
}

/// The centre of the anechoic lumen around `seed`: the centroid of the
/// 4-connected region of dark pixels (below a fifth of the window's mean
/// grey) that contains `seed` or lies within 5 px of it, searched within
/// `radius` px. This is where an operator clicks to select the cross-section
/// (seed 002's template start); `None` when no lumen-sized dark region is
/// there, and the caller keeps its seed. Speckle's dark pixels are isolated
/// (far below the percolation density), so the region does not leak into
/// the tissue.
pub fn lumen_center(image: &GrayImage, seed: [f64; 2], radius: usize) -> Option<[f64; 2]> {
    let (w, h) = (image.width, image.height);
    let cx = (seed[0].round().max(0.0) as usize).min(w.checked_sub(1)?);
    let cy = (seed[1].round().max(0.0) as usize).min(h.checked_sub(1)?);
    let (x0, x1) = (cx.saturating_sub(radius), (cx + radius).min(w - 1));
    let (y0, y1) = (cy.saturating_sub(radius), (cy + radius).min(h - 1));
    let at = |x: usize, y: usize| image.pixels[y * w + x];
    let mut sum = 0u64;
    for y in y0..=y1 {
        for x in x0..=x1 {
            sum += at(x, y) as u64;
        }
    }
    let n = ((x1 - x0 + 1) * (y1 - y0 + 1)) as u64;
    let threshold = (sum / n.max(1) / 5) as u8;
    let dark = |x: usize, y: usize| at(x, y) <= threshold;
    // The start: the seed, or the nearest dark pixel within 5 px.
    let start = (0..=5usize).find_map(|r| {
        let (ys, ye) = (cy.saturating_sub(r).max(y0), (cy + r).min(y1));
        let (xs, xe) = (cx.saturating_sub(r).max(x0), (cx + r).min(x1));
        (ys..=ye).flat_map(|y| (xs..=xe).map(move |x| (x, y))).find(|&(x, y)| dark(x, y))
    })?;
    let (ww, wh) = (x1 - x0 + 1, y1 - y0 + 1);
    let mut seen = vec![false; ww * wh];
    let mut stack = vec![start];
    seen[(start.1 - y0) * ww + (start.0 - x0)] = true;
    let (mut count, mut sx, mut sy) = (0usize, 0.0, 0.0);
    while let Some((x, y)) = stack.pop() {
        count += 1;
        sx += x as f64;
        sy += y as f64;
        let neighbours = [(x.wrapping_sub(1), y), (x + 1, y), (x, y.wrapping_sub(1)), (x, y + 1)];
        for (nx, ny) in neighbours {
            if (x0..=x1).contains(&nx) && (y0..=y1).contains(&ny) && dark(nx, ny) {
                let i = (ny - y0) * ww + (nx - x0);
                if !seen[i] {
                    seen[i] = true;
                    stack.push((nx, ny));
                }
            }
        }
    }
    // A lumen of at least 1 mm across at 0.1 mm/px covers some 80 pixels.
    (count >= 80).then(|| [sx / count as f64, sy / count as f64])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn speckle(w: usize, h: usize, seed: u64) -> Vec<u8> {
        let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        (0..w * h)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 56) as u8
            })
            .collect()
    }

    #[test]
    fn fft_lengths_are_even_and_smooth() {
        assert_eq!(fft_len(1), 2);
        assert_eq!(fft_len(512), 512);
        assert_eq!(fft_len(449), 450);
        assert_eq!(fft_len(161), 162);
        assert_eq!(fft_len(7), 8);
    }

    #[test]
    fn fft_scores_equal_the_direct_sum_of_eq_8() {
        let (w, h) = (75, 61);
        let px = speckle(w, h, 3);
        let img = GrayImage::new(w, h, &px).unwrap();
        let t = Template::cut(&img, Rect { x: 20, y: 13, width: 17, height: 11 }).unwrap();
        let region = Rect { x: 5, y: 4, width: 63, height: 50 };
        let direct = ncc_direct(&img, region, &t).unwrap();
        let mut m = NccMatcher::new(t);
        let mut fast = ScoreMap::default();
        m.match_region(&img, region, &mut fast).unwrap();
        assert_eq!((fast.width, fast.height, fast.origin), (direct.width, direct.height, direct.origin));
        let worst = fast.scores.iter().zip(&direct.scores).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst < 2e-5, "largest difference {worst}");
        // The planted template scores 1 at its own place.
        assert!((direct.get(15, 9).unwrap() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn the_correlation_coefficient_by_fft_equals_its_direct_sum() {
        let (w, h) = (80, 64);
        let px = speckle(w, h, 5);
        let img = GrayImage::new(w, h, &px).unwrap();
        let t = Template::cut(&img, Rect { x: 30, y: 20, width: 21, height: 13 }).unwrap();
        let region = Rect { x: 3, y: 2, width: 70, height: 58 };
        let direct = ccoeff_direct(&img, region, &t).unwrap();
        let mut m = NccMatcher::correlation_coefficient(t.clone()).unwrap();
        let mut fast = ScoreMap::default();
        m.match_region(&img, region, &mut fast).unwrap();
        let worst = fast.scores.iter().zip(&direct.scores).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "largest difference {worst}");
        assert!((direct.get(27, 18).unwrap() - 1.0).abs() < 1e-6);
        // Unlike eq. 8 it goes negative, and ignores brightness and contrast.
        assert!(direct.scores.iter().any(|&s| s < -0.1));
        let brighter: Vec<u8> = px.iter().map(|&p| p / 2 + 60).collect();
        let img2 = GrayImage::new(w, h, &brighter).unwrap();
        m.match_region(&img2, Rect { x: 30, y: 20, width: 21, height: 13 }, &mut fast).unwrap();
        assert!((fast.scores[0] - 1.0).abs() < 1e-3, "{}", fast.scores[0]);
        assert!(matches!(
            NccMatcher::correlation_coefficient(Template::new(2, 2, vec![7; 4]).unwrap()),
            Err(PerceptionError::FlatTemplate)
        ));
    }

    #[test]
    fn a_smaller_region_reuses_the_plan_and_stays_exact() {
        let (w, h) = (90, 90);
        let px = speckle(w, h, 9);
        let img = GrayImage::new(w, h, &px).unwrap();
        let t = Template::cut(&img, Rect { x: 40, y: 30, width: 16, height: 16 }).unwrap();
        let mut m = NccMatcher::new(t.clone());
        let mut out = ScoreMap::default();
        for region in [Rect { x: 0, y: 0, width: 90, height: 90 }, Rect { x: 30, y: 20, width: 70 - 10, height: 50 }] {
            m.match_region(&img, region, &mut out).unwrap();
            let d = ncc_direct(&img, region, &t).unwrap();
            let worst = out.scores.iter().zip(&d.scores).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(worst < 2e-5, "{region:?}: {worst}");
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let px = vec![0u8; 10];
        assert!(GrayImage::new(4, 4, &px).is_err());
        assert_eq!(Template::new(2, 2, vec![0; 4]), Err(PerceptionError::BlankTemplate));
        assert!(Template::new(0, 2, vec![]).is_err());
        let img = GrayImage::new(5, 2, &px).unwrap();
        let t = Template::new(3, 3, vec![1; 9]).unwrap();
        let mut m = NccMatcher::new(t.clone());
        let mut out = ScoreMap::default();
        assert!(matches!(m.match_region(&img, img.rect(), &mut out), Err(PerceptionError::TooSmall { .. })));
        assert_eq!(
            m.match_region(&img, Rect { x: 3, y: 0, width: 3, height: 2 }, &mut out),
            Err(PerceptionError::OutOfImage)
        );
        assert!(Template::cut(&img, Rect { x: 4, y: 0, width: 2, height: 1 }).is_err());
    }

    #[test]
    fn windows_are_centred_and_clipped() {
        assert_eq!(
            Rect::centered([50.0, 50.0], (20, 10), (100, 100)),
            Some(Rect { x: 40, y: 45, width: 20, height: 10 })
        );
        assert_eq!(
            Rect::centered([2.0, 98.0], (20, 10), (100, 100)),
            Some(Rect { x: 0, y: 90, width: 20, height: 10 })
        );
        assert_eq!(Rect::centered([f64::NAN, 1.0], (2, 2), (10, 10)), None);
        let r = Rect::search_window([50.0, 50.0], 10.0, (20, 20), [10.0, 10.0], (100, 100)).unwrap();
        assert_eq!(r, Rect { x: 30, y: 30, width: 40, height: 40 });
        let r = Rect::search_window([5.0, 95.0], 10.0, (20, 20), [10.0, 10.0], (100, 100)).unwrap();
        assert!(r.fits(100, 100) && r.width >= 20 && r.height >= 20, "{r:?}");
    }

    #[test]
    fn candidates_are_ranked_separated_and_sub_pixel() {
        // Two bumps: a high one at (10, 10) and a lower one at (30, 20).
        let (w, h) = (40, 30);
        let mut scores = vec![0.1f32; w * h];
        let bump = |s: &mut Vec<f32>, cx: f64, cy: f64, a: f32| {
            for y in 0..h {
                for x in 0..w {
                    let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                    s[y * w + x] += a * (-d2 / 8.0).exp() as f32;
                }
            }
        };
        bump(&mut scores, 10.3, 10.0, 0.8);
        bump(&mut scores, 30.0, 20.0, 0.5);
        let map = ScoreMap { origin: (100, 200), width: w, height: h, scores };
        let c = ranked_candidates(&map, 5, 4.0);
        assert_eq!(c.len(), 2, "{c:?}");
        assert!(c[0].score > c[1].score);
        assert!((c[0].position_px[0] - 110.3).abs() < 0.1 && (c[0].position_px[1] - 210.0).abs() < 0.05, "{c:?}");
        assert_eq!(c[1].position_px, [130.0, 220.0]);
        assert_eq!(ranked_candidates(&map, 1, 4.0).len(), 1);
    }
}
