#!/usr/bin/env python3
"""Check a LeRobotDataset v3.0 directory with the real lerobot (0.4.4) loader.

    python lerobot_check.py DATASET_ROOT

Loads the dataset with `lerobot.datasets.lerobot_dataset.LeRobotDataset` and checks what a
training run relies on: len(ds) == total_frames, ds[i]["task"] is the task string,
delta_timestamps padding at episode boundaries, episodes=[1] selects exactly episode 1, a
DataLoader batch has the right shapes, rows are in index order, and meta/stats.json (and the
per-episode stats/* columns) equal what lerobot's own compute_episode_stats + aggregate_stats
produce from the rows. Exits 1 with a one-line "lerobot_check FAILED: ..." message on the
first failure, prints one "lerobot_check OK: ..." line on success.

Runs offline: if HF_HUB_OFFLINE is not set it is set to 1, and if HF_HOME is not set it is
pointed at a temporary directory (removed at exit) so the `datasets` cache does not touch
~/.cache. Both must happen before lerobot is imported; the script says so on stderr.
"""

import os
import shutil
import sys
import tempfile

_notes = []
if "HF_HUB_OFFLINE" not in os.environ:
    os.environ["HF_HUB_OFFLINE"] = "1"
    _notes.append("HF_HUB_OFFLINE=1")
_tmp_home = None
if "HF_HOME" not in os.environ:
    _tmp_home = tempfile.mkdtemp(prefix="lerobot_check_hf_")
    os.environ["HF_HOME"] = _tmp_home
    _notes.append(f"HF_HOME={_tmp_home} (temporary)")
if _notes:
    print("lerobot_check: set " + ", ".join(_notes) + " before importing lerobot", file=sys.stderr)

import json  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
import torch  # noqa: E402
from lerobot.datasets.compute_stats import aggregate_stats, compute_episode_stats  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

STAT_KEYS = ["min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"]
RTOL = 1e-5
ATOL = 1e-12  # for values that are ~0 (e.g. quantiles of a constant column)
REPO_ID = "course-check/local"  # only a label when root is given


class CheckFailed(Exception):
    pass


def check(cond, msg):
    if not cond:
        raise CheckFailed(msg)


def sorted_parquet(d: Path):
    # The loader's order: sorted(Path.glob("*/*.parquet")).
    return sorted(d.glob("*/*.parquet"))


def read_rows(root: Path):
    """All data rows as numpy arrays, read with pyarrow (independently of lerobot)."""
    files = sorted_parquet(root / "data")
    check(files, f"{root / 'data'}: no data files")
    tables = [pq.read_table(f) for f in files]
    out = {}
    for name in tables[0].column_names:
        cols = [t.column(name).to_pylist() for t in tables]
        out[name] = [v for c in cols for v in c]
    return out


def read_episodes_meta(root: Path):
    files = sorted_parquet(root / "meta" / "episodes")
    check(files, f"{root / 'meta/episodes'}: no episodes files")
    rows = []
    for f in files:
        rows.extend(pq.read_table(f).to_pylist())
    return rows


def close(ours, theirs, what):
    a = np.asarray(ours, dtype=np.float64)
    b = np.asarray(theirs, dtype=np.float64)
    check(a.shape == b.shape, f"{what}: shape {a.shape} vs lerobot's {b.shape}")
    check(np.all(np.isfinite(a)), f"{what}: non-finite values {a.tolist()}")
    if not np.allclose(a, b, rtol=RTOL, atol=ATOL):
        i = int(np.argmax(np.abs(a - b) - RTOL * np.abs(b)))
        raise CheckFailed(f"{what}: {float(a.flat[i])!r} vs lerobot's {float(b.flat[i])!r}")
    denom = np.maximum(np.abs(b), 1e-12)
    return float(np.max(np.abs(a - b) / denom)) if a.size else 0.0


