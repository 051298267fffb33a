//! Behaviour tests of the simulated world through the driver traits.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use super::presets;
use super::scenario::{Device, FaultKind, FaultSpec, ScenarioSpec};
use super::{SimError, SimWorld};
use crate::{DriverError, Drivers, GroundTruth, Twist};

/// Build the world and press the probe `press_m` past the surface (the
/// presets start 5 mm above it), tilted by `tilt_deg` about its elevation axis.
fn pressed(spec: ScenarioSpec, press_m: f64, tilt_deg: f64) -> SimWorld {
    let mut w = SimWorld::new(spec).expect("preset builds");
    let start = w.t_base_probe_true();
    let down = start.rotation * Vector3::z() * (0.005 + press_m);
    let tilt = UnitQuaternion::from_axis_angle(&(start.rotation * Vector3::y_axis()), tilt_deg.to_radians());
    let target = Isometry3::from_parts((start.translation.vector + down).into(), tilt * start.rotation);
    w.arm().expect("arm").move_to_pose(target).expect("target reachable");
    w.step(0.5);
    w
}

/// The same world with tiny images, for tests that do not look at them.
fn small(mut spec: ScenarioSpec) -> ScenarioSpec {
    spec.probe = super::scenario::ProbeSpec::sized(spec.probe.width_m, spec.probe.depth_m, 32, 32);
    spec
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
}

#[test]
fn every_preset_builds_with_the_probe_above_the_surface() {
    for name in presets::NAMES {
        let spec = presets::by_name(name).expect("listed preset exists");
        let w = SimWorld::new(spec).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(w.normal_force_true(), 0.0, "{name} starts out of contact");
        assert!(!w.vessels().is_empty() || !w.inclusions().is_empty(), "{name} has anatomy");
    }
    assert!(presets::by_name("femoral_leg_8").is_none());
}

#[test]
fn same_seed_gives_identical_frames_and_readings_other_seed_differs() {
    let run = |seed: u64| {
        let mut spec = presets::femoral_leg(2);
        spec.seed = seed;
        let mut w = pressed(spec, 0.004, 0.0);
        let b = w.probe().unwrap().latest_bmode().unwrap();
        let d = w.probe().unwrap().latest_doppler().unwrap();
        let f = w.force().unwrap().wrench().unwrap();
        let i = w.imu().unwrap().reading().unwrap();
        let q = w.arm().unwrap().joint_positions().unwrap();
        (fnv(&b.image.data), fnv(&d.image.data), b.stamp, f.wrench_base, i.gravity_probe, q.q)
    };
    let a = run(5);
    let b = run(5);
    assert_eq!(a.0, b.0, "B-mode hash");
    assert_eq!(a.1, b.1, "Doppler hash");
    assert_eq!(a.2, b.2);
    assert_eq!(a.3.force.map(f64::to_bits), b.3.force.map(f64::to_bits), "bit-identical force");
    assert_eq!(a.4.map(f64::to_bits), b.4.map(f64::to_bits));
    assert_eq!(a.5, b.5);
    let c = run(6);
    assert_ne!(a.0, c.0, "another seed changes the speckle");
    assert_ne!(a.3.force, c.3.force, "and the noise");
}

/// The frames are rendered in bands on rayon's threads: the bytes must not
/// depend on how many there are, nor on which stream asks for a grey first
/// (a colour frame's background is the B-mode frame of its instant, cached).
#[test]
fn frames_are_the_same_on_any_number_of_threads_and_in_any_read_order() {
    #[derive(Clone, Copy, PartialEq)]
    enum Reads {
        BmodeFirst,
        DopplerFirst,
        DopplerOnly,
    }
    let frames = |threads: usize, reads: Reads| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
        pool.install(|| {
            let mut w = pressed(presets::femoral_leg(3), 0.004, 0.0);
            let (mut bmode, mut colour) = (Vec::new(), Vec::new());
            for _ in 0..12 {
                w.step(0.02);
                let p = w.probe().unwrap();
                let read_bmode = |p: &mut dyn crate::Probe| {
                    let b = p.latest_bmode().unwrap();
                    (b.stamp.seq, fnv(&b.image.data))
                };
                if reads == Reads::BmodeFirst {
                    bmode.push(read_bmode(&mut *p));
                }
                let d = p.latest_doppler().unwrap();
                colour.push((d.stamp.seq, fnv(&d.image.data)));
                if reads == Reads::DopplerFirst {
                    bmode.push(read_bmode(&mut *p));
                }
            }
            (bmode, colour)
        })
    };
    let one = frames(1, Reads::BmodeFirst);
    assert!(one.0.windows(2).any(|b| b[0] != b[1]), "new B-mode frames came");
    assert_eq!(frames(2, Reads::BmodeFirst), one, "two threads");
    assert_eq!(frames(3, Reads::BmodeFirst), one, "three threads");
    assert_eq!(frames(2, Reads::DopplerFirst), one, "colour frames read first");
    assert_eq!(frames(2, Reads::DopplerOnly).1, one.1, "colour frames alone");
}

