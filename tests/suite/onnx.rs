//! The exported ONNX file is the tch policy: tract, onnxruntime and a plain torch.nn module
//! (on bc_policy.safetensors) all give its actions, and deploying the file through tract gives
//! the run's success rates.

use crate::common;

use std::path::Path;
use std::sync::Arc;

use course_check::config::{EVAL_SEED_BASE, RunConfig};
use course_check::eval::{BatchPolicy, Evaluation};
use course_check::fetch;
use course_check::onnx;
use course_check::pipeline::{self, RunOutput};
use course_check::policy::{MinMax, Policy};
use course_check::rng::Rng;
use course_check::sim::{ACT_DIM, Action, OBS_DIM, Obs, ReachEnv};
use mujoco_rs::prelude::MjModel;
use prost::Message;

fn max_abs_diff(a: &[Action], b: &[Action]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().flatten().zip(b.iter().flatten()).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// Statistics like a recording's: six joints and box x/y spread out, box z constant (so its
/// range counts as 1.0), actions over the joints' span.
fn synthetic_policy(hidden: usize) -> Policy {
    let mut rng = Rng::new(3);
    let obs: Vec<f32> = (0..200 * OBS_DIM)
        .map(|k| match k % OBS_DIM {
            6 => rng.uniform(0.26, 0.31) as f32,
            7 => rng.uniform(-0.14, 0.14) as f32,
            8 => 0.03,
            _ => rng.uniform(-1.6, 1.6) as f32,
        })
        .collect();
    let act: Vec<f32> = (0..200 * ACT_DIM).map(|_| rng.uniform(-2.0, 2.0) as f32).collect();
    Policy::new(hidden, MinMax::fit(&obs, OBS_DIM), MinMax::fit(&act, ACT_DIM), 11)
}

/// Observations from half a range below min to half a range above max in every feature, so
/// about a third of the entries need the clamp.
fn observations(norm: &MinMax, n: usize) -> Vec<Obs> {
    let mut rng = Rng::new(5);
    (0..n)
        .map(|_| {
            let mut o = [0f32; OBS_DIM];
            for (j, x) in o.iter_mut().enumerate() {
                let (lo, hi) = (norm.min[j] as f64, norm.max[j] as f64);
                let span = (hi - lo).max(0.01);
                *x = rng.uniform(lo - span / 2.0, hi + span / 2.0) as f32;
            }
            o
        })
        .collect()
}

#[test]
fn tract_runs_the_exported_graph_like_tch_including_the_clamp() {
    let policy = synthetic_policy(64);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(onnx::FILE_NAME);
    onnx::export(&policy, &path).unwrap();
    let deployed = onnx::load(&path).unwrap();

    let obs = observations(&policy.obs_norm, 2000);
    let outside = obs
        .iter()
        .flat_map(|o| o.iter().enumerate())
        .filter(|(j, x)| policy.obs_norm.normalise(**x, *j).abs() > 1.0)
        .count();
    assert!(outside > 2000, "only {outside} entries outside the training range");
    let tch = policy.act_batch(&obs);
    let tract = BatchPolicy::act_batch(&deployed, &obs).unwrap();
    let diff = max_abs_diff(&tch, &tract);
    println!("max |tract - tch| over {} observations: {diff:.3e}", obs.len());
    assert!(diff < 1e-5, "tract differs from tch by {diff}");

    // The batch is dynamic: one observation alone gives its row of the big batch.
    let one = BatchPolicy::act_batch(&deployed, &obs[7..8]).unwrap();
    assert!(max_abs_diff(&one, &tract[7..8]) < 1e-6);
    // Far outside the range the clamp holds the input at the edge, in both.
    let mut far = obs[0];
    let mut edge = obs[0];
    far[0] = policy.obs_norm.max[0] + 50.0;
    edge[0] = policy.obs_norm.max[0];
    let got = BatchPolicy::act_batch(&deployed, &[far, edge]).unwrap();
    assert!(max_abs_diff(&got[..1], &got[1..]) < 1e-6, "{got:?}");
    assert!(max_abs_diff(&got, &policy.act_batch(&[far, edge])) < 1e-5);
}

#[test]
fn the_graph_is_opset_17_with_the_normalisation_inside() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.onnx");
    onnx::export(&synthetic_policy(8), &path).unwrap();
    let m = tract_onnx::pb::ModelProto::decode(std::fs::read(&path).unwrap().as_slice()).unwrap();
    assert_eq!(m.opset_import.iter().map(|o| (o.domain.as_str(), o.version)).collect::<Vec<_>>(), [("", 17)]);
    let g = m.graph.unwrap();
    let ops: Vec<&str> = g.node.iter().map(|n| n.op_type.as_str()).collect();
    assert_eq!(
        ops,
        [
            "Sub", "Mul", "Div", "Sub", "Clip", "Gemm", "Relu", "Gemm", "Relu", "Gemm", "Add", "Mul", "Mul",
            "Add"
        ]
    );
    for gemm in g.node.iter().filter(|n| n.op_type == "Gemm") {
        assert!(gemm.attribute.iter().any(|a| a.name == "transB" && a.i == 1), "{gemm:?}");
    }
    assert_eq!((g.input[0].name.as_str(), g.output[0].name.as_str()), (onnx::INPUT, onnx::OUTPUT));
    // Nothing but the file is left in the folder (written through a temp file and a rename).
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, ["p.onnx"]);
}

