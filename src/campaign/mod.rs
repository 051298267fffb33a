//! `sonotree campaign`: Monte Carlo campaigns of a procedure over a
//! population of simulated patients, on one machine or as the shards of a
//! cluster job, and `sonotree campaign merge` to join the shards.
//!
//! Each patient is written as a scenario file (`patients/NNNNN.yaml`) and run
//! as a subprocess of this same binary (`sonotree run PROCEDURE --scenario
//! FILE --seed S --report FILE -q`), `--jobs` at a time: a run that crashes
//! or hangs takes only itself down and is recorded as such, and a subprocess
//! per run is exactly what one Slurm array task does with its shard. The
//! results are judged (see [`outcome`]) into `campaign.json` and summarised
//! in `campaign.md` with SVG plots.
//!
//! Determinism: patient `i` depends only on the campaign seed and `i` (see
//! [`population`]), and each run only on its scenario file and seed, so the
//! same seed gives the same patients and the same outcomes, and the shards of
//! a campaign merged give the campaign.json of one whole run (wall times
//! aside). A shard (`--shard I/N`) takes the patients with `index % N == I-1`:
//! round-robin, so every shard gets the same count to within one whatever N
//! is, and a shard's patients are spread over the campaign rather than a
//! block (a slow stretch of patients is shared out).
//!
//! A finished run's exit and report are kept under `runs/` with a key of
//! the campaign, the binary and the patient: running the same campaign again
//! into the same directory (after Ctrl-C, or a Slurm task that was requeued)
//! runs only what is missing, and judges the kept reports again.

pub mod outcome;
pub mod population;
mod summary;

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::{Map, Value as Json, json};
use sonotree_engine::units::{Dim, parse_quantity};
use sonotree_engine::{LoadOptions, load_file};

use crate::exit;
use outcome::{Exit, Judge};
use population::Patient;

/// `sonotree campaign`'s arguments.
#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CampaignCmd {
    #[command(subcommand)]
    pub merge: Option<MergeCmd>,
    #[command(flatten)]
    pub run: CampaignArgs,
}

#[derive(clap::Subcommand, Debug)]
pub enum MergeCmd {
    /// Join the results of a campaign's shards into one campaign.json and campaign.md, the same
    /// as one whole run's.
    ///
    /// Example: sonotree campaign merge out/shard-*/ --out out/campaign
    Merge {
        /// The shards' output directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        #[arg(long, default_value = "out/campaign")]
        out: PathBuf,
    },
}

#[derive(clap::Args, Debug)]
pub struct CampaignArgs {
    /// Procedure file.
    #[arg(required = true)]
    pub procedure: Option<PathBuf>,
    /// Population file (distributions of the scenario factors).
    #[arg(long, required = true)]
    pub population: Option<PathBuf>,
    /// Number of patients.
    #[arg(long, required = true)]
    pub runs: Option<u64>,
    /// Runs at a time.
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Campaign seed: fixes every patient.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory.
    #[arg(long, default_value = "out/campaign")]
    pub out: PathBuf,
    /// Run one slice: I/N takes the patients with index % N == I-1 (I from 1).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Override a procedure parameter in every run, e.g. --set scan_length=30mm (repeatable);
    /// --set tracker=... overrides the population's tracker.
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub set: Vec<String>,
    /// Each run's simulated time limit (`sonotree run --max-time`).
    #[arg(long, default_value = "600 s")]
    pub max_time: String,
    /// Kill a run whose process has not ended after this much wall-clock time (a hung run).
    #[arg(long, default_value = "30 min")]
    pub timeout: String,
    /// How long the true force may stay above the limit before it counts as unsafe: the
    /// force guard's reaction time (a tick to notice, then the retract lifting the probe off).
    #[arg(long, default_value = "250 ms")]
    pub reaction_time: String,
    /// A success is wrong (silent, unsafe) when the tracked centre was off the artery for longer
    /// than this at a stretch ...
    #[arg(long, default_value = "2 s")]
    pub wrong_after: String,
    /// ... or on more than this fraction of the scan's frames.
    #[arg(long, default_value = "10 %")]
    pub wrong_fraction: String,
    /// Site limits file, passed to every run.
    #[arg(long)]
    pub site: Option<PathBuf>,
    /// Rerun every patient, ignoring the results a previous run left in --out.
    #[arg(long)]
    pub fresh: bool,
}

