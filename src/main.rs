//! The sonotree command line: check, hazards, run, skills, schema, graph, studio.

use sonotree::{
    campaign, coupling_score, driver, frames, graph, hazards, metrics, plot, report, schema, segmentation_score,
    studio, summary,
};

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use clap::{Parser, Subcommand, ValueEnum};
use sonotree_engine::event::EventKind;
use sonotree_engine::limits::SiteLimits;
use sonotree_engine::load::{Checked, check_file};
use sonotree_engine::run::{Clock, MonotonicClock, Outcome, Runner, SimClock};
use sonotree_engine::units::{Dim, parse_quantity};
use sonotree_engine::{LoadOptions, Procedure, load_file};
use sonotree_record::{live, mcapfile, recording, replay};
use sonotree_skills::{NoDevices, Rig, registry};

/// Exit codes of `sonotree run` (and `check`, which uses 0 and 1).
use sonotree::exit::{FAILED as EXIT_FAILED, GUARD as EXIT_GUARD, INVALID as EXIT_INVALID, OK as EXIT_OK};

#[derive(Parser)]
#[command(
    name = "sonotree",
    disable_version_flag = true,
    arg_required_else_help = true,
    about = "Declarative behaviour-tree procedures for robotic ultrasound",
    long_about = "sonotree runs clinical procedures written as YAML behaviour trees of skills \
                  (couple, track, center, advance, ...) under safety guards, against a built-in \
                  simulator or real drivers.\n\nStart with `sonotree skills` to see what a procedure \
                  can use, `sonotree check FILE` to validate one, and `sonotree run FILE` to run it."
)]
struct Cli {
    /// Print the version (with --verbose: the git commit and the SBOM's location too).
    #[arg(short = 'V', long)]
    version: bool,
    /// With --version: the git commit it was built from and where the SBOM of its
    /// third-party software is.
    #[arg(long, requires = "version")]
    verbose: bool,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Validate procedure files: units, ranges, limits, blackboard types and the safety lint.
    ///
    /// Prints every problem as `file:line:col: message` with a hint, and exits 1 if any
    /// file has one, 0 when all are valid.
    ///
    /// Example: sonotree check procedures/*.yaml procedures/common/*.yaml
    Check {
        /// Procedure files, and library files of shared subtrees (`subtrees:` without `procedure:`).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Site limits file (default: config/site.yaml above the procedure).
        #[arg(long)]
        site: Option<PathBuf>,
    },
    /// Trace the site's hazard register (config/hazards.yaml, next to config/site.yaml) to what
    /// controls each hazard.
    ///
    /// For each hazard: the guards of the procedures and libraries that name it (`hazard:`), the
    /// lint rules that enforce its control, the site limits the register gives it, and the tests
    /// tagged with its id (a `/// hazard: ID` line right above a `#[test]`); then the hazards
    /// nothing controls, those with a control that no test shows, and the guards that name no
    /// hazard. Exits 0 when every file loads (whatever the trace finds), 1 when one has problems
    /// (printed as `check` does), 2 without a site file or register.
    ///
    /// Example: sonotree hazards procedures/ --json > hazards.json
    Hazards {
        /// Procedure and library files, or directories searched for .yaml files.
        #[arg(default_value = "procedures")]
        files: Vec<PathBuf>,
        /// Site limits file, with the register next to it (default: config/site.yaml above the
        /// first file, else above the current directory).
        #[arg(long)]
        site: Option<PathBuf>,
        /// Where the tagged tests are looked for, in every .rs file under it but target/ and hidden
        /// directories (default: the directory above the register's config/, else the current one).
        #[arg(long, value_name = "DIR")]
        tests: Option<PathBuf>,
        /// Machine-readable trace (JSON).
        #[arg(long)]
        json: bool,
    },
    /// Run a procedure against the simulator (or, with no devices needed, on the simulated clock).
    ///
    /// Exit codes: 0 success, 1 the procedure failed (a guard inside the tree that trips fails its
    /// subtree), 2 invalid input, 3 a procedure guard (under `guards:`) aborted the run.
    ///
    /// Example: sonotree run procedures/demo_builtins.yaml --report out/report.json --set pause=2s
    Run {
        /// Procedure file.
        file: PathBuf,
        #[command(flatten)]
        args: RunArgs,
    },
    /// Run a procedure over a population of simulated patients, `--jobs` at a time, each run a
    /// subprocess; writes campaign.json and campaign.md (success rate with its 95 % interval,
    /// failures by class, unsafe events, tracking error) into --out. `--shard I/N` runs one
    /// slice (patients with index % N == I-1); `campaign merge` joins the slices.
    ///
    /// Example: sonotree campaign procedures/femoral_doppler_scan.yaml --population
    /// scenarios/populations/femoral.yaml --runs 500 --jobs 2 --seed 1 --out out/campaign
    Campaign(campaign::CampaignCmd),
    /// Serve devices to engines in other processes over iceoryx2.
    Driver {
        #[command(subcommand)]
        backend: DriverBackend,
    },
    /// Summarise an MCAP recording: channels, message counts, time range, metadata, and what a
    /// truncated file (a killed run) lost.
    ///
    /// Example: sonotree inspect out/run.mcap
    Inspect { file: PathBuf },
    /// Replay a recording: the recorded procedure (or an edited one) driven by the recorded driver
    /// replies, checking every tick's node statuses and driver calls. Exit 0 when identical, 1 at
    /// the first difference (tick, node path, expected, got), 2 on unusable input.
    ///
    /// Example: sonotree replay out/run.mcap --procedure edited.yaml
    Replay {
        file: PathBuf,
        /// Replay this procedure instead of the copy inside the recording.
        #[arg(long)]
        procedure: Option<PathBuf>,
        /// Override a procedure parameter on top of the recorded overrides (repeatable).
        #[arg(long = "set", value_name = "NAME=VALUE")]
        set: Vec<String>,
        /// Site limits file (default: config/site.yaml above the procedure, else above the current directory).
        #[arg(long)]
        site: Option<PathBuf>,
    },
    /// List every skill with its parameters, units, defaults, ranges and docs.
    ///
    /// Example: sonotree skills --json > skills.json
    Skills {
        /// Machine-readable manifest (JSON).
        #[arg(long)]
        json: bool,
    },
    /// Print a JSON Schema of procedure files, for YAML editors.
    ///
    /// The subtrees declared in the files under --subtrees-from (libraries such as
    /// procedures/common/checkpoints.yaml, and procedures' own) are node kinds too, with their
    /// parameters, so that a file that includes them validates. A file elsewhere (a site's own
    /// procedures, a copy being edited) brings its own with --for FILE: the subtrees it declares
    /// and those of the files it includes, found as `sonotree check` finds them (relative to the
    /// file), even while its tree does not check yet.
    ///
    /// The patterns are ECMA-262; the schema compiles in ajv 8 (draft 2020-12, strict) and in
    /// check-jsonschema, which tests/schema_validators.rs runs on every shipped procedure.
    ///
    /// Example: sonotree schema > procedure.schema.json, then in VS Code's YAML extension map
    /// procedures/**/*.yaml to it; sonotree schema --for ~/site/scan.yaml > scan.schema.json.
    Schema {
        /// Directory searched (recursively) for declared subtrees; nothing when it does not exist.
        #[arg(long, default_value = "procedures", value_name = "DIR")]
        subtrees_from: PathBuf,
        /// A file the schema is for: its own and its included subtrees come first (repeatable).
        #[arg(long = "for", value_name = "FILE")]
        for_files: Vec<PathBuf>,
    },
    /// Summarise run reports as a markdown table, grouped by a procedure parameter.
    ///
    /// Example: sonotree summarize out/study/*.json --by tracker
    Summarize {
        #[arg(required = true)]
        reports: Vec<PathBuf>,
        /// The parameter to group by.
        #[arg(long, default_value = "tracker")]
        by: String,
        /// Metrics to show (default: the femoral scan's; `hepatic.KEY` for the
        /// hepatic scan's, e.g. hepatic.path_error_fused_mean_mm,hepatic.bifurcation_reached).
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "tracking_error_mean_mm,tracking_error_std_mm,tracking_error_p95_mm,tracking_availability,contact_force_mean_n,contact_force_std_n,scan_length_mm,scan_time_s,corrective_moves,tracking_ms_per_frame"
        )]
        metrics: Vec<String>,
    },
    /// Plot run reports: tracking error against distance and contact force against time (SVG);
    /// for hepatic reports, the true vessel and the fused and raw reconstructions from above and the side;
    /// for margin markings, the true margin, the plan and the burnt track; for TCAR insertions, a row per
    /// report: the true vessels, the registered path, the tip's track and both targets.
    ///
    /// Example: sonotree plot out/doppler.json out/template.json -o out/femoral.svg
    Plot {
        /// Run reports (JSON) from `sonotree run --report`.
        #[arg(required = true)]
        reports: Vec<PathBuf>,
        /// Output SVG file.
        #[arg(short, long, default_value = "plot.svg")]
        output: PathBuf,
    },
    /// Serve a local web app over the procedures under DIR: each with its title, devices and
    /// check; a page to edit one (the text, or a form of its parameters), checked as it is
    /// typed by the loader `check` uses; saving a text that checks, atomically, with a line in
    /// --log; rehearsing it against the simulator (live statuses, frames, force, pause, step,
    /// breakpoints kept beside the file); comparing it with a saved file as trees; replaying
    /// the recordings under --recordings. Guards and limits are locked unless the site file
    /// says `studio: { role: engineer }`.
    ///
    /// Prints `studio: http://127.0.0.1:PORT/?token=TOKEN` on stderr: only requests with that
    /// token, and with this studio's Host (and Origin, when sent), are served.
    ///
    /// Example: sonotree studio procedures --addr 127.0.0.1:8766
    Studio {
        /// The directory of procedures, searched recursively for .yaml files.
        #[arg(default_value = "procedures")]
        dir: PathBuf,
        /// Address to listen on (port 0 picks a free one); loopback unless you say otherwise.
        #[arg(long, default_value = "127.0.0.1:8766")]
        addr: String,
        /// Site limits file (default: config/site.yaml above DIR).
        #[arg(long)]
        site: Option<PathBuf>,
        /// The log every save appends a line to (time, role, file, SHA-256 before and after).
        #[arg(long, default_value = "out/studio.log")]
        log: PathBuf,
        /// The recordings to replay (`sonotree run --record`), searched recursively for .mcap.
        #[arg(long, default_value = "out")]
        recordings: PathBuf,
    },
    /// Score the lumen segmentation `segment_vessel` runs (or with --target tumor the tumour's
    /// of `segment_tumor`) against true masks: every labelled frame under DIR (NAME.png with
    /// NAME_lumen.png or NAME_tumor.png, as `sonotree run --frames DIR --labels` writes them),
    /// by the Dice coefficient, per directory (one run) and in all; with --model, that ONNX
    /// model's segmentation (as the skill's `model: FILE` runs it), else the classical one.
    /// Prints a markdown table; exit 1 when a frame cannot be read or the model is refused.
    ///
    /// Example: sonotree score-segmentation target/seg_data/test --model models/vessel_unet.onnx
    ScoreSegmentation {
        /// The labelled frames, searched recursively.
        dir: PathBuf,
        /// What to segment and score.
        #[arg(long, value_enum, default_value = "lumen")]
        target: segmentation_score::Target,
        /// An ONNX segmentation model (see skills/src/perception/model.rs for its contract).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Instances smaller than this are dropped, as the skill drops them [default: 20 px for
        /// the lumen (seed 003); 60 px for the tumour, segment_tumor's 3 mm at the 0.049 mm/px
        /// of seed 003's and 004's probe].
        #[arg(long)]
        min_diameter: Option<String>,
        /// Also write every frame's score and the summary as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Score the per-slice coupling `coupling_quality` gives against the simulator's true
    /// coupling: every labelled frame under DIR (NAME.png with NAME_coupling.png, as `sonotree
    /// run --frames DIR --labels` writes them), slice by slice (32 overlapping slices, seed 003),
    /// per directory and in all, with c_COM (eq. 3) and its well-coupled decision beside; with
    /// --model, that ONNX classifier (as `coupling_quality: { model: FILE }` runs it), else the
    /// classical one. Prints a markdown table; exit 1 when a frame cannot be read or the model
    /// is refused.
    ///
    /// Example: sonotree score-coupling target/coupling_data/test --model models/coupling_dcnet.onnx
    ScoreCoupling {
        /// The labelled frames, searched recursively.
        dir: PathBuf,
        /// An ONNX coupling classifier (see skills/src/perception/model.rs for its contract).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Also write every frame's score and the summary as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Draw a procedure's tree as Graphviz dot or Mermaid.
    ///
    /// Example: sonotree graph procedures/demo_builtins.yaml --format dot | dot -Tsvg > tree.svg
    Graph {
        file: PathBuf,
        #[arg(long, value_enum, default_value_t = GraphFormat::Dot)]
        format: GraphFormat,
        #[arg(long)]
        site: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum DriverBackend {
    /// Run the simulator as a driver process: `sonotree run FILE --drivers ipc` in another
    /// process then runs against it. Stepped by default: the world advances only on the
    /// engine's ticks, so the run makes the same decisions as in-process. Exits 0 when the
    /// engine finishes; holds the arm when the engine falls silent for the watchdog time.
    ///
    /// Example: sonotree driver sim --scenario femoral_volunteer_1 --rig bench1 &
    ///          sonotree run procedures/femoral_doppler_scan.yaml --drivers ipc --rig bench1
    Sim(driver::SimArgs),
}

#[derive(Clone, Copy, PartialEq, ValueEnum)]
enum DriverKind {
    Sim,
    Ipc,
}

#[derive(Clone, Copy, ValueEnum)]
enum GraphFormat {
    Dot,
    Mermaid,
}

/// `sonotree --version [--verbose]`.
fn version(verbose: bool) -> String {
    let mut text = format!("sonotree {}", env!("CARGO_PKG_VERSION"));
    if verbose {
        let sbom = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/sbom/sonotree.cdx.json");
        let state = if sbom.is_file() { "" } else { " (not made yet: .ci/run makes it with cargo-cyclonedx)" };
        text += &format!(
            "\ncommit: {}\nSBOM (CycloneDX, every dependency with its version and licence): {}{state}",
            env!("SONOTREE_GIT_COMMIT"),
            sbom.display()
        );
    }
    text
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if cli.version {
        println!("{}", version(cli.verbose));
        return ExitCode::SUCCESS;
    }
    let Some(command) = cli.command else {
        // Not reached: without arguments clap prints the help, and
        // --verbose alone is refused.
        let _ = <Cli as clap::CommandFactory>::command().print_help();
        return ExitCode::from(EXIT_INVALID);
    };
    let code = match command {
        Command::Check { files, site } => check(&files, site.as_deref()),
        Command::Hazards { files, site, tests, json } => hazards_cmd(&files, site.as_deref(), tests.as_deref(), json),
        Command::Run { file, args } => run(&file, &args),
        Command::Driver { backend: DriverBackend::Sim(args) } => driver::sim(&args),
        Command::Campaign(cmd) => campaign::main(&cmd),
        Command::Inspect { file } => match std::fs::read(&file) {
            Ok(buf) => match mcapfile::inspect(&buf) {
                Ok(text) => {
                    print!("{text}");
                    EXIT_OK
                }
                Err(e) => {
                    eprintln!("{}: {e}", file.display());
                    EXIT_INVALID
                }
            },
            Err(e) => {
                eprintln!("{}: {e}", file.display());
                EXIT_INVALID
            }
        },
        Command::Replay { file, procedure, set, site } => {
            replay_cmd(&file, procedure.as_deref(), &set, site.as_deref())
        }
        Command::Studio { dir, addr, site, log, recordings } => {
            studio::main(&studio::Options { dir, addr, site, log, recordings })
        }
        Command::Skills { json } => skills(json),
        Command::Schema { subtrees_from, for_files } => {
            let reg = registry();
            match schema::schema_subtrees(&for_files, &subtrees_from, &reg) {
                Ok(subtrees) => {
                    println!("{}", schema::procedure_schema(&reg.manifests(), &subtrees));
                    EXIT_OK
                }
                Err(e) => {
                    eprintln!("{e}");
                    EXIT_INVALID
                }
            }
        }
        Command::Summarize { reports, by, metrics } => match summary::summarize(&reports, &by, &metrics) {
            Ok(table) => {
                print!("{table}");
                EXIT_OK
            }
            Err(e) => {
                eprintln!("summarize: {e}");
                EXIT_FAILED
            }
        },
        Command::ScoreSegmentation { dir, target, model, min_diameter, json } => {
            let min_diameter = min_diameter.unwrap_or_else(|| {
                match target {
                    segmentation_score::Target::Lumen => "20 px",
                    segmentation_score::Target::Tumor => "60 px",
                }
                .to_string()
            });
            score_segmentation(&dir, target, model.as_deref(), &min_diameter, json.as_deref())
        }
        Command::ScoreCoupling { dir, model, json } => {
            let scored = coupling_score::score(&dir, model.as_deref()).map(|frames| {
                let groups = coupling_score::summarise(&frames);
                print!("{}", coupling_score::table(&groups));
                serde_json::json!({ "model": model.map(|m| m.display().to_string()), "groups": groups, "frames": frames })
            });
            write_score("score-coupling", scored, json.as_deref())
        }
        Command::Plot { reports, output } => match plot::plot(&reports, &output) {
            Ok(()) => {
                eprintln!("plot written to {}", output.display());
                EXIT_OK
            }
            Err(e) => {
                eprintln!("plot: {e}");
                EXIT_FAILED
            }
        },
        Command::Graph { file, format, site } => match load(&file, site.as_deref(), vec![]) {
            Ok(p) => {
                let out = match format {
                    GraphFormat::Dot => graph::dot(&p),
                    GraphFormat::Mermaid => graph::mermaid(&p),
                };
                print!("{out}");
                EXIT_OK
            }
            Err(code) => code,
        },
    };
    ExitCode::from(code)
}

fn load_options(site: Option<&Path>, overrides: Vec<(String, String)>) -> Result<LoadOptions, u8> {
    let site = match site {
        Some(path) => match SiteLimits::read(path) {
            Ok(s) => Some(s),
            Err(d) => {
                eprint!("{d}");
                return Err(EXIT_INVALID);
            }
        },
        None => None,
    };
    Ok(LoadOptions { site, overrides })
}

fn load(file: &Path, site: Option<&Path>, overrides: Vec<(String, String)>) -> Result<Procedure<Rig>, u8> {
    let opts = load_options(site, overrides)?;
    load_file(file, &registry(), &opts).map_err(|d| {
        eprint!("{d}");
        eprintln!("{}: {} problem(s)", file.display(), d.len());
        EXIT_INVALID
    })
}

/// Checks procedures and subtree libraries. A subtree that a procedure
/// includes, or a library checked here defines, but that no procedure
/// checked here uses is a note: it is checked, just not used (yet).
fn check(files: &[PathBuf], site: Option<&Path>) -> u8 {
    let Ok(opts) = load_options(site, vec![]) else { return EXIT_FAILED };
    let reg = registry();
    let mut bad = 0;
    // Shared subtrees by (defining file, name): where defined, and whether a procedure uses it.
    let mut shared: std::collections::BTreeMap<(PathBuf, String), (String, bool)> = Default::default();
    for f in files {
        let own = f.canonicalize().unwrap_or_else(|_| f.clone());
        match check_file(f, &reg, &opts) {
            Ok(Checked::Procedure(p)) => {
                println!("{}: ok ({} nodes, {} guards)", f.display(), p.tree.len(), p.guards.len());
                p.warnings.iter().for_each(|w| eprintln!("{w}"));
                for s in p.subtrees.into_iter().filter(|s| s.file != own) {
                    let e = shared.entry((s.file, s.name)).or_insert((s.loc.to_string(), false));
                    e.1 |= s.used;
                }
            }
            Ok(Checked::Library(lib)) => {
                let what = if lib.own == 1 { "subtree" } else { "subtrees" };
                println!("{}: ok (library of {} {what}, each checked on its own)", f.display(), lib.own);
                for s in lib.subtrees {
                    shared.entry((s.file, s.name)).or_insert((s.loc.to_string(), false));
                }
            }
            Err(d) => {
                bad += 1;
                eprint!("{d}");
            }
        }
    }
    for ((_, name), (loc, used)) in &shared {
        if !used {
            println!("{loc}: note: subtree '{name}' is used by no procedure checked here");
        }
    }
    if bad > 0 {
        eprintln!("{bad} of {} file(s) have problems", files.len());
        EXIT_FAILED
    } else {
        EXIT_OK
    }
}

fn hazards_cmd(files: &[PathBuf], site: Option<&Path>, tests: Option<&Path>, json: bool) -> u8 {
    let (trace, problems) = match hazards::trace(files, site, tests, &registry()) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("hazards: {e}");
            return EXIT_INVALID;
        }
    };
    if json {
        match serde_json::to_string_pretty(&trace.json()) {
            Ok(s) => println!("{s}"),
            Err(e) => {
                eprintln!("cannot encode the trace: {e}");
                return EXIT_FAILED;
            }
        }
    } else {
        print!("{}", trace.text());
    }
    for d in &problems {
        eprint!("{d}");
    }
    if problems.is_empty() {
        EXIT_OK
    } else {
        eprintln!("{} file(s) have problems: their guards are not traced", problems.len());
        EXIT_FAILED
    }
}

fn skills(json: bool) -> u8 {
    let manifests = registry().manifests();
    if json {
        match serde_json::to_string_pretty(&report::manifest_json(&manifests)) {
            Ok(s) => println!("{s}"),
            Err(e) => {
                eprintln!("cannot encode the manifest: {e}");
                return EXIT_FAILED;
            }
        }
        return EXIT_OK;
    }
    print!("{}", report::manifest_text(&manifests));
    EXIT_OK
}

#[derive(clap::Args)]
struct RunArgs {
    /// Scenario (simulated world) to run against; default: the procedure's `scenario:`.
    #[arg(long)]
    scenario: Option<String>,
    /// Seed of every noise draw in the simulator (default: the scenario's own).
    #[arg(long)]
    seed: Option<u64>,
    /// Write the run report (JSON) here [default: out/<procedure>.report.json].
    #[arg(long)]
    report: Option<PathBuf>,
    /// Write every B-mode and Doppler frame the probe produced as PNG into this directory.
    #[arg(long, value_name = "DIR")]
    frames: Option<PathBuf>,
    /// With --frames: write a frame at most this often (simulated time), e.g. 500 ms.
    #[arg(long, value_name = "DURATION", requires = "frames")]
    frames_every: Option<String>,
    /// With --frames, against the in-process simulator: write the B-mode frames only, each with
    /// its true lumen mask beside it (`..._lumen.png`: 255 in a vessel's lumen, 128 where nothing
    /// can be seen, under a decoupled part of the face or in a bone's shadow, 0 elsewhere), its
    /// columns' coupling (`..._coupling.png`, one row, 255 coupled) and, on a phantom with a
    /// tumour, its mask (`..._tumor.png`, labelled as the lumen's): labelled frames for training
    /// and scoring a segmentation or a coupling classifier (tools/models/), from the truth.
    #[arg(long, requires = "frames")]
    labels: bool,
    /// Override a procedure parameter, e.g. --set contact_force=4.5N (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
    /// Tick period, with a unit.
    #[arg(long, default_value = "1 ms")]
    period: String,
    /// Stop the run after this much (simulated) time.
    #[arg(long, default_value = "3600 s")]
    max_time: String,
    /// Tick on the monotonic wall clock instead of simulated time.
    #[arg(long)]
    realtime: bool,
    /// Site limits file (default: config/site.yaml above the procedure).
    #[arg(long)]
    site: Option<PathBuf>,
    /// No progress line.
    #[arg(long, short)]
    quiet: bool,
    /// Record the run to this MCAP file (tree, blackboard, events, driver traffic, frames, report).
    /// Default for a site: set SONOTREE_RECORD_DIR and every run is recorded there.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// Serve the run live over the Foxglove WebSocket protocol on ADDR [default: 127.0.0.1:8765;
    /// port 0 picks a free one]: the channels of --record (B-mode and Doppler frames, /tf, force,
    /// tree status, blackboard, events), stamped with simulated time. In the Foxglove app: Open
    /// connection, Foxglove WebSocket, the URL printed. Binds where it is told: keep it on
    /// loopback unless the network is the rig's own.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = live::DEFAULT_ADDR)]
    live: Option<String>,
    /// With --live: before the first tick, wait this long for a client to subscribe (so that it
    /// sees the run from the start), e.g. 30 s; the run starts anyway when it has waited.
    #[arg(long, value_name = "DURATION", requires = "live")]
    live_wait: Option<String>,
    /// Where the devices are: `sim`, the simulator in this process (the scenario), or `ipc`,
    /// whatever driver processes serve the rig over iceoryx2 (e.g. `sonotree driver sim`).
    #[arg(long, value_enum, default_value_t = DriverKind::Sim)]
    drivers: DriverKind,
    /// With --drivers ipc: the rig's name, as its drivers serve it (sonotree/<rig>/...).
    #[arg(long, default_value = "local")]
    rig: String,
    /// With --drivers ipc: a stepped driver that does not answer a tick, or an arm that does not
    /// acknowledge a command, within this is taken as dead (its guards fire).
    #[arg(long, default_value = "100 ms")]
    reply_timeout: String,
    /// With --drivers ipc: iceoryx2 config file (e.g. a private root path and prefix for this
    /// rig); default: iceoryx2's lookup, config/iceoryx2.toml in the working directory first.
    #[arg(long, value_name = "FILE")]
    iceoryx2_config: Option<PathBuf>,
}

fn parse_overrides(set: &[String]) -> Result<Vec<(String, String)>, u8> {
    let mut overrides = vec![];
    for s in set {
        match s.split_once('=') {
            Some((k, v)) => overrides.push((k.trim().to_string(), v.trim().to_string())),
            None => {
                eprintln!("--set {s}: expected NAME=VALUE, e.g. --set contact_force=5N");
                return Err(EXIT_INVALID);
            }
        }
    }
    Ok(overrides)
}

fn replay_cmd(file: &Path, procedure: Option<&Path>, set: &[String], site: Option<&Path>) -> u8 {
    let Ok(set) = parse_overrides(set) else { return EXIT_INVALID };
    let buf = match std::fs::read(file) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("{}: {e}", file.display());
            return EXIT_INVALID;
        }
    };
    match replay::replay(&buf, &replay::ReplayArgs { procedure, set: &set, site }) {
        Ok(replay::Verdict::Identical { ticks }) => {
            println!("replay identical: {ticks} ticks, every node status and driver call as recorded");
            EXIT_OK
        }
        Ok(replay::Verdict::IdenticalUntilCut { last_complete, cut }) => {
            println!(
                "replay identical up to the cut: ticks 0 to {last_complete}, every node status and driver call as \
                 recorded; the recording is cut in tick {cut} or after it, so the replay ends at tick {last_complete}, \
                 the last complete one"
            );
            EXIT_OK
        }
        Ok(replay::Verdict::Differs { tick, message, .. }) => {
            println!("{message}");
            eprintln!("replay differs from the recording from tick {tick} on");
            EXIT_FAILED
        }
        Err(e) => {
            eprintln!("{}: {e}", file.display());
            EXIT_INVALID
        }
    }
}