/// The pixel loops compiled for AVX2 render the very bytes of the
/// portable ones: B-mode and colour, vessels deformed under the probe.
#[test]
fn frames_are_the_same_with_the_avx2_and_the_portable_pixel_loops() {
    use super::isa::Isa;
    if !Isa::detect().avx2() {
        eprintln!("this CPU has no AVX2: only the portable loops run here, nothing to compare");
        return;
    }
    // A leg (vessels, fascia, muscle, femur), a liver with ribs and
    // branched vessels, and one with a tumour (an inclusion).
    let frames = |spec: fn() -> ScenarioSpec, isa: Isa| {
        let mut w = pressed(spec(), 0.004, 3.0);
        w.set_render_isa(isa);
        (0..6)
            .map(|_| {
                w.step(0.04);
                let p = w.probe().unwrap();
                // The liver's probe has no colour mode.
                (fnv(&p.latest_bmode().unwrap().image.data), p.latest_doppler().ok().map(|d| fnv(&d.image.data)))
            })
            .collect::<Vec<_>>()
    };
    for spec in [|| presets::femoral_leg(3), presets::hepatic_branched, presets::liver_tumor] {
        let portable = frames(spec, Isa::portable());
        assert!(portable.windows(2).all(|f| f[0] != f[1]), "new frames came");
        assert_eq!(frames(spec, Isa::detect()), portable);
    }
}

/// Each run homes its arms anew: the first three joints' zero errors are
/// drawn about `proximal_offset` from the seed with `homing_sd`, the same
/// for the same seed, other for another; without a spread, none is drawn.
#[test]
fn each_run_homes_its_arms_anew_drawing_their_zero_errors_from_its_seed() {
    let read = |seed: u64, sd: f64| {
        let mut spec = presets::liver_tumor_peak();
        spec.seed = seed;
        spec.arm.homing_sd = [sd, sd, sd * 0.01];
        spec.arm.grasp_sd = [0.0; 2];
        // The encoders read the start the scenario asks for; the probe
        // truly stands off it by what this homing left.
        SimWorld::new(spec).expect("preset builds").t_base_probe_true().translation.vector
    };
    let sd = 0.5f64.to_radians();
    assert_eq!(read(7, sd), read(7, sd), "the same seed homes the same");
    // 0.5 deg about the remote centre, some 120 mm above the face: about a millimetre.
    let moved = (read(7, sd) - read(8, sd)).norm();
    assert!((0.05e-3..6e-3).contains(&moved), "another seed, another homing: {moved} m");
    assert_eq!(read(7, 0.0), read(8, 0.0), "no spread, no draw");
    let mut negative = presets::liver_tumor_peak();
    negative.arm.homing_sd[0] = -1e-3;
    assert!(SimWorld::new(negative).is_err(), "a negative spread is refused");
}

/// Each run picks its devices up anew: the probe truly sits off its nominal
/// mounting by a seat drawn from the seed with `grasp_sd`, which the driver
/// does not report; the same for the same seed, other for another.
#[test]
fn each_run_seats_its_pick_up_devices_anew_off_their_nominal_mounting() {
    let world = |seed: u64, sd: [f64; 2]| {
        let mut spec = presets::liver_tumor_peak();
        spec.seed = seed;
        spec.arm.grasp_sd = sd;
        SimWorld::new(spec).expect("preset builds")
    };
    let sd = [1e-3, 1f64.to_radians()];
    let seat = |seed: u64| {
        let mut w = world(seed, sd);
        let nominal = w.arm().expect("an arm").t_flange_probe();
        nominal.inverse() * w.sim_arm().t_flange_probe_true()
    };
    assert_eq!(seat(7), seat(7), "the same seed seats the same");
    let (a, b) = (seat(7), seat(8));
    let apart = (a.translation.vector - b.translation.vector).norm();
    assert!((0.05e-3..8e-3).contains(&apart), "another seed, another seat: {apart} m");
    assert!(a.rotation.angle() > 0.0 && a.rotation.angle() < 6f64.to_radians(), "{a}");
    let mut unseated = world(7, [0.0; 2]);
    let nominal = unseated.arm().expect("an arm").t_flange_probe();
    assert_eq!(nominal, unseated.sim_arm().t_flange_probe_true(), "no spread, no draw");
    let mut negative = presets::liver_tumor_peak();
    negative.arm.grasp_sd[1] = -1e-3;
    assert!(SimWorld::new(negative).is_err(), "a negative spread is refused");
}

/// A probe rendering on its own thread (real-time runs) shows the very
/// frames the inline renderer makes, only later: a read never waits, and
/// what it returns is the newest frame rendered so far.
#[test]
fn frames_rendered_on_their_own_thread_are_the_inline_frames() {
    let mut inline = pressed(presets::femoral_leg(3), 0.004, 0.0);
    let mut ahead = inline.clone();
    ahead.render_frames_on_thread().expect("a render thread");
    let mut compared = 0;
    for _ in 0..6 {
        inline.step(0.04);
        ahead.step(0.04);
        let want_b = inline.probe().unwrap().latest_bmode().unwrap();
        let want_d = inline.probe().unwrap().latest_doppler().unwrap();
        // Wait (in the test, not in the read) until the thread has caught up.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        let (b, d) = loop {
            let p = ahead.probe().unwrap();
            let (b, d) = (p.latest_bmode().ok(), p.latest_doppler().ok());
            let caught_up = b.as_ref().is_some_and(|b| b.stamp == want_b.stamp)
                && d.as_ref().is_some_and(|d| d.stamp == want_d.stamp);
            if caught_up || std::time::Instant::now() > deadline {
                break (b.expect("a B-mode frame"), d.expect("a colour frame"));
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        };
        assert_eq!(b.stamp, want_b.stamp);
        assert_eq!(fnv(&b.image.data), fnv(&want_b.image.data), "B-mode {}", b.stamp.seq);
        assert_eq!(d.stamp, want_d.stamp);
        assert_eq!(fnv(&d.image.data), fnv(&want_d.image.data), "colour {}", d.stamp.seq);
        compared += 1;
    }
    assert_eq!(compared, 6);
}