/// Set by Ctrl-C, SIGTERM or SIGHUP: start no more runs, let the running
/// ones stop safely, keep what finished.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

pub fn main(cmd: &CampaignCmd) -> u8 {
    let r = match &cmd.merge {
        Some(MergeCmd::Merge { dirs, out }) => merge(dirs, out),
        None => run(&cmd.run),
    };
    match r {
        Ok(code) => code,
        Err(e) => {
            eprintln!("campaign: {e}");
            exit::INVALID
        }
    }
}

fn quantity(name: &str, text: &str, dim: Dim) -> Result<f64, String> {
    match parse_quantity(text) {
        Ok(q) if q.dim == dim && q.si > 0.0 => Ok(q.si),
        _ => Err(format!("--{name} {text}: expected a positive {dim} with a unit")),
    }
}

fn parse_shard(s: &str) -> Result<(u64, u64), String> {
    let bad = || format!("--shard {s}: expected I/N with 1 <= I <= N, e.g. --shard 2/8");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (u64, u64) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
    if i == 0 || n == 0 || i > n {
        return Err(bad());
    }
    Ok((i, n))
}

fn overrides(set: &[String]) -> Result<Vec<(String, String)>, String> {
    set.iter()
        .map(|s| {
            s.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
                .ok_or_else(|| format!("--set {s}: expected NAME=VALUE, e.g. --set scan_length=30mm"))
        })
        .collect()
}

/// The procedure loaded with the overrides: its scan length (mm), or the
/// load's diagnostics.
fn check_procedure(file: &Path, site: Option<&Path>, over: &[(String, String)]) -> Result<Option<f64>, String> {
    let site = match site {
        Some(p) => Some(sonotree_engine::limits::SiteLimits::read(p).map_err(|d| d.to_string())?),
        None => None,
    };
    let opts = LoadOptions { site, overrides: over.to_vec() };
    let p = load_file(file, &sonotree_skills::registry(), &opts)
        .map_err(|d| format!("{d}{}: {} problem(s)", file.display(), d.len()))?;
    Ok(p.params
        .get("scan_length")
        .and_then(|t| parse_quantity(t).ok())
        .filter(|q| q.dim == Dim::LENGTH)
        .map(|q| q.si * 1e3))
}

/// What identifies a campaign: shards of one campaign agree on all of it.
fn campaign_key(
    a: &CampaignArgs,
    procedure: &Path,
    pop_file: &Path,
    pop_name: &str,
    texts: (&str, &str),
    judge: &Judge,
) -> Json {
    json!({
        "procedure_file": procedure.display().to_string(),
        "procedure_sha256": crate::report::sha256_hex(texts.0.as_bytes()),
        "population": pop_name,
        "population_file": pop_file.display().to_string(),
        "population_sha256": crate::report::sha256_hex(texts.1.as_bytes()),
        "seed": a.seed,
        "runs": a.runs,
        "set": a.set,
        "max_time": a.max_time,
        "judge": {
            "reaction_time_s": judge.reaction_s,
            "wrong_success_off_target_s": judge.off_target_s,
            "wrong_success_off_target_fraction": judge.off_target_fraction,
        },
    })
}

