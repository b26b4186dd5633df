//! Deploying a controller on the held-out placements and measuring how often it reaches.

use std::collections::BTreeMap;
use std::ops::Range;
use std::sync::Arc;

use anyhow::Result;
use mujoco_rs::prelude::MjModel;
use serde::Serialize;

use crate::config::{Break, EVAL_SEED_BASE, RunConfig};
use crate::expert;
use crate::memo::{Lookup, Memo};
use crate::policy::Policy;
use crate::rng::Rng;
use crate::sim::{ACT_DIM, Action, HOME, Obs, ReachEnv};

/// What deploy runs: raw observations in, raw joint targets out, one batch per step. The tch
/// policy is one, and so is an ONNX file run by tract (`crate::onnx`).
pub trait BatchPolicy {
    fn act_batch(&self, obs: &[Obs]) -> Result<Vec<Action>>;
}

impl BatchPolicy for Policy {
    fn act_batch(&self, obs: &[Obs]) -> Result<Vec<Action>> {
        Ok(Policy::act_batch(self, obs))
    }
}

/// Who drives the arm during evaluation.
pub enum Controller<'a> {
    /// The trained clone; `obs_swap` feeds it box_x and box_y in swapped order.
    Clone { policy: &'a dyn BatchPolicy, obs_swap: bool },
    /// A baseline or the expert: needs no policy, so any thread can run it.
    Scripted(Scripted),
}

#[derive(Clone, Copy, Debug)]
pub enum Scripted {
    /// Hold HOME: what "doing nothing" scores.
    NoOp,
    /// A fresh uniform target inside ctrlrange every step, RNG seeded by seed * 1000 + e.
    Random { seed: u64 },
    /// The scripted expert itself, as an upper reference.
    Expert,
}

#[derive(Clone, Debug, Serialize)]
pub struct EpisodeOutcome {
    pub env_seed: u64,
    /// Where reset put the box.
    pub box_pos: [f64; 3],
    /// Tip position at reset and after each step (steps + 1 entries).
    pub tip: Vec<[f64; 3]>,
    pub distance: Vec<f64>,
    pub final_distance: f64,
    pub success: bool,
}

#[derive(Clone, Debug)]
pub struct Evaluation {
    pub rate: f64,
    pub episodes: Vec<EpisodeOutcome>,
}

impl Evaluation {
    fn of(episodes: Vec<EpisodeOutcome>) -> Evaluation {
        let rate = episodes.iter().filter(|o| o.success).count() as f64 / episodes.len().max(1) as f64;
        Evaluation { rate, episodes }
    }
}

/// Held-out episodes 0..episodes. Success: final tip-to-box distance under `tol`.
pub fn evaluate(
    model: &Arc<MjModel>,
    controller: &Controller,
    episodes: usize,
    steps: usize,
    tol: f64,
) -> Result<Evaluation> {
    Ok(Evaluation::of(run_episodes(model, controller, 0..episodes, steps, tol)?))
}

// ANCHOR: deploy
/// Runs held-out episodes side by side (one env each) so the clone answers one batch per
/// step. Episode e's placement comes from environment seed EVAL_SEED_BASE + e alone, so a
/// range of episodes gives the same outcomes as the same episodes inside a longer run.
pub fn run_episodes(
    model: &Arc<MjModel>,
    controller: &Controller,
    episodes: Range<usize>,
    steps: usize,
    tol: f64,
) -> Result<Vec<EpisodeOutcome>> {
    let seeds: Vec<u64> = episodes.clone().map(|e| EVAL_SEED_BASE + e as u64).collect();
    let mut envs = seeds.iter().map(|_| ReachEnv::new(model.clone())).collect::<Result<Vec<_>>>()?;
    let mut obs: Vec<Obs> = envs.iter_mut().zip(&seeds).map(|(env, s)| env.reset(*s)).collect();
    let boxes: Vec<[f64; 3]> = envs.iter().map(|e| e.box_pos()).collect();
    let mut rngs: Vec<Rng> = match controller {
        Controller::Scripted(Scripted::Random { seed }) => {
            episodes.clone().map(|e| Rng::new(seed * 1000 + e as u64)).collect()
        }
        _ => Vec::new(),
    };
    let targets: Vec<Action> = obs.iter().map(|o| expert::target(o[6] as f64, o[7] as f64)).collect();
    let mut tips: Vec<Vec<[f64; 3]>> = envs.iter().map(|e| vec![e.tip()]).collect();
    let mut dists: Vec<Vec<f64>> = envs.iter().map(|e| vec![e.distance()]).collect();
    for _ in 0..steps {
        let actions: Vec<Action> = match controller {
            Controller::Clone { policy, obs_swap } => {
                let seen: Vec<Obs> = obs
                    .iter()
                    .map(|o| {
                        let mut o = *o;
                        if *obs_swap {
                            o.swap(6, 7);
                        }
                        o
                    })
                    .collect();
                policy.act_batch(&seen)?
            }
            Controller::Scripted(Scripted::NoOp) => vec![HOME; envs.len()],
            Controller::Scripted(Scripted::Random { .. }) => envs
                .iter()
                .zip(rngs.iter_mut())
                .map(|(env, rng)| {
                    let range = env.ctrlrange();
                    let mut a = [0.0; ACT_DIM];
                    for j in 0..ACT_DIM {
                        a[j] = rng.uniform(range[j][0], range[j][1]);
                    }
                    a
                })
                .collect(),
            Controller::Scripted(Scripted::Expert) => targets.clone(),
        };
        for (i, env) in envs.iter_mut().enumerate() {
            obs[i] = env.step(&actions[i]);
            tips[i].push(env.tip());
            dists[i].push(env.distance());
        }
    }
    Ok(envs
        .iter()
        .enumerate()
        .map(|(i, env)| {
            let final_distance = env.distance();
            EpisodeOutcome {
                env_seed: seeds[i],
                box_pos: boxes[i],
                tip: std::mem::take(&mut tips[i]),
                distance: std::mem::take(&mut dists[i]),
                final_distance,
                success: final_distance < tol,
            }
        })
        .collect())
}
// ANCHOR_END: deploy