#[test]
fn a_vessel_appears_where_the_geometry_says() {
    let mut w = pressed(presets::femoral_leg(1), 0.004, 0.0);
    let frame = w.probe().unwrap().latest_bmode().unwrap();
    let img = &frame.image;
    let sections = w.vessel_sections();
    let artery = sections.iter().find(|s| s.vessel == 0 && s.in_image).expect("artery crosses the image");
    let r_px = artery.radius_m / img.spacing_m[0];
    let [cu, cv] = artery.center_px;
    let mut inside = (0.0, 0);
    let mut ring = (0.0, 0);
    for y in 0..img.height {
        for x in 0..img.width {
            let d = ((x as f64 - cu).powi(2) + (y as f64 - cv).powi(2)).sqrt() / r_px;
            let g = img.get(x, y, 0).unwrap() as f64;
            if d < 0.7 {
                inside = (inside.0 + g, inside.1 + 1);
            } else if (1.8..2.6).contains(&d) {
                ring = (ring.0 + g, ring.1 + 1);
            }
        }
    }
    let (mi, mr) = (inside.0 / inside.1 as f64, ring.0 / ring.1 as f64);
    assert!(inside.1 > 100, "the lumen covers pixels");
    assert!(mi < 15.0, "lumen is anechoic: mean grey {mi}");
    assert!(mr > 50.0, "tissue around it is echogenic: mean grey {mr}");
}

#[test]
fn tilting_off_the_surface_darkens_the_uncovered_columns() {
    let mut w = pressed(presets::tcar_carotid(), 0.002, 12.0);
    let frac = w.coupled_fraction();
    assert!(frac > 0.3 && frac < 0.95, "partly coupled: {frac}");
    let img = w.probe().unwrap().latest_bmode().unwrap().image;
    let col_mean =
        |x: u32| (100..img.height).map(|y| img.get(x, y, 0).unwrap() as f64).sum::<f64>() / (img.height - 100) as f64;
    let n = img.width;
    // One edge of the array lifts off; compare the outer tenth on each side.
    let left: f64 = (0..n / 10).map(col_mean).sum::<f64>() / (n / 10) as f64;
    let right: f64 = (n - n / 10..n).map(col_mean).sum::<f64>() / (n / 10) as f64;
    let (dark, bright) = if left < right { (left, right) } else { (right, left) };
    assert!(dark < 10.0, "uncoupled columns are shadowed: {dark}");
    assert!(bright > 30.0, "coupled columns show tissue: {bright}");
    // An untilted probe pressed in is fully coupled.
    let w = pressed(presets::tcar_carotid(), 0.002, 0.0);
    assert_eq!(w.coupled_fraction(), 1.0);
}

#[test]
fn penetration_gives_force_k_times_depth() {
    let spec = small(presets::tcar_carotid());
    let k = spec.contact.stiffness_n_per_m;
    for depth in [0.002, 0.004, 0.006] {
        let mut w = pressed(spec.clone(), depth, 0.0);
        let f = w.normal_force_true();
        assert!((f - k * depth).abs() < 0.03 * k * depth, "depth {depth}: {f} N vs {}", k * depth);
        // Force points out of the tissue, against the beam.
        let beam = w.t_base_probe_true().rotation * Vector3::z();
        assert!(w.contact_force_true().dot(&beam) < 0.0);
        // The joint-torque estimate sees it, with bias and noise (seed 002 scale).
        let m = w.force().unwrap().wrench().unwrap().wrench_base.force;
        assert!((m.norm() - f).abs() < 1.5, "measured {} vs true {f}", m.norm());
        let fsr = w.fsr().unwrap().force().unwrap().force_n;
        assert!((fsr - f).abs() < 0.3, "fsr {fsr} vs {f}");
    }
}

#[test]
fn probe_jacobian_matches_finite_differences_of_the_driver_pose() {
    for spec in [presets::femoral_leg(1), presets::hepatic_branched()] {
        let mut w = SimWorld::new(spec).unwrap();
        let arm = w.arm().unwrap();
        let q = arm.joint_positions().unwrap().q;
        let j = arm.probe_jacobian().unwrap();
        let chain = super::arm::SimArm::chain(w.sim_arm()).clone();
        let tfp = w.sim_arm().t_flange_probe_true();
        let h = 1e-6;
        for i in 0..q.len() {
            let (mut qp, mut qm) = (q.clone(), q.clone());
            qp[i] += h;
            qm[i] -= h;
            let dp = ((chain.fk(&qp) * tfp).translation.vector - (chain.fk(&qm) * tfp).translation.vector) / (2.0 * h);
            for k in 0..3 {
                assert!((dp[k] - j[(k, i)]).abs() < 1e-6);
            }
        }
    }
}

