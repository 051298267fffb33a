//! Simulator speed: B-mode and Doppler synthesis of a 512 x 512 frame on one
//! core (the plane maps they share timed apart), and a simulated 20 cm femoral
//! scan (probe in contact, moved 200 mm along the artery at 5 mm/s by
//! `servo_twist` every 4 ms world period, both frame streams read at their
//! rates) reported as simulated time over wall time.
//!
//! Reproduce: CARGO_TARGET_DIR=/tmp/target-drivers cargo bench -p sonotree-drivers --bench sim
//! (quick look: append `-- --quick`; the scan alone runs once after the frame groups).

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group};
use nalgebra::{Isometry3, Vector3};
use sonotree_drivers::sim::bmode::Synth;
use sonotree_drivers::sim::contact::coupled_columns;
use sonotree_drivers::sim::imaging::{FrameState, PlaneMaps};
use sonotree_drivers::sim::phantom::Phantom;
use sonotree_drivers::sim::rng::SimRng;
use sonotree_drivers::sim::{ProbeSpec, ScenarioSpec, SimWorld, presets};
use sonotree_drivers::{Drivers, GroundTruth, Twist};

/// The femoral world with the probe pressed 4 mm into the thigh.
fn pressed(spec: ScenarioSpec) -> SimWorld {
    let mut world = SimWorld::new(spec).expect("the femoral preset builds");
    let start = world.t_base_probe_true();
    let target = Isometry3::from_parts(
        (start.translation.vector + start.rotation * Vector3::z() * 0.009).into(),
        start.rotation,
    );
    world.arm().expect("arm").move_to_pose(target).expect("reachable");
    world.step(1.0);
    world
}

fn frames(c: &mut Criterion) {
    let mut spec = presets::femoral_leg(1);
    spec.probe = ProbeSpec::sized(0.038, 0.05, 512, 512);
    let world = pressed(spec.clone());
    let t_phantom_probe = world.t_base_phantom().inverse() * world.t_base_probe_true();
    let phantom = Phantom::new(&spec.phantom).expect("phantom");
    let mut coupled = Vec::new();
    coupled_columns(&phantom, &t_phantom_probe, &spec.probe, spec.contact.coupling_gap_m, &mut coupled);
    let share = coupled.iter().filter(|c| **c).count() as f64 / coupled.len() as f64;
    println!("512x512 frame: {:.0} % of the columns coupled", share * 100.0);
    // The frame state of a probe pressed with 5 N, at systole.
    let state = FrameState {
        t_s: 0.12,
        normal_force_n: 5.0,
        coupling_gap_m: spec.contact.coupling_gap_m,
        velocity_probe: Vector3::new(0.0, 0.005, 0.0),
        catheter: None,
    };
    let mut maps = PlaneMaps::default();
    maps.update(&phantom, &spec.probe, &t_phantom_probe, &state);
    let mut synth = Synth::new(1);
    let mut rng = SimRng::new(2);
    let mut out = Vec::new();
    let mut g = c.benchmark_group("frame_512x512");
    g.bench_function("plane_maps", |b| {
        b.iter(|| maps.update(&phantom, &spec.probe, black_box(&t_phantom_probe), &state));
    });
    g.bench_function("bmode", |b| {
        b.iter(|| synth.bmode(&maps, &phantom, &spec.probe, &mut rng, &mut out));
    });
    maps.ensure_doppler_vessels(&phantom, &spec.probe);
    g.bench_function("doppler", |b| {
        b.iter(|| synth.doppler(&maps, &phantom, &spec.probe, &state, &mut rng, &mut out));
    });
    g.finish();
}

/// 200 mm along the artery at 5 mm/s in contact, frames read as they come.
fn femoral_scan() {
    let mut world = pressed(presets::femoral_leg(1));
    let coupled_at_start = world.coupled_fraction();
    let period = world.spec().period_s;
    let speed = 0.005;
    let sim_s = 0.2 / speed;
    let ticks = (sim_s / period).round() as usize;
    let mut axis = Vector3::zeros();
    if let Some(v) = world.vessels().first() {
        let (a, b) = (v.centerline_base[0], v.centerline_base[v.centerline_base.len() - 1]);
        axis = (b - a).normalize();
    }
    let (mut bmodes, mut dopplers) = (0u64, 0u64);
    let (mut last_b, mut last_d) = (0u64, 0u64);
    let y0 = world.t_base_probe_true().translation.vector;
    let t = Instant::now();
    for _ in 0..ticks {
        let arm = world.arm().expect("arm");
        arm.servo_twist(Twist { linear: axis * speed, angular: Vector3::zeros() }).expect("twist accepted");
        world.step(period);
        let probe = world.probe().expect("probe");
        if let Ok(f) = probe.latest_bmode()
            && f.stamp.seq != last_b
        {
            last_b = f.stamp.seq;
            bmodes += 1;
            black_box(&f.image.data[0]);
        }
        if let Ok(f) = probe.latest_doppler()
            && f.stamp.seq != last_d
        {
            last_d = f.stamp.seq;
            dopplers += 1;
            black_box(&f.image.data[0]);
        }
    }
    let wall = t.elapsed().as_secs_f64();
    let moved = (world.t_base_probe_true().translation.vector - y0).norm();
    println!(
        "femoral_leg_1 20 cm scan: {sim_s:.0} s simulated in {wall:.2} s wall = {:.1}x real time \
         ({bmodes} B-mode + {dopplers} Doppler frames read, probe moved {:.0} mm, coupled {:.0} % at start, {:.0} % at end)",
        sim_s / wall,
        moved * 1e3,
        coupled_at_start * 100.0,
        world.coupled_fraction() * 100.0,
    );
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(Duration::from_secs(3));
    targets = frames
}

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    femoral_scan();
}
