//! The `course-check` command: a thin layer of flags over the library.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Parser, Subcommand, ValueEnum};

use course_check::config::{Break, LossSpace, RunConfig};
use std::sync::Arc;

use course_check::exercises::{self, ex3::Ex3Action, predict::PredictRequest};
use course_check::{chapter, fetch, pipeline, verify, wallclock};
use mujoco_rs::prelude::MjModel;

#[derive(Parser)]
#[command(name = "course-check", version, about = "Proves a robotics course chapter is true.")]
struct Cli {
    #[command(subcommand)]
    command: Command,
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
        /// Output folder for the dataset, the policy, metrics.json and rollouts.json.
        #[arg(long, default_value = "out/run")]
        out: PathBuf,
    },
    /// Verify every claim of chapter 5.8 over seeds; exits non-zero if a claim fails.
    #[command(name = "ch5.8")]
    Ch58(Ch58Args),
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
        #[arg(long, default_value = "out/bench")]
        out: PathBuf,
        /// Also time `course-check ch5.8` over these seeds (e.g. 0,1,2,3,4).
        #[arg(long, value_delimiter = ',')]
        check_seeds: Vec<u64>,
    },
    /// Render the chapter page to one self-contained HTML file.
    Page {
        /// The chapter (only ch5.8 exists).
        chapter: String,
        /// Folder to write the page into.
        #[arg(long, default_value = "site")]
        out: PathBuf,
        /// The folder `course-check ch5.8 --out` wrote (report.json, seed-N/rollouts.json).
        #[arg(long, default_value = "out/ch5.8")]
        report: PathBuf,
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
    /// Check this file instead of chapters/ch5.8_real_loop/exercises/ex3_expert.rs.
    #[arg(long, value_name = "PATH")]
    file: Option<PathBuf>,
    /// Restore the stub, after keeping a backup under out/exercises/backup/.
    #[arg(long, conflicts_with = "solution")]
    reset: bool,
    /// Run every check on the reference solution (for CI and authors).
    #[arg(long, conflicts_with = "file")]
    solution: bool,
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
    #[arg(long, default_value = "out/ch5.8")]
    out: PathBuf,
    /// Runs in parallel (default: one per core).
    #[arg(long)]
    jobs: Option<usize>,
    /// After the check, write this tier's row of chapters/ch5.8_real_loop/wallclock.csv.
    #[arg(long)]
    record_wallclock: bool,
    /// Another claims registry (for testing the checker itself).
    #[arg(long, hide = true)]
    registry: Option<PathBuf>,
}

#[derive(Args, Clone)]
struct ModelArgs {
    /// Cache folder for the model files (git-ignored).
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
    fn spec(&self) -> exercises::ModelSpec {
        exercises::ModelSpec {
            cache: self.cache.clone(),
            mirror: self.mirror.clone(),
            menagerie_ref: self.menagerie_ref.clone(),
        }
    }