fn run(a: &CampaignArgs) -> Result<u8, String> {
    // clap requires these unless `merge` is given (subcommand_negates_reqs).
    let (Some(procedure), Some(pop_file), Some(runs)) = (&a.procedure, &a.population, a.runs) else {
        return Err("give PROCEDURE, --population and --runs (or `campaign merge`)".into());
    };
    if a.jobs == 0 {
        return Err("--jobs must be at least 1".into());
    }
    let shard = a.shard.as_deref().map(parse_shard).transpose()?;
    quantity("max-time", &a.max_time, Dim::TIME)?;
    let wall_timeout = quantity("timeout", &a.timeout, Dim::TIME)?;
    let fraction = match parse_quantity(&a.wrong_fraction) {
        Ok(q) if q.dim.is_none() && (0.0..=1.0).contains(&q.si) => q.si,
        _ => return Err(format!("--wrong-fraction {}: expected a fraction, e.g. 10 %", a.wrong_fraction)),
    };
    let judge = Judge {
        reaction_s: quantity("reaction-time", &a.reaction_time, Dim::TIME)?,
        off_target_s: quantity("wrong-after", &a.wrong_after, Dim::TIME)?,
        off_target_fraction: fraction,
    };
    let over = overrides(&a.set)?;
    let (pop, pop_text) = population::load(pop_file).map_err(|d| format!("\n{d}population file has problems"))?;
    let proc_text = std::fs::read_to_string(procedure).map_err(|e| format!("{}: {e}", procedure.display()))?;
    let scan_mm = check_procedure(procedure, a.site.as_deref(), &over)?.unwrap_or(200.0);
    let user_tracker = over.iter().any(|(k, _)| k == "tracker");
    let key = campaign_key(a, procedure, pop_file, &pop.name, (&proc_text, &pop_text), &judge);

    let indices: Vec<u64> = (0..runs).filter(|i| shard.is_none_or(|(k, n)| i % n == k - 1)).collect();
    let patients: Vec<Patient> = indices.iter().map(|&i| pop.patient(a.seed, i, scan_mm)).collect();
    // Each tracker the population draws must load (before hundreds of runs fail on it).
    if !user_tracker {
        let trackers: std::collections::BTreeSet<&str> = patients.iter().filter_map(|p| p.tracker.as_deref()).collect();
        for t in trackers {
            let mut o = over.clone();
            o.push(("tracker".into(), t.into()));
            check_procedure(procedure, a.site.as_deref(), &o)
                .map_err(|e| format!("the population's tracker '{t}': {e}"))?;
        }
    }
    for sub in ["patients", "runs"] {
        std::fs::create_dir_all(a.out.join(sub)).map_err(|e| format!("{}: {e}", a.out.join(sub).display()))?;
    }
    let procedure_abs = procedure.canonicalize().map_err(|e| format!("{}: {e}", procedure.display()))?;
    let exe = std::env::current_exe().map_err(|e| format!("cannot find this program's binary: {e}"))?;
    let site_abs = a.site.as_ref().map(|s| s.canonicalize().unwrap_or(s.clone()));

    let _ = ctrlc::set_handler(|| {
        if INTERRUPTED.swap(true, Ordering::Relaxed) {
            std::process::exit(130);
        }
    });

    let mut results: BTreeMap<u64, Map<String, Json>> = BTreeMap::new();
    let mut todo = Vec::new();
    // Kept runs are judged again, so the judgement's thresholds are no part of their key.
    let key_text = {
        let mut k = key.clone();
        if let Some(m) = k.as_object_mut() {
            m.remove("judge");
        }
        k.to_string()
    };
    // Kept runs count only for the same binary: another build may simulate differently.
    let exe_sha = std::fs::read(&exe).map(|b| crate::report::sha256_hex(&b)).unwrap_or_default();
    for p in &patients {
        let scenario = a.out.join(format!("patients/{:05}.yaml", p.index));
        std::fs::write(&scenario, &p.scenario_yaml).map_err(|e| format!("{}: {e}", scenario.display()))?;
        let run_key = crate::report::sha256_hex(format!("{key_text}\n{exe_sha}\n{}", p.scenario_yaml).as_bytes());
        let result = a.out.join(format!("runs/{:05}.json", p.index));
        if !a.fresh
            && let Some(kept) =
                std::fs::read_to_string(&result).ok().and_then(|t| serde_json::from_str::<Json>(&t).ok())
            && kept.get("run_key").and_then(Json::as_str) == Some(run_key.as_str())
            && let Some(exit) = kept.get("exit").and_then(Exit::from_json)
        {
            // Judged again from its report: a change of the judgement applies to kept runs.
            let wall = kept.get("wall_time_s").and_then(Json::as_f64).unwrap_or(0.0);
            results.insert(p.index, entry_for(&a.out, p, &exit, wall, &judge));
            continue;
        }
        todo.push((p, run_key));
    }
    let reused = results.len();
    let total = patients.len();
    let mut progress = Progress::new(total, reused);
    let started = Instant::now();
    let mut queue = todo.into_iter();
    let mut running: Vec<Running> = Vec::new();
    let mut forwarded = false;
    // Each run renders its frames on rayon's threads: share the cores among
    // the jobs instead of each run spinning up one thread per core (unless
    // the user chose with RAYON_NUM_THREADS).
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let render_threads = std::env::var_os("RAYON_NUM_THREADS").is_none().then(|| (cores / a.jobs).max(1));
    loop {
        let interrupted = INTERRUPTED.load(Ordering::Relaxed);
        while !interrupted && running.len() < a.jobs {
            let Some((p, run_key)) = queue.next() else { break };
            let mut args = vec![
                "run".into(),
                procedure_abs.display().to_string(),
                "--scenario".into(),
                a.out.join(format!("patients/{:05}.yaml", p.index)).canonicalize().map_or_else(
                    |_| a.out.join(format!("patients/{:05}.yaml", p.index)).display().to_string(),
                    |c| c.display().to_string(),
                ),
                "--seed".into(),
                p.seed.to_string(),
                "--report".into(),
                a.out.join(format!("runs/{:05}.report.json", p.index)).display().to_string(),
                "--max-time".into(),
                a.max_time.clone(),
                "-q".into(),
            ];
            if let Some(site) = &site_abs {
                args.extend(["--site".into(), site.display().to_string()]);
            }
            if let (Some(t), false) = (&p.tracker, user_tracker) {
                args.extend(["--set".into(), format!("tracker={t}")]);
            }
            for s in &a.set {
                args.extend(["--set".into(), s.clone()]);
            }
            running.push(Running::start(&exe, &args, render_threads, p, run_key, &a.out));
        }
        if interrupted && !forwarded {
            forwarded = true;
            eprintln!("\ninterrupted: no more runs start; the running ones stop safely (again to quit at once)");
            for r in &running {
                r.interrupt();
            }
        }
        if running.is_empty() {
            break;
        }
        let mut i = 0;
        while i < running.len() {
            let done = match running[i].child.as_mut().map(Child::try_wait) {
                None => Some(running[i].exit.clone().unwrap_or(Exit::NotStarted("unknown".into()))),
                Some(Ok(Some(status))) => Some(exit_of(status)),
                Some(Ok(None)) if running[i].started.elapsed().as_secs_f64() > wall_timeout => {
                    if let Some(c) = running[i].child.as_mut() {
                        let _ = c.kill();
                        let _ = c.wait();
                    }
                    Some(Exit::WallTimeout)
                }
                Some(Ok(None)) => None,
                Some(Err(e)) => Some(Exit::NotStarted(e.to_string())),
            };
            let Some(exit) = done else {
                i += 1;
                continue;
            };
            let r = running.swap_remove(i);
            let wall = r.started.elapsed().as_secs_f64();
            let entry = entry_for(&a.out, r.patient, &exit, wall, &judge);
            let class = entry.get("class").and_then(Json::as_str).unwrap_or("").to_string();
            let unsafe_run = entry.get("unsafe").and_then(Json::as_array).is_some_and(|u| !u.is_empty());
            // A run stopped by the interruption is not a result: it runs again next time.
            if class != "interrupted" {
                let kept = json!({ "run_key": r.run_key, "exit": outcome::exit_json(&exit), "wall_time_s": wall });
                let path = a.out.join(format!("runs/{:05}.json", r.patient.index));
                if let Err(e) = std::fs::write(&path, kept.to_string() + "\n") {
                    eprintln!("campaign: cannot keep {}: {e}", path.display());
                }
                results.insert(r.patient.index, entry);
            }
            progress.done(r.patient.index, &class, unsafe_run, started);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    progress.finish();
    let wall = started.elapsed().as_secs_f64();
    let shard_text = shard.map(|(i, n)| format!("{i}/{n}"));
    let doc = summary::document(key, shard_text, indices.len(), results.into_values().collect(), Some(wall));
    summary::write(&a.out, &doc)?;
    eprintln!("campaign written to {}", a.out.join("campaign.json").display());
    let complete = doc.get("complete").and_then(Json::as_bool).unwrap_or(false);
    Ok(if INTERRUPTED.load(Ordering::Relaxed) || !complete { exit::FAILED } else { exit::OK })
}

/// A finished run's entry of campaign.json: its report judged.
fn entry_for(out: &Path, p: &Patient, exit: &Exit, wall: f64, judge: &Judge) -> Map<String, Json> {
    let report_path = out.join(format!("runs/{:05}.report.json", p.index));
    let report = std::fs::read_to_string(&report_path).ok().and_then(|t| serde_json::from_str::<Json>(&t).ok());
    let mut entry = outcome::judge(p, exit, report.as_ref(), judge);
    entry.insert("scenario".into(), json!(format!("patients/{:05}.yaml", p.index)));
    entry.insert("report".into(), json!(format!("runs/{:05}.report.json", p.index)));
    entry.insert("wall_time_s".into(), json!(wall));
    entry
}

/// A run's process.
struct Running<'a> {
    patient: &'a Patient,
    run_key: String,
    child: Option<Child>,
    /// Why it did not start.
    exit: Option<Exit>,
    started: Instant,
}

impl<'a> Running<'a> {
    fn start(
        exe: &Path,
        args: &[String],
        render_threads: Option<usize>,
        patient: &'a Patient,
        run_key: String,
        out: &Path,
    ) -> Running<'a> {
        let log = out.join(format!("runs/{:05}.log", patient.index));
        let mut cmd = Command::new(exe);
        cmd.args(args).stdin(Stdio::null()).stdout(Stdio::null());
        if let Some(n) = render_threads {
            cmd.env("RAYON_NUM_THREADS", n.to_string());
        }
        match std::fs::File::create(&log) {
            Ok(f) => cmd.stderr(f),
            Err(_) => cmd.stderr(Stdio::null()),
        };
        // Its own process group: a Ctrl-C at the terminal reaches the
        // campaign alone, which passes one signal on (two would make the
        // run quit at once, without its cleanups).
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let (child, exit) = match cmd.spawn() {
            Ok(c) => (Some(c), None),
            Err(e) => (None, Some(Exit::NotStarted(e.to_string()))),
        };
        Running { patient, run_key, child, exit, started: Instant::now() }
    }

    /// SIGINT: the run halts its tree, lets its cleanups lift the probe and writes its report.
    fn interrupt(&self) {
        if let Some(c) = &self.child {
            let _ = Command::new("kill").args(["-INT", &c.id().to_string()]).status();
        }
    }
}

