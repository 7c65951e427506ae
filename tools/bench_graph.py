"""Benchmark of the windowed distance + motion graph (core/windowed.py, core/graph.py).

``run(report)`` fills ``report["graph"]`` (seconds are medians of 3) on the
12-minute locomotion set (145 clips, 21,791 frames):

* ``build_s``: ``build_motion_graph(db)`` end to end (distance grid, minima,
  automatic threshold, pruning, alignments), with ``distance_s`` and
  ``graph_s`` (everything after the grid) from ``graph.stats``;
* ``gemm_s``: the bare matrix products of the same shapes, issued in the
  same blocks on the same threads, and ``ratio = build_s / gemm_s``;
* ``cpu_s``: process CPU time of one build (the machine may be shared:
  wall time then says little, CPU time still does);
* ``peak_rss_mb`` (ru_maxrss, whole process, includes loading the BVH files)
  and ``rss_before_mb`` (after loading, before building);
* ``scaling``: build time on the first 1, 2, 4, 8, 12 minutes of clips and
  the fitted exponent of time ~ frames^p (the grid is quadratic).

Goals (asserted by the later ``tools/bench.py``): build <= 15 s,
ratio <= 1.5, peak RSS < 1.5 GB.  Run alone: ``python3 tools/bench_graph.py``
(reads ../shared/mocap, or $KEYPOSE_MOCAP; skips with a message when absent).
"""
from __future__ import annotations

import json
import os
import pathlib
import resource
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from keypose_addon.core import graph as graph_module  # noqa: E402
from keypose_addon.core import minima  # noqa: E402
from keypose_addon.core.bvh import load_motion_set  # noqa: E402
from keypose_addon.core.database import MotionDatabase  # noqa: E402
from keypose_addon.core.windowed import WindowedDistance, Workspace  # noqa: E402

MOCAP = pathlib.Path(os.environ.get("KEYPOSE_MOCAP", ROOT.parent / "shared" / "mocap"))
GOALS = {"build_s": 15.0, "ratio": 1.5, "peak_rss_mb": 1536.0}
MINUTES = (1, 2, 4, 8, 12)


def _rss_mb() -> float:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _median(fn, reps=3):
    times, result = [], None
    for _ in range(reps):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), result


def _subset(db, frames):
    """The first clips of ``db`` holding at least ``frames`` frames."""
    lengths = np.cumsum([c.n_frames for c in db.clips])
    n = int(np.searchsorted(lengths, frames) + 1)
    return MotionDatabase(db.skeleton, db.clips[:n], (), up_axis=db.up_axis, root=db.root,
                          joint_weights=db.joint_weights)


