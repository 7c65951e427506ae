"""KeyPose benchmarks: ``make bench`` (``.venvs/bpy-4.5/bin/python tools/bench.py``).

Writes ``out/bench.json`` and prints a table with PASS/FAIL per target (a
missed target does not fail the command).  Every figure is the median of
several repetitions; each baseline is timed in the same run.

Sections (``--only a,b``; ``--quick`` for a fast smoke run):

  graph      motion-graph build on 1/2/4/8/12 minutes of bandai_locomotion, one
             subprocess per size (peak memory = that process's ru_maxrss);
             distance / graph seconds, the bare matrix products of the same
             tiles timed alone (BLAS floor), growth exponents
  reference  the same windowed distance by the per-pair reference loop
             (core.windowed.windowed_distance_reference): speed-up, agreement
  query      bandai_fight: search + synthesis for the 56 ordered type pairs
             (core), and "graph cached -> action written" through the
             keypose.generate operator in bpy
  write      60 s, 22 bones: bulk writer vs keyframe_insert (tools/bench_blender.py)
  map        MDS 114 / 2,000 key poses, picking, 512 px raster (tools/bench_map.py)
  quality    bandai_fight, 56 type pairs: transition cost table, foot locking off/on x
             cross-fade/inertialization, each figure beside the source's own (tools/bench_quality.py)
  read       fight set: BVH folder import once, then scene_read.read_scene
  import     12 min of bandai_locomotion through the add-on's BVH import and
             through Blender's importer in the same run; the hour set through ours
  suggest    suggested key poses: leave one clip out and 3 labelled per type on the
             fight set, suggesting for 12 min of locomotion (tools/bench_suggest.py)
  gapfill    fight set, leave one clip out: gaps of 5/15/30/45 frames filled by
             the graph of the other clips and their mirror images vs interpolation
             and zero velocity, L2P / L2Q, overall and per left-out clip
             (tools/bench_gapfill.py)
  rigs       12 min of bandai_locomotion read on the plain F-curve path and, after one bone
             gets a constraint, on the evaluated path (Blender's depsgraph; tools/bench_rigs.py)
  hour       an hour of capture (bandai_hour): import, read, distance, graph, map
             (MDS on 1,851 key poses), the 90 type pairs, each with seconds and
             peak memory; CLI `build` end to end (tools/bench_hour.py)

Real data comes from ../shared/mocap (or $KEYPOSE_MOCAP); sections that need
it are skipped with a message when it is absent.  BLAS environment variables
(OPENBLAS_CORETYPE, ...) are left as they are and recorded in the JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import resource
import statistics
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
if str(ROOT / "tools") not in sys.path:
    sys.path.insert(0, str(ROOT / "tools"))

import numpy as np  # noqa: E402

MOCAP = pathlib.Path(os.environ.get("KEYPOSE_MOCAP", ROOT.parent / "shared" / "mocap"))
FIGHT = MOCAP / "bandai_fight"
LOCOMOTION = MOCAP / "bandai_locomotion"
SECTIONS = ("graph", "reference", "query", "write", "map", "read", "import", "suggest", "quality", "gapfill", "hour",
            "placement", "rigs")
SIZES_MIN = (1, 2, 4, 8, 12)
FPS = 30

# target name -> (description, figure path in the report, comparison, limit)
TARGETS = [
    ("build_12min_s", "12 min build (total)", ("graph", "largest", "total_s"), "<=", 15.0),
    ("build_vs_gemm", "12 min build / bare GEMMs", ("graph", "largest", "total_over_gemm"), "<=", 1.5),
    ("distance_vs_gemm", "12 min distance stage / bare GEMMs", ("graph", "largest", "distance_over_gemm"), "<=", 1.5),
    ("build_peak_rss", "12 min peak RSS (GB, whole process)", ("graph", "largest", "peak_rss_gb"), "<", 1.5),
    ("growth_distance", "growth exponent, distance stage", ("graph", "exponent_distance"), "<=", 2.2),
    ("growth_total", "growth exponent, whole build", ("graph", "exponent_total"), "<=", 2.2),
    ("query_median", "query median (search+synthesis, ms)", ("query", "core", "median_ms"), "<", 50.0),
    ("unrequested_mean", "unrequested types per motion (avoid)",
     ("query", "core", "unrequested", "avoid_unspecified", "mean_unspecified_types"), "<=", 0.1),
    ("unrequested_zero", "motions without unrequested types (avoid)",
     ("query", "core", "unrequested", "avoid_unspecified", "fraction_without_unspecified"), ">=", 0.9),
    ("import_speedup", "12 min BVH import, KeyPose vs Blender's importer (x)", ("import", "speedup"), ">=", 10.0),
    ("write_bulk", "action write 60 s, 22 bones (s)", ("write", "bulk_s"), "<", 0.3),
    ("write_speedup", "bulk vs keyframe_insert (x)", ("write", "speedup"), ">=", 50.0),
    ("pick", "nearest-point pick (ms)", ("map", "nearest_ms"), "<", 1.0),
    ("raster", "512 px map raster (ms)", ("map", "render_512_ms"), "<", 20.0),
    ("mds_114", "MDS 114 key poses (s)", ("map", "build_114_s"), "<", 0.5),
    ("mds_2000", "MDS 2,000 key poses (s)", ("map", "build_2000_s"), "<", 5.0),
    ("suggest_recall", "suggest, leave one out: worst clip recall", ("suggest", "leave_one_out", "overall",
                                                                     "min_recall"), ">=", 0.8),
    ("suggest_precision", "suggest, leave one out: worst precision", ("suggest", "leave_one_out", "overall",
                                                                      "min_precision"), ">=", 0.6),
    ("suggest_type", "suggest, leave one out: worst type accuracy", ("suggest", "leave_one_out", "overall",
                                                                     "min_type_accuracy"), ">=", 0.8),
    ("suggest_few_recall", "suggest, 3 labelled per type: recall", ("suggest", "few_labels", "recall"), ">=", 0.7),
    ("suggest_few_type", "suggest, 3 labelled per type: type accuracy", ("suggest", "few_labels",
                                                                         "type_accuracy"), ">=", 0.75),
    ("suggest_12min", "suggest for 12 min of locomotion (s)", ("suggest", "locomotion", "seconds"), "<", 10.0),
    ("foot_skate", "foot skate, 56 fight pairs, defaults (m/s)", ("quality", "default", "foot_skate_m_s"),
     "<=", 0.1625),
    ("foot_skate_vs_source", "foot skate, defaults / the source's own", ("quality", "default", "skate_over_source"),
     "<=", 1.0),
    ("blended_frames", "frames inside blends at the default cost", ("quality", "default_cost", "frames_in_blends"),
     "<=", 0.35),
    ("frames_over_shortest", "mean frames at the default cost / shortest", ("quality", "default_cost",
                                                                            "frames_over_shortest"), "<=", 1.10),
    ("gapfill_gain_30", "gap fill L2P gain vs interpolation, 30 f", ("gapfill", "by_length", "30", "gain"), ">=", 0.2),
    ("gapfill_gain_45", "gap fill L2P gain vs interpolation, 45 f", ("gapfill", "by_length", "45", "gain"), ">=", 0.2),
    ("gapfill_steps", "gap fill largest step / source max", ("gapfill", "max_step_over_source_max"), "<=", 1.0),
    ("gapfill_end", "gap fill end error (mm)", ("gapfill", "max_end_error_mm"), "<=", 1.0),
    ("hour_cli_build_s", "hour: CLI build end to end (s)", ("hour", "cli_build", "wall_s"), "<", 60.0),
    ("hour_cli_peak_gb", "hour: CLI build peak RSS (GB)", ("hour", "cli_build", "peak_rss_gb"), "<", 3.0),
    ("hour_key_poses", "hour: key poses kept by the graph", ("hour", "graph", "key_pose_share"), ">=", 0.95),
    ("hour_frames", "hour: frames kept by the graph", ("hour", "graph", "frame_share"), ">=", 0.5),
    ("hour_pairs", "hour: type pairs answered (of 90)", ("hour", "all_pairs", "answered"), ">=", 90),
    ("hour_unrequested", "hour: unrequested types, answered pairs", ("hour", "all_pairs", "mean_unrequested_types"),
     "<=", 0.1),
    ("hour_map_s", "hour: MDS map of 1,851 key poses (s)", ("hour", "stages", "map", "seconds"), "<", 5.0),
    ("rigs_evaluated_s", "12 min read on the evaluated path (s)", ("rigs", "evaluated_s"), "<", 30.0),
    ("placement_query", "search with an end target, largest (ms)", ("placement", "search_max_ms"), "<", 100.0),
    ("placement_preview", "preview on a hover with an end target, p90 (ms)", ("placement", "preview_p90_ms"), "<", 100.0),
    ("placement_skate", "foot skate placed / untargeted", ("placement", "skate_over_untargeted"), "<=", 1.2),
    ("placement_unrequested", "placed motions with unrequested types", ("placement",
                                                                       "motions_with_unrequested_types"), "<=", 0),
]


def median_time(fn, reps):
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times


def _rss_now_mb():
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # KiB on Linux


def environment() -> dict:
    info = {"python": sys.version.split()[0], "platform": platform.platform(), "cpu_count": os.cpu_count(),
            "numpy": np.__version__}
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    for mod in ("scipy", "sklearn", "bpy"):
        try:
            m = __import__(mod)
            info[mod] = m.app.version_string if mod == "bpy" else m.__version__
        except Exception as exc:  # noqa: BLE001 - recorded, not fatal
            info[mod] = f"unavailable ({type(exc).__name__})"
    try:
        from threadpoolctl import threadpool_info
        info["threadpools"] = [{k: p.get(k) for k in ("internal_api", "prefix", "version", "num_threads",
                                                      "architecture", "threading_layer", "filepath")}
                               for p in threadpool_info()]
    except ImportError:
        info["threadpools"] = "threadpoolctl not installed"
    keys = ("OPENBLAS", "OMP_", "MKL", "BLIS", "GOTO", "VECLIB", "NUMEXPR", "KEYPOSE", "BLENDER")
    info["env"] = {k: v for k, v in sorted(os.environ.items()) if k.startswith(keys)}
    info["loadavg_start"] = os.getloadavg()
    return info


# ---------------------------------------------------------------------------
# 1. graph build scaling (one subprocess per size)
# ---------------------------------------------------------------------------
def _load_locomotion(frames=None):
    """bandai_locomotion, or (``frames``) the same subset as
    bench_graph._subset -- the first clips (sorted by name) holding at least
    ``frames`` frames -- reading only those files, so a small size's peak
    memory is not that of loading the whole set."""
    from keypose_addon.core.bvh import load_bvh_folder
    from keypose_addon.core.database import MotionDatabase

    files = sorted(f for f in os.listdir(LOCOMOTION) if f.lower().endswith(".bvh"))
    if frames is not None:
        counts = []
        for f in files:
            with open(LOCOMOTION / f, encoding="utf-8", errors="replace") as fh:
                counts.append(next(int(ln.split(":")[1]) for ln in fh if ln.strip().startswith("Frames:")))
        files = files[:int(np.searchsorted(np.cumsum(counts), frames) + 1)]
    skeleton, clips = load_bvh_folder([LOCOMOTION / f for f in files], scale=0.01)
    return MotionDatabase(skeleton, clips, (), up_axis="Z")


def graph_worker(minutes, reps, budget):
    """Runs in its own process (so ru_maxrss is this size's peak): prints one
    JSON line.  Subset and BLAS floor come from tools/bench_graph.py (the
    first clips holding ``minutes`` of motion; ``bare_gemms``: the products
    build_motion_graph issues, same factors, tiles and threads, nothing else)."""
    import bench_graph
    from keypose_addon.core import graph as graph_mod
    from keypose_addon.core import timebase

    rss_start = _rss_now_mb()
    t = time.perf_counter()
    db = _load_locomotion(minutes * 60 * FPS)
    for c in range(len(db.clips)):
        db.positions(c)
    load_s = time.perf_counter() - t
    rss_before = _rss_now_mb()
    runs, spent, graph = [], 0.0, None
    gemm_runs = []
    k = stride = None
    options = timebase.graph_options(timebase.database_fps(db))    # the settings in seconds, at the set's rate
    for rep in range(reps):
        c0, t = time.process_time(), time.perf_counter()
        graph = graph_mod.build_motion_graph(db, options)
        wall = time.perf_counter() - t
        s = graph.stats
        if k is None:
            k, stride = int(graph.window), graph.stats.get("stride")
            bench_graph.bare_gemms(db, window=k, stride=stride)          # engine built once, untimed
        # the baseline right after each build: on a shared machine the two
        # drift together, so their ratio is taken pair by pair
        t_gemm, _ = median_time(lambda: bench_graph.bare_gemms(db, window=k, stride=stride), 1)
        gemm_runs.append(t_gemm)
        runs.append({"total_s": wall, "cpu_s": time.process_time() - c0,
                     "distance_s": float(s.get("seconds_distance", np.nan)),
                     "graph_s": float(s.get("seconds_graph", np.nan)) + float(s.get("seconds_prepare", 0.0)),
                     "blend_check_s": float(s.get("seconds_blend_check", 0.0)), "gemm_s": t_gemm})
        spent += wall + t_gemm
        if rep + 1 < reps and spent + wall > budget:
            break
    peak = _peak_rss_mb()
    med = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
    gemm_s = med.pop("gemm_s")

    def pairwise(key):
        return statistics.median(r[key] / r["gemm_s"] for r in runs)

    out = {
        "minutes": minutes, "frames": int(db.n_frames), "clips": len(db.clips), "window": k, "stride": stride,
        "reps": len(runs), "runs": runs, **med, "gemm_s": gemm_s, "gemm_runs": gemm_runs,
        "ratio_method": "median over repetitions of (stage seconds / bare GEMM seconds timed right after it)",
        "distance_over_gemm": pairwise("distance_s"), "total_over_gemm": pairwise("total_s"),
        "blend_check_over_gemm": pairwise("blend_check_s"),
        "peak_rss_mb": peak, "peak_rss_gb": peak / 1024.0, "rss_at_start_mb": rss_start,
        "rss_before_build_mb": rss_before, "build_increment_mb": peak - rss_before, "load_s": load_s,
        "graph_stats": {key: graph.stats.get(key) for key in ("nodes", "edges", "transitions", "local_minima",
                                                             "threshold", "frames_kept")},
    }
    print("BENCH_JSON " + json.dumps(out, default=float), flush=True)


def owner_graph_worker():
    """tools/bench_graph.py's own ``run(report)`` (12-min figures, medians of 3)."""
    import bench_graph
    print("BENCH_JSON " + json.dumps(bench_graph.run({})["graph"], default=float), flush=True)


def _subprocess_json(args):
    proc = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, cwd=ROOT)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH_JSON ")), None)
    if proc.returncode != 0 or line is None:
        return None, (proc.stderr or proc.stdout)[-2000:]
    return json.loads(line[len("BENCH_JSON "):]), None


