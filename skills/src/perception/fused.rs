//! The fused tracker (issue 11, `track_vessel { method: fused }`): colour
//! Doppler says which dark circle is the artery, B-mode says where it is in
//! every frame.
//!
//! The paper's Doppler method (seed 002) sees the artery only while colour
//! fills it, in systole at 10 Hz, and its flow centroid wanders with the
//! colour's fragmentation; its template method sees every B-mode frame but
//! cannot tell when it has slid off the artery. Here:
//!
//! - every B-mode frame, the dark lumens ([`super::lumen`]) near the last
//!   position are found, and the one nearest it with a compatible size (the
//!   tracked radius follows a narrowing lumen frame by frame) is the fix;
//! - every new colour frame, the red cluster nearest the last position
//!   (Algorithm 1's gate `T_d`) confirms the fix when it lies in a lumen, and
//!   moves it onto that lumen when it is another one: red is arterial flow,
//!   so the track cannot stay on the vein;
//! - red flow that keeps appearing away from the track ([`RESEED_FRAMES`]
//!   colour frames in a row at one place) while none is near it re-seeds the
//!   track there.
//!
//! Each fix has a confidence in [0, 1]: 0.7-1 when colour and lumen agree,
//! 0.6 for colour alone, the lumen's contrast for B-mode alone while colour
//! confirmed the track recently, falling once colour has not been seen for
//! [`COLOUR_TRUST_S`] (a dark circle without flow may be the vein), 0 when
//! nothing was found and the position is held.

use super::lumen::{Lumen, LumenFinder};
use super::template::GrayImage;

/// B-mode alone keeps full confidence this long after colour last
/// confirmed the track, s (three heart cycles at 45 /min); after it, the
/// trust falls linearly to none over the same time again, so a track that
/// colour has not confirmed for about 1.5 times this is no confident fix.
/// Measured: at 8 s a track that slid onto the vein through a
/// near-occlusion stayed "confident" for 13 s (campaign patient 145).
pub const COLOUR_TRUST_S: f64 = 4.0;

/// Colour frames in a row with red flow away from the track, at one place,
/// that re-seed the track there.
pub const RESEED_FRAMES: u32 = 3;

/// Smallest move of a B-mode fix between frames that the gate allows, px.
const MIN_GATE_PX: f64 = 15.0;

/// Smallest lumen followed in B-mode, px (0.8 mm at 0.1 mm/px). Smaller
/// dark spots are speckle and noise as often as a lumen: a track that
/// narrowed down to them (a near-occlusion) would wander onto them
/// (measured: campaign patient 145, a 92 % stenosis under 9 mm of skin).
/// Below it only colour (the jet through the stenosis) gives a fix.
const MIN_TRACKED_RADIUS_PX: f64 = 8.0;

/// Radius assumed when the start shows no lumen, px (3 mm at 0.1 mm/px).
const START_RADIUS_PX: f64 = 30.0;

/// How fast the tracked radius follows the lumen (per frame).
const RADIUS_ALPHA: f64 = 0.15;

/// Where a fix came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FixSource {
    /// A red cluster inside a dark lumen.
    ColourInLumen,
    /// A red cluster with no lumen found around it (a jet through a tight stenosis).
    Colour,
    /// The B-mode lumen alone, between colour frames.
    Lumen,
    /// Nothing plausible: the last position is kept.
    Held,
}

/// A red cluster of the newest colour frame, in B-mode pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RedFlow {
    pub center_px: [f64; 2],
    pub area_px: f64,
}

/// One update of the fused tracker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedUpdate {
    pub position_px: Option<[f64; 2]>,
    pub confidence: f64,
    pub source: FixSource,
}

/// The fused tracker's state.
#[derive(Debug)]
pub struct FusedTracker {
    max_jump_px: f64,
    position_px: Option<[f64; 2]>,
    /// Tracked lumen radius, px.
    radius_px: f64,
    /// When colour last confirmed the track, s.
    last_colour_s: f64,
    /// Red flow away from the track: where, and in how many colour frames in a row.
    away: Option<([f64; 2], u32)>,
    /// B-mode frames in a row with no fix.
    held_frames: u32,
    finder: LumenFinder,
    lumens: Vec<Lumen>,
}

