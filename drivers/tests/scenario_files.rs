//! The shipped scenario files and the scenario loader's diagnostics.

use std::path::{Path, PathBuf};

use sonotree_drivers::sim::scenario::{Device, FaultKind, SurfaceSpec, VesselKind};
use sonotree_drivers::sim::{
    SimWorld, find_scenarios_dir, load_scenario, parse_scenario, presets, resolve_scenario, scenario_names,
    world_from_file, world_from_name,
};
use sonotree_drivers::{Drivers, GroundTruth};

fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios")
}

/// Every diagnostic as `line:col: message`, in file order.
fn errors(text: &str) -> Vec<String> {
    match parse_scenario("t.yaml", text) {
        Ok(_) => vec![],
        Err(d) => d.iter().map(|d| format!("{}:{}: {}", d.loc.line, d.loc.col, d.message)).collect(),
    }
}

#[test]
fn every_shipped_scenario_parses_and_builds() {
    let names = scenario_names(&scenarios_dir());
    let mut expected: Vec<String> = (1..=7).map(|n| format!("femoral_volunteer_{n}")).collect();
    expected.extend(
        [
            "hepatic_branched",
            "tcar_carotid",
            "liver_tumor",
            "femoral_force_spike",
            "femoral_dropped_frames",
            "femoral_probe_lifted",
            "femoral_nan_force",
            "femoral_arm_silent",
        ]
        .map(String::from),
    );
    for e in &expected {
        assert!(names.contains(e), "scenarios/{e}.yaml is shipped");
    }
    for name in &names {
        let path = scenarios_dir().join(format!("{name}.yaml"));
        let spec = load_scenario(&path).unwrap_or_else(|d| panic!("{name}:\n{d}"));
        assert_eq!(&spec.name, name, "the `scenario:` name matches the file name");
        let w = world_from_file(&path, None).unwrap_or_else(|d| panic!("{name}:\n{d}"));
        assert_eq!(w.normal_force_true(), 0.0, "{name} starts out of contact");
    }
}

#[test]
fn the_study_legs_parse_build_and_name_their_target() {
    let dir = scenarios_dir().join("study");
    let names = scenario_names(&dir);
    assert!(names.len() >= 15, "at least 15 varied legs: {names:?}");
    for name in &names {
        let path = dir.join(format!("{name}.yaml"));
        let spec = load_scenario(&path).unwrap_or_else(|d| panic!("{name}:\n{d}"));
        assert_eq!(spec.target.as_deref(), Some("femoral_artery"), "{name}");
        let w = world_from_file(&path, None).unwrap_or_else(|d| panic!("{name}:\n{d}"));
        assert_eq!(w.normal_force_true(), 0.0, "{name} starts out of contact");
    }
}

#[test]
fn volunteer_files_describe_the_preset_worlds() {
    for n in 1..=7 {
        let spec = load_scenario(&scenarios_dir().join(format!("femoral_volunteer_{n}.yaml"))).expect("parses");
        let mut preset = presets::femoral_leg(n);
        preset.name = format!("femoral_volunteer_{n}");
        preset.devices = Some(vec![Device::Arm, Device::Probe, Device::Force, Device::Fsr, Device::Imu]);
        // The files name the target the preset leaves to its default.
        preset.target = Some("femoral_artery".into());
        assert_eq!(spec, preset, "volunteer {n}");
    }
    for name in ["hepatic_branched", "tcar_carotid", "liver_tumor"] {
        let spec = load_scenario(&scenarios_dir().join(format!("{name}.yaml"))).expect("parses");
        let preset = presets::by_name(name).expect("preset");
        let mut a = spec.clone();
        a.devices = preset.devices.clone();
        assert_eq!(a, preset, "{name}: the file's explicit values are the preset's");
        // The PSM rigs have no F/T sensor; the serial-arm rig has all devices.
        let force = spec.devices.as_ref().is_none_or(|d| d.contains(&Device::Force));
        assert_eq!(force, name == "tcar_carotid", "{name} force sensor");
    }
}