def _fit_exponent(frames, seconds):
    x, y = np.log(np.asarray(frames, float)), np.log(np.asarray(seconds, float))
    if len(x) < 2:
        return None
    return float(np.polyfit(x, y, 1)[0])


def section_graph(report, sizes, reps, budget):
    out = report.setdefault("graph", {})
    if not LOCOMOTION.is_dir():
        out["skipped"] = f"real mocap not found at {LOCOMOTION}"
        return
    out["memory_method"] = ("one subprocess per size; peak = ru_maxrss of that process (Python, numpy, the "
                            "loaded clips and the builds); build_increment = peak - VmRSS just before building")
    t = time.perf_counter()
    owner, err = _subprocess_json(["--graph-owner"])
    out["bench_graph_run"] = owner if owner is not None else {"error": err}
    if owner is not None and "build_s" in owner:
        print(f"  bench_graph.run: {owner['frames']} frames, build {owner['build_s']:.2f} s (distance "
              f"{owner['distance_s']:.2f} s), bare GEMMs {owner['gemm_s']:.2f} s, ratio {owner['ratio']:.2f}, "
              f"peak {owner['peak_rss_mb']:.0f} MB [{time.perf_counter() - t:.0f} s]", flush=True)
    else:
        print(f"  bench_graph.run FAILED:\n{err}", flush=True)
    rows = []
    for minutes in sizes:
        t = time.perf_counter()
        # 5 build + baseline pairs at least (fewer only for --quick smoke runs)
        row, err = _subprocess_json(["--graph-worker", str(minutes), "--reps", str(reps if reps < 3 else max(reps, 5)),
                                     "--budget", str(budget)])
        if row is None:
            rows.append({"minutes": minutes, "error": err})
            print(f"  graph {minutes} min: FAILED\n{err}", flush=True)
            continue
        rows.append(row)
        print(f"  graph {minutes:>2} min ({row['frames']} frames): total {row['total_s']:.2f} s, distance "
              f"{row['distance_s']:.2f} s, blend check {row['blend_check_s']:.2f} s, GEMM floor {row['gemm_s']:.2f} s, peak {row['peak_rss_mb']:.0f} MB "
              f"[{row['reps']} reps, {time.perf_counter() - t:.0f} s]", flush=True)
    out["sizes"] = rows
    ok = [r for r in rows if "error" not in r]
    if ok:
        out["largest"] = max(ok, key=lambda r: r["frames"])
        if out["largest"]["minutes"] != max(sizes):
            out["largest_note"] = f"{max(sizes)} min failed; 'largest' is {out['largest']['minutes']} min"
        fr = [r["frames"] for r in ok]
        out["exponent_distance"] = _fit_exponent(fr, [r["distance_s"] for r in ok])
        out["exponent_total"] = _fit_exponent(fr, [r["total_s"] for r in ok])
        out["exponent_gemm"] = _fit_exponent(fr, [r["gemm_s"] for r in ok])
        big = [r for r in ok if r["frames"] >= 4 * 1800]
        if len(big) >= 2:
            out["exponent_distance_4min_up"] = _fit_exponent([r["frames"] for r in big],
                                                             [r["distance_s"] for r in big])


