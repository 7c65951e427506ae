"""Benchmark of the suggested key poses (core/suggest.py).

On the fight set (../shared/mocap/bandai_fight, or $KEYPOSE_MOCAP):

* leave one clip out: each clip's key poses hidden, every other clip's
  labelled; recall of the hidden key poses within 5 frames, precision,
  type accuracy (a type that no other clip has counts as right when it is
  suggested as "unknown", a possible new type; the strict figure is printed too);
* few labels: 3 key poses of each type labelled (the first ones in file
  order), suggestions for every clip scored against the other key poses;

and on the 12-minute locomotion set the time to suggest for every clip from
a handful of labelled key poses.  ``run(report)`` fills ``report["suggest"]``;
``tools/bench.py`` calls it and judges the goals.  Run alone:
``python tools/bench_suggest.py``.
"""
from __future__ import annotations

import os
import pathlib
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
for _path in (ROOT, ROOT / "tools"):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

from keypose_addon.core import suggest  # noqa: E402

MOCAP = pathlib.Path(os.environ.get("KEYPOSE_MOCAP", ROOT.parent / "shared" / "mocap"))
GOALS = {"loo_recall": 0.80, "loo_precision": 0.60, "loo_type": 0.80, "few_recall": 0.70, "few_type": 0.75,
         "locomotion_s": 10.0}


def leave_one_clip_out(db, **options):
    """Per clip: the scores of suggestions for that clip with its key poses
    hidden.  Returns (rows, pooled suggestions, pooled truth, known types per clip)."""
    rows = []
    pooled = {"found": 0, "correct": 0, "key_poses": 0, "suggestions": 0, "right": 0, "right_strict": 0}
    for c, clip in enumerate(db.clips):
        truth = [(kp.clip, kp.row, kp.type) for kp in db.key_poses if kp.clip == c]
        if not truth:
            continue
        labelled = [i for i, kp in enumerate(db.key_poses) if kp.clip != c]
        known = {db.key_poses[i].type for i in labelled}
        result = suggest.suggest_key_poses(db, clips=[c], labelled=labelled, **options)
        s = suggest.score_suggestions(result.suggestions, truth, known_types=known)
        s["clip"] = clip.name
        s["unlabelled_types"] = sorted({t for _, _, t in truth} - known)
        rows.append(s)
        for key in ("found", "correct", "key_poses", "suggestions"):
            pooled[key] += s[key]
        pooled["right"] += round(s["type_accuracy"] * s["found"]) if s["found"] else 0
        pooled["right_strict"] += round(s["type_accuracy_strict"] * s["found"]) if s["found"] else 0
    overall = {"recall": pooled["found"] / pooled["key_poses"],
               "precision": pooled["correct"] / max(pooled["suggestions"], 1),
               "type_accuracy": pooled["right"] / max(pooled["found"], 1),
               "type_accuracy_strict": pooled["right_strict"] / max(pooled["found"], 1),
               "min_recall": min(r["recall"] for r in rows), "min_precision": min(r["precision"] for r in rows),
               "min_type_accuracy": min(r["type_accuracy"] for r in rows), **pooled}
    return rows, overall


def first_per_type(db, per_type=3):
    """Indices of the first ``per_type`` key poses of each type (file order)."""
    seen = {}
    chosen = []
    for i, kp in enumerate(db.key_poses):
        if seen.get(kp.type, 0) < per_type:
            seen[kp.type] = seen.get(kp.type, 0) + 1
            chosen.append(i)
    return chosen


def few_labels(db, per_type=3, **options):
    labelled = first_per_type(db, per_type)
    chosen = set(labelled)
    truth = [(kp.clip, kp.row, kp.type) for i, kp in enumerate(db.key_poses) if i not in chosen]
    result = suggest.suggest_key_poses(db, labelled=labelled, **options)
    s = suggest.score_suggestions(result.suggestions, truth, known_types=db.types)
    s["labelled"] = len(labelled)
    s["new_types"] = len(result.new_types)
    return s


