//! B-mode synthesis from the image plane through the phantom.
//!
//! Per pixel: backscatter of the tissue the pixel sees (layers under the skin:
//! bright dermis, hypoechoic fat with bright septa, a bright fascia, muscle
//! with its fibre texture; anechoic lumen; a vessel wall with its intima,
//! media and adventitia; hypoechoic inclusions; bone cortex with its shadow)
//! times speckle, times the depth gain (attenuation after TGC, with posterior
//! enhancement below fluid), plus electronic noise from the frame's RNG.
//!
//! Speckle is the coherent sum of tissue-fixed scatterers seen through the
//! beam: each lattice cell of the tissue holds a random complex echo, and a
//! pixel sums its neighbours weighted by where it sits between them across
//! the array and across the elevational slice (axially the cells are finer
//! than a pixel and taken as they fall). Because the scatterers belong to the
//! tissue (at their undeformed positions, [`super::tissue`]), the pattern
//! moves with the tissue, and because the weights change continuously, it
//! decorrelates gradually as the probe moves out of plane or the tissue
//! deforms. The cell grows away from the lateral and elevational foci: the
//! resolution widens there.
//!
//! Columns whose face is not coupled to the tissue show air-gap
//! reverberation; partly coupled ones a mix, so shadows fade at their edges
//! (the acoustic shadow that seed 003 estimates coupling from).

use rayon::prelude::*;

use super::imaging::PlaneMaps;
use super::isa::{Isa, compiled_for_isa};
use super::lattice_rows::{LatticeRow, SpeckleTables, fixed_shifts};
use super::phantom::Phantom;
use super::rng::SimRng;
use super::scenario::ProbeSpec;

/// Backscatter of the lumen relative to tissue (anechoic blood), and the
/// haze that side lobes and reverberation add per 40 mm of depth.
const LUMEN_ECHO: f32 = 0.04;
const LUMEN_HAZE: f32 = 0.12;
/// Backscatter of the wall's layers relative to tissue: a thin bright intima,
/// a dark media, a bright adventitia.
const INTIMA_ECHO: f32 = 2.2;
const MEDIA_ECHO: f32 = 0.7;
const ADVENTITIA_ECHO: f32 = 2.8;
/// Layers under the skin, relative to muscle.
const SKIN_LINE_ECHO: f32 = 3.0;
const DERMIS_ECHO: f32 = 1.8;
const FAT_ECHO: f32 = 0.4;
const SEPTUM_ECHO: f32 = 1.7;
const FASCIA_ECHO: f32 = 3.0;
const MUSCLE_ECHO: f32 = 0.9;
/// An intermuscular septum's thickness, and how the next muscle differs in
/// brightness from the one above it.
const SEPTUM_DEEP_M: f32 = 0.35e-3;
const COMPARTMENT_CONTRAST: f32 = 1.3;
/// Fat septa: spacing along depth and thickness, m.
const SEPTA_SPACING_M: f64 = 1.7e-3;
const SEPTUM_M: f64 = 0.2e-3;
/// Muscle fibre bundles across the beam, m (their length is the tissue's).
const FIBRE_WIDTH_M: f64 = 0.5e-3;
const FIBRE_DEPTH_M: f64 = 0.3e-3;
/// Bone: a bright cortex this thick, then a shadow.
const CORTEX_M: f32 = 1.0e-3;
const CORTEX_ECHO: f32 = 6.0;
const SHADOW_ECHO: f32 = 0.02;
/// Lumen attenuates this much less than tissue (posterior enhancement), as a
/// fraction of the tissue's attenuation.
const FLUID_ATTENUATION: f64 = 0.2;
/// Air-gap reverberation: spacing of the lines (m) and first line grey level.
const REVERB_SPACING_M: f64 = 1.6e-3;
const REVERB_GREY: f32 = 70.0;
/// Posterior enhancement saturates at this gain.
const MAX_ENHANCEMENT: f32 = 4.0;
/// E|z| of a unit-power complex Gaussian: sqrt(pi) / 2.
const RAYLEIGH_MEAN: f32 = 0.886_226_9;

/// The wall's backscatter across its thickness (0: lumen side, 1: outside):
/// a thin bright intima, a dark media, a bright adventitia.
#[inline]
fn wall_layer(x: f32) -> f32 {
    if x < 0.2 {
        INTIMA_ECHO
    } else if x < 0.45 {
        MEDIA_ECHO
    } else {
        1.0 + (ADVENTITIA_ECHO - 1.0) * (1.0 - ((x - 0.72) / 0.28).powi(2)).max(0.0)
    }
}