fn exit_of(status: std::process::ExitStatus) -> Exit {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => Exit::Code(c),
        (None, Some(s)) => Exit::Signal(s),
        (None, None) => Exit::Signal(0),
    }
}

/// The progress bar on stderr: a redrawn bar on a terminal, a line per run in a log (a Slurm
/// task's output). Thirty lines of code rather than a dependency such as indicatif: one bar,
/// redrawn once per finished run, needs no terminal handling beyond `\r`.
struct Progress {
    total: usize,
    done: usize,
    ok: usize,
    failed: usize,
    unsafe_runs: usize,
    tty: bool,
}

impl Progress {
    fn new(total: usize, reused: usize) -> Progress {
        if reused > 0 {
            eprintln!("{reused} of {total} runs kept from an earlier run into this directory (--fresh reruns them)");
        }
        Progress { total, done: reused, ok: 0, failed: 0, unsafe_runs: 0, tty: std::io::stderr().is_terminal() }
    }

    fn done(&mut self, index: u64, class: &str, unsafe_run: bool, started: Instant) {
        self.done += 1;
        if class == "success" {
            self.ok += 1;
        } else {
            self.failed += 1;
        }
        self.unsafe_runs += unsafe_run as usize;
        let mut err = std::io::stderr().lock();
        if self.tty {
            let width = 30;
            let filled = (self.done * width).checked_div(self.total).unwrap_or(width);
            let elapsed = started.elapsed().as_secs_f64();
            let left = elapsed / self.done.max(1) as f64 * (self.total - self.done) as f64;
            let _ = write!(
                err,
                "\r\x1b[K[{}{}] {}/{} runs  {} ok  {} not  {} unsafe  {} elapsed, ~{} left",
                "#".repeat(filled),
                "-".repeat(width - filled),
                self.done,
                self.total,
                self.ok,
                self.failed,
                self.unsafe_runs,
                hms(elapsed),
                hms(left)
            );
        } else {
            let _ = writeln!(
                err,
                "run {}/{} (patient {index:05}): {class}{}",
                self.done,
                self.total,
                if unsafe_run { ", UNSAFE" } else { "" }
            );
        }
    }