class _InlineExecutor:
    """Stand-in for ThreadPoolExecutor that runs every job in the calling
    thread, so cProfile (which sees one thread) sees the whole scan."""

    def __init__(self, *args, **kwargs):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, fn, *iterables):
        return [fn(*args) for args in zip(*iterables)]

    def submit(self, fn, *args, **kwargs):
        from concurrent.futures import Future
        fut = Future()
        fut.set_result(fn(*args, **kwargs))
        return fut

    def shutdown(self, *args, **kwargs):
        pass


def profile_scan(report, minutes=12):
    """Where a build's time goes (the graph owner's to-do list): one build of
    ``minutes`` of locomotion under cProfile with the scan's thread pool run
    inline (one thread, BLAS as the build sets it), self time per function.
    numpy ufuncs (matmul, sqrt, add...) are not functions to cProfile: their
    time counts as self time of the Python function that calls them."""
    import concurrent.futures
    import cProfile
    import pstats

    from keypose_addon.core import graph as graph_mod

    out = report.setdefault("profile", {})
    if not LOCOMOTION.is_dir():
        out["skipped"] = f"real mocap not found at {LOCOMOTION}"
        return
    db = _load_locomotion(minutes * 60 * FPS)
    for c in range(len(db.clips)):
        db.positions(c)
    saved = concurrent.futures.ThreadPoolExecutor
    prof = cProfile.Profile()
    concurrent.futures.ThreadPoolExecutor = _InlineExecutor
    try:
        t = time.perf_counter()
        prof.enable()
        g = graph_mod.build_motion_graph(db)
        prof.disable()
        wall = time.perf_counter() - t
    finally:
        concurrent.futures.ThreadPoolExecutor = saved
    st = pstats.Stats(prof)
    rows = [{"function": f"{pathlib.Path(f).name}:{ln}({fn})", "calls": nc, "self_s": tt, "cumulative_s": ct,
             "share": tt / wall} for (f, ln, fn), (cc, nc, tt, ct, _) in st.stats.items()]
    rows.sort(key=lambda r: -r["self_s"])
    out.update({"minutes": minutes, "frames": int(db.n_frames), "single_thread_build_s": wall,
                "stats_seconds": {k: g.stats.get(k) for k in ("seconds_prepare", "seconds_distance",
                                                             "seconds_graph", "seconds")},
                "top_self_time": rows[:15]})


