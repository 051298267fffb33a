//! Write a B-mode and a Doppler frame of a preset scenario as PNG, with the
//! probe pressed `press_mm` into the tissue and optionally tilted, and print
//! synthesis times.
//!
//! cargo run --release -p sonotree-drivers --example sim_frames -- [PRESET] [OUT_DIR] [press_mm] [tilt_deg]

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use sonotree_drivers::sim::output::write_png;
use sonotree_drivers::sim::{SimWorld, presets};
use sonotree_drivers::{Drivers, GroundTruth};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("femoral_leg_1", String::as_str);
    let out = PathBuf::from(args.get(2).map_or("/tmp/sonotree-frames", String::as_str));
    let press_mm: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(4.0);
    let tilt_deg: f64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    std::fs::create_dir_all(&out)?;
    let spec =
        presets::by_name(name).ok_or_else(|| format!("unknown preset {name}; try one of {:?}", presets::NAMES))?;
    let t0 = Instant::now();
    let mut world = SimWorld::new(spec)?;
    println!("built {name} in {:.1} ms", t0.elapsed().as_secs_f64() * 1e3);

    // Press the probe into the tissue (start is 5 mm above the surface), tilted
    // about the elevation axis if asked.
    let start = world.t_base_probe_true();
    let down = start.rotation * Vector3::z() * ((5.0 + press_mm) * 1e-3);
    let tilt = UnitQuaternion::from_axis_angle(&(start.rotation * Vector3::y_axis()), tilt_deg.to_radians());
    let target = Isometry3::from_parts((start.translation.vector + down).into(), tilt * start.rotation);
    world.arm().ok_or("no arm")?.move_to_pose(target)?;
    let t1 = Instant::now();
    world.step(1.0);
    let wall = t1.elapsed().as_secs_f64();
    println!("1.0 s simulated in {:.1} ms wall ({:.1}x real time)", wall * 1e3, 1.0 / wall);
    println!("true normal force {:.2} N, coupled {:.0} %", world.normal_force_true(), world.coupled_fraction() * 100.0);
    if let Some(f) = world.force() {
        println!("measured force {:?}", f.wrench().map(|w| w.wrench_base.force));
    }
    for s in world.vessel_sections() {
        println!(
            "vessel {} at px ({:.1}, {:.1}) r = {:.2} mm in image {}",
            s.vessel,
            s.center_px[0],
            s.center_px[1],
            s.radius_m * 1e3,
            s.in_image
        );
    }
    let probe = world.probe().ok_or("no probe")?;
    let b = probe.latest_bmode()?;
    write_png(&b.image, &out.join(format!("{name}_bmode.png")))?;
    println!("bmode seq {} t {:.3} {}x{}", b.stamp.seq, b.stamp.t_s, b.image.width, b.image.height);
    if let Ok(d) = probe.latest_doppler() {
        write_png(&d.image, &out.join(format!("{name}_doppler.png")))?;
        println!("doppler seq {} t {:.3}", d.stamp.seq, d.stamp.t_s);
    }
    Ok(())
}