fn load_error(path: &Path) -> String {
    let err = onnx::load(path).err().expect("load should fail");
    let text = format!("{err:#}");
    assert!(!text.contains('\n'), "not one line: {text}");
    assert!(text.contains(&path.display().to_string()), "does not name the file: {text}");
    text
}

/// Rewrites the exported file's declared input or output shape.
fn with_shape(src: &Path, dest: &Path, output: bool, dims: [Option<i64>; 2]) {
    use tract_onnx::pb::tensor_shape_proto::dimension::Value;
    let mut m = tract_onnx::pb::ModelProto::decode(std::fs::read(src).unwrap().as_slice()).unwrap();
    let g = m.graph.as_mut().unwrap();
    let v = if output { &mut g.output[0] } else { &mut g.input[0] };
    let Some(tract_onnx::pb::type_proto::Value::TensorType(t)) = v.r#type.as_mut().unwrap().value.as_mut()
    else {
        panic!()
    };
    for (d, want) in t.shape.as_mut().unwrap().dim.iter_mut().zip(dims) {
        d.value = Some(want.map(Value::DimValue).unwrap_or(Value::DimParam("batch".into())));
    }
    std::fs::write(dest, m.encode_to_vec()).unwrap();
}

#[test]
fn load_names_the_file_and_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.onnx");
    onnx::export(&synthetic_policy(8), &good).unwrap();

    let missing = dir.path().join("nope.onnx");
    assert!(load_error(&missing).contains("cannot read the ONNX policy"));

    let text = dir.path().join("notes.onnx");
    std::fs::write(&text, "this is a README, not a model\n").unwrap();
    assert!(load_error(&text).contains("is not an ONNX model"));
    let st = dir.path().join("bc_policy.safetensors");
    synthetic_policy(8).save(&st).unwrap();
    let e = load_error(&st);
    assert!(
        e.contains("is not an ONNX model (a safetensors file); --policy takes the bc_policy.onnx"),
        "{e}"
    );

    let narrow = dir.path().join("narrow.onnx");
    with_shape(&good, &narrow, false, [None, Some(8)]);
    let e = load_error(&narrow);
    assert!(e.contains("input 'observation.state' has shape [batch, 8], expected [N, 9]"), "{e}");

    let fixed = dir.path().join("fixed.onnx");
    with_shape(&good, &fixed, false, [Some(1), Some(9)]);
    assert!(load_error(&fixed).contains("has shape [1, 9], expected [N, 9] with a dynamic batch"));

    let five = dir.path().join("five.onnx");
    with_shape(&good, &five, true, [None, Some(5)]);
    assert!(load_error(&five).contains("output 'action' has shape [batch, 5], expected [N, 6]"));

    // Names in another order than the environment's: refused (before, deployed silently); a
    // file without names is taken as is.
    let m = tract_onnx::pb::ModelProto::decode(std::fs::read(&good).unwrap().as_slice()).unwrap();
    let names = |m: &tract_onnx::pb::ModelProto, key: &str| {
        m.metadata_props.iter().find(|p| p.key == key).map(|p| p.value.clone()).unwrap()
    };
    let mut swapped = m.clone();
    let obs = names(&m, "observation_names").replace("box_x,box_y", "box_y,box_x");
    assert_ne!(obs, names(&m, "observation_names"));
    swapped.metadata_props.iter_mut().find(|p| p.key == "observation_names").unwrap().value = obs;
    let swapped_path = dir.path().join("swapped.onnx");
    std::fs::write(&swapped_path, swapped.encode_to_vec()).unwrap();
    let e = load_error(&swapped_path);
    assert!(e.contains("its metadata names observation_names") && e.contains("box_y,box_x"), "{e}");
    let mut nameless = m.clone();
    nameless.metadata_props.clear();
    let nameless_path = dir.path().join("nameless.onnx");
    std::fs::write(&nameless_path, nameless.encode_to_vec()).unwrap();
    onnx::load(&nameless_path).unwrap();

    // The good file still loads: the checks do not reject what export writes.
    onnx::load(&good).unwrap();
}

