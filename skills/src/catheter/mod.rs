//! The catheter family (seed 000, TCAR): the magnetic catheter's tip found
//! in the longitudinal B-mode frames that monitor its insertion, and the
//! insertion along the planned path under that binary feedback.
//!
//! - [`detection`]: the 2-player tracker (§II.F: "a 2-players tracking
//!   routine is implemented to detect catheter tip presence inside the US
//!   frame"): template matching by the correlation coefficient proposes a
//!   region of interest (player 1), and a logistic-regression classifier on
//!   two statistics of that region decides whether the tip is in it
//!   (player 2); pure image functions and the shipped model;
//! - [`tracker`]: `detect_catheter`, that tracker on every new frame;
//! - [`insertion`]: `follow_trajectory` and its guard condition
//!   `catheter_visible` ("if the catheter is not found for more than n
//!   consequent frames ... goes back to the most recent safe position").

pub mod detection;
pub mod insertion;
pub mod tracker;

use sonotree_engine::Registry;

use crate::Rig;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    tracker::register(r)?;
    insertion::register(r)
}