/// A cheap lattice hash for the speckle texture (one multiply-xorshift round).
#[inline(always)]
pub(super) fn lattice_hash(i: i64, j: i64, k: i64, key: u64) -> u64 {
    let mut h = (i as u64).wrapping_mul(HASH_MUL[0])
        ^ (j as u64).wrapping_mul(HASH_MUL[1])
        ^ (k as u64).wrapping_mul(HASH_MUL[2])
        ^ key;
    h ^= h >> 29;
    h = h.wrapping_mul(HASH_MUL[3]);
    h ^ (h >> 32)
}

/// [`lattice_hash`]'s multipliers: one per coordinate, then the mix's.
pub(super) const HASH_MUL: [u64; 4] =
    [0x9E37_79B9_7F4A_7C15, 0xC2B2_AE3D_27D4_EB4F, 0x1656_67B1_9E37_79F9, 0xBF58_476D_1CE4_E5B9];

/// Standard normal quantiles indexed by a byte (the real and imaginary part
/// of a scatterer's echo).
fn normal_lut() -> [f32; 256] {
    let mut lut = [0.0f32; 256];
    for (i, v) in lut.iter_mut().enumerate() {
        let p = (i as f64 + 0.5) / 256.0;
        // The logistic approximation of the probit: close enough for speckle.
        *v = (p / (1.0 - p)).ln() as f32 * 0.5513;
    }
    lut
}

/// 32.32 fixed point: lattice coordinates along a row are an add per
/// column, the cell index a shift and the position inside the cell the low
/// word, instead of float floors (a library call without SSE4.1).
const FIX_ONE: f64 = 4_294_967_296.0;
pub(super) const FIX_INV: f32 = 1.0 / 4_294_967_296.0;

/// Lattice coordinates along one image row, in 32.32 fixed point, for cells
/// of `inv` per metre along phantom (x, y, z).
pub(super) struct Lattice {
    pub base: [i64; 3],
    pub per_column: [i64; 3],
    /// Per unit of [`fixed_shift`] (the tissue sat that far up the beam).
    pub per_shift: [i64; 3],
}

/// A deformation shift in units of 2^-24 m (0.06 um), so that the lattice
/// offsets it causes are integer multiplies: |shift| < 0.1 m keeps the
/// products far inside i64, and the rounding moves a pixel by under 1e-4 of
/// a cell.
pub(super) const SHIFT_ONE: f64 = 16_777_216.0;

#[inline(always)]
pub(super) fn fixed_shift(shift_m: f32) -> i64 {
    (shift_m as f64 * SHIFT_ONE) as i64
}

impl Lattice {
    fn new(
        inv: [f64; 3],
        row_start: &nalgebra::Point3<f64>,
        du: &nalgebra::Vector3<f64>,
        dvn: &nalgebra::Vector3<f64>,
    ) -> Self {
        // Phantom coordinates over cells stay far below 2^31 for any finite
        // pose inside a phantom, so the fixed point never saturates.
        let fix = |x: f64| (x * FIX_ONE) as i64;
        let per_shift = |x: f64| (x * FIX_ONE / SHIFT_ONE).round() as i64;
        Lattice {
            base: [fix(row_start.x * inv[0]), fix(row_start.y * inv[1]), fix(row_start.z * inv[2])],
            per_column: [fix(du.x * inv[0]), fix(du.y * inv[1]), fix(du.z * inv[2])],
            per_shift: [per_shift(dvn.x * inv[0]), per_shift(dvn.y * inv[1]), per_shift(dvn.z * inv[2])],
        }
    }

    /// The cell coordinates of column `u` with its tissue shifted up by
    /// `shift` ([`fixed_shift`]).
    #[inline(always)]
    pub(super) fn at(&self, u: usize, shift: i64) -> (i64, i64, i64) {
        let u = u as i64;
        let c = |k: usize| {
            self.base[k]
                .wrapping_add(self.per_column[k].wrapping_mul(u))
                .wrapping_sub(self.per_shift[k].wrapping_mul(shift))
        };
        (c(0), c(1), c(2))
    }
}

/// The synthesis state: lookup tables, speckle key and scratch buffers.
#[derive(Debug, Clone)]
pub struct Synth {
    normal: [f32; 256],
    /// 1 / (|w| E|z|) of the two weights across the slice, by the top byte
    /// of the position between the cells (a table instead of a division).
    inv_norm: [f32; 256],
    speckle_key: u64,
    /// What the pixel loop is compiled for.
    pub isa: Isa,
    /// Per column: gain from fluid crossed so far (posterior enhancement).
    enhancement: Vec<f32>,
    pub(crate) grey: Vec<u8>,
}