def profile_generate(scene, out, ta, tb):
    """One keypose.generate call under cProfile: cumulative time of the
    add-on's own functions (what the ~1 s around 70 ms of search, synthesis
    and writing is)."""
    import cProfile
    import pstats

    import bpy

    prof = cProfile.Profile()
    t = time.perf_counter()
    prof.enable()
    bpy.ops.keypose.generate(from_key=ta, to_key=tb)
    prof.disable()
    wall = time.perf_counter() - t
    st = pstats.Stats(prof)
    rows = [{"function": f"{pathlib.Path(f).parent.name}/{pathlib.Path(f).name}:{ln}({fn})", "calls": nc,
             "cumulative_s": ct, "self_s": tt}
            for (f, ln, fn), (cc, nc, tt, ct, _) in st.stats.items() if "keypose_addon" in f]
    rows.sort(key=lambda r: -r["cumulative_s"])
    out["profile_one_call"] = {"pair": f"{ta} -> {tb}", "wall_s": wall, "top_cumulative": rows[:15]}


# ---------------------------------------------------------------------------
# 2. per-pair reference
# ---------------------------------------------------------------------------
def section_reference(report, reps, frames=100):
    from keypose_addon.core import graph as graph_mod
    from keypose_addon.core import windowed
    from keypose_addon.core.bvh import load_motion_set

    out = report.setdefault("reference", {})
    folder = FIGHT if FIGHT.is_dir() else None
    if folder is None:
        out["skipped"] = f"real mocap not found at {FIGHT}"
        return
    db = load_motion_set(folder, folder / "keyposes.json")
    k = int(graph_mod.GraphOptions().window)       # the default window (the options moved into GraphOptions)
    w = db.joint_weights
    pa = db.positions(0)[:frames]
    pb = db.positions(1)[:frames]
    t_ref, _ = median_time(lambda: windowed.windowed_distance_reference(pa, pb, w, k, up=db.up), reps)
    ref = windowed.windowed_distance_reference(pa, pb, w, k, up=db.up)
    t_fast, _ = median_time(lambda: windowed.windowed_distance(pa, pb, w, k, up=db.up), max(reps, 20))
    fast = windowed.windowed_distance(pa, pb, w, k, up=db.up).astype(np.float64)
    diff = np.abs(fast - ref)
    big = ref > 1e-3 * np.median(ref)
    pairs = ref.size
    out.update({
        "clips": [db.clips[0].name, db.clips[1].name], "frames_each": frames, "window": k, "pairs": pairs,
        "reference_s": t_ref, "fast_s": t_fast, "speedup": t_ref / t_fast,
        "reference_us_per_pair": 1e6 * t_ref / pairs, "fast_us_per_pair": 1e6 * t_fast / pairs,
        "max_rel_diff": float((diff[big] / ref[big]).max()),
        "max_abs_diff_over_max": float(diff.max() / ref.max()),
        "rel_diff_note": "elementwise |fast - ref| / ref over entries above 1e-3 x median (float32 vs float64)",
    })
    g = report.get("graph", {}).get("largest")
    if g:
        n = g["frames"] - k + 1
        out["reference_extrapolated_12min_s"] = t_ref / pairs * n * n
        out["speedup_at_largest"] = out["reference_extrapolated_12min_s"] / g["distance_s"]


