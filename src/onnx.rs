//! The policy as one ONNX file, and a pure-Rust runtime (tract) that deploys such a file.
//!
//! The graph takes what the env gives and returns what the servos take, like
//! `Policy::act_batch`: raw observations [N, 9] in, raw joint targets [N, 6] out, with the
//! min-max normalisation, the clamp and the de-normalisation inside, so any ONNX runtime can
//! drive the arm without knowing our statistics.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use mujoco_rs::prelude::MjModel;
use prost::Message;
use tract_onnx::pb::tensor_proto::DataType;
use tract_onnx::pb::tensor_shape_proto::{Dimension, dimension};
use tract_onnx::pb::{
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, StringStringEntryProto,
    TensorProto, TensorShapeProto, TypeProto, ValueInfoProto, attribute_proto, type_proto,
};
use tract_onnx::prelude::{
    Datum, Framework, InferenceModelExt, IntoRunnable, IntoTValue, Tensor, TypedFact, TypedRunnableModel,
    tvec,
};

use crate::config::RunConfig;
use crate::eval::{BatchPolicy, Deployed, Evaluations, evaluate_all};
use crate::policy::{MIN_RANGE, MinMax, Policy};
use crate::sim::{ACT_DIM, Action, JOINTS, OBS_DIM, OBS_NAMES, Obs};

/// What a run writes next to `bc_policy.safetensors`.
pub const FILE_NAME: &str = crate::pipeline::ONNX_FILE;
/// The graph's input and output, named like the dataset's features.
pub const INPUT: &str = "observation.state";
pub const OUTPUT: &str = "action";
/// The dynamic batch dimension's name.
pub const BATCH: &str = "N";
pub const OPSET: i64 = 17;
/// IR version 8 is the one that goes with opset 17 (ONNX 1.12); older runtimes refuse newer.
const IR_VERSION: i64 = 8;

// ---------------------------------------------------------------------------------------------
// Export

/// Writes `policy` as an ONNX model (opset 17) to `path`, whole or not at all.
pub fn export(policy: &Policy, path: &Path) -> Result<()> {
    let bytes = model_proto(policy)?.encode_to_vec();
    crate::files::write_atomic(path, &bytes)
        .with_context(|| format!("cannot write the ONNX policy {}", path.display()))
}

/// The range MinMax divides by, per feature (a range under MIN_RANGE counts as 1.0).
fn ranges(n: &MinMax) -> Vec<f32> {
    n.min.iter().zip(&n.max).map(|(lo, hi)| if hi - lo < MIN_RANGE { 1.0 } else { hi - lo }).collect()
}

/// One linear layer as tch keeps it: weight dims [out, in], weight values, bias [out].
type Layer = (Vec<i64>, Vec<f32>, Vec<f32>);

/// Weights as f32 in the layout tch keeps them: l{i}.weight [out, in], l{i}.bias [out].
fn layers(policy: &Policy) -> Result<Vec<Layer>> {
    let vars = policy.vs.variables();
    let mut out = Vec::new();
    for i in 0.. {
        let (Some(w), Some(b)) = (vars.get(&format!("l{i}.weight")), vars.get(&format!("l{i}.bias"))) else {
            break;
        };
        let as_f32 = |t: &tch::Tensor| -> Result<Vec<f32>> {
            Ok(Vec::<f32>::try_from(t.detach().to_kind(tch::Kind::Float).flatten(0, -1))?)
        };
        out.push((w.size(), as_f32(w)?, as_f32(b)?));
    }
    if out.is_empty() {
        bail!("the policy has no layer l0; nothing to export");
    }
    Ok(out)
}

fn initializer(name: &str, dims: &[i64], values: Vec<f32>) -> TensorProto {
    TensorProto {
        name: name.to_string(),
        dims: dims.to_vec(),
        data_type: DataType::Float as i32,
        float_data: values,
        ..Default::default()
    }
}

fn node(op: &str, inputs: &[&str], output: &str, attribute: Vec<AttributeProto>) -> NodeProto {
    NodeProto {
        op_type: op.to_string(),
        name: output.to_string(),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.to_string()],
        attribute,
        ..Default::default()
    }
}

fn int_attr(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.to_string(),
        r#type: attribute_proto::AttributeType::Int as i32,
        i,
        ..Default::default()
    }
}