// ---------------------------------------------------------------------------------------------
// On the real arm

fn small_run(dir: &Path) -> (Arc<MjModel>, RunConfig, RunOutput) {
    let (model, _) = fetch::fetch_and_load(
        Some(&dir.join("cache")),
        Some(common::mirror().to_str().unwrap()),
        fetch::DEFAULT_REF,
    )
    .unwrap();
    let cfg = RunConfig { demos: 16, epochs: 60, eval_episodes: 12, ..RunConfig::default() };
    let out = pipeline::run(&cfg, &model, fetch::DEFAULT_REF, &dir.join("run"), &mut |_| {}).unwrap();
    (model, cfg, out)
}

fn finals(e: &Evaluation) -> Vec<f64> {
    e.episodes.iter().map(|o| o.final_distance).collect()
}

#[test]
fn deploying_the_onnx_file_gives_the_runs_success_rates() {
    let dir = tempfile::tempdir().unwrap();
    let (model, cfg, out) = small_run(dir.path());
    let path = dir.path().join("run").join(onnx::FILE_NAME);
    onnx::export(&out.policy, &path).unwrap();
    let got = onnx::deploy_file(&model, &cfg, &path).unwrap();
    println!(
        "clone {} obs_swap {} (tch) vs clone {} obs_swap {} (onnx via tract)",
        out.clone.rate, out.obs_swap.rate, got.clone.rate, got.obs_swap.rate
    );
    assert_eq!(got.clone.rate, out.clone.rate);
    assert_eq!(got.obs_swap.rate, out.obs_swap.rate);
    assert_eq!(
        (got.noop.rate, got.random.rate, got.expert.rate),
        (out.noop.rate, out.random.rate, out.expert.rate)
    );
    // Not just the counts: episodes end where the tch clone's did. tract and libtorch round
    // differently (about 1e-7 in an action), and an episode's 60 steps through contact can
    // grow that: seen, 23 of 24 episodes within 5e-7 m and one 3.9e-4 m apart. So three in
    // four must agree to 1e-6 m and every one to 1 mm; a wrong graph misses both by far.
    for (a, b) in [(&got.clone, &out.clone), (&got.obs_swap, &out.obs_swap)] {
        let apart: Vec<f64> = finals(a).iter().zip(finals(b)).map(|(x, y)| (x - y).abs()).collect();
        let close = apart.iter().filter(|&&d| d < 1e-6).count();
        assert!(
            4 * close >= 3 * apart.len(),
            "only {close} of {} episodes end within 1e-6 m: {apart:?}",
            apart.len()
        );
        assert!(apart.iter().all(|&d| d < 1e-3), "an episode ends over 1 mm from tch's: {apart:?}");
    }
    // The baselines are the very same rollouts.
    assert_eq!(finals(&got.expert), finals(&out.expert));
    assert_eq!(finals(&got.random), finals(&out.random));
}