#[test]
fn fault_files_schedule_their_fault() {
    let kind = |name: &str| {
        let s = load_scenario(&scenarios_dir().join(format!("{name}.yaml"))).expect("parses");
        assert_eq!(s.faults.len(), 1, "{name}");
        (s.faults[0].at_s, s.faults[0].kind)
    };
    assert_eq!(kind("femoral_force_spike"), (5.0, FaultKind::ForceSpike { force_n: 25.0, duration_s: 0.2 }));
    assert_eq!(kind("femoral_dropped_frames"), (16.0, FaultKind::DropFrames { periods: 40 }));
    let (at, k) = kind("femoral_probe_lifted");
    assert_eq!(at, 10.0);
    assert!(
        matches!(k, FaultKind::ProbeLifted { height_m, duration_s } if (height_m - 0.015).abs() < 1e-12 && duration_s == 2.0)
    );
    assert_eq!(kind("femoral_nan_force"), (6.0, FaultKind::NanReading { device: Device::Force, duration_s: 0.5 }));
    assert_eq!(kind("femoral_arm_silent"), (7.0, FaultKind::Silent { device: Device::Arm, duration_s: f64::INFINITY }));
}

#[test]
fn names_resolve_to_files_and_worlds_with_a_seed_override() {
    let start = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let dir = find_scenarios_dir(&start).expect("found above drivers/src");
    assert_eq!(dir.file_name().and_then(|s| s.to_str()), Some("scenarios"));
    let p = resolve_scenario("femoral_volunteer_3", &start).expect("resolves");
    assert!(p.ends_with("scenarios/femoral_volunteer_3.yaml"));
    let e = resolve_scenario("femoral_volunter_3", &start).unwrap_err();
    assert_eq!(e.message, "unknown scenario 'femoral_volunter_3'");
    assert_eq!(e.hint.as_deref(), Some("did you mean 'femoral_volunteer_3'?"));
    let by_path = resolve_scenario(&p.display().to_string(), Path::new("/")).expect("a path is taken as written");
    assert_eq!(by_path, p);
    let w = world_from_name("femoral_volunteer_3", &start, Some(42)).expect("builds");
    assert_eq!(w.spec().seed, 42);
    assert_eq!(w.spec().name, "femoral_volunteer_3");
}

#[test]
fn devices_list_sets_the_rig() {
    let spec = parse_scenario("t.yaml", "preset: femoral_leg_2\ndevices: [arm, probe, imu]\n").expect("parses");
    let mut w = SimWorld::new(spec).expect("builds");
    assert_eq!(w.capabilities(), vec!["arm", "probe", "imu"]);
    assert!(w.force().is_none() && w.fsr().is_none());
    // The PSM preset without a `devices:` list has no F/T sensor.
    let w = SimWorld::new(parse_scenario("t.yaml", "preset: liver_tumor\n").expect("parses")).expect("builds");
    assert_eq!(w.capabilities(), vec!["arm", "probe", "fsr", "imu"]);
}

