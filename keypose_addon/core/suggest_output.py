"""Suggested key poses out of the core: scored against known key poses (tests
and benchmarks), written as a key-pose JSON, placed on the latent map."""
from __future__ import annotations

import numpy as np

from .alignment import pairwise_posture_distance
from .suggest_candidates import UNKNOWN


# ---------------------------------------------------------------------------
# scoring against known key poses (tests and benchmarks)
# ---------------------------------------------------------------------------
def score_suggestions(suggestions, truth, *, tolerance: int = 5, known_types=None) -> dict:
    """Recall, precision and type accuracy of ``suggestions`` against
    ``truth`` (``(clip, frame, type)`` triples).  A true key pose is found
    when a suggestion of its clip lies within ``tolerance`` frames; its type
    is right when the nearest such suggestion has its type, or, for a type
    not in ``known_types`` (nothing labelled to learn it from), when that
    suggestion is "unknown".  A suggestion is correct (precision) when a true
    key pose of its clip lies within ``tolerance``."""
    known = None if known_types is None else set(known_types)
    by_clip = {}
    for s in suggestions:
        by_clip.setdefault(s.clip, []).append(s)
    found = right = right_strict = 0
    for clip, frame, kind in truth:
        cands = by_clip.get(clip, [])
        if not cands:
            continue
        gaps = np.abs(np.array([s.frame for s in cands]) - frame)
        best = int(np.argmin(gaps))
        if gaps[best] > tolerance:
            continue
        found += 1
        got = cands[best].type
        right_strict += got == kind
        right += got == kind or (known is not None and kind not in known and got == UNKNOWN)
    truth_by_clip = {}
    for clip, frame, _ in truth:
        truth_by_clip.setdefault(clip, []).append(frame)
    correct = sum(1 for s in suggestions
                  if s.clip in truth_by_clip
                  and np.min(np.abs(np.array(truth_by_clip[s.clip]) - s.frame)) <= tolerance)
    n_truth = len(truth)
    return {"key_poses": n_truth, "suggestions": len(suggestions), "found": found, "correct": correct,
            "recall": found / n_truth if n_truth else float("nan"),
            "precision": correct / len(suggestions) if suggestions else float("nan"),
            "type_accuracy": right / found if found else float("nan"),
            "type_accuracy_strict": right_strict / found if found else float("nan")}


# ---------------------------------------------------------------------------
# output: key-pose JSON, map positions
# ---------------------------------------------------------------------------
def _file_key(name: str) -> str:
    return name if name.lower().endswith(".bvh") else f"{name}.bvh"


def keypose_json(db, result: SuggestionResult, *, min_confidence: float = 0.0, include_marked: bool = True) -> dict:
    """The suggestions as a key-pose table in the import format
    ``{clip file: [{"frame": row, "type": name, ...}]}`` (rows 0-based, the
    BVH frame for imported clips), each entry with its ``confidence`` and
    ``"suggested": true``; unknown ones of a possible new type carry
    ``"new_type": "new1"`` and so on.  With ``include_marked`` the labelled
    key poses are listed too (``"suggested": false``, confidence 1), so the
    file fed back with ``--keyposes`` marks everything.  Suggestions under
    ``min_confidence`` are left out (unknown ones have confidence 0)."""
    table = {_file_key(c.name): [] for c in db.clips}
    if include_marked:
        for kp in db.key_poses:
            table[_file_key(db.clips[kp.clip].name)].append(
                {"frame": int(kp.row), "type": kp.type, "confidence": 1.0, "suggested": False})
    for s in result.suggestions:
        if s.confidence < min_confidence:
            continue
        entry = {"frame": int(s.frame), "type": s.type, "confidence": round(float(s.confidence), 4),
                 "suggested": True, "kinds": list(s.kinds)}
        if s.group >= 0:
            entry["new_type"] = f"new{s.group + 1}"
        table[_file_key(db.clips[s.clip].name)].append(entry)
    for entries in table.values():
        entries.sort(key=lambda e: e["frame"])
    return {k: v for k, v in table.items() if v}


def map_positions(db, latent_map, suggestions, *, k: int = 3) -> np.ndarray:
    """Where suggestions sit on a latent map, ``(n, 2)`` in its (u, v): the
    average of the map positions of the ``k`` key poses on the map nearest to
    each (posture distance of the single frame), weighted by closeness.  A
    suggestion is not part of the map's MDS, so this places it among the
    poses it resembles without moving them."""
    kps = np.asarray(latent_map.key_poses, dtype=np.int64)
    if not len(suggestions) or not len(kps):
        return np.zeros((0, 2))
    coords = np.asarray(latent_map.coords, dtype=np.float64).reshape(-1, 2)
    clouds = np.stack([db.positions(s.clip)[s.frame] for s in suggestions])
    mapped = db.key_pose_positions()[kps]
    d = pairwise_posture_distance(clouds, mapped, db.joint_weights, up=db.up)
    kk = min(k, len(kps))
    near = np.argsort(d, axis=1, kind="stable")[:, :kk]
    dn = np.take_along_axis(d, near, axis=1)
    w = 1.0 / (dn + 1e-6 * (1.0 + dn.mean()))
    return (coords[near] * w[:, :, None]).sum(axis=1) / w.sum(axis=1, keepdims=True)
