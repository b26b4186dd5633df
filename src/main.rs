//! The `course-check` command: a thin layer of flags over the library.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Parser, Subcommand, ValueEnum};

use course_check::config::{Break, LossSpace, RunConfig};
use std::sync::Arc;

use course_check::exercises;
use course_check::progress::{self, RunProgress};
use course_check::{chapter, fetch, pipeline, verify, wallclock};
use mujoco_rs::prelude::MjModel;

#[derive(Parser)]
#[command(name = "course-check", version, about = "Proves a robotics course chapter is true.")]
struct Cli {
    /// The course to work on (default: the nearest folder with course.toml at or above the
    /// working directory).
    #[arg(long, global = true, env = "COURSE_CHECK_ROOT", value_name = "DIR")]
    root: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

/// The course root, looked up the first time a command needs it: a `run` with `--cache` and
/// `--out` works anywhere.
struct Course {
    flag: Option<PathBuf>,
    found: std::cell::OnceCell<PathBuf>,
}

impl Course {
    fn root(&self) -> Result<&std::path::Path> {
        if let Some(r) = self.found.get() {
            return Ok(r);
        }
        let r = course_check::root::find(self.flag.as_deref())?;
        Ok(self.found.get_or_init(|| r))
    }

    /// `flag`, or `<root>/out/<name>`.
    fn out(&self, flag: &Option<PathBuf>, name: &str) -> Result<PathBuf> {
        match flag {
            Some(p) => Ok(p.clone()),
            None => Ok(self.root()?.join("out").join(name)),
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Fetch and verify the SO-101 model into the cache.
    Fetch(ModelArgs),
    /// Run the chapter's loop once: record, train, deploy, evaluate, report.
    Run {
        #[command(flatten)]
        model: ModelArgs,
        #[command(flatten)]
        config: ConfigArgs,
        /// Output folder for the dataset, the policy, metrics.json and rollouts.json
        /// [default: <course root>/out/run].
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        output: OutputArgs,
        #[command(flatten)]
        sources: SourceArgs,
    },
    /// Verify every claim of chapter 5.8 over seeds; exits non-zero if a claim fails.
    #[command(name = "ch5.8")]
    Ch58(Ch58Args),
    /// Join the folders of `ch5.8 --shard I/N` runs into one report, judged over every seed.
    Merge {
        /// The shards' --out folders.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        /// Where the joined report goes [default: <course root>/out/ch5.8].
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long, hide = true)]
        registry: Option<PathBuf>,
    },
    /// Check the code regions the chapter shows against their fingerprints.
    Regions {
        /// Regenerate the lock file from the sources.
        #[arg(long)]
        write: bool,
    },
    /// Measure one default run per stage next to the hardware's floors.
    Bench {
        #[command(flatten)]
        model: ModelArgs,
        /// [default: <course root>/out/bench]
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also time `course-check ch5.8` over these seeds (e.g. 0,1,2,3,4).
        #[arg(long, value_delimiter = ',')]
        check_seeds: Vec<u64>,
    },
    /// Render the chapter page to one self-contained HTML file.
    Page {
        /// The chapter (only ch5.8 exists).
        chapter: String,
        /// Folder to write the page into [default: <course root>/site].
        #[arg(long)]
        out: Option<PathBuf>,
        /// The folder `course-check ch5.8 --out` wrote (report.json, seed-N/rollouts.json)
        /// [default: <course root>/out/ch5.8].
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Exercise 1, predict then run: how do the clone, no-op and random rates order?
    Ex1(PredictArgs),
    /// Exercise 2, predict then run: what does --break obs_swap do to success and loss?
    Ex2(PredictArgs),
    /// Exercise 3, code completion: write the scripted expert, then close the loop with it.
    Ex3(Ex3Args),
    /// Work with LeRobotDataset v3.0 folders.
    #[command(subcommand)]
    Dataset(DatasetCommand),
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Validate a dataset against the v3.0 format, one line per finding; exits 1 on errors.
    Check {
        /// The dataset root (holding meta/ and data/).
        dir: PathBuf,
    },
}

#[derive(Args, Clone)]
struct PredictArgs {
    /// Commit to an answer (A, B or C); the run and the answer are revealed only then.
    #[arg(long, value_name = "LETTER")]
    predict: Option<String>,
    /// Show a hint with the question (reveals nothing).
    #[arg(long)]
    hint: bool,
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    config: ConfigArgs,
}

#[derive(Args, Clone)]
struct Ex3Args {
    /// Print the hint.
    #[arg(long, conflicts_with_all = ["reset", "solution"])]
    hint: bool,
    /// Check this file instead of your copy, out/exercises/ch5.8/ex3_expert.rs.
    #[arg(long, value_name = "PATH")]
    file: Option<PathBuf>,
    /// Restore the chapter's stub in your copy, after keeping a backup under
    /// out/exercises/ch5.8/backup/.
    #[arg(long, conflicts_with = "solution")]
    reset: bool,
    /// Run every check on the reference solution (for CI and authors).
    #[arg(long, conflicts_with = "file")]
    solution: bool,
    /// Check again on every save of the file, until it passes.
    #[arg(long, conflicts_with_all = ["reset", "solution", "hint"])]
    watch: bool,
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    config: ConfigArgs,
}

#[derive(Args)]
struct Ch58Args {
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    config: ConfigArgs,
    /// Seeds to verify the claims on, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2,3,4")]
    seeds: Vec<u64>,
    /// Hardware tier for wallclock.csv (default: detected).
    #[arg(long)]
    tier: Option<String>,
    /// Output folder for report.json and each run [default: <course root>/out/ch5.8].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Runs in parallel (default: one per core).
    #[arg(long)]
    jobs: Option<usize>,
    /// After the check, write this tier's row of chapters/ch5.8_real_loop/wallclock.csv.
    #[arg(long)]
    record_wallclock: bool,
    /// Run only this machine's share of the seeds (e.g. 2/3, for a CI matrix) and write
    /// shard.json; join the shards with `course-check merge`.
    #[arg(long, value_name = "I/N", conflicts_with = "record_wallclock")]
    shard: Option<verify::Shard>,
    /// Another claims registry (for testing the checker itself).
    #[arg(long, hide = true)]
    registry: Option<PathBuf>,
}

#[derive(Args, Clone, Default)]
struct SourceArgs {
    /// Train on this LeRobotDataset v3.0 instead of recording one (e.g. a real SO-101 recorded
    /// with lerobot-record, state only); its state and action must fit the environment.
    #[arg(long, value_name = "DIR", conflicts_with = "policy")]
    dataset: Option<PathBuf>,
    /// Skip recording and training: deploy this exported policy (bc_policy.onnx) through tract.
    #[arg(long, value_name = "FILE.onnx")]
    policy: Option<PathBuf>,
    /// Also write a Rerun recording: the training loss per step (policy/loss/train) and every
    /// evaluated rollout of the clone and the obs_swap clone.
    #[arg(long, value_name = "FILE.rrd", conflicts_with = "policy")]
    rerun: Option<PathBuf>,
}

#[derive(Args, Clone, Copy)]
struct OutputArgs {
    /// No progress on stderr.
    #[arg(long, short)]
    quiet: bool,
    /// Print the final metrics.json to stdout (and nothing else there), for scripts.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Clone)]
struct ModelArgs {
    /// Cache folder for the model files [default: <course root>/cache/menagerie].
    #[arg(long)]
    cache: Option<PathBuf>,
    /// A local copy of the Menagerie, or an http(s) mirror of it, instead of the CDN.
    #[arg(long, env = "COURSE_CHECK_MIRROR")]
    mirror: Option<String>,
    /// Git ref of google-deepmind/mujoco_menagerie to fetch.
    #[arg(long, default_value = fetch::DEFAULT_REF)]
    menagerie_ref: String,
}

#[derive(Clone, Copy, ValueEnum)]
enum BreakArg {
    /// Feed the deployed clone box_x and box_y in swapped order.
    #[value(name = "obs_swap", alias = "obs-swap")]
    ObsSwap,
}

#[derive(Clone, Copy, ValueEnum)]
enum LossArg {
    Normalised,
    Raw,
}

const DEFAULTS: RunConfig = RunConfig::DEFAULT;

#[derive(Args, Clone)]
/// The chapter's numbers as flags; their defaults are `RunConfig::default()`, stated once.
struct ConfigArgs {
    #[arg(long, default_value_t = DEFAULTS.seed)]
    seed: u64,
    /// Demonstrations to record.
    #[arg(long, default_value_t = DEFAULTS.demos)]
    demos: usize,
    /// Control steps per episode (recorded and evaluated).
    #[arg(long, default_value_t = DEFAULTS.steps)]
    steps: usize,
    #[arg(long, default_value_t = DEFAULTS.epochs)]
    epochs: usize,
    #[arg(long, default_value_t = DEFAULTS.batch_size)]
    batch_size: usize,
    #[arg(long, default_value_t = DEFAULTS.lr)]
    lr: f64,
    #[arg(long, default_value_t = DEFAULTS.hidden_dim)]
    hidden_dim: usize,
    /// Held-out placements to evaluate on.
    #[arg(long, default_value_t = DEFAULTS.eval_episodes)]
    eval_episodes: usize,
    /// Success: final tip-to-box distance below this, in metres.
    #[arg(long, default_value_t = DEFAULTS.success_tol)]
    success_tol: f64,
    /// Space of the behaviour-cloning MSE.
    #[arg(long, value_enum, default_value = "normalised")]
    loss: LossArg,
    /// Break the loop the way hardware does.
    #[arg(long = "break", value_enum)]
    break_: Option<BreakArg>,
    /// libtorch threads for training. Results repeat bit for bit at a fixed count.
    #[arg(long, default_value_t = DEFAULTS.torch_threads)]
    torch_threads: usize,
}

impl ConfigArgs {
    fn to_config(&self) -> RunConfig {
        RunConfig {
            seed: self.seed,
            demos: self.demos,
            steps: self.steps,
            epochs: self.epochs,
            batch_size: self.batch_size,
            lr: self.lr,
            hidden_dim: self.hidden_dim,
            eval_episodes: self.eval_episodes,
            success_tol: self.success_tol,
            loss: match self.loss {
                LossArg::Normalised => LossSpace::Normalised,
                LossArg::Raw => LossSpace::Raw,
            },
            break_: self.break_.map(|BreakArg::ObsSwap| Break::ObsSwap),
            torch_threads: self.torch_threads,
        }
    }
}

impl ModelArgs {
    fn cache(&self, course: &Course) -> Result<PathBuf> {
        match &self.cache {
            Some(c) => Ok(c.clone()),
            None => Ok(fetch::default_cache(course.root()?)),
        }
    }

