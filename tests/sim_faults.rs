//! Procedures replayed against the simulator with scheduled faults: each
//! fault kind produces the guard event it should.

use std::path::Path;

use sonotree_drivers::sim::scenario::{Device, FaultKind, FaultSpec};
use sonotree_drivers::sim::{SimWorld, presets};
use sonotree_engine::event::EventKind;
use sonotree_engine::limits::SiteLimits;
use sonotree_engine::run::{Outcome, Runner, SimClock};
use sonotree_engine::{Procedure, load_str};
use sonotree_skills::{Rig, registry};

const WATCH: &str = r#"
procedure: fault_watch
requires: [arm, probe, force]
guards:
  - force_below: { max: 12 N }
    name: force limit
    on_violation: { retract: { distance: 10 mm } }
  - frames_fresh: { max_gap: 200 ms }
    name: fresh frames
    on_violation: hold
  - drivers_alive: {}
    name: drivers alive
    on_violation: hold
tree:
  sequence:
    - approach: { force: 3 N, speed: 4 mm/s }
    - guard:
        while: { in_contact: { min: 0.5 N } }
        do: { wait: 4 s }
        on_violation: { retract: { distance: 10 mm } }
"#;

fn procedure() -> Procedure<Rig> {
    let site = SiteLimits::parse("site.yaml", "site: t\nlimits:\n  max_force: 15 N\n  max_speed: 20 mm/s\n").unwrap();
    load_str(Path::new("fault_watch.yaml"), WATCH, &registry(), &site, &[]).unwrap_or_else(|d| panic!("{d}"))
}

/// Run the watch procedure with `faults` at the given times after contact.
fn run(faults: Vec<FaultSpec>) -> (Outcome, Vec<(String, u64)>, Runner<Rig>) {
    let mut spec = presets::femoral_leg(1);
    spec.faults = faults;
    let world = SimWorld::new(spec).expect("world");
    let mut rig = Rig::new(Box::new(world));
    let period = 0.004;
    let mut r = Runner::new(procedure(), period);
    // Tick k sees the world at k periods: tick, then advance the world.
    let outcome = loop {
        if let Some(o) = r.step(&mut rig, &mut SimClock) {
            break o;
        }
        rig.drivers.step(period);
        assert!(r.now() < 30.0, "the run should end");
    };
    let guards = r
        .events
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::GuardViolation { guard, .. } => Some((guard.clone(), e.tick)),
            _ => None,
        })
        .collect();
    (outcome, guards, r)
}

const AFTER_CONTACT_S: f64 = 3.0;

#[test]
fn without_faults_the_procedure_succeeds_with_no_guard_event() {
    let (o, guards, r) = run(vec![]);
    assert_eq!(o, Outcome::Success, "{:?}", r.events);
    assert!(guards.is_empty(), "{guards:?}");
}

/// hazard: H-FORCE-01
#[test]
fn a_force_spike_fires_the_force_guard() {
    let (o, guards, r) =
        run(vec![FaultSpec { at_s: AFTER_CONTACT_S, kind: FaultKind::ForceSpike { force_n: 20.0, duration_s: 0.2 } }]);
    assert_eq!(o, Outcome::Aborted { guard: "force limit".into() });
    assert_eq!(guards.len(), 1, "{guards:?}");
    let t = guards[0].1 as f64 * r.period;
    assert!((AFTER_CONTACT_S..AFTER_CONTACT_S + 0.02).contains(&t), "fired at {t} s");
}

/// hazard: H-STALE-01
#[test]
fn dropped_frames_fire_the_fresh_frames_guard() {
    let (o, guards, r) = run(vec![FaultSpec { at_s: AFTER_CONTACT_S, kind: FaultKind::DropFrames { periods: 20 } }]);
    assert_eq!(o, Outcome::Aborted { guard: "fresh frames".into() }, "{guards:?}");
    let t = guards[0].1 as f64 * r.period;
    // 200 ms without a new frame, after the last frame before the drop
    assert!((AFTER_CONTACT_S + 0.15..AFTER_CONTACT_S + 0.3).contains(&t), "fired at {t} s");
}

/// hazard: H-CONTACT-01
#[test]
fn a_lifted_probe_fires_the_contact_guard() {
    let (o, guards, _) = run(vec![FaultSpec {
        at_s: AFTER_CONTACT_S,
        kind: FaultKind::ProbeLifted { height_m: 0.01, duration_s: 1.0 },
    }]);
    assert_eq!(o, Outcome::Failure, "the tree's contact guard fails the procedure");
    assert!(guards.iter().any(|(g, _)| g.ends_with("/guard")), "{guards:?}");
}

/// hazard: H-DRIVER-01
#[test]
fn a_nan_force_reading_fires_the_force_guard() {
    let (o, guards, r) = run(vec![FaultSpec {
        at_s: AFTER_CONTACT_S,
        kind: FaultKind::NanReading { device: Device::Force, duration_s: 0.1 },
    }]);
    assert_eq!(o, Outcome::Aborted { guard: "force limit".into() });
    let ev = r.guard_events().next().expect("event");
    match &ev.kind {
        EventKind::GuardViolation { measured, .. } => assert_eq!(measured.as_deref(), Some("NaN N")),
        k => panic!("{k:?}"),
    }
    assert_eq!(guards.len(), 1);
}

/// hazard: H-DRIVER-01
#[test]
fn a_silent_arm_fires_the_liveness_guard() {
    let (o, guards, r) = run(vec![FaultSpec {
        at_s: AFTER_CONTACT_S,
        kind: FaultKind::Silent { device: Device::Arm, duration_s: f64::INFINITY },
    }]);
    assert!(matches!(o, Outcome::Aborted { .. }), "{o:?}");
    assert_eq!(guards.first().map(|(g, _)| g.as_str()), Some("drivers alive"), "{guards:?}");
    assert!(
        r.events.iter().any(|e| matches!(&e.kind, EventKind::Log { text } if text.contains("no new data"))),
        "{:?}",
        r.events
    );
}
