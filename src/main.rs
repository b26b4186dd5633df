//! The `course-check` command: a thin layer of flags over the library.

use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context as _, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};

use course_check::config::{Break, Device, LossSpace, RunConfig};
use std::sync::Arc;

use course_check::chapter::{self, Chapter};
use course_check::exercises;
use course_check::progress::{self, RunProgress};
use course_check::{fetch, pipeline, verify, wallclock};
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
    /// Whether `flag` came from COURSE_CHECK_ROOT rather than --root.
    from_env: bool,
    found: std::cell::OnceCell<PathBuf>,
}

impl Course {
    fn root(&self) -> Result<&std::path::Path> {
        if let Some(r) = self.found.get() {
            return Ok(r);
        }
        let r = course_check::root::find(self.flag.as_deref())?;
        // A COURSE_CHECK_ROOT left set from another checkout checked that one, silently, from
        // inside this one.
        if self.from_env
            && let Some(here) =
                std::env::current_dir().ok().and_then(|d| course_check::root::find_from(&d).ok())
            && !course_check::files::same_file(&here, &r)
        {
            eprintln!(
                "note: working on the course at {} (COURSE_CHECK_ROOT), not the one at {} around the working directory",
                r.display(),
                here.display()
            );
        }
        Ok(self.found.get_or_init(|| r))
    }

    fn chapter(&self, id: &str) -> Result<Chapter> {
        chapter::find(self.root()?, id)
    }

    /// The chapter, when the course has exactly one.
    fn only_chapter(&self) -> Result<Chapter> {
        let mut all = chapter::all(self.root()?)?;
        match all.len() {
            1 => Ok(all.remove(0)),
            0 => bail!("{} has no chapters", self.root()?.display()),
            _ => bail!(
                "the course has several chapters ({}); choose one with --chapter",
                all.iter().map(|c| c.id.as_str()).collect::<Vec<_>>().join(", ")
            ),
        }
    }

    /// `flag`, or `<root>/out/<name>`.
    fn out(&self, flag: &Option<PathBuf>, name: &str) -> Result<PathBuf> {
        match flag {
            Some(p) => self.outside_sources(p.clone()),
            None => Ok(self.root()?.join("out").join(name)),
        }
    }

    /// `flag`, or `default` (a command's own default folder).
    fn out_or(&self, flag: Option<PathBuf>, default: impl FnOnce() -> PathBuf) -> Result<PathBuf> {
        flag.map_or_else(|| Ok(default()), |p| self.outside_sources(p))
    }

