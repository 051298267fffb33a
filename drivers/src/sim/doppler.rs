//! Colour Doppler synthesis: the B-mode as grey background, the lumen coloured
//! red (artery) or blue (vein) with a parabolic flow profile, arterial
//! pulsatility over the heart cycle and fragmentation into blobs (a coarse
//! random field per frame), plus a few small flash artefacts in the tissue.
//! The result needs HSV thresholding and blob merging as in seed 002
//! (Appendix A: S in [50, 255], V in [20, 255], clusters merged within 50 px).
//!
//! Simplification: the colour encodes the vessel kind and the flow speed, not
//! the flow direction relative to the beam (a real scanner steers the colour
//! box to get a Doppler angle; we assume it does).

use super::bmode::Synth;
use super::imaging::PlaneMaps;
use super::phantom::Phantom;
use super::rng::{SimRng, hash3};
use super::scenario::{ProbeSpec, VesselKind};

/// Blob grain of the fragmentation field, pixels.
const BLOB_CELL_PX: f64 = 9.0;
/// Flow speed shown at full colour, m/s.
const FULL_SCALE_M_PER_S: f64 = 0.4;

/// Arterial flow waveform over one heart cycle (phase in [0, 1)): a systolic
/// peak, a dicrotic wave and low diastolic flow.
pub fn arterial_pulse(phase: f64) -> f64 {
    let g = |c: f64, s: f64| (-((phase - c) / s).powi(2)).exp();
    (0.15 + 0.85 * g(0.12, 0.07) + 0.25 * g(0.38, 0.06)).min(1.0)
}

/// Venous flow: steady with a slow respiratory swing.
pub fn venous_flow(t_s: f64) -> f64 {
    0.55 + 0.1 * (std::f64::consts::TAU * t_s / 4.0).sin()
}

impl Synth {
    /// Render an RGB Doppler frame into `out` (3 bytes per pixel).
    pub fn doppler(
        &mut self,
        maps: &PlaneMaps,
        phantom: &Phantom,
        spec: &ProbeSpec,
        t_s: f64,
        rng: &mut SimRng,
        out: &mut Vec<u8>,
    ) {
        let mut grey = std::mem::take(&mut self.grey);
        self.bmode(maps, phantom, spec, rng, &mut grey);
        let (w, h) = (maps.width, maps.height);
        out.clear();
        out.reserve(w * h * 3);
        for &g in &grey {
            out.extend_from_slice(&[g, g, g]);
        }
        let blob_key = rng.next_u64();
        let phase = (t_s * phantom.heart_rate_hz).fract();
        let flows: Vec<(VesselKind, f64)> = phantom
            .vessels
            .iter()
            .map(|v| {
                let f = match v.kind {
                    VesselKind::Artery => arterial_pulse(phase),
                    VesselKind::Vein => venous_flow(t_s),
                };
                (v.kind, (f * v.peak_velocity / FULL_SCALE_M_PER_S).min(1.0))
            })
            .collect();
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let id = maps.vessel_id[i] as usize;
                if id == 0 || maps.vessel_sd[i] >= 0.0 || !maps.coupled[u] {
                    continue;
                }
                let (kind, flow) = flows[id - 1];
                let rel = maps.vessel_rel[i].min(1.0) as f64;
                let speed = flow * (1.0 - rel * rel);
                let blob = value_noise(u as f64 / BLOB_CELL_PX, v as f64 / BLOB_CELL_PX, blob_key);
                let s = speed * (0.35 + 1.1 * blob);
                if s < 0.25 {
                    continue;
                }
                let level = s.min(1.0);
                let main = (110.0 + 145.0 * level) as u8;
                let minor = (50.0 * level * level) as u8;
                let px = match kind {
                    VesselKind::Artery => [main, minor, 0],
                    VesselKind::Vein => [0, minor, main],
                };
                out[3 * i..3 * i + 3].copy_from_slice(&px);
            }
        }
        // Flash artefacts: up to two small blobs in coupled tissue.
        let flashes = rng.next_u64();
        for f in 0..2 {
            let bits = flashes >> (32 * f);
            if bits & 0xff >= 40 {
                continue;
            }
            let cu = ((bits >> 8) & 0xfff) as usize % w.max(1);
            let cv = ((bits >> 20) & 0xfff) as usize % h.max(1);
            let red = bits & (1 << 31) != 0;
            let r = 3i64;
            for dv in -r..=r {
                for du in -r..=r {
                    let (uu, vv) = (cu as i64 + du, cv as i64 + dv);
                    if uu < 0 || vv < 0 || uu >= w as i64 || vv >= h as i64 || du * du + dv * dv > r * r {
                        continue;
                    }
                    let (uu, vv) = (uu as usize, vv as usize);
                    let (r0, r1) = maps.col_rows[uu];
                    if !maps.coupled[uu] || (vv as f64) < r0 || (vv as f64) > r1 {
                        continue;
                    }
                    let i = vv * w + uu;
                    out[3 * i..3 * i + 3].copy_from_slice(if red { &[150, 10, 0] } else { &[0, 10, 150] });
                }
            }
        }
        self.grey = grey;
    }
}

/// Smooth value noise in [0, 1] (bilinear between hashed lattice values).
fn value_noise(x: f64, y: f64, key: u64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (i, j) = (x0 as i64, y0 as i64);
    let val = |a: i64, b: i64| (hash3(a, b, 0, key) >> 40) as f64 / (1u64 << 24) as f64;
    let sx = fx * fx * (3.0 - 2.0 * fx);
    let sy = fy * fy * (3.0 - 2.0 * fy);
    let top = val(i, j) * (1.0 - sx) + val(i + 1, j) * sx;
    let bot = val(i, j + 1) * (1.0 - sx) + val(i + 1, j + 1) * sx;
    top * (1.0 - sy) + bot * sy
}
