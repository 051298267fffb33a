//! The compliant controller (seed 002 eq. 7) and the set-point skills
//! against the simulated KUKA arm and femoral leg.

use std::any::Any;
use std::path::Path;

use sonotree_drivers::GroundTruth;
use sonotree_drivers::sim::{SimWorld, presets};
use sonotree_engine::limits::SiteLimits;
use sonotree_engine::run::{Outcome, Runner, SimClock};
use sonotree_engine::value::Value;
use sonotree_engine::{Procedure, load_str};
use sonotree_skills::{Rig, registry};

fn procedure(yaml: &str) -> Procedure<Rig> {
    let site = SiteLimits::parse("site.yaml", "site: t\nlimits:\n  max_force: 10 N\n  max_speed: 20 mm/s\n").unwrap();
    load_str(Path::new("control.yaml"), yaml, &registry(), &site, &[]).unwrap_or_else(|d| panic!("{d}"))
}

fn truth(rig: &Rig) -> &dyn GroundTruth {
    let any: &dyn Any = rig.drivers.as_ref();
    any.downcast_ref::<SimWorld>().expect("a simulated rig")
}

#[test]
fn couple_holds_the_contact_force_and_advance_moves_along_the_leg() {
    let yaml = r#"
procedure: couple_and_advance
requires: [arm, force]
guards:
  - force_below: { max: 9 N }
tree:
  parallel:
    success: 1
    children:
      - couple: { force: 5 N }
      - sequence:
          - wait: 3 s
          - repeat: { times: 20, do: { advance: { step: 1 mm, speed: 5 mm/s } } }
"#;
    let world = SimWorld::new(presets::femoral_leg(1)).expect("world");
    let mut rig = Rig::new(Box::new(world));
    let period = 0.004;
    let mut r = Runner::new(procedure(yaml), period);
    let y0 = truth(&rig).t_base_probe_true().translation.vector;
    let (mut measured, mut true_n) = (vec![], vec![]);
    let outcome = loop {
        if let Some(o) = r.step(&mut rig, &mut SimClock) {
            break o;
        }
        rig.drivers.step(period);
        if r.now() > 2.0 {
            let bb = &r.procedure.tree.bb;
            if let Some(Value::Quantity(q)) = bb.slot("contact_force").and_then(|s| bb.get(s)) {
                measured.push(q.si);
            }
            true_n.push(truth(&rig).normal_force_true());
        }
        assert!(r.now() < 20.0, "the scan should end");
    };
    assert_eq!(outcome, Outcome::Success, "{:?}", r.events);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let m = mean(&measured);
    assert!((m - 5.0).abs() < 0.3, "measured contact force {m:.2} N regulated to 5 N");
    let t = mean(&true_n);
    assert!((2.5..7.5).contains(&t), "true normal force {t:.2} N (the estimate has a bias)");
    let moved = truth(&rig).t_base_probe_true().translation.vector - y0;
    let bb = &r.procedure.tree.bb;
    let scanned = bb.slot("scanned").and_then(|s| bb.get(s)).and_then(Value::as_quantity).expect("scanned").si;
    assert!((scanned - 0.020).abs() < 5e-4, "scanned {scanned}");
    assert!(moved.norm() > 0.018, "the probe moved {:.1} mm", moved.norm() * 1e3);
}