#[test]
fn overrides_and_new_phantom_elements_reach_the_spec_in_si() {
    let text = r#"
scenario: custom
preset: tcar_carotid
seed: 9
period: 2 ms
phantom:
  surface: { cylinder: 90 mm }
  heart_rate: 1.25 Hz
  vessels:
    - name: eca
      remove: true
    - name: cca
      radius: 4 mm
    - name: jugular
      kind: vein
      centerline: ["5, -60, 15 mm", [5 mm, 60 mm, 16 mm]]
      radii: [5 mm, 4.5 mm]
  inclusions:
    - center: [0 mm, 0 mm, 20 mm]
      diameter: 10 mm
      echogenicity: 0.5
arm:
  start: { x: 0 mm, y: -50 mm, above: 4 mm }
  probe_mass: 250 g
probe:
  width: 30 mm
  depth: 40 mm
  pixels: [300 px, 400 px]
  bmode_rate: 30 Hz
contact: { stiffness: 2 N/mm, damping: 30 N*s/m, coupling_gap: 0.5 mm }
sensors:
  force_bias: "0, 0, 1 N"
  fsr_drift: 10 mN/s
  imu_gyro_noise: 0.5 deg/s
faults:
  - at: 1500 ms
    force_spike: { force: 20 N, duration: 0.1 s }
"#;
    let s = parse_scenario("custom.yaml", text).unwrap_or_else(|d| panic!("{d}"));
    assert_eq!((s.name.as_str(), s.seed, s.period_s), ("custom", 9, 0.002));
    assert_eq!(s.phantom.surface, SurfaceSpec::Cylinder { radius_m: 0.09 });
    assert_eq!(s.phantom.heart_rate_hz, 1.25);
    let names: Vec<&str> = s.phantom.vessels.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["cca", "ica", "jugular"]);
    assert!(s.phantom.vessels[0].radii_m.iter().all(|r| (r - 0.004).abs() < 1e-12));
    let j = &s.phantom.vessels[2];
    assert_eq!(j.kind, VesselKind::Vein);
    // Depth below the cylinder surface at x = 5 mm: z = surface - depth.
    let sag = 0.09 - (0.09f64 * 0.09 - 0.005 * 0.005).sqrt();
    assert!((j.points_m[0][2] - (-sag - 0.015)).abs() < 1e-12, "{:?}", j.points_m[0]);
    assert!((j.points_m[1][1] - 0.06).abs() < 1e-12);
    assert!((j.radii_m[0] - 0.005).abs() < 1e-12 && (j.radii_m[1] - 0.0045).abs() < 1e-12, "{:?}", j.radii_m);
    assert_eq!(j.peak_velocity_m_per_s, 0.15, "the vein default");
    assert_eq!(s.phantom.inclusions.len(), 1);
    assert!((s.phantom.inclusions[0].semi_axes_m[0] - 0.005).abs() < 1e-12);
    assert!((s.arm.start_probe_in_phantom.xyz_m[2] - 0.004).abs() < 1e-12, "crest at x = 0");
    assert!((s.arm.probe_mass_kg - 0.25).abs() < 1e-12);
    assert_eq!((s.probe.width_px, s.probe.height_px, s.probe.bmode_rate_hz), (300, 400, 30.0));
    assert!((s.contact.stiffness_n_per_m - 2000.0).abs() < 1e-9);
    assert_eq!(s.sensors.force_bias_probe_n, [0.0, 0.0, 1.0]);
    assert!((s.sensors.fsr_drift_n_per_s - 0.01).abs() < 1e-15);
    assert!((s.sensors.imu_gyro_noise_rad_per_s - 0.5f64.to_radians()).abs() < 1e-15);
    assert_eq!(s.faults[0].at_s, 1.5);
    let mut w = SimWorld::new(s).expect("the custom world builds");
    w.step(0.1);
    assert_eq!(w.vessels().len(), 3);
}

#[test]
fn target_names_a_vessel_of_the_final_phantom() {
    let base = "preset: femoral_leg_1\n";
    assert_eq!(parse_scenario("t.yaml", base).expect("parses").target, None, "absent: the default");
    let s = parse_scenario("t.yaml", &format!("{base}target: femoral_vein\n")).expect("parses");
    assert_eq!(s.target.as_deref(), Some("femoral_vein"));
    // A vessel the file adds can be the target, whatever the key order.
    let added = format!(
        "{base}target: profunda\nphantom:\n  vessels:\n    - name: profunda\n      \
         centerline: [\"0, 0, 20 mm\", \"10, -40, 30 mm\"]\n      radius: 2.5 mm\n"
    );
    assert_eq!(parse_scenario("t.yaml", &added).expect("parses").target.as_deref(), Some("profunda"));
    assert_eq!(
        errors(&format!("{base}target: femoral_arterie\n")),
        vec!["2:9: unknown target vessel 'femoral_arterie' (did you mean 'femoral_artery'?)"]
    );
    let removed =
        format!("{base}target: femoral_vein\nphantom:\n  vessels:\n    - {{ name: femoral_vein, remove: true }}\n");
    assert_eq!(errors(&removed), vec!["2:9: unknown target vessel 'femoral_vein' (did you mean 'femoral_artery'?)"]);
    assert_eq!(errors(&format!("{base}target: [a, b]\n")), vec!["2:9: 'target' needs text, found a list"]);
}