# ---------------------------------------------------------------------------
# 3. query latency (core) + 3b/6 Blender (import, read, generate)
# ---------------------------------------------------------------------------
def _first_of_types(db):
    first = {}
    for i, kp in enumerate(db.key_poses):
        first.setdefault(kp.type, i)
    return first


def section_query_core(report, reps):
    import itertools

    from keypose_addon.core.bvh import load_motion_set
    from keypose_addon.core.graph import build_motion_graph
    from keypose_addon.core.search import PathError, find_path
    from keypose_addon.core.synthesis import synthesize

    out = report.setdefault("query", {}).setdefault("core", {})
    if not FIGHT.is_dir():
        out["skipped"] = f"real mocap not found at {FIGHT}"
        return
    db = load_motion_set(FIGHT, FIGHT / "keyposes.json")
    db.all_positions()
    t_build, _ = median_time(lambda: build_motion_graph(db), reps)
    g = build_motion_graph(db)
    first = _first_of_types(db)
    pairs = list(itertools.permutations(sorted(first), 2))
    per_pair, search_t, synth_t, failed, unspecified = [], [], [], [], 0

    def query(a, b):
        res = find_path(g, db, a, b)
        synthesize(db, g, [res])
        return res

    try:                                   # warm-up: the search's per-graph index
        query(first[pairs[0][0]], first[pairs[0][1]])
    except PathError:
        pass
    for ta, tb in pairs:
        a, b = first[ta], first[tb]
        times, ts, tz = [], [], []
        try:
            for _ in range(reps):
                t0 = time.perf_counter()
                res = find_path(g, db, a, b)
                t1 = time.perf_counter()
                synthesize(db, g, [res])
                t2 = time.perf_counter()
                times.append(t2 - t0)
                ts.append(t1 - t0)
                tz.append(t2 - t1)
        except PathError as exc:
            failed.append(f"{ta} -> {tb}: {exc}")
            continue
        unspecified += bool(res.unspecified_types)
        per_pair.append(statistics.median(times))
        search_t.append(statistics.median(ts))
        synth_t.append(statistics.median(tz))
    out["unrequested"] = _unrequested_comparison(g, db, first, pairs)
    ms = 1000.0 * np.asarray(per_pair)
    out.update({
        "pairs": len(pairs), "answered": len(per_pair), "failed": failed, "reps_per_pair": reps,
        "median_ms": float(np.median(ms)) if len(ms) else None, "max_ms": float(ms.max()) if len(ms) else None,
        "search_median_ms": 1000 * statistics.median(search_t) if search_t else None,
        "synthesis_median_ms": 1000 * statistics.median(synth_t) if synth_t else None,
        "pairs_passing_unrequested_types": unspecified,
        "fight_graph_build_s": t_build, "fight_frames": int(db.n_frames),
        "graph_stats": {k: g.stats.get(k) for k in ("nodes", "edges", "transitions", "key_poses_reachable",
                                                   "key_poses", "threshold")},
    })


def _unrequested_comparison(g, db, first, pairs):
    """The paper's weakness, measured: the 56 type pairs searched with the
    paper's shortest-time rule and with the default avoidance of unrequested
    key-pose types (types passed that are neither the start's nor the end's),
    then with transition costs of 3, 6 and 12 frames (fewer blends)."""
    from keypose_addon.core.search import PathError, find_path

    result = {}
    modes = (("shortest_time", False, 0.0), ("avoid_unspecified", True, 0.0),
             ("avoid_cost_3", True, 3.0), ("avoid_cost_6", True, 6.0), ("avoid_cost_12", True, 12.0))
    for mode, avoid, cost in modes:
        counts, frames, transitions = [], [], []
        for ta, tb in pairs:
            try:
                res = find_path(g, db, first[ta], first[tb], avoid_unspecified=avoid, transition_cost=cost)
            except PathError:
                continue
            counts.append(len(res.unspecified_types))
            frames.append(res.frames)
            transitions.append(res.transitions)
        counts = np.asarray(counts, dtype=float)
        result[mode] = {
            "transition_cost": cost,
            "frames_in_blends": (float(np.mean(np.asarray(transitions) * g.window / np.asarray(frames)))
                                 if frames else None),
            "answered": int(len(counts)),
            "mean_unspecified_types": float(counts.mean()) if len(counts) else None,
            "fraction_without_unspecified": float(np.mean(counts == 0)) if len(counts) else None,
            "mean_frames": float(np.mean(frames)) if frames else None,
            "mean_transitions": float(np.mean(transitions)) if transitions else None,
        }
    return result