/// Everything a run measures about one deployed policy on the held-out placements.
#[derive(Clone, Debug)]
pub struct Evaluations {
    /// The clone as deployed: swapped inputs when the run is `--break obs_swap`.
    pub clone: Evaluation,
    /// The clone fed the right inputs (what rollouts.json draws as "clone").
    pub clean: Evaluation,
    /// The clone fed box_x and box_y swapped.
    pub obs_swap: Evaluation,
    pub noop: Evaluation,
    pub random: Evaluation,
    pub expert: Evaluation,
    /// Each rate's [`key`], under the rate's name (`clone`, `obs_swap_clone`, `noop`,
    /// `random`, `expert`): pooling over seeds counts one computation once.
    pub keys: BTreeMap<String, String>,
    /// Which of the five (in [`EVALUATIONS`] order) were taken from the memo rather than
    /// made here.
    pub taken: [bool; EVALUATIONS],
}

/// A policy as deployed, with what it computes: its engine and the sha256 of its weights.
/// Two evaluations of one `id` on the same placements are one computation.
pub struct Deployed<'a> {
    pub policy: &'a dyn BatchPolicy,
    pub id: String,
}

impl Deployed<'_> {
    /// A tch policy, by the sha256 of its weights and statistics.
    pub fn of_policy(policy: &Policy) -> Deployed<'_> {
        Deployed { policy, id: format!("tch weights {}", policy.sha256()) }
    }

    /// The id of an ONNX file (by the sha256 of its bytes) deployed through tract.
    pub fn onnx_id(file_sha256: &str) -> String {
        format!("onnx file {file_sha256} through tract")
    }
}

/// The sha256 of everything an evaluation reads: who drives (for the clone, its [`Deployed`]
/// id), the placements, the steps and the tolerance. The model is the run's, the same for
/// every run of a check (merge refuses shards of other settings). `--break obs_swap` is not
/// in it: both clone evaluations are made whatever the break, which only picks the one
/// reported as `clone`. A setting that changed how a controller runs would have to be.
pub fn key(driver: &str, episodes: usize, steps: usize, tol: f64) -> String {
    let text = format!(
        "evaluation 1; driver: {driver}; placements: env seeds {EVAL_SEED_BASE} to {}; steps: {steps}; tolerance bits: {:016x}",
        EVAL_SEED_BASE + episodes as u64,
        tol.to_bits()
    );
    crate::files::sha256_hex(text.as_bytes())
}

/// The evaluations every run makes: the clone clean and swapped, no-op, random, the expert.
pub const EVALUATIONS: usize = 5;

/// The physics steps of one evaluation at `cfg`: every held-out episode, every control step.
pub fn physics_steps(cfg: &RunConfig) -> usize {
    cfg.eval_episodes * cfg.steps * crate::sim::PHYSICS_STEPS_PER_ACTION
}

/// Episodes per piece of a baseline's evaluation that a worker thread takes at a time.
const EPISODES_PER_PIECE: usize = 5;

/// The five evaluations of every run, in order: the clone clean, the clone with box_x and
/// box_y swapped, then no-op, random and the expert.
const CLEAN: usize = 0;
const SWAPPED: usize = 1;
/// The no-op's place: its servos hold HOME, which steps faster than a moving arm.
pub const NOOP: usize = 2;

fn scripted(i: usize, seed: u64) -> Scripted {
    [Scripted::NoOp, Scripted::Random { seed }, Scripted::Expert][i - NOOP]
}

fn driver(i: usize, policy_id: &str, seed: u64) -> String {
    match i {
        CLEAN => format!("clone {policy_id}"),
        SWAPPED => format!("clone {policy_id}, box_x and box_y swapped"),
        _ => match scripted(i, seed) {
            Scripted::NoOp => "no-op".to_string(),
            Scripted::Random { seed } => format!("random, seed {seed}"),
            Scripted::Expert => "the scripted expert".to_string(),
        },
    }
}

