//! The floors `bench` sets each stage against: what this machine can do at best, measured
//! here (seconds per physics step, the fastest f32 GEMM on one core and on all), and a quick
//! probe of the same figures to take just before and just after each timed run, so a run is
//! set against the machine of its own minute. The host's speed swings within a minute, and a
//! floor from another minute made a run look 1.3x or 1.8x its floor by chance.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use mujoco_rs::prelude::*;

use crate::config::{EVAL_SEED_BASE, RunConfig};
use crate::expert;
use crate::sim::{PHYSICS_STEPS_PER_ACTION, ReachEnv};

/// A figure at the machine's best and at its pace: the best of several timed batches (a
/// neighbour's burst lands on some, and the best is the hardware's own figure) and their
/// median (what the host gave over those seconds; on a shared host whose vCPUs share cores
/// with other guests, 50 ms batches of one GEMM were seen between 11 and 61 GFLOP/s within
/// six seconds).
#[derive(Clone, Copy, Debug)]
pub struct Rate {
    pub best: f64,
    pub pace: f64,
}

/// Seconds per `mj_step` on the box scene while the expert reaches, one thread, over
/// `episodes` episodes of `steps` actions: what recording steps through, and most of
/// evaluation; or, with `held`, while the servos hold HOME, as the no-op baseline does (a held
/// pose steps about twice as fast). Each episode is timed three times: `best` sums each
/// episode's best pass, `pace` its median one.
pub fn seconds_per_mj_step(model: &Arc<MjModel>, episodes: usize, steps: usize, held: bool) -> Result<Rate> {
    let mut env = ReachEnv::new(model.clone())?;
    let mut passes = vec![Vec::with_capacity(3); episodes];
    for _ in 0..3 {
        for (e, times) in passes.iter_mut().enumerate() {
            let obs = env.reset(EVAL_SEED_BASE + e as u64);
            let target = if held { crate::sim::HOME } else { expert::target(obs[6] as f64, obs[7] as f64) };
            let t = Instant::now();
            for _ in 0..steps {
                env.step(&target);
            }
            times.push(t.elapsed().as_secs_f64());
        }
    }
    let per_step = (episodes * steps * PHYSICS_STEPS_PER_ACTION) as f64;
    for t in &mut passes {
        t.sort_by(f64::total_cmp);
    }
    let sum = |pick: fn(&[f64]) -> f64| passes.iter().map(|t| pick(t)).sum::<f64>() / per_step;
    Ok(Rate { best: sum(|t| t[0]), pace: sum(|t| t[t.len() / 2]) })
}

/// The cores' time so far, from /proc/stat's first line: (stolen, all), in clock ticks.
/// Steal is time our vCPUs were ready to run while the hypervisor ran another guest.
pub fn cpu_ticks() -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let ticks: Vec<u64> =
        stat.lines().next()?.split_whitespace().skip(1).filter_map(|t| t.parse().ok()).collect();
    // user nice system idle iowait irq softirq steal (guest time is inside user already).
    Some((*ticks.get(7)?, ticks.iter().take(8).sum()))
}

/// Steal's share of the cores' time between two readings of [`cpu_ticks`].
pub fn steal_share(from: Option<(u64, u64)>, to: Option<(u64, u64)>) -> Option<f64> {
    let ((s0, t0), (s1, t1)) = (from?, to?);
    (t1 > t0).then(|| (s1.saturating_sub(s0)) as f64 / (t1 - t0) as f64)
}

/// The GEMM kernels libtorch offers on a CPU: its matmul (MKL's sgemm where libtorch has
/// MKL), and oneDNN's inner product (`mkldnn_linear`), which is not tied to a CPU vendor. The
/// floor takes the faster: it must be the hardware's, and MKL may take a slow path off Intel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Gemm {
    Matmul,
    OneDnn,
}

