"""Gap-filling benchmark on the fight set: the motion graph against interpolation.

Leave one clip out at a time; the graph is built from the other clips and
their mirror images (automatic threshold; ``run(mirror=False)``: the clips
alone).  From the left-out clip, windows of 5, 15, 30 and 45
frames start every 10 frames after its first 10; each is filled given the
10 frames before it and the target frame after it:

  graph         core.gapfill.fill_gap(frames=N): the agreed fill (the default;
                the best candidates' mean, kept in the share they agree on)
  played        the same with consensus=1: the single best candidate played
  interpolation slerp of every joint's local rotation, lerp of the local
                translations (the root's travel), between the last context
                frame and the target
  zero velocity the last context frame held

Measures, as in Harvey et al. 2020 (LaFAN1 benchmark):

  L2Q  mean over the filled frames of the L2 norm of the difference of the
       global (world) joint quaternions, all joints stacked (each predicted
       quaternion on the truth's hemisphere);
  L2P  mean over the filled frames of the L2 norm of the difference of the
       global joint positions, all joints stacked, normalised by the data
       set's per-coordinate standard deviation of positions in the
       character's facing frame (windows of 10 + 45 + 1 frames every 10
       frames of every clip, each expressed relative to the floor position
       and facing of its last context frame).

And for the graph fills: the largest joint step of the body (the step from the last
context frame into the fill and from the fill into the target included)
against the source's own largest step (the graph's clips and the left-out
clip itself: the set's only kick moves faster than any other clip), and the
distance of the last frame from the target pose.

``python tools/bench_gapfill.py`` prints the table; ``run()`` returns it for
``tools/bench.py`` (section ``gapfill``, in ``out/bench.json``).
"""
from __future__ import annotations

import os
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

MOCAP = pathlib.Path(os.environ.get("KEYPOSE_MOCAP", ROOT.parent / "shared" / "mocap"))
FIGHT = MOCAP / "bandai_fight"
LENGTHS = (5, 15, 30, 45)
CONTEXT = 10
STRIDE = 10
METHODS = ("interpolation", "zero_velocity", "graph", "played")


def _facing(db, positions_rows, world_rot_root, axis):
    """(n,) yaw of the root's chosen horizontal axis and (n, 2) floor position."""
    a, b = db.floor
    fwd = world_rot_root[..., :, axis]
    return np.arctan2(fwd[..., b], fwd[..., a]), positions_rows[..., db.root, :][..., [a, b]]


def _root_axis(db, world_rot_root):
    """The root orientation's column that lies flattest on the floor (most often)."""
    return int(np.argmin(np.abs(world_rot_root[:, db.up, :]).mean(axis=0)))


def _to_facing(db, pos, yaw, origin):
    """Positions (n, F, J, 3) in the frame of facing ``yaw`` (n,) at floor ``origin`` (n, 2)."""
    a, b = db.floor
    c, s = np.cos(-yaw)[:, None, None], np.sin(-yaw)[:, None, None]
    x = pos[..., a] - origin[:, None, None, 0]
    y = pos[..., b] - origin[:, None, None, 1]
    out = pos.copy()
    out[..., a] = c * x - s * y
    out[..., b] = s * x + c * y
    return out


def _world(db, rotations, translations):
    from keypose_addon.core.database import forward_kinematics
    pos, rot = forward_kinematics(db.skeleton, rotations, translations, return_rotations=True)
    rot = db.skeleton.world_matrix[:3, :3] @ rot
    return pos, rot


def position_std(db, axis):
    """Per-(joint, coordinate) std of positions in the facing frame of each
    window's last context frame, windows of CONTEXT + max(LENGTHS) + 1 frames."""
    span = CONTEXT + max(LENGTHS) + 1
    parts = []
    for c in range(len(db.clips)):
        clip = db.clips[c]
        starts = np.arange(0, clip.n_frames - span + 1, STRIDE)
        if len(starts) == 0:
            continue
        pos, rot = _world(db, clip.rotations, clip.translations)
        ref = starts + CONTEXT - 1
        yaw, origin = _facing(db, pos[ref], rot[ref, db.root], axis)
        win = pos[starts[:, None] + np.arange(span)[None, :]]
        parts.append(_to_facing(db, win, yaw, origin).reshape(-1, pos.shape[1] * 3))
    allp = np.concatenate(parts)
    return np.maximum(allp.std(axis=0), 1e-6)