/// onnxruntime on the exported file, and plain torch.nn on bc_policy.safetensors, against the
/// tch policy on the 30 held-out first observations (tests/onnx_check.py does the Python side).
#[test]
fn onnxruntime_and_plain_torch_act_like_the_tch_policy() {
    let Some(py) = common::lerobot_python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (model, _, out) = small_run(dir.path());
    let run = dir.path().join("run");
    let onnx_path = run.join(onnx::FILE_NAME);
    onnx::export(&out.policy, &onnx_path).unwrap();
    let obs: Vec<Obs> =
        (0..30).map(|e| ReachEnv::new(model.clone()).unwrap().reset(EVAL_SEED_BASE + e)).collect();
    let tch = out.policy.act_batch(&obs);
    let tract = BatchPolicy::act_batch(&onnx::load(&onnx_path).unwrap(), &obs).unwrap();
    println!("tract max abs diff {:.3e}", max_abs_diff(&tract, &tch));
    assert!(max_abs_diff(&tract, &tch) < 1e-5);
    let case = serde_json::json!({
        "onnx": onnx_path,
        "safetensors": run.join("bc_policy.safetensors"),
        "obs": obs,
        "tch": tch,
    });
    let case_path = dir.path().join("case.json");
    std::fs::write(&case_path, serde_json::to_string(&case).unwrap()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/onnx_check.py");
    let res = std::process::Command::new(py).arg(script).arg(&case_path).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&res.stdout), String::from_utf8_lossy(&res.stderr));
    println!("{text}");
    assert!(res.status.success(), "{text}");
    let diff = |key: &str| -> f64 {
        let line =
            text.lines().find(|l| l.starts_with(key)).unwrap_or_else(|| panic!("no '{key}' in {text}"));
        line.rsplit(' ').next().unwrap().parse().unwrap()
    };
    assert!(diff("onnxruntime max abs diff") < 1e-5, "{text}");
    assert!(diff("torch max abs diff") < 1e-6, "{text}");
}

/// A graph giving NaN drove MuJoCo into 20 lines of "Nan, Inf or huge value in CTRL" on stderr
/// and the episodes were scored as misses, with no word on the file. Now the first non-finite
/// action is one error naming the file and the joint.
#[test]
fn a_graph_that_outputs_nan_is_one_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let policy = synthetic_policy(8);
    tch::no_grad(|| {
        let _ = policy.vs.variables()["l2.bias"].get(2).fill_(f64::NAN);
    });
    let path = dir.path().join("nan.onnx");
    onnx::export(&policy, &path).unwrap();
    let loaded = onnx::load(&path).unwrap();
    let obs = observations(&policy.obs_norm, 3);
    let err = format!("{:#}", loaded.act_batch(&obs).expect_err("NaN actions are refused"));
    assert!(!err.contains('\n'), "{err}");
    assert!(err.contains("nan.onnx: the graph gave NaN for action[2] 'elbow_flex'"), "{err}");
}