/// Where a run is recorded: `--record`, else a new file under
/// `$SONOTREE_RECORD_DIR` (a site records every run by setting it).
/// The live server of `--live ADDR`, which must be an address with a port.
fn start_live(addr: &str, procedure: &str) -> Result<live::Live, u8> {
    let Ok(socket) = addr.parse::<std::net::SocketAddr>() else {
        eprintln!("--live {addr}: expected an address with a port, e.g. {}", live::DEFAULT_ADDR);
        return Err(EXIT_INVALID);
    };
    live::Live::start(socket, procedure).map_err(|e| {
        eprintln!("--live: {e}");
        EXIT_INVALID
    })
}

fn record_path(a: &RunArgs, procedure: &str) -> Option<PathBuf> {
    if let Some(p) = &a.record {
        return Some(p.clone());
    }
    let dir = std::env::var_os("SONOTREE_RECORD_DIR").filter(|d| !d.is_empty())?;
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    Some(PathBuf::from(dir).join(format!("{procedure}-{secs}-{}.mcap", std::process::id())))
}

/// One tick, with the driver calls it makes logged and written when recording.
fn step_recorded(
    runner: &mut Runner<Rig>,
    rig: &mut Rig,
    clock: &mut dyn Clock,
    rec: &mut Option<Recording>,
) -> Option<Outcome> {
    rec.as_ref().inspect(|r| r.begin());
    let stepped = runner.step(rig, clock);
    if let Some(r) = rec {
        r.end(runner);
    }
    stepped
}

