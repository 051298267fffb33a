//! What `--record` costs: the femoral Doppler scan (B-mode and Doppler
//! frames, 1 kHz ticks) against the simulator, run in-process with and
//! without recording, alternating, best of a few runs each.
//!
//! Prints the tick loop's time per tick both ways, the recorder's share of
//! the loop (driver-call logging, the per-tick snapshot handed to the writer
//! thread), how long the writer thread (JSON, protobuf images, zstd, file writes)
//! took to catch up after the loop, the file size per simulated minute and
//! the write throughput.
//!
//! `cargo bench -p sonotree-record --bench record` (set RECORD_BENCH_SCAN=200mm for the full scan).

use sonotree_record::recording;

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
    /// CPU time of the loop's thread during the loop (robust to other processes taking turns on the cores).
    loop_cpu: Option<Duration>,
    /// CPU time of the process's other threads (the writer) during the run, when /proc tells.
    writer_cpu: Option<Duration>,
    file_bytes: u64,
}

/// What to record: nothing, the driver calls only (logged and dropped), or everything to a file.
#[derive(Clone, Copy)]
enum Mode<'a> {
    Plain,
    LogOnly,
    File(&'a Path),
}

/// utime + stime of a /proc stat file (Linux; USER_HZ is 100 on the platforms we run on).
fn cpu_time(path: &str) -> Option<Duration> {
    let text = std::fs::read_to_string(path).ok()?;
    let fields: Vec<&str> = text.get(text.rfind(')')? + 1..)?.split_whitespace().collect();
    let ticks: u64 = fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
    Some(Duration::from_millis(ticks * 10))
}

/// Run time of this thread in nanoseconds, from the scheduler's statistics (Linux).
fn thread_run_time() -> Option<Duration> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(Duration::from_nanos(text.split_whitespace().next()?.parse().ok()?))
}

/// CPU time of the whole process and of this thread.
fn cpu_now() -> Option<(Duration, Duration)> {
    Some((cpu_time("/proc/self/stat")?, cpu_time("/proc/thread-self/stat")?))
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
            // A new file, as a site's recordings are: overwriting one makes ext4 allocate
            // its blocks when it is closed (auto_da_alloc), which would count in the drain.
            let _ = std::fs::remove_file(file);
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
                data_files: &[],
            };
            let to = recording::Outputs { file: Some(file), live: None };
            let r = recording::Recorder::create(to, &info, recording.description(), &procedure.tree).expect("recorder");
            (Rig::new(Box::new(recording)), Some((log, Some(r))))
        }
        Mode::Plain => (Rig::new(Box::new(world)), None),
    };
    let mut runner = Runner::new(procedure, period);
    let (mut step_time, mut recorder_time) = (Duration::ZERO, Duration::ZERO);
    let cpu_start = cpu_now();
    let run_start = thread_run_time();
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
            let mut l = log.borrow_mut();
            l.enabled = false;
            let tick = runner.tick - 1;
            match r {
                Some(r) => r.tick(&runner, tick, tick as f64 * period, &mut l.events).expect("recorder tick"),
                None => l.events.clear(),
            }
            recorder_time += t1.elapsed();
        }
        if o.is_some() || runner.tick > 600_000 {
            break;
        }
        rig.drivers.step(period);
    }
    let loop_time = start.elapsed();
    let loop_cpu = match (run_start, thread_run_time()) {
        (Some(a), Some(b)) => Some(b.saturating_sub(a)),
        _ => None,
    };
    let mut drain_time = Duration::ZERO;
    if let Some((_, Some(r))) = rec {
        let t1 = Instant::now();
        r.finish(runner.now(), &serde_json::json!({})).expect("finish");
        drain_time = t1.elapsed();
    }
    let writer_cpu = match (cpu_start, cpu_now()) {
        (Some((p0, t0)), Some((p1, t1))) => Some((p1.saturating_sub(p0)).saturating_sub(t1.saturating_sub(t0))),
        _ => None,
    };
    let file_bytes = match mode {
        Mode::File(f) => std::fs::metadata(f).map_or(0, |m| m.len()),
        _ => 0,
    };
    Run {
        ticks: runner.tick,
        sim_s: runner.now(),
        loop_time,
        step_time,
        recorder_time,
        drain_time,
        loop_cpu,
        writer_cpu,
        file_bytes,
    }
}

fn us_per_tick(d: Duration, ticks: u64) -> f64 {
    d.as_secs_f64() * 1e6 / ticks.max(1) as f64
}

/// min, median and max of `v`.
fn spread(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let median = if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) };
    (v[0], median, v[n - 1])
}