#[test]
fn commands_past_limits_fail_clearly() {
    let mut w = SimWorld::new(small(presets::femoral_leg(1))).unwrap();
    let arm = w.arm().unwrap();
    let n = arm.dof();
    let lim = arm.limits().clone();
    let mut fast = vec![0.0; n];
    fast[0] = lim.qd_max[0] * 1.5;
    assert!(matches!(arm.servo_joint_velocities(&fast), Err(DriverError::LimitViolation { joint: Some(0), .. })));
    assert!(matches!(arm.servo_joint_velocities(&[0.0; 2]), Err(DriverError::InvalidCommand { .. })));
    assert!(matches!(arm.servo_joint_velocities(&vec![f64::NAN; n]), Err(DriverError::InvalidCommand { .. })));
    let too_fast = Twist { linear: Vector3::x() * (lim.max_linear_speed * 2.0), angular: Vector3::zeros() };
    assert!(matches!(arm.servo_twist(too_fast), Err(DriverError::LimitViolation { .. })));
    // Out of reach.
    let far = Isometry3::translation(3.0, 0.0, 0.0);
    assert!(matches!(arm.move_to_pose(far), Err(DriverError::Unreachable { .. })));
    // Drive joint 7 into its limit: the arm stops there; pushing on fails.
    let mut qd = vec![0.0; n];
    qd[n - 1] = lim.qd_max[n - 1] * 0.9;
    let q_start = arm.joint_positions().unwrap().q[n - 1];
    let secs = (lim.q_max[n - 1] - q_start) / qd[n - 1] + 0.5;
    let mut t = 0.0;
    while t < secs && w.arm().unwrap().servo_joint_velocities(&qd).is_ok() {
        w.step(0.1);
        t += 0.1;
    }
    let arm = w.arm().unwrap();
    let q = arm.joint_positions().unwrap().q;
    assert!((q[n - 1] - lim.q_max[n - 1]).abs() < 1e-9, "stopped at the limit: {}", q[n - 1]);
    let e = arm.servo_joint_velocities(&qd).unwrap_err();
    assert!(matches!(e, DriverError::LimitViolation { joint: Some(j), .. } if j == n - 1), "{e}");
    assert!(e.to_string().contains("limit"), "{e}");
    // Backing off is allowed.
    qd[n - 1] = -qd[n - 1];
    assert!(arm.servo_joint_velocities(&qd).is_ok());
}

#[test]
fn twist_moves_the_probe_and_the_watchdog_holds() {
    let mut w = SimWorld::new(small(presets::femoral_leg(1))).unwrap();
    let p0 = w.arm().unwrap().t_base_probe().unwrap().translation.vector;
    let v = Vector3::new(0.0, 0.01, 0.0);
    for _ in 0..10 {
        w.arm().unwrap().servo_twist(Twist { linear: v, angular: Vector3::zeros() }).unwrap();
        w.step(0.1);
    }
    let p1 = w.arm().unwrap().t_base_probe().unwrap().translation.vector;
    assert!(((p1 - p0) - v).norm() < 5e-4, "moved {:?}", p1 - p0);
    // No renewal: after the 0.5 s timeout the arm holds.
    w.step(1.0);
    let p2 = w.arm().unwrap().t_base_probe().unwrap().translation.vector;
    w.step(1.0);
    let p3 = w.arm().unwrap().t_base_probe().unwrap().translation.vector;
    assert!((p3 - p2).norm() < 1e-9);
    assert!((p2 - p1).norm() < 0.006);
}

#[test]
fn psm_encoder_kinematics_err_by_millimetres_and_degrees_under_load() {
    let mut w = pressed(small(presets::hepatic_branched()), 0.003, 0.0);
    let truth = w.t_base_probe_true();
    let enc = w.arm().unwrap().t_base_probe().unwrap();
    let dp = (truth.translation.vector - enc.translation.vector).norm();
    let da = truth.rotation.angle_to(&enc.rotation).to_degrees();
    assert!(dp > 0.5e-3 && dp < 20e-3, "position error {:.2} mm", dp * 1e3);
    assert!(da > 0.5 && da < 15.0, "orientation error {da:.2} deg");
    // The serial arm has neither: encoders are the truth.
    let mut k = pressed(small(presets::tcar_carotid()), 0.003, 0.0);
    let (t, e) = (k.t_base_probe_true(), k.arm().unwrap().t_base_probe().unwrap());
    assert!((t.translation.vector - e.translation.vector).norm() < 1e-9);
    // The IMU sees the true orientation: gravity along the beam when pointing down.
    let g = w.imu().unwrap().reading().unwrap().gravity_probe;
    let g_true = truth.rotation.inverse() * (w.t_base_phantom().rotation * Vector3::new(0.0, 0.0, -9.81));
    assert!((g - g_true).norm() < 0.3, "imu {g:?} vs {g_true:?}");
    let g_enc = enc.rotation.inverse() * (w.t_base_phantom().rotation * Vector3::new(0.0, 0.0, -9.81));
    assert!((g_enc - g_true).norm() > 0.05, "encoders disagree with the IMU");
}

#[test]
fn doppler_colours_artery_red_and_vein_blue_and_pulses() {
    let mut w = pressed(presets::femoral_leg(1), 0.004, 0.0);
    let mut red_counts = Vec::new();
    let mut blue_total = 0;
    for _ in 0..10 {
        w.step(0.1);
        let d = w.probe().unwrap().latest_doppler().unwrap();
        let img = &d.image;
        assert_eq!(img.channels, 3);
        let (mut red, mut blue) = (0, 0);
        for p in img.data.chunks(3) {
            if p[0] > 100 && p[2] == 0 && p[1] < 60 {
                red += 1;
            }
            if p[2] > 100 && p[0] == 0 {
                blue += 1;
            }
        }
        red_counts.push(red);
        blue_total += blue;
    }
    let max = *red_counts.iter().max().unwrap();
    let min = *red_counts.iter().min().unwrap();
    assert!(max > 200, "systole colours the artery: {red_counts:?}");
    assert!(min < max / 2, "flow pulsates: {red_counts:?}");
    assert!(blue_total > 100, "vein is blue");
}

fn with_fault(kind: FaultKind) -> SimWorld {
    let mut spec = small(presets::tcar_carotid());
    spec.faults.push(FaultSpec { at_s: 1.0, kind });
    pressed(spec, 0.004, 0.0)
}

#[test]
fn force_spike_shows_in_the_wrench_and_fsr() {
    let mut w = with_fault(FaultKind::ForceSpike { force_n: 20.0, duration_s: 0.2 });
    let before = w.force().unwrap().wrench().unwrap().wrench_base.force.norm();
    w.step(0.6);
    let during = w.force().unwrap().wrench().unwrap().wrench_base.force.norm();
    let fsr = w.fsr().unwrap().force().unwrap().force_n;
    assert!(during > before + 15.0, "{before} -> {during}");
    assert!(fsr > 20.0);
    assert!(w.normal_force_true() < 5.0, "a sensor spike, not a real push");
    w.step(0.3);
    let after = w.force().unwrap().wrench().unwrap().wrench_base.force.norm();
    assert!((after - before).abs() < 2.0);
}