/// A run being recorded or served live: the driver log, and where it goes.
struct Recording {
    log: sonotree_drivers::record::SharedLog,
    recorder: Option<recording::Recorder>,
    /// What a failure names: `--record FILE` or `--live`.
    what: String,
}

impl Recording {
    /// Log driver calls only while the runner works (not the progress line's or metrics' reads).
    fn begin(&self) {
        self.log.borrow_mut().enabled = true;
    }

    /// Write the tick the runner just ran. A recording that fails stops; the procedure does not.
    fn end(&mut self, runner: &Runner<Rig>) {
        let mut log = self.log.borrow_mut();
        log.enabled = false;
        let tick = runner.tick.saturating_sub(1);
        if let Some(r) = &mut self.recorder
            && let Err(e) = r.tick(runner, tick, tick as f64 * runner.period, &mut log.events)
        {
            eprintln!("{}: {e}; recording stopped", self.what);
            self.recorder = None;
        }
        // What the recorder did not take (it stopped) is dropped.
        log.events.clear();
    }
}

fn score_segmentation(
    dir: &Path,
    target: segmentation_score::Target,
    model: Option<&Path>,
    min_diameter: &str,
    json: Option<&Path>,
) -> u8 {
    let min_px = match parse_quantity(min_diameter) {
        Ok(q) if q.dim == Dim::PIXELS && q.si >= 0.0 => q.si,
        _ => {
            eprintln!("--min-diameter {min_diameter}: expected pixels, e.g. 20 px");
            return EXIT_INVALID;
        }
    };
    let scored = segmentation_score::score(dir, target, model, min_px).map(|frames| {
        let groups = segmentation_score::summarise(&frames);
        print!("{}", segmentation_score::table(&groups));
        serde_json::json!({ "model": model.map(|m| m.display().to_string()), "groups": groups, "frames": frames })
    });
    write_score("score-segmentation", scored, json)
}