/// The clone (clean and swapped) next to no-op, random and the expert: the evaluations every
/// run makes, for any policy. With a `memo`, each is taken from it when another run of the
/// check made the same one (same [`key`]), and what this run makes goes into it. The outcomes
/// do not depend on `threads` or on the memo: each episode is a function of its inputs alone.
/// `on_done(done, 5)` is told as each evaluation completes.
pub fn evaluate_all(
    model: &Arc<MjModel>,
    deployed: &Deployed,
    cfg: &RunConfig,
    threads: usize,
    memo: Option<&Memo<Evaluation>>,
    on_done: &mut dyn FnMut(usize, usize),
) -> Result<Evaluations> {
    let (n, steps, tol) = (cfg.eval_episodes, cfg.steps, cfg.success_tol);
    let keys: Vec<String> =
        (0..EVALUATIONS).map(|i| key(&driver(i, &deployed.id, cfg.seed), n, steps, tol)).collect();
    let mut got: [Option<Evaluation>; EVALUATIONS] = Default::default();
    let mut taken = [false; EVALUATIONS];
    let (mut mine, mut elsewhere) = (Vec::new(), Vec::new());
    for (i, k) in keys.iter().enumerate() {
        match memo.map(|m| m.lookup(k)) {
            None => mine.push((i, None)),
            Some(Lookup::Mine(claim)) => mine.push((i, Some(claim))),
            Some(Lookup::Made(e)) => {
                got[i] = Some(e);
                taken[i] = true;
            }
            Some(Lookup::Making) => elsewhere.push(i),
        }
    }
    let mut done = got.iter().flatten().count();
    let mut tick = || {
        done += 1;
        on_done(done, EVALUATIONS)
    };
    let which: Vec<usize> = mine.iter().map(|(i, _)| *i).collect();
    let made = make(model, deployed.policy, cfg, threads, &which, &mut tick)?;
    for ((i, claim), e) in mine.into_iter().zip(made) {
        if let Some(claim) = claim {
            claim.fill(&e);
        }
        got[i] = Some(e);
    }
    // Only now, with this run's own claims filled, may it wait on another's.
    for i in elsewhere {
        got[i] = Some(match memo.and_then(|m| m.wait(&keys[i])) {
            Some(e) => {
                taken[i] = true;
                e
            }
            None => make(model, deployed.policy, cfg, threads, &[i], &mut || {})?.remove(0),
        });
        tick();
    }
    let [clean, obs_swap, noop, random, expert] = got.map(|e| e.expect("every evaluation made or taken"));
    let swapped = cfg.break_ == Some(Break::ObsSwap);
    let clone = if swapped { obs_swap.clone() } else { clean.clone() };
    let names = [
        ("clone", if swapped { SWAPPED } else { CLEAN }),
        ("obs_swap_clone", SWAPPED),
        ("noop", NOOP),
        ("random", 3),
        ("expert", 4),
    ];
    let keys = names.iter().map(|(name, i)| (name.to_string(), keys[*i].clone())).collect();
    Ok(Evaluations { clone, clean, obs_swap, noop, random, expert, keys, taken })
}

/// Makes the evaluations `which` (indices in the order above), in that order. The clone's run
/// on the calling thread (a tch policy is not `Sync`); the scripted ones are cut into pieces
/// of episodes that `threads - 1` workers, then the caller, take in turn.
fn make(
    model: &Arc<MjModel>,
    policy: &dyn BatchPolicy,
    cfg: &RunConfig,
    threads: usize,
    which: &[usize],
    tick: &mut dyn FnMut(),
) -> Result<Vec<Evaluation>> {
    let (n, steps, tol) = (cfg.eval_episodes, cfg.steps, cfg.success_tol);
    let scripted_ones: Vec<usize> = which.iter().copied().filter(|i| *i > SWAPPED).collect();
    let pieces: Vec<(usize, Range<usize>)> = scripted_ones
        .iter()
        .flat_map(|&i| {
            (0..n).step_by(EPISODES_PER_PIECE).map(move |e| (i, e..(e + EPISODES_PER_PIECE).min(n)))
        })
        .collect();
    let (clones, finished) = crate::budget::share_out(
        &pieces,
        threads,
        || -> Result<BTreeMap<usize, Evaluation>> {
            let mut out = BTreeMap::new();
            for &i in which.iter().filter(|i| **i <= SWAPPED) {
                let controller = Controller::Clone { policy, obs_swap: i == SWAPPED };
                out.insert(i, evaluate(model, &controller, n, steps, tol)?);
                tick();
            }
            Ok(out)
        },
        |(i, range)| {
            run_episodes(model, &Controller::Scripted(scripted(*i, cfg.seed)), range.clone(), steps, tol)
        },
    );
    let mut made = clones?;
    let mut outcomes: BTreeMap<usize, Vec<EpisodeOutcome>> = BTreeMap::new();
    for ((i, _), part) in pieces.iter().zip(finished) {
        outcomes.entry(*i).or_default().extend(part?);
    }
    for i in scripted_ones {
        made.insert(i, Evaluation::of(outcomes.remove(&i).unwrap_or_default()));
        tick();
    }
    Ok(which.iter().map(|i| made.remove(i).expect("each one asked for is made")).collect())
}
