//! What `--record` costs: the femoral Doppler scan (B-mode and Doppler
//! frames, 1 kHz ticks) against the simulator, run in-process with and
//! without recording, alternating, best of a few runs each.
//!
//! Prints the tick loop's time per tick both ways, the recorder's share of
//! the loop (driver-call logging, the per-tick snapshot handed to the writer
//! thread), how long the writer thread (JSON, base64, zstd, file writes)
//! took to catch up after the loop, the file size per simulated minute and
//! the write throughput.
//!
//! `cargo bench --bench record` (set RECORD_BENCH_SCAN=200mm for the full scan).

use sonotree::recording;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use sonotree_drivers::record::RecordingDrivers;
use sonotree_engine::run::{Runner, SimClock};
use sonotree_engine::{LoadOptions, load_file};
use sonotree_skills::{Rig, registry};

struct Run {
    ticks: u64,
    sim_s: f64,
    loop_time: Duration,
    /// Time inside runner.step (the tree and its driver calls).
    step_time: Duration,
    /// Time the tick loop spent in the recorder (snapshot and hand-over to its writer thread).
    recorder_time: Duration,
    /// Time from the end of the loop until the writer thread had written everything.
    drain_time: Duration,
    file_bytes: u64,
}

/// What to record: nothing, the driver calls only (logged and dropped), or everything to a file.
#[derive(Clone, Copy)]
enum Mode<'a> {
    Plain,
    LogOnly,
    File(&'a Path),
}

fn run_once(root: &Path, scan: &str, mode: Mode) -> Run {
    let path = root.join("procedures/femoral_doppler_scan.yaml");
    let opts = LoadOptions { site: None, overrides: vec![("scan_length".into(), scan.into())] };
    let procedure = load_file::<Rig>(&path, &registry(), &opts).expect("the femoral procedure loads");
    let source = procedure.source.clone();
    let world = sonotree_drivers::sim::world_from_name("femoral_volunteer_1", &root.join("procedures"), None)
        .expect("scenario");
    let period = 1e-3;
    let (mut rig, mut rec) = match mode {
        Mode::LogOnly => {
            let recording = RecordingDrivers::new(Box::new(world));
            let log = recording.log();
            (Rig::new(Box::new(recording)), Some((log, None)))
        }
        Mode::File(file) => {
            let recording = RecordingDrivers::new(Box::new(world));
            let log = recording.log();
            let overrides = opts.overrides.clone();
            let info = recording::RunInfo {
                procedure: "femoral_doppler_scan",
                procedure_file: "procedures/femoral_doppler_scan.yaml",
                procedure_text: &source,
                procedure_sha256: "",
                scenario: Some("femoral_volunteer_1"),
                seed: None,
                period_s: period,
                max_time_s: 3600.0,
                overrides: &overrides,
            };
            let paths = procedure.tree.meta.iter().map(|m| m.path.clone()).collect();
            let r = recording::Recorder::create(file, &info, recording.description(), paths).expect("recorder");
            (Rig::new(Box::new(recording)), Some((log, Some(r))))
        }
        Mode::Plain => (Rig::new(Box::new(world)), None),
    };
    let mut runner = Runner::new(procedure, period);
    let (mut step_time, mut recorder_time) = (Duration::ZERO, Duration::ZERO);
    let start = Instant::now();
    loop {
        if let Some((log, _)) = &rec {
            log.borrow_mut().enabled = true;
        }
        let t0 = Instant::now();
        let o = runner.step(&mut rig, &mut SimClock);
        step_time += t0.elapsed();
        if let Some((log, r)) = &mut rec {
            let t1 = Instant::now();
            let calls = {
                let mut l = log.borrow_mut();
                l.enabled = false;
                let capacity = l.events.len();
                std::mem::replace(&mut l.events, Vec::with_capacity(capacity))
            };
            let tick = runner.tick - 1;
            if let Some(r) = r {
                r.tick(&runner, tick, tick as f64 * period, calls).expect("recorder tick");
            }
            recorder_time += t1.elapsed();
        }
        if o.is_some() || runner.tick > 600_000 {
            break;
        }
        rig.drivers.step(period);
    }
    let loop_time = start.elapsed();
    let mut drain_time = Duration::ZERO;
    if let Some((_, Some(r))) = rec {
        let t1 = Instant::now();
        r.finish(runner.now(), &serde_json::json!({})).expect("finish");
        drain_time = t1.elapsed();
    }
    let file_bytes = match mode {
        Mode::File(f) => std::fs::metadata(f).map_or(0, |m| m.len()),
        _ => 0,
    };
    Run { ticks: runner.tick, sim_s: runner.now(), loop_time, step_time, recorder_time, drain_time, file_bytes }
}

