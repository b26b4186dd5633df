//! The policy's MLP written out for training speed: parameters, gradients and Adam's moments
//! each live in one flat buffer, no autograd graph is built, and a step is the middle layers'
//! GEMMs (`mm` into preallocated tensors, MKL) plus fused loops for everything else
//! (`kernels`): the first layer, whose inner width is the 9 observations, the last with the
//! loss, the middle layers' bias and ReLU, and Adam. The maths is what `Policy::forward` +
//! `mse_loss` + `backward` + `nn::Adam` compute (PyTorch's formulas); only the bookkeeping and
//! the order of some sums differ, and every op is deterministic and single-threaded, so a run
//! stays a pure function of its seed.
//!
//! A step is cut into two parts that write disjoint memory. First each part takes half the
//! minibatch's rows through the forward, the loss and the chain of input gradients, adding up
//! its rows of each layer's output gradient as it goes; then each takes its share of the
//! layers' output units through their weight gradients (sums over all rows), their bias
//! gradients (part 0's sums plus part 1's) and Adam: half of each middle layer's, with the
//! small first layer whole to part 0 and the last whole to part 1. With two lanes, both parts
//! are offered to both threads (the first takes part 0 first, the second part 1), and each
//! runs whatever part it claims before the other. A second lane whose core is busy with
//! someone else's work holds no step up, where waiting on it would hold every step to its
//! slice of that core; the first lane still starts each step, so its own core's business
//! still costs time.
//! One lane runs the same cuts one after the other: each op is the same kernel on the same data
//! whichever thread runs it, so the bits do not depend on the lane count or on who ran what.

mod kernels;

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tch::{Kind, Tensor};

use crate::config::LossSpace;
use crate::policy::Policy;
use crate::sim::{ACT_DIM, OBS_DIM};
use kernels::AdamStep;

/// Slices of a flat buffer, one (weight, bias) pair per layer. `w` is the weight as
/// nn.Linear holds it, [out, in]; `wt` is its transpose, [in, out]. One of the two is the
/// buffer's own layout and the other a view (views stay valid under in-place updates).
struct Layers {
    w: Vec<Tensor>,
    wt: Vec<Tensor>,
    b: Vec<Tensor>,
}

/// Whether layer `i` keeps its weight as [in, out]: only the first, whose loops walk its rows
/// per input. The last layer's loops walk nn.Linear's own [out, in] per output, and the
/// middle layers are square (hidden x hidden), so their GEMMs have no better layout.
fn stored_transposed(i: usize) -> bool {
    i == 0
}