/// f32 GEMM throughput here, in FLOP/s: [m, k] x [k, n] with `threads` threads, over
/// `batches` timed batches of `reps` calls.
pub fn gemm_rate(kernel: Gemm, threads: usize, (m, k, n): Shape, reps: usize, batches: usize) -> Rate {
    tch::set_num_threads(threads as i32);
    let f32 = (tch::Kind::Float, tch::Device::Cpu);
    let a = tch::Tensor::rand([m, k], f32);
    let run: Box<dyn Fn()> = match kernel {
        Gemm::Matmul => {
            let (b, out) = (tch::Tensor::rand([k, n], f32), tch::Tensor::zeros([m, n], f32));
            Box::new(move || {
                let _ = a.mm_out(&out, &b);
            })
        }
        Gemm::OneDnn => {
            // Both operands in oneDNN's own layout, as a training written for it would keep them.
            let (a, w) = (a.to_mkldnn(), tch::Tensor::rand([n, k], f32).to_mkldnn());
            Box::new(move || {
                let _ = a.mkldnn_linear(&w, None::<tch::Tensor>);
            })
        }
    };
    run(); // warm up
    let t = batch_seconds(batches, || (0..reps).for_each(|_| run()));
    let flops = (2 * m * k * n * reps as i64) as f64;
    Rate { best: flops / t[0], pace: flops / t[t.len() / 2] }
}

/// Seconds of each of `batches` timed calls of `batch`, shortest first.
fn batch_seconds(batches: usize, mut batch: impl FnMut()) -> Vec<f64> {
    let mut t: Vec<f64> = (0..batches.max(1))
        .map(|_| {
            let t = Instant::now();
            batch();
            t.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t
}

/// f32 GEMM throughput of `copies` threads at once, each running libtorch's matmul on its own
/// [m, k] x [k, n] with one intra-op thread (as training's lanes do), in FLOP/s all told.
pub fn concurrent_gemm_rate(copies: usize, shape: Shape, reps: usize, batches: usize) -> Rate {
    let threads = tch::get_num_threads();
    let rates: Vec<Rate> = std::thread::scope(|scope| {
        let lanes: Vec<_> = (0..copies.max(1))
            .map(|_| scope.spawn(move || gemm_rate(Gemm::Matmul, 1, shape, reps, batches)))
            .collect();
        lanes.into_iter().map(|l| l.join().unwrap_or(Rate { best: 0.0, pace: 0.0 })).collect()
    });
    tch::set_num_threads(threads);
    // The copies' batches were started together and overlapped, so the sums are what the
    // cores did side by side.
    Rate { best: rates.iter().map(|r| r.best).sum(), pace: rates.iter().map(|r| r.pace).sum() }
}

/// The CPU's f32 fused multiply-add rate on one thread at best, in FLOP/s, and the vector
/// width that reached it: twelve independent chains of FMAs, no memory traffic, best of ten
/// batches, in each width the CPU has (AVX-512 is no faster than AVX2 where it runs on 256-bit
/// units). No GEMM reaches it; it shows how close the fastest one comes, so a floor set by a
/// library's GEMM can be told from the silicon's.
pub fn fma_peak() -> (f64, &'static str) {
    let mut widths: Vec<(f64, &'static str)> = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        const BATCH: usize = 4_000_000;
        let rate = |chains: fn(usize) -> f64, lanes: usize| {
            // The count passes through black_box after the clock is read, so the pure loop
            // cannot be moved ahead of it.
            let least = batch_seconds(10, || {
                std::hint::black_box(chains(std::hint::black_box(BATCH)));
            })[0];
            (12 * BATCH * lanes * 2) as f64 / least
        };
        use std::arch::is_x86_feature_detected as has;
        if has!("avx2") && has!("fma") {
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            widths.push((rate(|n| unsafe { fma_chains_avx2(n) }, 8), "AVX2"));
        }
        if has!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked above).
            widths.push((rate(|n| unsafe { fma_chains_avx512(n) }, 16), "AVX-512"));
        }
    }
    widths.into_iter().max_by(|a, b| a.0.total_cmp(&b.0)).unwrap_or((f64::NAN, "no FMA unit measured"))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_chains_avx512(n: usize) -> f64 {
    use std::arch::x86_64::*;
    let (b, c) = (_mm512_set1_ps(1.000_000_1), _mm512_set1_ps(1e-7));
    let mut acc = [_mm512_set1_ps(1.0); 12];
    for _ in 0..n {
        for a in &mut acc {
            *a = _mm512_fmadd_ps(*a, b, c);
        }
    }
    acc.iter().map(|a| _mm512_reduce_add_ps(*a) as f64).sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_chains_avx2(n: usize) -> f64 {
    use std::arch::x86_64::*;
    let (b, c) = (_mm256_set1_ps(1.000_000_1), _mm256_set1_ps(1e-7));
    let mut acc = [_mm256_set1_ps(1.0); 12];
    for _ in 0..n {
        for a in &mut acc {
            *a = _mm256_fmadd_ps(*a, b, c);
        }
    }
    let mut lanes = [0f32; 8];
    let mut sum = 0.0;
    for a in &acc {
        // SAFETY: eight f32 lanes into an eight-float array.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *a) };
        sum += lanes.iter().map(|&x| x as f64).sum::<f64>();
    }
    sum
}

/// Which GEMM library libtorch was built with (its CPU matmul goes to MKL when present).
pub fn gemm_library() -> &'static str {
    if tch::utils::has_mkl() { "MKL sgemm" } else { "libtorch's BLAS" }
}

/// A GEMM's shape, [m, k] x [k, n].
pub type Shape = (i64, i64, i64);

/// One GEMM measurement a floor can come from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kernel {
    /// The kernel on one thread.
    One(Gemm, Shape),
    /// The kernel with a thread on every core.
    All(Gemm, Shape),
    /// One single-threaded matmul per core at once, as training's lanes run them.
    Lanes(Shape),
}

