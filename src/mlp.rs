//! The policy's MLP written out for training speed: parameters, gradients and Adam's moments
//! each live in one flat buffer, the forward and backward passes are a dozen `addmm`/`mm`
//! calls into preallocated tensors, and no autograd graph is built. The maths is exactly what
//! `Policy::forward` + `mse_loss` + `backward` + `nn::Adam` compute (PyTorch's formulas); only
//! the bookkeeping differs, and every op is a deterministic libtorch kernel, so a run stays a
//! pure function of its seed and thread count.

use tch::{Kind, Tensor};

use crate::config::LossSpace;
use crate::policy::Policy;

/// Slices of a flat buffer, one (weight, bias) pair per layer, shaped like nn.Linear's, plus
/// the transposed weight views the GEMMs take (views stay valid under in-place updates).
struct Layers {
    w: Vec<Tensor>,
    wt: Vec<Tensor>,
    b: Vec<Tensor>,
}

impl Layers {
    fn views(flat: &Tensor, dims: &[i64]) -> Layers {
        let (mut w, mut b, mut at) = (Vec::new(), Vec::new(), 0);
        for d in dims.windows(2) {
            let (fan_in, fan_out) = (d[0], d[1]);
            w.push(flat.narrow(0, at, fan_in * fan_out).view([fan_out, fan_in]));
            at += fan_in * fan_out;
            b.push(flat.narrow(0, at, fan_out));
            at += fan_out;
        }
        let wt = w.iter().map(|w| w.tr()).collect();
        Layers { w, wt, b }
    }
}

fn n_params(dims: &[i64]) -> i64 {
    dims.windows(2).map(|d| d[0] * d[1] + d[1]).sum()
}

/// Activations and their gradients for one batch size, allocated once. Index i is layer i's
/// output: post-ReLU for hidden layers; for the last layer the output, then in place the
/// loss's gradient w.r.t. it.
struct Work {
    rows: i64,
    h: Vec<Tensor>,
    /// Gradient w.r.t. each layer's output (the last one aliases `h`'s last).
    dh: Vec<Tensor>,
    dh_t: Vec<Tensor>,
    out_flat: Tensor,
}

impl Work {
    fn new(rows: i64, dims: &[i64]) -> Work {
        let f32 = (Kind::Float, tch::Device::Cpu);
        let h: Vec<Tensor> = dims[1..].iter().map(|&d| Tensor::zeros([rows, d], f32)).collect();
        let mut dh: Vec<Tensor> =
            dims[1..dims.len() - 1].iter().map(|&d| Tensor::zeros([rows, d], f32)).collect();
        let last = h[h.len() - 1].shallow_clone();
        let out_flat = last.view([-1]);
        dh.push(last);
        let dh_t = dh.iter().map(|d| d.tr()).collect();
        Work { rows, h, dh, dh_t, out_flat }
    }
}

/// The MLP's parameters and gradients, and Adam's state, as flat f32 buffers.
pub struct Mlp {
    dims: Vec<i64>,
    params: Tensor,
    grads: Tensor,
    p: Layers,
    g: Layers,
    loss: LossSpace,
    /// Per-output scale from normalised to raw units (used by `LossSpace::Raw` only).
    raw_scale: Tensor,
    works: Vec<Work>,
    adam: Adam,
}

impl Mlp {
    /// Copies the policy's initial weights; `write_into` puts the trained ones back.
    pub fn from_policy(policy: &Policy, loss: LossSpace, raw_scale: &[f32], lr: f64) -> Mlp {
        let layers = policy.layers();
        let mut dims = vec![layers[0].0.size()[1]];
        dims.extend(layers.iter().map(|(w, _)| w.size()[0]));
        let n = n_params(&dims);
        let params = Tensor::zeros([n], (Kind::Float, tch::Device::Cpu));
        let grads = Tensor::zeros([n], (Kind::Float, tch::Device::Cpu));
        let (p, g) = (Layers::views(&params, &dims), Layers::views(&grads, &dims));
        tch::no_grad(|| {
            for (i, (w, b)) in layers.iter().enumerate() {
                p.w[i].shallow_clone().copy_(w);
                p.b[i].shallow_clone().copy_(b);
            }
        });
        Mlp {
            adam: Adam::new(n, lr),
            dims,
            params,
            grads,
            p,
            g,
            loss,
            raw_scale: Tensor::from_slice(raw_scale),
            works: Vec::new(),
        }
    }

    pub fn write_into(&self, policy: &Policy) {
        tch::no_grad(|| {
            for (i, (w, b)) in policy.layers().iter().enumerate() {
                w.shallow_clone().copy_(&self.p.w[i]);
                b.shallow_clone().copy_(&self.p.b[i]);
            }
        });
    }

    fn work(&mut self, rows: i64) -> usize {
        match self.works.iter().position(|w| w.rows == rows) {
            Some(i) => i,
            None => {
                self.works.push(Work::new(rows, &self.dims));
                self.works.len() - 1
            }
        }
    }