/// `run --policy R/bc_policy.onnx --out R` deployed the file, then replaced R with a folder of
/// metrics alone: the policy (and its safetensors and dataset) were gone, and metrics.json named
/// a file that no longer existed. Now it is refused before anything is written.
#[test]
fn a_policy_file_inside_the_run_folder_it_would_replace_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let model = common::model(dir.path());
    let cfg = RunConfig { demos: 2, epochs: 1, eval_episodes: 2, ..RunConfig::default() };
    let run = dir.path().join("run");
    pipeline::run(&cfg, &model, fetch::DEFAULT_REF, &run, &mut |_| {}).unwrap();
    let file = run.join(onnx::FILE_NAME);
    let before = std::fs::read(&file).unwrap();
    let err = pipeline::run_policy_file(&cfg, &model, fetch::DEFAULT_REF, &run, &file, &mut |_| {})
        .expect_err("a policy inside --out is refused");
    assert!(format!("{err:#}").contains("lies inside --out"), "{err:#}");
    assert_eq!(std::fs::read(&file).unwrap(), before);
    assert!(run.join("dataset").is_dir() && run.join("bc_policy.safetensors").is_file());
    // Elsewhere it deploys as before.
    let copy = dir.path().join("kept.onnx");
    std::fs::copy(&file, &copy).unwrap();
    pipeline::run_policy_file(&cfg, &model, fetch::DEFAULT_REF, &run, &copy, &mut |_| {}).unwrap();
}

/// A graph adding `log(box_y) * 0` to its actions is NaN wherever box_y < 0 under
/// onnxruntime (NaN times zero is NaN), but tract's optimiser folded `x * 0` to 0, and the
/// file was deployed as a clone reaching every box. The graph is run as written.
#[test]
fn nan_times_zero_is_nan_as_onnx_says() {
    use tract_onnx::pb::{AttributeProto, NodeProto, TensorProto};
    let dir = tempfile::tempdir().unwrap();
    let policy = synthetic_policy(8);
    let good = dir.path().join("good.onnx");
    onnx::export(&policy, &good).unwrap();
    let mut m = tract_onnx::pb::ModelProto::decode(std::fs::read(&good).unwrap().as_slice()).unwrap();
    let g = m.graph.as_mut().unwrap();
    let (input, output) = (g.input[0].name.clone(), g.output[0].name.clone());
    for n in g.node.iter_mut() {
        for o in n.output.iter_mut().filter(|o| **o == output) {
            *o = "plain".into();
        }
    }
    let ints = |name: &str, v: i64| TensorProto {
        name: name.into(),
        dims: vec![1],
        data_type: 7,
        int64_data: vec![v],
        ..Default::default()
    };
    g.initializer.extend([ints("lo", 7), ints("hi", 8), ints("axis", 1)]);
    g.initializer.push(TensorProto {
        name: "zero".into(),
        dims: vec![1],
        data_type: 1,
        float_data: vec![0.0],
        ..Default::default()
    });
    let node = |op: &str, inputs: &[&str], out: &str| NodeProto {
        op_type: op.into(),
        name: format!("added_{out}"),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![out.into()],
        attribute: Vec::<AttributeProto>::new(),
        ..Default::default()
    };
    g.node.extend([
        node("Slice", &[&input, "lo", "hi", "axis"], "box_y"),
        node("Log", &["box_y"], "log_y"),
        node("Mul", &["log_y", "zero"], "nothing"),
        node("Add", &["plain", "nothing"], &output),
    ]);
    let path = dir.path().join("nan_times_zero.onnx");
    std::fs::write(&path, m.encode_to_vec()).unwrap();
    let loaded = onnx::load(&path).unwrap();
    let mut obs = observations(&policy.obs_norm, 2);
    obs[0][7] = 0.1;
    obs[1][7] = 0.1;
    assert!(loaded.act_batch(&obs).is_ok(), "log of a positive box_y times 0 is 0");
    obs[1][7] = -0.1;
    let err = format!("{:#}", loaded.act_batch(&obs).expect_err("NaN actions are refused"));
    assert!(err.contains("nan_times_zero.onnx: the graph gave NaN for action[0] 'shoulder_pan'"), "{err}");
}