impl Layers {
    fn views(flat: &Tensor, dims: &[i64]) -> Layers {
        let (mut w, mut wt, mut b, mut at) = (Vec::new(), Vec::new(), Vec::new(), 0);
        for (i, d) in dims.windows(2).enumerate() {
            let (fan_in, fan_out) = (d[0], d[1]);
            let slab = flat.narrow(0, at, fan_in * fan_out);
            if stored_transposed(i) {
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
        Layers { w, wt, b }
    }

    fn shallow(&self) -> Layers {
        let all = |v: &[Tensor]| v.iter().map(Tensor::shallow_clone).collect();
        Layers { w: all(&self.w), wt: all(&self.wt), b: all(&self.b) }
    }
}

fn n_params(dims: &[i64]) -> i64 {
    dims.windows(2).map(|d| d[0] * d[1] + d[1]).sum()
}

/// The minibatch rows one lane takes through the forward, the loss and the backward chain,
/// and a middle layer's output units it takes through their gradients and Adam: the first
/// half (part 0) or the rest (part 1), cut the same way whatever the lane count.
fn row_part(rows: i64, part: usize) -> (i64, i64) {
    let half = rows / 2;
    if part == 0 { (0, half) } else { (half, rows - half) }
}

/// The start of elements [from, to) of a contiguous f32 CPU tensor or view (checked).
fn elements(t: &Tensor, from: usize, to: usize) -> *mut f32 {
    assert!(t.is_contiguous() && t.kind() == Kind::Float && t.device() == tch::Device::Cpu);
    assert!(from <= to && to <= t.numel());
    if from == to {
        return std::ptr::NonNull::dangling().as_ptr();
    }
    // SAFETY: a contiguous f32 CPU tensor's numel elements start at data_ptr, and `from` lies
    // within them (checked above).
    unsafe { (t.data_ptr() as *mut f32).add(from) }
}

/// The f32 elements of a contiguous CPU tensor or view.
///
/// # Safety
/// Nothing may write these elements while the slice lives (the parts' disjoint cuts).
unsafe fn floats(t: &Tensor) -> &[f32] {
    let n = t.numel();
    // SAFETY: n valid elements at `elements`; the caller's promise for the rest.
    unsafe { std::slice::from_raw_parts(elements(t, 0, n), n) }
}

/// The f32 elements of a contiguous CPU tensor or view, to write.
///
/// # Safety
/// Nothing else may read or write these elements while the slice lives.
#[allow(clippy::mut_from_ref)] // as for `floats_in`
unsafe fn floats_mut(t: &Tensor) -> &mut [f32] {
    // SAFETY: the caller's promise, for all of t.
    unsafe { floats_in(t, 0, t.numel()) }
}

/// Elements [from, to) of a contiguous f32 CPU tensor, to write: a slice over just those, so
/// two lanes updating their own ranges of one buffer never hold overlapping slices.
///
/// # Safety
/// Nothing else may read or write these elements while the slice lives.
#[allow(clippy::mut_from_ref)] // the tensor is a handle; the caller owns the elements' cut
unsafe fn floats_in(t: &Tensor, from: usize, to: usize) -> &mut [f32] {
    // SAFETY: to - from valid elements at `elements`; the caller's promise for the rest.
    unsafe { std::slice::from_raw_parts_mut(elements(t, from, to), to - from) }
}

/// One part's share of a batch's buffers, as views made once (each view is a dispatch, and a
/// step would otherwise make about eighty).
struct Part {
    // The Rows job: its rows of the input, the targets, each hidden layer's output and
    // output gradient, and the network's output gradient.
    x: Tensor,
    y: Tensor,
    h: Vec<Tensor>,
    dh: Vec<Tensor>,
    /// Its rows of each hidden layer's dh added: its share of the layer's bias gradient.
    dh_sum: Vec<Tensor>,
    g_out: Tensor,
    /// Its sum of squared errors (a 0-dim view into `Work::sq`).
    sq: Tensor,
    /// The Update job: its output units of each middle layer.
    units: Vec<Units>,
}

/// A middle layer's weight gradient for some output units, `grad = a x b` over every row,
/// and their bias gradient, `bias = sums[0] + sums[1]` (the two parts' rows of dh added).
struct Units {
    a: Tensor,
    b: Tensor,
    grad: Tensor,
    sums: [Tensor; 2],
    bias: Tensor,
}

/// A minibatch and the buffers of one batch size, allocated once: each hidden layer's output
/// (post-ReLU) and output gradient, [rows, out], and the network's output gradient [rows,
/// actions], whole and seen through the two parts' views.
struct Work {
    rows: i64,
    /// The step's minibatch, copied in so either lane can read it.
    x: Tensor,
    y: Tensor,
    h: Vec<Tensor>,
    dh: Vec<Tensor>,
    g_out: Tensor,
    parts: [Part; 2],
    /// The two parts' sums of squared errors, added in a fixed order at the end of a step.
    sq: Tensor,
}

impl Work {
    fn new(rows: i64, dims: &[i64], g: &Layers) -> Work {
        let f32 = (Kind::Float, tch::Device::Cpu);
        let (hidden, last) = (&dims[1..dims.len() - 1], dims.len() - 2);
        let outs = dims[last + 1];
        let h: Vec<Tensor> = hidden.iter().map(|&d| Tensor::zeros([rows, d], f32)).collect();
        let dh: Vec<Tensor> = hidden.iter().map(|&d| Tensor::zeros([rows, d], f32)).collect();
        // Per hidden layer, [2, width]: each part's rows of dh added.
        let dh_sum: Vec<Tensor> = hidden.iter().map(|&d| Tensor::zeros([2, d], f32)).collect();
        let (x, y) = (Tensor::zeros([rows, dims[0]], f32), Tensor::zeros([rows, outs], f32));
        let g_out = Tensor::zeros([rows, outs], f32);
        let sq = Tensor::zeros([2], f32);
        let part = |p: usize| {
            let (from, len) = row_part(rows, p);
            let r = |t: &Tensor| t.narrow(0, from, len);
            let units = (1..last)
                .map(|i| {
                    let (o0, n) = row_part(dims[i + 1], p);
                    let (a, b, grad) =
                        (dh[i].narrow(1, o0, n).tr(), h[i - 1].shallow_clone(), g.w[i].narrow(0, o0, n));
                    let sums = [0, 1].map(|q| dh_sum[i].get(q).narrow(0, o0, n));
                    Units { a, b, grad, sums, bias: g.b[i].narrow(0, o0, n) }
                })
                .collect();
            Part {
                x: r(&x),
                y: r(&y),
                h: h.iter().map(r).collect(),
                dh: dh.iter().map(r).collect(),
                dh_sum: dh_sum.iter().map(|t| t.get(p as i64)).collect(),
                g_out: r(&g_out),
                sq: sq.get(p as i64),
                units,
            }
        };
        let parts = [part(0), part(1)];
        Work { rows, x, y, h, dh, g_out, parts, sq }
    }

    fn shallow(&self) -> Work {
        let all = |v: &[Tensor]| v.iter().map(Tensor::shallow_clone).collect();
        let units = |u: &Units| Units {
            a: u.a.shallow_clone(),
            b: u.b.shallow_clone(),
            grad: u.grad.shallow_clone(),
            sums: [u.sums[0].shallow_clone(), u.sums[1].shallow_clone()],
            bias: u.bias.shallow_clone(),
        };
        let part = |p: &Part| Part {
            x: p.x.shallow_clone(),
            y: p.y.shallow_clone(),
            h: all(&p.h),
            dh: all(&p.dh),
            dh_sum: all(&p.dh_sum),
            g_out: p.g_out.shallow_clone(),
            sq: p.sq.shallow_clone(),
            units: p.units.iter().map(units).collect(),
        };
        Work {
            rows: self.rows,
            x: self.x.shallow_clone(),
            y: self.y.shallow_clone(),
            h: all(&self.h),
            dh: all(&self.dh),
            g_out: self.g_out.shallow_clone(),
            parts: [part(&self.parts[0]), part(&self.parts[1])],
            sq: self.sq.shallow_clone(),
        }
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
    loss: LossSpace,
    /// Per-output scale from normalised to raw units (used by `LossSpace::Raw` only).
    raw_scale: Vec<f32>,
    /// The flat-buffer ranges whose gradients each part computes, and so updates.
    adam_ranges: [Vec<(usize, usize)>; 2],
}

/// A step's work in two parts that write disjoint memory; with two lanes, part 1 runs on the
/// second one. The first lane runs the same code inline with one.
enum Job {
    /// The part's rows through the forward, the loss and the backward chain (each row's
    /// output gradient needs only that row).
    Rows { work: usize, part: usize },
    /// The weight and bias gradients of the part's output units (they sum over every row),
    /// then Adam over exactly those parameters.
    Update { work: usize, part: usize, step: AdamStep },
}

enum Msg {
    /// A job's two parts, offered to both lanes; whichever lane claims one first runs it.
    Parts(Arc<Parts>),
    /// Buffers for a new batch size (boxed: a Work is a few hundred bytes of handles).
    Work(Box<Work>),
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
            loss: self.loss,
            raw_scale: self.raw_scale.clone(),
            adam_ranges: self.adam_ranges.clone(),
        }
    }

    fn run(&self, job: &Job) {
        match *job {
            Job::Rows { work, part } => self.rows(work, part),
            Job::Update { work, part, step } => {
                self.weight_grads(work, part);
                for &(from, to) in &self.adam_ranges[part] {
                    self.adam(from, to, step);
                }
            }
        }
    }

    /// Forward, loss and backward chain for one part's rows.
    fn rows(&self, k: usize, part: usize) {
        let (wk, p) = (&self.works[k], &self.p);
        let o = &wk.parts[part];
        let last = p.w.len() - 1;
        let scale = (self.loss == LossSpace::Raw).then_some(&self.raw_scale[..]);
        // SAFETY: a Rows job writes only its own rows of h, dh and g_out and its own sum
        // slot; it reads its rows of the minibatch and the parameters, which nothing writes
        // until the Update jobs start (after both parts' Rows are done).
        unsafe {
            kernels::first_forward::<OBS_DIM>(
                floats(&o.x),
                floats(&p.wt[0]),
                floats(&p.b[0]),
                floats_mut(&o.h[0]),
            );
        }
        // The middle layers: h_i = relu(h_{i-1} W_i^T + b_i), the bias and ReLU in one pass
        // after a plain GEMM.
        for i in 1..last {
            let _ = o.h[i - 1].mm_out(&o.h[i], &p.wt[i]);
            // SAFETY: as above; h_i's rows are this part's.
            unsafe { kernels::bias_relu(floats_mut(&o.h[i]), floats(&p.b[i])) };
        }
        // The last layer and MSE = mean(d^2), d = out - y (times the raw scale for the
        // raw-space loss), in one pass that also writes d(MSE)/d(out) = 2 d (scale) / count,
        // over the whole minibatch's count; then the gradient into its input, through ReLU.
        unsafe {
            let loss = kernels::Loss { y: floats(&o.y), scale, coef: (2.0 / wk.y.numel() as f64) as f32 };
            let h_last = floats(&o.h[last - 1]);
            let sq = kernels::last_forward_loss::<ACT_DIM>(
                h_last,
                floats(&p.w[last]),
                floats(&p.b[last]),
                &loss,
                floats_mut(&o.g_out),
            );
            floats_mut(&o.sq)[0] = sq;
            kernels::last_backward::<ACT_DIM>(
                floats(&o.g_out),
                floats(&p.w[last]),
                h_last,
                floats_mut(&o.dh[last - 1]),
                floats_mut(&o.dh_sum[last - 1]),
            );
        }
        // The middle layers' input gradients, through ReLU (kept where the activation was
        // positive), down to the first layer's output; each with its rows added.
        for i in (1..last).rev() {
            let _ = o.dh[i].mm_out(&o.dh[i - 1], &p.w[i]);
            // SAFETY: as above; dh_{i-1}'s rows and sums are this part's.
            unsafe {
                kernels::relu_backward_sums(
                    floats_mut(&o.dh[i - 1]),
                    floats(&o.h[i - 1]),
                    floats_mut(&o.dh_sum[i - 1]),
                )
            };
        }
    }

    /// Weight and bias gradients of the part's output units: part 0 takes the first layer,
    /// part 1 the last, and each half of every middle layer's units.
    fn weight_grads(&self, k: usize, part: usize) {
        let (wk, g) = (&self.works[k], &self.g);
        let last = g.w.len() - 1;
        // SAFETY: every row of x, h, dh and g_out is written (both Rows jobs are done) and
        // nothing writes them until the next step; each layer's gradients are one part's.
        if part == 0 {
            unsafe {
                kernels::outer_sum::<OBS_DIM>(floats(&wk.x), floats(&wk.dh[0]), floats_mut(&g.wt[0]));
                let [s0, s1] = &wk.parts;
                kernels::add(floats(&s0.dh_sum[0]), floats(&s1.dh_sum[0]), floats_mut(&g.b[0]));
            }
        }
        for u in &wk.parts[part].units {
            let _ = u.a.mm_out(&u.grad, &u.b);
            // SAFETY: as above; these units' bias gradients are this part's.
            unsafe { kernels::add(floats(&u.sums[0]), floats(&u.sums[1]), floats_mut(&u.bias)) };
        }
        if part == 1 {
            unsafe {
                let g_out = floats(&wk.g_out);
                kernels::outer_sum::<ACT_DIM>(g_out, floats(&wk.h[last - 1]), floats_mut(&g.w[last]));
                kernels::column_sums::<ACT_DIM>(g_out, floats_mut(&g.b[last]));
            }
        }
    }

    /// Adam's update of elements [from, to): see [`AdamStep`].
    fn adam(&self, from: usize, to: usize, s: AdamStep) {
        // SAFETY: four distinct flat f32 buffers that this trainer owns; [from, to) is this
        // part's, whose gradients it has just written, and no other op touches it now.
        unsafe {
            let (p, m, v) = (
                floats_in(&self.params, from, to),
                floats_in(&self.m, from, to),
                floats_in(&self.v, from, to),
            );
            kernels::adam_update(p, floats_in(&self.grads, from, to), m, v, s);
        }
    }
}

/// A job's two parts and who has them.
struct Parts {
    jobs: [Job; 2],
    offers: [Offer; 2],
}

impl Parts {
    /// Runs each part, in `order`, that the other lane has not claimed, adding the time each
    /// took to `busy` before it says the part is done.
    fn run_unclaimed(
        &self,
        buffers: &Buffers,
        order: [usize; 2],
        busy: &Clock,
        before_each: impl Fn(&Offer),
    ) {
        for i in order {
            before_each(&self.offers[i]);
            if self.offers[i].claim() {
                let started = Instant::now();
                buffers.run(&self.jobs[i]);
                busy.add(started.elapsed());
                self.offers[i].0.store(DONE, Ordering::Release);
            }
        }
    }

