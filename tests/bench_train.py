#!/usr/bin/env python3
"""The chapter's behaviour-cloning training in eager PyTorch, timed, for `course-check bench`.

    python tests/bench_train.py DATASET_ROOT [--threads N] [--epochs 300]

Reads the LeRobot v3.0 dataset's parquet files (observation.state, action), min-max
normalises them like course-check, and trains the chapter's MLP (9 -> 256 -> 256 -> 6, ReLU)
with Adam (lr 1e-3) on shuffled minibatches of 256, the way a reader writes it: nn.Sequential,
mse_loss, loss.backward(), opt.step(), loss.item() per step. Prints one JSON line with the
seconds the training loop took. This is the training alone, not the whole loop (the venv has
no mujoco to simulate with).
"""

import argparse
import glob
import json
import os
import time

import pyarrow.parquet as pq
import torch
from torch import nn


def minmax(t):
    lo, hi = t.min(0).values, t.max(0).values
    rng = hi - lo
    rng = torch.where(rng < 1e-4, torch.ones_like(rng), rng)
    return 2 * (t - lo) / rng - 1


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--epochs", type=int, default=300)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    files = sorted(glob.glob(os.path.join(a.root, "data", "*", "*.parquet")))
    if not files:
        raise SystemExit(f"bench_train: no parquet files under {a.root}/data")
    tables = [pq.read_table(f, columns=["observation.state", "action"]) for f in files]
    state = torch.tensor([r for t in tables for r in t.column("observation.state").to_pylist()])
    action = torch.tensor([r for t in tables for r in t.column("action").to_pylist()])
    x, y = minmax(state).clamp(-1, 1), minmax(action)
    model = nn.Sequential(nn.Linear(9, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 6))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    n = len(x)
    t0 = time.perf_counter()
    for _ in range(a.epochs):
        perm = torch.randperm(n)
        total = 0.0
        for s in range(0, n, 256):
            idx = perm[s : s + 256]
            loss = nn.functional.mse_loss(model(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item()
    seconds = time.perf_counter() - t0
    with torch.no_grad():
        final = nn.functional.mse_loss(model(x), y).item()
    print(json.dumps({"seconds": seconds, "frames": n, "epochs": a.epochs, "threads": a.threads,
                      "final_loss": final, "torch": torch.__version__}))


if __name__ == "__main__":
    main()
