//! The policy's MLP written out for training speed: parameters, gradients and Adam's moments
//! each live in one flat buffer, the forward and backward passes are a dozen `mm`/`addmm`
//! calls into preallocated tensors, and no autograd graph is built. The maths is exactly what
//! `Policy::forward` + `mse_loss` + `backward` + `nn::Adam` compute (PyTorch's formulas); only
//! the bookkeeping differs, and every op is a deterministic single-threaded libtorch kernel,
//! so a run stays a pure function of its seed.
//!
//! With two lanes, a second thread takes half the minibatch's rows through the hidden layers
//! (the forward's big GEMM), then the work of the backward that does not sit on the chain
//! from the loss back to the input: the weight and bias gradients of every layer but the
//! first (one of the two big GEMMs of a hidden layer's backward), then Adam over those
//! layers. Each op runs the same kernel on the same data whichever thread runs it, and one
//! lane cuts the rows the same way, so the bits do not depend on the lane count.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tch::{Kind, Tensor};

use crate::config::LossSpace;
use crate::policy::Policy;

/// Slices of a flat buffer, one (weight, bias) pair per layer. `w` is the weight as
/// nn.Linear holds it, [out, in]; `wt` is its transpose, [in, out]. One of the two is the
/// buffer's own layout and the other a view (views stay valid under in-place updates).
struct Layers {
    w: Vec<Tensor>,
    wt: Vec<Tensor>,
    b: Vec<Tensor>,
    /// The last layer's bias as a column, [out, 1], for its transposed output.
    b_col: Tensor,
}

/// Whether layer (fan_in, fan_out) keeps its weight as [in, out]: its weight gradient is
/// then the GEMM input^T x grad with the long side contiguous, which MKL runs in half the
/// time of the [out, in] one when the input is narrow (the 9 observations: 10 us vs 27 us).
fn stored_transposed(fan_in: i64, fan_out: i64) -> bool {
    fan_in < fan_out
}

impl Layers {
    fn views(flat: &Tensor, dims: &[i64]) -> Layers {
        let (mut w, mut wt, mut b, mut at) = (Vec::new(), Vec::new(), Vec::new(), 0);
        for d in dims.windows(2) {
            let (fan_in, fan_out) = (d[0], d[1]);
            let slab = flat.narrow(0, at, fan_in * fan_out);
            if stored_transposed(fan_in, fan_out) {
                let t = slab.view([fan_in, fan_out]);
                w.push(t.tr());
                wt.push(t);
            } else {
                let n = slab.view([fan_out, fan_in]);
                wt.push(n.tr());
                w.push(n);
            }
            at += fan_in * fan_out;
            b.push(flat.narrow(0, at, fan_out));
            at += fan_out;
        }
        let last = &b[b.len() - 1];
        let b_col = last.view([last.numel() as i64, 1]);
        Layers { w, wt, b, b_col }
    }

    fn shallow(&self) -> Layers {
        let all = |v: &[Tensor]| v.iter().map(Tensor::shallow_clone).collect();
        Layers { w: all(&self.w), wt: all(&self.wt), b: all(&self.b), b_col: self.b_col.shallow_clone() }
    }
}

fn n_params(dims: &[i64]) -> i64 {
    dims.windows(2).map(|d| d[0] * d[1] + d[1]).sum()
}

/// A minibatch and the buffers of one batch size, allocated once. Index i is layer i's
/// output: post-ReLU for hidden layers. The last layer writes its output transposed,
/// [out, rows]: with 6 outputs that GEMM is W x h^T, which MKL runs 2.5 times faster than
/// h x W^T; the loss's gradient then overwrites it in place.
struct Work {
    rows: i64,
    /// The step's input rows (a view the step points at its minibatch).
    x: Tensor,
    h: Vec<Tensor>,
    out_t: Tensor,
    out_flat: Tensor,
    /// Gradient w.r.t. each layer's output, [rows, out] (the last one a view of `out_t`).
    dh: Vec<Tensor>,
    /// Their transposes, [out, rows].
    dh_t: Vec<Tensor>,
}