def section_blender(report, reps, do_query, do_read):
    """Fight set through the add-on in bpy: import the BVH folder once, time
    read_scene (section 6), then the keypose.generate operator per type pair
    with the graph cached (section 3b)."""
    import itertools

    import bpy

    if not FIGHT.is_dir():
        if do_query:
            report.setdefault("query", {})["blender"] = {"skipped": f"real mocap not found at {FIGHT}"}
        if do_read:
            report["read"] = {"skipped": f"real mocap not found at {FIGHT}"}
        return
    import keypose_addon
    from keypose_addon import bvh_import, scene_read

    bpy.ops.wm.read_homefile(use_empty=True)
    try:
        keypose_addon.register()
    except Exception:  # noqa: BLE001 - already registered: fine
        pass
    scene = bpy.context.scene
    t = time.perf_counter()
    res = bvh_import.import_bvh(scene, FIGHT, keyposes=FIGHT / "keyposes.json")
    import_s = time.perf_counter() - t
    obj = res.armature
    settings = getattr(scene, "keypose", None)
    if do_read:
        if settings is not None:
            settings.armature = obj
            scene_read.sync_actions(settings, obj)
        data = scene_read.read_scene(scene, obj, settings)
        t_read, runs = median_time(lambda: scene_read.read_scene(scene, obj, settings), reps)
        report["read"] = {"import_bvh_folder_s": import_s, "files": len(res.actions), "markers": len(res.markers),
                          "read_scene_s": t_read, "read_runs_s": runs, "clips": len(data.db.clips),
                          "frames": int(data.db.n_frames), "key_poses": len(data.db.key_poses),
                          "bones": data.db.skeleton.n_joints, "blender": bpy.app.version_string}
    if not do_query:
        return
    out = report.setdefault("query", {}).setdefault("blender", {})
    try:
        from keypose_addon import pipeline
    except ImportError as exc:
        out["skipped"] = f"keypose_addon.pipeline not importable ({exc})"
        return
    t = time.perf_counter()
    entry = pipeline.build_for_scene(scene, obj)
    out["cold_build_s"] = time.perf_counter() - t      # read + graph + map, through the cache
    out["cold_build_timings_s"] = dict(entry.timings)
    out["graph_settings"] = dict(entry.settings)
    out["graph_stats"] = {k: entry.graph.stats.get(k) for k in ("nodes", "edges", "transitions", "window",
                                                               "key_poses_reachable", "key_poses", "threshold")}
    first = _first_of_types(entry.db)
    pairs = list(itertools.permutations(sorted(first), 2))
    use_op = hasattr(bpy.ops.keypose, "generate")
    out["path"] = ("bpy.ops.keypose.generate(from_key, to_key) with the graph cached" if use_op else
                   "pipeline.generate_for_scene (operator missing)")
    times, failed, parts = [], [], []

    def generate(ta, tb):
        if use_op:
            r = bpy.ops.keypose.generate(from_key=ta, to_key=tb)
            if r != {'FINISHED'}:
                raise RuntimeError(f"operator returned {r}")
            return json.loads(scene.keypose.last_report or "{}").get("timings_s", {})
        _action, rep, _entry = pipeline.generate_for_scene(scene, [ta, tb])
        return rep.get("timings_s", {})

    for ta, tb in pairs:      # warm-up: the first pair the add-on answers
        try:
            generate(ta, tb)
            break
        except Exception:  # noqa: BLE001 - that pair is timed (and reported) below
            continue
    for ta, tb in pairs:
        samples = []
        try:
            for _ in range(reps):
                t0 = time.perf_counter()
                tm = generate(ta, tb)
                samples.append(time.perf_counter() - t0)
                parts.append(tm)
        except Exception as exc:  # noqa: BLE001 - reported per pair
            failed.append(f"{ta} -> {tb}: {exc}")
            continue
        times.append(statistics.median(samples))
    for ta, tb in pairs:
        if not any(f.startswith(f"{ta} -> {tb}:") for f in failed):
            if use_op:
                profile_generate(scene, out, ta, tb)
            break
    ms = 1000.0 * np.asarray(times)
    part_med = {}
    for key in sorted({k for p in parts for k in p}):
        vals = [p[key] for p in parts if key in p]
        part_med[key + "_ms"] = 1000 * statistics.median(vals)
    out.update({"pairs": len(pairs), "answered": len(times), "failed": failed, "reps_per_pair": reps,
                "median_ms": float(np.median(ms)) if len(ms) else None,
                "max_ms": float(ms.max()) if len(ms) else None, "parts_median": part_med,
                "blender": bpy.app.version_string})


# ---------------------------------------------------------------------------
# 4/5: the owners' benchmarks
# ---------------------------------------------------------------------------
def section_write(report, insert_frames):
    import bench_blender

    r = {}
    bench_blender.bench_write(r, insert_frames=insert_frames)
    report["write"] = r["write"]


def section_import(report):
    import bench_blender

    r = {}
    bench_blender.bench_import(r)
    report["import"] = r["import"]


def section_suggest(report):
    import bench_suggest

    bench_suggest.run(report)


def section_quality(report):
    import bench_quality

    bench_quality.run(report)


def section_map(report):
    import bench_map

    r = bench_map.run({})["map"]
    if "skipped" not in r:
        r["nearest_ms"] = 1000 * r["nearest_s"]
        r["render_512_ms"] = 1000 * r["render_512_s"]
    report["map"] = r


# ---------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------
def _get(report, path):
    cur = report
    for p in path:
        if not isinstance(cur, dict) or p not in cur:
            return None
        cur = cur[p]
    return cur


def check_targets(report):
    results = []
    largest = _get(report, ("graph", "largest", "minutes"))
    for key, label, path, op, limit in TARGETS:
        value = _get(report, path)
        if path[:2] == ("graph", "largest") and largest is not None and largest != max(SIZES_MIN):
            label = label.replace(f"{max(SIZES_MIN)} min", f"{largest:g} min")
            status = "N/A"          # a smaller run (--quick / --sizes): shown, not judged
        elif value is None or (isinstance(value, float) and not np.isfinite(value)):
            status = "SKIP"
        else:
            ok = {"<=": value <= limit, "<": value < limit, ">=": value >= limit}[op]
            status = "PASS" if ok else "FAIL"
        results.append({"target": key, "label": label, "value": value, "op": op, "limit": limit,
                        "status": status})
    report["targets"] = results
    return results


