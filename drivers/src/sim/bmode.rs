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

use super::imaging::PlaneMaps;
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
fn lattice_hash(i: i64, j: i64, k: i64, key: u64) -> u64 {
    let mut h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (k as u64).wrapping_mul(0x1656_67B1_9E37_79F9)
        ^ key;
    h ^= h >> 29;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^ (h >> 32)
}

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
const FIX_INV: f32 = 1.0 / 4_294_967_296.0;

/// Lattice coordinates along one image row, in 32.32 fixed point, for cells
/// of `inv` per metre along phantom (x, y, z).
struct Lattice {
    base: [i64; 3],
    per_column: [i64; 3],
    /// Per metre of deformation shift (the tissue sat that far up the beam).
    per_shift: [f64; 3],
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
        Lattice {
            base: [fix(row_start.x * inv[0]), fix(row_start.y * inv[1]), fix(row_start.z * inv[2])],
            per_column: [fix(du.x * inv[0]), fix(du.y * inv[1]), fix(du.z * inv[2])],
            per_shift: [dvn.x * inv[0] * FIX_ONE, dvn.y * inv[1] * FIX_ONE, dvn.z * inv[2] * FIX_ONE],
        }
    }

    /// The cell coordinates of column `u` with its tissue shifted up by `shift` m.
    #[inline(always)]
    fn at(&self, u: usize, shift: f32) -> (i64, i64, i64) {
        let u = u as i64;
        let s = shift as f64;
        let c = |k: usize| {
            self.base[k].wrapping_add(self.per_column[k].wrapping_mul(u)).wrapping_sub((self.per_shift[k] * s) as i64)
        };
        (c(0), c(1), c(2))
    }
}

/// The synthesis state: lookup tables, speckle key and scratch buffers.
#[derive(Debug, Clone)]
pub struct Synth {
    normal: [f32; 256],
    speckle_key: u64,
    /// Per column: gain from fluid crossed so far (posterior enhancement).
    enhancement: Vec<f32>,
    noise: Vec<f32>,
    pub(crate) grey: Vec<u8>,
}

impl Synth {
    pub fn new(speckle_key: u64) -> Synth {
        Synth { normal: normal_lut(), speckle_key, enhancement: Vec::new(), noise: Vec::new(), grey: Vec::new() }
    }

    /// Render the grey image of `maps` into `out` (row-major, one byte per pixel).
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
        self.noise.resize(w, 0.0);
        let sy = spec.depth_m / h.max(1) as f64;
        let att = phantom.attenuation_db_per_cm;
        let fluid_gain_per_row = 10f64.powf(att * (1.0 - FLUID_ATTENUATION) * sy * 100.0 / 20.0) as f32;
        let noise_amp = spec.noise_grey as f32 / 255.0;
        let key_b = self.speckle_key ^ 0x5555_AAAA_5555_AAAA;
        let reverb_rows = REVERB_SPACING_M / sy;
        let tissue = phantom.tissue;
        let (skin, fascia) = (tissue.skin_m as f32, tissue.fascia_m as f32);
        let striation = tissue.striation as f32;
        let layered = skin > 0.0 || tissue.fat_m > 0.0;
        let fibre_inv = [1.0 / FIBRE_WIDTH_M, 1.0 / tissue.fibre_length_m.max(1e-4), 1.0 / FIBRE_DEPTH_M];
        let [c_lat, c_ax, c_el] = spec.speckle_cell_m;
        let widen = |z: f64, focus: f64| 1.0 + spec.beam_spread * (z - focus).abs() / focus.max(1e-3);
        let dvn = maps.dv / sy;

