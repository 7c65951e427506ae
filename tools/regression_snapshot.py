"""Regression snapshot: the fight set's motion graphs and generated motions in one .npz.

A restructuring must not change behaviour.  This script builds the graph of
``bandai_fight`` (defaults, and with a window of 4 frames), saves every array
of each ``MotionGraph`` and, for the 56 ordered pairs of key-pose types (the
first key pose of each type, as ``tools/bench.py`` picks them), the rotations
and translations ``synthesize`` generates, with the default search and with a
transition cost of 6 frames.  ``--compare`` checks a fresh run against a saved
file: graph arrays equal and motions bit-equal (``np.array_equal``).

    .venvs/core/bin/python tools/regression_snapshot.py --out /tmp/baseline.npz
    .venvs/core/bin/python tools/regression_snapshot.py --compare /tmp/baseline.npz
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from keypose_addon.core.bvh import load_motion_set  # noqa: E402
from keypose_addon.core.graph import build_motion_graph  # noqa: E402
from keypose_addon.core.search import PathError, find_path  # noqa: E402
from keypose_addon.core.synthesis import synthesize  # noqa: E402

MOCAP = pathlib.Path(os.environ.get("KEYPOSE_MOCAP", ROOT.parent / "shared" / "mocap"))

# (name, build options, search options)
CASES = (
    ("default", {}, {}),
    ("window4", {"window": 4}, {}),
    ("cost6", {}, {"transition_cost": 6.0}),
)


def first_of_types(db) -> dict:
    """Type -> index of its first key pose."""
    first: dict = {}
    for index, key_pose in enumerate(db.key_poses):
        first.setdefault(key_pose.type, index)
    return first


def graph_arrays(graph, prefix: str) -> dict:
    """Every array field of a MotionGraph (plus the lost key poses and the
    non-timing stats as an array of their repr)."""
    out = {}
    for field in dataclasses.fields(graph):
        value = getattr(graph, field.name)
        if isinstance(value, np.ndarray):
            out[f"{prefix}/graph/{field.name}"] = value
    out[f"{prefix}/graph/lost_key_poses"] = np.asarray(graph.lost_key_poses, dtype=np.int64)
    out[f"{prefix}/graph/threshold"] = np.asarray(graph.threshold)
    stats = {k: v for k, v in graph.stats.items() if not k.startswith("seconds")}
    out[f"{prefix}/graph/stats"] = np.asarray(repr(sorted(stats.items())))
    return out


def snapshot(folder: pathlib.Path) -> dict:
    db = load_motion_set(folder, folder / "keyposes.json")
    first = first_of_types(db)
    pairs = list(itertools.permutations(sorted(first), 2))
    out = {}
    graphs = {}
    for name, build, search in CASES:
        key = tuple(sorted(build.items()))
        if key not in graphs:
            graphs[key] = build_motion_graph(db, **build)
        graph = graphs[key]
        out.update(graph_arrays(graph, name))
        for ta, tb in pairs:
            tag = f"{name}/pair/{ta}->{tb}"
            try:
                path = find_path(graph, db, first[ta], first[tb], **search)
            except PathError as exc:
                out[f"{tag}/error"] = np.asarray(str(exc))
                continue
            motion = synthesize(db, graph, [path])
            out[f"{tag}/rotations"] = motion.rotations
            out[f"{tag}/translations"] = motion.translations
    return out


def compare(new: dict, old) -> list:
    """Names that differ (or exist on one side only)."""
    problems = []
    for name in sorted(set(new) | set(old.files)):
        if name not in new or name not in old.files:
            problems.append(f"{name}: only in {'baseline' if name in old.files else 'this run'}")
        elif not np.array_equal(new[name], old[name]):
            problems.append(f"{name}: differs")
    return problems


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mocap", type=pathlib.Path, default=MOCAP, help="folder holding bandai_fight/")
    parser.add_argument("--out", type=pathlib.Path, help="write the snapshot here")
    parser.add_argument("--compare", type=pathlib.Path, help="compare with this saved snapshot")
    args = parser.parse_args(argv)
    folder = args.mocap / "bandai_fight"
    if not folder.is_dir():
        print(f"real mocap not found at {folder}: nothing to snapshot", file=sys.stderr)
        return 2
    data = snapshot(folder)
    motions = sum(name.endswith("/rotations") for name in data)
    if args.out:
        np.savez_compressed(args.out, **data)
        print(f"wrote {args.out}: {len(data)} arrays, {motions} motions")
    if args.compare:
        with np.load(args.compare) as old:
            problems = compare(data, old)
        if problems:
            print(f"{len(problems)} differences:\n  " + "\n  ".join(problems[:40]))
            return 1
        print(f"identical to {args.compare}: {len(data)} arrays, {motions} motions")
    return 0


if __name__ == "__main__":
    sys.exit(main())
