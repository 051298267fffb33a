//! Learned perception in-process (issue 18): `segment_vessel: { model: }`
//! and `coupling_quality: { model: }` with ONNX models run by tract. A model
//! is checked when the procedure loads (refused at its line when it does not
//! fit), its sha256 goes into the report and the recording, a replay with
//! another model diverges, and the shipped models segment and classify
//! held-out frames better than the classical methods; `segment_tumor:
//! { model: }` the same for seed 004's tumour.

mod common;

use std::path::{Path, PathBuf};

use common::{root, run_report, sonotree, sonotree_within};

const PROCEDURE: &str = "procedures/hepatic_vessel_following.yaml";
const MODEL: &str = "models/vessel_unet.onnx";
const COUPLING_MODEL: &str = "models/coupling_dcnet.onnx";
const TUMOR_MODEL: &str = "models/tumor_unet.onnx";

fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("learned_perception");
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir.join(name)
}

/// The hepatic procedure with its segmentation model set to `model` (an
/// absolute path), written beside the other temporary files; the line of
/// its `segment_vessel` node.
fn with_model(name: &str, model: &Path) -> (PathBuf, usize) {
    let text = std::fs::read_to_string(root().join(PROCEDURE)).expect("procedure");
    let text = text.replacen("segmentation_model: \"\"", &format!("segmentation_model: \"{}\"", model.display()), 1);
    let line = text.lines().position(|l| l.contains("- segment_vessel:")).expect("segment_vessel") + 1;
    let path = tmp(name);
    std::fs::write(&path, text).expect("write");
    (path, line)
}

fn check(path: &Path) -> (Option<i32>, String) {
    let out = sonotree(&["check", path.to_str().expect("utf-8"), "--site", "config/site.yaml"]);
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn the_shipped_model_checks() {
    let (path, _) = with_model("shipped.yaml", &root().join(MODEL));
    let (code, err) = check(&path);
    assert_eq!(code, Some(0), "{err}");
}

#[test]
fn a_model_of_the_wrong_shape_is_refused_at_check_time_at_its_line() {
    let (path, line) = with_model("rgb.yaml", &root().join("tests/data/models/rgb_input.onnx"));
    let (code, err) = check(&path);
    assert_eq!(code, Some(1), "{err}");
    let at = format!("{}:{line}:", path.display());
    let diag = err.lines().find(|l| l.contains(&at)).unwrap_or_else(|| panic!("no error at {at}: {err}"));
    assert!(diag.contains("its input is [1, 3, 256, 256]") && diag.contains("[1, 1, H, W]"), "{diag}");
}

#[test]
fn a_corrupt_or_missing_model_file_is_a_clear_error_not_a_panic() {
    let corrupt = tmp("corrupt.onnx");
    // An ONNX file cut short, then bytes that are no protobuf at all.
    let good = std::fs::read(root().join(MODEL)).expect("model");
    for (name, bytes) in
        [("cut", good[..good.len() / 3].to_vec()), ("garbage", b"\xff\xff\xff\xffnot a model".repeat(50))]
    {
        std::fs::write(&corrupt, &bytes).expect("write");
        let (path, line) = with_model(&format!("{name}.yaml"), &corrupt);
        let (code, err) = check(&path);
        assert_eq!(code, Some(1), "{name}: {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
        assert!(
            err.contains(&format!("{}:{line}:", path.display())) && err.contains("not an ONNX model tract can read"),
            "{name}: {err}"
        );
    }
    let (path, _) = with_model("missing.yaml", &tmp("no_such_model.onnx"));
    let (code, err) = check(&path);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("cannot read") && err.contains("no_such_model.onnx"), "{err}");
}

/// A short run with the model, recorded: the report and the recording name
/// the model by its sha256; the replay with the same model is identical, and
/// with another one (same shapes, other weights) it diverges before the
/// first tick, saying which file differs.
#[test]
fn the_report_carries_the_models_sha256_and_a_replay_with_another_model_diverges() {
    let rec = tmp("with_model.mcap");
    let set = format!("segmentation_model={MODEL}");
    let rec_arg = rec.to_str().expect("utf-8");
    let (code, report, err) =
        run_report(PROCEDURE, "with_model", &["--set", &set, "--max-time", "3 s", "--record", rec_arg]);
    assert!(code.is_some(), "{err}");
    let sha = sonotree::report::sha256_hex(&std::fs::read(root().join(MODEL)).expect("model"));
    let files = report["data_files"].as_array().expect("data_files in the report");
    assert_eq!(files.len(), 1, "{files:?}");
    assert_eq!(files[0]["param"], "segment_vessel.model");
    assert_eq!(files[0]["sha256"], sha.as_str());

    let same = sonotree_within(&["replay", rec_arg], std::time::Duration::from_secs(120));
    assert_eq!(same.status.code(), Some(0), "{}", String::from_utf8_lossy(&same.stderr));
    let other = "segmentation_model=tests/data/models/untrained_unet.onnx";
    let diverged = sonotree_within(&["replay", rec_arg, "--set", other], std::time::Duration::from_secs(120));
    let said = format!("{}{}", String::from_utf8_lossy(&diverged.stdout), String::from_utf8_lossy(&diverged.stderr));
    assert_eq!(diverged.status.code(), Some(1), "{said}");
    assert!(said.contains("segment_vessel.model is another file") && said.contains(&sha), "{said}");
    assert!(said.contains("differs from the recording from tick 0"), "{said}");
}

/// Labelled frames of a scan of `procedure` on `scenario`, seed 91, a frame a
/// second with its true masks, into `name` beside the other temporary files.
fn labelled_scan(name: &str, procedure: &str, scenario: &str) -> PathBuf {
    let dir = tmp(name);
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().expect("utf-8");
    let report = tmp(&format!("{name}.json"));
    let out = sonotree_within(
        &[
            "run",
            procedure,
            "-q",
            "--scenario",
            scenario,
            "--seed",
            "91",
            "--frames",
            d,
            "--frames-every",
            "1 s",
            "--labels",
            "--max-time",
            "60 s",
            "--report",
            report.to_str().expect("utf-8"),
        ],
        std::time::Duration::from_secs(300),
    );
    assert!(out.status.code().is_some(), "{}", String::from_utf8_lossy(&out.stderr));
    dir
}

/// Labelled frames of a scan the hepatic models were not trained on
/// (another phantom variant and seed than tools/models/train_segmentation.py's
/// HEPATIC_TRAIN), made once for the tests below.
fn held_out_frames() -> &'static Path {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| labelled_scan("held_out_frames", PROCEDURE, "scenarios/study_hepatic/tight_turn.yaml"))
}

