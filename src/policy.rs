//! The behaviour-cloning policy: min-max normalisation plus an MLP, saved as one safetensors
//! file so deploy feeds raw observations and gets raw joint targets.

use std::path::Path;

use anyhow::{Context, Result, bail};
use tch::{Device, Kind, Tensor, nn};

use crate::rng::Rng;
use crate::sim::{ACT_DIM, Action, OBS_DIM, Obs};

/// Per-feature ranges from the training data. A range under this counts as 1.0, so a
/// constant feature (box_z, here) normalises to a constant instead of dividing by zero.
pub const MIN_RANGE: f32 = 1e-4;

#[derive(Clone, Debug, PartialEq)]
pub struct MinMax {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

impl MinMax {
    /// Column-wise min and max of a row-major `rows x dim` matrix.
    pub fn fit(values: &[f32], dim: usize) -> MinMax {
        let mut min = vec![f32::INFINITY; dim];
        let mut max = vec![f32::NEG_INFINITY; dim];
        for row in values.chunks_exact(dim) {
            for j in 0..dim {
                min[j] = min[j].min(row[j]);
                max[j] = max[j].max(row[j]);
            }
        }
        MinMax { min, max }
    }

    fn range(&self, j: usize) -> f32 {
        let r = self.max[j] - self.min[j];
        if r < MIN_RANGE { 1.0 } else { r }
    }

    /// To [-1, 1].
    pub fn normalise(&self, x: f32, j: usize) -> f32 {
        2.0 * (x - self.min[j]) / self.range(j) - 1.0
    }

    pub fn denormalise(&self, y: f32, j: usize) -> f32 {
        (y + 1.0) * 0.5 * self.range(j) + self.min[j]
    }
}

// ANCHOR: model
/// MLP obs -> hidden -> hidden -> action with ReLU, plus the statistics it was trained with.
pub struct Policy {
    pub vs: nn::VarStore,
    layers: Vec<(Tensor, Tensor)>,
    pub obs_norm: MinMax,
    pub act_norm: MinMax,
}

impl Policy {
    /// Weights drawn like PyTorch's nn.Linear (U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights
    /// and biases), from our own RNG so the init is a function of the run seed alone.
    pub fn new(hidden: usize, obs_norm: MinMax, act_norm: MinMax, seed: u64) -> Policy {
        let vs = nn::VarStore::new(Device::Cpu);
        let dims = [OBS_DIM, hidden, hidden, ACT_DIM];
        let mut rng = Rng::new(seed ^ 0x1417);
        let mut layers = Vec::new();
        for (i, w) in dims.windows(2).enumerate() {
            let (fan_in, fan_out) = (w[0], w[1]);
            let bound = 1.0 / (fan_in as f64).sqrt();
            let mut draw =
                |n: usize| -> Vec<f32> { (0..n).map(|_| rng.uniform(-bound, bound) as f32).collect() };
            let weight = Tensor::from_slice(&draw(fan_in * fan_out)).reshape([fan_out as i64, fan_in as i64]);
            let bias = Tensor::from_slice(&draw(fan_out));
            let layer = vs.root() / format!("l{i}");
            let weight = layer.var_copy("weight", &weight);
            let bias = layer.var_copy("bias", &bias);
            layers.push((weight, bias));
        }
        Policy { vs, layers, obs_norm, act_norm }
    }

    /// Normalised observations [N, 9] -> normalised actions [N, 6].
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.shallow_clone();
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = h.linear(w, Some(b));
            if i < last {
                h = h.relu();
            }
        }
        h
    }

    /// Raw observations in, raw joint targets out, for a batch of environments at once.
    pub fn act_batch(&self, obs: &[Obs]) -> Vec<Action> {
        let mut flat = Vec::with_capacity(obs.len() * OBS_DIM);
        for o in obs {
            for (j, x) in o.iter().enumerate() {
                flat.push(self.obs_norm.normalise(*x, j).clamp(-1.0, 1.0));
            }
        }
        let x = Tensor::from_slice(&flat).reshape([obs.len() as i64, OBS_DIM as i64]);
        let y = tch::no_grad(|| self.forward(&x));
        let y: Vec<f32> = y.flatten(0, -1).try_into().unwrap_or_default();
        y.chunks_exact(ACT_DIM)
            .map(|row| {
                let mut a = [0f64; ACT_DIM];
                for j in 0..ACT_DIM {
                    a[j] = self.act_norm.denormalise(row[j], j) as f64;
                }
                a
            })
            .collect()
    }
}
// ANCHOR_END: model

impl Policy {
    /// The (weight [out, in], bias [out]) pairs, first layer first; training copies them in
    /// and out of its flat buffer.
    pub(crate) fn layers(&self) -> &[(Tensor, Tensor)] {
        &self.layers
    }

