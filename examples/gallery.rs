//! The simulator's gallery (issue 10): B-mode and colour Doppler frames of
//! the shipped scenarios, written half size to docs/gallery/*.png.
//!
//! `cargo run --release --example gallery [OUT_DIR]` (default docs/gallery).
//! Every scene is a scenario file under scenarios/ with the probe pressed to
//! a force and held; the frames are what a driver would deliver.

use std::error::Error;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use sonotree::frames::write_png;
use sonotree_drivers::sim::presets::probe_down;
use sonotree_drivers::sim::{SimWorld, load_scenario};
use sonotree_drivers::{Drivers, GroundTruth};
use sonotree_engine::value::Image;

/// Press the probe along its beam, tilted by `tilt_deg` about its elevation
/// axis, until the true contact force reaches `force_n`.
fn press(world: &mut SimWorld, force_n: f64, tilt_deg: f64) -> Result<(), Box<dyn Error>> {
    let start = world.t_base_probe_true();
    let tilt = UnitQuaternion::from_axis_angle(&(start.rotation * Vector3::y_axis()), tilt_deg.to_radians());
    for step in 0..80 {
        let depth = 0.004 + 0.0003 * step as f64;
        let target = Isometry3::from_parts(
            (start.translation.vector + start.rotation * Vector3::z() * depth).into(),
            tilt * start.rotation,
        );
        world.arm().ok_or("no arm")?.move_to_pose(target)?;
        world.step(0.3);
        if world.normal_force_true() >= force_n {
            break;
        }
    }
    Ok(())
}

/// A world from a scenario file, the probe moved to `y_m` over the target
/// vessel when given.
fn scene(file: &str, at_y_m: Option<f64>) -> Result<SimWorld, Box<dyn Error>> {
    let mut spec = load_scenario(Path::new(file)).map_err(|d| d.to_string())?;
    if let Some(y) = at_y_m {
        let artery = &spec.phantom.vessels[0].points_m;
        let x = artery.windows(2).find(|w| (w[0][1] - y) * (w[1][1] - y) <= 0.0).map_or(0.0, |w| {
            let f = (y - w[0][1]) / (w[1][1] - w[0][1]);
            w[0][0] + (w[1][0] - w[0][0]) * f
        });
        spec.arm.start_probe_in_phantom = probe_down(x, y, 0.005);
    }
    Ok(SimWorld::new(spec)?)
}

/// Half size by 2x2 averaging (keeps the gallery small).
fn half(image: &Image) -> Option<Image> {
    let (w, h, c) = (image.width as usize / 2, image.height as usize / 2, image.channels as usize);
    let src = |x: usize, y: usize, k: usize| image.data[(y * image.width as usize + x) * c + k] as u32;
    let mut out = Vec::with_capacity(w * h * c);
    for y in 0..h {
        for x in 0..w {
            for k in 0..c {
                let s = src(2 * x, 2 * y, k)
                    + src(2 * x + 1, 2 * y, k)
                    + src(2 * x, 2 * y + 1, k)
                    + src(2 * x + 1, 2 * y + 1, k);
                out.push((s / 4) as u8);
            }
        }
    }
    let spacing = [image.spacing_m[0] * 2.0, image.spacing_m[1] * 2.0];
    Image::new(w as u32, h as u32, image.channels, spacing, Arc::from(out))
}

fn save(image: &Image, out: &Path, name: &str) -> Result<(), Box<dyn Error>> {
    let small = half(image).ok_or("frame too small")?;
    let path = out.join(format!("{name}.png"));
    write_png(&small, &path)?;
    println!("{}", path.display());
    Ok(())
}

/// The B-mode frame now.
fn bmode(world: &mut SimWorld) -> Result<Image, Box<dyn Error>> {
    Ok((*world.probe().ok_or("no probe")?.latest_bmode()?.image).clone())
}

/// The colour frame with the most colour over the next heartbeat (systole).
fn systolic_doppler(world: &mut SimWorld) -> Result<Image, Box<dyn Error>> {
    let mut best: Option<(usize, Image)> = None;
    for _ in 0..12 {
        world.step(0.1);
        let f = world.probe().ok_or("no probe")?.latest_doppler()?;
        let red = f.image.data.chunks(3).filter(|p| (p[0] == 0) != (p[2] == 0)).count();
        if best.as_ref().is_none_or(|(r, _)| red > *r) {
            best = Some((red, (*f.image).clone()));
        }
    }
    best.map(|b| b.1).ok_or_else(|| "no colour frame".into())
}

fn main() -> Result<(), Box<dyn Error>> {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "docs/gallery".into()));
    std::fs::create_dir_all(&out)?;

    let mut leg = scene("scenarios/femoral_volunteer_1.yaml", None)?;
    press(&mut leg, 5.0, 0.0)?;
    save(&bmode(&mut leg)?, &out, "femoral_normal_bmode")?;
    save(&systolic_doppler(&mut leg)?, &out, "femoral_normal_doppler")?;

    let mut light = scene("scenarios/femoral_volunteer_1.yaml", None)?;
    press(&mut light, 0.4, 0.0)?;
    save(&bmode(&mut light)?, &out, "femoral_vein_open")?;
    // The same place at 5 N is femoral_normal_bmode: the vein shut.

    // 65 % stenosis 120 mm down the artery (y = 110 - 120 mm).
    let mut sten = scene("scenarios/study/stenosis_65.yaml", Some(-0.010))?;
    press(&mut sten, 5.0, 0.0)?;
    save(&bmode(&mut sten)?, &out, "femoral_stenosis_bmode")?;
    save(&systolic_doppler(&mut sten)?, &out, "femoral_stenosis_doppler")?;

    let mut tilted = scene("scenarios/femoral_volunteer_1.yaml", None)?;
    press(&mut tilted, 1.0, 9.0)?;
    save(&bmode(&mut tilted)?, &out, "femoral_tilted_shadow")?;

    let mut liver = scene("scenarios/liver_transcostal.yaml", None)?;
    press(&mut liver, 3.0, 0.0)?;
    save(&bmode(&mut liver)?, &out, "liver_ribs")?;

    let mut phantom = scene("scenarios/hepatic_branched.yaml", None)?;
    press(&mut phantom, 1.5, 0.0)?;
    save(&bmode(&mut phantom)?, &out, "hepatic_branch")?;
    let mut decoupled = scene("scenarios/hepatic_branched.yaml", None)?;
    press(&mut decoupled, 0.5, 8.0)?;
    save(&bmode(&mut decoupled)?, &out, "hepatic_half_coupled")?;
    Ok(())
}