pub(crate) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

impl FusedTracker {
    /// A tracker at `start_px` (the selected artery), expecting a lumen of
    /// about `radius_px`; `confirmed_s` is when colour showed the artery
    /// there (`-inf` when it never did).
    pub fn new(max_jump_px: f64, start_px: [f64; 2], radius_px: f64, confirmed_s: f64) -> Self {
        FusedTracker {
            max_jump_px,
            position_px: Some(start_px),
            radius_px: radius_px.max(4.0),
            last_colour_s: confirmed_s,
            away: None,
            held_frames: 0,
            finder: LumenFinder::new(),
            lumens: Vec::new(),
        }
    }

    /// A tracker on the lumen that holds `at` in `bmode` (the selected
    /// artery; `at` itself with a guessed radius when no lumen holds it).
    pub fn start(bmode: &GrayImage, max_jump_px: f64, at: [f64; 2], confirmed_s: f64) -> Self {
        let mut t = FusedTracker::new(max_jump_px, at, START_RADIUS_PX, confirmed_s);
        t.lumens_around(bmode, at, 100.0);
        if let Some(l) = t.lumen_holding(at) {
            t.position_px = Some(l.center_px);
            t.radius_px = l.radius_px.max(4.0);
        }
        t
    }

    pub fn position_px(&self) -> Option<[f64; 2]> {
        self.position_px
    }

    pub fn radius_px(&self) -> f64 {
        self.radius_px
    }

    /// The lumens of a window of `half` px around `at`.
    fn lumens_around(&mut self, image: &GrayImage, at: [f64; 2], half: f64) {
        self.finder.find_around(image, at, half, &mut self.lumens);
    }

    /// The lumen that holds a red cluster at `c`, if any.
    fn lumen_holding(&self, c: [f64; 2]) -> Option<Lumen> {
        self.lumens
            .iter()
            .filter(|l| l.radius_px >= MIN_TRACKED_RADIUS_PX && dist(l.center_px, c) <= l.radius_px + 6.0)
            .min_by(|a, b| dist(a.center_px, c).total_cmp(&dist(b.center_px, c)))
            .copied()
    }

    /// A region much larger than the tracked lumen: the lumen merged with a
    /// neighbour (an artery pressed against its vein).
    fn merged(&self, l: &Lumen) -> bool {
        l.radius_px > 1.3 * self.radius_px
    }

    /// Where in region `l` the fix is, and the lumen's radius: its centroid,
    /// or for a merged region the disc of the tracked radius that `near`
    /// lies in, not the region's centroid, which is in neither vessel.
    fn fix_in(&self, l: &Lumen, near: [f64; 2]) -> ([f64; 2], f64) {
        match self.merged(l) {
            true => (self.finder.disc_center(near, self.radius_px).unwrap_or(l.center_px), self.radius_px),
            false => (l.center_px, l.radius_px),
        }
    }

    /// The compatible lumen nearest `prev` (B-mode alone): within the gate,
    /// which widens while the position is held (the vessel moves on in the
    /// image), and of a radius near the tracked one.
    fn bmode_fix(&self, prev: [f64; 2]) -> Option<Lumen> {
        let r0 = self.radius_px;
        // While held, the gate widens a little (the vessel moves on in the
        // image) but a re-acquired lumen must look like the lost one: when
        // a lumen vanishes (an occlusion), the nearest dark circle is
        // another vessel.
        let held = self.held_frames.min(4) as f64;
        let gate = r0.max(MIN_GATE_PX) * (1.0 + 0.125 * held);
        let sizes = if held > 0.0 { 0.6 * r0..=1.6 * r0 } else { 0.4 * r0..=2.5 * r0 };
        self.lumens
            .iter()
            .filter(|l| {
                let d = dist(l.center_px, prev);
                (d <= gate || (self.merged(l) && d <= l.radius_px))
                    && sizes.contains(&l.radius_px)
                    && l.radius_px >= MIN_TRACKED_RADIUS_PX
            })
            .min_by(|a, b| {
                let cost = |l: &Lumen| dist(l.center_px, prev) / r0 + (l.radius_px / r0).ln().abs();
                cost(a).total_cmp(&cost(b))
            })
            .copied()
    }