#[test]
fn dropped_frames_give_no_new_sequence_number_then_resume() {
    let mut w = with_fault(FaultKind::DropFrames { periods: 4 });
    w.step(0.5);
    let a = w.probe().unwrap().latest_bmode().unwrap();
    w.step(0.12);
    let b = w.probe().unwrap().latest_bmode().unwrap();
    assert_eq!(a.stamp.seq, b.stamp.seq, "no new frame while dropping");
    assert_eq!(a.stamp.t_s, b.stamp.t_s);
    w.step(0.1);
    let c = w.probe().unwrap().latest_bmode().unwrap();
    assert!(c.stamp.seq > b.stamp.seq && c.stamp.t_s > b.stamp.t_s);
}

#[test]
fn nan_readings_are_reported_as_non_finite() {
    for device in [Device::Force, Device::Fsr, Device::Imu, Device::Arm, Device::Probe, Device::Camera] {
        let all = [Device::Arm, Device::Probe, Device::Force, Device::Fsr, Device::Imu, Device::Camera];
        let mut w = with_fault(FaultKind::NanReading { device, duration_s: 0.5 }).with_devices(&all);
        w.step(0.6);
        let err = match device {
            Device::Force => w.force().unwrap().wrench().err(),
            Device::Fsr => w.fsr().unwrap().force().err(),
            Device::Imu => w.imu().unwrap().reading().err(),
            Device::Arm => w.arm().unwrap().joint_positions().err(),
            Device::Probe => w.probe().unwrap().latest_bmode().err(),
            Device::Camera => w.camera().unwrap().capture().err(),
            // The tool rig is not in the TCAR world: see the marking test below.
            Device::ToolArm | Device::ToolImu | Device::Esu | Device::Landmarks => unreachable!("not in the list"),
        };
        assert!(matches!(err, Some(DriverError::NonFinite { .. })), "{device:?}: {err:?}");
        w.step(0.5);
        assert!(w.fsr().unwrap().force().is_ok() && w.imu().unwrap().reading().is_ok(), "recovers");
    }
}

#[test]
fn a_silent_driver_errors_after_its_freshness_bound() {
    let mut w = with_fault(FaultKind::Silent { device: Device::Imu, duration_s: f64::INFINITY });
    w.step(0.51);
    let first = w.imu().unwrap().reading();
    // 5 periods of 4 ms: within 20 ms the last reading is still served.
    assert!(first.is_ok() || matches!(first, Err(DriverError::Silent { .. })));
    w.step(0.1);
    assert!(matches!(w.imu().unwrap().reading(), Err(DriverError::Silent { .. })));
    assert!(w.force().unwrap().wrench().is_ok(), "other devices unaffected");

    let mut w = with_fault(FaultKind::Silent { device: Device::Probe, duration_s: 1.0 });
    w.step(0.8);
    let e = w.probe().unwrap().latest_bmode().unwrap_err();
    assert!(matches!(e, DriverError::Silent { .. }), "{e}");
    assert!(e.to_string().contains("no new data"));

    let mut w = with_fault(FaultKind::Silent { device: Device::Arm, duration_s: 1.0 });
    w.step(0.8);
    let arm = w.arm().unwrap();
    assert!(matches!(arm.joint_positions(), Err(DriverError::Silent { .. })));
    assert!(matches!(arm.servo_twist(Twist::default()), Err(DriverError::Silent { .. })));
}

#[test]
fn probe_lifted_loses_contact_and_image() {
    let mut w = with_fault(FaultKind::ProbeLifted { height_m: 0.01, duration_s: 0.5 });
    assert!(w.normal_force_true() > 3.0);
    w.step(0.6);
    assert_eq!(w.normal_force_true(), 0.0);
    assert_eq!(w.coupled_fraction(), 0.0);
    let img = w.probe().unwrap().latest_bmode().unwrap().image;
    let mean = img.data.iter().map(|&g| g as f64).sum::<f64>() / img.data.len() as f64;
    assert!(mean < 10.0, "image goes dark: {mean}");
    w.step(0.5);
    assert!(w.normal_force_true() > 3.0, "contact returns");
}

#[test]
fn fsr_drifts_when_out_of_contact() {
    let mut w = SimWorld::new(small(presets::hepatic_branched())).unwrap();
    w.step(20.0);
    let mean: f64 = (0..50)
        .map(|_| {
            w.step(0.004);
            w.fsr().unwrap().force().unwrap().force_n
        })
        .sum::<f64>()
        / 50.0;
    let drift = w.spec().sensors.fsr_drift_n_per_s * 20.0;
    assert!((mean - drift).abs() < 0.03, "fsr {mean} vs drift {drift}");
}

#[test]
fn bad_scenarios_are_errors_not_panics() {
    let mut s = presets::tcar_carotid();
    s.period_s = 0.0;
    assert!(matches!(SimWorld::new(s), Err(SimError::Invalid(_))));
    let mut s = presets::tcar_carotid();
    s.arm.start_probe_in_phantom = super::scenario::PoseSpec::new([5.0, 0.0, 0.0], [0.0; 3]);
    assert!(matches!(SimWorld::new(s), Err(SimError::StartUnreachable(_))));
    let mut s = presets::tcar_carotid();
    s.phantom.size_m[0] = f64::NAN;
    assert!(SimWorld::new(s).is_err());
}

