"""Benchmarks of the latent map (core/latent.py, core/pictures/).

``run(report)`` fills ``report["map"]`` with medians in seconds; the later
``tools/bench.py`` asserts the goals:

    build 114 key poses < 0.5 s, build 2,000 key poses < 5 s,
    nearest-point pick < 1 ms, render a 512 px map < 20 ms.

Run alone: ``python3 tools/bench_map.py`` (reads ../shared/mocap, or
$KEYPOSE_MOCAP; skips with a message when absent).
"""
from __future__ import annotations

import json
import os
import pathlib
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from keypose_addon.core import latent, pictures  # noqa: E402
from keypose_addon.core.database import KeyPose, MotionDatabase  # noqa: E402

MOCAP = pathlib.Path(os.environ.get("KEYPOSE_MOCAP", ROOT.parent / "shared" / "mocap"))
GOALS = {"build_114_s": 0.5, "build_2000_s": 5.0, "nearest_s": 1e-3, "render_512_s": 0.020}


def _median_time(fn, reps):
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _with_key_poses(db, n):
    """The same clips with ``n`` key poses spread evenly over all frames,
    typed by clip, for the scale test."""
    offsets = db.clip_offsets
    frames = np.linspace(0, db.n_frames - 1, n).astype(int)
    clip = np.searchsorted(offsets, frames, side="right") - 1
    kps = [KeyPose(int(c), int(f - offsets[c]), db.clips[c].name.split("_")[1] if "_" in db.clips[c].name
                   else db.clips[c].name) for c, f in zip(clip, frames)]
    return MotionDatabase(db.skeleton, db.clips, kps, up_axis=db.up_axis, root=db.root,
                          joint_weights=db.joint_weights)


def run(report: dict) -> dict:
    out = report.setdefault("map", {})
    folder = MOCAP / "bandai_fight"
    if not folder.is_dir():
        out["skipped"] = f"real mocap not found at {folder}"
        return report
    from keypose_addon.core.bvh import load_motion_set

    db = load_motion_set(folder, folder / "keyposes.json")
    latent.build_latent_map(db)                      # warm-up: imports, caches
    out["build_114_s"] = _median_time(lambda: latent.build_latent_map(db), 7)
    m = latent.build_latent_map(db)
    out["stress_114"] = m.stress
    out["smacof_iter_114"] = m.n_iter

    big = _with_key_poses(db, 2000)
    big.key_pose_positions()
    out["build_2000_s"] = _median_time(lambda: latent.build_latent_map(big), 3)
    mb = latent.build_latent_map(big)
    out["stress_2000"] = mb.stress
    out["smacof_iter_2000"] = mb.n_iter

    rng = np.random.default_rng(0)
    q = rng.uniform(0, 1, size=(2000, 2))
    t = time.perf_counter()
    for u, v in q:
        mb.nearest(u, v)
    out["nearest_s"] = (time.perf_counter() - t) / len(q)      # per pick, 2,000-point map

    pictures.render_map(m, db, size=512)
    out["render_512_s"] = _median_time(
        lambda: pictures.render_map(m, db, size=512, start=0, end=40, sequence=[5, 9], hover=12), 15)
    out["render_1024_s"] = _median_time(lambda: pictures.render_map(m, db, size=1024), 5)
    out["render_512_2000pts_s"] = _median_time(lambda: pictures.render_map(mb, big, size=512), 3)
    out["goals"] = GOALS
    out["ok"] = all(out[k] < v for k, v in GOALS.items())
    return report


if __name__ == "__main__":
    print(json.dumps(run({}), indent=2))
