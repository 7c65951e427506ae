"""Motion-quality benchmark on the fight set's 56 ordered type pairs.

``run(report)`` fills ``report["quality"]`` with

* ``transition_cost``: per transition cost (0 = shortest time ... the
  default), the mean transitions, mean frames, share of frames inside blends
  (transitions x window / frames, as the README table) and unrequested types;
* ``modes``: at the default cost, foot locking off / on x cross-fade /
  inertialization: each quality figure of the report (foot skate, toe skate,
  largest joint jump, blended share, share of frames over the source's
  acceleration p99) as the mean over the 56 motions, beside the source
  clips' own figure by the same measure, plus the largest key-pose and
  endpoint deviation (mm) and the median synthesis time.

Run alone: ``python3 tools/bench_quality.py`` (prints the tables; reads
../shared/mocap or $KEYPOSE_MOCAP, skips with a message when absent);
``tools/bench.py`` runs it as its ``quality`` section.
"""
from __future__ import annotations

import itertools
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

MOCAP = pathlib.Path(os.environ.get("KEYPOSE_MOCAP", ROOT.parent / "shared" / "mocap"))
FIGHT = MOCAP / "bandai_fight"
COSTS = (0.0, 3.0, 6.0, 12.0, 20.0, 24.0)
MODES = (("crossfade", False), ("crossfade", True), ("inertialize", False), ("inertialize", True))
FIGURES = ("foot_skate_m_s", "toe_skate_m_s", "max_joint_jump_m", "blended_share", "accel_over_source_p99_share")


def _pairs(db):
    first = {}
    for i, kp in enumerate(db.key_poses):
        first.setdefault(kp.type, i)
    return [(first[a], first[b]) for a, b in itertools.permutations(sorted(first), 2)]


def cost_table(db, g, pairs, costs=COSTS):
    from keypose_addon.core.search import PathError, find_path

    rows = []
    for cost in costs:
        frames, trans, unreq = [], [], []
        for a, b in pairs:
            try:
                res = find_path(g, db, a, b, transition_cost=cost)
            except PathError:
                continue
            frames.append(res.frames)
            trans.append(res.transitions)
            unreq.append(len(res.unspecified_types))
        frames, trans = np.asarray(frames, float), np.asarray(trans, float)
        rows.append({"transition_cost": cost, "answered": int(len(frames)),
                     "mean_transitions": float(trans.mean()), "mean_frames": float(frames.mean()),
                     "frames_in_blends": float(np.mean(trans * g.window / frames)),
                     "unrequested_types": int(np.sum(unreq))})
    return rows


def _key_pose_error(db, motion, pose_ref):
    """Largest joint distance (m) between the output's key-pose frames and
    the same frames synthesized without foot locking."""
    from keypose_addon.core.database import forward_kinematics

    a = forward_kinematics(db.skeleton, motion.rotations, motion.translations)[motion.key_pose_frames]
    return float(np.linalg.norm(a - pose_ref, axis=-1).max())


def mode_table(db, g, pairs):
    from keypose_addon.core.database import forward_kinematics
    from keypose_addon.core.search import find_path
    from keypose_addon.core.synthesis import synthesize

    paths = [find_path(g, db, a, b) for a, b in pairs]
    rows = []
    for blend_mode, lock in MODES:
        figures = {k: [] for k in FIGURES}
        source, times, key_err = {}, [], 0.0
        for res in paths:
            t = time.perf_counter()
            m = synthesize(db, g, [res], blend_mode=blend_mode, foot_lock=lock)
            times.append(time.perf_counter() - t)
            for k in FIGURES:
                value, src = m.report["quality_vs_source"][k]
                figures[k].append(value)
                source[k] = src
            if lock:
                plain = synthesize(db, g, [res], blend_mode=blend_mode, foot_lock=False)
                ref = forward_kinematics(db.skeleton, plain.rotations, plain.translations)[plain.key_pose_frames]
                key_err = max(key_err, _key_pose_error(db, m, ref))
        row = {"blend_mode": blend_mode, "foot_lock": lock, "motions": len(paths),
               "synthesis_median_ms": 1000 * statistics.median(times), "key_pose_moved_max_mm": 1000 * key_err}
        for k in FIGURES:
            row[k] = float(np.mean(figures[k]))
            row["source_" + k] = float(source[k])
        row["max_joint_jump_max_m"] = float(np.max(figures["max_joint_jump_m"]))
        rows.append(row)
    return rows