impl Work {
    fn new(rows: i64, dims: &[i64]) -> Work {
        let f32 = (Kind::Float, tch::Device::Cpu);
        let hidden = &dims[1..dims.len() - 1];
        let h: Vec<Tensor> = hidden.iter().map(|&d| Tensor::zeros([rows, d], f32)).collect();
        let mut dh: Vec<Tensor> = hidden.iter().map(|&d| Tensor::zeros([rows, d], f32)).collect();
        let out_t = Tensor::zeros([dims[dims.len() - 1], rows], f32);
        let out_flat = out_t.view([-1]);
        dh.push(out_t.tr());
        let dh_t = dh.iter().map(|d| d.tr()).collect();
        let x = Tensor::zeros([rows, dims[0]], f32);
        Work { rows, x, h, out_t, out_flat, dh, dh_t }
    }

    fn shallow(&self) -> Work {
        let all = |v: &[Tensor]| v.iter().map(Tensor::shallow_clone).collect();
        Work {
            rows: self.rows,
            x: self.x.shallow_clone(),
            h: all(&self.h),
            out_t: self.out_t.shallow_clone(),
            out_flat: self.out_flat.shallow_clone(),
            dh: all(&self.dh),
            dh_t: all(&self.dh_t),
        }
    }

    /// Layer i's input: the minibatch for the first layer, else the layer below's output.
    fn input(&self, i: usize) -> &Tensor {
        if i == 0 { &self.x } else { &self.h[i - 1] }
    }
}

/// Every buffer a step touches. Each lane holds its own handles to the same storage.
struct Buffers {
    dims: Vec<i64>,
    params: Tensor,
    grads: Tensor,
    m: Tensor,
    v: Tensor,
    p: Layers,
    g: Layers,
    works: Vec<Work>,
}

/// Work a step can hand to the second lane; the first lane runs the same code inline.
enum Job {
    /// Every hidden layer's output for minibatch rows [from, to).
    Forward { work: usize, from: i64, to: i64 },
    /// Layer `layer`'s weight and bias gradients, from its output gradient and its input.
    Grads { work: usize, layer: usize },
    /// Adam over elements [from, to) of the flat buffers.
    Adam { from: usize, to: usize, step: AdamStep },
}

enum Msg {
    Job(Job),
    /// Buffers for a new batch size.
    Work(Work),
}

impl Buffers {
    fn shallow(&self) -> Buffers {
        Buffers {
            dims: self.dims.clone(),
            params: self.params.shallow_clone(),
            grads: self.grads.shallow_clone(),
            m: self.m.shallow_clone(),
            v: self.v.shallow_clone(),
            p: self.p.shallow(),
            g: self.g.shallow(),
            works: self.works.iter().map(Work::shallow).collect(),
        }
    }

    fn run(&self, job: &Job) {
        match *job {
            Job::Forward { work, from, to } => self.forward_rows(work, from, to),
            Job::Grads { work, layer } => self.weight_grads(work, layer),
            Job::Adam { from, to, step } => self.adam(from, to, step),
        }
    }

    /// h_i = relu(h_{i-1} W_i^T + b_i) for rows [from, to) of every hidden layer (a row's
    /// activations need only that row below), the bias and ReLU in one pass after a plain
    /// GEMM (addmm's bias path costs more than the add).
    fn forward_rows(&self, k: usize, from: i64, to: i64) {
        let wk = &self.works[k];
        let rows = |t: &Tensor| t.narrow(0, from, to - from);
        for i in 0..wk.h.len() {
            let mut h = rows(wk.input(i)).mm_out(&rows(&wk.h[i]), &self.p.wt[i]);
            let _ = h.internal_add_relu_(&self.p.b[i]);
        }
    }

    fn weight_grads(&self, k: usize, i: usize) {
        let (wk, g) = (&self.works[k], &self.g);
        let input = wk.input(i);
        if stored_transposed(self.dims[i], self.dims[i + 1]) {
            let _ = input.tr().mm_out(&g.wt[i], &wk.dh[i]);
        } else {
            let _ = wk.dh_t[i].mm_out(&g.w[i], input);
        }
        let _ = wk.dh[i].sum_intlist_out(&g.b[i], &[0i64][..], false, None::<Kind>);
    }

    /// Adam's update of elements [from, to): see [`AdamStep`].
    fn adam(&self, from: usize, to: usize, s: AdamStep) {
        let n = self.params.numel();
        assert!(from <= to && to <= n);
        let ptr = |t: &Tensor| {
            assert!(
                t.is_contiguous()
                    && t.kind() == Kind::Float
                    && t.numel() == n
                    && t.device() == tch::Device::Cpu
            );
            // SAFETY: `from` is within the n elements just checked.
            unsafe { (t.data_ptr() as *mut f32).add(from) }
        };
        let len = to - from;
        // SAFETY: four distinct flat f32 buffers of n elements (checked above) that this
        // trainer owns; each lane's range is its own, and no op reads them during Adam.
        let (ps, gs, ms, vs) = unsafe {
            (
                std::slice::from_raw_parts_mut(ptr(&self.params), len),
                std::slice::from_raw_parts(ptr(&self.grads) as *const f32, len),
                std::slice::from_raw_parts_mut(ptr(&self.m), len),
                std::slice::from_raw_parts_mut(ptr(&self.v), len),
            )
        };
        adam_update(ps, gs, ms, vs, s);
    }
}