#[test]
fn a_bare_number_is_an_error_at_its_value() {
    let text = "preset: femoral_leg_1\nprobe:\n  depth: 20\n";
    assert_eq!(errors(text), vec!["3:10: 'depth: 20' has no unit (write 20 mm)"]);
    let d = parse_scenario("t.yaml", text).unwrap_err();
    assert_eq!(d.0[0].hint.as_deref(), Some("'depth' is a length"));
    assert_eq!(d.to_string().lines().next(), Some("t.yaml:3:10: 'depth: 20' has no unit (write 20 mm)"));
}

#[test]
fn unknown_keys_get_did_you_mean_hints() {
    let text = "preset: femoral_leg_1\ncontact:\n  stifness: 800 N/m\nsensor:\n  force_noise: 1 N\n";
    assert_eq!(
        errors(text),
        vec![
            "3:3: unknown key 'stifness' in `contact:` (did you mean 'stiffness'?)",
            "4:1: unknown key 'sensor' in `scenario file:` (did you mean 'sensors'?)",
        ]
    );
}

#[test]
fn an_unknown_preset_is_named_with_a_hint_and_the_rest_is_still_checked() {
    let text = "scenario: x\npreset: femoral_leg_9\nseed: 3\nperiod: 4\n";
    assert_eq!(
        errors(text),
        vec![
            "2:9: unknown preset 'femoral_leg_9' (did you mean 'femoral_leg_1'?)",
            "4:9: 'period: 4' has no unit (write 4 s)",
        ]
    );
    assert_eq!(errors("seed: 3\n"), vec!["1:1: a scenario needs `preset:`"]);
}

#[test]
fn malformed_yaml_is_one_error_at_its_position() {
    let e = errors("preset: femoral_leg_1\nprobe: [1, 2\n");
    assert_eq!(e.len(), 1, "{e:?}");
    assert_eq!(e[0], "2:8: malformed YAML: unclosed bracket '['");
    assert_eq!(errors("preset: x\n\tseed: 1\n"), vec!["2:1: a tab is used for indentation"]);
}

#[test]
fn all_errors_are_reported_in_one_pass_in_file_order() {
    let text = r#"preset: femoral_leg_1
probe:
  bmode_rate: 25 mm
  pixels: [512, -3]
phantom:
  vessels:
    - name: femoral_artery
      radius: -2 mm
    - name: new_one
      kind: artery
    - name: femoral_vien
      remove: true
faults:
  - at: 2 s
    force_spike: { force: 5 }
  - at: 3 s
    explode: {}
  - drop_frames: { periods: 2.5 }
"#;
    assert_eq!(
        errors(text),
        vec![
            "3:15: 'bmode_rate' is a frequency, found a length (25 mm)",
            "4:17: 'pixels' needs a whole number from 0 to 4096 (or '12 px'), found a number",
            "8:15: 'radius' must be positive, got -2 mm",
            "9:7: new vessel 'new_one' needs `centerline:`",
            "12:15: cannot remove 'femoral_vien': the phantom has no such vessel (did you mean 'femoral_vein'?)",
            "15:18: `force_spike:` needs `duration:`",
            "15:27: 'force: 5' has no unit (write 5 N)",
            "17:5: unknown key 'explode' in `faults:`",
            "18:5: a fault needs `at:` (when it starts)",
            "18:29: 'periods' needs a whole number from 0 to 1000000 (or '12 frames'), found a number",
        ]
    );
}