    fn load(&self) -> Result<(Arc<MjModel>, fetch::FetchReport)> {
        fetch::fetch_and_load(self.cache.as_deref(), self.mirror.as_deref(), &self.menagerie_ref)
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn dispatch(command: Command) -> Result<ExitCode> {
    match command {
        Command::Fetch(model) => {
            let (_, report) = model.load()?;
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
        Command::Ch58(args) => ch58(args),
        Command::Bench { model, out, check_seeds } => {
            let (scene, _) = model.load()?;
            print!("{}", course_check::bench::bench(&scene, &model.menagerie_ref, &out.join("run"))?);
            if !check_seeds.is_empty() {
                print!(
                    "{}",
                    course_check::bench::bench_check(&scene, &model.menagerie_ref, &out, &check_seeds)?
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Regions { write } => regions(write),
        Command::Page { chapter, out, report } => page(&chapter, &out, &report),
        Command::Run { model, config, out } => {
            let cfg = config.to_config();
            cfg.validate()?;
            let t = std::time::Instant::now();
            let (scene, _) = model.load()?;
            let fetch_s = t.elapsed().as_secs_f64();
            let output = pipeline::run(&cfg, &scene, &model.menagerie_ref, &out, &mut |stage| {
                eprintln!("[course-check] {stage:?}");
            })?;
            let m = &output.metrics;
            println!(
                "seed {}: clone {:.3}  no-op {:.3}  random {:.3}  (obs_swap clone {:.3}, expert {:.3})  final loss {:.3e}",
                cfg.seed,
                m.rates.clone,
                m.rates.noop,
                m.rates.random,
                m.rates.obs_swap_clone,
                m.rates.expert,
                m.final_loss
            );
            let s = &m.seconds;
            println!(
                "seconds: fetch {fetch_s:.2}  record {:.2}  train {:.2}  eval {:.2}  total {:.2}; wrote {}",
                s["record"],
                s["train"],
                s["eval"],
                s["total"],
                out.join("metrics.json").display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Dataset(DatasetCommand::Check { dir }) => dataset_check(&dir),
        Command::Ex1(args) => predict_exercise(args, exercises::predict::ex1),
        Command::Ex2(args) => predict_exercise(args, exercises::predict::ex2),
        Command::Ex3(args) => {
            let action = if args.hint {
                Ex3Action::Hint
            } else if args.reset {
                Ex3Action::Reset { file: args.file }
            } else if args.solution {
                Ex3Action::Solution
            } else {
                Ex3Action::Check { file: args.file }
            };
            let req = exercises::ex3::Ex3Request {
                action,
                config: args.config.to_config(),
                model: args.model.spec(),
            };
            let ctx = exercises::Context::from_project();
            let outcome = exercises::ex3::ex3(&ctx, &req, &mut std::io::stdout().lock())?;
            Ok(ExitCode::from(outcome.exit_code()))
        }
    }
}

fn ch58(args: Ch58Args) -> Result<ExitCode> {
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
    let (model, _) = args.model.load()?;
    let opts = verify::VerifyOptions {
        seeds: args.seeds.clone(),
        jobs,
        base: base.clone(),
        out: args.out.clone(),
        registry: args.registry.clone().unwrap_or_else(chapter::registry_path),
        tier: tier.clone(),
        menagerie_ref: args.model.menagerie_ref.clone(),
        progress: true,
        time_one_run_alone: args.record_wallclock,
    };
    let report = verify::verify(&model, &opts)?;
    print!("{}", chapter::table(&report));
    println!("wrote {}", args.out.join("report.json").display());
    if args.record_wallclock {
        let row = chapter::wallclock_row(&report)?;
        let path = chapter::wallclock_path();
        let secs = row.wall_seconds;
        wallclock::record(&path, row)?;
        println!("recorded {tier}: {secs:.2} s for one default run in {}", path.display());
    }
    if report.passed {
        Ok(ExitCode::SUCCESS)
    } else {
        for line in chapter::failures(&report) {
            eprintln!("{line}");
        }
        Ok(ExitCode::from(1))
    }
}

fn regions(write: bool) -> Result<ExitCode> {
    let outcome = chapter::check_regions(write)?;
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

fn page(chapter_name: &str, out: &std::path::Path, report: &std::path::Path) -> Result<ExitCode> {
    let path = chapter::render_page(chapter_name, out, report)?;
    println!("wrote {}", path.display());
    Ok(ExitCode::SUCCESS)
}

type PredictFn =
    fn(&exercises::Context, &PredictRequest, &mut dyn std::io::Write) -> Result<exercises::Outcome>;

fn predict_exercise(args: PredictArgs, exercise: PredictFn) -> Result<ExitCode> {
    let req = PredictRequest {
        prediction: args.predict,
        hint: args.hint,
        config: args.config.to_config(),
        model: args.model.spec(),
    };
    let ctx = exercises::Context::from_project();
    let outcome = exercise(&ctx, &req, &mut std::io::stdout().lock())?;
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