#[test]
fn capabilities_follow_the_devices() {
    let w = SimWorld::new(presets::hepatic_branched()).unwrap().with_devices(&[
        Device::Arm,
        Device::Probe,
        Device::Fsr,
        Device::Imu,
    ]);
    assert_eq!(w.capabilities(), vec!["arm", "probe", "fsr", "imu"]);
    let mut w = w;
    assert!(w.force().is_none());
    assert!(w.probe().unwrap().latest_doppler().is_err(), "hepatic scanner has no Doppler");
}

#[test]
fn supports_512_square_images() {
    let mut w = pressed(presets::hepatic_branched(), 0.003, 0.0);
    let f = w.probe().unwrap().latest_bmode().unwrap();
    assert_eq!((f.image.width, f.image.height, f.image.channels), (512, 512, 1));
    let g = w.probe().unwrap().geometry();
    assert!((g.spacing_m[0] * 512.0 - 0.025).abs() < 1e-12);
}

/// Write a B-mode and a Doppler frame to /tmp for a person to look at.
#[test]
#[ignore]
fn write_frames_to_tmp() {
    let dir = std::path::Path::new("/tmp/sonotree-drivers-frames");
    std::fs::create_dir_all(dir).unwrap();
    let mut w = pressed(presets::femoral_leg(3), 0.004, 8.0);
    let p = w.probe().unwrap();
    let b = p.latest_bmode().unwrap();
    let d = p.latest_doppler().unwrap();
    super::output::write_pnm(&b.image, &dir.join("bmode.pgm")).unwrap();
    super::output::write_pnm(&d.image, &dir.join("doppler.ppm")).unwrap();
    super::output::write_png(&b.image, &dir.join("bmode.png")).unwrap();
    super::output::write_png(&d.image, &dir.join("doppler.png")).unwrap();
    assert!(dir.join("bmode.png").exists());
}

/// The liver-tumour phantom with the probe pressed 3 mm into its surface
/// over the tumour (the sphere of radius 150 mm at (-15, 12) mm).
fn over_the_tumour() -> SimWorld {
    let mut spec = presets::liver_tumor();
    let (x, y) = (-0.015f64, 0.012f64);
    let r = 0.15f64;
    let z = (r * r - x * x - y * y).sqrt() - r;
    spec.arm.start_probe_in_phantom = presets::probe_down(x, y, z + 0.005);
    pressed(spec, 0.003, 0.0)
}

#[test]
fn a_tumour_is_hypoechoic_where_the_geometry_says() {
    let mut w = over_the_tumour();
    let img = w.probe().unwrap().latest_bmode().unwrap().image;
    let g = w.probe().unwrap().geometry();
    let (t_base_inc, axes) = w.inclusions()[0];
    let c_probe = w.t_base_probe_true().inverse() * nalgebra::Point3::from(t_base_inc.translation.vector);
    let [cu, cv] = g.probe_to_pixel(&c_probe);
    let r_px = 0.5 * axes.min() / g.spacing_m[1];
    let mean = |du: f64| {
        let mut s = (0.0, 0);
        for y in 0..img.height {
            for x in 0..img.width {
                if ((x as f64 - cu - du).powi(2) + (y as f64 - cv).powi(2)).sqrt() < r_px {
                    s = (s.0 + img.get(x, y, 0).unwrap() as f64, s.1 + 1);
                }
            }
        }
        s.0 / s.1.max(1) as f64
    };
    let (inside, beside) = (mean(0.0), mean(if cu > img.width as f64 / 2.0 { -2.5 * r_px } else { 2.5 * r_px }));
    assert!(inside < 0.6 * beside, "tumour {inside} vs tissue {beside}");
    assert!(inside > 10.0, "hypoechoic, not anechoic: {inside}");
}

/// The tumour's label (`bmode_truth`) covers the pixels its section truly
/// covers, dark in the image, and a phantom without inclusions has none.
#[test]
fn the_tumour_label_is_its_true_section_in_the_frame() {
    let mut w = over_the_tumour();
    let truth = w.bmode_truth().expect("labels in process");
    let img = &truth.frame.image;
    let tumor = truth.tumor.expect("the phantom has a tumour");
    let g = w.probe().unwrap().geometry();
    let (t_base_inc, axes) = w.inclusions()[0];
    let c_probe = w.t_base_probe_true().inverse() * nalgebra::Point3::from(t_base_inc.translation.vector);
    let [cu, cv] = g.probe_to_pixel(&c_probe);
    let width = img.width as usize;
    let at = |u: f64, v: f64| tumor[v.round() as usize * width + u.round() as usize];
    assert_eq!(at(cu, cv), super::probe::LUMEN_LABEL, "the centre is tumour");
    let inside = tumor.iter().filter(|&&l| l == super::probe::LUMEN_LABEL).count() as f64;
    let px_area = g.spacing_m[0] * g.spacing_m[1];
    // Its section in the plane is at most the ellipsoid's largest one.
    let largest = std::f64::consts::PI * axes.max() * axes.max() / px_area;
    assert!(inside > 0.2 * largest && inside < largest, "{inside} px of at most {largest:.0}");
    let grey = |label: u8| {
        let (sum, n) = (0..tumor.len())
            .filter(|&i| tumor[i] == label && (i / width) as f64 > cv - 40.0 && ((i / width) as f64) < cv + 40.0)
            .fold((0.0, 0), |(s, n), i| (s + img.data[i] as f64, n + 1));
        sum / n.max(1) as f64
    };
    assert!(grey(super::probe::LUMEN_LABEL) < 0.7 * grey(0), "the labelled pixels are the dark ones");
    let mut hepatic = pressed(presets::hepatic_branched(), 0.002, 0.0);
    assert!(hepatic.bmode_truth().expect("labels").tumor.is_none(), "no inclusions, no tumour label");
}