def run(report):
    out = report.setdefault("quality", {})
    if not FIGHT.is_dir():
        out["skipped"] = f"real mocap not found at {FIGHT}"
        return report
    from keypose_addon.core.bvh import load_motion_set
    from keypose_addon.core.graph import build_motion_graph
    from keypose_addon.core.search import DEFAULT_TRANSITION_COST
    from keypose_addon.core.synthesis import DEFAULT_BLEND_MODE

    db = load_motion_set(FIGHT, FIGHT / "keyposes.json")
    g = build_motion_graph(db)
    pairs = _pairs(db)
    out["default_transition_cost"] = DEFAULT_TRANSITION_COST
    out["default_blend_mode"] = DEFAULT_BLEND_MODE
    out["transition_cost"] = cost_table(db, g, pairs)
    out["modes"] = mode_table(db, g, pairs)
    # the defaults' figures, for bench.py's targets
    out["default"] = next(r for r in out["modes"] if r["blend_mode"] == DEFAULT_BLEND_MODE and r["foot_lock"])
    out["default"]["skate_over_source"] = (out["default"]["foot_skate_m_s"]
                                           / max(out["default"]["source_foot_skate_m_s"], 1e-12))
    out["default_cost"] = next(r for r in out["transition_cost"] if r["transition_cost"] == DEFAULT_TRANSITION_COST)
    out["default_cost"]["frames_over_shortest"] = (out["default_cost"]["mean_frames"]
                                                   / out["transition_cost"][0]["mean_frames"])
    return report


def print_tables(report):
    q = report.get("quality", {})
    if "skipped" in q:
        print(f"quality: skipped ({q['skipped']})")
        return
    if not q:
        return
    print(f"\nFight set, 56 type pairs, avoiding unrequested types: transition cost "
          f"(default {q['default_transition_cost']:g})")
    print(f"{'cost':>5} {'transitions':>11} {'frames':>7} {'in blends':>9} {'unrequested':>11}")
    for r in q["transition_cost"]:
        print(f"{r['transition_cost']:>5g} {r['mean_transitions']:>11.2f} {r['mean_frames']:>7.1f} "
              f"{100 * r['frames_in_blends']:>8.0f}% {r['unrequested_types']:>11d}")
    print(f"\nQuality at the default cost (mean of 56 motions; source = the clips' own figure by the same measure; "
          f"default blend {q['default_blend_mode']})")
    print(f"{'blend':<12} {'lock':<5} {'foot skate':>16} {'toe skate':>16} {'max jump m':>16} "
          f"{'blended':>12} {'acc>p99':>12} {'key mm':>7} {'ms':>6}")
    for r in q["modes"]:
        def pair(k, nd=3, pct=False):
            v, s = r[k], r["source_" + k]
            return f"{100 * v:.1f}%/{100 * s:.1f}%" if pct else f"{v:.{nd}f}/{s:.{nd}f}"
        print(f"{r['blend_mode']:<12} {'on' if r['foot_lock'] else 'off':<5} {pair('foot_skate_m_s'):>16} "
              f"{pair('toe_skate_m_s'):>16} {pair('max_joint_jump_m'):>16} {pair('blended_share', pct=True):>12} "
              f"{pair('accel_over_source_p99_share', pct=True):>12} {r['key_pose_moved_max_mm']:>7.2f} "
              f"{r['synthesis_median_ms']:>6.1f}")


if __name__ == "__main__":
    rep = run({})
    print_tables(rep)
    if len(sys.argv) > 1:
        pathlib.Path(sys.argv[1]).write_text(json.dumps(rep, indent=1))