        for v in 0..h {
            let z_img = (v as f64 + 0.5) * sy;
            let depth_cm = z_img * 100.0;
            let row_gain = (spec.gain_grey * 10f64.powf(-att * depth_cm / 20.0)) as f32;
            // The resolution cell at this depth: phantom x across the array,
            // y across the slice, z along the beam.
            // Lumens are not black: side lobes and reverberation put a haze of
            // the tissue's echo into them, more through deeper and fattier tissue.
            let lumen_echo = LUMEN_ECHO + LUMEN_HAZE * (z_img / 0.04) as f32;
            let (lateral_m, axial_m) = ((c_lat * widen(z_img, spec.focus_m) * 2.0) as f32, (c_ax * 2.0) as f32);
            let cells = Lattice::new(
                [
                    1.0 / (c_lat * widen(z_img, spec.focus_m)),
                    1.0 / (c_el * widen(z_img, spec.elevation_focus_m)),
                    1.0 / c_ax,
                ],
                &(maps.p00 + maps.dv * v as f64),
                &maps.du,
                &dvn,
            );
            let fibres = Lattice::new(fibre_inv, &(maps.p00 + maps.dv * v as f64), &maps.du, &dvn);
            // Electronic noise: triangular, two bytes per pixel, 4 pixels per draw.
            for chunk in self.noise.chunks_mut(4) {
                let word = rng.next_u64();
                for (j, n) in chunk.iter_mut().enumerate() {
                    let b1 = ((word >> (16 * j)) & 0xff) as f32;
                    let b2 = ((word >> (16 * j + 8)) & 0xff) as f32;
                    *n = (b1 + b2 - 255.0) * noise_amp;
                }
            }
            // Air-gap reverberation of this row (uncoupled columns).
            let k = v as f64 / reverb_rows;
            let kr = k.round();
            let reverb = if (k - kr).abs() * reverb_rows < 1.0 && kr >= 1.0 {
                REVERB_GREY * (-0.7 * (kr as f32 - 1.0)).exp()
            } else {
                0.0
            };
            let span = v * w..(v + 1) * w;
            let row = &mut out[span.clone()];
            let sd_row = &maps.vessels.sd[span.clone()];
            let id_row = &maps.vessels.id[span.clone()];
            let facing_row = &maps.vessels.facing[span.clone()];
            let wall_row = &maps.vessels.wall[span.clone()];
            let shift_row = &maps.shift_m[span.clone()];
            let inc_row = &maps.inclusion_echo[span];
            let noise = &self.noise[..w];
            let enh = &mut self.enhancement[..w];
            for u in 0..w {
                let n = noise[u];
                let coupling = maps.coupling[u];
                let air = reverb + 3.0 + n.abs();
                if coupling <= 0.0 {
                    row[u] = air.clamp(0.0, 255.0) as u8;
                    continue;
                }
                let shift = shift_row[u];
                let z_mat = z_img as f32 - shift;
                let dm = z_mat - maps.col_entry_m[u];
                if dm < 0.0 {
                    row[u] = (2.0 + n.abs()).clamp(0.0, 255.0) as u8;
                    continue;
                }
                // The pixel's tissue at its undeformed place: two scatterer
                // cells either side of it across the slice, weighted by where
                // it lies between them.
                let (cx, cy, cz) = cells.at(u, shift);
                let fy = (cy & 0xffff_ffff) as f32 * FIX_INV;
                let (i, j, k) = (cx >> 32, cy >> 32, cz >> 32);
                let h0 = lattice_hash(i, k, j, self.speckle_key);
                let h1 = lattice_hash(i, k, j + 1, self.speckle_key);
                let (w0, w1) = (1.0 - fy, fy);
                let re = w0 * self.normal[(h0 >> 56) as usize] + w1 * self.normal[(h1 >> 56) as usize];
                let im =
                    w0 * self.normal[((h0 >> 48) & 0xff) as usize] + w1 * self.normal[((h1 >> 48) & 0xff) as usize];
                let speckle = ((re * re + im * im) / (w0 * w0 + w1 * w1)).sqrt() * (1.0 / RAYLEIGH_MEAN);

                let mut echo = inc_row[u];
                if layered {
                    echo *= if dm < 0.15e-3 {
                        SKIN_LINE_ECHO
                    } else if dm < skin {
                        DERMIS_ECHO
                    } else if dm < maps.col_fat_m[u] {
                        // Septa run roughly parallel to the skin, wavy across the array.
                        let wave = maps.col_septa_m[u];
                        let phase = ((dm + wave) / SEPTA_SPACING_M as f32).fract();
                        if phase < (SEPTUM_M / SEPTA_SPACING_M) as f32 { SEPTUM_ECHO } else { FAT_ECHO }
                    } else if dm < maps.col_fat_m[u] + fascia {
                        FASCIA_ECHO
                    } else {
                        // Fibre bundles: sparse bright dots in a cross-section,
                        // long along the leg (interpolated along it).
                        let (bx, by, bz) = fibres.at(u, shift);
                        let fb = (by & 0xffff_ffff) as f32 * FIX_INV;
                        let (jx, jy, jz) = (bx >> 32, by >> 32, bz >> 32);
                        let f0 = (lattice_hash(jx, jz, jy, key_b) >> 40) as f32 * (1.0 / (1u64 << 24) as f32);
                        let f1 = (lattice_hash(jx, jz, jy + 1, key_b) >> 40) as f32 * (1.0 / (1u64 << 24) as f32);
                        let f = f0 + (f1 - f0) * fb;
                        let fibre = 1.0 + striation * (0.55 + 2.25 * f * f * f * f - 1.0);
                        // Septa: a bright plane; muscles either side differ.
                        let mut compartment = MUSCLE_ECHO;
                        let mut septum = false;
                        for &sd in &maps.col_septa_deep_m[u] {
                            if dm >= sd {
                                compartment *= COMPARTMENT_CONTRAST;
                                septum |= dm < sd + SEPTUM_DEEP_M;
                            }
                        }
                        if septum { FASCIA_ECHO } else { compartment * fibre }
                    };
                }
                let bone = maps.col_bone_m[u];
                if z_mat >= bone {
                    echo *= if z_mat < bone + CORTEX_M { CORTEX_ECHO } else { SHADOW_ECHO };
                }
                let id = id_row[u] as usize;
                if id > 0 {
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
                            enh[u] = (enh[u] * fluid_gain_per_row).min(MAX_ENHANCEMENT);
                        }
                    }
                }
                let tissue_grey = row_gain * enh[u] * echo * speckle + n;
                let grey = coupling * tissue_grey + (1.0 - coupling) * air;
                row[u] = grey.clamp(0.0, 255.0) as u8;
            }
        }
    }
}