/// The second lane: a thread that runs jobs in the order sent. Both sides spin before they
/// yield (a step waits on the other lane twice within about half a millisecond, and a
/// channel round trip costs 35 to 65 us on these machines), so a second lane is only started
/// when the run's core budget has room for it (`crate::budget`).
struct Helper {
    shared: Arc<Lane>,
    thread: Option<std::thread::JoinHandle<()>>,
}

#[derive(Default)]
struct Lane {
    queue: Mutex<VecDeque<Msg>>,
    /// Messages sent, and messages finished, so far.
    sent: AtomicU64,
    finished: AtomicU64,
    stop: AtomicBool,
}

/// Waits until `ready()`: spinning for up to 200 us (the usual wait is a few tens), then
/// yielding the core for up to 5 ms (so a machine with more runnable threads than cores runs
/// the one being waited for), then napping.
fn wait_until(ready: impl Fn() -> bool) {
    let start = Instant::now();
    while !ready() {
        let waited = start.elapsed();
        if waited < Duration::from_micros(200) {
            std::hint::spin_loop();
        } else if waited < Duration::from_millis(5) {
            std::thread::yield_now();
        } else {
            std::thread::sleep(Duration::from_micros(50));
        }
    }
}

impl Helper {
    fn start(mut buffers: Buffers) -> Helper {
        let shared = Arc::new(Lane::default());
        let lane = shared.clone();
        // libtorch's intra-op thread count is per thread: this lane's kernels get the
        // first lane's, as they get its float mode.
        let threads = tch::get_num_threads();
        let thread = std::thread::spawn(move || {
            tch::set_num_threads(threads);
            let _ftz = FlushSubnormals::on();
            let mut done = 0;
            loop {
                wait_until(|| lane.sent.load(Ordering::Acquire) > done || lane.stop.load(Ordering::Acquire));
                if lane.sent.load(Ordering::Acquire) == done {
                    return; // stopped, with nothing left to do
                }
                let msg = lane.queue.lock().unwrap_or_else(|e| e.into_inner()).pop_front();
                match msg {
                    Some(Msg::Job(job)) => buffers.run(&job),
                    Some(Msg::Work(w)) => buffers.works.push(w),
                    None => return,
                }
                done += 1;
                lane.finished.store(done, Ordering::Release);
            }
        });
        Helper { shared, thread: Some(thread) }
    }

    fn send(&self, msg: Msg) {
        self.shared.queue.lock().unwrap_or_else(|e| e.into_inner()).push_back(msg);
        self.shared.sent.fetch_add(1, Ordering::Release);
    }

    /// Returns once every message sent so far is finished.
    fn sync(&self) {
        let sent = self.shared.sent.load(Ordering::Acquire);
        let alive = || self.thread.as_ref().is_some_and(|t| !t.is_finished());
        wait_until(|| self.shared.finished.load(Ordering::Acquire) >= sent || !alive());
        // A kernel that panicked on the lane is a bug here, not a user's mistake.
        assert!(self.shared.finished.load(Ordering::Acquire) >= sent, "the training helper thread stopped");
    }
}