def _sub_database(db, leave, mirror=True):
    """The other clips, and with ``mirror`` (the add-on's default, Continue and
    Fill > Mirrored Motion) their mirror images: never the left-out clip's."""
    from keypose_addon.core.database import KeyPose, MotionDatabase
    from keypose_addon.core.mirror import with_mirrored_clips
    keep = [c for c in range(len(db.clips)) if c != leave]
    remap = {c: i for i, c in enumerate(keep)}
    kps = [KeyPose(remap[kp.clip], kp.row, kp.type, kp.label) for kp in db.key_poses if kp.clip in remap]
    sub = MotionDatabase(db.skeleton, [db.clips[c] for c in keep], kps, up_axis=db.up_axis, root=db.root,
                         joint_weights=db.joint_weights)
    return with_mirrored_clips(sub) if mirror else sub


def _interpolate(clip, s, n):
    from keypose_addon.core.synthesis import slerp
    a, b = s - 1, s + n
    t = (np.arange(1, n + 1) / (n + 1.0))
    rot = slerp(np.broadcast_to(clip.rotations[a], (n,) + clip.rotations[a].shape),
                np.broadcast_to(clip.rotations[b], (n,) + clip.rotations[b].shape), t[:, None])
    trans = clip.translations[a] + (clip.translations[b] - clip.translations[a]) * t[:, None, None]
    return rot, trans