fn fmt_spread((lo, mid, hi): (f64, f64, f64), unit: &str) -> String {
    format!("min {lo:.1}{unit}, median {mid:.1}{unit}, max {hi:.1}{unit}")
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` does not: then run nothing heavy.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    // The workspace root, where procedures/ and config/ are.
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let scan = std::env::var("RECORD_BENCH_SCAN").unwrap_or_else(|_| "50mm".into());
    let rounds: usize = std::env::var("RECORD_BENCH_ROUNDS").ok().and_then(|r| r.parse().ok()).unwrap_or(3).max(1);
    let out = std::env::temp_dir().join(format!("sonotree_record_bench_{}.mcap", std::process::id()));
    let (mut plain, mut logged, mut recorded): (Vec<Run>, Vec<Run>, Vec<Run>) = (vec![], vec![], vec![]);
    for _ in 0..rounds {
        plain.push(run_once(&root, &scan, Mode::Plain));
        logged.push(run_once(&root, &scan, Mode::LogOnly));
        recorded.push(run_once(&root, &scan, Mode::File(&out)));
    }
    let _ = std::fs::remove_file(&out);
    let per_tick = |v: &[Run], f: &dyn Fn(&Run) -> Duration| v.iter().map(|r| us_per_tick(f(r), r.ticks)).collect();
    let loop_us = |v: &[Run]| -> Vec<f64> { per_tick(v, &|r| r.loop_time) };
    let (plain_s, logged_s, rec_s) = (spread(loop_us(&plain)), spread(loop_us(&logged)), spread(loop_us(&recorded)));
    let total_s = spread(per_tick(&recorded, &|r| r.loop_time + r.drain_time));
    let (plain_us, rec_us) = (plain_s.0, rec_s.0);
    // Each round runs plain, logged, recorded back to back: the ratio within a round cancels slow drifts.
    let paired = |v: &[Run]| -> Vec<f64> {
        plain
            .iter()
            .zip(v)
            .map(|(p, r)| {
                let (p, r) = (us_per_tick(p.loop_time, p.ticks), us_per_tick(r.loop_time, r.ticks));
                100.0 * (r - p) / p
            })
            .collect()
    };
    let Some(rec_best) = recorded.iter().min_by_key(|r| r.loop_time) else { return };
    let (ticks, sim_s) = (rec_best.ticks, rec_best.sim_s);
    let pct = |x: f64| 100.0 * (x - plain_us) / plain_us;
    println!(
        "femoral Doppler scan, scan_length {scan}: {ticks} ticks at 1 kHz, {sim_s:.1} s simulated, {rounds} rounds"
    );
    println!(
        "tick loop without recording: best {plain_us:.1} us/tick ({}; runner.step {:.1} us/tick)",
        fmt_spread(plain_s, ""),
        spread(per_tick(&plain, &|r| r.step_time)).0
    );
    println!(
        "tick loop with recording:    best {rec_us:.1} us/tick ({:+.1}%) ({}; runner.step with call logging {:.1} us/tick)",
        pct(rec_us),
        fmt_spread(rec_s, ""),
        spread(per_tick(&recorded, &|r| r.step_time)).0
    );
    println!(
        "tick loop logging driver calls only: best {:.1} us/tick ({:+.1}%) ({})",
        logged_s.0,
        pct(logged_s.0),
        fmt_spread(logged_s, "")
    );
    println!("recording against plain, paired by round: {}", fmt_spread(spread(paired(&recorded)), "%"));
    let cpu_us =
        |v: &[Run]| -> Vec<f64> { v.iter().filter_map(|r| r.loop_cpu.map(|c| us_per_tick(c, r.ticks))).collect() };
    let (plain_cpu, rec_cpu) = (spread(cpu_us(&plain)), spread(cpu_us(&recorded)));
    if !plain_cpu.0.is_nan() && !rec_cpu.0.is_nan() {
        println!(
            "loop thread CPU time: without {} us/tick, with {} us/tick; best {:+.1}%",
            fmt_spread(plain_cpu, ""),
            fmt_spread(rec_cpu, ""),
            100.0 * (rec_cpu.0 - plain_cpu.0) / plain_cpu.0
        );
    }
    println!("call logging against plain, paired by round: {}", fmt_spread(spread(paired(&logged)), "%"));
    println!(
        "recorder in the tick loop (snapshot, hand-over): {}",
        fmt_spread(spread(per_tick(&recorded, &|r| r.recorder_time)), " us/tick")
    );
    println!(
        "writer thread: finished {} s after the loop; loop + drain best {:.1} us/tick ({:+.1}% against the best unrecorded loop) ({})",
        fmt_spread(spread(recorded.iter().map(|r| r.drain_time.as_secs_f64()).collect()), ""),
        total_s.0,
        pct(total_s.0),
        fmt_spread(total_s, "")
    );
    let writer_cpu: Vec<f64> = recorded
        .iter()
        .filter_map(|r| r.writer_cpu.map(|c| 100.0 * c.as_secs_f64() / r.loop_time.as_secs_f64().max(1e-9)))
        .collect();
    if !writer_cpu.is_empty() {
        println!("writer thread CPU time against the loop's wall time: {}", fmt_spread(spread(writer_cpu), "%"));
    }
    let mb = rec_best.file_bytes as f64 / 1e6;
    let throughput = spread(
        recorded
            .iter()
            .map(|r| r.file_bytes as f64 / 1e6 / (r.loop_time + r.drain_time).as_secs_f64().max(1e-9))
            .collect(),
    );
    println!(
        "file: {mb:.1} MB = {:.0} MB per simulated minute; write throughput over the recording's wall time: {}",
        mb * 60.0 / sim_s.max(1e-9),
        fmt_spread(throughput, " MB/s")
    );
    let capacity: Vec<f64> = recorded
        .iter()
        .filter_map(|r| r.writer_cpu.map(|c| r.file_bytes as f64 / 1e6 / c.as_secs_f64().max(1e-9)))
        .collect();
    if !capacity.is_empty() {
        println!("writer capacity (file per second of writer CPU): {}", fmt_spread(spread(capacity), " MB/s"));
    }
}