impl Drop for Helper {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The MLP's parameters and gradients, and Adam's state, as flat f32 buffers.
pub struct Mlp {
    buf: Buffers,
    loss: LossSpace,
    /// Per-output scale from normalised to raw units, as a column [out, 1] for the
    /// transposed output (used by `LossSpace::Raw` only).
    raw_scale: Tensor,
    adam: Adam,
    helper: Option<Helper>,
}

impl Mlp {
    /// Copies the policy's initial weights; `write_into` puts the trained ones back. `lanes`
    /// is 1 or 2 threads (more are not used); it changes the time a step takes, not its bits.
    pub fn from_policy(policy: &Policy, loss: LossSpace, raw_scale: &[f32], lr: f64, lanes: usize) -> Mlp {
        let layers = policy.layers();
        let mut dims = vec![layers[0].0.size()[1]];
        dims.extend(layers.iter().map(|(w, _)| w.size()[0]));
        let n = n_params(&dims);
        let z = || Tensor::zeros([n], (Kind::Float, tch::Device::Cpu));
        let (params, grads) = (z(), z());
        let (p, g) = (Layers::views(&params, &dims), Layers::views(&grads, &dims));
        tch::no_grad(|| {
            for (i, (w, b)) in layers.iter().enumerate() {
                p.w[i].shallow_clone().copy_(w);
                p.b[i].shallow_clone().copy_(b);
            }
        });
        let buf = Buffers { dims, params, grads, m: z(), v: z(), p, g, works: Vec::new() };
        let helper = (lanes > 1).then(|| Helper::start(buf.shallow()));
        Mlp {
            buf,
            loss,
            raw_scale: Tensor::from_slice(raw_scale).view([raw_scale.len() as i64, 1]),
            adam: Adam { lr, t: 0 },
            helper,
        }
    }

    pub fn write_into(&self, policy: &Policy) {
        tch::no_grad(|| {
            for (i, (w, b)) in policy.layers().iter().enumerate() {
                w.shallow_clone().copy_(&self.buf.p.w[i]);
                b.shallow_clone().copy_(&self.buf.p.b[i]);
            }
        });
    }

    fn work(&mut self, rows: i64) -> usize {
        if let Some(i) = self.buf.works.iter().position(|w| w.rows == rows) {
            return i;
        }
        let w = Work::new(rows, &self.buf.dims);
        if let Some(h) = &self.helper {
            h.send(Msg::Work(w.shallow()));
        }
        self.buf.works.push(w);
        self.buf.works.len() - 1
    }

    /// Runs `job` on the second lane if there is one, else here and now.
    fn hand_off(&self, job: Job) {
        match &self.helper {
            Some(h) => h.send(Msg::Job(job)),
            None => self.buf.run(&job),
        }
    }

    /// One optimiser step on the batch (x, y): forward, MSE, backward, Adam. Writes the sum of
    /// squared errors into the 0-dim `sq_err` (the caller divides by the element count), so the
    /// loss is never read back to the host here.
    pub fn step(&mut self, x: &Tensor, y: &Tensor, sq_err: &Tensor) {
        let _ftz = FlushSubnormals::on();
        let k = self.work(x.size()[0]);
        let (wk, p) = (&self.buf.works[k], &self.buf.p);
        let last = p.w.len() - 1;
        wk.x.shallow_clone().copy_(x);
        // Forward. The hidden layers (the first of the three big GEMMs) in two halves of rows,
        // one per lane, cut the same way with one lane; then the last layer, without ReLU, as
        // out^T = W h^T + b, which reads every row.
        let rows = x.size()[0];
        self.hand_off(Job::Forward { work: k, from: rows / 2, to: rows });
        self.buf.forward_rows(k, 0, rows / 2);
        self.sync();
        let _ = p.b_col.addmm_out(&wk.out_t, &p.w[last], &wk.input(last).tr());
        // MSE = mean(d^2) with d = out - y (times the raw scale for the raw-space loss);
        // d(MSE)/d(out) = 2 d (scale) / count.
        let mut d = wk.out_t.shallow_clone();
        let count = d.numel() as f64;
        let _ = d.g_sub_(&y.tr());
        if self.loss == LossSpace::Raw {
            let _ = d.g_mul_(&self.raw_scale);
        }
        let _ = wk.out_flat.dot_out(sq_err, &wk.out_flat);
        if self.loss == LossSpace::Raw {
            let _ = d.g_mul_(&self.raw_scale);
        }
        let _ = d.g_mul_scalar_(2.0 / count);
        // Backward, last layer first. The chain back to the input (each layer's input
        // gradient, through ReLU) stays on this lane; the weight gradients off it go to the
        // other lane as soon as their inputs exist, except the first layer's, which is last.
        for i in (1..=last).rev() {
            self.hand_off(Job::Grads { work: k, layer: i });
            let dh = &wk.dh[i - 1];
            let _ = wk.dh[i].mm_out(dh, &p.w[i]);
            // ReLU's backward: keep the gradient where the activation was positive.
            let _ = wk.h[i - 1].threshold_backward_grad_input(dh, dh, 0.0);
        }
        self.buf.weight_grads(k, 0);
        // Adam over each layer on the lane that computed its gradients, once the chain no
        // longer reads the weights: the first layer here, the rest on the other lane.
        let step = self.adam.next();
        let (first, n) = (n_params(&self.buf.dims[..2]) as usize, self.buf.params.numel());
        self.hand_off(Job::Adam { from: first, to: n, step });
        self.buf.adam(0, first, step);
        self.sync();
    }