def run(root: Path) -> str:
    info_path = root / "meta" / "info.json"
    check(info_path.is_file(), f"{info_path}: missing")
    info = json.loads(info_path.read_text())
    fps = info["fps"]
    total_frames = info["total_frames"]
    total_episodes = info["total_episodes"]

    ds = LeRobotDataset(REPO_ID, root=root)
    check(len(ds) == total_frames, f"len(ds) = {len(ds)}, info.json total_frames = {total_frames}")
    check(ds.num_episodes == total_episodes, f"num_episodes {ds.num_episodes} != {total_episodes}")
    check(ds.meta.stats is not None, "meta.stats is None (no meta/stats.json)")

    episodes = read_episodes_meta(root)
    check(len(episodes) == total_episodes, f"meta/episodes has {len(episodes)} rows, info says {total_episodes}")
    rows = read_rows(root)
    n_rows = len(rows["index"])
    check(n_rows == total_frames, f"data files hold {n_rows} rows, total_frames = {total_frames}")
    hf_index = ds.hf_dataset["index"]
    hf_index = [int(x) for x in hf_index]
    check(hf_index == list(range(total_frames)), "rows as loaded are not in index order 0..total_frames-1")

    # ds[0]["task"] is the string, not the task_index (needs the pandas metadata).
    item0 = ds[0]
    task0 = item0["task"]
    check(isinstance(task0, str), f'ds[0]["task"] is {task0!r} ({type(task0).__name__}), not a string')
    ep0 = episodes[0]
    check(task0 in list(ep0["tasks"]), f'ds[0]["task"] = {task0!r} is not among episode 0 tasks {ep0["tasks"]}')
    last = ds[total_frames - 1]
    check(isinstance(last["task"], str), 'ds[-1]["task"] is not a string')
    check(int(last["index"]) == total_frames - 1, f'ds[{total_frames - 1}]["index"] = {int(last["index"])}')

    # delta_timestamps: future actions pad at the end of episode 0, past states at the start of episode 1.
    deltas = {"action": [0.0, 1 / fps, 2 / fps]}
    if total_episodes > 1:
        deltas["observation.state"] = [-1 / fps, 0.0]
    dsd = LeRobotDataset(REPO_ID, root=root, delta_timestamps=deltas)
    end0 = int(ep0["dataset_to_index"]) - 1
    it = dsd[end0]
    pad = it["action_is_pad"].tolist()
    expect = [False, True, True]
    check(pad == expect, f"action_is_pad at the last frame of episode 0 is {pad}, expected {expect}")
    check(tuple(it["action"].shape) == (3, info["features"]["action"]["shape"][0]), f"delta action shape {tuple(it['action'].shape)}")
    check(torch.equal(it["action"][0], ds[end0]["action"]), "delta action[0] differs from ds[i]['action']")
    if total_episodes > 1:
        start1 = int(episodes[1]["dataset_from_index"])
        it1 = dsd[start1]
        pad1 = it1["observation.state_is_pad"].tolist()
        check(pad1 == [True, False], f"observation.state_is_pad at the first frame of episode 1 is {pad1}, expected [True, False]")
        if episodes[1]["length"] > 1:
            it2 = dsd[start1 + 1]
            check(it2["observation.state_is_pad"].tolist() == [False, False], "state padding inside episode 1")
            check(torch.equal(it2["observation.state"][0], ds[start1]["observation.state"]), "delta state[-1] is not the previous frame")

    # episodes=[1] selects exactly episode 1's frames.
    sel_msg = "episodes=[1] skipped (1 episode)"
    if total_episodes > 1:
        e1 = episodes[1]
        ds1 = LeRobotDataset(REPO_ID, root=root, episodes=[1])
        check(len(ds1) == e1["length"], f"episodes=[1]: len {len(ds1)}, episode 1 has {e1['length']} frames")
        idx1 = [int(x) for x in ds1.hf_dataset["index"]]
        check(idx1 == list(range(e1["dataset_from_index"], e1["dataset_to_index"])), "episodes=[1]: wrong rows")
        check(set(int(x) for x in ds1.hf_dataset["episode_index"]) == {1}, "episodes=[1]: other episodes present")
        for k in (0, len(ds1) - 1):
            a, b = ds1[k], ds[e1["dataset_from_index"] + k]
            check(torch.equal(a["observation.state"], b["observation.state"]), f"episodes=[1]: frame {k} state differs")
        sel_msg = f"episodes=[1] -> {len(ds1)} frames"

    # A DataLoader batch.
    bs = min(8, total_frames)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=bs, shuffle=False, num_workers=0)))
    sd = info["features"]["observation.state"]["shape"][0]
    ad = info["features"]["action"]["shape"][0]
    check(tuple(batch["observation.state"].shape) == (bs, sd), f"batch state shape {tuple(batch['observation.state'].shape)}")
    check(tuple(batch["action"].shape) == (bs, ad), f"batch action shape {tuple(batch['action'].shape)}")
    check(batch["observation.state"].dtype == torch.float32, f"batch state dtype {batch['observation.state'].dtype}")
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        check(tuple(batch[k].shape) == (bs,), f"batch {k} shape {tuple(batch[k].shape)}")
    check(batch["index"].tolist() == list(range(bs)), f"batch index {batch['index'].tolist()}")
    check(len(batch["task"]) == bs and all(isinstance(t, str) for t in batch["task"]), "batch task is not a list of strings")

    # Stats: lerobot's own functions on the per-episode buffers rebuilt from the rows.
    features = ds.meta.features
    ep_stats = []
    worst = 0.0
    for e, ep in enumerate(episodes):
        lo, hi = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        frame_index = np.asarray(rows["frame_index"][lo:hi], dtype=np.int64)
        buf = {
            "observation.state": np.asarray(rows["observation.state"][lo:hi], dtype=np.float32),
            "action": np.asarray(rows["action"][lo:hi], dtype=np.float32),
            # lerobot's buffer holds the float64 frame_index / fps, not the stored float32.
            "timestamp": frame_index / fps,
            "frame_index": frame_index,
            "episode_index": np.asarray(rows["episode_index"][lo:hi], dtype=np.int64),
            "index": np.asarray(rows["index"][lo:hi], dtype=np.int64),
            "task_index": np.asarray(rows["task_index"][lo:hi], dtype=np.int64),
        }
        s = compute_episode_stats(buf, features)
        ep_stats.append(s)
        for feat, fs in s.items():
            for k in STAT_KEYS:
                col = f"stats/{feat}/{k}"
                check(col in ep, f"meta/episodes lacks column {col}")
                worst = max(worst, close(ep[col], fs[k], f"episode {e} {col}"))
    agg = aggregate_stats(ep_stats)

    def no_nan(c):
        raise CheckFailed(f"meta/stats.json contains {c}")

    stats_json = json.loads((root / "meta" / "stats.json").read_text(), parse_constant=no_nan)
    check(set(stats_json) == set(agg), f"stats.json features {sorted(stats_json)} vs lerobot's {sorted(agg)}")
    for feat, fs in agg.items():
        check(list(stats_json[feat]) == STAT_KEYS, f"stats.json {feat} keys {list(stats_json[feat])}")
        for k in STAT_KEYS:
            worst = max(worst, close(stats_json[feat][k], fs[k], f"stats.json {feat}/{k}"))
            check(np.allclose(np.asarray(ds.meta.stats[feat][k], dtype=np.float64), np.asarray(fs[k], dtype=np.float64), rtol=RTOL, atol=ATOL), f"meta.stats {feat}/{k}")

    return (
        f"lerobot_check OK: {root}: {total_frames} frames, {total_episodes} episodes, "
        f"{len(ds.meta.tasks)} tasks, fps {fps}; ds[0].task={task0!r}; delta padding OK; {sel_msg}; "
        f"DataLoader batch {bs} OK; stats match lerobot (max rel diff {worst:.1e})"
    )


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        print("usage: python lerobot_check.py DATASET_ROOT", file=sys.stderr)
        return 2
    root = Path(sys.argv[1]).resolve()
    try:
        print(run(root))
        return 0
    except CheckFailed as e:
        print(f"lerobot_check FAILED: {root}: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # the loader itself refused the dataset
        import traceback

        traceback.print_exc()
        msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
        print(f"lerobot_check FAILED: {root}: lerobot raised {type(e).__name__}: {msg}", file=sys.stderr)
        return 1
    finally:
        if _tmp_home is not None:
            shutil.rmtree(_tmp_home, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