/// A score's exit: its error, or its JSON written where `--json` says.
fn write_score(command: &str, scored: Result<serde_json::Value, String>, json: Option<&Path>) -> u8 {
    let doc = match scored {
        Ok(doc) => doc,
        Err(e) => {
            eprintln!("{command}: {e}");
            return EXIT_FAILED;
        }
    };
    if let Some(path) = json
        && let Err(e) = std::fs::write(path, format!("{doc:#}\n"))
    {
        eprintln!("--json {}: {e}", path.display());
        return EXIT_FAILED;
    }
    EXIT_OK
}

fn duration_arg(name: &str, text: &str) -> Result<f64, u8> {
    match parse_quantity(text) {
        Ok(q) if q.dim == Dim::TIME && q.si > 0.0 => Ok(q.si),
        _ => {
            eprintln!("--{name} {text}: expected a positive duration with a unit, e.g. 1 ms");
            Err(EXIT_INVALID)
        }
    }
}

fn run(file: &Path, a: &RunArgs) -> u8 {
    match run_inner(file, a) {
        Ok(code) | Err(code) => code,
    }
}

/// Set by Ctrl-C (SIGINT), SIGTERM or SIGHUP (what `kill`, `timeout` and
/// systemd send): the run loop stops the procedure safely.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

fn run_inner(file: &Path, a: &RunArgs) -> Result<u8, u8> {
    // A first signal stops the procedure safely (halt, cleanups, report);
    // a second one quits at once. Without a handler (it cannot be
    // installed twice) the signals keep their default.
    let _ = ctrlc::set_handler(|| {
        if INTERRUPTED.swap(true, Ordering::Relaxed) {
            std::process::exit(130);
        }
    });
    let period = duration_arg("period", &a.period)?;
    let max_time = duration_arg("max-time", &a.max_time)?;
    if a.labels && (a.drivers != DriverKind::Sim || a.realtime || record_path(a, "").is_some()) {
        eprintln!(
            "--labels reads the lumen masks from the simulator in this process: \
             run it with --drivers sim, without --realtime or --record (or SONOTREE_RECORD_DIR)"
        );
        return Err(EXIT_INVALID);
    }
    let overrides = parse_overrides(&a.set)?;
    let procedure = load(file, a.site.as_deref(), overrides.clone())?;
    procedure.warnings.iter().for_each(|w| eprintln!("{w}"));
    let ipc_rig = (a.drivers == DriverKind::Ipc).then_some(&a.rig);
    let (mut rig, scenario, seed, stepped, truth_link) = match ipc_rig {
        Some(name) => {
            let reply_timeout = duration_arg("reply-timeout", &a.reply_timeout)?;
            let c = driver::connect(
                name,
                &procedure.requires,
                reply_timeout,
                &procedure.limits,
                a.iceoryx2_config.as_deref(),
            )
            .map_err(|e| {
                eprintln!("{e}");
                EXIT_INVALID
            })?;
            (c.rig, None, None, c.stepped, c.truth)
        }
        None => {
            let scenario = a.scenario.clone().or_else(|| procedure.scenario.clone());
            let (rig, seed) = make_rig(scenario.as_deref(), file, a.seed, a.realtime)?;
            (rig, scenario, seed, true, None)
        }
    };
    // Where the metrics read the truth: the simulator behind the rig, or the
    // mirror of a simulator in another process. Never given to the skills.
    let mut truth = metrics::TruthSource::new(truth_link, stepped);
    let have = rig.drivers.capabilities();
    let missing: Vec<&str> = procedure.requires.iter().map(String::as_str).filter(|r| !have.contains(r)).collect();
    if !missing.is_empty() {
        eprintln!(
            "{}: the procedure requires {} but the rig{} provides {}",
            file.display(),
            missing.join(", "),
            scenario.as_deref().map(|s| format!(" of scenario '{s}'")).unwrap_or_default(),
            if have.is_empty() { "no devices".to_string() } else { have.join(", ") }
        );
        return Err(EXIT_INVALID);
    }

    let sha = report::sha256_hex(procedure.source.as_bytes());
    let name = procedure.name.clone();
    let record_file = record_path(a, &name);
    // The arguments first: a bad one starts no server.
    let live_wait = a.live_wait.as_deref().map(|w| duration_arg("live-wait", w)).transpose()?;
    let live = a.live.as_deref().map(|addr| start_live(addr, &name)).transpose()?;
    let mut rec = if record_file.is_some() || live.is_some() {
        let recording = sonotree_drivers::record::RecordingDrivers::new(rig.drivers);
        let log = recording.log();
        let info = recording::RunInfo {
            procedure: &name,
            procedure_file: &file.display().to_string(),
            procedure_text: &procedure.source,
            procedure_sha256: &sha,
            scenario: scenario.as_deref(),
            seed,
            period_s: period,
            max_time_s: max_time,
            overrides: &overrides,
            data_files: &procedure.data_files,
        };
        let what = match &record_file {
            Some(path) => format!("--record {}", path.display()),
            None => "--live".to_string(),
        };
        let to = recording::Outputs { file: record_file.as_deref(), live };
        let recorder = match recording::Recorder::create(to, &info, recording.description(), &procedure.tree) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("{what}: {e}");
                return Err(EXIT_INVALID);
            }
        };
        if let Some(view) = &recorder.live {
            eprintln!("live: {} (Foxglove: Open connection, Foxglove WebSocket)", view.url);
            if let Some(wait) = live_wait {
                eprintln!("live: waiting up to {wait} s for a client to subscribe");
                if !view.wait_for_subscriber(std::time::Duration::from_secs_f64(wait)) {
                    eprintln!("live: no client subscribed; starting the run");
                }
            }
        }
        rig = Rig::new(Box::new(recording));
        Some(Recording { log, recorder: Some(recorder), what })
    } else {
        None
    };
    let params = procedure.params.clone();
    let force_limit = procedure.limits.get("max_force").map(|q| q.si);
    let mut runner = Runner::new(procedure, period);
    // Free-running drivers keep their own time: the engine ticks on the wall clock with them.
    let mut clock: Box<dyn Clock> =
        if a.realtime || !stepped { Box::new(MonotonicClock::default()) } else { Box::new(SimClock) };
    let wall = Instant::now();
    let mut progress = Progress::new(!a.quiet);
    let mut metrics = metrics::Metrics::new(force_limit);
    let frames_every_s = a.frames_every.as_deref().map(|d| duration_arg("frames-every", d)).transpose()?.unwrap_or(0.0);
    let mut dump = match &a.frames {
        Some(dir) => match frames::FrameDump::new(dir, frames_every_s, a.labels) {
            Ok(d) => Some(d),
            Err(e) => {
                eprintln!("--frames {}: {e}", dir.display());
                return Err(EXIT_INVALID);
            }
        },
        None => None,
    };
    if a.realtime {
        raise_to_realtime_priority();
    }
    // Tick k sees the world at k periods: tick, then advance the world.
    let outcome = loop {
        if let Some(o) = step_recorded(&mut runner, &mut rig, clock.as_mut(), &mut rec) {
            break o;
        }
        metrics.observe(runner.now(), &runner.procedure.tree.bb, truth.read(&rig));
        rig.drivers.step(period);
        let stop = if runner.now() >= max_time {
            Some(Outcome::TimedOut)
        } else if INTERRUPTED.load(Ordering::Relaxed) {
            eprintln!(
                "\ninterrupted: halting the tree and running its cleanups (Ctrl-C or the signal again to quit at once)"
            );
            Some(Outcome::Interrupted)
        } else {
            None
        };
        if let Some(reason) = stop {
            rec.as_ref().inspect(|r| r.begin());
            runner.stop(&mut rig, reason.clone());
            // Let halted cleanups (e.g. a retract in `finally`) finish.
            let mut extra = 0;
            let o = loop {
                if let Some(o) = step_recorded(&mut runner, &mut rig, clock.as_mut(), &mut rec) {
                    break o;
                }
                metrics.observe(runner.now(), &runner.procedure.tree.bb, truth.read(&rig));
                rig.drivers.step(period);
                extra += 1;
                if extra > (60.0 / period) as u64 {
                    // A cleanup that has not ended in a minute will not: stop it.
                    eprintln!("cleanups still running after 60 s: aborting them");
                    runner.abort(&mut rig, reason.clone());
                    break reason;
                }
            };
            break o;
        }
        if let Some(d) = &mut dump
            && let Err(e) = d.capture(&mut rig, runner.now())
        {
            // Losing the picture must not stop a procedure: say so, carry on.
            eprintln!("--frames: {e}; no more frames are written");
            dump = None;
        }
        if progress.due(&runner) {
            let readings = match sonotree_skills::safety::contact_force_n(&mut rig) {
                Ok(f) => format!("force={f:5.2} N"),
                Err(_) => String::new(),
            };
            progress.show(&runner, wall, &readings);
        }
    };
    if let Some(d) = &dump {
        eprintln!("{} frames written to {}", d.written, a.frames.as_deref().unwrap_or(Path::new(".")).display());
    }
    progress.finish();
    metrics.observe_end(runner.now(), &runner.procedure.tree.bb, truth.read_end(&rig));
    if let Some(line) = truth.summary() {
        eprintln!("{line}");
    }
    let tick_timing = clock.timing();
    if let Some(t) = &tick_timing {
        eprintln!("{}", report::describe_timing(t, period));
    }
    let wall_s = wall.elapsed().as_secs_f64();

    for e in runner.guard_events() {
        eprintln!("guard event: {}", report::describe_event(e));
    }
    if let Some(line) = driver::summary(&rig) {
        eprintln!("{line}");
    }
    let (metric_values, series) = metrics.finish(&runner.procedure.tree.bb);
    let rep = report::Report {
        procedure: name,
        procedure_file: file.display().to_string(),
        procedure_sha256: sha,
        data_files: runner.procedure.data_files.clone(),
        scenario,
        seed,
        outcome: outcome.clone(),
        sim_time_s: runner.now(),
        wall_time_s: wall_s,
        ticks: runner.tick,
        period_s: period,
        params,
        guard_events: runner.guard_events().cloned().collect(),
        // Where off-thread work landed is for replay (the recording has it), not for readers.
        events: runner.events.iter().filter(|e| e.kind != EventKind::WorkLanded).cloned().collect(),
        metrics: metric_values,
        series,
        driver_messages: driver::messages(&rig),
        tick_timing,
    };
    // Before the report file, whose failure returns early.
    if let Some(Recording { recorder: Some(r), what, .. }) = rec {
        let json = serde_json::to_value(&rep).unwrap_or_else(|e| serde_json::json!({ "error": e.to_string() }));
        match (r.finish(runner.now(), &json), &record_file) {
            (Ok(n), Some(path)) => eprintln!("recording written to {} ({n} messages)", path.display()),
            (Ok(n), None) => eprintln!("live: {n} messages served"),
            (Err(e), Some(_)) => eprintln!("{what}: {e}; the file holds the run up to its last complete chunk"),
            (Err(e), None) => eprintln!("{what}: {e}"),
        }
    }
    // Every run leaves its report, even without --report.
    let path = a.report.clone().unwrap_or_else(|| {
        // The name comes from the file: keep it to a plain file name.
        let safe: String =
            rep.procedure.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect();
        PathBuf::from("out").join(format!("{safe}.report.json"))
    });
    let written = report::write(&path, &rep);
    match &written {
        Ok(()) => eprintln!("report written to {}", path.display()),
        Err(e) => eprintln!("cannot write the report to {}: {e}", path.display()),
    }
    if let (Some(c), Some(over_mm)) = (
        rep.metrics.get("tracking_coverage").and_then(|v| v.as_f64()),
        rep.metrics.get("tracking_coverage_over_mm").and_then(|v| v.as_f64()),
    ) {
        // Of the length scanned, which a run that stopped early says is short.
        eprintln!("coverage: {:.1} % of the {over_mm:.0} mm scanned with a confident fix", 100.0 * c);
    }
    // Last, where a reader looks: how the run ended and why.
    eprintln!(
        "{}",
        report::outcome_line(
            &outcome,
            &runner.events,
            &runner.procedure.tree.cleanup_nodes(),
            runner.now(),
            runner.tick
        )
    );
    if written.is_err() {
        return Err(EXIT_FAILED);
    }
    Ok(match outcome {
        Outcome::Success => EXIT_OK,
        Outcome::Failure | Outcome::TimedOut | Outcome::Interrupted => EXIT_FAILED,
        Outcome::Aborted { .. } => EXIT_GUARD,
    })
}