def locomotion_time(reps=3, labelled=12):
    """Seconds to suggest for every clip of bandai_locomotion, typed from
    ``labelled`` key poses spread evenly over it (typed by the motion in the
    clip's name, as tools/bench_map.py does), once with the forward
    kinematics of every clip included and then with positions cached."""
    import bench_map
    from keypose_addon.core.bvh import load_motion_set

    plain = load_motion_set(MOCAP / "bandai_locomotion")
    cold = bench_map._with_key_poses(plain, labelled)
    t = time.perf_counter()
    suggest.suggest_key_poses(cold)
    with_fk = time.perf_counter() - t
    db = bench_map._with_key_poses(plain, labelled)
    db.all_positions()
    times = []
    result = None
    for _ in range(reps):
        t = time.perf_counter()
        result = suggest.suggest_key_poses(db)
        times.append(time.perf_counter() - t)
    return {"frames": db.n_frames, "clips": len(db.clips), "labelled": labelled, "types": db.types,
            "suggestions": len(result.suggestions), "unknown": result.stats["unknown"],
            "new_types": len(result.new_types), "seconds": statistics.median(times), "times": times,
            "seconds_with_fk": with_fk}


def run(report: dict, *, locomotion=True) -> dict:
    out = report.setdefault("suggest", {})
    fight = MOCAP / "bandai_fight"
    if not fight.is_dir():
        out["skipped"] = f"real mocap not found at {fight}"
        return report
    from keypose_addon.core.bvh import load_motion_set

    db = load_motion_set(fight, fight / "keyposes.json")
    rows, overall = leave_one_clip_out(db)
    out["leave_one_out"] = {"clips": rows, "overall": overall}
    out["few_labels"] = few_labels(db)
    if locomotion and (MOCAP / "bandai_locomotion").is_dir():
        out["locomotion"] = locomotion_time()
    return report


def print_report(report: dict) -> None:
    s = report.get("suggest", {})
    if "skipped" in s:
        print("suggest: SKIPPED:", s["skipped"])
        return
    loo = s.get("leave_one_out")
    if loo:
        print("\nSuggested key poses, fight set, leave one clip out (within 5 frames)")
        print(f"{'clip':<40} {'keys':>4} {'sugg':>4} {'recall':>6} {'prec':>6} {'type':>6} {'strict':>6}  unlabelled")
        for r in loo["clips"]:
            print(f"{r['clip']:<40} {r['key_poses']:>4} {r['suggestions']:>4} {r['recall']:>6.2f} "
                  f"{r['precision']:>6.2f} {r['type_accuracy']:>6.2f} {r['type_accuracy_strict']:>6.2f}  "
                  f"{','.join(r['unlabelled_types'])}")
        o = loo["overall"]
        print(f"{'overall':<40} {o['key_poses']:>4} {o['suggestions']:>4} {o['recall']:>6.2f} "
              f"{o['precision']:>6.2f} {o['type_accuracy']:>6.2f} {o['type_accuracy_strict']:>6.2f}")
        print(f"{'worst clip':<40} {'':>4} {'':>4} {o['min_recall']:>6.2f} {o['min_precision']:>6.2f} "
              f"{o['min_type_accuracy']:>6.2f}")
    f = s.get("few_labels")
    if f:
        print(f"3 labelled per type ({f['labelled']} labelled, {f['key_poses']} to find): "
              f"{f['suggestions']} suggestions, recall {f['recall']:.2f}, precision {f['precision']:.2f}, "
              f"type accuracy {f['type_accuracy']:.2f}")
    m = s.get("locomotion")
    if m:
        print(f"12 min locomotion ({m['frames']} frames, {m['clips']} clips, {m['labelled']} labelled): "
              f"{m['suggestions']} suggestions in {m['seconds']:.2f} s (median of {len(m['times'])}; "
              f"{m['seconds_with_fk']:.2f} s with the forward kinematics of every clip)")


if __name__ == "__main__":
    import json

    rep = run({}, locomotion="--no-locomotion" not in sys.argv)
    print_report(rep)
    if "--json" in sys.argv:
        print(json.dumps(rep, indent=1, default=str))