/// Narrowest column band worth a thread of its own (and a multiple of the
/// 4 columns that share one electronic-noise word).
const MIN_BAND_COLUMNS: usize = 64;

impl Synth {
    pub fn new(speckle_key: u64) -> Synth {
        let inv_norm = std::array::from_fn(|i| {
            let fy = (i as f32 + 0.5) / 256.0;
            1.0 / (((1.0 - fy) * (1.0 - fy) + fy * fy).sqrt() * RAYLEIGH_MEAN)
        });
        Synth {
            normal: normal_lut(),
            inv_norm,
            speckle_key,
            isa: Isa::detect(),
            enhancement: Vec::new(),
            grey: Vec::new(),
        }
    }

    /// Render the grey image of `maps` into `out` (row-major, one byte per pixel).
    ///
    /// Columns are independent (the posterior enhancement accumulates down a
    /// column, everything else is per pixel, and the electronic noise is a
    /// hash of the pixel and a per-frame key drawn from `rng`), so the image
    /// is rendered as column bands on rayon's threads: the same bytes on any
    /// number of threads.
    pub fn bmode(
        &mut self,
        maps: &PlaneMaps,
        phantom: &Phantom,
        spec: &ProbeSpec,
        rng: &mut SimRng,
        out: &mut Vec<u8>,
    ) {
        let (w, h) = (maps.width, maps.height);
        out.clear();
        out.resize(w * h, 0);
        self.enhancement.clear();
        self.enhancement.resize(w, 1.0);
        let isa = self.isa;
        let tables = SpeckleTables { normal: &self.normal, inv_norm: &self.inv_norm };
        let frame = Frame::new(tables, self.speckle_key, maps, phantom, spec, rng.next_u64(), isa);
        if w == 0 || h == 0 {
            return;
        }
        let bands = rayon::current_num_threads().min(w / MIN_BAND_COLUMNS).max(1);
        let band_w = w.div_ceil(bands).next_multiple_of(4);
        let mut band_rows: Vec<Vec<&mut [u8]>> = (0..w.div_ceil(band_w)).map(|_| Vec::with_capacity(h)).collect();
        for row in out.chunks_mut(w) {
            for (rows, part) in band_rows.iter_mut().zip(row.chunks_mut(band_w)) {
                rows.push(part);
            }
        }
        band_rows
            .into_par_iter()
            .zip(self.enhancement.par_chunks_mut(band_w))
            .enumerate()
            .for_each(|(b, (rows, enhancement))| frame.render_band(isa, b * band_w, rows, enhancement));
    }
}

/// What every pixel of one frame shares.
struct Frame<'a> {
    maps: &'a PlaneMaps,
    spec: &'a ProbeSpec,
    tables: SpeckleTables<'a>,
    speckle_key: u64,
    fibre_key: u64,
    noise_key: u64,
    sy: f64,
    att: f64,
    fluid_gain_per_row: f32,
    noise_amp: f32,
    reverb_rows: f64,
    skin: f32,
    fascia: f32,
    striation: f32,
    layered: bool,
    fibre_inv: [f64; 3],
    dvn: nalgebra::Vector3<f64>,
    /// Where the speckle and fibres may run in AVX2 lanes ([`LatticeRow`]).
    isa: Isa,
}

impl<'a> Frame<'a> {
    fn new(
        tables: SpeckleTables<'a>,
        speckle_key: u64,
        maps: &'a PlaneMaps,
        phantom: &Phantom,
        spec: &'a ProbeSpec,
        noise_key: u64,
        isa: Isa,
    ) -> Self {
        let sy = spec.depth_m / maps.height.max(1) as f64;
        let att = phantom.attenuation_db_per_cm;
        let tissue = phantom.tissue;
        Frame {
            maps,
            spec,
            tables,
            speckle_key,
            fibre_key: speckle_key ^ 0x5555_AAAA_5555_AAAA,
            noise_key,
            sy,
            att,
            fluid_gain_per_row: 10f64.powf(att * (1.0 - FLUID_ATTENUATION) * sy * 100.0 / 20.0) as f32,
            noise_amp: spec.noise_grey as f32 / 255.0,
            reverb_rows: REVERB_SPACING_M / sy,
            skin: tissue.skin_m as f32,
            fascia: tissue.fascia_m as f32,
            striation: tissue.striation as f32,
            layered: tissue.skin_m > 0.0 || tissue.fat_m > 0.0,
            fibre_inv: [1.0 / FIBRE_WIDTH_M, 1.0 / tissue.fibre_length_m.max(1e-4), 1.0 / FIBRE_DEPTH_M],
            dvn: maps.dv / sy,
            isa,
        }
    }