fn us_per_tick(d: Duration, ticks: u64) -> f64 {
    d.as_secs_f64() * 1e6 / ticks.max(1) as f64
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` does not: then run nothing heavy.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let scan = std::env::var("RECORD_BENCH_SCAN").unwrap_or_else(|_| "50mm".into());
    let out = std::env::temp_dir().join(format!("sonotree_record_bench_{}.mcap", std::process::id()));
    let rounds = 3;
    let (mut plain, mut logged, mut recorded): (Vec<Run>, Vec<Run>, Vec<Run>) = (vec![], vec![], vec![]);
    for _ in 0..rounds {
        plain.push(run_once(&root, &scan, Mode::Plain));
        logged.push(run_once(&root, &scan, Mode::LogOnly));
        recorded.push(run_once(&root, &scan, Mode::File(&out)));
    }
    let _ = std::fs::remove_file(&out);
    let best = |v: &[Run]| v.iter().min_by_key(|r| r.loop_time).map(|r| (r.ticks, r.sim_s, r.loop_time, r.step_time));
    let (Some((ticks, sim_s, plain_loop, plain_step)), Some((rticks, _, rec_loop, rec_step))) =
        (best(&plain), best(&recorded))
    else {
        return;
    };
    let rec_best = recorded.iter().min_by_key(|r| r.loop_time).expect("at least one round");
    let plain_us = us_per_tick(plain_loop, ticks);
    let rec_us = us_per_tick(rec_loop, rticks);
    let recorder_us = us_per_tick(rec_best.recorder_time, rec_best.ticks);
    let mb = rec_best.file_bytes as f64 / 1e6;
    let total = rec_best.loop_time + rec_best.drain_time;
    println!(
        "femoral Doppler scan, scan_length {scan}: {ticks} ticks at 1 kHz, {sim_s:.1} s simulated, best of {rounds}"
    );
    println!(
        "tick loop without recording: {plain_us:.1} us/tick (runner.step {:.1} us/tick)",
        us_per_tick(plain_step, ticks)
    );
    println!(
        "tick loop with recording:    {rec_us:.1} us/tick (runner.step with call logging {:.1} us/tick)",
        us_per_tick(rec_step, rticks)
    );
    if let Some((lticks, _, log_loop, _)) = best(&logged) {
        let log_us = us_per_tick(log_loop, lticks);
        println!(
            "tick loop logging driver calls only: {log_us:.1} us/tick ({:+.1}%)",
            100.0 * (log_us - plain_us) / plain_us
        );
    }
    println!(
        "recorder in the tick loop (snapshot, hand-over): {recorder_us:.2} us/tick = {:.1}% of the unrecorded tick loop",
        100.0 * recorder_us / plain_us
    );
    println!(
        "tick loop difference: {:+.1} us/tick ({:+.1}%)",
        rec_us - plain_us,
        100.0 * (rec_us - plain_us) / plain_us
    );
    println!(
        "writer thread: finished {:.2} s after the loop; loop + drain {:.1} us/tick ({:+.1}% against the unrecorded loop)",
        rec_best.drain_time.as_secs_f64(),
        us_per_tick(total, rticks),
        100.0 * (us_per_tick(total, rticks) - plain_us) / plain_us
    );
    println!(
        "file: {mb:.1} MB = {:.0} MB per simulated minute; write throughput {:.0} MB/s of file over the recording's wall time",
        mb * 60.0 / rec_best.sim_s.max(1e-9),
        mb / total.as_secs_f64().max(1e-9)
    );
}