    /// An `--out` given, unless it lies inside the course's sources (outside any course,
    /// anywhere).
    fn outside_sources(&self, out: PathBuf) -> Result<PathBuf> {
        course_check::root::refuse_output_in_sources(self.root().ok(), &out, "--out")?;
        Ok(out)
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
    /// Verify every claim of a chapter over seeds; exits non-zero if a claim fails.
    /// `course-check <chapter>` (e.g. `course-check ch5.8`) is the same.
    Check {
        /// The chapter's id (its chapter.toml's `id`, e.g. ch5.8).
        chapter: String,
        #[command(flatten)]
        args: CheckArgs,
    },
    /// Join the folders of `check <chapter> --shard I/N` runs into one report, judged over
    /// every seed.
    Merge {
        /// The shards' --out folders.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        /// Where the joined report goes [default: <course root>/out/<chapter>].
        #[arg(long)]
        out: Option<PathBuf>,
        /// The settings the shards were checked with, given as to `check` (default: the
        /// chapter's); a shard run with any other is refused.
        #[command(flatten)]
        config: ConfigArgs,
        /// The seeds the shards were given [default: the chapter's `seeds`].
        // Set, not appended: `--seeds 0,1 --seeds 0,1,2` read as [0, 1, 0, 1, 2].
        #[arg(long, value_delimiter = ',', action = clap::ArgAction::Set)]
        seeds: Vec<u64>,
        #[arg(long, hide = true)]
        registry: Option<PathBuf>,
    },
    /// Check the code regions a chapter's page shows against its regions.lock (every
    /// chapter's when no chapter is given).
    Regions {
        /// The chapter's id [default: every chapter of the course].
        chapter: Option<String>,
        /// Regenerate the lock file(s) from the sources.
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
        /// Also time `course-check check <chapter>` over these seeds (e.g. 0,1,2,3,4).
        #[arg(long, value_delimiter = ',')]
        check_seeds: Vec<u64>,
        /// The chapter whose check --check-seeds times [default: the course's only chapter].
        #[arg(long)]
        chapter: Option<String>,
        /// How many rounds: each times a whole run between two probes of the floors (and the
        /// Python loop beside it); each stage shows the median and the best.
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
        runs: u32,
    },
    /// Render a chapter's page to one self-contained HTML file.
    Page {
        /// The chapter's id.
        chapter: String,
        /// Folder to write the page into [default: <course root>/site].
        #[arg(long)]
        out: Option<PathBuf>,
        /// The folder `course-check check <chapter> --out` wrote (report.json, seed-N/)
        /// [default: <course root>/out/<chapter>].
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Do one of a chapter's exercises. `course-check <exercise>` (e.g. `course-check ex3`)
    /// is the same when one chapter has an exercise of that name.
    Exercise {
        /// The chapter's id.
        chapter: String,
        /// The exercise's name (see `course-check exercises <chapter>`).
        name: String,
        #[command(flatten)]
        args: ExerciseArgs,
    },
    /// List a chapter's exercises with their status.
    Exercises {
        /// The chapter's id [default: every chapter that has exercises].
        chapter: Option<String>,
    },
    /// Work with LeRobotDataset v3.0 folders.
    #[command(subcommand)]
    Dataset(DatasetCommand),
    /// `course-check <chapter> ...` and `course-check <exercise> ...`, the short forms.
    #[command(external_subcommand)]
    Alias(Vec<OsString>),
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Validate a dataset against the v3.0 format, one line per finding; exits 1 on errors.
    Check {
        /// The dataset root (holding meta/ and data/).
        dir: PathBuf,
    },
}

// `course-check <chapter> ...`: the flags of `check` without the chapter.
#[derive(Parser)]
#[command(about = "Verify every claim of this chapter over seeds; exits non-zero if a claim fails.")]
struct CheckAlias {
    #[command(flatten)]
    args: CheckArgs,
}

// `course-check <exercise> ...`: the flags of `exercise` without the chapter and the name.
#[derive(Parser)]
#[command(about = "Do this exercise of the chapter that has it.")]
struct ExerciseAlias {
    #[command(flatten)]
    args: ExerciseArgs,
}

// Which flags fit together depends on the exercise's kind, so the library judges them (one
// line each), not clap.
#[derive(Args, Clone)]
struct ExerciseArgs {
    /// Predict-then-run: commit to an answer (one of the question's letters); the run and
    /// the answer are revealed only then.
    #[arg(long, value_name = "LETTER")]
    predict: Option<String>,
    /// Show the hint.
    #[arg(long)]
    hint: bool,
    /// Code completion: check this file instead of your copy
    /// (out/exercises/<chapter>/<file>, made from the chapter's stub on first use).
    #[arg(long, value_name = "PATH")]
    file: Option<PathBuf>,
    /// Code completion: restore your copy from the chapter's stub, after keeping a backup
    /// under out/exercises/<chapter>/backup/.
    #[arg(long)]
    reset: bool,
    /// Code completion: run every check on the reference solution (for CI and authors).
    #[arg(long)]
    solution: bool,
    /// Code completion: check again on every save of your file, until it passes.
    #[arg(long)]
    watch: bool,
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    config: ConfigArgs,
}

#[derive(Args)]
struct CheckArgs {
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    config: ConfigArgs,
    /// Seeds to verify the claims on, comma separated [default: the chapter's `seeds`].
    #[arg(long, value_delimiter = ',', action = clap::ArgAction::Set)]
    seeds: Vec<u64>,
    /// Hardware tier for wallclock.csv (default: detected).
    #[arg(long)]
    tier: Option<String>,
    /// Output folder for report.json and each run [default: <course root>/out/<chapter>].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Runs in parallel (default: one per core, as COURSE_CHECK_CORES caps them).
    #[arg(long, value_parser = job_count)]
    jobs: Option<usize>,
    /// After the check, write this tier's row of the chapter's wallclock.csv.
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
    /// Git ref of google-deepmind/mujoco_menagerie to fetch [default: the chapter's
    /// model.menagerie_ref, or the pinned one].
    #[arg(long)]
    menagerie_ref: Option<String>,
}

#[derive(Clone, Copy, ValueEnum)]
enum BreakArg {
    /// Feed the deployed clone box_x and box_y in swapped order.
    #[value(name = "obs_swap", alias = "obs-swap")]
    ObsSwap,
}

#[derive(Clone, Copy, ValueEnum)]
enum DeviceArg {
    Cpu,
    Cuda,
    Mps,
}

#[derive(Clone, Copy, ValueEnum)]
enum LossArg {
    Normalised,
    Raw,
}

#[derive(Args, Clone)]
/// The chapter's numbers as flags. Each one given replaces that setting; the rest come from
/// the chapter's `[run]` in chapter.toml (for `run`: `RunConfig::default()`, the brief's).
struct ConfigArgs {
    /// [default: 0]
    #[arg(long)]
    seed: Option<u64>,
    /// Demonstrations to record [default: 64].
    #[arg(long)]
    demos: Option<usize>,
    /// Control steps per episode, recorded and evaluated [default: 60].
    #[arg(long)]
    steps: Option<usize>,
    /// [default: 300]
    #[arg(long)]
    epochs: Option<usize>,
    /// [default: 256]
    #[arg(long)]
    batch_size: Option<usize>,
    /// [default: 0.001]
    #[arg(long)]
    lr: Option<f64>,
    /// [default: 256]
    #[arg(long)]
    hidden_dim: Option<usize>,
    /// Held-out placements to evaluate on [default: 30].
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Success: final tip-to-box distance below this, in metres [default: 0.08].
    #[arg(long)]
    success_tol: Option<f64>,
    /// Space of the behaviour-cloning MSE [default: normalised].
    #[arg(long, value_enum)]
    loss: Option<LossArg>,
    /// Break the loop the way hardware does.
    #[arg(long = "break", value_enum)]
    break_: Option<BreakArg>,
    /// libtorch threads for training; results repeat bit for bit at a fixed count [default: 1].
    #[arg(long)]
    torch_threads: Option<usize>,
    /// Where training runs; recording and deploying stay on the CPU [default: cpu; for
    /// `check`, the tier's device].
    #[arg(long, value_enum)]
    device: Option<DeviceArg>,
}

impl ConfigArgs {
    /// The flags given that only recording and training read: a `--policy` run skips both.
    fn training_flags(&self) -> Vec<&'static str> {
        let given = [
            ("--demos", self.demos.is_some()),
            ("--epochs", self.epochs.is_some()),
            ("--batch-size", self.batch_size.is_some()),
            ("--lr", self.lr.is_some()),
            ("--hidden-dim", self.hidden_dim.is_some()),
            ("--loss", self.loss.is_some()),
            ("--torch-threads", self.torch_threads.is_some()),
            ("--device", self.device.is_some()),
        ];
        given.iter().filter(|(_, g)| *g).map(|(f, _)| *f).collect()
    }

    /// `base` with every given flag applied.
    fn over(&self, base: &RunConfig) -> RunConfig {
        let b = base.clone();
        RunConfig {
            seed: self.seed.unwrap_or(b.seed),
            demos: self.demos.unwrap_or(b.demos),
            steps: self.steps.unwrap_or(b.steps),
            epochs: self.epochs.unwrap_or(b.epochs),
            batch_size: self.batch_size.unwrap_or(b.batch_size),
            lr: self.lr.unwrap_or(b.lr),
            hidden_dim: self.hidden_dim.unwrap_or(b.hidden_dim),
            eval_episodes: self.eval_episodes.unwrap_or(b.eval_episodes),
            success_tol: self.success_tol.unwrap_or(b.success_tol),
            loss: match self.loss {
                None => b.loss,
                Some(LossArg::Normalised) => LossSpace::Normalised,
                Some(LossArg::Raw) => LossSpace::Raw,
            },
            break_: self.break_.map(|BreakArg::ObsSwap| Break::ObsSwap).or(b.break_),
            torch_threads: self.torch_threads.unwrap_or(b.torch_threads),
            device: match self.device {
                None => b.device,
                Some(DeviceArg::Cpu) => Device::Cpu,
                Some(DeviceArg::Cuda) => Device::Cuda,
                Some(DeviceArg::Mps) => Device::Mps,
            },
        }
    }
}

impl ModelArgs {
    /// The Menagerie ref: the flag, else the pinned default (see `for_chapter`).
    fn reference(&self) -> String {
        self.menagerie_ref.clone().unwrap_or_else(|| fetch::DEFAULT_REF.to_string())
    }

