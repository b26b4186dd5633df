#!/usr/bin/env python3
"""The chapter's whole loop in Python, timed, for `course-check bench` to show side by side.

    python tests/bench_loop.py SO101_DIR [--threads 1] [--seed 0] [--demos 64] [--epochs 300]
                               [--eval-episodes 30] [--steps 60] [--out DIR]

SO101_DIR is the fetched `robotstudio_so101/` folder (it holds scene_box.xml). Written the way a
reader of chapter 5.8 would write it with the chapter's tools: mujoco's Python bindings on the
same model, the scripted expert, a real LeRobotDataset v3.0 through lerobot's own API
(create, add_frame, save_episode, finalize), training read back from that dataset in eager
torch (nn.Sequential, loss.item() per step, the way a reader writes it), then the clone, no-op,
random, obs_swap clone and expert deployed one episode at a time on the held-out placements.
Same semantics as course-check (src/sim.rs, src/expert.rs, src/eval.rs), not the same bits:
the box placements and shuffles come from numpy/torch RNGs, not course-check's SplitMix64.
Prints one JSON line: seconds per stage (startup = interpreter and imports; total = record +
train + eval, the stages course-check's run times) and the success rates.
"""

import time

_started = time.perf_counter()  # imports are part of a reader's wall time; reported apart

import os  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402

# Offline, and the `datasets` cache kept out of ~/.cache: both before lerobot is imported.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
_tmp = tempfile.mkdtemp(prefix="bench_loop_")
os.environ.setdefault("HF_HOME", os.path.join(_tmp, "hf"))

import argparse  # noqa: E402
import importlib.metadata  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import shutil  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from torch import nn  # noqa: E402

JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
HOME = np.array([0.0, -1.57, 1.57, 1.0, 0.0, 0.0])
PHYSICS_STEPS_PER_ACTION = 10
TASK = "Reach the box with the SO-101 gripper."
EVAL_SEED_BASE = 10000
SUCCESS_TOL = 0.08


class ReachEnv:
    """src/sim.rs in Python: 9-float observation, ctrl clipped, 10 physics steps per action."""

    def __init__(self, model):
        self.m, self.d = model, mujoco.MjData(model)
        self.arm = [model.joint(j).qposadr[0] for j in JOINTS]
        box = model.body("box")
        self.box_body = box.id
        self.box_qpos = model.jnt_qposadr[model.body_jntadr[box.id]]
        self.tip_site = model.site("gripperframe").id
        self.lo, self.hi = model.actuator_ctrlrange[:6, 0], model.actuator_ctrlrange[:6, 1]

    def reset(self, seed):
        rng = np.random.default_rng(seed)
        x, y = rng.uniform(0.26, 0.31), rng.uniform(-0.14, 0.14)
        mujoco.mj_resetData(self.m, self.d)
        self.d.qpos[self.arm] = HOME
        self.d.qpos[self.box_qpos : self.box_qpos + 7] = [x, y, 0.03, 1, 0, 0, 0]
        self.d.ctrl[:6] = HOME
        mujoco.mj_forward(self.m, self.d)
        return self.observation()

    def step(self, action):
        self.d.ctrl[:6] = np.clip(action, self.lo, self.hi)
        for _ in range(PHYSICS_STEPS_PER_ACTION):
            mujoco.mj_step(self.m, self.d)
        return self.observation()

    def observation(self):
        return np.concatenate([self.d.qpos[self.arm], self.d.xpos[self.box_body]]).astype(np.float32)

    def distance(self):
        return float(np.linalg.norm(self.d.site_xpos[self.tip_site] - self.d.xpos[self.box_body]))


def expert_target(box_x, box_y):
    """src/expert.rs: only shoulder_pan depends on the box."""
    return np.array([-math.atan2(box_y, box_x) / 0.87, 0.2, 0.3, 0.7, 0.0, 0.3])


def record(env, root, seed, demos, steps):
    feature = {"dtype": "float32", "shape": (9,), "names": JOINTS + ["box_x", "box_y", "box_z"]}
    features = {"observation.state": feature, "action": {"dtype": "float32", "shape": (6,), "names": JOINTS}}
    shutil.rmtree(root, ignore_errors=True)  # a stale dataset from another seed is wrong data
    ds = LeRobotDataset.create(
        "zero2robot/so101_reach", fps=10, features=features, root=root,
        robot_type="so101_follower", use_videos=False,
    )
    for i in range(demos):
        obs = env.reset(seed + i)
        target = expert_target(obs[6], obs[7])
        for _ in range(steps):
            ds.add_frame({"observation.state": obs, "action": target.astype(np.float32), "task": TASK})
            obs = env.step(target)
        ds.save_episode()
    ds.finalize()