    fn done(&self) -> bool {
        self.offers.iter().all(Offer::done)
    }
}

/// Time added up across threads, to the nanosecond.
#[derive(Default)]
struct Clock(AtomicU64);

impl Clock {
    fn add(&self, d: Duration) {
        self.0.fetch_add(d.as_nanos() as u64, Ordering::Relaxed);
    }

    fn seconds(&self) -> f64 {
        self.0.load(Ordering::Relaxed) as f64 * 1e-9
    }
}

/// Where a training's steps spent their time: each lane's seconds running parts (the
/// second's 0 when there was none) and the first lane's seconds waiting for the second to
/// finish a part it had claimed. Timings only: they never touch the bits.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LaneSeconds {
    pub busy: [f64; 2],
    pub waiting: f64,
}

/// One offered part's state: offered, claimed by one lane, done.
#[derive(Default)]
struct Offer(AtomicU8);

const OFFERED: u8 = 0;
const CLAIMED: u8 = 1;
const DONE: u8 = 2;

impl Offer {
    /// Whether this caller got the part (nobody had claimed it).
    fn claim(&self) -> bool {
        self.0.compare_exchange(OFFERED, CLAIMED, Ordering::AcqRel, Ordering::Acquire).is_ok()
    }

    fn done(&self) -> bool {
        self.0.load(Ordering::Acquire) == DONE
    }
}

