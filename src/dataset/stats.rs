//! Feature statistics exactly as lerobot 0.4.4 computes them (§6.1, §6.2).
//!
//! lerobot runs numpy on the in-memory episode buffer, so to reproduce its numbers bit for bit
//! this module mimics numpy's arithmetic, not just the formulas:
//! * `np.mean(x, axis=0)` of an `(n, d)` array sums each column sequentially when `d > 1`, but
//!   with numpy's 8-way pairwise summation when `d == 1` (the reduction becomes contiguous);
//! * float32 features stay float32 (mean, mean of squares, variance, sqrt), timestamps are
//!   float64 `i / fps`, integers are summed in float64;
//! * the quantile histogram edges come from `np.linspace(min - 1e-10, max + 1e-10, 5001)`,
//!   which is evaluated in the data's float type: float32 for float32 features (the spec's
//!   "float64 edges" is only true for float64/int data), float64 otherwise.

use std::fmt;
use std::ops::{Add, Div, Mul, Sub};

use anyhow::{Result, bail, ensure};
use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};

/// Quantile levels lerobot computes.
pub const QUANTILES: [f64; 5] = [0.01, 0.10, 0.50, 0.90, 0.99];
/// Their keys, in lerobot's order.
pub const QUANTILE_KEYS: [&str; 5] = ["q01", "q10", "q50", "q90", "q99"];
/// All stat keys in the order lerobot writes them (stats.json and `stats/<feature>/<stat>`).
pub const STAT_KEYS: [&str; 10] = ["min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"];
/// Histogram bins of `RunningQuantileStats`.
const NUM_BINS: usize = 5000;

/// The numpy dtype the stats were computed in; decides JSON/parquet types and the
/// rounding used when aggregating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatDtype {
    Float32,
    Float64,
    Int64,
}

impl StatDtype {
    /// Whether `min`/`max` are integers (they keep the data dtype in lerobot).
    pub fn int_min_max(self) -> bool {
        self == StatDtype::Int64
    }

    /// From an info.json dtype string.
    pub fn from_feature_dtype(dtype: &str) -> Option<StatDtype> {
        match dtype {
            "float32" => Some(StatDtype::Float32),
            "float64" => Some(StatDtype::Float64),
            "int64" => Some(StatDtype::Int64),
            _ => None,
        }
    }
}

/// Statistics of one feature, one value per vector component (`count` is per feature).
///
/// All values are stored as f64: float32 results are widened exactly, int64 `min`/`max`
/// are exact below 2^53 (indices never get near that). `dtype` says how to write them.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    pub dtype: StatDtype,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub count: i64,
    /// `q01, q10, q50, q90, q99`, in [`QUANTILE_KEYS`] order.
    pub quantiles: [Vec<f64>; 5],
}

impl FeatureStats {
    /// Vector length (1 for scalar features).
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Values of a stat by key (`count` gives `[count]`).
    pub fn get(&self, key: &str) -> Option<Vec<f64>> {
        Some(match key {
            "min" => self.min.clone(),
            "max" => self.max.clone(),
            "mean" => self.mean.clone(),
            "std" => self.std.clone(),
            "count" => vec![self.count as f64],
            _ => self.quantiles[QUANTILE_KEYS.iter().position(|k| *k == key)?].clone(),
        })
    }

    /// Every value is finite (NaN/inf would be written as invalid JSON by Python, `null` by us).
    pub fn is_finite(&self) -> bool {
        [&self.min, &self.max, &self.mean, &self.std]
            .into_iter()
            .chain(self.quantiles.iter())
            .all(|v| v.iter().all(|x| x.is_finite()))
    }
}