/// `sonotree COMMAND` (score-segmentation or score-coupling) on the frames
/// under `dir` with `args`, with `model` or the classical method: its "all"
/// group.
fn score_in(command: &str, dir: &Path, args: &[&str], model: Option<&str>) -> serde_json::Value {
    let json = tmp(&format!("{command}_{}_{}.json", dir.display().to_string().replace('/', "_"), model.is_some()));
    let dir = dir.to_str().expect("utf-8").to_string();
    let mut args: Vec<&str> =
        [command, &dir, "--json", json.to_str().expect("utf-8")].into_iter().chain(args.iter().copied()).collect();
    if let Some(m) = model {
        args.extend(["--model", m]);
    }
    let out = sonotree_within(&args, std::time::Duration::from_secs(300));
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("JSON");
    doc["groups"].as_array().and_then(|g| g.last()).cloned().expect("the 'all' group")
}

/// [`score_in`] on the hepatic held-out frames.
fn score(command: &str, model: Option<&str>) -> serde_json::Value {
    score_in(command, held_out_frames(), &[], model)
}

/// On held-out frames the shipped model beats seed 003's U-Net (Dice 0.887)
/// and the classical method, frame by frame (every frame with a lumen
/// counts, not only those the method was sure of).
#[test]
fn the_shipped_model_segments_held_out_frames_better_than_the_classical_method() {
    let classical = score("score-segmentation", None);
    let learned = score("score-segmentation", Some(MODEL));
    let (c, l) = (classical["dice_mean"].as_f64().expect("dice"), learned["dice_mean"].as_f64().expect("dice"));
    assert!(learned["with_lumen"].as_u64().expect("count") >= 30, "{learned}");
    assert!(l > 0.887 && l > c, "learned Dice {l:.3}, classical {c:.3}: {learned} {classical}");
}

/// Whether python3 can import onnxruntime; when it cannot, the cross-checks
/// are skipped, unless SONOTREE_REQUIRE_ONNXRUNTIME=1 (as in CI).
fn onnxruntime_available() -> bool {
    let required = std::env::var("SONOTREE_REQUIRE_ONNXRUNTIME").is_ok_and(|v| v == "1");
    let can = std::process::Command::new("python3")
        .args(["-c", "import onnxruntime, numpy"])
        .status()
        .is_ok_and(|s| s.success());
    if !can {
        assert!(
            !required,
            "SONOTREE_REQUIRE_ONNXRUNTIME=1 but python3 cannot import onnxruntime (.ci/run installs it)"
        );
        eprintln!("skipped: python3 cannot import onnxruntime (pip install onnxruntime==1.32.0)");
    }
    can
}