    /// These flags with the chapter's ref filled in where none was given.
    fn for_chapter(&self, chapter: &Chapter) -> ModelArgs {
        let menagerie_ref = self.menagerie_ref.clone().or_else(|| Some(chapter.model.menagerie_ref.clone()));
        ModelArgs { menagerie_ref, ..self.clone() }
    }

    fn cache(&self, course: &Course) -> Result<PathBuf> {
        match &self.cache {
            // The cache is written too: never into the course's sources (as --out is not).
            Some(c) => {
                course_check::root::refuse_output_in_sources(course.root().ok(), c, "--cache")?;
                Ok(c.clone())
            }
            None => Ok(fetch::default_cache(course.root()?)),
        }
    }

    fn spec(&self, course: &Course) -> Result<exercises::ModelSpec> {
        Ok(exercises::ModelSpec {
            cache: Some(self.cache(course)?),
            mirror: self.mirror.clone(),
            menagerie_ref: self.reference(),
        })
    }

    /// The same flags, for a child `course-check` (bench times a whole `run` process).
    fn as_flags(&self, course: &Course) -> Result<Vec<std::ffi::OsString>> {
        let mut flags: Vec<std::ffi::OsString> = vec!["--cache".into(), self.cache(course)?.into()];
        if let Some(m) = &self.mirror {
            flags.extend(["--mirror".into(), m.into()]);
        }
        flags.extend(["--menagerie-ref".into(), self.reference().into()]);
        Ok(flags)
    }