impl Kernel {
    /// Its rate in FLOP/s over `batches` batches of `reps` calls.
    fn rate(self, reps: usize, batches: usize) -> Rate {
        let cores = crate::wallclock::cores();
        match self {
            Kernel::One(g, s) => gemm_rate(g, 1, s, reps, batches),
            Kernel::All(g, s) => gemm_rate(g, cores, s, reps, batches),
            Kernel::Lanes(s) => concurrent_gemm_rate(cores, s, reps, batches),
        }
    }

    /// The full measurement's figure: the best of five batches.
    fn best(self, reps: usize) -> f64 {
        self.rate(reps, 5).best
    }

    /// Its rate again, quickly: ten batches of about 2 GFLOP (20 to 100 ms on these machines).
    fn probe(self) -> Rate {
        let (Kernel::One(_, (m, k, n)) | Kernel::All(_, (m, k, n)) | Kernel::Lanes((m, k, n))) = self;
        self.rate((2e9 / (2 * m * k * n) as f64).ceil().max(1.0) as usize, 10)
    }
}

/// The two figures a stage's floor is made of: seconds per physics step on one thread, and
/// the fastest f32 GEMM rate on all cores together (one core's, for a process held to one).
#[derive(Clone, Copy, Debug)]
pub struct Machine {
    pub mj_step: f64,
    /// Seconds per physics step while the servos hold a pose (the no-op baseline's).
    pub mj_held: f64,
    pub gemm_all_cores: f64,
    pub cores: usize,
}

impl Machine {
    /// The least time `steps` physics steps of a moving arm, `held` ones of a held pose and
    /// `flops` of training can take here, each spread over every core.
    pub fn floor(&self, steps: usize, held: usize, flops: f64) -> f64 {
        (steps as f64 * self.mj_step + held as f64 * self.mj_held) / self.cores as f64
            + flops / self.gemm_all_cores
    }
}

/// The kernels that reached the one-core and the all-core peaks: what a probe measures again.
#[derive(Clone, Copy, Debug)]
pub struct Peaks {
    pub one: Kernel,
    pub all: Kernel,
}

/// A floor's figures: seconds per physics step, and the GEMM peak in FLOP/s on one core and
/// on all.
#[derive(Clone, Copy, Debug)]
pub struct Figures {
    pub mj_step: f64,
    pub mj_held: f64,
    pub one: f64,
    pub all: f64,
}

impl Figures {
    /// The machine for a process with `cores` cores.
    pub fn machine(&self, cores: usize) -> Machine {
        let gemm_all_cores = if cores > 1 { self.all.max(self.one) } else { self.one };
        Machine { mj_step: self.mj_step, mj_held: self.mj_held, gemm_all_cores, cores }
    }