def _errors(db, std, axis, pred_rot, pred_trans, true_pos, true_quat, yaw, origin):
    """(L2P, L2Q) of one window (means over its frames)."""
    pos, rot = _world(db, pred_rot, pred_trans)
    quat = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat().reshape(rot.shape[:2] + (4,))
    quat = quat * np.where(np.sum(quat * true_quat, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    l2q = float(np.linalg.norm((quat - true_quat).reshape(len(quat), -1), axis=1).mean())
    p = _to_facing(db, pos[None], yaw[None], origin[None])[0].reshape(len(pos), -1)
    t = _to_facing(db, true_pos[None], yaw[None], origin[None])[0].reshape(len(pos), -1)
    l2p = float(np.linalg.norm((p - t) / std, axis=1).mean())
    return l2p, l2q


def run(lengths=LENGTHS, clips=None, progress=None, mirror=True) -> dict:
    """The benchmark; ``clips``: left-out clip indices (default all);
    ``mirror``: the other clips' mirror images join the graph."""
    from keypose_addon.core.bvh import load_motion_set
    from keypose_addon.core.database import ancestors
    from keypose_addon.core.gapfill import PoseFrames, fill_gap
    from keypose_addon.core.graph import build_motion_graph
    from keypose_addon.core.quality import frame_jumps, source_stats
    from keypose_addon.core.search import PathError

    if not FIGHT.is_dir():
        return {"skipped": f"real mocap not found at {FIGHT}"}
    db = load_motion_set(FIGHT, FIGHT / "keyposes.json")
    c0 = db.clips[0]
    _, rot0 = _world(db, c0.rotations, c0.translations)
    axis = _root_axis(db, rot0[:, db.root])
    std = position_std(db, axis)
    acc = {n: {m: {"l2p": [], "l2q": []} for m in METHODS} for n in lengths}
    checks = {n: {"step_ratio": [], "end_error_m": [], "start_jump_m": [], "failed": 0, "seconds": [], "share": []}
              for n in lengths}
    # steps are measured on the body: the joints above the pelvis (a static joint_Root,
    # where the take was shot) are written at rest by every fill
    body = np.ones(db.skeleton.n_joints, dtype=bool)
    body[ancestors(db.skeleton, db.root)] = False
    folds = range(len(db.clips)) if clips is None else clips
    build_s = []
    per_clip = {}
    for leave in folds:
        sub = _sub_database(db, leave, mirror)
        t0 = time.perf_counter()
        graph = build_motion_graph(sub)
        build_s.append(time.perf_counter() - t0)
        clip = db.clips[leave]
        pos, rot = _world(db, clip.rotations, clip.translations)
        # the source of a fill: the graph's clips and the clip being filled (whose
        # own steps can be faster than any other clip's: the only kick)
        src_max = max(source_stats(sub)["source_jump_max_m"], float(frame_jumps(pos[:, body]).max()))
        quat = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat().reshape(rot.shape[:2] + (4,))
        for n in lengths:
            pairs = []          # (interpolation, graph) L2P of this clip's filled windows
            for s in range(CONTEXT, clip.n_frames - n, STRIDE):
                rows = slice(s, s + n)
                yaw, origin = _facing(db, pos[s - 1], rot[s - 1, db.root], axis)
                yaw, origin = np.asarray(yaw), np.asarray(origin)
                truth = (pos[rows], quat[rows], yaw, origin)
                r, t = _interpolate(clip, s, n)
                for name, (pr, pt) in (("interpolation", (r, t)),
                                       ("zero_velocity", (np.repeat(clip.rotations[s - 1:s], n, axis=0),
                                                          np.repeat(clip.translations[s - 1:s], n, axis=0)))):
                    l2p, l2q = _errors(db, std, axis, pr, pt, *truth)
                    acc[n][name]["l2p"].append(l2p)
                    acc[n][name]["l2q"].append(l2q)
                start = PoseFrames(clip.rotations[s - CONTEXT:s], clip.translations[s - CONTEXT:s], "context")
                end = PoseFrames(clip.rotations[s + n:s + n + 1], clip.translations[s + n:s + n + 1], "target")
                try:
                    played = fill_gap(sub, graph, start, end, frames=n, consensus=1)
                    l2p, l2q = _errors(db, std, axis, played.rotations[:n], played.translations[:n], *truth)
                    acc[n]["played"]["l2p"].append(l2p)
                    acc[n]["played"]["l2q"].append(l2q)
                    t1 = time.perf_counter()
                    motion = fill_gap(sub, graph, start, end, frames=n)
                except PathError:
                    checks[n]["failed"] += 1
                    continue
                checks[n]["seconds"].append(time.perf_counter() - t1)
                checks[n]["share"].append(motion.report["graph_share"])
                l2p, l2q = _errors(db, std, axis, motion.rotations[:n], motion.translations[:n], *truth)
                acc[n]["graph"]["l2p"].append(l2p)
                acc[n]["graph"]["l2q"].append(l2q)
                pairs.append((acc[n]["interpolation"]["l2p"][-1], l2p))
                fpos, _ = _world(db, motion.rotations, motion.translations)
                steps = frame_jumps(np.concatenate([pos[s - 1:s], fpos])[:, body])
                checks[n]["step_ratio"].append(float(steps.max() / src_max))
                checks[n]["end_error_m"].append(motion.report["end_error_m"])
                checks[n]["start_jump_m"].append(motion.report["start_jump_m"])
            if pairs:           # a window the graph could not fill counts for neither
                interp, filled = np.mean(pairs, axis=0)
                per_clip.setdefault(clip.name, {})[str(n)] = {
                    "windows": len(pairs), "interpolation_l2p": float(interp), "graph_l2p": float(filled),
                    "gain": 1.0 - float(filled) / float(interp)}
        if progress:
            progress(leave)
    table = []
    for n in lengths:
        row = {"frames": n, "windows": len(acc[n]["interpolation"]["l2p"]),
               "graph_failed": checks[n]["failed"]}
        for m in METHODS:
            row[f"{m}_l2p"] = float(np.mean(acc[n][m]["l2p"])) if acc[n][m]["l2p"] else None
            row[f"{m}_l2q"] = float(np.mean(acc[n][m]["l2q"])) if acc[n][m]["l2q"] else None
        if row["graph_l2p"] is not None:
            row["graph_vs_interpolation_l2p"] = 1.0 - row["graph_l2p"] / row["interpolation_l2p"]
            row["played_vs_interpolation_l2p"] = 1.0 - row["played_l2p"] / row["interpolation_l2p"]
            row["graph_share_mean"] = float(np.mean(checks[n]["share"]))
            row["max_step_over_source_max"] = float(np.max(checks[n]["step_ratio"]))
            row["max_end_error_m"] = float(np.max(checks[n]["end_error_m"]))
            row["max_start_jump_m"] = float(np.max(checks[n]["start_jump_m"]))
            row["fill_median_ms"] = 1000.0 * float(np.median(checks[n]["seconds"]))
        table.append(row)
    return {"table": table, "per_clip": per_clip, "folds": len(list(folds)), "mirror": bool(mirror),
            "context_frames": CONTEXT,
            "stride": STRIDE,
            "graph_build_median_s": float(np.median(build_s)), "source_jump_max_m": source_stats(db)["source_jump_max_m"],
            "acceptance": acceptance(table)}


def acceptance(table) -> dict:
    """The goals: >= 20% lower L2P than interpolation at 30 and 45 frames;
    at every length no step above the source's maximum and the end on the
    target within 1 mm."""
    rows = {r["frames"]: r for r in table}
    gain = {n: rows[n].get("graph_vs_interpolation_l2p") for n in (30, 45) if n in rows}
    return {
        "l2p_gain_30_45_ok": bool(gain) and all(g is not None and g >= 0.2 for g in gain.values()),
        "steps_ok": all(r.get("max_step_over_source_max", np.inf) <= 1.0 for r in table),
        "end_ok": all(r.get("max_end_error_m", np.inf) <= 1e-3 for r in table),
    }


def section(report):
    """``tools/bench.py`` section ``gapfill``: the run, plus the figures its
    targets read, in ``report["gapfill"]``."""
    out = run()
    if "table" in out:
        rows = out["table"]
        out["by_length"] = {str(r["frames"]): {"gain": r.get("graph_vs_interpolation_l2p"),
                                               "graph_l2p": r["graph_l2p"], "interpolation_l2p": r["interpolation_l2p"]}
                            for r in rows}
        out["max_step_over_source_max"] = max(r.get("max_step_over_source_max", float("inf")) for r in rows)
        out["max_end_error_mm"] = 1000.0 * max(r.get("max_end_error_m", float("inf")) for r in rows)
    report["gapfill"] = out


def print_table(result):
    if "skipped" in result:
        print("gapfill: SKIPPED:", result["skipped"])
        return
    print(f"\nGap filling, fight set, leave one clip out ({result['folds']} folds; {result['context_frames']} "
          f"context frames, target frame after; windows every {result['stride']} frames)")
    print(f"{'frames':>6} {'windows':>7} | {'L2P interp':>10} {'zero-vel':>8} {'graph':>7} {'gain':>6} "
          f"{'played':>7} {'gain':>6} | {'L2Q interp':>10} {'zero-vel':>8} {'graph':>7} {'played':>7} | "
          f"{'share':>5} {'step/max':>8} {'end mm':>7} {'ms':>6}")
    for r in result["table"]:
        def f(x, nd=3):
            return "-" if x is None else f"{x:.{nd}f}"
        print(f"{r['frames']:>6} {r['windows']:>7} | {f(r['interpolation_l2p']):>10} {f(r['zero_velocity_l2p']):>8} "
              f"{f(r['graph_l2p']):>7} {f(100 * r.get('graph_vs_interpolation_l2p', float('nan')), 0):>5}% "
              f"{f(r['played_l2p']):>7} {f(100 * r.get('played_vs_interpolation_l2p', float('nan')), 0):>5}% | "
              f"{f(r['interpolation_l2q']):>10} {f(r['zero_velocity_l2q']):>8} {f(r['graph_l2q']):>7} "
              f"{f(r['played_l2q']):>7} | {f(r.get('graph_share_mean'), 2):>5} "
              f"{f(r.get('max_step_over_source_max'), 2):>8} {f(1000 * r.get('max_end_error_m', float('nan')), 4):>7} "
              f"{f(r.get('fill_median_ms'), 0):>6}")
    per_clip = result.get("per_clip", {})
    if per_clip:
        lengths = [str(r["frames"]) for r in result["table"]]
        print("L2P gain over interpolation per left-out clip: " + "  ".join(f"{n:>5}" for n in lengths))
        for name, rows in per_clip.items():
            gains = [f"{100 * rows[n]['gain']:4.0f}%" if n in rows else "    -" for n in lengths]
            print(f"  {name[:44]:44s} " + "  ".join(gains))
    print("acceptance:", result["acceptance"])


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", default=None, help="left-out clip indices, e.g. 0,3 (default all)")
    args = ap.parse_args()
    sel = [int(c) for c in args.clips.split(",")] if args.clips else None
    print_table(run(clips=sel, progress=lambda c: print(f"fold {c} done", flush=True)))