/// A float32 [N, width] value with a symbolic batch.
fn batch_value(name: &str, width: usize) -> ValueInfoProto {
    let dim = |value| Dimension { value: Some(value), ..Default::default() };
    ValueInfoProto {
        name: name.to_string(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: DataType::Float as i32,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        dim(dimension::Value::DimParam(BATCH.to_string())),
                        dim(dimension::Value::DimValue(width as i64)),
                    ],
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// The graph, op for op in the order MinMax and Policy::forward compute, so the float
/// results match tch's to rounding: 2 * (x - min) / range - 1, clamp to [-1, 1],
/// Gemm(transB) + Relu twice, Gemm, then (y + 1) * 0.5 * range + min.
fn model_proto(policy: &Policy) -> Result<ModelProto> {
    let layers = layers(policy)?;
    let (obs_range, act_range) = (ranges(&policy.obs_norm), ranges(&policy.act_norm));
    let mut init = vec![
        initializer("obs_min", &[OBS_DIM as i64], policy.obs_norm.min.clone()),
        initializer("obs_range", &[OBS_DIM as i64], obs_range),
        initializer("act_min", &[ACT_DIM as i64], policy.act_norm.min.clone()),
        initializer("act_range", &[ACT_DIM as i64], act_range),
        initializer("one", &[], vec![1.0]),
        initializer("minus_one", &[], vec![-1.0]),
        initializer("two", &[], vec![2.0]),
        initializer("half", &[], vec![0.5]),
    ];
    let mut nodes = vec![
        node("Sub", &[INPUT, "obs_min"], "obs_shifted", vec![]),
        node("Mul", &["obs_shifted", "two"], "obs_doubled", vec![]),
        node("Div", &["obs_doubled", "obs_range"], "obs_scaled", vec![]),
        node("Sub", &["obs_scaled", "one"], "obs_unit", vec![]),
        node("Clip", &["obs_unit", "minus_one", "one"], "h0", vec![]),
    ];
    let last = layers.len() - 1;
    for (i, (dims, w, b)) in layers.into_iter().enumerate() {
        let (wn, bn) = (format!("l{i}.weight"), format!("l{i}.bias"));
        init.push(initializer(&wn, &dims, w));
        init.push(initializer(&bn, &dims[..1], b));
        let (x, y) = (format!("h{i}"), format!("l{i}"));
        nodes.push(node("Gemm", &[&x, &wn, &bn], &y, vec![int_attr("transB", 1)]));
        if i < last {
            nodes.push(node("Relu", &[&y], &format!("h{}", i + 1), vec![]));
        } else {
            nodes.push(node("Add", &[&y, "one"], "act_shifted", vec![]));
        }
    }
    nodes.push(node("Mul", &["act_shifted", "half"], "act_unit", vec![]));
    nodes.push(node("Mul", &["act_unit", "act_range"], "act_scaled", vec![]));
    nodes.push(node("Add", &["act_scaled", "act_min"], OUTPUT, vec![]));

    let meta = |key: &str, value: String| StringStringEntryProto { key: key.to_string(), value };
    Ok(ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
        producer_name: "course-check".to_string(),
        producer_version: env!("CARGO_PKG_VERSION").to_string(),
        doc_string: "Behaviour-cloned SO-101 reach policy: raw observation in, raw joint targets out."
            .to_string(),
        metadata_props: io_names().into_iter().map(|(k, v)| meta(k, v)).collect(),
        graph: Some(GraphProto {
            name: "bc_policy".to_string(),
            node: nodes,
            initializer: init,
            input: vec![batch_value(INPUT, OBS_DIM)],
            output: vec![batch_value(OUTPUT, ACT_DIM)],
            ..Default::default()
        }),
        ..Default::default()
    })
}

// ---------------------------------------------------------------------------------------------
// Deploy

/// An ONNX policy made runnable by tract, for any batch size.
pub struct OnnxPolicy {
    plan: Arc<TypedRunnableModel>,
    path: PathBuf,
}

/// Loads an ONNX file that maps [N, 9] raw observations to [N, 6] raw joint targets.
pub fn load(path: &Path) -> Result<OnnxPolicy> {
    let shown = path.display();
    let bytes = std::fs::read(path).with_context(|| format!("cannot read the ONNX policy {shown}"))?;
    let proto = match ModelProto::decode(bytes.as_slice()) {
        Ok(m) if m.ir_version > 0 && m.graph.as_ref().is_some_and(|g| !g.node.is_empty()) => m,
        _ if path.extension().is_some_and(|e| e == "safetensors") => bail!(
            "{shown} is not an ONNX model (a safetensors file); --policy takes the {FILE_NAME} a run writes next to it"
        ),
        _ => bail!("{shown} is not an ONNX model (no protobuf ModelProto with a graph)"),
    };
    check_names(path, &proto)?;
    let graph = proto.graph.clone().unwrap_or_default();
    check_io(path, "input", &graph.input, OBS_DIM)?;
    check_io(path, "output", &graph.output, ACT_DIM)?;
    let model = tract_onnx::onnx()
        .model_for_proto_model(&proto)
        // Typed as written, not optimised: the optimiser folds `x * 0` to 0, and a graph that
        // is NaN under onnxruntime then deployed as a clone reaching every box.
        .and_then(|m| m.into_typed())
        .map_err(|e| anyhow::anyhow!("{shown}: tract cannot run this graph: {e:#}"))?;
    // The declared output could lie; check what the graph really computes.
    let fact: &TypedFact = model.output_fact(0)?;
    let dims = fact.shape.dims();
    if fact.datum_type != f32::datum_type()
        || dims.len() != 2
        || dims[1].to_i64().ok() != Some(ACT_DIM as i64)
    {
        bail!("{shown}: the graph computes {fact:?}, expected float32 [N, {ACT_DIM}]");
    }
    let plan =
        model.into_runnable().map_err(|e| anyhow::anyhow!("{shown}: tract cannot plan this graph: {e:#}"))?;
    Ok(OnnxPolicy { plan, path: path.to_path_buf() })
}

/// The names an exported policy's metadata gives its inputs and outputs, in order.
fn io_names() -> [(&'static str, String); 2] {
    [("observation_names", OBS_NAMES.join(",")), ("action_names", JOINTS.join(","))]
}

/// A policy that names its inputs and outputs (as ours do, in `metadata_props`) must name the
/// environment's, in its order: one exported with box_y before box_x deployed silently, the
/// way `--dataset` refuses columns in another order. A file without the names is taken as is.
fn check_names(path: &Path, proto: &ModelProto) -> Result<()> {
    for (key, want) in io_names() {
        if let Some(p) = proto.metadata_props.iter().find(|p| p.key == key)
            && p.value != want
        {
            bail!(
                "{}: its metadata names {key} {:?}, but this environment's are {want:?}; a policy must read and write them in this order",
                path.display(),
                p.value
            );
        }
    }
    Ok(())
}

/// The graph must have one float32 [batch, width] input (or output) with a dynamic batch.
fn check_io(path: &Path, what: &str, values: &[ValueInfoProto], width: usize) -> Result<()> {
    let shown = path.display();
    let [value] = values else {
        bail!("{shown}: the graph has {} {what}s, expected one float32 [N, {width}]", values.len());
    };
    let tensor = match value.r#type.as_ref().and_then(|t| t.value.as_ref()) {
        Some(type_proto::Value::TensorType(t)) => t,
        _ => bail!("{shown}: {what} '{}' is not a tensor", value.name),
    };
    if tensor.elem_type != DataType::Float as i32 {
        let name = DataType::try_from(tensor.elem_type).map(|d| d.as_str_name()).unwrap_or("unknown");
        bail!("{shown}: {what} '{}' is {name}, expected float32 [N, {width}]", value.name);
    }
    let dims: Vec<String> = tensor
        .shape
        .iter()
        .flat_map(|s| &s.dim)
        .map(|d| match &d.value {
            Some(dimension::Value::DimValue(v)) => v.to_string(),
            Some(dimension::Value::DimParam(p)) => p.clone(),
            None => "?".to_string(),
        })
        .collect();
    let (batch_ok, width_ok) = match tensor.shape.as_ref().map(|s| s.dim.as_slice()) {
        Some([batch, w]) => (
            !matches!(batch.value, Some(dimension::Value::DimValue(_))),
            w.value == Some(dimension::Value::DimValue(width as i64)),
        ),
        _ => (false, false),
    };
    if !(batch_ok && width_ok) {
        bail!(
            "{shown}: {what} '{}' has shape [{}], expected [N, {width}] with a dynamic batch N",
            value.name,
            dims.join(", ")
        );
    }
    Ok(())
}

impl OnnxPolicy {
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl BatchPolicy for OnnxPolicy {
    fn act_batch(&self, obs: &[Obs]) -> Result<Vec<Action>> {
        let flat: Vec<f32> = obs.iter().flatten().copied().collect();
        let input = Tensor::from_shape(&[obs.len(), OBS_DIM], &flat)?;
        let outputs = self
            .plan
            .run(tvec!(input.into_tvalue()))
            .with_context(|| format!("{}: tract failed to run the graph", self.path.display()))?;
        let view = outputs[0].try_as_plain_ram()?;
        let y = view.as_slice::<f32>()?;
        if y.len() != obs.len() * ACT_DIM {
            bail!(
                "{}: {} observations gave {} outputs, expected {}",
                self.path.display(),
                obs.len(),
                y.len(),
                obs.len() * ACT_DIM
            );
        }
        // NaN or inf would reach MuJoCo, which warns, resets the arm and scores the episode a
        // miss; the policy file is what is wrong, so say so once.
        if let Some(k) = y.iter().position(|v| !v.is_finite()) {
            bail!(
                "{}: the graph gave {} for action[{}] '{}' (observation {:?}); a policy must output finite joint targets",
                self.path.display(),
                y[k],
                k % ACT_DIM,
                JOINTS[k % ACT_DIM],
                obs[k / ACT_DIM]
            );
        }
        Ok(y.chunks_exact(ACT_DIM)
            .map(|row| {
                let mut a = [0f64; ACT_DIM];
                for (a, y) in a.iter_mut().zip(row) {
                    *a = *y as f64;
                }
                a
            })
            .collect())
    }
}

/// `course-check run --policy FILE.onnx`: no record, no train; deploy the file on the
/// held-out placements and evaluate it next to the baselines, as a run evaluates its clone.
pub fn deploy_file(model: &Arc<MjModel>, cfg: &RunConfig, path: &Path) -> Result<Evaluations> {
    cfg.validate()?;
    let policy = load(path)?;
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let id = Deployed::onnx_id(&crate::files::sha256_hex(&bytes));
    evaluate_all(model, &Deployed { policy: &policy, id }, cfg, crate::budget::cores(), None, &mut |_, _| {})
}