#[test]
fn frames_are_the_same_whether_or_not_earlier_frames_were_read() {
    let run = |read_every_tick: bool| {
        let mut w = pressed(presets::femoral_leg(3), 0.004, 0.0);
        let mut synthesised = 0;
        for _ in 0..50 {
            w.step(0.02);
            if read_every_tick {
                let b = w.probe().unwrap().latest_bmode().unwrap();
                let d = w.probe().unwrap().latest_doppler().unwrap();
                synthesised += usize::from(!b.image.data.is_empty()) + usize::from(!d.image.data.is_empty());
            }
        }
        let b = w.probe().unwrap().latest_bmode().unwrap();
        let d = w.probe().unwrap().latest_doppler().unwrap();
        let f = w.force().unwrap().wrench().unwrap();
        (fnv(&b.image.data), b.stamp, fnv(&d.image.data), d.stamp, f.wrench_base.force.map(f64::to_bits), synthesised)
    };
    let read = run(true);
    let unread = run(false);
    assert_eq!(read.5, 100, "the reading run read every tick");
    assert_eq!(read.0, unread.0, "B-mode frame");
    assert_eq!(read.1, unread.1, "B-mode stamp");
    assert_eq!(read.2, unread.2, "Doppler frame");
    assert_eq!(read.3, unread.3, "Doppler stamp");
    assert_eq!(read.4, unread.4, "the world's noise draws do not depend on reading frames");
    // Successive frames differ (fresh noise per frame), and reading twice gives the same frame.
    let mut w = pressed(presets::femoral_leg(3), 0.004, 0.0);
    let a = w.probe().unwrap().latest_bmode().unwrap();
    let a2 = w.probe().unwrap().latest_bmode().unwrap();
    assert_eq!(a, a2);
    w.step(0.04);
    let b = w.probe().unwrap().latest_bmode().unwrap();
    assert_eq!(b.stamp.seq, a.stamp.seq + 1);
    assert_ne!(fnv(&a.image.data), fnv(&b.image.data));
}

#[test]
fn xplane_pairs_the_cross_section_with_the_longitudinal_plane() {
    let mut w = pressed(presets::femoral_leg(1), 0.004, 0.0);
    let sections = w.vessel_sections();
    let artery = sections.iter().find(|s| s.vessel == 0 && s.in_image).expect("artery crosses the image");
    let row = artery.center_px[1].round() as u32;
    let probe = w.probe().expect("probe");
    let (cross, long) = probe.latest_xplane().expect("the femoral probe has X-plane");
    assert_eq!(cross.stamp, long.stamp);
    assert_eq!(cross, probe.latest_doppler().expect("Doppler"), "the cross-section is the Doppler frame");
    // Along the longitudinal plane the artery is a dark band across the
    // image at its depth; in the cross-section only a disc is dark there.
    let dark_share = |img: &sonotree_engine::value::Image| {
        let dark = (0..img.width).filter(|&x| (0..3).all(|c| img.get(x, row, c).unwrap_or(255) < 20)).count();
        dark as f64 / img.width as f64
    };
    let (c, l) = (dark_share(&cross.image), dark_share(&long.image));
    assert!(l > 0.7 && c < 0.3, "longitudinal {l:.2}, cross-section {c:.2} of the row is lumen");
    // A linear probe has no X-plane mode.
    let mut linear = SimWorld::new(presets::tcar_carotid()).expect("world");
    assert!(matches!(linear.probe().expect("probe").latest_xplane(), Err(DriverError::NotAvailable { .. })));
}

/// The facts in the phantom frame and the phantom's pose of an instant give
/// that instant's vessels and inclusions bit for bit (what a mirror of the
/// truth in another process relies on), the phantom breathing and drifting.
#[test]
fn the_facts_and_the_phantom_pose_rebuild_the_vessels_and_inclusions_exactly() {
    for mut spec in [presets::hepatic_branched(), presets::liver_tumor(), presets::femoral_leg(1)] {
        spec.motion.breathing_m = 0.004;
        spec.motion.drift_m = 0.002;
        let mut w = SimWorld::new(small(spec)).expect("preset builds");
        let facts = w.facts();
        assert_eq!(facts.vessels.len(), w.vessels().len());
        for _ in 0..5 {
            w.step(0.37);
            let t = w.t_base_phantom();
            for (v, f) in w.vessels().iter().zip(&facts.vessels) {
                assert_eq!((&v.name, v.kind), (&f.name, f.kind));
                assert_eq!(v.centerline_base, f.centerline_phantom.iter().map(|p| t * p).collect::<Vec<_>>());
                assert_eq!(v.radii_m, f.radii_m);
            }
            let rebuilt: Vec<_> = facts.inclusions.iter().map(|(pose, axes)| (t * pose, *axes)).collect();
            assert_eq!(w.inclusions(), rebuilt);
        }
    }
}

/// The TCAR world with the probe turned along the CCA over the catheter's
/// tip, pressed 2 mm in, and no patient shift (the catheter is in from the start).
fn carotid_longitudinal() -> SimWorld {
    let mut spec = presets::tcar_carotid();
    spec.patient_shift = None;
    let mut w = SimWorld::new(spec).expect("preset builds");
    let start = w.t_base_probe_true();
    let (tip, _) = w.catheter_tip().expect("catheter inserted");
    let turn = UnitQuaternion::from_axis_angle(&(start.rotation * Vector3::z_axis()), -std::f64::consts::FRAC_PI_2);
    let rot = turn * start.rotation;
    // Probe x along +y of the phantom (the catheter's forward direction).
    let fwd = w.t_base_phantom().rotation * Vector3::y();
    let rot = if (rot * Vector3::x()).dot(&fwd) < 0.0 {
        UnitQuaternion::from_axis_angle(&(start.rotation * Vector3::z_axis()), std::f64::consts::FRAC_PI_2)
            * start.rotation
    } else {
        rot
    };
    let face = tip + w.t_base_phantom().rotation * Vector3::new(0.0, 0.0, 0.02 - 0.002);
    w.arm().expect("arm").move_to_pose(Isometry3::from_parts(face.coords.into(), rot)).expect("reachable");
    w.step(2.0);
    w
}