    /// The faster of two, figure by figure.
    pub fn faster(self, other: Figures) -> Figures {
        Figures {
            mj_step: self.mj_step.min(other.mj_step),
            mj_held: self.mj_held.min(other.mj_held),
            one: self.one.max(other.one),
            all: self.all.max(other.all),
        }
    }

    /// Their mean, figure by figure.
    pub fn mean(self, other: Figures) -> Figures {
        Figures {
            mj_step: (self.mj_step + other.mj_step) / 2.0,
            mj_held: (self.mj_held + other.mj_held) / 2.0,
            one: (self.one + other.one) / 2.0,
            all: (self.all + other.all) / 2.0,
        }
    }
}

/// The floors' figures measured again in about three seconds (`mj_step` over ten episodes,
/// the two peak kernels), at the machine's best and at the host's pace.
#[derive(Clone, Copy, Debug)]
pub struct Probe {
    pub best: Figures,
    pub pace: Figures,
}

impl Peaks {
    pub fn probe(&self, model: &Arc<MjModel>, steps: usize) -> Result<Probe> {
        let mj = seconds_per_mj_step(model, 10, steps, false)?;
        let held = seconds_per_mj_step(model, 10, steps, true)?;
        let (one, all) = (self.one.probe(), self.all.probe());
        Ok(Probe {
            best: Figures { mj_step: mj.best, mj_held: held.best, one: one.best, all: all.best },
            pace: Figures { mj_step: mj.pace, mj_held: held.pace, one: one.pace, all: all.pace },
        })
    }
}

impl Probe {
    /// Two probes, one on either side of a run: the machine at its best in those minutes
    /// (the faster figure of each pair: a busy moment on one side does not lower the
    /// floor), and the host's pace over them (the mean of the two paces).
    pub fn around(self, after: Probe) -> Probe {
        Probe { best: self.best.faster(after.best), pace: self.pace.mean(after.pace) }
    }
}