    /// The sha256 of everything the policy computes with: each layer's weights and biases,
    /// then the four normalisation vectors, as little-endian f32 in `save`'s order.
    pub fn sha256(&self) -> String {
        let mut bytes = Vec::new();
        let mut put = |v: &[f32]| v.iter().for_each(|x| bytes.extend_from_slice(&x.to_le_bytes()));
        for (w, b) in &self.layers {
            for t in [w, b] {
                let v: Vec<f32> = t.detach().flatten(0, -1).try_into().unwrap_or_default();
                put(&v);
            }
        }
        for v in [&self.obs_norm.min, &self.obs_norm.max, &self.act_norm.min, &self.act_norm.max] {
            put(v);
        }
        crate::files::sha256_hex(&bytes)
    }

    /// One file: the weights under their layer names, the statistics under `norm.*`.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (i, (w, b)) in self.layers.iter().enumerate() {
            named.push((format!("l{i}.weight"), w.detach().copy()));
            named.push((format!("l{i}.bias"), b.detach().copy()));
        }
        for (name, v) in [
            ("norm.obs_min", &self.obs_norm.min),
            ("norm.obs_max", &self.obs_norm.max),
            ("norm.act_min", &self.act_norm.min),
            ("norm.act_max", &self.act_norm.max),
        ] {
            named.push((name.to_string(), Tensor::from_slice(v)));
        }
        crate::files::write_with(path, |tmp| Ok(Tensor::write_safetensors(&named, tmp)?))
    }

    pub fn load(path: &Path) -> Result<Policy> {
        let named = Tensor::read_safetensors(path)
            .with_context(|| format!("cannot read policy {}", path.display()))?;
        let get = |name: &str| -> Result<&Tensor> {
            named.iter().find(|(n, _)| n == name).map(|(_, t)| t).with_context(|| {
                format!("{} has no tensor '{name}'; not a course-check policy", path.display())
            })
        };
        let vec = |name: &str, len: usize| -> Result<Vec<f32>> {
            let t = get(name)?.to_kind(Kind::Float);
            let v: Vec<f32> = t.flatten(0, -1).try_into()?;
            if v.len() != len {
                bail!("{}: '{name}' has {} values, expected {len}", path.display(), v.len());
            }
            Ok(v)
        };
        let obs_norm = MinMax { min: vec("norm.obs_min", OBS_DIM)?, max: vec("norm.obs_max", OBS_DIM)? };
        let act_norm = MinMax { min: vec("norm.act_min", ACT_DIM)?, max: vec("norm.act_max", ACT_DIM)? };
        let hidden = get("l0.weight")?.size().first().copied().unwrap_or(0) as usize;
        let policy = Policy::new(hidden, obs_norm, act_norm, 0);
        tch::no_grad(|| -> Result<()> {
            for (i, (w, b)) in policy.layers.iter().enumerate() {
                for (t, name) in [(w, format!("l{i}.weight")), (b, format!("l{i}.bias"))] {
                    let src = get(&name)?;
                    if src.size() != t.size() {
                        bail!(
                            "{}: '{name}' has shape {:?}, expected {:?}",
                            path.display(),
                            src.size(),
                            t.size()
                        );
                    }
                    t.shallow_clone().copy_(src);
                }
            }
            Ok(())
        })?;
        Ok(policy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minmax_maps_the_range_to_unit_interval_and_back() {
        let n = MinMax::fit(&[0.0, 5.0, 2.0, 5.0], 2);
        assert_eq!(n.normalise(0.0, 0), -1.0);
        assert_eq!(n.normalise(2.0, 0), 1.0);
        // A constant column uses range 1.0, not a division by zero.
        assert_eq!(n.normalise(5.0, 1), -1.0);
        assert!((n.denormalise(n.normalise(1.3, 0), 0) - 1.3).abs() < 1e-6);
    }

    #[test]
    fn save_then_load_gives_the_same_actions() {
        let obs_norm = MinMax { min: vec![-1.0; OBS_DIM], max: vec![1.0; OBS_DIM] };
        let act_norm = MinMax { min: vec![-2.0; ACT_DIM], max: vec![2.0; ACT_DIM] };
        let p = Policy::new(16, obs_norm, act_norm, 5);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.safetensors");
        p.save(&path).unwrap();
        let q = Policy::load(&path).unwrap();
        let obs = [[0.1f32, -0.2, 0.3, 0.4, 0.5, -0.6, 0.27, 0.05, 0.03]];
        assert_eq!(p.act_batch(&obs), q.act_batch(&obs));
        assert_eq!(q.obs_norm, p.obs_norm);
    }
}