#[test]
fn hostile_input_gives_diagnostics_never_a_panic() {
    let inputs = [
        "",
        "~",
        "[1, 2]",
        "preset: [1]",
        "preset: femoral_leg_1\nseed: -4\n",
        "preset: femoral_leg_1\nseed: 1e30\n",
        "preset: femoral_leg_1\nphantom: { size: \"1, 2 mm\" }\n",
        "preset: femoral_leg_1\nphantom: { size: \", , mm\" }\n",
        "preset: femoral_leg_1\nphantom: { surface: { cone: 3 mm } }\n",
        "preset: femoral_leg_1\nphantom: { vessels: [ { name: a, kind: vein, centerline: [\"0,0,1 mm\"], radius: 1 mm } ] }\n",
        "preset: femoral_leg_1\narm: { start: { x: 1 mm } }\n",
        "preset: femoral_leg_1\nprobe: { spacing: 1 um }\n",
        "preset: femoral_leg_1\nfaults: [ { at: 1 s, nan: { device: toaster, duration: 1 s } } ]\n",
        "preset: femoral_leg_1\nfaults: [ { at: 1 s, silent: { device: arm, duration: always } } ]\n",
        "preset: femoral_leg_1\nsensors: { force_bias: [1 N, 2 N] }\n",
        "preset: femoral_leg_1\ncontact: { stiffness: 1e999 N/m }\n",
        "preset: femoral_leg_1\ndevices: [arm, arm]\n",
        "preset: femoral_leg_1\ndevices: arm\n",
    ];
    for text in inputs {
        let r = parse_scenario("t.yaml", text);
        let d = r.expect_err(text);
        assert!(!d.is_empty() && d.iter().all(|d| d.loc.line >= 1), "{text}: {d}");
    }
}

#[test]
fn a_missing_file_is_a_diagnostic() {
    let d = load_scenario(Path::new("/nonexistent/x.yaml")).unwrap_err();
    assert!(d.0[0].message.starts_with("cannot read scenario file"), "{d}");
}

#[test]
fn proximal_joint_errors_take_each_joints_unit_and_reach_both_arms_of_the_marking_rig() {
    let text = "preset: liver_tumor_peak\n\
                arm:\n  proximal_offset: [0.2 deg, -0.1 deg, 1 mm]\n  proximal_compliance: [0.04 rad/Nm, 0.03 rad/Nm, 0.5 mm/N]\n\
                \x20 homing_sd: [0.5 deg, 0.4 deg, 0.2 mm]\n\
                tool_arm:\n  proximal_offset: [-0.3 deg, 0.3 deg, -0.8 mm]\n  encoder_offset: [1 deg, 0 deg, 0 deg]\n\
                \x20 servo_lag: 30 ms\n  servo_deadband: [0.2 deg, 0.1 deg, 0.3 mm]\n  grasp_sd: [1.5 mm, 2 deg]\n";
    let spec = parse_scenario("t.yaml", text).expect("checks");
    let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
    let deg = |d: f64| d.to_radians();
    assert!(close(spec.arm.proximal_offset, [deg(0.2), deg(-0.1), 1e-3]), "{:?}", spec.arm.proximal_offset);
    assert!(close(spec.arm.proximal_compliance, [0.04, 0.03, 0.5e-3]), "{:?}", spec.arm.proximal_compliance);
    assert!(close(spec.arm.homing_sd, [deg(0.5), deg(0.4), 0.2e-3]), "{:?}", spec.arm.homing_sd);
    let tool = spec.tool.expect("the marking rig has a tool arm");
    assert!(close(tool.arm.proximal_offset, [deg(-0.3), deg(0.3), -0.8e-3]), "{:?}", tool.arm.proximal_offset);
    assert!(close(tool.arm.wrist_encoder_offset_rad, [deg(1.0), 0.0, 0.0]));
    assert!((tool.arm.servo_lag_s - 0.03).abs() < 1e-12);
    assert!(close(tool.arm.servo_deadband, [deg(0.2), deg(0.1), 0.3e-3]), "{:?}", tool.arm.servo_deadband);
    assert!((tool.arm.grasp_sd[0] - 1.5e-3).abs() < 1e-12 && (tool.arm.grasp_sd[1] - deg(2.0)).abs() < 1e-12);
    assert!(SimWorld::new(presets::liver_tumor_peak()).is_ok());

    assert_eq!(
        errors("preset: liver_tumor_peak\narm:\n  grasp_sd: [1 mm]\n"),
        vec!["3:13: 'grasp_sd' needs 2 values: the seat's translation and its rotation"]
    );

    // The PSM's insertion is a length; a serial arm's third joint an angle.
    assert_eq!(
        errors("preset: liver_tumor_peak\narm:\n  proximal_offset: [0.2 deg, 0.1 deg, 1 deg]\n"),
        vec!["3:39: 'proximal_offset, joint 3' is a length, found a angle (1 deg)"]
    );
    assert_eq!(
        errors("preset: femoral_leg_1\narm:\n  proximal_offset: [0.2 deg, 0.1 deg, 1 mm]\n"),
        vec!["3:39: 'proximal_offset, joint 3' is a angle, found a length (1 mm)"]
    );
    assert_eq!(
        errors("preset: femoral_leg_1\narm:\n  proximal_offset: 1 deg\n"),
        vec!["3:20: 'proximal_offset' needs 3 values, one per joint"]
    );
    assert_eq!(
        errors("preset: femoral_leg_1\ntool_arm:\n  backlash: 1 deg\n"),
        vec!["3:3: 'tool_arm' needs a rig with a tool arm"]
    );
}

