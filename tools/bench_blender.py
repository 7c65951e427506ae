"""Blender-side benchmarks (run inside bpy: bpy venv python or `blender -b --python`).

    python tools/bench_blender.py [--json out/bench_blender.json] [--insert-frames N]

``bench_write(report)``: writing a 60 s (1800 frames at 30 fps) result on a
22-bone rig, bulk ``foreach_set`` (scene_write.write_action) against the
``keyframe_insert`` way (pose the bones, insert a key per channel per frame).
Goal: bulk under 0.3 s.

``bench_all_pairs(report)``: the CLI's ``generate --all-pairs`` on the real
fight set (../shared/mocap/bandai_fight), in-process.  Goal: under 60 s.

``bench_import(report)``: the 12-minute locomotion set through the add-on's
BVH import and through Blender's importer in the same run (goal: 10x), and
the hour set through the add-on's.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402

from tests.builders import make_armature, random_motion  # noqa: E402

BONES = ("joint_Root Hips Spine Chest Neck Head Shoulder_L UpperArm_L LowerArm_L Hand_L Shoulder_R UpperArm_R "
         "LowerArm_R Hand_R UpperLeg_L LowerLeg_L Foot_L Toes_L UpperLeg_R LowerLeg_R Foot_R Toes_R").split()
PARENT = {"Hips": "joint_Root", "Spine": "Hips", "Chest": "Spine", "Neck": "Chest", "Head": "Neck",
          "Shoulder_L": "Chest", "UpperArm_L": "Shoulder_L", "LowerArm_L": "UpperArm_L", "Hand_L": "LowerArm_L",
          "Shoulder_R": "Chest", "UpperArm_R": "Shoulder_R", "LowerArm_R": "UpperArm_R", "Hand_R": "LowerArm_R",
          "UpperLeg_L": "Hips", "LowerLeg_L": "UpperLeg_L", "Foot_L": "LowerLeg_L", "Toes_L": "Foot_L",
          "UpperLeg_R": "Hips", "LowerLeg_R": "UpperLeg_R", "Foot_R": "LowerLeg_R", "Toes_R": "Foot_R"}


def _rig(name="BenchRig"):
    obj = make_armature(name, [(bone, PARENT.get(bone), (0.05 * i, 0.0, 1.0), (0.05 * i, 0.0, 1.1))
                               for i, bone in enumerate(BONES)])
    for pb in obj.pose.bones:
        pb.rotation_mode = 'QUATERNION'
    return obj


def _motion(n_frames, n_joints, seed=0):
    return random_motion(n_frames, n_joints, seed, rotation_step=0.05, translation_step=0.005)


def bench_write(report: dict, *, frames: int = 1800, insert_frames: int | None = None) -> dict:
    """Fills ``report["write"]`` with seconds for the bulk write and for the
    keyframe_insert way (measured on ``insert_frames`` frames, default all,
    and scaled to ``frames``)."""
    from keypose_addon import scene_write

    bpy.ops.wm.read_homefile(use_empty=True)
    obj = _rig()
    rot, trans = _motion(frames, len(BONES))
    runs = []
    for _ in range(3):
        t = time.perf_counter()
        action, _slot = scene_write.write_action(obj, rot, trans, BONES, name="bulk", start_frame=1)
        runs.append(time.perf_counter() - t)
        bpy.data.actions.remove(action)
    bulk = statistics.median(runs)   # median of 3, like every other figure

    n_ins = frames if insert_frames is None else min(int(insert_frames), frames)
    obj.animation_data_create()
    pose = obj.pose.bones
    t = time.perf_counter()
    for f in range(n_ins):
        for j, bone in enumerate(BONES):
            pb = pose[bone]
            x, y, z, w = rot[f, j]
            pb.rotation_quaternion = (w, x, y, z)
            pb.location = trans[f, j]
            pb.keyframe_insert("location", frame=f + 1, group=bone)
            pb.keyframe_insert("rotation_quaternion", frame=f + 1, group=bone)
    insert = (time.perf_counter() - t) * frames / max(n_ins, 1)
    report["write"] = {
        "frames": frames, "bones": len(BONES), "fcurves": len(BONES) * 7,
        "keys": frames * len(BONES) * 7, "bulk_s": round(bulk, 4),
        "keyframe_insert_s": round(insert, 3), "keyframe_insert_frames_measured": n_ins,
        "speedup": round(insert / bulk, 1), "goal_bulk_s": 0.3, "bulk_meets_goal": bulk < 0.3,
        "blender": bpy.app.version_string,
    }
    return report


def _import_once(folder, importer, keyposes=None):
    from keypose_addon import bvh_import

    bpy.ops.wm.read_homefile(use_empty=True)
    t = time.perf_counter()
    result = bvh_import.import_bvh(bpy.context.scene, folder, keyposes=keyposes, importer=importer)
    seconds = time.perf_counter() - t
    frames = int(bpy.context.scene.frame_end - bpy.context.scene.frame_start + 1)
    return seconds, len(result.actions), frames, len(result.markers)


def bench_import(report: dict, *, reps: int = 3, hour: bool = True) -> dict:
    """``report["import"]``: the 12-minute locomotion set through the add-on's
    own BVH import (median of ``reps``) and through Blender's importer (once:
    about half a minute) in the same run; the hour set through ours."""
    mocap = ROOT.parent / "shared" / "mocap"
    loco = mocap / "bandai_locomotion"
    if not loco.is_dir():
        report["import"] = {"skipped": f"real mocap not found at {loco}"}
        return report
    ours = [_import_once(loco, 'KEYPOSE') for _ in range(reps)]
    blender = _import_once(loco, 'BLENDER')
    fast = statistics.median(r[0] for r in ours)
    out = {"set": "bandai_locomotion", "clips": ours[0][1], "frames": ours[0][2],
           "keypose_s": round(fast, 3), "blender_importer_s": round(blender[0], 3),
           "speedup": round(blender[0] / fast, 1), "goal_speedup": 10.0,
           "meets_goal": blender[0] / fast >= 10.0, "blender": bpy.app.version_string}
    hour_dir = mocap / "bandai_hour"
    if hour and hour_dir.is_dir():
        seconds, clips, frames, markers = _import_once(hour_dir, 'KEYPOSE', hour_dir / "keyposes.json")
        out["hour"] = {"clips": clips, "frames": frames, "markers": markers, "keypose_s": round(seconds, 2)}
    bpy.ops.wm.read_homefile(use_empty=True)
    report["import"] = out
    return report


def bench_all_pairs(report: dict) -> dict:
    """``generate --all-pairs`` on the real fight set, timed in-process."""
    fight = ROOT.parent / "shared" / "mocap" / "bandai_fight"
    if not fight.is_dir():
        report["all_pairs"] = {"skipped": f"real mocap not found at {fight}"}
        return report
    from keypose_addon import cli
    out = pathlib.Path(os.environ.get("TMPDIR", "/tmp")) / "keypose_bench_all_pairs.json"
    t = time.perf_counter()
    code = cli.main(["generate", "--bvh-dir", str(fight), "--keyposes", str(fight / "keyposes.json"),
                     "--all-pairs", "--report", str(out), "--quiet"])
    wall = time.perf_counter() - t
    data = json.loads(out.read_text()) if out.exists() else {}
    report["all_pairs"] = {"exit_code": code, "wall_s": round(wall, 2), "motions": len(data.get("motions", [])),
                           "timings_s": data.get("timings_s"), "goal_s": 60.0, "meets_goal": wall < 60.0,
                           "blender": bpy.app.version_string}
    return report


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--insert-frames", type=int, default=None,
                    help="frames measured for keyframe_insert (scaled to 1800; default all)")
    ap.add_argument("--only", choices=("write", "all_pairs", "import"), default=None)
    args = ap.parse_args(argv)
    report: dict = {}
    if args.only in (None, "write"):
        bench_write(report, insert_frames=args.insert_frames)
    if args.only in (None, "all_pairs"):
        bench_all_pairs(report)
    if args.only in (None, "import"):
        bench_import(report)
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.json).write_text(text)
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
