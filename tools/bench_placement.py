"""Placement benchmark on the fight set: queries with an end target.

For 50 random requests (two key poses of different types, the first of
each type; a target within 3 m of the start key pose, any facing; seed 0)
the motion is planned and played with ``core.placement_search.placed_motion``
(the generator's path) and measured:

  search ms       the path search with the target: the query of a hover (median, largest)
  preview ms      what the viewport draws on a hover: search + synthesis without foot
                  locking + the route (median, 90th percentile, largest)
  query ms        what Generate computes: search + synthesis with foot locking
                  (median, 90th percentile, largest)
  reached         share of targets the report does not flag unreachable
  correction      mean correction applied (cm, degrees) and the largest per frame
  foot skate      mean over the 50 of the placed motions against the same
                  requests without a target (both with foot locking)
  unrequested     motions passing key-pose types nobody asked for

``python tools/bench_placement.py`` prints the table; ``section()`` fills
``report["placement"]`` for ``tools/bench.py``.
"""
from __future__ import annotations

import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
FIGHT = ROOT.parent / "shared" / "mocap" / "bandai_fight"
REQUESTS = 50


def requests(db, n=REQUESTS, seed=0):
    """(start, end, Target) requests: first key pose of two types, a target
    within 3 m of the start, any facing."""
    from keypose_addon.core import placement as pl

    rng = np.random.default_rng(seed)
    firsts = sorted({kp.type: i for i, kp in reversed(list(enumerate(db.key_poses)))}.values())
    out = []
    for _ in range(n):
        a, b = (int(k) for k in rng.choice(firsts, 2, replace=False))
        origin = pl.key_pose_floor_pose(db, a)[1:]
        radius, angle = rng.uniform(0.0, 3.0), rng.uniform(-np.pi, np.pi)
        where = origin + radius * np.array([np.cos(angle), np.sin(angle)])
        out.append((a, b, pl.Target.make(where, rng.uniform(-180.0, 180.0))))
    return out


def run():
    from keypose_addon.core import placement as pl
    from keypose_addon.core.bvh import load_motion_set
    from keypose_addon.core.graph import build_motion_graph
    from keypose_addon.core.placement_search import placed_motion

    if not FIGHT.is_dir():
        return {"skipped": f"real mocap not found at {FIGHT}"}
    db = load_motion_set(FIGHT, FIGHT / "keyposes.json")
    g = build_motion_graph(db)
    placed_motion(db, g, [0, 1], pl.Placement())       # warm-up: per-graph indexes
    ms, search_ms, preview_ms, skate, skate_plain, dist, turn, step, yaw = [], [], [], [], [], [], [], [], []
    reached = unrequested = 0
    for a, b, target in requests(db):
        t, parts = time.perf_counter(), {}
        _, m = placed_motion(db, g, [a, b], pl.Placement(targets=[target]), timings=parts)
        ms.append(1000.0 * (time.perf_counter() - t))
        search_ms.append(1000.0 * parts["search"])
        t = time.perf_counter()
        _, quick = placed_motion(db, g, [a, b], pl.Placement(targets=[target]), foot_lock=False)
        pl.route(db, quick)
        preview_ms.append(1000.0 * (time.perf_counter() - t))
        _, plain = placed_motion(db, g, [a, b], pl.Placement())
        rep = m.report["placement"]
        reached += not rep["unreachable"]
        unrequested += bool(m.report["unspecified_types"])
        skate.append(m.report["foot_skate_m_s"])
        skate_plain.append(plain.report["foot_skate_m_s"])
        c = rep["correction"]
        dist.append(c["distance_cm"])
        turn.append(abs(c["turn_deg"]))
        step.append(c["largest_step_cm"])
        yaw.append(c["largest_turn_deg"])
    return {
        "requests": REQUESTS, "search_median_ms": float(np.median(search_ms)),
        "search_max_ms": float(np.max(search_ms)), "preview_median_ms": float(np.median(preview_ms)),
        "preview_p90_ms": float(np.percentile(preview_ms, 90)), "preview_max_ms": float(np.max(preview_ms)),
        "query_median_ms": float(np.median(ms)), "query_p90_ms": float(np.percentile(ms, 90)),
        "query_max_ms": float(np.max(ms)), "reached": reached / REQUESTS,
        "mean_correction_cm": float(np.mean(dist)), "mean_correction_deg": float(np.mean(turn)),
        "largest_step_cm": float(np.max(step)), "largest_turn_deg": float(np.max(yaw)),
        "bound_cm": 100 * pl.MAX_STEP_M, "bound_deg": pl.MAX_TURN_DEG,
        "foot_skate_m_s": float(np.mean(skate)), "foot_skate_untargeted_m_s": float(np.mean(skate_plain)),
        "skate_over_untargeted": float(np.mean(skate) / np.mean(skate_plain)),
        "motions_with_unrequested_types": unrequested,
    }


def section(report):
    report["placement"] = run()


def print_table(r):
    if "skipped" in r:
        print("placement: SKIPPED:", r["skipped"])
        return
    print(f"\nPlacement, fight set, {r['requests']} random targets within 3 m, any facing")
    print(f"  search with a target: median {r['search_median_ms']:.1f} ms, largest {r['search_max_ms']:.1f} ms")
    print(f"  preview on a hover: median {r['preview_median_ms']:.1f} ms, p90 {r['preview_p90_ms']:.1f} ms, "
          f"largest {r['preview_max_ms']:.1f} ms (search + synthesis without foot locking + route)")
    print(f"  generate with a target: median {r['query_median_ms']:.1f} ms, p90 {r['query_p90_ms']:.1f} ms, "
          f"largest {r['query_max_ms']:.1f} ms (search + synthesis with foot locking)")
    print(f"  reached within the warp's bound ({r['bound_cm']:g} cm, {r['bound_deg']:g} deg a frame): "
          f"{100 * r['reached']:.0f}%; mean correction {r['mean_correction_cm']:.1f} cm, "
          f"{r['mean_correction_deg']:.1f} deg; largest per frame {r['largest_step_cm']:.2f} cm, "
          f"{r['largest_turn_deg']:.2f} deg")
    print(f"  foot skate {r['foot_skate_m_s']:.3f} m/s against {r['foot_skate_untargeted_m_s']:.3f} untargeted "
          f"(x{r['skate_over_untargeted']:.2f}); motions with unrequested types: "
          f"{r['motions_with_unrequested_types']}")


if __name__ == "__main__":
    print_table(run())