#[test]
fn the_catheter_follows_the_magnet_along_the_lumen_and_trails_it() {
    let mut w = carotid_longitudinal();
    let (tip0, v0) = w.catheter_tip().unwrap();
    assert_eq!(v0, "cca");
    let probe0 = w.t_base_probe_true();
    let fwd = probe0.rotation * Vector3::x();
    // Move 20 mm forward in 0.25 mm steps, one frame period each.
    for k in 1..=80 {
        let p = Isometry3::from_parts((probe0.translation.vector + fwd * 0.25e-3 * k as f64).into(), probe0.rotation);
        w.arm().unwrap().move_to_pose(p).unwrap();
        w.step(0.08);
    }
    w.step(2.0);
    let (tip1, _) = w.catheter_tip().unwrap();
    let moved = (tip1 - tip0).dot(&fwd);
    let probe1 = w.t_base_probe_true();
    let lag = (probe1.translation.vector - tip1.coords).dot(&fwd);
    eprintln!("moved {:.2} mm, lag {:.2} mm", moved * 1e3, lag * 1e3);
    assert!(moved > 0.012, "the tip moved {:.1} mm of the magnet's 20", moved * 1e3);
    assert!(lag.abs() < 0.012, "the tip trails the image centre by {:.1} mm", lag * 1e3);
}

#[test]
fn the_esu_shows_contact_by_its_power_ratio_and_its_faults_read_as_errors() {
    let mut spec = presets::liver_tumor_peak();
    spec.faults.push(FaultSpec { at_s: 3.0, kind: FaultKind::NanReading { device: Device::ToolImu, duration_s: 0.5 } });
    spec.faults.push(FaultSpec { at_s: 4.0, kind: FaultKind::EsuNoContact { duration_s: 0.5 } });
    let mut w = SimWorld::new(spec).unwrap();
    w.esu().unwrap().set_output(true).unwrap();
    w.step(0.1);
    let air = w.esu().unwrap().reading().unwrap().power_ratio();
    assert!(air < 0.1, "in air r_P {air}");
    // Down along the tool's axis to 0.5 mm into the surface (the tool is
    // parked 15 mm above the crest plane, where the sphere has fallen 7.1 mm).
    let t = w.tool_arm().unwrap().t_base_probe().unwrap();
    w.tool_arm().unwrap().move_to_pose(t * Isometry3::translation(0.0, 0.0, 0.0226)).unwrap();
    w.step(2.5);
    let pressed = w.esu().unwrap().reading().unwrap().power_ratio();
    assert!(pressed > 0.7, "in contact r_P {pressed}");
    assert!(!w.burnt_track().is_empty(), "the contact burnt the surface");
    w.step(0.6);
    assert!(matches!(w.tool_imu().unwrap().reading(), Err(DriverError::NonFinite { device: "tool_imu", .. })));
    w.step(1.0);
    let blind = w.esu().unwrap().reading().unwrap().power_ratio();
    assert!(blind < 0.1, "the fault hides the contact: r_P {blind}");
}

/// A skid (`tool_slip`) pushes a tip that touches the tissue down the slope:
/// its compliant wrist gives, so the true tip leaves the place its encoders
/// still report; a tip in the air feels nothing.
#[test]
fn a_skidding_tool_tip_leaves_its_place_unseen_by_the_encoders_and_only_in_contact() {
    let skid = |pressed: bool| {
        let mut spec = presets::liver_tumor_peak();
        spec.faults.push(FaultSpec { at_s: 3.0, kind: FaultKind::ToolSlip { force_n: 10.0, duration_s: 1.0 } });
        let mut w = SimWorld::new(spec).unwrap();
        // As in the ESU's test: 0.5 mm into the surface, or 5 mm above it.
        let down = if pressed { 0.0226 } else { 0.017 };
        let t = w.tool_arm().unwrap().t_base_probe().unwrap();
        w.tool_arm().unwrap().move_to_pose(t * Isometry3::translation(0.0, 0.0, down)).unwrap();
        w.step(2.9);
        let (tip0, seen0) = (w.tool_tip_true().unwrap(), w.tool_arm().unwrap().t_base_probe().unwrap());
        w.step(0.9);
        let (tip1, seen1) = (w.tool_tip_true().unwrap(), w.tool_arm().unwrap().t_base_probe().unwrap());
        let moved = (tip1.translation.vector - tip0.translation.vector).norm();
        let seen = (seen1.translation.vector - seen0.translation.vector).norm();
        (moved, seen)
    };
    let (moved, seen) = skid(true);
    eprintln!("pressed: the tip moved {:.2} mm, the encoders saw {:.3} mm", moved * 1e3, seen * 1e3);
    assert!(moved > 0.5e-3, "the skid moved the pressed tip {:.2} mm", moved * 1e3);
    assert!(seen < 0.1 * moved, "the encoders saw {:.2} of its {:.2} mm", seen * 1e3, moved * 1e3);
    let (moved, _) = skid(false);
    assert!(moved < 0.05e-3, "a tip in the air moved {:.3} mm", moved * 1e3);
}
