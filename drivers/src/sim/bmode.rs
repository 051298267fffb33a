//! B-mode synthesis from the image plane through the phantom.
//!
//! Per pixel: backscatter of what the pixel sees (tissue 1, anechoic lumen,
//! bright wall band, hypoechoic inclusions) times tissue-fixed speckle (Rayleigh
//! amplitudes hashed from the phantom-frame position, so the pattern moves with
//! the tissue and template matching has something to hold on to, seed 002 eq. 8)
//! times the depth gain (attenuation after TGC, with posterior enhancement below
//! fluid), plus electronic noise from the world's RNG. Columns whose face is
//! not coupled to the tissue show only air-gap reverberation and noise (the
//! acoustic shadow that seed 003 estimates coupling from).

use super::imaging::{PlaneMaps, rayleigh_lut};
use super::phantom::Phantom;
use super::rng::SimRng;
use super::scenario::ProbeSpec;

/// Backscatter of the lumen relative to tissue (anechoic blood).
const LUMEN_ECHO: f32 = 0.04;
/// Peak backscatter of a vessel wall relative to tissue.
const WALL_ECHO: f32 = 2.6;
/// Lumen attenuates this much less than tissue (posterior enhancement), as a
/// fraction of the tissue's attenuation.
const FLUID_ATTENUATION: f64 = 0.2;
/// Air-gap reverberation: spacing of the lines (m) and first line grey level.
const REVERB_SPACING_M: f64 = 1.6e-3;
const REVERB_GREY: f32 = 70.0;
/// Posterior enhancement saturates at this gain.
const MAX_ENHANCEMENT: f32 = 4.0;

/// Lattice coordinates are 32.32 fixed point along a row: the cell index is a
/// shift and a step to the next column an add, instead of two float-to-int
/// conversions per coordinate and pixel.
const FIX_ONE: f64 = 4_294_967_296.0;
const FIX_HALF: i64 = 1 << 31;

/// To 32.32 fixed point (phantom coordinates over speckle cells are far below
/// 2^31, so this never saturates for a finite pose).
#[inline(always)]
fn fix(x: f64) -> i64 {
    (x * FIX_ONE) as i64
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

/// The synthesis state: lookup table, speckle key and scratch buffers.
#[derive(Debug, Clone)]
pub struct Synth {
    lut: [f32; 256],
    speckle_key: u64,
    /// Per column: gain from fluid crossed so far (posterior enhancement).
    enhancement: Vec<f32>,
    noise: Vec<f32>,
    pub(crate) grey: Vec<u8>,
}

impl Synth {
    pub fn new(speckle_key: u64) -> Synth {
        Synth { lut: rayleigh_lut(), speckle_key, enhancement: Vec::new(), noise: Vec::new(), grey: Vec::new() }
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
        let inv = [1.0 / spec.speckle_cell_m[0], 1.0 / spec.speckle_cell_m[2], 1.0 / spec.speckle_cell_m[1]];
        let walls: Vec<f32> = phantom.vessels.iter().map(|v| v.wall.max(1e-5) as f32).collect();
        let att = phantom.attenuation_db_per_cm;
        let fluid_gain_per_row = 10f64.powf(att * (1.0 - FLUID_ATTENUATION) * sy * 100.0 / 20.0) as f32;
        let noise_amp = spec.noise_grey as f32 / 255.0;
        let key_b = self.speckle_key ^ 0x5555_AAAA_5555_AAAA;
        let reverb_rows = REVERB_SPACING_M / sy;

        let walls: &[f32] = &walls;
        for v in 0..h {
            let depth_cm = (v as f64 + 0.5) * sy * 100.0;
            let row_gain = (spec.gain_grey * 10f64.powf(-att * depth_cm / 20.0)) as f32;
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
            let prow = maps.p00 + maps.dv * v as f64;
            let (x0, y0, z0) = (fix(prow.x * inv[0]), fix(prow.y * inv[1]), fix(prow.z * inv[2]));
            let (dx, dy, dz) = (fix(maps.du.x * inv[0]), fix(maps.du.y * inv[1]), fix(maps.du.z * inv[2]));
            let span = v * w..(v + 1) * w;
            let row = &mut out[span.clone()];
            let sd_row = &maps.vessel_sd[span.clone()];
            let id_row = &maps.vessel_id[span.clone()];
            let inc_row = &maps.inclusion_echo[span];
            let noise = &self.noise[..w];
            let enh = &mut self.enhancement[..w];
            let cols = &maps.col_rows[..w];
            let coupled = &maps.coupled[..w];
            let vf = v as f64;
            for u in 0..w {
                let n = noise[u];
                if !coupled[u] {
                    row[u] = (reverb + 3.0 + n.abs()).clamp(0.0, 255.0) as u8;
                    continue;
                }
                let (r0, r1) = cols[u];
                if vf < r0 || vf > r1 {
                    row[u] = (2.0 + n.abs()).clamp(0.0, 255.0) as u8;
                    continue;
                }
                let ui = u as i64;
                let cx = x0.wrapping_add(dx.wrapping_mul(ui));
                let cy = y0.wrapping_add(dy.wrapping_mul(ui));
                let cz = z0.wrapping_add(dz.wrapping_mul(ui));
                let ha = lattice_hash(cx >> 32, cy >> 32, cz >> 32, self.speckle_key);
                let hb = lattice_hash(
                    cx.wrapping_add(FIX_HALF) >> 32,
                    cy.wrapping_add(FIX_HALF) >> 32,
                    cz.wrapping_add(FIX_HALF) >> 32,
                    key_b,
                );
                let speckle = 0.5 * (self.lut[(ha >> 56) as usize] + self.lut[(hb >> 56) as usize]);

                let mut echo = inc_row[u];
                let id = id_row[u] as usize;
                if id > 0 {
                    let sd = sd_row[u];
                    let wall = walls.get(id - 1).copied().unwrap_or(1e-5);
                    if sd < 0.0 {
                        echo = LUMEN_ECHO;
                        enh[u] = (enh[u] * fluid_gain_per_row).min(MAX_ENHANCEMENT);
                    } else if sd < wall {
                        // Bright band peaking mid-wall.
                        let x = sd / wall * 2.0 - 1.0;
                        echo *= 1.0 + (WALL_ECHO - 1.0) * (1.0 - x * x);
                    }
                }
                row[u] = (row_gain * enh[u] * echo * speckle + n).clamp(0.0, 255.0) as u8;
            }
        }
    }
}