def _f(x, nd=3):
    if x is None:
        return "-"
    if isinstance(x, (int, np.integer)):
        return str(x)
    return f"{x:.{nd}f}"


def print_tables(report):
    import bench_quality

    bench_quality.print_tables(report)
    g = report.get("graph", {})
    print()
    imp = report.get("import", {})
    if imp.get("keypose_s") is not None:
        print(f"BVH import, {imp['set']} ({imp['clips']} clips, {imp['frames']} frames): KeyPose "
              f"{imp['keypose_s']:.2f} s, Blender's importer {imp['blender_importer_s']:.2f} s, "
              f"{imp['speedup']:.1f}x")
        if imp.get("hour"):
            h = imp["hour"]
            print(f"BVH import, bandai_hour ({h['clips']} clips, {h['frames']} frames, {h['markers']} markers): "
                  f"KeyPose {h['keypose_s']:.1f} s")
        print()
    if g.get("sizes"):
        print("Motion-graph build, bandai_locomotion (medians; peak = subprocess ru_maxrss)")
        print(f"{'min':>4} {'frames':>7} {'dist s':>8} {'graph s':>8} {'total s':>8} {'CPU s':>7} {'GEMM s':>8} "
              f"{'dist/GEMM':>9} {'peak MB':>8} {'reps':>4}")
        for r in g["sizes"]:
            if "error" in r:
                print(f"{r['minutes']:>4}  FAILED")
                continue
            print(f"{r['minutes']:>4} {r['frames']:>7} {r['distance_s']:>8.2f} {r['graph_s']:>8.2f} "
                  f"{r['total_s']:>8.2f} {r['cpu_s']:>7.2f} {r['gemm_s']:>8.2f} {r['distance_over_gemm']:>9.2f} "
                  f"{r['peak_rss_mb']:>8.0f} {r['reps']:>4}")
        o = g.get("bench_graph_run", {})
        if "build_s" in o:
            print(f"tools/bench_graph.py run(): {o['frames']} frames, build {o['build_s']:.2f} s "
                  f"({o['cpu_s']:.1f} s CPU), distance {o['distance_s']:.2f} s, bare GEMMs {o['gemm_s']:.2f} s, "
                  f"build/GEMM {o['ratio']:.2f}, distance/GEMM {o['distance_ratio']:.2f}, peak "
                  f"{o['peak_rss_mb']:.0f} MB, exponent (>= 4 min, total) {o.get('growth_exponent')}")
        print(f"growth exponent (log-log LSQ): distance {_f(g.get('exponent_distance'), 2)}, whole build "
              f"{_f(g.get('exponent_total'), 2)}, bare GEMMs {_f(g.get('exponent_gemm'), 2)}")
    elif g.get("skipped"):
        print("graph: SKIPPED:", g["skipped"])
    r = report.get("reference", {})
    if "speedup" in r:
        print(f"\nReference per-pair loop ({r['pairs']} window pairs): {r['reference_s']:.3f} s vs "
              f"{1000 * r['fast_s']:.2f} ms blockwise -> {r['speedup']:.0f}x; max rel diff {r['max_rel_diff']:.2e}"
              + (f"; extrapolated to the largest size {r['reference_extrapolated_12min_s'] / 3600:.1f} h "
                 f"({r['speedup_at_largest']:.0f}x)" if "speedup_at_largest" in r else ""))
    elif r.get("skipped"):
        print("reference: SKIPPED:", r["skipped"])
    q = report.get("query", {})
    for part in ("core", "blender"):
        d = q.get(part, {})
        if d.get("median_ms") is not None:
            print(f"query {part}: {d['answered']}/{d['pairs']} pairs, median {d['median_ms']:.1f} ms, "
                  f"max {d['max_ms']:.1f} ms" + (f", failed {len(d['failed'])}" if d.get("failed") else ""))
        elif d.get("skipped"):
            print(f"query {part}: SKIPPED: {d['skipped']}")
    un = q.get("core", {}).get("unrequested")
    if un:
        print("\nUnrequested key-pose types on the 56 fight-set type pairs (start/end = first key pose of each type)")
        print(f"{'search':<20} {'answered':>8} {'mean types':>10} {'zero':>6} {'frames':>7} {'transitions':>11} "
              f"{'in blends':>9}")
        for mode, d in un.items():
            if d["answered"]:
                print(f"{mode:<20} {d['answered']:>8} {d['mean_unspecified_types']:>10.3f} "
                      f"{100 * d['fraction_without_unspecified']:>5.0f}% {d['mean_frames']:>7.1f} "
                      f"{d['mean_transitions']:>11.2f} {100 * (d.get('frames_in_blends') or 0):>8.0f}%")
    p = report.get("profile", {})
    if p.get("top_self_time"):
        print(f"\nBuild profile, {p['frames']} frames, one thread ({p['single_thread_build_s']:.2f} s; "
              f"self time, numpy calls inside counted to their caller):")
        for row in p["top_self_time"][:8]:
            print(f"  {100 * row['share']:5.1f}%  {row['self_s']:7.3f} s  {row['function']}")
    pg = q.get("blender", {}).get("profile_one_call")
    if pg:
        print(f"\nOne keypose.generate call ({pg['pair']}, {1000 * pg['wall_s']:.0f} ms), cumulative:")
        for row in pg["top_cumulative"][:8]:
            print(f"  {1000 * row['cumulative_s']:7.1f} ms  {row['function']}")
    if report.get("suggest"):
        import bench_suggest
        bench_suggest.print_report(report)
    if report.get("gapfill"):
        import bench_gapfill
        bench_gapfill.print_table(report["gapfill"])
    if report.get("hour"):
        import bench_hour
        bench_hour.print_table(report["hour"])
    if report.get("placement"):
        import bench_placement
        bench_placement.print_table(report["placement"])
    rg = report.get("rigs", {})
    if "evaluated_s" in rg:
        print(f"\nReading {rg['frames']} frames ({rg['clips']} clips): plain F-curve path {rg['plain_s']:.2f} s "
              f"(of it deciding and listing channels {rg['plain_new_work_s']:.2f} s), evaluated path "
              f"{rg['evaluated_s']:.2f} s ({rg['evaluated_ms_per_frame']:.2f} ms a frame)")
    elif rg.get("skipped"):
        print("rigs: SKIPPED:", rg["skipped"])
    print("\nTargets")
    for t in report.get("targets", []):
        v = t["value"]
        vs = "-" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))
        print(f"  {t['status']:4}  {t['label']:<40} {vs:>10} {t['op']} {t['limit']:g}")