/// Serialises as lerobot's stats.json entry: keys in [`STAT_KEYS`] order, ints for
/// `count` and for int features' `min`/`max`.
impl Serialize for FeatureStats {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(STAT_KEYS.len()))?;
        let ints = |v: &[f64]| v.iter().map(|x| *x as i64).collect::<Vec<i64>>();
        if self.dtype.int_min_max() {
            map.serialize_entry("min", &ints(&self.min))?;
            map.serialize_entry("max", &ints(&self.max))?;
        } else {
            map.serialize_entry("min", &self.min)?;
            map.serialize_entry("max", &self.max)?;
        }
        map.serialize_entry("mean", &self.mean)?;
        map.serialize_entry("std", &self.std)?;
        map.serialize_entry("count", &[self.count])?;
        for (k, q) in QUANTILE_KEYS.iter().zip(&self.quantiles) {
            map.serialize_entry(k, q)?;
        }
        map.end()
    }
}

/// Stats of every feature, in feature order; serialises as stats.json.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DatasetStats(pub Vec<(String, FeatureStats)>);

impl DatasetStats {
    pub fn get(&self, feature: &str) -> Option<&FeatureStats> {
        self.0.iter().find(|(k, _)| k == feature).map(|(_, v)| v)
    }

    /// stats.json text: 4-space indent like Python's `json.dump(indent=4)`.
    pub fn to_json_pretty(&self) -> Result<String> {
        to_json_4(self)
    }
}

