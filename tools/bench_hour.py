"""The hour tier of ``make bench``: an hour of capture (../shared/mocap/bandai_hour,
1,049 clips, 106,849 frames, 1,851 key poses in 10 types).

    python tools/bench_hour.py [--json out/bench_hour.json]     (bpy as a module)

``run(report)`` fills ``report["hour"]`` from two subprocesses, so each
peak memory is its own process's:

* ``stages``: in one bpy process, the add-on's BVH import, then the build
  through ``pipeline.build_for_scene`` with a ``core.progress.Progress``
  (stages read, distance, graph, map -- the map is MDS on the 1,851 key
  poses), then the search + synthesis of the 90 ordered type pairs (first
  kept key pose of each type, the default search that avoids unrequested
  types).  Per stage: seconds, the process's RSS at its start and its peak
  during it (sampled every 20 ms), so what a stage adds is visible.
* ``cli_build``: ``keypose build --bvh-dir ... --keyposes ...`` end to end
  (import included), wall seconds and the child's peak RSS (``os.wait4``);
  goals: under 60 s and 3 GB.

The graph's figures (frames kept, key poses reachable, threshold) are
reported as they are; the side by side with Blender's importer runs on the
12-minute set (``bench_blender.bench_import``).
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import pathlib
import subprocess
import sys
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

MOCAP = pathlib.Path(os.environ.get("KEYPOSE_MOCAP", ROOT.parent / "shared" / "mocap"))
HOUR = MOCAP / "bandai_hour"
GOAL_S, GOAL_GB = 60.0, 3.0


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return 0.0


class StagePeaks:
    """Samples this process's RSS every ``interval`` s and keeps the peak of
    the stage ``progress.name`` names at each sample."""

    def __init__(self, progress, interval=0.02):
        self.progress, self.interval = progress, interval
        self.peak: dict = {}
        self.start: dict = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            name, rss = self.progress.name, _rss_mb()
            self.start.setdefault(name, rss)
            self.peak[name] = max(self.peak.get(name, 0.0), rss)
            time.sleep(self.interval)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        return False


def stages_worker(folder: pathlib.Path) -> dict:
    """Import, build and all type pairs in this (bpy) process; returns the figures."""
    import bpy

    from keypose_addon import cli, pipeline, scene_read
    from keypose_addon.bvh_import import import_bvh
    from keypose_addon.core.progress import Progress
    from keypose_addon.core.search import PathError, find_path
    from keypose_addon.core.synthesis import synthesize

    bpy.ops.wm.read_homefile(use_empty=True)
    cli._ensure_registered()
    scene = bpy.context.scene
    progress = Progress()
    out: dict = {"set": folder.name}
    with StagePeaks(progress) as peaks:
        progress.stage("import")
        result = import_bvh(scene, [str(folder)], keyposes=str(folder / "keyposes.json"), importer='KEYPOSE')
        obj = result.armature
        scene.keypose.armature = obj
        scene_read.sync_actions(scene.keypose, obj)
        out["import"] = {"clips": len(result.actions), "markers": len(result.markers)}
        # as the CLI builds after its import: from the keys as written (bvh_import.ImportResult.keyed)
        entry = pipeline.build_for_scene(scene, obj, progress=progress, keyed=result.keyed)
        db, graph = entry.db, entry.graph
        progress.stage("all_pairs")
        first = {}
        for k, kp in enumerate(db.key_poses):
            if graph.key_pose_edge[k] >= 0:
                first.setdefault(kp.type, k)
        pairs = list(itertools.permutations(sorted(db.types), 2))
        unrequested, failed, seconds = [], [], []
        for ta, tb in pairs:
            if ta not in first or tb not in first:
                failed.append(f"{ta} -> {tb}: no key pose of {ta if ta not in first else tb} in the graph")
                continue
            t = time.perf_counter()
            try:
                path = find_path(graph, db, first[ta], first[tb])
                synthesize(db, graph, [path])
            except PathError as exc:
                failed.append(f"{ta} -> {tb}: {str(exc).splitlines()[0]}")
                continue
            seconds.append(time.perf_counter() - t)
            unrequested.append(len(path.unspecified_types))
        progress.end()
    st = graph.stats
    out["graph"] = {k: st.get(k) for k in ("frames", "frames_kept", "nodes", "edges", "transitions", "key_poses",
                                           "key_poses_reachable", "threshold", "window")}
    out["graph"]["key_pose_share"] = st["key_poses_reachable"] / max(1, st["key_poses"])
    out["graph"]["frame_share"] = st["frames_kept"] / max(1, st["frames"])
    out["map"] = {"points": len(entry.maps[None]), "stress": float(entry.maps[None].stress)}
    out["all_pairs"] = {
        "types": len(db.types), "types_in_graph": len(first), "pairs": len(pairs), "answered": len(seconds), "failed": failed,
        "mean_unrequested_types": (sum(unrequested) / len(unrequested)) if unrequested else None,
        "total_s": round(sum(seconds), 3), "median_ms": round(1000 * sorted(seconds)[len(seconds) // 2], 1)
        if seconds else None}
    out["stages"] = {name: {"seconds": round(sec, 3), "rss_start_mb": round(peaks.start.get(name, 0.0)),
                            "peak_rss_mb": round(peaks.peak.get(name, 0.0))}
                     for name, sec in progress.seconds().items()}
    return out


def _child(args, timeout=1800):
    """Run a child process; (exit code, wall seconds, peak RSS MB, stdout, stderr)."""
    t = time.perf_counter()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    timer = threading.Timer(timeout, proc.kill)
    timer.start()
    stdout, stderr = proc.stdout.read(), proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    timer.cancel()
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, time.perf_counter() - t, usage.ru_maxrss / 1024.0, stdout, stderr


def run(report: dict, *, python=None) -> dict:
    """``report["hour"]``: the stages and the CLI build (skipped without the data)."""
    if not HOUR.is_dir():
        report["hour"] = {"skipped": f"real mocap not found at {HOUR}"}
        return report
    python = python or sys.executable
    out: dict = {}
    code, wall, peak, stdout, stderr = _child([python, str(pathlib.Path(__file__).resolve()), "--stages-worker"])
    if code == 0:
        out.update(json.loads(stdout.strip().splitlines()[-1]))
        out["stages_process_peak_rss_mb"] = round(peak)
    else:
        out["stages_error"] = (stderr or stdout).strip().splitlines()[-5:]
    tmp = pathlib.Path(os.environ.get("TMPDIR", "/tmp")) / "keypose_bench_hour_build.json"
    code, wall, peak, stdout, stderr = _child([python, "-m", "keypose_addon.cli", "build", "--bvh-dir", str(HOUR),
                                               "--keyposes", str(HOUR / "keyposes.json"), "--report", str(tmp)])
    cli = {"exit_code": code, "wall_s": round(wall, 2), "peak_rss_gb": round(peak / 1024.0, 3),
           "goal_s": GOAL_S, "goal_gb": GOAL_GB, "meets_goal": code == 0 and wall < GOAL_S and peak / 1024 < GOAL_GB,
           "progress": [line for line in stderr.splitlines() if line.startswith("keypose progress:")]}
    if code == 0 and tmp.exists():
        data = json.loads(tmp.read_text())
        cli["timings_s"] = data.get("timings_s")
        cli["graph"] = {k: v for k, v in data.get("graph", {}).items() if k not in ("lost_key_poses", "types")}
    else:
        cli["error"] = stderr.strip().splitlines()[-3:]
    out["cli_build"] = cli
    report["hour"] = out
    return report


def print_table(hour: dict):
    if hour.get("skipped"):
        print("hour: SKIPPED:", hour["skipped"])
        return
    print("\nAn hour of capture (bandai_hour): stages in one process (RSS at start -> peak during)")
    for name, s in hour.get("stages", {}).items():
        print(f"  {name:<10} {s['seconds']:8.2f} s   {s['rss_start_mb']:6.0f} -> {s['peak_rss_mb']:6.0f} MB")
    g = hour.get("graph")
    if g:
        print(f"  graph: {g['frames_kept']}/{g['frames']} frames kept ({100 * g['frame_share']:.0f}%), key poses "
              f"{g['key_poses_reachable']}/{g['key_poses']} ({100 * g['key_pose_share']:.0f}%), "
              f"threshold {g['threshold']:.4g}")
    p = hour.get("all_pairs")
    if p:
        print(f"  all pairs: {p['answered']}/{p['pairs']} answered, mean unrequested types "
              f"{p['mean_unrequested_types']}, {p['total_s']:.1f} s")
    c = hour.get("cli_build", {})
    if c:
        print(f"  CLI build end to end: {c['wall_s']:.1f} s, peak {c['peak_rss_gb']:.2f} GB "
              f"(goal < {c['goal_s']:g} s, < {c['goal_gb']:g} GB), exit {c['exit_code']}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--stages-worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.stages_worker:
        print(json.dumps(stages_worker(HOUR), default=float))
        return 0
    report = run({})
    print_table(report["hour"])
    if args.json:
        pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.json).write_text(json.dumps(report, indent=1, default=float))
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)      # bpy as a module can hang in its exit handlers