/// Every sixth held-out frame (six of them), read.
fn some_held_out_frames() -> Vec<(usize, usize, Vec<u8>)> {
    let mut frames: Vec<PathBuf> = std::fs::read_dir(held_out_frames())
        .expect("frames")
        .map(|e| e.expect("entry").path())
        .filter(|p| {
            let name = p.to_string_lossy();
            name.ends_with(".png") && !name.ends_with("_lumen.png") && !name.ends_with("_coupling.png")
        })
        .collect();
    frames.sort();
    let used: Vec<_> = frames
        .iter()
        .step_by(6)
        .take(6)
        .map(|p| sonotree::segmentation_score::read_grey_png(p).expect("grey PNG"))
        .collect();
    assert!(used.len() >= 5, "{} held-out frames", frames.len());
    used
}

/// onnxruntime on `model` with tract's `inputs`, against tract's `outputs`
/// (tests/interop/onnx_crosscheck.py): within 1e-4.
fn crosscheck(model: &str, frames: usize, inputs: &[f32], outputs: &[f32]) {
    let as_bytes = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let stem = Path::new(model).file_stem().expect("name").to_string_lossy().into_owned();
    let (input_file, output_file) = (tmp(&format!("{stem}_input.f32")), tmp(&format!("{stem}_tract.f32")));
    std::fs::write(&input_file, as_bytes(inputs)).expect("write");
    std::fs::write(&output_file, as_bytes(outputs)).expect("write");
    let out = std::process::Command::new("python3")
        .arg(root().join("tests/interop/onnx_crosscheck.py"))
        .args([root().join(model), input_file, output_file])
        .output()
        .expect("python3 runs");
    let said = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{said}");
    assert!(said.contains(&format!("{frames} frames")), "{said}");
}

/// tract's outputs equal onnxruntime's (Microsoft's reference runtime) on
/// the same inputs within 1e-4, for both kinds of model (the segmentations
/// of the vessel and the tumour, the coupling classifier).
#[test]
fn tract_and_onnxruntime_agree_on_the_shipped_models() {
    if !onnxruntime_available() {
        return;
    }
    use sonotree_engine::skill::FileParam;
    use sonotree_skills::perception::model::{CouplingModel, SegmentationModel};
    use sonotree_skills::perception::template::GrayImage;
    let frames = some_held_out_frames();
    for model in [MODEL, TUMOR_MODEL] {
        let mut segmentation =
            FileParam::read(&root().join(model)).and_then(|f| SegmentationModel::load(&f)).expect("model");
        let (mut inputs, mut outputs) = (vec![], vec![]);
        for (w, h, pixels) in &frames {
            outputs.extend(segmentation.probabilities(&GrayImage::new(*w, *h, pixels).expect("grey")).expect("runs"));
            inputs.extend_from_slice(segmentation.last_input());
        }
        crosscheck(model, frames.len(), &inputs, &outputs);
    }

    let mut coupling =
        FileParam::read(&root().join(COUPLING_MODEL)).and_then(|f| CouplingModel::load(&f)).expect("model");
    let (mut inputs, mut outputs) = (vec![], vec![]);
    for (w, h, pixels) in &frames {
        let decoupled = coupling.decoupling(&GrayImage::new(*w, *h, pixels).expect("grey")).expect("runs");
        // The softmax's two columns: coupled, decoupled.
        outputs.extend(decoupled.iter().flat_map(|&d| [(1.0 - d) as f32, d as f32]));
        inputs.extend_from_slice(coupling.last_input());
    }
    crosscheck(COUPLING_MODEL, frames.len(), &inputs, &outputs);
}

/// The hepatic procedure with its coupling model set to `model`; the line
/// of its `coupling_quality` node.
fn with_coupling_model(name: &str, model: &Path) -> (PathBuf, usize) {
    let text = std::fs::read_to_string(root().join(PROCEDURE)).expect("procedure");
    let text = text.replacen("coupling_model: \"\"", &format!("coupling_model: \"{}\"", model.display()), 1);
    let line = text.lines().position(|l| l.contains("- coupling_quality:")).expect("coupling_quality") + 1;
    let path = tmp(name);
    std::fs::write(&path, text).expect("write");
    (path, line)
}

