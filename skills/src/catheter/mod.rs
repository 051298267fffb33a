//! The magnetic catheter of seed 000 (TCAR): detecting its tip in the
//! longitudinal B-mode frames that monitor the automatic insertion.
//!
//! Seed 000 §II.F: "a 2-players tracking routine is implemented to detect
//! catheter tip presence inside the US frame". [`detection`] is that
//! tracker: template matching by the correlation coefficient proposes a
//! region of interest (player 1), and a logistic-regression classifier on two
//! statistics of that region decides whether the tip is in it (player 2),
//! which is the binary feedback the insertion's control law switches on
//! ("if the catheter is not found for more than n consequent frames ... the
//! robotic arm stops moving on and goes back to the most recent safe
//! position").
//!
//! No skill is registered from here yet: the module holds the pure image
//! functions and the shipped model.

pub mod detection;
