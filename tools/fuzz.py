"""Fuzz the core entry points and the CLI: no traceback may escape, source data never changes.

    python tools/fuzz.py [--seed N] [--bvh N] [--core N] [--cli N] [--out out/fuzz.json]
                                  (bpy as a module; without bpy only the core parts run)

Three kinds of cases:

* ``bvh``: a valid BVH, truncated / garbled / token-shuffled / byte-flipped, written under a
  temp folder with spaces and non-ASCII characters, read by ``core.bvh.read_bvh``: only
  ``BVHError`` (a ValueError) may come out.
* ``core``: random small databases, key-pose layouts, thresholds (also 0, negative, NaN, inf,
  tiny, huge), windows, path requests and frame counts through ``build_motion_graph``,
  ``find_path`` / ``plan_sequence``, ``synthesize``, ``build_latent_map``,
  ``mirror.with_mirrored_clips`` (a refusal is a MirrorError): only ValueError
  subclasses (GraphError, PathError) may come out, and the database's arrays are unchanged.
* ``cli`` (needs bpy): ``cli.main(argv)`` in-process on a small synthetic .blend and on
  garbled BVH folders with random options; SystemExit is caught.  The exit code must be
  0, 1 or 2; with 2 stderr holds exactly one ``keypose:`` line and no traceback; the input
  .blend's bytes and the checksum of its source actions and markers never change.

Prints and writes the seed, counts and findings (JSON) to ``--out``.  Exit code 1 when
there are findings.  ``run(...)`` is the API the smoke test calls.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import pathlib
import sys
import tempfile
import time
import traceback

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.builders import bvh_text  # noqa: E402

TINY_BVH = bvh_text([("Hips", None, (0, 0, 0)), ("Spine", "Hips", (0, 10, 0)), ("Head", "Spine", (0, 10, 0)),
                     ("Leg", "Hips", (5, -10, 0))],
                    [[0, 90, 5 * f, 0, 0, 0, 0, 30 * f, 0, 0, 5 * f, 0, 0, 10 * f, 0] for f in range(4)],
                    end_sites={"Head": (0, 5, 0), "Leg": (0, -10, 0)})


class Fuzz:
    def __init__(self, seed):
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.counts = {}
        self.outcomes = {}
        self.findings = []

    def count(self, kind, outcome):
        self.counts[kind] = self.counts.get(kind, 0) + 1
        key = f"{kind}:{outcome}"
        self.outcomes[key] = self.outcomes.get(key, 0) + 1

    def finding(self, kind, case, problem, exc=None):
        entry = {"kind": kind, "case": case, "problem": problem}
        if exc is not None:
            entry["exception"] = f"{type(exc).__name__}: {exc}"[:500]
            entry["where"] = traceback.format_exception(type(exc), exc, exc.__traceback__)[-2].strip()[:500]
        if len(self.findings) < 200:
            self.findings.append(entry)

    def result(self, seconds):
        return {"seed": self.seed, "count": int(sum(self.counts.values())), "counts": self.counts,
                "outcomes": dict(sorted(self.outcomes.items())), "findings": self.findings,
                "seconds": round(seconds, 2)}


# ---------------------------------------------------------------------------
# BVH text mutations
# ---------------------------------------------------------------------------
def mutate_bvh(rng, text=TINY_BVH):
    how = rng.integers(9)
    tokens = text.split()
    if how == 0:                                     # truncate anywhere
        return text[: int(rng.integers(len(text)))], "truncate"
    if how == 1:                                     # flip bytes
        b = bytearray(text.encode())
        for _ in range(int(rng.integers(1, 8))):
            b[int(rng.integers(len(b)))] = int(rng.integers(256))
        return b.decode("latin-1"), "bytes"
    if how == 2:                                     # drop tokens
        keep = rng.random(len(tokens)) > rng.uniform(0.01, 0.3)
        return " ".join(t for t, k in zip(tokens, keep) if k), "drop"
    if how == 3:                                     # replace tokens with junk
        junk = ["nan", "inf", "-inf", "1e400", "{", "}", "JOINT", "ROOT", "End", "Site", "CHANNELS", "99999999",
                "-3", "0", "Frames:", "MOTION", "Xrotation", "ü漢", "", "0x10", "1,5"]
        out = list(tokens)
        for _ in range(int(rng.integers(1, 6))):
            out[int(rng.integers(len(out)))] = junk[int(rng.integers(len(junk)))]
        return " ".join(out), "junk"
    if how == 4:                                     # swap two tokens
        out = list(tokens)
        i, j = rng.integers(len(out), size=2)
        out[i], out[j] = out[j], out[i]
        return " ".join(out), "swap"
    if how == 5:                                     # wrong frame count
        n = int(rng.choice([0, -1, 1, 3, 5, 100, 10**9]))
        return text.replace("Frames: 4", f"Frames: {n}"), f"frames={n}"
    if how == 6:                                     # wrong channel count
        n = int(rng.choice([0, 1, 2, 7, 100, -2]))
        return text.replace("CHANNELS 3", f"CHANNELS {n}", 1), f"channels={n}"
    if how == 7:                                     # random binary
        return rng.integers(0, 256, size=int(rng.integers(0, 300))).astype(np.uint8).tobytes().decode("latin-1"), "binary"
    return text.replace("Spine", "Head", 1), "duplicate joint"


def fuzz_bvh(fz, n, folder):
    from keypose_addon.core.bvh import BVHError, read_bvh

    for i in range(n):
        text, how = mutate_bvh(fz.rng)
        path = folder / f"case {i} ü漢.bvh"
        path.write_bytes(text.encode("utf-8", "surrogateescape") if isinstance(text, str) else text)
        try:
            skel, clip, _ = read_bvh(path, scale=float(fz.rng.choice([0.01, 1.0])))
            if not (np.all(np.isfinite(clip.rotations)) and np.all(np.isfinite(clip.translations))):
                fz.finding("bvh", how, "read_bvh returned non-finite motion")
            fz.count("bvh", "ok")
        except BVHError as exc:
            msg = str(exc)
            if "\n" in msg.strip() or len(msg) > 600:
                fz.finding("bvh", how, "error message is not one short line", exc)
            fz.count("bvh", "BVHError")
        except Exception as exc:  # noqa: BLE001 - that is the point
            fz.finding("bvh", how, "undocumented exception", exc)
            fz.count("bvh", "CRASH")


# ---------------------------------------------------------------------------
# core
# ---------------------------------------------------------------------------
def random_skeleton(rng):
    from keypose_addon.core.database import Skeleton

    n = int(rng.integers(1, 8) if rng.random() < 0.3 else rng.integers(3, 8))
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, n)]
    offsets = rng.normal(scale=0.3, size=(n, 3))
    offsets[0] = (0, 0, 1.0)
    names = [f"J{j}" if j else "Hips" for j in range(n)]
    if rng.random() < 0.3:
        names = [f"Bone ü{j}" for j in range(n)]
    return Skeleton(names=names, parents=parents, offsets=offsets)


def random_database(rng):
    from keypose_addon.core.database import Clip, KeyPose, MotionDatabase

    skel = random_skeleton(rng)
    n_j = skel.n_joints
    clips = []
    for c in range(int(rng.integers(1, 4))):
        n = int(rng.choice([1, 5, 12, 60, 80, 100, 120, 150]))
        t = np.arange(n)[:, None]
        period = rng.uniform(5, 40)
        axes = rng.normal(size=(n_j, 3))
        amp = rng.uniform(0, 1.2, size=n_j)
        ang = np.sin(2 * np.pi * t / period + rng.uniform(0, 6.3, size=n_j)) * amp      # (n, J)
        rotvec = ang[..., None] * axes[None] / np.linalg.norm(axes, axis=1)[None, :, None]
        rotvec += rng.normal(scale=rng.choice([0.0, 0.01, 0.2]), size=rotvec.shape)
        from scipy.spatial.transform import Rotation
        rot = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(n, n_j, 4)
        if rng.random() < 0.2:
            rot[:] = rot[:1]                         # constant clip
        trans = np.zeros((n, n_j, 3))
        trans[:, 0, :2] = np.cumsum(rng.normal(scale=0.02, size=(n, 2)), axis=0)
        clips.append(Clip(f"clip {c} ü", rot, trans, fps=float(rng.choice([24, 30, 60]))))
    types = ["punch", "kick", "guard", "ü漢", "x" * 40][: int(rng.integers(1, 6))]
    kps, seen = [], set()
    for i in range(int(rng.integers(0 if rng.random() < 0.1 else 2, 12))):
        c = int(rng.integers(len(clips)))
        f = int(rng.integers(clips[c].n_frames))
        if (c, f) in seen:
            continue
        seen.add((c, f))
        kind = types[int(rng.integers(len(types)))]
        kps.append(KeyPose(c, f, kind, f"{kind}.{i:03d}"))
    return MotionDatabase(skel, clips, kps, up_axis=str(rng.choice(["Z", "Z", "Y"])))


def _db_digest(db):
    h = hashlib.sha256()
    for c in db.clips:
        h.update(c.rotations.tobytes())
        h.update(c.translations.tobytes())
    h.update(repr([(k.clip, k.row, k.type, k.label) for k in db.key_poses]).encode())
    return h.hexdigest()


def fuzz_core(fz, n):
    from keypose_addon.core.graph import build_motion_graph
    from keypose_addon.core.latent import build_latent_map
    from keypose_addon.core.mirror import MirrorError, with_mirrored_clips
    from keypose_addon.core.search import find_path, plan_sequence
    from keypose_addon.core.synthesis import synthesize

    rng = fz.rng
    for i in range(n):
        case = {"i": i}
        stage = "database"
        try:
            db = random_database(rng)
            digest = _db_digest(db)
            case["frames"] = db.n_frames
            case["key_poses"] = len(db.key_poses)
            odd = rng.random() < 0.25          # mostly valid settings, so the later stages run too
            window = int(rng.choice([-1, 0, 1, 30, 200] if odd else [2, 3, 4, 6, 8]))
            threshold = rng.choice([0.0, -1.0, float("nan"), float("inf"), 1e-12] if odd else
                                   [None, None, None, None, 1e-3, 0.05, 1.0, 1e6])
            threshold = None if threshold is None else float(threshold)
            case.update(window=window, threshold=threshold)
            stage = "graph"
            g = build_motion_graph(db, window=window, threshold=threshold)
            stage = "latent"
            if db.key_poses:
                build_latent_map(db, seed=int(rng.integers(100)))
            stage = "mirror"
            try:
                mirrored = with_mirrored_clips(db, key_poses=bool(rng.random() < 0.5))
                if len(mirrored.clips) != 2 * len(db.clips):
                    fz.finding("core", case, f"mirroring {len(db.clips)} clips gave {len(mirrored.clips)}")
            except MirrorError as exc:         # refused with a reason: the case goes on
                fz.outcomes["core:mirror:refused"] = fz.outcomes.get("core:mirror:refused", 0) + 1
                if not str(exc).strip():
                    fz.finding("core", case, "MirrorError without a message", exc)
            stage = "search"
            k = max(len(db.key_poses), 1)
            lo, hi = (-1, k + 1) if rng.random() < 0.15 else (0, k)
            picks = [int(rng.integers(lo, hi)) for _ in range(int(rng.integers(1, 4)) if rng.random() < 0.1 else
                                                              int(rng.integers(2, 4)))]
            if rng.random() < 0.2:
                picks = [str(rng.choice(["punch", "nope", "", "ü漢"])) for _ in picks]
            frames = rng.choice([None, None, None, None, -3, 0, 1, 2, 15, 60, 400])
            frames = None if frames is None else int(frames)
            cost = rng.choice([0.0, 0.0, 0.0, 3.0, 12.0, 1e9, -1.0, np.nan, np.inf])
            case.update(picks=picks, frames=frames, transition_cost=float(cost))
            if len(picks) == 2 and rng.random() < 0.5:
                paths = [find_path(g, db, picks[0], picks[1], avoid_unspecified=bool(rng.random() < 0.5),
                                   frames=frames, transition_cost=cost)]
            else:
                paths = plan_sequence(g, db, picks, avoid_unspecified=bool(rng.random() < 0.5), frames=frames,
                                      transition_cost=cost)
            stage = "synthesis"
            blend = rng.choice([None, None, 0, 1, 3, 100])
            m = synthesize(db, g, paths, blend=None if blend is None else int(blend))
            want = sum(p.output_frames for p in paths) - (len(paths) - 1)
            if m.rotations.shape[0] != want:
                fz.finding("core", case, f"synthesis gave {m.rotations.shape[0]} frames, paths say {want}")
            if not (np.all(np.isfinite(m.rotations)) and np.all(np.isfinite(m.translations))):
                fz.finding("core", case, "synthesis produced non-finite values")
            json.dumps(m.report)
            fz.count("core", "ok")
        except ValueError as exc:
            fz.count("core", f"{stage}:{type(exc).__name__}")
            if not str(exc).strip():
                fz.finding("core", case, "ValueError without a message", exc)
        except Exception as exc:  # noqa: BLE001
            fz.finding("core", case, f"undocumented exception in {stage}", exc)
            fz.count("core", "CRASH")
        else:
            pass
        if stage != "database" and _db_digest(db) != digest:
            fz.finding("core", case, "the database's arrays changed")


# ---------------------------------------------------------------------------
# CLI (bpy)
# ---------------------------------------------------------------------------
def _noise(seed):
    rng = np.random.default_rng(seed)
    return lambda bone, chan, vals: vals + rng.normal(scale=0.05, size=vals.shape)


def make_cli_inputs(folder, compat):
    """A synthetic .blend and a few BVH folders under ``folder``."""
    import bpy

    sys.path.insert(0, str(ROOT / "tests" / "blender"))
    import _scene_guard as guard

    bpy.ops.wm.read_homefile(use_empty=True)
    guard.make_walker(compat, values_hook=_noise(3), markers=guard.DEFAULT_MARKERS + (
        (0, 118, "kick.090"), (1, 1, "punch.090"), (1, 105, "Schlag ü 漢")))
    blend = folder / "walk ü 漢.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    checksum = guard.scene_checksum(compat)
    return blend, checksum, guard


def random_argv(rng, blend, bvh_dirs, labels):
    keys = labels + ["punch", "kick", "guard", "Schlag ü 漢", "uppercut", "", "123", "ü" * 70, "--from"]
    pick = lambda: keys[int(rng.integers(len(keys)))]  # noqa: E731
    cmd = str(rng.choice(["generate", "generate", "generate", "build", "import-bvh", "demo-not", "generate"]))
    argv = [cmd]
    if cmd in ("build", "import-bvh") and rng.random() < 0.7:
        argv += ["--bvh-dir", str(bvh_dirs[int(rng.integers(len(bvh_dirs)))])]
    else:
        argv += ["--blend", str(blend if rng.random() < 0.95 else blend.with_name("missing ü.blend"))]
    if cmd == "generate":
        if rng.random() < 0.1:
            argv += ["--all-pairs"]
        else:
            if rng.random() < 0.95:
                argv += ["--from", pick()]
            if rng.random() < 0.95:
                argv += ["--to", pick()]
            for _ in range(int(rng.integers(0, 3))):
                argv += ["--via", pick()]
        if rng.random() < 0.4:
            argv += ["--frames", str(rng.choice([-5, 0, 1, 2, 10, 45, 200, "x"]))]
        if rng.random() < 0.2:
            argv += ["--shortest"]
        if rng.random() < 0.2:
            argv += ["--transition-cost", str(rng.choice(["0", "4", "30", "-2", "nan", "inf", "z"]))]
    if cmd in ("generate", "build"):
        if rng.random() < 0.4:
            argv += ["--threshold", str(rng.choice(["1e-9", "0", "-1", "nan", "inf", "0.001", "0.02", "0.5",
                                                    "50", "abc"]))]
        if rng.random() < 0.4:
            argv += ["--window", str(rng.choice([-1, 0, 1, 2, 3, 6, 10, 30, 61, 500, "y"]))]
        if rng.random() < 0.1:
            argv += ["--armature", str(rng.choice(["Walker", "Nope", "ü"]))]
    if rng.random() < 0.1:
        argv += ["--scale", str(rng.choice(["auto", "0", "-2", "abc", "0.01", "nan"]))]
    if rng.random() < 0.05:
        argv += ["--bogus-option"]
    return argv


def fuzz_cli(fz, n, folder, cli, compat):
    import bpy

    blend, checksum, guard = make_cli_inputs(folder, compat)
    blend_bytes = hashlib.sha256(blend.read_bytes()).hexdigest()
    labels = [m.name for m in bpy.context.scene.timeline_markers]
    bvh_dirs = []
    for d in range(6):
        sub = folder / f"bvh set {d} ü"
        sub.mkdir()
        for f in range(int(fz.rng.integers(0, 3))):
            text, _how = mutate_bvh(fz.rng) if fz.rng.random() < 0.7 else (TINY_BVH, "valid")
            (sub / f"take {f} 漢.bvh").write_bytes(text.encode("utf-8", "surrogateescape"))
    bvh_dirs.append(folder / "no such folder")
    rng = fz.rng
    for i in range(n):
        argv = random_argv(rng, blend, bvh_dirs + [folder / "bvh set 0 ü"], labels)
        out, err = io.StringIO(), io.StringIO()
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = cli.main(list(argv))
                except SystemExit as exc:     # main() should catch it itself
                    code = exc.code
                    fz.finding("cli", argv, f"SystemExit({exc.code}) escaped main()")
        except Exception as exc:  # noqa: BLE001
            fz.finding("cli", argv, "traceback escaped main()", exc)
            fz.count("cli", "CRASH")
            continue
        text = err.getvalue()
        lines = [line for line in text.splitlines() if line.startswith("keypose:")]
        if code not in (0, 1, 2):
            fz.finding("cli", argv, f"exit code {code!r}")
        if "Traceback" in text or "Traceback" in out.getvalue():
            fz.finding("cli", argv, "traceback printed: " + text[-400:])
        if code == 2 and len(lines) != 1:
            fz.finding("cli", argv, f"exit 2 with {len(lines)} keypose: lines: {text[-400:]}")
        fz.count("cli", f"exit{code}")
        if hashlib.sha256(blend.read_bytes()).hexdigest() != blend_bytes:
            fz.finding("cli", argv, "the input .blend file changed")
            blend_bytes = hashlib.sha256(blend.read_bytes()).hexdigest()
        if "--blend" in argv and str(blend) in argv and bpy.data.filepath == str(blend):
            if guard.scene_checksum(compat) != checksum:
                fz.finding("cli", argv, "source actions or markers changed in the session")
                bpy.ops.wm.open_mainfile(filepath=str(blend))


# ---------------------------------------------------------------------------
def run(seed=None, *, bvh=3000, core=600, cli_cases=400, out=None, cli=None, compat=None, quiet=False):
    """Run the fuzz; returns the result dict (``findings`` empty when all is well)."""
    seed = int(time.time() * 1000) % 2**31 if seed is None else int(seed)
    fz = Fuzz(seed)
    t = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="keypose fuzz ü ") as tmp:
        tmp = pathlib.Path(tmp) / "dir with space 漢字"
        tmp.mkdir()
        (tmp / "bvh").mkdir()
        fuzz_bvh(fz, bvh, tmp / "bvh")
        fuzz_core(fz, core)
        if cli_cases:
            if cli is None:
                try:
                    import bpy  # noqa: F401
                except ImportError:
                    cli_cases = 0
                    print("fuzz: bpy not importable: CLI cases skipped", file=sys.stderr)
                else:
                    import keypose_addon
                    if not hasattr(bpy.types.Scene, "keypose"):
                        keypose_addon.register()
                    from keypose_addon import cli as cli_mod, compat as compat_mod
                    cli, compat = cli_mod, compat_mod
            if cli_cases:
                (tmp / "cli").mkdir()
                fuzz_cli(fz, cli_cases, tmp / "cli", cli, compat)
    result = fz.result(time.perf_counter() - t)
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)) or ".", exist_ok=True)
        with open(out, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=1, ensure_ascii=False, default=str)
    if not quiet:
        print(f"fuzz: seed {result['seed']}, {result['count']} cases {result['counts']}, "
              f"{len(result['findings'])} findings, {result['seconds']} s" + (f" -> {out}" if out else ""))
        for f in result["findings"][:20]:
            print("  FINDING", json.dumps(f, ensure_ascii=False, default=str)[:600])
    return result


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=None, help="random seed (default: from the clock; printed)")
    p.add_argument("--bvh", type=int, default=3000, help="garbled BVH cases")
    p.add_argument("--core", type=int, default=600, help="core entry-point cases")
    p.add_argument("--cli", type=int, default=400, help="CLI cases (needs bpy)")
    p.add_argument("--out", default=str(ROOT / "out" / "fuzz.json"), help="JSON result file")
    args = p.parse_args(argv)
    result = run(args.seed, bvh=args.bvh, core=args.core, cli_cases=args.cli, out=args.out)
    return 1 if result["findings"] else 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)     # bpy as a module can hang in its exit handlers
