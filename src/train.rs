//! Behaviour cloning: fit the policy to the recorded (observation, action) pairs.

use anyhow::{Result, bail};
use tch::{Kind, Tensor, nn, nn::OptimizerConfig};

use crate::config::LossSpace;
use crate::dataset::LoadedDataset;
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
}

pub struct Trained {
    pub policy: Policy,
    /// MSE over the whole training set after the last epoch, in the loss's own space.
    pub final_loss: f64,
    /// Mean minibatch loss of each epoch.
    pub epoch_loss: Vec<f64>,
    pub frames: usize,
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

// ANCHOR: train
/// Reads only the dataset (never the expert). Statistics come from the training data and
/// travel inside the policy; minibatches are shuffled by an RNG seeded from the run seed.
pub fn train(ds: &LoadedDataset, cfg: &TrainConfig) -> Result<Trained> {
    if ds.state_dim != OBS_DIM || ds.action_dim != ACT_DIM {
        bail!(
            "the dataset has state {} and action {} wide; the SO-101 reach needs {OBS_DIM} and {ACT_DIM}",
            ds.state_dim,
            ds.action_dim
        );
    }
    let n = ds.len();
    let obs_norm = MinMax::fit(&ds.state, OBS_DIM);
    let act_norm = MinMax::fit(&ds.action, ACT_DIM);
    let x = to_tensor(&ds.state, &obs_norm, OBS_DIM, true);
    let y = to_tensor(&ds.action, &act_norm, ACT_DIM, false);
    // For the raw-space variant, map normalised outputs back to radians before the MSE.
    let (scale, offset) = {
        let s: Vec<f32> =
            (0..ACT_DIM).map(|j| act_norm.denormalise(1.0, j) - act_norm.denormalise(0.0, j)).collect();
        let o: Vec<f32> = (0..ACT_DIM).map(|j| act_norm.denormalise(0.0, j)).collect();
        (Tensor::from_slice(&s), Tensor::from_slice(&o))
    };
    let loss_of = |pred: &Tensor, target: &Tensor| match cfg.loss {
        LossSpace::Normalised => pred.mse_loss(target, tch::Reduction::Mean),
        LossSpace::Raw => {
            (pred * &scale + &offset).mse_loss(&(target * &scale + &offset), tch::Reduction::Mean)
        }
    };

    let policy = Policy::new(cfg.hidden_dim, obs_norm, act_norm, cfg.seed);
    let mut opt = nn::Adam::default().build(&policy.vs, cfg.lr)?;
    let mut rng = Rng::new(cfg.seed ^ 0x5EED_5411_FF1E);
    let mut order: Vec<i64> = (0..n as i64).collect();
    let mut epoch_loss = Vec::with_capacity(cfg.epochs);
    for _ in 0..cfg.epochs {
        rng.shuffle(&mut order);
        let perm = Tensor::from_slice(&order);
        let (xe, ye) = (x.index_select(0, &perm), y.index_select(0, &perm));
        let mut sum = 0.0;
        let mut batches = 0;
        for start in (0..n).step_by(cfg.batch_size) {
            let len = cfg.batch_size.min(n - start) as i64;
            let xb = xe.narrow(0, start as i64, len);
            let yb = ye.narrow(0, start as i64, len);
            let loss = loss_of(&policy.forward(&xb), &yb);
            opt.backward_step(&loss);
            sum += loss.double_value(&[]);
            batches += 1;
        }
        epoch_loss.push(sum / batches as f64);
    }
    let final_loss =
        tch::no_grad(|| loss_of(&policy.forward(&x), &y).to_kind(Kind::Double).double_value(&[]));
    Ok(Trained { policy, final_loss, epoch_loss, frames: n })
}
// ANCHOR_END: train