impl Serialize for DatasetStats {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

/// JSON with 4-space indentation (what lerobot's `json.dump(..., indent=4)` produces).
pub(crate) fn to_json_4<T: Serialize>(value: &T) -> Result<String> {
    let mut out = Vec::new();
    let fmt = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    let mut ser = serde_json::Serializer::with_formatter(&mut out, fmt);
    value.serialize(&mut ser)?;
    Ok(String::from_utf8(out)?)
}

// ---------------------------------------------------------------------------------------
// numpy-faithful arithmetic

/// The float type numpy computes in (f32 for float32 data, f64 for float64/int data).
trait Real:
    Copy
    + PartialOrd
    + fmt::Debug
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
{
    const ZERO: Self;
    /// Python's `1e-10` converted to this type (numpy's weak-scalar rule).
    const PAD: Self;
    fn from_usize(k: usize) -> Self;
    fn to_f64(self) -> f64;
    fn sqrt(self) -> Self;
    /// `np.mean`'s final division: numpy divides by an `intp` count, i.e. in float64,
    /// then casts to the output type.
    fn div_count(sum: Self, n: usize) -> Self;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const PAD: Self = 1e-10;
    fn from_usize(k: usize) -> Self {
        k as f32
    }
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    fn div_count(sum: Self, n: usize) -> Self {
        ((sum as f64) / (n as f64)) as f32
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const PAD: Self = 1e-10;
    fn from_usize(k: usize) -> Self {
        k as f64
    }
    fn to_f64(self) -> f64 {
        self
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn div_count(sum: Self, n: usize) -> Self {
        sum / n as f64
    }
}

/// numpy's `pairwise_sum` (8 accumulators up to 128 elements, then recursive halves),
/// added to the reduction's initial 0.
fn pairwise_sum<E: Real>(a: &[E]) -> E {
    fn inner<E: Real>(a: &[E]) -> E {
        let n = a.len();
        if n < 8 {
            a.iter().fold(E::ZERO, |acc, &x| acc + x)
        } else if n <= 128 {
            let mut r = [a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]];
            let mut i = 8;
            while i < n - n % 8 {
                for (j, rj) in r.iter_mut().enumerate() {
                    *rj = *rj + a[i + j];
                }
                i += 8;
            }
            let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
            for &x in &a[i..] {
                res = res + x;
            }
            res
        } else {
            let mut n2 = n / 2;
            n2 -= n2 % 8;
            inner(&a[..n2]) + inner(&a[n2..])
        }
    }
    E::ZERO + inner(a)
}

/// Sum of one column as `np.sum(x, axis=0)` does it for an `(n, d)` array.
fn column_sum<E: Real>(col: &[E], d: usize) -> E {
    if d == 1 { pairwise_sum(col) } else { col.iter().fold(E::ZERO, |acc, &x| acc + x) }
}

/// `np.linspace(lo, hi, NUM_BINS + 1)` evaluated in `E`.
fn linspace<E: Real>(lo: E, hi: E) -> Vec<E> {
    let div = E::from_usize(NUM_BINS);
    let delta = hi - lo;
    let step = delta / div;
    let mut y: Vec<E> = if step == E::ZERO {
        // numpy's branch for a zero step: scale the ramp first, then multiply by delta.
        (0..=NUM_BINS).map(|k| (E::from_usize(k) / div) * delta + lo).collect()
    } else {
        (0..=NUM_BINS).map(|k| E::from_usize(k) * step + lo).collect()
    };
    y[NUM_BINS] = hi;
    y
}

/// `RunningQuantileStats._compute_quantiles` after a single `update` with this column.
/// `sorted` must be ascending; `min`/`max` are its ends.
fn histogram_quantiles<E: Real>(sorted: &[E], min: E, max: E) -> [f64; 5] {
    let edges = linspace(min - E::PAD, max + E::PAD);
    let n = sorted.len();
    // np.histogram with explicit edges: bins [e_k, e_k+1), the last one closed.
    let below_first = sorted.partition_point(|&x| x < edges[0]);
    let upto_last = sorted.partition_point(|&x| x <= edges[NUM_BINS]);
    // cumsum(hist)[k]
    let cum = |k: usize| -> f64 {
        let upper = if k + 1 == NUM_BINS { upto_last } else { sorted.partition_point(|&x| x < edges[k + 1]) };
        (upper - below_first) as f64
    };
    let mut out = [0.0; 5];
    for (slot, q) in out.iter_mut().zip(QUANTILES) {
        let target = q * n as f64;
        // np.searchsorted(cumsum, target): first bin whose cumulative count >= target.
        let (mut lo, mut hi) = (0usize, NUM_BINS);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if cum(mid) < target {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        let idx = lo;
        *slot = if idx == 0 {
            edges[0].to_f64()
        } else if idx >= NUM_BINS {
            edges[NUM_BINS].to_f64()
        } else {
            let before = cum(idx - 1);
            let in_bin = cum(idx) - before;
            if in_bin == 0.0 {
                edges[idx].to_f64()
            } else {
                let fraction = (target - before) / in_bin;
                // edges[idx+1] - edges[idx] is a numpy-scalar op in E, the rest in f64.
                edges[idx].to_f64() + fraction * (edges[idx + 1] - edges[idx]).to_f64()
            }
        };
    }
    out
}

fn check_shape(len: usize, dim: usize) -> Result<usize> {
    ensure!(dim > 0, "stats: feature dimension must be > 0");
    ensure!(len.is_multiple_of(dim), "stats: {len} values is not a whole number of rows of {dim}");
    let n = len / dim;
    ensure!(n > 0, "stats: no rows");
    Ok(n)
}

/// Shared per-column pipeline. `values` are the data as numpy sees them in `E`; `squares`
/// are `x**2` as numpy computes it for the data dtype.
fn feature_stats_generic<E: Real>(
    dtype: StatDtype,
    values: &[E],
    squares: &[E],
    dim: usize,
) -> Result<FeatureStats> {
    let n = check_shape(values.len(), dim)?;
    let mut st = FeatureStats {
        dtype,
        min: Vec::with_capacity(dim),
        max: Vec::with_capacity(dim),
        mean: Vec::with_capacity(dim),
        std: Vec::with_capacity(dim),
        count: n as i64,
        quantiles: Default::default(),
    };
    for j in 0..dim {
        let col: Vec<E> = values.iter().skip(j).step_by(dim).copied().collect();
        let sq: Vec<E> = squares.iter().skip(j).step_by(dim).copied().collect();
        let mut min = col[0];
        let mut max = col[0];
        for &x in &col[1..] {
            if x < min {
                min = x;
            }
            if x > max {
                max = x;
            }
        }
        let mean = E::div_count(column_sum(&col, dim), n);
        st.min.push(min.to_f64());
        st.max.push(max.to_f64());
        st.mean.push(mean.to_f64());
        if n < 2 {
            // `_compute_basic_stats`: std of one sample is 0, quantiles copy the mean.
            st.std.push(0.0);
            for q in st.quantiles.iter_mut() {
                q.push(mean.to_f64());
            }
            continue;
        }
        let mos = E::div_count(column_sum(&sq, dim), n);
        let var = mos - mean * mean;
        let var = if var > E::ZERO { var } else { E::ZERO };
        st.std.push(var.sqrt().to_f64());
        let mut sorted = col;
        sorted.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
        for (q, v) in st.quantiles.iter_mut().zip(histogram_quantiles(&sorted, min, max)) {
            q.push(v);
        }
    }
    ensure!(st.is_finite(), "stats: non-finite result (values too large for float32 squares?)");
    Ok(st)
}

/// Stats of a float32 feature; `values` is row-major `n x dim`. Errors on non-finite data.
pub fn f32_stats(values: &[f32], dim: usize) -> Result<FeatureStats> {
    ensure!(values.iter().all(|x| x.is_finite()), "stats: non-finite float32 value");
    let squares: Vec<f32> = values.iter().map(|x| x * x).collect();
    feature_stats_generic(StatDtype::Float32, values, &squares, dim)
}

/// Stats of a float64 feature (lerobot's `timestamp` buffer is float64 `i / fps`).
pub fn f64_stats(values: &[f64], dim: usize) -> Result<FeatureStats> {
    ensure!(values.iter().all(|x| x.is_finite()), "stats: non-finite float64 value");
    let squares: Vec<f64> = values.iter().map(|x| x * x).collect();
    feature_stats_generic(StatDtype::Float64, values, &squares, dim)
}

/// Stats of an int64 feature: min/max stay integers, the rest is float64.
pub fn i64_stats(values: &[i64], dim: usize) -> Result<FeatureStats> {
    let as_f64: Vec<f64> = values.iter().map(|&x| x as f64).collect();
    // numpy squares in int64 (wrapping), then casts to float64 for the mean.
    let squares: Vec<f64> = values.iter().map(|&x| x.wrapping_mul(x) as f64).collect();
    feature_stats_generic(StatDtype::Int64, &as_f64, &squares, dim)
}

/// Per-episode stats of every feature, in info.json order (`observation.state`, `action`,
/// then the 5 defaults), exactly as lerobot's `save_episode` computes them from its buffer.
/// `task_index` has one entry per frame (lerobot allows the task to change within an episode).
// Separate arguments on purpose: they are exactly lerobot's buffer columns.
#[allow(clippy::too_many_arguments)]
pub fn episode_stats(
    state: &[f32],
    state_dim: usize,
    action: &[f32],
    action_dim: usize,
    fps: u32,
    episode_index: i64,
    start_index: i64,
    task_index: &[i64],
) -> Result<DatasetStats> {
    let n = check_shape(state.len(), state_dim)?;
    ensure!(
        action.len() == n * action_dim,
        "stats: action has {} values, expected {} rows of {action_dim}",
        action.len(),
        n
    );
    ensure!(task_index.len() == n, "stats: {} task indices for {n} frames", task_index.len());
    ensure!(fps > 0, "stats: fps must be > 0");
    let frame_index: Vec<i64> = (0..n as i64).collect();
    // lerobot: `frame_index / self.fps`, a Python float (float64).
    let timestamp: Vec<f64> = (0..n).map(|i| i as f64 / fps as f64).collect();
    let index: Vec<i64> = (0..n as i64).map(|i| start_index + i).collect();
    Ok(DatasetStats(vec![
        (super::STATE_KEY.to_string(), f32_stats(state, state_dim)?),
        (super::ACTION_KEY.to_string(), f32_stats(action, action_dim)?),
        ("timestamp".to_string(), f64_stats(&timestamp, 1)?),
        ("frame_index".to_string(), i64_stats(&frame_index, 1)?),
        ("episode_index".to_string(), i64_stats(&vec![episode_index; n], 1)?),
        ("index".to_string(), i64_stats(&index, 1)?),
        ("task_index".to_string(), i64_stats(task_index, 1)?),
    ]))
}

/// `aggregate_feature_stats` over episodes in one pass (§6.2): count-weighted mean,
/// parallel-variance std, count-weighted quantiles, min of mins, max of maxes.
pub fn aggregate(parts: &[&FeatureStats]) -> Result<FeatureStats> {
    let Some(first) = parts.first() else {
        bail!("stats: nothing to aggregate");
    };
    let d = first.dim();
    for p in parts {
        ensure!(
            p.dim() == d && p.dtype.int_min_max() == first.dtype.int_min_max() && p.count > 0,
            "stats: episodes disagree on feature shape/dtype"
        );
    }
    let total: i64 = parts.iter().map(|p| p.count).sum();
    let total_f = total as f64;
    // numpy sums over the stacked (episodes, d) array: pairwise when d == 1.
    let sum_over = |vals: Vec<f64>| column_sum(&vals, d);
    let mut out = FeatureStats {
        // Aggregated means/stds are float64 arrays in numpy, whatever the data dtype, so a
        // further aggregation (lerobot folds episode by episode) squares std in float64.
        dtype: match first.dtype {
            StatDtype::Float32 => StatDtype::Float64,
            other => other,
        },
        min: Vec::with_capacity(d),
        max: Vec::with_capacity(d),
        mean: Vec::with_capacity(d),
        std: Vec::with_capacity(d),
        count: total,
        quantiles: Default::default(),
    };
    for j in 0..d {
        out.min.push(parts.iter().map(|p| p.min[j]).fold(f64::INFINITY, f64::min));
        out.max.push(parts.iter().map(|p| p.max[j]).fold(f64::NEG_INFINITY, f64::max));
        let mean = sum_over(parts.iter().map(|p| p.mean[j] * p.count as f64).collect()) / total_f;
        let var = sum_over(
            parts
                .iter()
                .map(|p| {
                    // `s["std"] ** 2` is evaluated in the stat's dtype (float32 for float32 features).
                    let v = match p.dtype {
                        StatDtype::Float32 => ((p.std[j] as f32) * (p.std[j] as f32)) as f64,
                        _ => p.std[j] * p.std[j],
                    };
                    let dm = p.mean[j] - mean;
                    (v + dm * dm) * p.count as f64
                })
                .collect(),
        ) / total_f;
        out.mean.push(mean);
        out.std.push(var.sqrt());
        for (k, q) in out.quantiles.iter_mut().enumerate() {
            q.push(sum_over(parts.iter().map(|p| p.quantiles[k][j] * p.count as f64).collect()) / total_f);
        }
    }
    ensure!(out.is_finite(), "stats: non-finite aggregate");
    Ok(out)
}

/// Aggregate per-episode [`DatasetStats`] feature by feature (features of the first episode).
pub fn aggregate_dataset(episodes: &[DatasetStats]) -> Result<DatasetStats> {
    let Some(first) = episodes.first() else {
        bail!("stats: no episodes to aggregate");
    };
    let mut out = Vec::with_capacity(first.0.len());
    for (key, _) in &first.0 {
        let parts: Vec<&FeatureStats> = episodes
            .iter()
            .map(|e| e.get(key).ok_or_else(|| anyhow::anyhow!("stats: an episode lacks feature {key}")))
            .collect::<Result<_>>()?;
        out.push((key.clone(), aggregate(&parts)?));
    }
    Ok(DatasetStats(out))
}