#[test]
fn seed_000s_arm_is_a_model_a_scenario_file_can_choose() {
    let spec = parse_scenario("t.yaml", "preset: femoral_leg_1\narm:\n  model: mitsubishi_rv3sb\n").expect("checks");
    assert_eq!(spec.arm.model, sonotree_drivers::sim::scenario::ArmModel::MitsubishiRv3sb);
    let world = SimWorld::new(spec).expect("the leg is within the RV-3SB's reach");
    assert_eq!(world.spec().arm.model.name(), "mitsubishi_rv3sb");
}

#[test]
fn the_magnet_stays_beside_the_probe_when_a_scenario_file_changes_the_arm() {
    use sonotree_drivers::sim::scenario::ArmModel;
    let preset = sonotree_drivers::sim::presets::tcar_carotid();
    let t_probe_magnet = |arm: &sonotree_drivers::sim::scenario::ArmSpec| {
        let magnet = arm.magnet.as_ref().expect("a magnet on the arm");
        arm.t_flange_probe.to_isometry().inverse() * magnet.t_flange_magnet
    };
    let want = t_probe_magnet(&preset.arm);
    // Another model, then another probe mount as well: the catheter still has its magnet,
    // where seed 000 mounts it beside the probe.
    for extra in ["", "\n  flange_probe: { xyz: \"0, 0, 150 mm\", rpy: \"0, 0, 90 deg\" }"] {
        let text = format!("preset: tcar_carotid\narm:\n  model: kuka_iiwa14{extra}\n");
        let spec = parse_scenario("t.yaml", &text).expect("checks");
        assert_eq!(spec.arm.model, ArmModel::KukaIiwa14);
        let got = t_probe_magnet(&spec.arm);
        assert!((got.translation.vector - want.translation.vector).norm() < 1e-12, "{extra}");
        assert!(got.rotation.angle_to(&want.rotation) < 1e-12, "{extra}");
        assert!(SimWorld::new(spec).is_ok(), "{extra}");
    }
}

#[test]
fn contact_friction_is_a_plain_non_negative_coefficient_and_the_hepatic_block_has_it() {
    let hepatic = load_scenario(&scenarios_dir().join("hepatic_branched.yaml")).expect("parses");
    assert_eq!(hepatic.contact.friction, presets::hepatic_branched().contact.friction);
    assert!(hepatic.contact.friction > 0.0, "seed 003 names friction among the wrist's loads");
    assert_eq!(presets::femoral_leg(0).contact.friction, 0.0, "gel on skin: not modelled");
    let spec = parse_scenario("t.yaml", "preset: femoral_leg_1\ncontact: { friction: 0.45 }\n").expect("parses");
    assert_eq!(spec.contact.friction, 0.45);
    assert_eq!(
        errors("preset: femoral_leg_1\ncontact: { friction: -0.1 }\n"),
        vec!["2:22: 'friction' must be zero or positive"]
    );
    assert_eq!(errors("preset: femoral_leg_1\ncontact: { friction: 0.3 N }\n").len(), 1, "a coefficient has no unit");
    assert_eq!(
        errors("preset: femoral_leg_1\ncontact: { friction: 30 }\n"),
        vec!["2:22: 'friction' is a coefficient of friction, at most 2, found 30"]
    );
}
