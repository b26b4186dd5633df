//! Behaviour cloning: fit the policy to the recorded (observation, action) pairs.

use anyhow::{Result, bail};
use tch::nn::OptimizerConfig;
use tch::{Device, Kind, Tensor};

use crate::config::LossSpace;
use crate::dataset::LoadedDataset;
use crate::mlp::{LaneSeconds, Mlp};
use crate::policy::{MinMax, Policy};
use crate::rng::Rng;
use crate::sim::{ACT_DIM, OBS_DIM};

#[derive(Clone, Debug)]
pub struct TrainConfig {
    pub seed: u64,
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub hidden_dim: usize,
    pub loss: LossSpace,
    /// Threads a step may use (1 or 2): the time it takes, not its bits. `None` follows this
    /// thread's core budget, read again as training goes, so a check job whose neighbours
    /// have finished takes their cores in the middle of its training.
    pub lanes: Option<usize>,
    pub engine: Engine,
}

/// What runs the steps: the fused CPU path (`mlp`), or libtorch's autograd and Adam on a
/// device, as the chapter's PyTorch trains (a GPU's; the CPU too, where the tests hold the
/// two to the same losses).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Engine {
    Fused,
    Autograd(Device),
}

impl Engine {
    fn device(self) -> Device {
        match self {
            Engine::Fused => Device::Cpu,
            Engine::Autograd(d) => d,
        }
    }
}

impl TrainConfig {
    /// The lanes a step may use now.
    pub fn lanes_now(&self) -> usize {
        self.lanes.unwrap_or_else(crate::budget::cores)
    }
}

pub struct Trained {
    pub policy: Policy,
    /// MSE over the whole training set after the last epoch, in the loss's own space.
    pub final_loss: f64,
    /// Mean minibatch loss of each epoch.
    pub epoch_loss: Vec<f64>,
    /// The loss of every minibatch step, in order (epochs x batches per epoch).
    pub step_loss: Vec<f64>,
    pub frames: usize,
    /// Where the fused engine's steps spent their time, lane by lane (None on libtorch's).
    pub lanes: Option<LaneSeconds>,
}

fn to_tensor(values: &[f32], norm: &MinMax, dim: usize, clamp: bool) -> Tensor {
    let normed: Vec<f32> = values
        .iter()
        .enumerate()
        .map(|(k, x)| {
            let y = norm.normalise(*x, k % dim);
            if clamp { y.clamp(-1.0, 1.0) } else { y }
        })
        .collect();
    Tensor::from_slice(&normed).reshape([(values.len() / dim) as i64, dim as i64])
}

/// [`train_watched`] with nobody watching.
pub fn train(ds: &LoadedDataset, cfg: &TrainConfig) -> Result<Trained> {
    train_watched(ds, cfg, &mut |_, _| {})
}

// ANCHOR: train
/// Reads only the dataset (never the expert). Statistics come from the training data and
/// travel inside the policy; minibatches are shuffled by an RNG seeded from the run seed.
/// `on_epoch(epoch, mean loss)` is told as each epoch ends (progress bars).
pub fn train_watched(
    ds: &LoadedDataset,
    cfg: &TrainConfig,
    on_epoch: &mut dyn FnMut(usize, f64),
) -> Result<Trained> {
    check_widths(ds)?;
    let n = ds.len();
    let obs_norm = MinMax::fit(&ds.state, OBS_DIM);
    let act_norm = MinMax::fit(&ds.action, ACT_DIM);
    let x = to_tensor(&ds.state, &obs_norm, OBS_DIM, true);
    let y = to_tensor(&ds.action, &act_norm, ACT_DIM, false);

    let mut policy = Policy::new(cfg.hidden_dim, obs_norm, act_norm, cfg.seed);
    // MLP, Adam (PyTorch's defaults) and MSE: on the CPU with a flat parameter buffer and the
    // backward pass written out (src/mlp.rs), so a step is a few GEMMs and nothing else; on a
    // GPU, libtorch's autograd and Adam there.
    let mut steps = Steps::new(&mut policy, cfg)?;
    let mut rng = Rng::new(cfg.seed ^ 0x5EED_5411_FF1E);
    let mut order: Vec<i64> = (0..n as i64).collect();
    let mut batches = Batches::new(&x, &y, cfg.batch_size, cfg.engine.device());
    let (mut epoch_loss, mut step_loss) = (Vec::new(), Vec::new());
    for epoch in 1..=cfg.epochs {
        rng.shuffle(&mut order);
        batches.gather(&order); // this epoch's shuffled copy of the data
        for (xb, yb, loss) in batches.iter() {
            steps.step(&policy, xb, yb, loss); // forward, MSE, backward, Adam
        }
        let losses = batches.losses(); // read back once per epoch
        if losses.iter().any(|l| !l.is_finite()) {
            bail!("training diverged at epoch {epoch} (loss is NaN/inf); lower --lr");
        }
        epoch_loss.push(losses.iter().sum::<f64>() / losses.len() as f64);
        step_loss.extend(losses);
        on_epoch(epoch, epoch_loss[epoch - 1]);
    }
    let lanes = steps.finish(&mut policy); // and where the steps' time went
    let final_loss = dataset_loss(&policy, &x, &y, cfg.loss);
    if !final_loss.is_finite() {
        bail!("training diverged at epoch {} (loss is NaN/inf); lower --lr", cfg.epochs);
    }
    Ok(Trained { policy, final_loss, epoch_loss, step_loss, frames: n, lanes })
}
// ANCHOR_END: train