    /// One optimiser step on the batch (x, y): forward, MSE, backward, Adam. Writes the sum of
    /// squared errors into the 0-dim `sq_err` (the caller divides by the element count), so the
    /// loss is never read back to the host here.
    pub fn step(&mut self, x: &Tensor, y: &Tensor, sq_err: &Tensor) {
        let _ftz = FlushSubnormals::on();
        let k = self.work(x.size()[0]);
        let wk = &self.works[k];
        let (p, g) = (&self.p, &self.g);
        let last = p.w.len() - 1;
        // Forward: h_i = relu(h_{i-1} W_i^T + b_i); the last layer has no ReLU.
        for i in 0..=last {
            let input = if i == 0 { x } else { &wk.h[i - 1] };
            let mut h = p.b[i].addmm_out(&wk.h[i], input, &p.wt[i]);
            if i < last {
                let _ = h.relu_();
            }
        }
        // MSE = mean(d^2) with d = out - y (times the raw scale for the raw-space loss);
        // d(MSE)/d(out) = 2 d (scale) / count.
        let mut d = wk.dh[last].shallow_clone();
        let count = d.numel() as f64;
        let _ = d.g_sub_(y);
        if self.loss == LossSpace::Raw {
            let _ = d.g_mul_(&self.raw_scale);
        }
        let _ = wk.out_flat.dot_out(sq_err, &wk.out_flat);
        if self.loss == LossSpace::Raw {
            let _ = d.g_mul_(&self.raw_scale);
        }
        let _ = d.g_mul_scalar_(2.0 / count);
        // Backward, last layer first.
        for i in (0..=last).rev() {
            let input = if i == 0 { x } else { &wk.h[i - 1] };
            let _ = wk.dh_t[i].mm_out(&g.w[i], input);
            let _ = wk.dh[i].sum_intlist_out(&g.b[i], &[0i64][..], false, None::<Kind>);
            if i > 0 {
                let dh = &wk.dh[i - 1];
                let _ = wk.dh[i].mm_out(dh, &p.w[i]);
                // ReLU's backward: keep the gradient where the activation was positive.
                let _ = wk.h[i - 1].threshold_backward_grad_input(dh, dh, 0.0);
            }
        }
        self.adam.step(&mut self.params, &self.grads);
    }
}

/// Adam with PyTorch's defaults (betas 0.9 and 0.999, eps 1e-8, no weight decay), fused into
/// one pass over the flat buffers (tch 0.26 does not expose `_fused_adam_`; seven in-place
/// libtorch ops cost seven dispatches and seven trips through memory per step).
struct Adam {
    lr: f64,
    t: i32,
    n: usize,
    m: Tensor,
    v: Tensor,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// The first f32 element of a contiguous f32 CPU tensor of `n` elements.
fn f32_ptr(t: &Tensor, n: usize) -> *mut f32 {
    assert!(t.is_contiguous() && t.kind() == Kind::Float && t.numel() == n && t.device() == tch::Device::Cpu);
    t.data_ptr() as *mut f32
}

impl Adam {
    fn new(n: i64, lr: f64) -> Adam {
        let z = || Tensor::zeros([n], (Kind::Float, tch::Device::Cpu));
        Adam { lr, t: 0, n: n as usize, m: z(), v: z() }
    }

    /// p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps), PyTorch's update, with the
    /// bias corrections folded into one divisor: sqrt(v) + eps * c2, times -bc1 / (lr * c2).
    fn step(&mut self, p: &mut Tensor, g: &Tensor) {
        self.t += 1;
        let bc1 = 1.0 - BETA1.powi(self.t);
        let c2 = (1.0 - BETA2.powi(self.t)).sqrt();
        let (w1, w2) = ((1.0 - BETA1) as f32, (1.0 - BETA2) as f32);
        let eps = (EPS * c2) as f32;
        let k = (-bc1 / (self.lr * c2)) as f32;
        let n = self.n;
        let (pp, gp, mp, vp) = (f32_ptr(p, n), f32_ptr(g, n), f32_ptr(&self.m, n), f32_ptr(&self.v, n));
        // SAFETY: four distinct flat f32 buffers of n elements (checked above) that this
        // trainer owns (params, grads, m, v); no other view of them is used during the loop.
        let (ps, gs, ms, vs) = unsafe {
            (
                std::slice::from_raw_parts_mut(pp, n),
                std::slice::from_raw_parts(gp as *const f32, n),
                std::slice::from_raw_parts_mut(mp, n),
                std::slice::from_raw_parts_mut(vp, n),
            )
        };
        for (((p, &g), m), v) in ps.iter_mut().zip(gs.iter()).zip(ms.iter_mut()).zip(vs.iter_mut()) {
            // torch.lerp's formula for weights below one half.
            *m += w1 * (g - *m);
            *v += w2 * (g * g - *v);
            // sqrt(max(v, MIN_POSITIVE)) is within 1.1e-19 of sqrt(v), under half an ulp of
            // eps * c2 (>= 3.2e-10); the clamp keeps sqrt off zeros and subnormals (dead units'
            // moments), which take 10 to 30 times longer per element on these CPUs.
            let v_safe = if *v > f32::MIN_POSITIVE { *v } else { f32::MIN_POSITIVE };
            *p += *m / ((v_safe.sqrt() + eps) * k);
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
            let mut mlp = Mlp::from_policy(&fast, loss, &scale, 1e-2);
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
