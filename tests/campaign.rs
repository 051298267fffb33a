//! `sonotree campaign`: the same seed gives the same campaign, shards merged
//! give the whole campaign, and population files are checked at the line.
//! Small: 2 patients with a 20 mm scan (shards 1/2 and 2/2 then hold one each).

use std::path::{Path, PathBuf};

use serde_json::Value as Json;

mod common;
use common::sonotree;

/// A fresh directory under the system's temporary one.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sonotree-campaign-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("a temporary directory");
    d
}

/// Patients per campaign.
const RUNS: usize = 2;

/// A campaign of the shipped scan over the shipped population; extra arguments appended.
fn campaign(out: &Path, seed: &str, extra: &[&str]) -> std::process::Output {
    let out = out.to_str().expect("utf-8 path");
    let runs = RUNS.to_string();
    let mut args = vec![
        "campaign",
        "procedures/femoral_doppler_scan.yaml",
        "--population",
        "scenarios/populations/femoral.yaml",
        "--runs",
        &runs,
        "--jobs",
        "2",
        "--seed",
        seed,
        "--set",
        "scan_length=20mm",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    sonotree(&args)
}

/// campaign.json without its wall-clock times (the only thing allowed to differ).
fn read_without_wall_time(dir: &Path) -> Json {
    fn strip(v: &mut Json) {
        match v {
            Json::Object(m) => {
                m.remove("wall_time_s");
                m.values_mut().for_each(strip);
            }
            Json::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    let text = std::fs::read_to_string(dir.join("campaign.json")).expect("campaign.json written");
    let mut v: Json = serde_json::from_str(&text).expect("campaign.json is JSON");
    strip(&mut v);
    v
}

fn ok(o: &std::process::Output) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "campaign failed:\n{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn the_same_seed_gives_the_same_campaign_and_shards_merge_into_it() {
    let d = scratch("determinism");
    let (a, b) = (d.join("a"), d.join("b"));
    ok(&campaign(&a, "11", &[]));
    ok(&campaign(&b, "11", &["--fresh"]));
    let whole = read_without_wall_time(&a);
    assert_eq!(whole, read_without_wall_time(&b), "two runs of seed 11 differ");
    let runs = whole["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), RUNS);
    assert_eq!(whole["complete"], true);
    for r in runs {
        assert!(r["class"].as_str().is_some_and(|c| !c.is_empty()), "every run is classed: {r}");
        assert!(!r["class"].as_str().unwrap_or("").starts_with("crashed"), "{r}");
        let scenario = a.join(r["scenario"].as_str().expect("scenario file"));
        assert!(scenario.is_file(), "{} written", scenario.display());
    }
    // The same patients, byte for byte.
    for i in 0..RUNS {
        let f = format!("patients/{i:05}.yaml");
        assert_eq!(std::fs::read(a.join(&f)).ok(), std::fs::read(b.join(&f)).ok(), "{f}");
    }
    assert!(std::fs::read_to_string(a.join("campaign.md")).expect("campaign.md").contains("95 % CI (Wilson)"));
    assert!(a.join("tracking_error.svg").is_file());

    // Two shards and their merge: the whole campaign again.
    let (s1, s2, merged) = (d.join("s1"), d.join("s2"), d.join("merged"));
    ok(&campaign(&s1, "11", &["--shard", "1/2"]));
    ok(&campaign(&s2, "11", &["--shard", "2/2"]));
    let first = read_without_wall_time(&s1);
    let indices: Vec<u64> =
        first["runs"].as_array().expect("runs").iter().filter_map(|r| r["index"].as_u64()).collect();
    assert_eq!(indices, vec![0], "shard 1/2 takes the even patients");
    let paths = [s1.to_str(), s2.to_str(), merged.to_str()].map(|p| p.expect("utf-8 path"));
    ok(&sonotree(&["campaign", "merge", paths[0], paths[1], "--out", paths[2]]));
    assert_eq!(read_without_wall_time(&merged), whole, "shards merged differ from the whole campaign");
    // A merge of another campaign's shard is refused.
    let other = d.join("other");
    ok(&campaign(&other, "12", &["--shard", "1/2"]));
    let o = sonotree(&["campaign", "merge", paths[0], other.to_str().expect("utf-8"), "--out", paths[2]]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("another campaign"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn runs_that_hit_the_time_limit_are_recorded_as_timed_out() {
    let d = scratch("timeout");
    // 3 s of simulated time: the probe has not even reached the skin.
    let o = campaign(&d, "11", &["--max-time", "3 s", "--set", "tracker=doppler"]);
    ok(&o);
    let doc = read_without_wall_time(&d);
    for r in doc["runs"].as_array().expect("runs") {
        assert_eq!(r["class"], "timed out", "{r}");
        assert_eq!(r["tracker"], "doppler");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn population_errors_point_at_the_line() {
    let d = scratch("population");
    let bad = d.join("bad.yaml");
    std::fs::write(
        &bad,
        "population: bad\nfactors:\n  artery_depth: { uniform: [12, 30 mm] }\n  artery_radus: 3 mm\n  stiffness: { log_uniform: [0 N/m, 2000 N/m] }\nfaults:\n  rate: 150 %\n  kinds:\n    force_spike: { force: 25 mm }\n",
    )
    .expect("write");
    let o = sonotree(&[
        "campaign",
        "procedures/femoral_doppler_scan.yaml",
        "--population",
        bad.to_str().expect("utf-8"),
        "--runs",
        "1",
        "--out",
        d.join("out").to_str().expect("utf-8"),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    let file = bad.display().to_string();
    for (line, what) in [
        (3, "'artery_depth: 12' has no unit (write 12 mm)"),
        (4, "unknown key 'artery_radus' in `factors:` (did you mean 'artery_radius'?)"),
        (5, "log_uniform needs a positive low end"),
        (7, "'rate' is a rate from 0 to 1"),
        (9, "'force' is a force, found a length"),
    ] {
        assert!(err.contains(&format!("{file}:{line}:")) && err.contains(what), "line {line}: {what}\n{err}");
    }
    assert!(!d.join("out").exists(), "nothing runs on a bad population");
    let _ = std::fs::remove_dir_all(&d);
}