    fn load(&self, course: &Course) -> Result<(Arc<MjModel>, fetch::FetchReport)> {
        self.load_watched(course, false, &mut |_, _, _| {})
    }

    /// With `compile`, from the XML even when a compiled copy is kept (`course-check fetch`).
    fn load_watched(
        &self,
        course: &Course,
        compile: bool,
        on_file: &mut dyn FnMut(usize, usize, &str),
    ) -> Result<(Arc<MjModel>, fetch::FetchReport)> {
        let cache = self.cache(course)?;
        fetch::fetch_and_load_watched(
            Some(&cache),
            self.mirror.as_deref(),
            &self.reference(),
            compile,
            on_file,
        )
    }
}

fn main() -> ExitCode {
    // Piped into `head`, stop quietly as other Unix tools do, instead of panicking in println!.
    #[cfg(unix)]
    // SAFETY: restoring a signal's default disposition, before any thread is started.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // A GPU run repeats bit for bit only if cuBLAS keeps a fixed workspace (PyTorch's
    // reproducibility notes); it reads this when libtorch first uses CUDA.
    if std::env::var_os("CUBLAS_WORKSPACE_CONFIG").is_none() {
        // SAFETY: no other thread is running yet to read the environment.
        unsafe { std::env::set_var("CUBLAS_WORKSPACE_CONFIG", ":4096:8") };
    }
    // An empty COURSE_CHECK_ROOT is unset, as an empty COURSE_CHECK_MIRROR is (clap called it
    // a missing value, in four lines).
    if std::env::var_os("COURSE_CHECK_ROOT").is_some_and(|v| v.is_empty()) {
        // SAFETY: no other thread is running yet to read the environment.
        unsafe { std::env::remove_var("COURSE_CHECK_ROOT") };
    }
    let from_env = std::env::var_os("COURSE_CHECK_ROOT").is_some()
        && !std::env::args_os().any(|a| a == "--root" || a.to_string_lossy().starts_with("--root="));
    let cli = Cli::parse();
    let course = Course { flag: cli.root, from_env, found: std::cell::OnceCell::new() };
    // A bad COURSE_CHECK_CORES is said once, up front, not ignored deep inside a run.
    match course_check::budget::process().and_then(|_| dispatch(&course, cli.command)) {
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
            let (_, report) = model.load_watched(course, true, &mut |_, _, _| {})?;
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
        Command::Check { chapter, args } => check(course, &course.chapter(&chapter)?, args),
        Command::Bench { model, out, check_seeds, chapter, runs } => {
            let out = course.out(&out, "bench")?;
            let (scene, fetched) = model.load(course)?;
            let reference = model.reference();
            let root = course.root()?;
            // Each timed run is a whole `run` process, timed from outside like the Python
            // script beside it.
            let (exe, flags) = (std::env::current_exe()?, model.as_flags(course)?);
            let run = |out: &std::path::Path| {
                let mut cmd = std::process::Command::new(&exe);
                cmd.arg("--root").arg(root).arg("run").args(&flags).arg("--out").arg(out);
                cmd
            };
            let (text, peaks) = course_check::bench::bench(
                root,
                &scene,
                &fetched.model_dir,
                &run,
                &out.join("run"),
                runs as usize,
            )?;
            print!("{text}");
            if !check_seeds.is_empty() {
                let chapter = match chapter {
                    Some(id) => course.chapter(&id)?,
                    None => course.only_chapter()?,
                };
                print!(
                    "{}",
                    course_check::bench::bench_check(
                        &peaks,
                        &scene,
                        &reference,
                        &out,
                        &chapter,
                        &check_seeds
                    )?
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Regions { chapter, write } => {
            let chapters = match chapter {
                Some(id) => vec![course.chapter(&id)?],
                None => chapter::all(course.root()?)?,
            };
            regions(&chapters, write)
        }
        Command::Merge { shards, out, config, seeds, registry } => {
            let first = shards.first().context("merge needs at least one shard folder")?;
            let (id, tier) = verify::shard_origin(first)?;
            let chapter = course
                .chapter(&id)
                .with_context(|| format!("{} names chapter '{id}'", first.join("shard.json").display()))?;
            // As in `check`: a merged green over code nobody reviewed would be one a single
            // machine's check never gives.
            if let Some(code) = regions_drifted(&chapter, "merge")? {
                return Ok(code);
            }
            course_check::source::check_checkout(course.root()?)?;
            let out = course.out_or(out, || chapter.report_dir())?;
            let registry = registry.unwrap_or_else(|| chapter.registry_path());
            let base = check_base(&config, &chapter, &tier)?;
            let seeds = if seeds.is_empty() { chapter.seeds.clone() } else { seeds };
            let report = verify::merge(&shards, &registry, &base, &seeds, &out)?;
            print!("{}", report.table());
            println!("wrote {} from {} shards", out.join("report.json").display(), shards.len());
            not_the_chapters(&chapter, &report, &registry);
            Ok(verdict(&report))
        }
        Command::Page { chapter, out, report } => {
            let chapter = course.chapter(&chapter)?;
            let out = course.out_or(out, || chapter.root.join("site"))?;
            if out.exists() && !out.is_dir() {
                bail!(
                    "--out {} is not a folder; give the folder to write {} into",
                    out.display(),
                    chapter.page_file()
                );
            }
            let report = report.unwrap_or_else(|| chapter.report_dir());
            if let Some(code) = regions_drifted(&chapter, "page")? {
                return Ok(code);
            }
            course_check::source::check_checkout(course.root()?)?;
            let path = course_check::page::build_checked(&chapter, &out, &report)?;
            println!("wrote {}", path.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Run { model, config, out, output, sources } => {
            run(course, &model, &config, &out, output, &sources)
        }
        Command::Exercise { chapter, name, args } => {
            exercise(course, &course.chapter(&chapter)?, &name, args, None)
        }
        Command::Exercises { chapter: Some(id) } => exercises_list(&course.chapter(&id)?),
        Command::Exercises { chapter: None } => {
            let with: Vec<Chapter> =
                chapter::all(course.root()?)?.into_iter().filter(|c| c.exercises_dir().is_dir()).collect();
            if with.is_empty() {
                bail!("no chapter of {} has exercises", course.root()?.display());
            }
            for (k, c) in with.iter().enumerate() {
                if k > 0 {
                    println!();
                }
                exercises_list(c)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Dataset(DatasetCommand::Check { dir }) => dataset_check(&dir),
        Command::Alias(words) => alias(course, words),
    }
}

/// `course-check ch5.8 ...` is `check ch5.8 ...`; `course-check ex3 ...` is `exercise <the
/// chapter with an ex3> ex3 ...`. Which words are aliases is read from the course's chapters,
/// so a new chapter's id and exercises work the same way.
fn alias(course: &Course, words: Vec<OsString>) -> Result<ExitCode> {
    // `course-check ex3 --root DIR` said "no course.toml in ..., pass --root DIR": clap leaves
    // an alias's words unparsed, the global flag among them.
    let (words, root) = take_root(words)?;
    let course = &match root {
        Some(flag) => Course { flag: Some(flag), from_env: false, found: std::cell::OnceCell::new() },
        None => Course { flag: course.flag.clone(), from_env: course.from_env, found: course.found.clone() },
    };
    let name = words.first().map(|w| w.to_string_lossy().into_owned()).unwrap_or_default();
    let chapters = chapter::all(course.root()?)?;
    // The rest is parsed here, under the name typed, so usage and messages say what was typed.
    let typed = format!("course-check {name}");
    let argv = || std::iter::once(OsString::from(&typed)).chain(words[1..].iter().cloned());
    if let Some(ch) = chapters.iter().find(|c| c.id == name) {
        return check(course, ch, parse_or_exit::<CheckAlias>(argv()).args);
    }
    let owners: Vec<&Chapter> = chapters.iter().filter(|c| has_exercise(c, &name)).collect();
    match owners[..] {
        [one] => exercise(course, one, &name, parse_or_exit::<ExerciseAlias>(argv()).args, Some(typed)),
        [] => {
            let ids: Vec<&str> = chapters.iter().map(|c| c.id.as_str()).collect();
            bail!(
                "unrecognized command '{name}': not a command, a chapter ({}) or an exercise of one; see course-check --help",
                ids.join(", ")
            )
        }
        _ => bail!(
            "'{name}' is an exercise of several chapters ({}); write course-check exercise <chapter> {name}",
            owners.iter().map(|c| c.id.as_str()).collect::<Vec<_>>().join(", ")
        ),
    }
}

/// `--root DIR` (or `--root=DIR`) taken out of an alias's words, the last one given.
fn take_root(words: Vec<OsString>) -> Result<(Vec<OsString>, Option<PathBuf>)> {
    let (mut rest, mut root) = (Vec::new(), None);
    let mut it = words.into_iter();
    while let Some(w) = it.next() {
        if w == "--root" {
            root = Some(PathBuf::from(it.next().context("--root needs a folder: --root DIR")?));
        } else if let Some(dir) = w.to_str().and_then(|s| s.strip_prefix("--root=")) {
            root = Some(PathBuf::from(dir));
        } else {
            rest.push(w);
        }
    }
    Ok((rest, root))
}

/// Clap's own usage error (or help) and exit, as for any other command.
fn parse_or_exit<P: Parser>(argv: impl Iterator<Item = OsString>) -> P {
    P::try_parse_from(argv).unwrap_or_else(|e| e.exit())
}

/// Whether the chapter's exercises.json lists an exercise `name` (read loosely: a broken
/// catalog is reported by the exercise command itself).
fn has_exercise(chapter: &Chapter, name: &str) -> bool {
    let path = chapter.exercises_dir().join("exercises.json");
    let Ok(text) = std::fs::read_to_string(path) else { return false };
    let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else { return false };
    v["exercises"].as_array().is_some_and(|xs| xs.iter().any(|x| x["id"] == name))
}

fn run(
    course: &Course,
    model: &ModelArgs,
    config: &ConfigArgs,
    out: &Option<PathBuf>,
    output: OutputArgs,
    sources: &SourceArgs,
) -> Result<ExitCode> {
    let cfg = config.over(&RunConfig::DEFAULT);
    // Before, `--policy f.onnx --epochs 7 --hidden-dim 17` ran and wrote those numbers into
    // metrics.json's config, for a policy they never made.
    let unused = config.training_flags();
    if sources.policy.is_some() && !unused.is_empty() {
        bail!(
            "--policy deploys a trained policy, so {} (recording and training) would do nothing; drop {}",
            unused.join(", "),
            if unused.len() == 1 { "it" } else { "them" }
        );
    }
    cfg.validate()?;
    cfg.check_device()?;
    let out = course.out(out, "run")?;
    model.cache(course)?; // a --cache among the sources is refused before the progress starts
    // Inputs the run would destroy or fail on are refused before anything is fetched.
    pipeline::Inputs {
        dataset: sources.dataset.as_deref(),
        policy: sources.policy.as_deref(),
        rerun: sources.rerun.as_deref(),
    }
    .check(&out)?
    .iter()
    .for_each(|w| eprintln!("warning: {w}"));
    let mut shown = RunProgress::new(progress::Mode::detect(output.quiet || output.json));
    shown.begin("Fetch");
    let t = std::time::Instant::now();
    let (scene, _) =
        model.load_watched(course, false, &mut |done, total, path| shown.file(done, total, path))?;
    let fetch_s = t.elapsed().as_secs_f64();
    let on_event = &mut |e| shown.event(e);
    let reference = model.reference();
    let (r, menagerie) = (reference.as_str(), &scene);
    let metrics = match (&sources.policy, &sources.dataset) {
        (Some(file), _) => pipeline::run_policy_file(&cfg, menagerie, r, &out, file, on_event),
        (None, data) => {
            let mut expert = |x: f64, y: f64| Ok(course_check::expert::target(x, y));
            let data = match data {
                Some(dir) => pipeline::Data::Dataset(dir),
                None => pipeline::Data::Record(&mut expert),
            };
            let extras = pipeline::Extras { rerun: sources.rerun.as_deref(), ..Default::default() };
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

fn check(course: &Course, chapter: &Chapter, args: CheckArgs) -> Result<ExitCode> {
    // The process's core budget (COURSE_CHECK_CORES caps it), one job per core.
    let jobs = args.jobs.unwrap_or_else(course_check::budget::cores);
    let (detected, tier) = match &args.tier {
        Some(t) => (false, t.clone()),
        None => (true, wallclock::detect_tier()),
    };
    let tiers = chapter.tier_ids();
    if !tiers.contains(&tier.as_str()) {
        bail!("tier '{tier}' is not one of {}'s tiers ({})", chapter.id, tiers.join(", "));
    }
    // Training runs on the tier's device unless --device says otherwise.
    let base = check_base(&args.config, chapter, &tier)?;
    let seeds = if args.seeds.is_empty() { chapter.seeds.clone() } else { args.seeds.clone() };
    verify::check_seeds(&base, &seeds)?;
    let registry = args.registry.clone().unwrap_or_else(|| chapter.registry_path());
    // A broken registry is reported before anything is printed or run.
    let claims = course_check::claims::Registry::load_over(&registry, &base)?;
    // A tier's row is that hardware's time: a row measured here under another tier's name
    // would put this machine's seconds in that row of the page.
    if args.record_wallclock && !detected && tier != wallclock::detect_tier() {
        bail!(
            "--record-wallclock records this machine's tier ({}), not --tier {tier}; run it on that hardware",
            wallclock::detect_tier()
        );
    }
    let model = args.model.for_chapter(chapter);
    if args.record_wallclock {
        let menagerie_ref = model.reference();
        let asked = wallclock::Recording {
            tier: &tier,
            base: &base,
            seeds: &seeds,
            menagerie_ref: &menagerie_ref,
            registry: &claims,
            registry_path: &registry,
        };
        wallclock::can_record(chapter, &asked)?;
    }
    if args.config.device.is_none() && !base.device.available() {
        bail!(
            "tier '{tier}'{} trains on {dev}, and libtorch finds no {dev} device on this machine; check another tier (--tier) or give --device cpu",
            if detected { " (detected)" } else { "" },
            dev = base.device.name()
        );
    }
    base.check_device()?;
    // The code the page shows is one of the chapter's claims, and the cheapest: judged first.
    if let Some(code) = regions_drifted(chapter, "check")? {
        return Ok(code);
    }
    course_check::source::check_checkout(course.root()?)?;
    let out = course.out_or(args.out.clone(), || chapter.report_dir())?;
    verify::refuse_the_other_output(&out, args.shard.is_some())?;
    eprintln!(
        "{} {}: seeds {seeds:?}, {jobs} jobs, tier {tier}{}",
        chapter.id,
        chapter.title,
        if detected { " (detected; set with --tier)" } else { "" }
    );
    let (scene, _) = model.load(course)?;
    let opts = verify::VerifyOptions {
        seeds,
        jobs,
        base: base.clone(),
        out: out.clone(),
        registry,
        tier: tier.clone(),
        menagerie_ref: model.reference(),
        progress: true,
        time_one_run_alone: args.record_wallclock,
    };
    if let Some(shard) = args.shard {
        let part = verify::verify_shard(&scene, &opts, shard)?;
        let seeds: Vec<u64> = part.per_seed.iter().map(|f| f.seed).collect();
        println!(
            "shard {}/{}: measured seeds {seeds:?} of {:?} in {:.1} s; wrote {}",
            shard.index,
            shard.count,
            part.seeds,
            part.seconds["wall"],
            out.join("shard.json").display()
        );
        // Exit 0 says the shard measured its seeds, not that claims held: none is judged here.
        println!(
            "no claim is judged in a shard: join every shard's folder with `course-check merge DIR...`, which judges them over every seed"
        );
        return Ok(ExitCode::SUCCESS);
    }
    let report = verify::verify(&scene, &opts)?;
    print!("{}", report.table());
    println!("wrote {}", out.join("report.json").display());
    not_the_chapters(chapter, &report, &opts.registry);
    // A failed check's time is not the chapter's: the row it would replace stays.
    if args.record_wallclock && !report.passed {
        println!(
            "not recorded: a check that failed times no row of {}",
            chapter.show(&chapter.wallclock_path())
        );
    } else if args.record_wallclock {
        let row = wallclock::row_from_report(chapter, &report)?;
        let path = chapter.wallclock_path();
        let secs = row.wall_seconds;
        wallclock::record(&path, row, &chapter.tier_ids())?;
        println!(
            "recorded {tier}: {secs:.2} s for one run at the chapter's settings in {}",
            chapter.show(&path)
        );
    }
    Ok(verdict(&report))
}

/// Exit 0 when every gating claim held; otherwise one line per failed claim and exit 1.
/// A check's green at other settings, seeds or claims than the chapter's is not the
/// chapter's: said under the verdict, so a CI log never passes it off as one.
fn not_the_chapters(chapter: &Chapter, report: &verify::Report, registry: &std::path::Path) {
    let why = match course_check::page::is_the_chapters_check(chapter, report) {
        Err(e) => format!("{e:#}"),
        Ok(()) if !chapter.is_own_registry(registry) => {
            format!(
                "its claims came from {}, not {}",
                registry.display(),
                chapter.show(&chapter.registry_path())
            )
        }
        Ok(()) => return,
    };
    println!(
        "note: this is not {}'s own check, and `page {}` will not render it: {why}",
        chapter.id, chapter.id
    );
}

/// `--jobs`: clap's own range message read "0 is not in 1..18446744073709551615".
fn job_count(s: &str) -> std::result::Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err("give a whole number of runs at once, at least 1".to_string()),
    }
}

fn verdict(report: &verify::Report) -> ExitCode {
    if report.passed {
        return ExitCode::SUCCESS;
    }
    for line in report.failures() {
        eprintln!("{line}");
    }
    ExitCode::from(1)
}

/// The settings of a check (or of the shards a merge joins): the chapter's, with any flags
/// given. Seeds come from `--seeds`, so `--seed` is refused rather than ignored.
fn check_base(config: &ConfigArgs, chapter: &Chapter, tier: &str) -> Result<RunConfig> {
    if let Some(seed) = config.seed {
        bail!("--seed {seed} is `run`'s; a check takes its seeds as --seeds (e.g. --seeds {seed})");
    }
    let base = config.over(&chapter.check_settings(tier));
    base.validate()?;
    Ok(base)
}

/// When the code a chapter's page shows has drifted from its regions.lock: the problems on
/// stderr and exit 1, so neither `check` nor `page` goes green on code nobody reviewed.
fn regions_drifted(chapter: &Chapter, command: &str) -> Result<Option<ExitCode>> {
    let outcome = course_check::drift::check(chapter, false)?;
    if outcome.ok {
        return Ok(None);
    }
    for p in &outcome.problems {
        eprintln!("error: {p}");
    }
    eprintln!(
        "error: {command} {} stopped: the code its page shows is not the code its regions.lock fingerprints",
        chapter.id
    );
    Ok(Some(ExitCode::from(1)))
}

fn regions(chapters: &[Chapter], write: bool) -> Result<ExitCode> {
    let mut ok = true;
    for chapter in chapters {
        // One chapter's broken lock must not hide the others' verdicts.
        let outcome = match course_check::drift::check(chapter, write) {
            Ok(o) => o,
            Err(e) => {
                eprintln!("error: {}: {e:#}", chapter.id);
                ok = false;
                continue;
            }
        };
        for line in &outcome.lines {
            println!("{line}");
        }
        for p in &outcome.problems {
            eprintln!("error: {p}");
        }
        ok &= outcome.ok;
    }
    Ok(if ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// `typed` is the alias the learner typed (`course-check ex3`), for the messages.
fn exercise(
    course: &Course,
    chapter: &Chapter,
    name: &str,
    args: ExerciseArgs,
    typed: Option<String>,
) -> Result<ExitCode> {
    let model = args.model.for_chapter(chapter);
    let mut req = exercises::Request::new(model.spec(course)?, args.config.over(&chapter.run));
    (req.predict, req.hint, req.reset, req.solution, req.watch, req.file) =
        (args.predict, args.hint, args.reset, args.solution, args.watch, args.file);
    req.command = typed;
    let ctx = exercises::Context::new(chapter);
    let outcome = exercises::run(&ctx, name, &req, &mut std::io::stdout().lock())?;
    Ok(ExitCode::from(outcome.exit_code()))
}

fn exercises_list(chapter: &Chapter) -> Result<ExitCode> {
    exercises::list(chapter, &mut std::io::stdout().lock())?;
    Ok(ExitCode::SUCCESS)
}

/// `dataset check DIR`: findings on stdout, a summary line; exit 1 if any is an error.
fn dataset_check(dir: &std::path::Path) -> Result<ExitCode> {
    use course_check::dataset::check::{self, Severity};
    // A path that is not a dataset's folder is a mistake in the command, not a finding.
    if let Some(why) = course_check::dataset::not_a_root(dir) {
        bail!("{}: {why}", dir.display());
    }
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