fn check_widths(ds: &LoadedDataset) -> Result<()> {
    if ds.state_dim != OBS_DIM || ds.action_dim != ACT_DIM {
        bail!(
            "the dataset has state {} and action {} wide; the SO-101 reach needs {OBS_DIM} and {ACT_DIM}",
            ds.state_dim,
            ds.action_dim
        );
    }
    Ok(())
}

/// Radians per normalised unit of each action, for the raw-space loss.
fn raw_scale(act_norm: &MinMax) -> Vec<f32> {
    (0..ACT_DIM).map(|j| act_norm.denormalise(1.0, j) - act_norm.denormalise(0.0, j)).collect()
}

/// MSE of the policy over the whole training set, in the loss's own space.
fn dataset_loss(policy: &Policy, x: &Tensor, y: &Tensor, space: LossSpace) -> f64 {
    tch::no_grad(|| {
        let mut d = policy.forward(x) - y;
        if space == LossSpace::Raw {
            d *= Tensor::from_slice(&raw_scale(&policy.act_norm));
        }
        d.square().mean(Kind::Float).to_kind(Kind::Double).double_value(&[])
    })
}

/// The optimiser steps, on either engine.
enum Steps {
    Fused(Box<Mlp>),
    /// Adam over the policy's own variables, moved to the device for the training, and the
    /// raw-space loss's scale there.
    Autograd {
        opt: tch::nn::Optimizer,
        scale: Option<Tensor>,
    },
}

impl Steps {
    fn new(policy: &mut Policy, cfg: &TrainConfig) -> Result<Steps> {
        let scale = raw_scale(&policy.act_norm);
        Ok(match cfg.engine {
            Engine::Fused => {
                Steps::Fused(Box::new(Mlp::from_policy(policy, cfg.loss, &scale, cfg.lr, cfg.lanes)))
            }
            Engine::Autograd(device) => {
                policy.vs.set_device(device);
                let opt = tch::nn::Adam::default().build(&policy.vs, cfg.lr)?;
                let scale =
                    (cfg.loss == LossSpace::Raw).then(|| Tensor::from_slice(&scale).to_device(device));
                Steps::Autograd { opt, scale }
            }
        })
    }

    /// One step on (x, y); writes the minibatch's sum of squared errors into `sq_err`.
    fn step(&mut self, policy: &Policy, x: &Tensor, y: &Tensor, sq_err: &Tensor) {
        match self {
            Steps::Fused(mlp) => mlp.step(x, y, sq_err),
            Steps::Autograd { opt, scale } => {
                let mut d = policy.forward(x) - y;
                if let Some(s) = scale {
                    d *= &*s;
                }
                let sq = d.square().sum(Kind::Float);
                opt.backward_step(&(&sq / d.numel() as f64));
                sq_err.shallow_clone().copy_(&sq.detach());
            }
        }
    }

    /// The trained weights into `policy`, on the CPU (where it is deployed and saved), and
    /// the fused engine's lane timings.
    fn finish(self, policy: &mut Policy) -> Option<LaneSeconds> {
        match self {
            Steps::Fused(mlp) => {
                mlp.write_into(policy);
                Some(mlp.lane_seconds())
            }
            Steps::Autograd { .. } => {
                policy.vs.set_device(Device::Cpu);
                None
            }
        }
    }
}

/// The epoch's shuffled copy of the data, gathered into buffers allocated once, its
/// minibatches as fixed views into them, and one slot per minibatch for its summed squared
/// error, so a whole epoch runs without a host round trip.
struct Batches {
    x: Tensor,
    y: Tensor,
    xe: Tensor,
    ye: Tensor,
    views: Vec<(Tensor, Tensor, Tensor)>,
    sq_err: Tensor,
    /// Elements per minibatch (rows x action width): sum of squares / this = the MSE.
    counts: Vec<f64>,
}

impl Batches {
    fn new(x: &Tensor, y: &Tensor, batch_size: usize, device: Device) -> Batches {
        let (x, y) = (x.to_device(device), y.to_device(device));
        let (n, ydim) = (x.size()[0], y.size()[1]);
        let (xe, ye) = (x.zeros_like(), y.zeros_like());
        let starts: Vec<i64> = (0..n).step_by(batch_size).collect();
        let sq_err = Tensor::zeros([starts.len() as i64], (Kind::Float, device));
        let mut views = Vec::new();
        let mut counts = Vec::new();
        for (k, &start) in starts.iter().enumerate() {
            let len = (batch_size as i64).min(n - start);
            views.push((xe.narrow(0, start, len), ye.narrow(0, start, len), sq_err.get(k as i64)));
            counts.push((len * ydim) as f64);
        }
        Batches { x, y, xe, ye, views, sq_err, counts }
    }

    fn gather(&mut self, order: &[i64]) {
        let perm = Tensor::from_slice(order).to_device(self.x.device());
        let _ = self.x.index_select_out(&self.xe, 0, &perm);
        let _ = self.y.index_select_out(&self.ye, 0, &perm);
    }

    fn iter(&self) -> impl Iterator<Item = (&Tensor, &Tensor, &Tensor)> {
        self.views.iter().map(|(x, y, l)| (x, y, l))
    }

    /// Each minibatch's MSE of the epoch just run.
    fn losses(&self) -> Vec<f64> {
        let mut sq = vec![0f32; self.counts.len()];
        self.sq_err.to_device(Device::Cpu).copy_data(&mut sq, self.counts.len());
        sq.iter().zip(&self.counts).map(|(s, c)| *s as f64 / c).collect()
    }
}