def gemm_engine(db, window=6, stride=None):
    """The windowed-distance engine ``build_motion_graph`` uses (same factors)."""
    stride = max(1, window // 2) if stride is None else stride
    radius = max(1, int(round(max(1, min(window // 2, window - 1)) / stride)))
    eng = WindowedDistance([db.positions(c) for c in range(len(db.clips))],
                           db.joint_weights, window, up=db.up, stride=stride,
                           separation=radius)
    return eng, radius


_ENGINES: dict = {}


def _build_default(name):
    """The build's default for one of its options (``GraphOptions``)."""
    return getattr(graph_module.GraphOptions(), name)


def bare_gemms(db_or_engine, radius=None, *, window=6, stride=None, block=None, col_tile=None, workers=None):
    """The matrix products ``build_motion_graph`` issues (same factors, same
    tile shapes, same upper-triangle blocks, same threads and BLAS setting),
    and nothing else.  Pass an engine from ``gemm_engine`` (and its radius),
    or a database with ``window``/``stride``: its engine is built on the
    first call and reused, so repeated timings measure the products only."""
    from concurrent.futures import ThreadPoolExecutor
    import threading

    block = _build_default("block") if block is None else block          # the tiles the build uses
    col_tile = _build_default("col_tile") if col_tile is None else col_tile
    if isinstance(db_or_engine, WindowedDistance):
        eng = db_or_engine
        if radius is None:
            raise ValueError("bare_gemms(engine, radius): the radius in lattice windows is needed")
    else:
        key = (id(db_or_engine), window, stride)
        if key not in _ENGINES:
            _ENGINES.clear()
            _ENGINES[key] = gemm_engine(db_or_engine, window=window, stride=stride)
        eng, radius = _ENGINES[key]

    n = eng.n_windows
    workers = max(1, min(os.cpu_count() or 1, 4) if workers is None else workers)
    local = threading.local()

    def job(r0):
        if not hasattr(local, "work"):
            local.work = Workspace()
        work = local.work
        r1 = min(n, r0 + block)
        lo, hi = max(0, r0 - radius), min(n, r1 + radius)
        for c0 in range(r0, n, col_tile):         # the upper-triangle tiles with their halo
            c1 = min(n, c0 + col_tile)
            a0, a1 = max(lo, c0 - radius), min(n, c1 + radius)
            if eng.stride > 1:
                eng._stacked_products(lo, hi, a0, a1, work, work.get("out", (hi - lo, a1 - a0), eng.dtype))
                continue
            eng._frame_products(lo, hi, a0, a1, work)
            corr = work.get("corr", (hi - lo, a1 - a0), eng.dtype)
            eng._centroid_product(lo, hi, a0, a1, eng._dr, corr)
            eng._centroid_product(lo, hi, a0, a1, eng._dri, corr)
        return 0

    with minima.blas_single_thread() if workers > 1 else minima.nullcontext():
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(job, range(0, n, block)))


def run(report: dict) -> dict:
    out = report.setdefault("graph", {})
    folder = MOCAP / "bandai_locomotion"
    if not folder.is_dir():
        out["skipped"] = f"real mocap not found at {folder}"
        return report
    db = load_motion_set(folder, None)
    for c in range(len(db.clips)):
        db.positions(c)
    out["frames"] = db.n_frames
    out["clips"] = len(db.clips)
    out["rss_before_mb"] = round(_rss_mb(), 1)
    cpu, wall = [], []
    for _ in range(3):
        c0, t0 = time.process_time(), time.perf_counter()
        graph = graph_module.build_motion_graph(db)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    out["build_s"] = round(statistics.median(wall), 3)
    out["cpu_s"] = round(statistics.median(cpu), 3)
    out["distance_s"] = round(graph.stats["seconds_distance"], 3)
    out["graph_s"] = round(graph.stats["seconds_graph"] + graph.stats["seconds_prepare"], 3)
    eng, radius = gemm_engine(db, window=graph.window, stride=graph.stats["stride"])
    gemm_s, _ = _median(lambda: bare_gemms(eng, radius))
    del eng
    out["gemm_s"] = round(gemm_s, 3)
    out["ratio"] = round(out["build_s"] / gemm_s, 2)
    out["distance_ratio"] = round(out["distance_s"] / gemm_s, 2)
    out["peak_rss_mb"] = round(_peak_mb(), 1)
    out["graph"] = {key: graph.stats[key] for key in ("nodes", "edges", "transitions", "threshold", "stride",
                                                       "frames_kept", "local_minima", "candidates", "capped")}
    out["load_average"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    rows = []
    for minutes in MINUTES:
        sub = _subset(db, minutes * 60 * 30)
        if sub.n_frames >= 0.99 * db.n_frames:      # "12 minutes" is the whole set: measured above
            rows.append({"minutes": minutes, "frames": db.n_frames, "seconds": out["build_s"]})
            continue
        secs, _ = _median(lambda: graph_module.build_motion_graph(sub), reps=3)
        rows.append({"minutes": minutes, "frames": sub.n_frames, "seconds": round(secs, 3)})
    frames = np.array([r["frames"] for r in rows], dtype=float)
    secs = np.array([r["seconds"] for r in rows], dtype=float)
    big = frames >= 4 * 60 * 30           # fit where the quadratic grid dominates fixed costs
    out["scaling"] = rows
    out["growth_exponent"] = round(float(np.polyfit(np.log(frames[big]), np.log(secs[big]), 1)[0]), 2)
    out["goals"] = GOALS
    return report


def main():
    report = run({})
    g = report["graph"]
    if "skipped" in g:
        print("skipped:", g["skipped"])
        return
    print(f"frames {g['frames']} ({g['clips']} clips): build {g['build_s']:.2f} s "
          f"(distance {g['distance_s']:.2f} s, rest {g['graph_s']:.2f} s), bare GEMMs {g['gemm_s']:.2f} s, "
          f"ratio {g['ratio']:.2f} (distance only {g['distance_ratio']:.2f}), one build {g['cpu_s']:.1f} s CPU, "
          f"peak RSS {g['peak_rss_mb']:.0f} MB (after loading {g['rss_before_mb']:.0f} MB), "
          f"load average {g['load_average']}")
    for r in g["scaling"]:
        print(f"  {r['minutes']:>2} min  {r['frames']:>6} frames  {r['seconds']:.3f} s")
    print(f"  growth exponent (>= 4 min) {g['growth_exponent']}")
    print(json.dumps(report, indent=1, default=float))


if __name__ == "__main__":
    main()