    /// Returns once the other lane, if any, has finished what it was handed.
    fn sync(&self) {
        if let Some(h) = &self.helper {
            h.sync();
        }
    }
}

/// Adam with PyTorch's defaults (betas 0.9 and 0.999, eps 1e-8, no weight decay), fused into
/// one pass over the flat buffers (tch 0.26 does not expose `_fused_adam_`; seven in-place
/// libtorch ops cost seven dispatches and seven trips through memory per step).
struct Adam {
    lr: f64,
    t: i32,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// One step's coefficients: p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps),
/// PyTorch's update, with the bias corrections folded into one divisor: sqrt(v) + eps * c2,
/// times k = -bc1 / (lr * c2).
#[derive(Clone, Copy)]
struct AdamStep {
    w1: f32,
    w2: f32,
    eps: f32,
    k: f32,
}

impl Adam {
    fn next(&mut self) -> AdamStep {
        self.t += 1;
        let bc1 = 1.0 - BETA1.powi(self.t);
        let c2 = (1.0 - BETA2.powi(self.t)).sqrt();
        AdamStep {
            w1: (1.0 - BETA1) as f32,
            w2: (1.0 - BETA2) as f32,
            eps: (EPS * c2) as f32,
            k: (-bc1 / (self.lr * c2)) as f32,
        }
    }
}

/// Adam's element-wise update. Compiled twice, for AVX2 and for the x86-64 baseline (SSE2),
/// and picked at run time: the same IEEE operations in the same order on each element (no
/// FMA contraction), so the bits are the same either way, 8 lanes at a time instead of 4.
fn adam_update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: AdamStep) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { adam_update_avx2(p, g, m, v, s) };
    }
    adam_update_portable(p, g, m, v, s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn adam_update_avx2(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: AdamStep) {
    adam_update_portable(p, g, m, v, s)
}

#[inline(always)]
fn adam_update_portable(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: AdamStep) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        // torch.lerp's formula for weights below one half.
        *m += s.w1 * (g - *m);
        *v += s.w2 * (g * g - *v);
        // sqrt(max(v, MIN_POSITIVE)) is within 1.1e-19 of sqrt(v), under half an ulp of
        // eps * c2 (>= 3.2e-10); the clamp keeps sqrt off zeros and subnormals (dead units'
        // moments), which take 10 to 30 times longer per element on these CPUs.
        let v_safe = if *v > f32::MIN_POSITIVE { *v } else { f32::MIN_POSITIVE };
        *p += *m / ((v_safe.sqrt() + s.eps) * s.k);
    }
}

/// While alive, the calling thread treats subnormal floats as zero (x86 MXCSR FTZ and DAZ).
/// Adam's moments of units that stopped learning decay into subnormals, and every op that
/// touches one takes a microcode assist, 30x slower per element; flushing them changes values
/// below 1.2e-38 only. Restored on drop, so physics and evaluation keep IEEE behaviour.
struct FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

impl FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    fn on() -> FlushSubnormals {
        const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);
        let mut saved: u32 = 0;
        // SAFETY: stmxcsr/ldmxcsr only read and write this thread's SSE control register.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut saved, options(nostack));
            let flushed = saved | FTZ_DAZ;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &flushed, options(nostack, readonly));
        }
        FlushSubnormals { saved }
    }

    #[cfg(not(target_arch = "x86_64"))]
    fn on() -> FlushSubnormals {
        FlushSubnormals {}
    }
}