/// The rig for a scenario (a name under scenarios/ found from the procedure's
/// directory upwards, or a path): none means no devices (built-in leaves only).
/// Returns the rig and the seed in force.
/// `--realtime`: the control thread (this one) runs under SCHED_FIFO, so
/// that the simulator's render thread and the perception workers, which
/// keep the normal policy (they were started before), never delay a tick.
/// Without the privilege (no CAP_SYS_NICE, no rtprio limit) the run goes on
/// at the normal policy and says so.
fn raise_to_realtime_priority() {
    use thread_priority::{RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy};
    let fifo = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    // Priority 50 of 1-99: above the other threads, below the kernel's own.
    let priority = ThreadPriority::Crossplatform(50u8.try_into().unwrap_or_default());
    if let Err(e) = thread_priority::set_thread_priority_and_policy(thread_priority::thread_native_id(), priority, fifo)
    {
        eprintln!(
            "--realtime: the control thread keeps the normal scheduling policy ({e:?}): ticks may start late under load"
        );
    }
}

/// The rig of a scenario's simulated world. In `realtime` the probe renders
/// its frames on a thread of its own, as a scanner does, so that no tick
/// waits for a picture.
fn make_rig(
    scenario: Option<&str>,
    procedure: &Path,
    seed: Option<u64>,
    realtime: bool,
) -> Result<(Rig, Option<u64>), u8> {
    let Some(name) = scenario else { return Ok((NoDevices::rig(), seed)) };
    let start = procedure.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    match sonotree_drivers::sim::world_from_name(name, start, seed) {
        Ok(mut world) => {
            if realtime && let Err(e) = world.render_frames_on_thread() {
                eprintln!("--realtime: cannot start the simulator's render thread: {e}");
                return Err(EXIT_INVALID);
            }
            let seed = world.spec().seed;
            Ok((Rig::new(Box::new(world)), Some(seed)))
        }
        Err(d) => {
            eprint!("{d}");
            eprintln!("scenario '{name}' could not be loaded");
            Err(EXIT_INVALID)
        }
    }
}

