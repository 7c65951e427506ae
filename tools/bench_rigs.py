"""Reading benchmark of the two reading paths (run inside bpy):

    .venvs/bpy-4.5/bin/python tools/bench_rigs.py [--json out/bench_rigs.json]

The 12-minute locomotion set (../shared/mocap/bandai_locomotion) is imported
onto one armature; its actions are read on the plain F-curve path (an FK
rig: scene_read.read_clips as the build does), then again after one bone
gets a constraint, which sends the same motion through the evaluated path
(scene_evaluate.py: every frame evaluated by Blender's depsgraph).
Goal: the evaluated path under 30 s for the 12 minutes; the plain path as
fast as before the evaluated path existed (its only new work is deciding
that no evaluation is needed and listing the keyed channels).  Then the same
motion is baked (Bake for KeyPose, scene_bake.py) and the baked copy read,
which takes the plain path.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402

GOAL_EVALUATED_S = 30.0


def bench_reading(report: dict) -> dict:
    from keypose_addon import bvh_import, scene_bake, scene_controls, scene_evaluate, scene_read

    loco = pathlib.Path(os.environ.get("KEYPOSE_MOCAP", ROOT.parent / "shared" / "mocap")) / "bandai_locomotion"
    if not loco.is_dir():
        report["reading"] = {"skipped": f"real mocap not found at {loco}"}
        return report
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    result = bvh_import.import_bvh(scene, loco, importer='KEYPOSE')
    obj = result.armature
    actions = scene_read.armature_actions(obj)
    out = {"set": "bandai_locomotion", "clips": len(actions), "blender": bpy.app.version_string}
    t = time.perf_counter()
    skeleton, clips, reasons, _ = scene_read.read_clips(scene, obj, actions)
    out["plain_s"] = round(time.perf_counter() - t, 3)
    out["frames"] = int(sum(c.n_frames for c in clips))
    t = time.perf_counter()
    scene_evaluate.evaluation_reasons(obj, actions)
    scene_controls.keyed_channels(obj, actions, scene_read._PATH)
    out["plain_new_work_s"] = round(time.perf_counter() - t, 3)
    assert not reasons
    head = obj.pose.bones[skeleton.names[5]]
    con = head.constraints.new('COPY_ROTATION')
    con.target, con.subtarget, con.influence = obj, skeleton.names[4], 0.5
    t = time.perf_counter()
    _, eclips, reasons, _ = scene_read.read_clips(scene, obj, actions)
    out["evaluated_s"] = round(time.perf_counter() - t, 3)
    out["evaluated_ms_per_frame"] = round(1000 * out["evaluated_s"] / out["frames"], 3)
    out["reasons"] = reasons
    out["goal_evaluated_s"] = GOAL_EVALUATED_S
    out["meets_goal"] = out["evaluated_s"] < GOAL_EVALUATED_S
    # Bake for KeyPose of the same 12 minutes, then the baked copy read on the plain path
    t = time.perf_counter()
    baked = scene_bake.bake(scene, obj, actions)
    out["bake_s"] = round(time.perf_counter() - t, 3)
    t = time.perf_counter()
    _, _, reasons, _ = scene_read.read_clips(scene, baked.rig, baked.actions)
    out["baked_read_s"] = round(time.perf_counter() - t, 3)
    out["baked_read_plain"] = not reasons
    bpy.ops.wm.read_homefile(use_empty=True)
    report["reading"] = out
    return report


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=pathlib.Path, help="write the figures here")
    args = parser.parse_args(argv)
    report = bench_reading({})
    print(json.dumps(report, indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