/// The shipped DC-Net checks; a segmentation model given as a coupling
/// classifier is refused at the `coupling_quality` line, saying what the
/// skill reads.
#[test]
fn the_coupling_classifier_is_checked_against_its_contract_at_its_line() {
    let (path, _) = with_coupling_model("coupling_shipped.yaml", &root().join(COUPLING_MODEL));
    let (code, err) = check(&path);
    assert_eq!(code, Some(0), "{err}");
    let (path, line) = with_coupling_model("coupling_wrong.yaml", &root().join(MODEL));
    let (code, err) = check(&path);
    assert_eq!(code, Some(1), "{err}");
    let at = format!("{}:{line}:", path.display());
    let diag = err.lines().find(|l| l.contains(&at)).unwrap_or_else(|| panic!("no error at {at}: {err}"));
    assert!(diag.contains("its output is [1, 1, 128, 128]") && diag.contains("[1, 2]"), "{diag}");
}

/// On held-out frames the shipped DC-Net classifies the slices better than
/// the classical classifier, every slice of every frame scored against the
/// simulator's coupling (seed 003 reports 0.99 validation accuracy), and its
/// c_COM is nearer the true one.
#[test]
fn the_shipped_coupling_classifier_beats_the_classical_one_on_held_out_frames() {
    let classical = score("score-coupling", None);
    let learned = score("score-coupling", Some(COUPLING_MODEL));
    let f = |g: &serde_json::Value, k: &str| g[k].as_f64().unwrap_or_else(|| panic!("{k} in {g}"));
    let decoupled = f(&learned, "decoupled_fraction") * f(&learned, "slices");
    assert!(decoupled >= 100.0, "only {decoupled} decoupled slices: {learned}");
    assert!(
        f(&learned, "accuracy") > 0.98 && f(&learned, "accuracy") > f(&classical, "accuracy"),
        "{learned} {classical}"
    );
    assert!(f(&learned, "sensitivity") > f(&classical, "sensitivity"), "{learned} {classical}");
    assert!(f(&learned, "com_error_mean") < f(&classical, "com_error_mean"), "{learned} {classical}");
}

/// The margin plan runs with the tumour model (passed down into its
/// included tumour scan, hashed into the report), and on a phantom the
/// model was not trained on (seed 004's peak position, another seed) it
/// segments the tumour better than the classical method, every frame with
/// a tumour in view scored.
#[test]
fn the_shipped_tumour_model_runs_and_segments_held_out_frames_better_than_the_classical_method() {
    let plan = "procedures/tumor_margin_plan.yaml";
    let set = format!("segmentation_model={TUMOR_MODEL}");
    let (code, report, err) = run_report(plan, "with_tumor_model", &["--set", &set, "--max-time", "2 s"]);
    assert!(code.is_some(), "{err}");
    let sha = sonotree::report::sha256_hex(&std::fs::read(root().join(TUMOR_MODEL)).expect("model"));
    let files = report["data_files"].as_array().expect("data_files in the report");
    assert!(files.iter().any(|f| f["param"] == "segment_tumor.model" && f["sha256"] == sha.as_str()), "{files:?}");
    let frames = labelled_scan("held_out_tumor", plan, "scenarios/liver_tumor_peak.yaml");
    let classical = score_in("score-segmentation", &frames, &["--target", "tumor"], None);
    let learned = score_in("score-segmentation", &frames, &["--target", "tumor"], Some(TUMOR_MODEL));
    let dice = |g: &serde_json::Value, k: &str| g[k].as_f64().unwrap_or_else(|| panic!("{k} in {g}"));
    let (c, l) = (dice(&classical, "dice_mean"), dice(&learned, "dice_mean"));
    assert!(learned["with_lumen"].as_u64().expect("count") >= 10, "{learned}");
    // Per frame it is better; a frame where the image's side cuts a sliver
    // of the tumour scores low for both, so the bar is on the pooled Dice,
    // which weighs each frame by its tumour's area (the model's held-out
    // figures, README: per frame 0.830 against 0.775, pooled 0.949 against 0.915).
    assert!(l > c, "learned Dice {l:.3}, classical {c:.3}: {learned} {classical}");
    let (cp, lp) = (dice(&classical, "dice_pooled"), dice(&learned, "dice_pooled"));
    assert!(lp > 0.9 && lp > cp, "pooled: learned {lp:.3}, classical {cp:.3}: {learned} {classical}");
}