/// The progress line: simulated time, the running node, events so far.
struct Progress {
    enabled: bool,
    tty: bool,
    last: Option<Instant>,
    last_sim_print: f64,
}

impl Progress {
    fn new(enabled: bool) -> Self {
        Progress { enabled, tty: std::io::stderr().is_terminal(), last: None, last_sim_print: 0.0 }
    }

    /// On a terminal: redraw 5 times a second. In a log: a line every 10 s simulated.
    fn due(&self, r: &Runner<Rig>) -> bool {
        self.enabled
            && if self.tty {
                self.last.is_none_or(|t| t.elapsed().as_secs_f64() > 0.2)
            } else {
                r.now() - self.last_sim_print >= 10.0
            }
    }

    fn show(&mut self, r: &Runner<Rig>, wall: Instant, readings: &str) {
        self.last = Some(Instant::now());
        self.last_sim_print = r.now();
        let speed = r.now() / wall.elapsed().as_secs_f64().max(1e-9);
        let head = format!(
            "t={:8.3} s  x{:<7.1} ticks={:<8} {readings}  guard events={}  ",
            r.now(),
            speed,
            r.tick,
            r.guard_events().count(),
        );
        let path = r.active_path();
        let mut err = std::io::stderr().lock();
        if self.tty {
            // One terminal line: the path's tail, where the running skill is named.
            let room = TTY_LINE.saturating_sub(head.chars().count());
            let _ = write!(err, "\r\x1b[K{head}{}", path_tail(path, room));
        } else {
            let _ = writeln!(err, "{head}{path}");
        }
    }