/// What the machine can do at best, measured in full once: seconds per physics step, and the
/// GEMM rates in FLOP/s of every kernel and shape a floor may come from.
pub struct Floors {
    pub mj: f64,
    /// `mj` while the servos hold a pose.
    pub mj_held: f64,
    /// libtorch's matmul, 1024^3, on one core and on all.
    pub peak_one: f64,
    pub peak_all: f64,
    /// The shapes one training step multiplies (rows = batch size), at one thread: whole,
    /// and in the halves each of the step's two parts multiplies (`crate::mlp`).
    pub shapes: [(&'static str, Shape); 6],
    pub shape_flops: Vec<f64>,
    /// oneDNN's inner product where libtorch has it: 1024^3 on one core and on all, and
    /// the hidden layer's shape with half the rows on one.
    pub onednn: Option<[f64; 3]>,
    /// One single-threaded matmul per core at once, on the hidden layer's shape with half the
    /// rows: what training's lanes multiply side by side.
    pub lanes_at_once: f64,
    /// [`fma_peak`]: the silicon's rate on one core, for comparison.
    pub fma: (f64, &'static str),
}

const BIG: Shape = (1024, 1024, 1024);

impl Floors {
    pub fn measure(model: &Arc<MjModel>, cfg: &RunConfig) -> Result<Floors> {
        let mj = seconds_per_mj_step(model, 20, cfg.steps, false)?.best;
        let mj_held = seconds_per_mj_step(model, 20, cfg.steps, true)?.best;
        let peak_one = Kernel::One(Gemm::Matmul, BIG).best(10);
        let peak_all = Kernel::All(Gemm::Matmul, BIG).best(20);
        let (b, h) = (cfg.batch_size as i64, cfg.hidden_dim as i64);
        let (obs, act) = (crate::sim::OBS_DIM as i64, crate::sim::ACT_DIM as i64);
        let shapes = [
            ("hidden x hidden (forward, input grad)", (b, h, h)),
            ("the same, half the rows", (b / 2, h, h)),
            ("weight grad, hidden x hidden", (h, b, h)),
            ("the same, half the units", (h / 2, b, h)),
            ("first layer forward", (b, obs, h)),
            ("output layer forward", (b, h, act)),
        ];
        let shape_flops = shapes.iter().map(|(_, s)| Kernel::One(Gemm::Matmul, *s).best(200)).collect();
        let onednn = tch::utils::has_mkldnn().then(|| {
            [
                Kernel::One(Gemm::OneDnn, BIG).best(10),
                Kernel::All(Gemm::OneDnn, BIG).best(20),
                Kernel::One(Gemm::OneDnn, (b / 2, h, h)).best(200),
            ]
        });
        let lanes_at_once = Kernel::Lanes((b / 2, h, h)).best(200);
        let fma = fma_peak();
        Ok(Floors { mj, mj_held, peak_one, peak_all, shapes, shape_flops, onednn, lanes_at_once, fma })
    }

    /// The half-rows hidden shape, the one training's lanes each multiply.
    pub fn half(&self) -> Shape {
        self.shapes[1].1
    }

    /// The fastest kernel on one core and on all, whichever library it is in: the floor must
    /// be the hardware's, and MKL may take a slow path off Intel.
    pub fn peaks(&self) -> (Peaks, Figures) {
        let mut one = vec![(Kernel::One(Gemm::Matmul, BIG), self.peak_one)];
        one.extend(
            self.shapes.iter().zip(&self.shape_flops).map(|((_, s), f)| (Kernel::One(Gemm::Matmul, *s), *f)),
        );
        let mut all = vec![
            (Kernel::All(Gemm::Matmul, BIG), self.peak_all),
            (Kernel::Lanes(self.half()), self.lanes_at_once),
        ];
        if let Some([o, a, h]) = self.onednn {
            one.extend([(Kernel::One(Gemm::OneDnn, BIG), o), (Kernel::One(Gemm::OneDnn, self.half()), h)]);
            all.push((Kernel::All(Gemm::OneDnn, BIG), a));
        }
        let best = |v: Vec<(Kernel, f64)>| {
            v.into_iter().fold((Kernel::Lanes(BIG), 0.0), |a, b| if b.1 > a.1 { b } else { a })
        };
        let ((one, one_rate), (all, all_rate)) = (best(one), best(all));
        (
            Peaks { one, all },
            Figures { mj_step: self.mj, mj_held: self.mj_held, one: one_rate, all: all_rate },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steal_is_the_stolen_share_of_the_ticks_between_two_readings() {
        assert_eq!(steal_share(Some((10, 1000)), Some((60, 2000))), Some(0.05));
        // No time between them, or a reading missing: nothing to say.
        assert_eq!(steal_share(Some((10, 1000)), Some((10, 1000))), None);
        assert_eq!(steal_share(None, Some((10, 1000))), None);
        // This machine's /proc/stat reads, with steal inside the total.
        let (stolen, all) = cpu_ticks().expect("/proc/stat's cpu line");
        assert!(stolen <= all && all > 0);
    }

    #[test]
    fn two_probes_give_the_faster_figures_at_best_and_the_mean_at_pace() {
        let fig = |mj_step, one, all| Figures { mj_step, mj_held: mj_step / 2.0, one, all };
        let before = Probe { best: fig(20e-6, 100e9, 180e9), pace: fig(30e-6, 60e9, 120e9) };
        let after = Probe { best: fig(15e-6, 90e9, 200e9), pace: fig(40e-6, 40e9, 100e9) };
        let p = before.around(after);
        assert_eq!((p.best.mj_step, p.best.one, p.best.all), (15e-6, 100e9, 200e9));
        let near = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b;
        assert!(near(p.pace.mj_step, 35e-6) && near(p.pace.one, 50e9) && near(p.pace.all, 110e9), "{p:?}");
        // A process held to one core has one core's rate; two cores, the faster of the two.
        assert_eq!(p.best.machine(1).gemm_all_cores, 100e9);
        assert_eq!(p.best.machine(2).gemm_all_cores, 200e9);
        assert_eq!(fig(1e-6, 90e9, 80e9).machine(2).gemm_all_cores, 90e9);
    }
}
