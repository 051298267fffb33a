//! Frame synthesis times on one core: B-mode and Doppler at 512 x 512 and at
//! the seed-002 geometry (388 x 510), and the whole world at its default rates
//! versus real time.
//!
//! cargo run --release -p sonotree-drivers --example synth_timing

use std::time::Instant;

use nalgebra::{Isometry3, Vector3};
use sonotree_drivers::sim::{ProbeSpec, SimWorld, presets};
use sonotree_drivers::{Drivers, GroundTruth};

fn pressed(mut spec: sonotree_drivers::sim::ScenarioSpec) -> Result<SimWorld, Box<dyn std::error::Error>> {
    spec.period_s = 0.04;
    let mut world = SimWorld::new(spec)?;
    let start = world.t_base_probe_true();
    let target = Isometry3::from_parts(
        (start.translation.vector + start.rotation * Vector3::z() * 0.009).into(),
        start.rotation,
    );
    world.arm().ok_or("no arm")?.move_to_pose(target)?;
    world.step(0.4);
    Ok(world)
}

fn time_frames(label: &str, probe: ProbeSpec) -> Result<(), Box<dyn std::error::Error>> {
    let n = 100;
    for (kind, doppler) in [("B-mode", false), ("Doppler", true)] {
        let mut spec = presets::femoral_leg(1);
        spec.probe = probe;
        // One frame of the kind measured per 40 ms world step.
        if doppler {
            spec.probe.bmode_rate_hz = 1e-3;
            spec.probe.doppler_rate_hz = 25.0;
        } else {
            spec.probe.doppler_rate_hz = 0.0;
        }
        let mut world = pressed(spec)?;
        let t = Instant::now();
        for _ in 0..n {
            world.step(0.04);
            // Frames are synthesised when read.
            let probe = world.probe().ok_or("no probe")?;
            let frame = if doppler { probe.latest_doppler()? } else { probe.latest_bmode()? };
            std::hint::black_box(&frame.image.data[0]);
        }
        let ms = t.elapsed().as_secs_f64() * 1e3 / n as f64;
        println!("{label:>10} {kind:<8}: {ms:6.2} ms per frame ({:.0} frames/s)", 1e3 / ms);
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    time_frames("512x512", ProbeSpec::sized(0.038, 0.05, 512, 512))?;
    time_frames("388x510", ProbeSpec::default())?;
    let mut world = SimWorld::new(presets::femoral_leg(1))?;
    let start = world.t_base_probe_true();
    let target = Isometry3::from_parts(
        (start.translation.vector + start.rotation * Vector3::z() * 0.009).into(),
        start.rotation,
    );
    world.arm().ok_or("no arm")?.move_to_pose(target)?;
    let t = Instant::now();
    // Step by world periods and read every new frame, as a scanning skill would.
    for _ in 0..2500 {
        world.step(0.004);
        let probe = world.probe().ok_or("no probe")?;
        std::hint::black_box(probe.latest_bmode()?.stamp.seq);
        std::hint::black_box(probe.latest_doppler()?.stamp.seq);
    }
    let wall = t.elapsed().as_secs_f64();
    println!(
        "femoral_leg_1 at default rates (250 Hz world, 25 Hz B-mode, 10 Hz Doppler), probe in contact, every frame read: 10 s simulated in {:.2} s wall = {:.1}x real time",
        wall,
        10.0 / wall
    );
    Ok(())
}
