//! Colour Doppler synthesis: the B-mode as grey background and, inside the
//! colour box, the blood's velocity along the Doppler beam as colour.
//!
//! Physics, per colour cell (colour is estimated on cells coarser than the
//! B-mode pixels, as scanners do):
//! - velocity: the vessel's axial velocity there (continuity through
//!   stenoses, [`super::flow`]) times the cardiac waveform (triphasic in the
//!   femoral artery, so colour comes in bursts and briefly reverses; phasic
//!   with breathing in veins) times a parabolic profile across the lumen;
//! - the beam sees only its component along the Doppler beam, `cos(theta)`:
//!   a matrix probe steers its colour lines out of the transverse plane
//!   (`steer_elevation_rad`), and flow across the beam shows nothing;
//! - a wall filter removes slow axial velocities; above the velocity scale
//!   (the Nyquist limit) the colour aliases to the other sign;
//! - sensitivity falls with depth (blood echo attenuation); the signal of a
//!   cell is its lumen fraction times that sensitivity times a fragmenting
//!   field (speckle of the blood echo, new every frame), so colour breaks into
//!   blobs, and partly filled cells at the wall bloom past it;
//! - the probe moving over the tissue gives the tissue an axial velocity:
//!   above the wall filter it flashes colour over the tissue;
//! - persistence, as scanners smooth colour over frames: a cell without flow
//!   now shows the newest of the last `persistence` frames' colour there,
//!   dimmer by its age (computed in the current frame's geometry, so a
//!   persisting colour does not smear behind a moving probe).
//!
//! Colours follow the usual BART map: toward the probe red, away blue, with
//! a yellow (cyan) tint near the scale where aliasing is close. Seed 002
//! thresholds red in HSV (S in [50, 255], V in [20, 255]) and merges clusters
//! within T_cl = 50 px (Appendix A).

use nalgebra::Vector3;
use rayon::prelude::*;

use super::bmode::Synth;
use super::flow::{femoral_velocity, venous_velocity};
use super::imaging::{FrameState, PlaneMaps};
use super::phantom::Phantom;
use super::rng::{SimRng, value_noise2};
use super::scenario::{ProbeSpec, VesselKind};

/// Each older frame a persisting colour comes from is shown this much dimmer.
const PERSISTENCE_FADE: f64 = 0.7;
/// Grain of the fragmentation field, colour cells.
const BLOB_CELLS: f64 = 2.5;

/// The BART colour of an axial velocity over the scale (-1 .. 1).
pub fn bart(v_over_scale: f64) -> [u8; 3] {
    let level = v_over_scale.abs().min(1.0);
    let main = (90.0 + 165.0 * level.powf(0.7)) as u8;
    let tint = (255.0 * ((level - 0.75) * 2.4).max(0.0)).min(255.0) as u8;
    if v_over_scale >= 0.0 { [main, tint, 0] } else { [0, tint, main] }
}

/// Wrap a velocity into (-scale, scale]: the aliasing of a pulsed Doppler.
pub fn alias(v: f64, scale: f64) -> f64 {
    if scale <= 0.0 {
        return v;
    }
    (v + scale).rem_euclid(2.0 * scale) - scale
}

impl Synth {
    /// Render an RGB Doppler frame into `out` (3 bytes per pixel), its grey
    /// background rendered from `maps` too.
    pub fn doppler(
        &mut self,
        maps: &PlaneMaps,
        phantom: &Phantom,
        spec: &ProbeSpec,
        fs: &FrameState,
        rng: &mut SimRng,
        out: &mut Vec<u8>,
    ) {
        let mut grey = std::mem::take(&mut self.grey);
        self.bmode(maps, phantom, spec, rng, &mut grey);
        colour_over(&grey, maps, phantom, spec, fs, rng, out);
        self.grey = grey;
    }
}

