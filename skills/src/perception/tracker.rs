//! The vessel tracker of seed 002, Algorithm 1: of the candidates `C_v` of
//! the current image, the one nearest the previous vessel position `P^(t-1)`
//! becomes `P^t`, but only when it lies within `T_d` (50 px); when every
//! candidate is farther, or there is none, `P^(t-1)` is retained.

/// What one update of the tracker did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackUpdate {
    /// `P^t`; `None` only before the first candidate was ever seen.
    pub position_px: Option<[f64; 2]>,
    /// A candidate was accepted (the vessel was seen in this image).
    pub accepted: bool,
    /// Distance from `P^(t-1)` to the nearest candidate, px (`d_min`);
    /// infinite when there was no candidate or no previous position.
    pub nearest_px: f64,
}

/// Algorithm 1's state: the last tracked position and the gate `T_d`.
#[derive(Debug, Clone, PartialEq)]
pub struct VesselTracker {
    max_jump_px: f64,
    last_px: Option<[f64; 2]>,
}

impl VesselTracker {
    /// A tracker with no position yet: the first update takes its
    /// best-ranked candidate as the start position (the paper starts from
    /// the operator's selection, see [`VesselTracker::starting_at`]).
    pub fn new(max_jump_px: f64) -> Self {
        VesselTracker { max_jump_px, last_px: None }
    }

    /// A tracker starting from a selected position `P^0`.
    pub fn starting_at(max_jump_px: f64, start_px: [f64; 2]) -> Self {
        VesselTracker { max_jump_px, last_px: Some(start_px) }
    }

    pub fn position_px(&self) -> Option<[f64; 2]> {
        self.last_px
    }

    pub fn max_jump_px(&self) -> f64 {
        self.max_jump_px
    }

    /// One step of Algorithm 1 with the candidates of the current image, in
    /// rank order (ties in distance go to the better-ranked candidate).
    /// Non-finite candidates are ignored.
    pub fn update(&mut self, candidates: impl IntoIterator<Item = [f64; 2]>) -> TrackUpdate {
        let mut candidates = candidates.into_iter().filter(|c| c.iter().all(|v| v.is_finite()));
        let Some(prev) = self.last_px else {
            let first = candidates.next();
            self.last_px = first;
            return TrackUpdate { position_px: first, accepted: first.is_some(), nearest_px: f64::INFINITY };
        };
        // Lines 3-12: nearest candidate to P^(t-1).
        let mut d_min = f64::INFINITY;
        let mut best = None;
        for c in candidates {
            let d = ((c[0] - prev[0]).powi(2) + (c[1] - prev[1]).powi(2)).sqrt();
            if d < d_min {
                d_min = d;
                best = Some(c);
            }
        }
        // Lines 13-15: accept only within T_d, else P^t = P^(t-1).
        match best {
            Some(c) if d_min <= self.max_jump_px => {
                self.last_px = Some(c);
                TrackUpdate { position_px: Some(c), accepted: true, nearest_px: d_min }
            }
            _ => TrackUpdate { position_px: Some(prev), accepted: false, nearest_px: d_min },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nearest_candidate_within_t_d_wins_over_the_best_ranked() {
        let mut t = VesselTracker::starting_at(50.0, [100.0, 100.0]);
        let u = t.update([[140.0, 100.0], [105.0, 98.0], [300.0, 300.0]]);
        assert!(u.accepted);
        assert_eq!(u.position_px, Some([105.0, 98.0]));
        assert!((u.nearest_px - 29f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn a_jump_beyond_t_d_keeps_the_last_position() {
        let mut t = VesselTracker::starting_at(50.0, [100.0, 100.0]);
        let u = t.update([[151.0, 100.0]]);
        assert!(!u.accepted);
        assert_eq!(u.position_px, Some([100.0, 100.0]));
        assert_eq!(u.nearest_px, 51.0);
        // Exactly T_d is accepted (line 13: d_min <= T_d).
        assert!(t.update([[150.0, 100.0]]).accepted);
        assert_eq!(t.position_px(), Some([150.0, 100.0]));
    }

    #[test]
    fn no_candidate_keeps_the_last_position_and_a_fresh_tracker_takes_the_first() {
        let mut t = VesselTracker::new(50.0);
        let none = t.update(std::iter::empty());
        assert_eq!((none.position_px, none.accepted), (None, false));
        let u = t.update([[f64::NAN, 1.0], [10.0, 20.0], [11.0, 20.0]]);
        assert_eq!((u.position_px, u.accepted), (Some([10.0, 20.0]), true));
        let u = t.update(std::iter::empty());
        assert_eq!((u.position_px, u.accepted), (Some([10.0, 20.0]), false));
        assert!(u.nearest_px.is_infinite());
    }
}
