"""Opens the exported policy in the tools learners use, and compares with the tch policy.

Usage: onnx_check.py CASE.json, where the case (written by tests/onnx.rs) holds the paths of
bc_policy.onnx and bc_policy.safetensors, raw observations "obs" [N, 9] and the tch policy's
raw joint targets "tch" [N, 6]. Prints one max-abs-diff line per tool; exits 1 past tolerance.
"""

import json
import sys
from collections import OrderedDict

import numpy as np
import onnxruntime as ort
import torch
from safetensors.torch import load_file
from torch import nn

case = json.load(open(sys.argv[1]))
obs = np.asarray(case["obs"], dtype=np.float32)
want = np.asarray(case["tch"], dtype=np.float64)

# onnxruntime: the graph takes raw observations and returns raw joint targets.
session = ort.InferenceSession(case["onnx"], providers=["CPUExecutionProvider"])
(inp,), (out,) = session.get_inputs(), session.get_outputs()
assert inp.shape[1:] == [9] and out.shape[1:] == [6], (inp.shape, out.shape)
assert isinstance(inp.shape[0], str), f"batch dim is not dynamic: {inp.shape}"
got_ort = session.run(None, {inp.name: obs})[0]
ort_diff = float(np.abs(got_ort.astype(np.float64) - want).max())
print(f"onnxruntime {ort.__version__} input {inp.name} {inp.shape} -> {out.name} {out.shape}")
print(f"onnxruntime max abs diff {ort_diff:.3e}")

# Plain torch.nn on the safetensors checkpoint: the README's lines, verbatim.
obs = torch.from_numpy(obs)
sd = load_file(case["safetensors"]); h = sd["l0.weight"].shape[0]
net = nn.Sequential(OrderedDict(l0=nn.Linear(9, h), r0=nn.ReLU(), l1=nn.Linear(h, h), r1=nn.ReLU(), l2=nn.Linear(h, 6)))
net.load_state_dict({k: v for k, v in sd.items() if not k.startswith("norm.")})
r = lambda lo, hi: torch.where(hi - lo < 1e-4, torch.ones_like(lo), hi - lo)
x = (2 * (obs - sd["norm.obs_min"]) / r(sd["norm.obs_min"], sd["norm.obs_max"]) - 1).clamp(-1, 1)
act = (net(x) + 1) * 0.5 * r(sd["norm.act_min"], sd["norm.act_max"]) + sd["norm.act_min"]
got_torch = act.detach().double().numpy()
torch_diff = float(np.abs(got_torch - want).max())
print(f"torch {torch.__version__}, hidden {h}")
print(f"torch max abs diff {torch_diff:.3e}")

ok = ort_diff < 1e-5 and torch_diff < 1e-6
print("match" if ok else "MISMATCH")
sys.exit(0 if ok else 1)