    fn fix(&mut self, at: [f64; 2], radius_px: Option<f64>, confidence: f64, source: FixSource) -> FusedUpdate {
        self.position_px = Some(at);
        if let Some(r) = radius_px {
            self.radius_px += RADIUS_ALPHA * (r - self.radius_px);
        }
        self.held_frames = 0;
        FusedUpdate { position_px: self.position_px, confidence, source }
    }

    /// One B-mode frame at `t_s`, with the red clusters of a colour frame
    /// that arrived since the last update (`None` when none did).
    pub fn update(&mut self, bmode: &GrayImage, colour: Option<&[RedFlow]>, t_s: f64) -> FusedUpdate {
        let Some(prev) = self.position_px else {
            return FusedUpdate { position_px: None, confidence: 0.0, source: FixSource::Held };
        };
        let half = (2.5 * self.radius_px).max(self.max_jump_px + self.radius_px).max(48.0);
        self.lumens_around(bmode, prev, half);
        let lumen = self.bmode_fix(prev);

        if let Some(red) = colour {
            let near = red
                .iter()
                .filter(|r| dist(r.center_px, prev) <= self.max_jump_px)
                .min_by(|a, b| dist(a.center_px, prev).total_cmp(&dist(b.center_px, prev)));
            if let Some(r) = near {
                self.away = None;
                self.last_colour_s = t_s;
                // The lumen the flow lies in; else the track's own lumen:
                // the colour is sampled on a plane steered in elevation, so
                // on an oblique artery it lies beside the B-mode lumen, and
                // it lags the B-mode by the scanner's latency.
                let holding = self.lumen_holding(r.center_px).or(lumen);
                return match holding {
                    Some(l) => {
                        let (at, radius) = self.fix_in(&l, r.center_px);
                        self.fix(at, Some(radius), 0.7 + 0.3 * l.contrast, FixSource::ColourInLumen)
                    }
                    None => self.fix(r.center_px, None, 0.6, FixSource::Colour),
                };
            }
            // Red flow only away from the track: the track may be on the
            // vein. The same place RESEED_FRAMES times in a row re-seeds.
            if let Some(r) = red.first() {
                let count = match self.away {
                    Some((at, n)) if dist(at, r.center_px) <= self.max_jump_px => n + 1,
                    _ => 1,
                };
                self.away = Some((r.center_px, count));
                if count >= RESEED_FRAMES {
                    // Only onto a lumen: on an oblique artery the colour,
                    // sampled on a plane steered in elevation, lies beside
                    // the B-mode lumen (5 mm on the tortuous study leg), and
                    // a track moved onto it would lose its lumen.
                    self.lumens_around(bmode, r.center_px, half);
                    if let Some(l) = self.lumen_holding(r.center_px) {
                        self.away = None;
                        self.last_colour_s = t_s;
                        self.radius_px = l.radius_px.max(4.0);
                        return self.fix(l.center_px, None, 0.6, FixSource::Colour);
                    }
                    self.lumens_around(bmode, prev, half);
                }
            }
        }

        match lumen {
            Some(l) => {
                let (at, radius) = self.fix_in(&l, prev);
                let since = t_s - self.last_colour_s;
                let trust = (1.0 - (since - COLOUR_TRUST_S).max(0.0) / COLOUR_TRUST_S).max(0.0);
                let confidence = if since.is_finite() { trust * l.contrast } else { 0.3 * l.contrast };
                self.fix(at, Some(radius), confidence, FixSource::Lumen)
            }
            None => {
                self.held_frames += 1;
                FusedUpdate { position_px: self.position_px, confidence: 0.0, source: FixSource::Held }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: usize, h: usize, discs: &[([f64; 2], f64)], seed: u64) -> Vec<u8> {
        crate::perception::lumen::tests::tissue_with_discs(w, h, discs, seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1)
    }

    const W: usize = 240;
    const H: usize = 200;

    #[test]
    fn the_lumen_is_followed_between_colour_frames_as_it_narrows() {
        let mut t = FusedTracker::new(50.0, [100.0, 100.0], 30.0, 0.0);
        for k in 0..60 {
            let x = 100.0 + k as f64 * 0.5;
            let r = 30.0 - k as f64 * 0.35;
            let px = frame(W, H, &[([x, 100.0], r), ([x + 80.0, 110.0], 28.0)], k);
            let u = t.update(&GrayImage::new(W, H, &px).unwrap(), None, k as f64 * 0.04);
            assert_eq!(u.source, FixSource::Lumen, "frame {k}: {u:?}");
            let p = u.position_px.unwrap();
            assert!((p[0] - x).abs() < 1.5 && (p[1] - 100.0).abs() < 1.5, "frame {k}: {p:?} vs {x}");
            assert!(u.confidence > 0.8);
        }
        assert!(t.radius_px() < 15.0, "followed the narrowing: {}", t.radius_px());
    }

    #[test]
    fn colour_moves_the_track_off_the_vein_and_its_absence_lowers_the_confidence() {
        // The track starts on the vein (left); the artery (right) shows red.
        let discs = [([80.0, 100.0], 28.0), ([160.0, 100.0], 22.0)];
        let px = frame(W, H, &discs, 1);
        let img = GrayImage::new(W, H, &px).unwrap();
        let mut t = FusedTracker::new(50.0, [80.0, 100.0], 28.0, 0.0);
        let red = [RedFlow { center_px: [163.0, 98.0], area_px: 900.0 }];
        let mut last = None;
        for k in 0..RESEED_FRAMES {
            last = Some(t.update(&img, Some(&red), 0.1 * k as f64));
        }
        let u = last.unwrap();
        assert_eq!(u.source, FixSource::Colour, "{u:?}");
        let p = u.position_px.unwrap();
        assert!(dist(p, [160.0, 100.0]) < 2.0, "re-seeded onto the artery's lumen: {p:?}");
        // Red near the track confirms it in its lumen.
        let u = t.update(&img, Some(&[RedFlow { center_px: [158.0, 104.0], area_px: 500.0 }]), 0.4);
        assert_eq!(u.source, FixSource::ColourInLumen);
        assert!(u.confidence > 0.9);
        // B-mode alone long after the last colour: the confidence falls.
        let early = t.update(&img, None, 1.0).confidence;
        let late = t.update(&img, None, 0.4 + 2.0 * COLOUR_TRUST_S).confidence;
        assert!(early > 0.9 && late < 0.6, "{early} then {late}");
    }

    #[test]
    fn a_vanished_lumen_is_not_replaced_by_a_larger_neighbour() {
        // The artery (r 15) closes; the vein (r 30) lies 40 px away.
        let mut t = FusedTracker::new(50.0, [100.0, 100.0], 15.0, 0.0);
        let open = frame(W, H, &[([100.0, 100.0], 15.0), ([140.0, 110.0], 24.0)], 5);
        assert_eq!(t.update(&GrayImage::new(W, H, &open).unwrap(), None, 0.0).source, FixSource::Lumen);
        for k in 1..30 {
            let shut = frame(W, H, &[([140.0, 110.0], 24.0)], 5 + k);
            let u = t.update(&GrayImage::new(W, H, &shut).unwrap(), None, 0.04 * k as f64);
            assert_eq!(u.source, FixSource::Held, "frame {k}: {u:?}");
        }
    }

    #[test]
    fn nothing_plausible_holds_the_position_with_no_confidence() {
        let px = frame(W, H, &[([60.0, 60.0], 10.0)], 3);
        let img = GrayImage::new(W, H, &px).unwrap();
        let mut t = FusedTracker::new(50.0, [150.0, 120.0], 25.0, 0.0);
        let u = t.update(&img, None, 0.1);
        assert_eq!((u.source, u.confidence, u.position_px), (FixSource::Held, 0.0, Some([150.0, 120.0])));
    }
}