    fn spec(&self, course: &Course) -> Result<exercises::ModelSpec> {
        Ok(exercises::ModelSpec {
            cache: Some(self.cache(course)?),
            mirror: self.mirror.clone(),
            menagerie_ref: self.menagerie_ref.clone(),
        })
    }

    fn load(&self, course: &Course) -> Result<(Arc<MjModel>, fetch::FetchReport)> {
        self.load_watched(course, &mut |_, _, _| {})
    }

    fn load_watched(
        &self,
        course: &Course,
        on_file: &mut dyn FnMut(usize, usize, &str),
    ) -> Result<(Arc<MjModel>, fetch::FetchReport)> {
        let cache = self.cache(course)?;
        fetch::fetch_and_load_watched(Some(&cache), self.mirror.as_deref(), &self.menagerie_ref, on_file)
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let course = Course { flag: cli.root, found: std::cell::OnceCell::new() };
    match dispatch(&course, cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn dispatch(course: &Course, command: Command) -> Result<ExitCode> {
    match command {
        Command::Fetch(model) => {
            let (_, report) = model.load(course)?;
            println!(
                "{}: {} verified, {} fetched, {} repaired; MuJoCo compiles it (nu = 6, nq = 13)",
                report.model_dir.display(),
                report.verified.len(),
                report.fetched.len(),
                report.repaired.len()
            );
            for f in &report.repaired {
                println!("  repaired {f} (was corrupt in the cache)");
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Ch58(args) => ch58(course, args),
        Command::Bench { model, out, check_seeds } => {
            let out = course.out(&out, "bench")?;
            let (scene, _) = model.load(course)?;
            print!(
                "{}",
                course_check::bench::bench(course.root()?, &scene, &model.menagerie_ref, &out.join("run"))?
            );
            if !check_seeds.is_empty() {
                print!(
                    "{}",
                    course_check::bench::bench_check(
                        &scene,
                        &model.menagerie_ref,
                        &out,
                        &chapter::registry_path(course.root()?),
                        &check_seeds
                    )?
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Regions { write } => regions(course.root()?, write),
        Command::Merge { shards, out, registry } => {
            let out = course.out(&out, "ch5.8")?;
            let registry = match registry {
                Some(r) => r,
                None => chapter::registry_path(course.root()?),
            };
            let report = verify::merge(&shards, &registry, &out)?;
            print!("{}", chapter::table(&report));
            println!("wrote {} from {} shards", out.join("report.json").display(), shards.len());
            Ok(verdict(&report))
        }
        Command::Page { chapter, out, report } => {
            let root = course.root()?;
            let out = out.unwrap_or_else(|| root.join("site"));
            page(root, &chapter, &out, &course.out(&report, "ch5.8")?)
        }
        Command::Run { model, config, out, output, sources } => {
            run(course, &model, &config, &out, output, &sources)
        }
        Command::Ex1(args) => predict_alias(course, "ex1", args),
        Command::Ex2(args) => predict_alias(course, "ex2", args),
        Command::Dataset(DatasetCommand::Check { dir }) => dataset_check(&dir),
        Command::Ex3(args) => {
            let mut req = exercises::Request::new(args.model.spec(course)?, args.config.to_config());
            (req.hint, req.reset, req.solution, req.watch, req.file) =
                (args.hint, args.reset, args.solution, args.watch, args.file);
            exercise_alias(course, "ex3", req)
        }
    }
}

fn run(
    course: &Course,
    model: &ModelArgs,
    config: &ConfigArgs,
    out: &Option<PathBuf>,
    output: OutputArgs,
    sources: &SourceArgs,
) -> Result<ExitCode> {
    let cfg = config.to_config();
    cfg.validate()?;
    let out = course.out(out, "run")?;
    let mut shown = RunProgress::new(progress::Mode::detect(output.quiet || output.json));
    shown.begin("Fetch");
    let t = std::time::Instant::now();
    let (scene, _) = model.load_watched(course, &mut |done, total, path| shown.file(done, total, path))?;
    let fetch_s = t.elapsed().as_secs_f64();
    let on_event = &mut |e| shown.event(e);
    let (r, menagerie) = (&model.menagerie_ref, &scene);
    let metrics = match (&sources.policy, &sources.dataset) {
        (Some(file), _) => pipeline::run_policy_file(&cfg, menagerie, r, &out, file, on_event),
        (None, data) => {
            let mut expert = |x: f64, y: f64| Ok(course_check::expert::target(x, y));
            let data = match data {
                Some(dir) => pipeline::Data::Dataset(dir),
                None => pipeline::Data::Record(&mut expert),
            };
            let extras = pipeline::Extras { rerun: sources.rerun.as_deref() };
            pipeline::run_from(&cfg, menagerie, r, &out, data, extras, on_event).map(|o| o.metrics)
        }
    };
    shown.finish();
    let m = &metrics?;
    if output.json {
        println!("{}", serde_json::to_string_pretty(m)?);
        return Ok(ExitCode::SUCCESS);
    }
    let ci = |c: [f64; 2]| format!("[{:.2}, {:.2}]", c[0], c[1]);
    println!(
        "seed {}: clone {:.3} {}  no-op {:.3} {}  random {:.3} {}  (95% intervals over {} episodes)",
        cfg.seed,
        m.rates.clone,
        ci(m.ci95.clone_success_ci95),
        m.rates.noop,
        ci(m.ci95.noop_success_ci95),
        m.rates.random,
        ci(m.ci95.random_success_ci95),
        m.eval_episodes
    );
    let loss = if m.final_loss.is_nan() {
        "no training".to_string()
    } else {
        format!("final training loss {:.3e} (bits {})", m.final_loss, m.final_loss_bits)
    };
    println!("  obs_swap clone {:.3}, expert {:.3}; {loss}", m.rates.obs_swap_clone, m.rates.expert);
    let s = |k: &str| m.seconds.get(k).copied().unwrap_or(0.0);
    println!(
        "seconds: fetch {fetch_s:.2}  record {:.2}  train {:.2}  eval {:.2}  total {:.2}; wrote {}",
        s("record"),
        s("train"),
        s("eval"),
        s("total"),
        out.join("metrics.json").display()
    );
    if let Some(file) = &m.policy_file {
        println!("deployed {file} as it is: nothing was recorded or trained");
    }
    if let Some(rrd) = &sources.rerun {
        println!("wrote {} (open it with: rerun {})", rrd.display(), rrd.display());
    }
    if cfg.break_.is_some() && m.policy_file.is_none() && m.trained_on.is_none() {
        compare_with_clean(course, model, &cfg, m, output)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// A broken run means something next to a clean one: the same settings without the break,
/// from the course's run cache (reused when ex2 or an earlier run made it), side by side.
fn compare_with_clean(
    course: &Course,
    model: &ModelArgs,
    cfg: &RunConfig,
    broken: &course_check::report::Metrics,
    output: OutputArgs,
) -> Result<()> {
    let cache = exercises::runs::RunCache::new(course.root()?);
    let clean_cfg = RunConfig { break_: None, ..cfg.clone() };
    let spec = model.spec(course)?;
    let mut lazy = exercises::LazyModel::new(&spec);
    let mut log: Box<dyn std::io::Write> =
        if output.quiet { Box::new(std::io::sink()) } else { Box::new(std::io::stderr()) };
    let clean =
        exercises::runs::cached_or_run(&cache, &clean_cfg, &mut lazy, &mut log, "clean run to compare")?;
    println!();
    println!("--break obs_swap next to a clean run of seed {} ({}):", cfg.seed, cache.show(&clean.dir));
    print!("{}", course_check::report::break_comparison(&clean.metrics, broken));
    Ok(())
}

fn ch58(course: &Course, args: Ch58Args) -> Result<ExitCode> {
    let jobs = args.jobs.unwrap_or_else(wallclock::cores).max(1);
    let base = RunConfig { seed: 0, ..args.config.to_config() };
    base.validate()?;
    let (detected, tier) = match &args.tier {
        Some(t) => (false, t.clone()),
        None => (true, wallclock::detect_tier()),
    };
    eprintln!(
        "chapter 5.8: seeds {:?}, {jobs} jobs, tier {tier}{}",
        args.seeds,
        if detected { " (detected; set with --tier)" } else { "" }
    );
    let out = course.out(&args.out, "ch5.8")?;
    let registry = match &args.registry {
        Some(r) => r.clone(),
        None => chapter::registry_path(course.root()?),
    };
    let (model, _) = args.model.load(course)?;
    let opts = verify::VerifyOptions {
        seeds: args.seeds.clone(),
        jobs,
        base: base.clone(),
        out: out.clone(),
        registry,
        tier: tier.clone(),
        menagerie_ref: args.model.menagerie_ref.clone(),
        progress: true,
        time_one_run_alone: args.record_wallclock,
    };
    if let Some(shard) = args.shard {
        let part = verify::verify_shard(&model, &opts, shard)?;
        let seeds: Vec<u64> = part.per_seed.iter().map(|f| f.seed).collect();
        println!(
            "shard {}/{}: measured seeds {seeds:?} of {:?} in {:.1} s; wrote {}",
            shard.index,
            shard.count,
            part.seeds,
            part.seconds["wall"],
            out.join("shard.json").display()
        );
        println!("join every shard's folder with: course-check merge DIR...");
        return Ok(ExitCode::SUCCESS);
    }
    let report = verify::verify(&model, &opts)?;
    print!("{}", chapter::table(&report));
    println!("wrote {}", out.join("report.json").display());
    if args.record_wallclock {
        let root = course.root()?;
        let row = chapter::wallclock_row(root, &report)?;
        let path = chapter::wallclock_path(root);
        let secs = row.wall_seconds;
        wallclock::record(&path, row)?;
        println!("recorded {tier}: {secs:.2} s for one default run in {}", path.display());
    }
    Ok(verdict(&report))
}

/// Exit 0 when every gating claim held; otherwise one line per failed claim and exit 1.
fn verdict(report: &verify::Report) -> ExitCode {
    if report.passed {
        return ExitCode::SUCCESS;
    }
    for line in chapter::failures(report) {
        eprintln!("{line}");
    }
    ExitCode::from(1)
}

fn regions(root: &std::path::Path, write: bool) -> Result<ExitCode> {
    let outcome = chapter::check_regions(root, write)?;
    for line in &outcome.lines {
        println!("{line}");
    }
    if outcome.ok {
        Ok(ExitCode::SUCCESS)
    } else {
        for p in &outcome.problems {
            eprintln!("error: {p}");
        }
        Ok(ExitCode::from(1))
    }
}

fn page(
    root: &std::path::Path,
    chapter_name: &str,
    out: &std::path::Path,
    report: &std::path::Path,
) -> Result<ExitCode> {
    let path = chapter::render_page(root, chapter_name, out, report)?;
    println!("wrote {}", path.display());
    Ok(ExitCode::SUCCESS)
}

fn predict_alias(course: &Course, name: &str, args: PredictArgs) -> Result<ExitCode> {
    let mut req = exercises::Request::new(args.model.spec(course)?, args.config.to_config());
    (req.predict, req.hint) = (args.predict, args.hint);
    exercise_alias(course, name, req)
}

/// `ex1`..`ex3` are `exercise ch5.8 exN`; their messages name the alias the learner typed.
fn exercise_alias(course: &Course, name: &str, mut req: exercises::Request) -> Result<ExitCode> {
    let chapter = chapter::find(course.root()?, "ch5.8")?;
    req.command = Some(format!("course-check {name}"));
    let ctx = exercises::Context::new(&chapter);
    let outcome = exercises::run(&ctx, name, &req, &mut std::io::stdout().lock())?;
    Ok(ExitCode::from(outcome.exit_code()))
}

/// `dataset check DIR`: findings on stdout, a summary line; exit 1 if any is an error.
fn dataset_check(dir: &std::path::Path) -> Result<ExitCode> {
    use course_check::dataset::check::{self, Severity};
    let findings = check::check(dir);
    for f in &findings {
        println!("{f}");
    }
    let count = |s: Severity| findings.iter().filter(|f| f.severity == s).count();
    let errors = count(Severity::Error);
    println!(
        "{}: {errors} errors, {} warnings, {} notes",
        dir.display(),
        count(Severity::Warning),
        count(Severity::Note)
    );
    Ok(if errors > 0 { ExitCode::from(1) } else { ExitCode::SUCCESS })
}