impl Drop for FlushSubnormals {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: restores the value read in `on`.
        unsafe {
            std::arch::asm!("ldmxcsr [{}]", in(reg) &self.saved, options(nostack, readonly));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::MinMax;
    use crate::sim::{ACT_DIM, OBS_DIM};
    use tch::nn::OptimizerConfig;

    fn policy(seed: u64) -> Policy {
        let obs_norm = MinMax { min: vec![-1.0; OBS_DIM], max: vec![1.0; OBS_DIM] };
        let act_norm = MinMax { min: vec![-2.0; ACT_DIM], max: vec![2.0; ACT_DIM] };
        Policy::new(16, obs_norm, act_norm, seed)
    }

    /// The hand-written forward, backward and Adam against libtorch's autograd and nn::Adam
    /// (the pre-flat-buffer trainer), over steps of two batch sizes, in both loss spaces.
    #[test]
    fn a_step_matches_autograd_and_torch_adam() {
        for loss in [LossSpace::Normalised, LossSpace::Raw] {
            let scale: Vec<f32> = (0..ACT_DIM).map(|j| 0.5 + j as f32).collect();
            let (fast, reference) = (policy(3), policy(3));
            let mut mlp = Mlp::from_policy(&fast, loss, &scale, 1e-2, 1);
            let mut opt = tch::nn::Adam::default().build(&reference.vs, 1e-2).unwrap();
            let s = Tensor::from_slice(&scale);
            let sq = Tensor::zeros([], (Kind::Float, tch::Device::Cpu));
            tch::manual_seed(7);
            for rows in [32i64, 32, 11, 32] {
                let x = Tensor::rand([rows, OBS_DIM as i64], (Kind::Float, tch::Device::Cpu)) * 2.0 - 1.0;
                let y = Tensor::rand([rows, ACT_DIM as i64], (Kind::Float, tch::Device::Cpu)) * 2.0 - 1.0;
                mlp.step(&x, &y, &sq);
                let mut d = reference.forward(&x) - &y;
                if loss == LossSpace::Raw {
                    d *= &s;
                }
                let want = d.square().mean(Kind::Float);
                opt.backward_step(&want);
                let (got, want) =
                    (sq.double_value(&[]) / (rows * ACT_DIM as i64) as f64, want.double_value(&[]));
                assert!((got - want).abs() <= 1e-5 * want, "{loss:?}: loss {got} vs {want}");
            }
            mlp.write_into(&fast);
            for ((w, b), (rw, rb)) in fast.layers().iter().zip(reference.layers()) {
                for (t, r) in [(w, rw), (b, rb)] {
                    let err = (t - r).abs().max().double_value(&[]);
                    assert!(err < 1e-5, "{loss:?}: parameters differ by {err}");
                }
            }
        }
    }

    /// Two lanes run the same kernels on the same data as one, in another order and on
    /// another thread: every parameter bit and every loss bit must come out the same.
    #[test]
    fn two_lanes_give_the_bits_of_one() {
        for loss in [LossSpace::Normalised, LossSpace::Raw] {
            let scale: Vec<f32> = (0..ACT_DIM).map(|j| 0.5 + j as f32).collect();
            let (one, two) = (policy(5), policy(5));
            let mut a = Mlp::from_policy(&one, loss, &scale, 1e-2, 1);
            let mut b = Mlp::from_policy(&two, loss, &scale, 1e-2, 2);
            assert!(a.helper.is_none() && b.helper.is_some());
            let f32 = (Kind::Float, tch::Device::Cpu);
            let (sa, sb) = (Tensor::zeros([], f32), Tensor::zeros([], f32));
            tch::manual_seed(11);
            for (i, rows) in [64i64, 64, 7, 64, 7].into_iter().enumerate() {
                let x = Tensor::rand([rows, OBS_DIM as i64], f32) * 2.0 - 1.0;
                let y = Tensor::rand([rows, ACT_DIM as i64], f32) * 2.0 - 1.0;
                a.step(&x, &y, &sa);
                b.step(&x, &y, &sb);
                assert_eq!(
                    sa.double_value(&[]).to_bits(),
                    sb.double_value(&[]).to_bits(),
                    "{loss:?}: step {i}"
                );
            }
            for (t, u) in [(&a.buf.params, &b.buf.params), (&a.buf.m, &b.buf.m), (&a.buf.v, &b.buf.v)] {
                let (t, u): (Vec<f32>, Vec<f32>) = (t.try_into().unwrap(), u.try_into().unwrap());
                let differ = t.iter().zip(&u).filter(|(p, q)| p.to_bits() != q.to_bits()).count();
                assert_eq!(differ, 0, "{loss:?}: {differ} of {} elements differ", t.len());
            }
        }
    }

    #[test]
    fn subnormals_are_flushed_only_inside_the_guard() {
        let tiny = std::hint::black_box(1e-39f32);
        {
            let _g = FlushSubnormals::on();
            if cfg!(target_arch = "x86_64") {
                assert_eq!(std::hint::black_box(tiny) * 1.0, 0.0);
            }
        }
        assert_eq!(std::hint::black_box(tiny) * 1.0, 1e-39);
    }
}