def _quiet(log, fn):
    """Run ``fn`` with file descriptors 1 and 2 appended to ``log`` (the BVH
    importer and operator reports print a line per file / call)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(log, "a") as fh:
        os.dup2(fh.fileno(), 1)
        os.dup2(fh.fileno(), 2)
        try:
            return fn()
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", default=str(ROOT / "out" / "bench.json"))
    ap.add_argument("--only", default=",".join(SECTIONS), help="comma-separated: " + ",".join(SECTIONS)
                    + ",profile (profile is on by default with graph)")
    ap.add_argument("--quick", action="store_true", help="sizes 1 and 2 min, 1-2 reps: a smoke run")
    ap.add_argument("--reps", type=int, default=3, help="repetitions per figure (default 3)")
    ap.add_argument("--budget", type=float, default=100.0,
                    help="seconds of builds per graph size after which no further repetition starts")
    ap.add_argument("--sizes", default=None, help="graph sizes in minutes, e.g. 1,2,4")
    ap.add_argument("--insert-frames", type=int, default=None,
                    help="frames measured for keyframe_insert (scaled to 1800; default all)")
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--graph-worker", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--graph-owner", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.graph_worker is not None:
        graph_worker(args.graph_worker, args.reps, args.budget)
        return 0
    if args.graph_owner:
        owner_graph_worker()
        return 0

    only = {s.strip() for s in args.only.split(",") if s.strip()}
    unknown = only - set(SECTIONS) - {"profile"}
    if unknown:
        ap.error(f"unknown section(s): {', '.join(sorted(unknown))}")
    reps = 1 if args.quick and args.reps == 3 else args.reps
    sizes = tuple(float(s) if "." in s else int(s) for s in args.sizes.split(",")) if args.sizes else \
        ((1, 2) if args.quick else SIZES_MIN)
    t_start = time.perf_counter()
    report = {"command": "make bench ARGS=\"" + " ".join(sys.argv[1:]) + "\"", "environment": environment(),
              "mocap": str(MOCAP) if MOCAP.is_dir() else f"absent ({MOCAP})"}
    if not MOCAP.is_dir():
        print(f"NOTE: real mocap not found at {MOCAP}: graph, reference, query, map and read are skipped")

    def step(name, fn):
        print(f"== {name}", flush=True)
        t = time.perf_counter()
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - one broken section must not hide the others
            import traceback
            traceback.print_exc()
            report.setdefault("errors", {})[name] = f"{type(exc).__name__}: {exc}"
        report.setdefault("section_seconds", {})[name] = time.perf_counter() - t

    if "graph" in only:
        step("graph", lambda: section_graph(report, sizes, reps, args.budget))
        if not args.no_profile and not args.quick or "profile" in only:
            step("profile", lambda: profile_scan(report))
    elif "profile" in only:
        step("profile", lambda: profile_scan(report))
    if "reference" in only:
        step("reference", lambda: section_reference(report, reps))
    if "query" in only:
        step("query (core)", lambda: section_query_core(report, reps))
    if "map" in only:
        step("map", lambda: section_map(report))
    if "suggest" in only:
        step("suggest", lambda: section_suggest(report))
    if "quality" in only:
        step("quality", lambda: section_quality(report))
    blender_log = ROOT / "out" / "bench_blender.log"
    if "write" in only:
        step("write", lambda: _quiet(blender_log, lambda: section_write(report, args.insert_frames)))
    if "import" in only:
        step("import", lambda: _quiet(blender_log, lambda: section_import(report)))
    if "rigs" in only:
        import bench_rigs
        step("rigs", lambda: _quiet(blender_log, lambda: report.update(rigs=bench_rigs.bench_reading({})["reading"])))
    if "query" in only or "read" in only:
        step("blender (import/read/generate)",
             lambda: _quiet(blender_log, lambda: section_blender(report, reps, "query" in only, "read" in only)))

    if "gapfill" in only:
        import bench_gapfill
        step("gapfill", lambda: bench_gapfill.section(report))
    if "hour" in only:
        import bench_hour
        step("hour", lambda: bench_hour.run(report))

    if "placement" in only:
        import bench_placement
        step("placement", lambda: bench_placement.section(report))

    check_targets(report)
    report["runtime_s"] = time.perf_counter() - t_start
    report["environment"]["loadavg_end"] = os.getloadavg()
    print_tables(report)
    print(f"\nbench runtime {report['runtime_s']:.0f} s (load average at start "
          f"{report['environment']['loadavg_start'][0]:.1f}, end {report['environment']['loadavg_end'][0]:.1f}"
          f" on {os.cpu_count()} cores)")
    path = pathlib.Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1, default=lambda o: o.item() if hasattr(o, "item") else str(o)))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    code = main()
    if "bpy" in sys.modules:
        # bpy 4.5 as a module can hang in its exit handlers (a static
        # destructor waits for its delayed-close thread) after an operator
        # run: everything is written, so leave without them.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
