//! The catheter-lost rule of seed 000 as the procedure language states it:
//! `catheter_visible: { lost_for_at_most: n frames }` under a guard trips on
//! the (n+1)-th judged frame in a row without the tip, not before, whatever
//! ticks pass between frames; a frame with the tip starts the count again.

use std::path::Path;

use sonotree_engine::event::EventKind;
use sonotree_engine::limits::SiteLimits;
use sonotree_engine::run::{Runner, SimClock};
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Procedure, load_str};
use sonotree_skills::{NoDevices, Rig, registry};

const GUARDED: &str = r#"
procedure: lost_frames
tree:
  sequence:
    - set: { key: catheter_seen, value: true }
    - set: { key: catheter_frame, value: 0 frames }
    - guard:
        name: catheter lost
        while: { catheter_visible: { lost_for_at_most: 5 frames } }
        do: { wait: 60 s }
"#;

fn procedure() -> Procedure<Rig> {
    let site = SiteLimits::parse("site.yaml", "site: t\nlimits:\n  max_force: 10 N\n  max_speed: 20 mm/s\n").unwrap();
    load_str(Path::new("lost_frames.yaml"), GUARDED, &registry(), &site, &[]).unwrap_or_else(|d| panic!("{d}"))
}

/// Feed verdicts, one every `ticks_per_frame` ticks (`seen[k]` for frame k+1);
/// the frame on which the guard tripped, if it did.
fn trips_at(seen: &[bool], ticks_per_frame: u64) -> Option<u64> {
    let mut rig = NoDevices::rig();
    let mut r = Runner::new(procedure(), 0.001);
    let mut frame = 0u64;
    for tick in 0..(seen.len() as u64 + 4) * ticks_per_frame + 5 {
        if tick > 2 && tick % ticks_per_frame == 0 && (frame as usize) < seen.len() {
            frame += 1;
            let bb = &mut r.procedure.tree.bb;
            let (fs, ss) = (bb.slot("catheter_frame").unwrap(), bb.slot("catheter_seen").unwrap());
            bb.set(fs, Value::Quantity(Quantity::new(frame as f64, Dim::FRAMES))).unwrap();
            bb.set(ss, Value::Bool(seen[frame as usize - 1])).unwrap();
        }
        r.step(&mut rig, &mut SimClock);
        if r.events
            .iter()
            .any(|e| matches!(&e.kind, EventKind::GuardViolation { guard, .. } if guard == "catheter lost"))
        {
            return Some(frame);
        }
    }
    None
}

/// hazard: H-CATH-01
#[test]
fn the_guard_trips_on_the_sixth_lost_frame_in_a_row_and_not_before() {
    // Five lost frames are tolerated, at any frame rate.
    for ticks in [1, 3, 40] {
        assert_eq!(trips_at(&[false; 5], ticks), None, "{ticks} ticks per frame");
        assert_eq!(trips_at(&[false; 6], ticks), Some(6), "{ticks} ticks per frame");
    }
    // A frame with the tip starts the count again.
    let mut seen = vec![false; 5];
    seen.push(true);
    seen.extend([false; 5]);
    assert_eq!(trips_at(&seen, 4), None);
    seen.push(false);
    assert_eq!(trips_at(&seen, 4), Some(12));
}