    compiled_for_isa! {
        /// Render columns `u0 ..` of every row (`rows[v]` is row v's part of
        /// the band), with the band's posterior enhancement, compiled for `isa`.
        fn render_band / render_band_avx2 =>
            render_band_any(&self, u0: usize, rows: Vec<&mut [u8]>, enh: &mut [f32])
    }

    #[inline(always)]
    fn render_band_any(&self, u0: usize, rows: Vec<&mut [u8]>, enh: &mut [f32]) {
        let (maps, spec, sy) = (self.maps, self.spec, self.sy);
        let w = maps.width;
        let [c_lat, c_ax, c_el] = spec.speckle_cell_m;
        let widen = |z: f64, focus: f64| 1.0 + spec.beam_spread * (z - focus).abs() / focus.max(1e-3);
        let band_w = enh.len();
        let mut noise = vec![0f32; band_w];
        let mut fibre_buf = vec![0f32; band_w];
        let mut speckle_buf = vec![0f32; band_w];
        let mut shift_q = vec![0i64; band_w];
        for (v, row) in rows.into_iter().enumerate() {
            let z_img = (v as f64 + 0.5) * sy;
            let depth_cm = z_img * 100.0;
            let row_gain = (spec.gain_grey * 10f64.powf(-self.att * depth_cm / 20.0)) as f32;
            // Lumens are not black: side lobes and reverberation put a haze of
            // the tissue's echo into them, more through deeper and fattier tissue.
            let lumen_echo = LUMEN_ECHO + LUMEN_HAZE * (z_img / 0.04) as f32;
            let (lateral_m, axial_m) = ((c_lat * widen(z_img, spec.focus_m) * 2.0) as f32, (c_ax * 2.0) as f32);
            // The resolution cell at this depth: phantom x across the array,
            // y across the slice, z along the beam.
            // From the row's first column, whatever the band, so that the
            // fixed-point lattice is the same on any number of threads.
            let row_start = maps.p00 + maps.dv * v as f64;
            let cells = Lattice::new(
                [
                    1.0 / (c_lat * widen(z_img, spec.focus_m)),
                    1.0 / (c_el * widen(z_img, spec.elevation_focus_m)),
                    1.0 / c_ax,
                ],
                &row_start,
                &maps.du,
                &self.dvn,
            );
            let fibres = Lattice::new(self.fibre_inv, &row_start, &maps.du, &self.dvn);
            // Electronic noise: triangular, two bytes per pixel, one hash per
            // 4 columns (the band starts on a multiple of 4).
            for (c, chunk) in noise.chunks_mut(4).enumerate() {
                let word = lattice_hash(v as i64, ((u0 / 4) + c) as i64, 0, self.noise_key);
                for (j, n) in chunk.iter_mut().enumerate() {
                    let b1 = ((word >> (16 * j)) & 0xff) as f32;
                    let b2 = ((word >> (16 * j + 8)) & 0xff) as f32;
                    *n = (b1 + b2 - 255.0) * self.noise_amp;
                }
            }
            // Air-gap reverberation of this row (uncoupled columns).
            let k = v as f64 / self.reverb_rows;
            let kr = k.round();
            let reverb = if (k - kr).abs() * self.reverb_rows < 1.0 && kr >= 1.0 {
                REVERB_GREY * (-0.7 * (kr as f32 - 1.0)).exp()
            } else {
                0.0
            };
            let span = v * w + u0..v * w + u0 + row.len();
            let cols = u0..u0 + row.len();
            let sd_row = &maps.vessels.sd[span.clone()];
            let id_row = &maps.vessels.id[span.clone()];
            let facing_row = &maps.vessels.facing[span.clone()];
            let wall_row = &maps.vessels.wall[span.clone()];
            let shift_row = &maps.shift_m[span.clone()];
            let cath_row = (!maps.catheter_echo.is_empty()).then(|| &maps.catheter_echo[span.clone()]);
            let inc_row = &maps.inclusion_echo[span];
            let coupling_row = &maps.coupling[cols.clone()];
            let entry_row = &maps.col_entry_m[cols.clone()];
            let fat_row = &maps.col_fat_m[cols.clone()];
            let septa_row = &maps.col_septa_m[cols.clone()];
            let septa_deep_row = &maps.col_septa_deep_m[cols.clone()];
            let bone_row = &maps.col_bone_m[cols];
            // Speckle and fibres first, each for the whole row in a loop of
            // its own: the pixel loop below then keeps its values in
            // registers, and with AVX2 the two run four pixels at a time
            // (`LatticeRow`, whose portable loops are the reference). Both
            // hash every pixel: neighbours mostly share their cells, but a
            // test for a changed cell mispredicts more often than two
            // hashes cost.
            let shifts = fixed_shifts(self.isa, shift_row, &mut shift_q[..shift_row.len()]);
            LatticeRow { cells: &cells, key: self.speckle_key }.speckle(
                self.isa,
                u0,
                &shifts,
                &self.tables,
                &mut speckle_buf,
            );
            if self.layered {
                LatticeRow { cells: &fibres, key: self.fibre_key }.fibres(
                    self.isa,
                    u0,
                    &shifts,
                    self.striation,
                    &mut fibre_buf,
                );
            }
            for u in 0..row.len() {
                let n = noise[u];
                let coupling = coupling_row[u];
                let air = reverb + 3.0 + n.abs();
                if coupling <= 0.0 {
                    row[u] = air as u8;
                    continue;
                }
                let shift = shift_row[u];
                let z_mat = z_img as f32 - shift;
                let dm = z_mat - entry_row[u];
                if dm < 0.0 {
                    row[u] = (2.0 + n.abs()) as u8;
                    continue;
                }
                let speckle = speckle_buf[u];
                let mut echo = inc_row[u];
                if self.layered {
                    echo *= if dm < 0.15e-3 {
                        SKIN_LINE_ECHO
                    } else if dm < self.skin {
                        DERMIS_ECHO
                    } else if dm < fat_row[u] {
                        // Septa run roughly parallel to the skin, wavy across the array.
                        let wave = septa_row[u];
                        // fract() as trunc() without SSE4.1 is a library
                        // call; the cast truncates the same way (|q| is small).
                        let q = (dm + wave) / SEPTA_SPACING_M as f32;
                        let phase = q - (q as i32) as f32;
                        if phase < (SEPTUM_M / SEPTA_SPACING_M) as f32 { SEPTUM_ECHO } else { FAT_ECHO }
                    } else if dm < fat_row[u] + self.fascia {
                        FASCIA_ECHO
                    } else {
                        let fibre = fibre_buf[u];
                        // Septa: a bright plane; muscles either side differ.
                        let mut compartment = MUSCLE_ECHO;
                        let mut septum = false;
                        for &sd in &septa_deep_row[u] {
                            if dm >= sd {
                                compartment *= COMPARTMENT_CONTRAST;
                                septum |= dm < sd + SEPTUM_DEEP_M;
                            }
                        }
                        if septum { FASCIA_ECHO } else { compartment * fibre }
                    };
                }
                let bone = bone_row[u];
                if z_mat >= bone {
                    echo *= if z_mat < bone + CORTEX_M { CORTEX_ECHO } else { SHADOW_ECHO };
                }
                if id_row[u] > 0 {
                    let sd = sd_row[u];
                    let wall = wall_row[u];
                    let facing = facing_row[u] as f32 / 255.0;
                    // The beam's resolution across the boundary: the lateral
                    // width where the wall runs along the beam, the axial
                    // where it faces it.
                    let across = 1.0 - facing * facing;
                    let edge = (lateral_m * lateral_m * across + axial_m * axial_m * facing * facing).sqrt();
                    if sd < wall + edge {
                        // The boundary blurred: the profile averaged over the resolution cell.
                        let profile = |d: f32| -> f32 {
                            if d < 0.0 {
                                lumen_echo / echo.max(1e-3)
                            } else if d < wall {
                                let layer = wall_layer(d / wall);
                                // Specular: full where the beam meets the wall squarely.
                                1.0 + (layer - 1.0) * (0.3 + 0.7 * facing * facing)
                            } else {
                                1.0
                            }
                        };
                        let h = 0.5 * edge;
                        let blurred = 0.25 * (profile(sd - h) + 2.0 * profile(sd) + profile(sd + h));
                        echo *= blurred;
                        if sd < 0.0 {
                            enh[u] = (enh[u] * self.fluid_gain_per_row).min(MAX_ENHANCEMENT);
                        }
                    }
                }
                if let Some(cath) = cath_row {
                    echo += cath[u];
                }
                let tissue_grey = row_gain * enh[u] * echo * speckle + n;
                let grey = coupling * tissue_grey + (1.0 - coupling) * air;
                // `as` saturates to 0..=255 (and NaN to 0).
                row[u] = grey as u8;
            }
        }
    }
}