/// Render an RGB Doppler frame into `out` (3 bytes per pixel): the B-mode
/// `grey` of the same plane and instant as `maps`, with the colour over it.
pub fn colour_over(
    grey: &[u8],
    maps: &PlaneMaps,
    phantom: &Phantom,
    spec: &ProbeSpec,
    fs: &FrameState,
    rng: &mut SimRng,
    out: &mut Vec<u8>,
) {
    let (w, h) = (maps.width, maps.height);
    out.clear();
    out.resize(w * h * 3, 0);
    for (rgb, &g) in out.chunks_exact_mut(3).zip(grey) {
        rgb.fill(g);
    }
    let d = spec.doppler;
    let blob_key = rng.next_u64();
    let flash_key = rng.next_u64();
    // Persistence: the instants shown, newest first, with how much their
    // colour has faded; and the fragmentation field of each.
    let frame_s = if spec.doppler_rate_hz > 0.0 { 1.0 / spec.doppler_rate_hz } else { 0.1 };
    let instants: Vec<(f64, f64, f64, u64)> = (0..=d.persistence.min(8))
        .map(|j| {
            let t = fs.t_s - j as f64 * frame_s;
            let key = super::rng::hash3(j as i64, 0, 0, blob_key);
            (
                femoral_velocity(t * phantom.heart_rate_hz),
                venous_velocity(t, 0.25),
                PERSISTENCE_FADE.powi(j as i32),
                key,
            )
        })
        .collect();
    let sy_cm = spec.depth_m / h.max(1) as f64 * 100.0;

    // Tissue seen moving by the moving probe, along the Doppler beam.
    let steer = d.steer_elevation_rad;
    let beam = Vector3::new(0.0, steer.sin(), steer.cos());
    let tissue_v = fs.velocity_probe.dot(&beam);
    let flash_p = ((tissue_v.abs() - d.wall_filter_m_per_s) / (2.0 * d.wall_filter_m_per_s.max(1e-4))).clamp(0.0, 0.5);

    let cell = d.cell_px.max(1) as usize;
    let [bl, br, bt, bb] = d.box_frac;
    let (u_lo, u_hi) = ((bl.clamp(0.0, 1.0) * w as f64) as usize, (br.clamp(0.0, 1.0) * w as f64) as usize);
    let (v_lo, v_hi) = ((bt.clamp(0.0, 1.0) * h as f64) as usize, (bb.clamp(0.0, 1.0) * h as f64) as usize);
    // Rows of colour cells on rayon's threads: each cell is computed alone,
    // so the bytes are the same on any number of threads.
    let cell_rows = (v_hi.max(v_lo) - v_lo) / cell;
    let first = v_lo * w * 3;
    out[first..first + cell_rows * cell * w * 3].par_chunks_mut(cell * w * 3).enumerate().for_each(|(row, band)| {
        let cv = v_lo + row * cell;
        let depth_cm = (cv as f64 + cell as f64 / 2.0) * sy_cm;
        let sensitivity = d.gain * 10f64.powf(-d.attenuation_db_per_cm * depth_cm / 20.0);
        let mut cu = u_lo;
        while cu + cell <= u_hi.max(u_lo) {
            let (ci, cj) = ((cu / cell) as f64, (cv / cell) as f64);
            // The blood in the cell: lumen fraction and mean axial
            // velocity at the waveforms' peaks, arterial and venous.
            let (mut frac, mut vel_artery, mut vel_vein) = (0.0, 0.0, 0.0);
            let mut coupled = true;
            for (su, sv) in [(0, 0), (cell / 2, 0), (0, cell / 2), (cell / 2, cell / 2)] {
                let (u, v) = (cu + su + cell / 4, cv + sv + cell / 4);
                let i = v * w + u;
                coupled &= maps.coupling[u] > 0.5;
                let vm = &maps.doppler_vessels;
                let id = vm.id[i] as usize;
                if id == 0 || vm.sd[i] >= 0.0 {
                    continue;
                }
                let vessel = &phantom.vessels[id - 1];
                let seg = vm.seg[i] as usize;
                let rel = vm.rel[i].min(1.0) as f64;
                let cos = maps.flow_cos.get(id - 1).and_then(|c| c.get(seg)).copied().unwrap_or(0.0) as f64;
                frac += 0.25;
                let v = 0.25 * vessel.peak_velocity_at(seg) * (1.0 - rel * rel) * cos;
                match vessel.kind {
                    VesselKind::Artery => vel_artery += v,
                    VesselKind::Vein => vel_vein += v,
                }
            }
            let colour = if !coupled {
                None
            } else if frac > 0.0 {
                // The newest instant that showed flow here, faded by its age.
                instants.iter().find_map(|&(arterial, venous, fade, key)| {
                    let v_axial = (vel_artery * arterial + vel_vein * venous) / frac;
                    let blob = value_noise2(ci / BLOB_CELLS, cj / BLOB_CELLS, key);
                    let power = frac * sensitivity * (0.3 + 1.4 * blob);
                    (power >= 1.0 && v_axial.abs() >= d.wall_filter_m_per_s).then(|| {
                        bart(alias(v_axial, d.scale_m_per_s) / d.scale_m_per_s).map(|c| (c as f64 * fade) as u8)
                    })
                })
            } else if flash_p > 0.0 && value_noise2(ci / 3.0, cj / 3.0, flash_key) < flash_p {
                Some(bart(alias(tissue_v, d.scale_m_per_s) / d.scale_m_per_s))
            } else {
                None
            };
            if let Some(px) = colour {
                for line in band.chunks_exact_mut(w * 3) {
                    for rgb in line[3 * cu..3 * (cu + cell)].chunks_exact_mut(3) {
                        rgb.copy_from_slice(&px);
                    }
                }
            }
            cu += cell;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aliasing_wraps_above_the_scale_and_colours_follow_the_sign() {
        assert!((alias(0.3, 0.4) - 0.3).abs() < 1e-12);
        assert!((alias(0.5, 0.4) + 0.3).abs() < 1e-12, "{}", alias(0.5, 0.4));
        assert_eq!(bart(0.5)[2], 0);
        assert_eq!(bart(-0.5)[0], 0);
        assert!(bart(0.99)[1] > 100, "yellow near the scale");
    }
}