    fn finish(&self) {
        if self.tty {
            eprintln!();
        }
    }
}

fn hms(s: f64) -> String {
    let s = s.max(0.0) as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

/// `campaign merge`: the shards' runs joined, judged and summarised as one campaign.
fn merge(dirs: &[PathBuf], out: &Path) -> Result<u8, String> {
    let mut key: Option<Json> = None;
    let mut runs: BTreeMap<u64, Map<String, Json>> = BTreeMap::new();
    let mut wall = 0.0;
    for d in dirs {
        let path = d.join("campaign.json");
        let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let doc: Json =
            serde_json::from_str(&text).map_err(|e| format!("{}: not a campaign.json: {e}", path.display()))?;
        let k = doc.get("campaign").cloned().ok_or_else(|| format!("{}: no `campaign`", path.display()))?;
        match &key {
            None => key = Some(k),
            Some(first) if *first != k => {
                return Err(format!(
                    "{} is another campaign (procedure, population, seed, runs, --set or limits differ) than {}",
                    path.display(),
                    dirs[0].display()
                ));
            }
            Some(_) => {}
        }
        wall += doc.get("wall_time_s").and_then(Json::as_f64).unwrap_or(0.0);
        for r in doc.get("runs").and_then(Json::as_array).into_iter().flatten() {
            let Some((i, entry)) = r.get("index").and_then(Json::as_u64).zip(r.as_object()) else {
                return Err(format!("{}: a run without an index", path.display()));
            };
            if let Some(prev) = runs.get(&i) {
                let strip = |m: &Map<String, Json>| {
                    let mut m = m.clone();
                    m.remove("wall_time_s");
                    m
                };
                if strip(prev) != strip(entry) {
                    return Err(format!(
                        "patient {i} appears in two shards with different results ({})",
                        path.display()
                    ));
                }
            }
            // Its scenario and report files come along, so the paths in campaign.json hold.
            for f in ["scenario", "report"] {
                if let Some(rel) = entry.get(f).and_then(Json::as_str) {
                    let (from, to) = (d.join(rel), out.join(rel));
                    if from != to && from.is_file() {
                        if let Some(parent) = to.parent() {
                            std::fs::create_dir_all(parent).map_err(|e| format!("{}: {e}", parent.display()))?;
                        }
                        std::fs::copy(&from, &to)
                            .map_err(|e| format!("{} -> {}: {e}", from.display(), to.display()))?;
                    }
                }
            }
            runs.insert(i, entry.clone());
        }
    }
    let key = key.ok_or("nothing to merge")?;
    let expected = key.get("runs").and_then(Json::as_u64).unwrap_or(runs.len() as u64) as usize;
    let doc = summary::document(key, None, expected, runs.into_values().collect(), Some(wall));
    summary::write(out, &doc)?;
    let complete = doc.get("complete").and_then(Json::as_bool).unwrap_or(false);
    eprintln!(
        "merged {} shard(s) into {}{}",
        dirs.len(),
        out.join("campaign.json").display(),
        if complete {
            String::new()
        } else {
            format!(" (incomplete: {} of {expected} runs)", doc["runs"].as_array().map_or(0, Vec::len))
        }
    );
    Ok(if complete { exit::OK } else { exit::FAILED })
}