def minmax(t):
    lo, hi = t.min(0).values, t.max(0).values
    rng = torch.where(hi - lo < 1e-4, torch.ones_like(hi), hi - lo)
    return lo, rng


def train(root, epochs, seed):
    """Reads the dataset back from disk (never the expert) and fits the MLP."""
    torch.manual_seed(seed)
    rows = LeRobotDataset("zero2robot/so101_reach", root=root).hf_dataset.with_format("torch")[:]
    state, action = rows["observation.state"], rows["action"]
    (olo, orng), (alo, arng) = minmax(state), minmax(action)
    x, y = (2 * (state - olo) / orng - 1).clamp(-1, 1), 2 * (action - alo) / arng - 1
    model = nn.Sequential(nn.Linear(9, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 6))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    n, loss_value = len(x), float("nan")
    for _ in range(epochs):
        perm = torch.randperm(n)
        for s in range(0, n, 256):
            idx = perm[s : s + 256]
            loss = nn.functional.mse_loss(model(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_value = loss.item()

    @torch.no_grad()
    def policy(obs):
        z = (2 * (torch.from_numpy(obs) - olo) / orng - 1).clamp(-1, 1)
        return ((model(z[None])[0] + 1) / 2 * arng + alo).double().numpy()

    return policy, loss_value, n


def success_rate(env, act, episodes, steps):
    """`act(e, obs, target)` -> joint targets; one held-out episode after another."""
    wins = 0
    for e in range(episodes):
        obs = env.reset(EVAL_SEED_BASE + e)
        target = expert_target(obs[6], obs[7])
        for _ in range(steps):
            obs = env.step(act(e, obs, target))
        wins += env.distance() < SUCCESS_TOL
    return wins / max(episodes, 1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("so101_dir")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--demos", type=int, default=64)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--epochs", type=int, default=300)
    ap.add_argument("--eval-episodes", type=int, default=30)
    ap.add_argument("--out", help="where the dataset goes (default: a temporary folder)")
    a = ap.parse_args()
    scene = Path(a.so101_dir) / "scene_box.xml"
    if not scene.is_file():
        sys.exit(f"bench_loop: no scene_box.xml in {a.so101_dir}")
    torch.set_num_threads(a.threads)
    root = Path(a.out) if a.out else Path(_tmp) / "dataset"
    t_total = time.perf_counter()
    secs = {"startup": t_total - _started}

    t = time.perf_counter()
    model = mujoco.MjModel.from_xml_path(str(scene))
    env = ReachEnv(model)
    record(env, root, a.seed, a.demos, a.steps)
    secs["record"] = time.perf_counter() - t

    t = time.perf_counter()
    policy, final_loss, frames = train(root, a.epochs, a.seed)
    secs["train"] = time.perf_counter() - t

    t = time.perf_counter()
    n, steps = a.eval_episodes, a.steps

    def swapped(obs):
        obs = obs.copy()
        obs[[6, 7]] = obs[[7, 6]]
        return obs

    rngs = {}

    def random_target(e, obs, target):
        rng = rngs.setdefault(e, np.random.default_rng(a.seed * 1000 + e))
        return rng.uniform(env.lo, env.hi)

    rates = {
        "clone": success_rate(env, lambda e, o, t: policy(o), n, steps),
        "obs_swap": success_rate(env, lambda e, o, t: policy(swapped(o)), n, steps),
        "noop": success_rate(env, lambda e, o, t: HOME, n, steps),
        "random": success_rate(env, random_target, n, steps),
        "expert": success_rate(env, lambda e, o, t: t, n, steps),
    }
    secs["eval"] = time.perf_counter() - t
    secs["total"] = time.perf_counter() - t_total
    shutil.rmtree(_tmp, ignore_errors=True)
    print(json.dumps({
        "seconds": secs, "rates": rates, "final_loss": final_loss, "frames": frames,
        "threads": a.threads, "torch": torch.__version__, "mujoco": mujoco.__version__,
        "lerobot": importlib.metadata.version("lerobot"),
    }))


if __name__ == "__main__":
    main()