    /// Ends the redrawn line; the outcome is the run's last line.
    fn finish(&self) {
        if self.enabled && self.tty {
            eprintln!();
        }
    }
}

/// Characters of the progress line on a terminal.
const TTY_LINE: usize = 160;

/// The end of a node path in at most `room` characters: whole segments,
/// after an ellipsis when some were left off (the last segment alone, cut,
/// if even that is too long).
fn path_tail(path: &str, room: usize) -> String {
    if path.chars().count() <= room {
        return path.to_string();
    }
    let mut tail = String::new();
    for segment in path.rsplit('/') {
        let grown = if tail.is_empty() { segment.to_string() } else { format!("{segment}/{tail}") };
        if grown.chars().count() + 2 > room {
            break;
        }
        tail = grown;
    }
    if tail.is_empty() {
        return path.chars().rev().take(room).collect::<Vec<_>>().into_iter().rev().collect();
    }
    format!("…/{tail}")
}

#[cfg(test)]
mod tests {
    use super::path_tail;

    #[test]
    fn a_long_node_path_keeps_its_end_where_the_running_skill_is_named() {
        let path = "tree/finally/do/sequence[2]/parallel[5]/sequence[2]/guard/do/reactive_sequence[3]/align_centerline";
        assert_eq!(path_tail(path, 200), path);
        assert_eq!(path_tail(path, 40), "…/reactive_sequence[3]/align_centerline");
        assert_eq!(path_tail(path, 20), "…/align_centerline");
        assert_eq!(path_tail(path, 8), "nterline", "the last segment alone, cut");
        assert_eq!(path_tail("", 8), "");
    }
}