/// The second lane: a thread that takes the parts offered to it, in the order sent, unless
/// the first lane got to them first. Both sides spin before they yield (a step waits on the
/// other lane twice within about half a millisecond, and a channel round trip costs 35 to 65
/// us on these machines), so a second lane is only started when the run's core budget has
/// room for it (`crate::budget`).
struct Helper {
    shared: Arc<Lane>,
    thread: Option<std::thread::JoinHandle<()>>,
}

#[derive(Default)]
struct Lane {
    queue: Mutex<VecDeque<Msg>>,
    /// Messages sent so far.
    sent: AtomicU64,
    stop: AtomicBool,
    /// Tests hold the lane off every part, as a core busy with other work would.
    #[cfg(test)]
    hold: AtomicBool,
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
    /// A second lane over `buffers`, adding the time it spends running parts to `busy`.
    fn start(mut buffers: Buffers, busy: Arc<Clock>) -> Helper {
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
                    Some(Msg::Parts(parts)) => parts.run_unclaimed(&buffers, [1, 0], &busy, |_offer| {
                        #[cfg(test)]
                        wait_until(|| {
                            !lane.hold.load(Ordering::Acquire) || _offer.0.load(Ordering::Acquire) != OFFERED
                        });
                    }),
                    Some(Msg::Work(w)) => buffers.works.push(*w),
                    None => return,
                }
                done += 1;
            }
        });
        Helper { shared, thread: Some(thread) }
    }

    fn send(&self, msg: Msg) {
        self.shared.queue.lock().unwrap_or_else(|e| e.into_inner()).push_back(msg);
        self.shared.sent.fetch_add(1, Ordering::Release);
    }

    /// Returns once both parts are done (the lane finishing what it claimed).
    fn wait_for(&self, parts: &Parts) {
        let alive = || self.thread.as_ref().is_some_and(|t| !t.is_finished());
        wait_until(|| parts.done() || !alive());
        // A kernel that panicked on the lane is a bug here, not a user's mistake.
        assert!(parts.done(), "the training helper thread stopped");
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

/// The flat-buffer ranges of the parameters each part updates: all of the first layer for
/// part 0 and of the last for part 1, and each part's half of every middle layer's output
/// units (weights and biases). Together they cover every parameter once.
fn adam_ranges(dims: &[i64]) -> [Vec<(usize, usize)>; 2] {
    let mut parts = [Vec::new(), Vec::new()];
    let (mut at, last) = (0i64, dims.len() - 2);
    for (i, d) in dims.windows(2).enumerate() {
        let (fan_in, fan_out) = (d[0], d[1]);
        let bias = at + fan_in * fan_out;
        let r = |a: i64, b: i64| (a as usize, b as usize);
        if i == 0 || i == last {
            parts[usize::from(i == last)].push(r(at, bias + fan_out));
        } else {
            for (p, ranges) in parts.iter_mut().enumerate() {
                // A middle layer is [out, in]: its units' weights are whole rows.
                let (o0, n) = row_part(fan_out, p);
                ranges.push(r(at + o0 * fan_in, at + (o0 + n) * fan_in));
                ranges.push(r(bias + o0, bias + o0 + n));
            }
        }
        at = bias + fan_out;
    }
    parts
}

/// The MLP's parameters and gradients, and Adam's state, as flat f32 buffers.
pub struct Mlp {
    buf: Buffers,
    adam: Adam,
    helper: Option<Helper>,
    /// Fixed lanes, or `None` to follow the core budget.
    lanes: Option<usize>,
    /// The first lane's time running parts and waiting for the second's, and the time every
    /// second lane this trainer has started spent running parts (each one adds to it).
    busy: Clock,
    waiting: Clock,
    second_busy: Arc<Clock>,
}

/// Steps between two looks at the core budget (a look reads the environment).
const BUDGET_EVERY: i32 = 16;

impl Mlp {
    /// Copies the policy's initial weights; `write_into` puts the trained ones back. `lanes`
    /// is 1 or 2 threads (more are not used), or `None` to follow this thread's core budget
    /// (`crate::budget`), read again every few steps; it changes the time a step takes, not
    /// its bits.
    pub fn from_policy(
        policy: &Policy,
        loss: LossSpace,
        raw_scale: &[f32],
        lr: f64,
        lanes: Option<usize>,
    ) -> Mlp {
        // Takes src/mkl.rs's answer to MKL's vendor check into any executable that trains, so
        // every trainer gets the kernels `course-check run` gets.
        std::hint::black_box(crate::mkl::mkl_serv_intel_cpu_true as extern "C" fn() -> std::ffi::c_int);
        let layers = policy.layers();
        let mut dims = vec![layers[0].0.size()[1]];
        dims.extend(layers.iter().map(|(w, _)| w.size()[0]));
        // The fused loops are built for the policy's widths (and a first layer apart from
        // the last).
        assert!(dims.len() >= 3 && dims[0] == OBS_DIM as i64 && dims[dims.len() - 1] == ACT_DIM as i64);
        assert_eq!(raw_scale.len(), ACT_DIM);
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
        let buf = Buffers {
            adam_ranges: adam_ranges(&dims),
            dims,
            params,
            grads,
            m: z(),
            v: z(),
            p,
            g,
            works: Vec::new(),
            loss,
            raw_scale: raw_scale.to_vec(),
        };
        let mut mlp = Mlp {
            buf,
            adam: Adam { lr, t: 0 },
            helper: None,
            lanes,
            busy: Clock::default(),
            waiting: Clock::default(),
            second_busy: Arc::default(),
        };
        mlp.set_lanes(lanes.unwrap_or_else(crate::budget::cores));
        mlp
    }

    /// Between steps, starts or stops the second lane: the bits do not depend on the lane
    /// count, so a training can take a core that frees up halfway through.
    fn set_lanes(&mut self, lanes: usize) {
        match (lanes > 1, self.helper.is_some()) {
            (true, false) => self.helper = Some(Helper::start(self.buf.shallow(), self.second_busy.clone())),
            (false, true) => self.helper = None, // joins it: it has nothing left to do
            _ => {}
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
        let w = Work::new(rows, &self.buf.dims, &self.buf.g);
        if let Some(h) = &self.helper {
            h.send(Msg::Work(Box::new(w.shallow())));
        }
        self.buf.works.push(w);
        self.buf.works.len() - 1
    }

    /// Offers both parts of a job to the second lane if there is one, runs here each part
    /// it has not claimed (part 0 first), and returns when both are done.
    fn both_parts(&self, job: impl Fn(usize) -> Job) {
        let parts = Arc::new(Parts { jobs: [job(0), job(1)], offers: Default::default() });
        if let Some(h) = &self.helper {
            h.send(Msg::Parts(parts.clone()));
        }
        parts.run_unclaimed(&self.buf, [0, 1], &self.busy, |_| {});
        if let Some(h) = &self.helper {
            let started = Instant::now();
            h.wait_for(&parts);
            self.waiting.add(started.elapsed());
        }
    }

    /// Where the steps so far spent their time, lane by lane.
    pub fn lane_seconds(&self) -> LaneSeconds {
        LaneSeconds {
            busy: [self.busy.seconds(), self.second_busy.seconds()],
            waiting: self.waiting.seconds(),
        }
    }

    /// One optimiser step on the batch (x, y), contiguous f32 [rows, observations] and [rows,
    /// actions]: forward, MSE, backward, Adam. Writes the sum of squared errors into the 0-dim
    /// `sq_err` (the caller divides by the element count), so the loss is never read back to
    /// the host here.
    pub fn step(&mut self, x: &Tensor, y: &Tensor, sq_err: &Tensor) {
        if self.lanes.is_none() && self.adam.t % BUDGET_EVERY == 0 && self.adam.t > 0 {
            self.set_lanes(crate::budget::cores());
        }
        let _ftz = FlushSubnormals::on();
        let work = self.work(x.size()[0]);
        let wk = &self.buf.works[work];
        // SAFETY: neither lane is running (the last step waited for both), and the caller's
        // minibatch is not this trainer's memory. A copy here, not a libtorch copy_: two
        // dispatches fewer per step.
        unsafe {
            floats_mut(&wk.x).copy_from_slice(floats(x));
            floats_mut(&wk.y).copy_from_slice(floats(y));
        }
        // Each half of the rows through forward, loss and the chain of input gradients; then
        // each half of every layer's output units through its weight gradients (a sum over
        // all rows) and Adam. Two waits per step, and the same cuts with one lane.
        self.both_parts(|part| Job::Rows { work, part });
        let step = self.adam.next();
        self.both_parts(|part| Job::Update { work, part, step });
        // SAFETY: both parts are done; `sq_err` is the caller's own slot.
        unsafe {
            let sq = floats(&self.buf.works[work].sq);
            floats_mut(sq_err)[0] = sq[0] + sq[1];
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

    /// A [rows, cols] batch uniform in [-1, 1), from our own generator: libtorch's is one per
    /// process, and tests on other threads drawing from it (or reseeding it) changed a test's
    /// data from run to run, which once put the autograd comparison on data where an Adam
    /// update near a zero gradient differed by 5e-4.
    fn uniform(rng: &mut crate::rng::Rng, rows: i64, cols: usize) -> Tensor {
        let v: Vec<f32> = (0..rows as usize * cols).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        Tensor::from_slice(&v).reshape([rows, cols as i64])
    }

    /// Hidden widths 16 and 4 are shorter than the fused loops' register block, so they run
    /// the element-by-element tails; the default 256 runs whole blocks (the kernels' own
    /// tests cover both).
    fn policy(hidden: usize, seed: u64) -> Policy {
        let obs_norm = MinMax { min: vec![-1.0; OBS_DIM], max: vec![1.0; OBS_DIM] };
        let act_norm = MinMax { min: vec![-2.0; ACT_DIM], max: vec![2.0; ACT_DIM] };
        Policy::new(hidden, obs_norm, act_norm, seed)
    }

    /// The hand-written forward, backward and Adam against libtorch's autograd and nn::Adam
    /// (the pre-flat-buffer trainer), over steps of three batch sizes, in both loss spaces and
    /// two hidden widths.
    #[test]
    fn a_step_matches_autograd_and_torch_adam() {
        for (loss, hidden) in [(LossSpace::Normalised, 16), (LossSpace::Raw, 16), (LossSpace::Normalised, 4)]
        {
            let scale: Vec<f32> = (0..ACT_DIM).map(|j| 0.5 + j as f32).collect();
            let (fast, reference) = (policy(hidden, 3), policy(hidden, 3));
            let mut mlp = Mlp::from_policy(&fast, loss, &scale, 1e-2, Some(1));
            let mut opt = tch::nn::Adam::default().build(&reference.vs, 1e-2).unwrap();
            let s = Tensor::from_slice(&scale);
            let sq = Tensor::zeros([], (Kind::Float, tch::Device::Cpu));
            let mut rng = crate::rng::Rng::new(7);
            for rows in [32i64, 32, 11, 1, 32] {
                let (x, y) = (uniform(&mut rng, rows, OBS_DIM), uniform(&mut rng, rows, ACT_DIM));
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

    /// A second lane that takes no part (its core busy with someone else's work) holds no
    /// step up: the first lane runs every part itself, with the bits of one lane; released,
    /// the second lane takes parts again.
    #[test]
    fn a_second_lane_held_off_holds_no_step_up() {
        let scale = [1.0f32; ACT_DIM];
        let mut one = Mlp::from_policy(&policy(16, 7), LossSpace::Normalised, &scale, 1e-2, Some(1));
        let mut two = Mlp::from_policy(&policy(16, 7), LossSpace::Normalised, &scale, 1e-2, Some(2));
        let lane = two.helper.as_ref().unwrap().shared.clone();
        let f32 = (Kind::Float, tch::Device::Cpu);
        let (sa, sb) = (Tensor::zeros([], f32), Tensor::zeros([], f32));
        let mut rng = crate::rng::Rng::new(3);
        // Held for the first 30 steps. A step that waited on the lane would wait until the
        // watchdog lets it go, 20 s on, and the watchdog says so.
        lane.hold.store(true, Ordering::Release);
        let (held_done, fired) = (AtomicBool::new(false), AtomicBool::new(false));
        std::thread::scope(|scope| {
            scope.spawn(|| {
                let start = Instant::now();
                while !held_done.load(Ordering::Acquire) {
                    if start.elapsed() > Duration::from_secs(20) {
                        fired.store(true, Ordering::Release);
                        lane.hold.store(false, Ordering::Release);
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
            });
            for i in 0..40 {
                if i == 30 {
                    held_done.store(true, Ordering::Release);
                    lane.hold.store(false, Ordering::Release);
                }
                let (x, y) = (uniform(&mut rng, 32, OBS_DIM), uniform(&mut rng, 32, ACT_DIM));
                one.step(&x, &y, &sa);
                two.step(&x, &y, &sb);
                assert_eq!(sa.double_value(&[]).to_bits(), sb.double_value(&[]).to_bits(), "step {i}");
            }
            held_done.store(true, Ordering::Release);
        });
        assert!(!fired.load(Ordering::Acquire), "a step waited on a lane that took no part");
        assert!(one.buf.params.equal(&two.buf.params) && one.buf.v.equal(&two.buf.v));
    }

    /// Two lanes run the same kernels on the same data as one, in another order and on
    /// another thread: every parameter bit and every loss bit must come out the same.
    #[test]
    fn two_lanes_give_the_bits_of_one() {
        for (loss, hidden) in [(LossSpace::Normalised, 16), (LossSpace::Raw, 16), (LossSpace::Raw, 4)] {
            let scale: Vec<f32> = (0..ACT_DIM).map(|j| 0.5 + j as f32).collect();
            let (one, two) = (policy(hidden, 5), policy(hidden, 5));
            let mut a = Mlp::from_policy(&one, loss, &scale, 1e-2, Some(1));
            let mut b = Mlp::from_policy(&two, loss, &scale, 1e-2, Some(2));
            assert!(a.helper.is_none() && b.helper.is_some());
            let f32 = (Kind::Float, tch::Device::Cpu);
            let (sa, sb) = (Tensor::zeros([], f32), Tensor::zeros([], f32));
            let mut rng = crate::rng::Rng::new(11);
            let batches: Vec<(Tensor, Tensor)> = [64i64, 64, 7, 64, 1, 7]
                .into_iter()
                .map(|rows| (uniform(&mut rng, rows, OBS_DIM), uniform(&mut rng, rows, ACT_DIM)))
                .collect();
            for (i, (x, y)) in batches.iter().enumerate() {
                a.step(x, y, &sa);
                b.step(x, y, &sb);
                assert_eq!(
                    sa.double_value(&[]).to_bits(),
                    sb.double_value(&[]).to_bits(),
                    "{loss:?}: step {i}"
                );
            }
            // A third trainer starts or stops its second lane between steps.
            let mut c = Mlp::from_policy(&policy(hidden, 5), loss, &scale, 1e-2, Some(1));
            let sc = Tensor::zeros([], f32);
            for (i, (x, y)) in batches.iter().enumerate() {
                c.set_lanes(1 + i % 2);
                assert_eq!(c.helper.is_some(), i % 2 == 1);
                c.step(x, y, &sc);
            }
            assert_eq!(
                sc.double_value(&[]).to_bits(),
                sa.double_value(&[]).to_bits(),
                "{loss:?}: switching lanes"
            );
            for (t, u) in [
                (&a.buf.params, &b.buf.params),
                (&a.buf.m, &b.buf.m),
                (&a.buf.v, &b.buf.v),
                (&a.buf.params, &c.buf.params),
                (&a.buf.v, &c.buf.v),
            ] {
                let (t, u): (Vec<f32>, Vec<f32>) = (t.try_into().unwrap(), u.try_into().unwrap());
                let differ = t.iter().zip(&u).filter(|(p, q)| p.to_bits() != q.to_bits()).count();
                assert_eq!(differ, 0, "{loss:?}: {differ} of {} elements differ", t.len());
            }
        }
    }

    /// A trainer without fixed lanes takes a second one once its thread's budget has room
    /// (a check job whose neighbour finished), and gives it back when the budget shrinks.
    #[test]
    fn a_trainer_following_the_budget_takes_a_freed_core() {
        let f32 = (Kind::Float, tch::Device::Cpu);
        let (x, y) = (Tensor::zeros([8, OBS_DIM as i64], f32), Tensor::zeros([8, ACT_DIM as i64], f32));
        let (sq, scale) = (Tensor::zeros([], f32), [1.0; ACT_DIM]);
        let follow = || Mlp::from_policy(&policy(16, 1), LossSpace::Normalised, &scale, 1e-3, None);
        let mut m = crate::budget::with(1, follow);
        assert!(m.helper.is_none());
        let steps = |m: &mut Mlp, cores: usize, n: usize| {
            crate::budget::with(cores, || (0..n).for_each(|_| m.step(&x, &y, &sq)))
        };
        steps(&mut m, 1, 20);
        assert!(m.helper.is_none());
        steps(&mut m, 2, BUDGET_EVERY as usize);
        assert!(m.helper.is_some(), "a second core came free and was not taken");
        steps(&mut m, 1, BUDGET_EVERY as usize);
        assert!(m.helper.is_none());
    }

    /// The lanes' timings cover no more than the steps took: one lane runs every part and
    /// waits for nobody; a second lane held off every part runs none of them; and stopping a
    /// second lane keeps what it ran.
    #[test]
    fn the_lane_timings_account_for_the_steps() {
        let f32 = (Kind::Float, tch::Device::Cpu);
        let mut rng = crate::rng::Rng::new(1);
        let (x, y) = (uniform(&mut rng, 64, OBS_DIM), uniform(&mut rng, 64, ACT_DIM));
        let (sq, scale) = (Tensor::zeros([], f32), [1.0; ACT_DIM]);
        let timed = |m: &mut Mlp, n: usize| {
            let start = Instant::now();
            (0..n).for_each(|_| m.step(&x, &y, &sq));
            start.elapsed().as_secs_f64()
        };
        let mut one = Mlp::from_policy(&policy(16, 2), LossSpace::Normalised, &scale, 1e-3, Some(1));
        let wall = timed(&mut one, 20);
        let l = one.lane_seconds();
        assert!(l.busy[0] > 0.0 && l.busy[0] <= wall && l.busy[1] == 0.0 && l.waiting == 0.0, "{l:?}");

        let mut two = Mlp::from_policy(&policy(16, 2), LossSpace::Normalised, &scale, 1e-3, Some(2));
        let lane = two.helper.as_ref().unwrap().shared.clone();
        lane.hold.store(true, Ordering::Release);
        let held = timed(&mut two, 10);
        let l = two.lane_seconds();
        assert!(l.busy[1] == 0.0 && l.busy[0] > 0.0 && l.busy[0] + l.waiting <= held, "held: {l:?}");
        lane.hold.store(false, Ordering::Release);
        let wall = held + timed(&mut two, 20);
        let before = two.lane_seconds();
        assert!(before.busy[0] + before.waiting <= wall && before.busy[1] <= wall, "{before:?}");
        two.set_lanes(1);
        assert!(two.helper.is_none());
        assert_eq!(two.lane_seconds(), before, "a stopped lane's time is kept");
    }

    /// Each parameter is updated by exactly one part: the ranges tile the flat buffer.
    #[test]
    fn the_parts_update_every_parameter_once() {
        for dims in [vec![9i64, 256, 256, 6], vec![3, 5, 2], vec![4, 1, 7, 1]] {
            let n = n_params(&dims) as usize;
            let mut hits = vec![0u8; n];
            for (from, to) in adam_ranges(&dims).into_iter().flatten() {
                hits[from..to].iter_mut().for_each(|h| *h += 1);
            }
            assert!(hits.iter().all(|&h| h == 1), "{dims:?}: {:?}", hits.iter().filter(|&&h| h != 1).count());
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
