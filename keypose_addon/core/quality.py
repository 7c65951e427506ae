"""Quality measures of a synthesized motion, in metres and metres per second.

* pop detector: the largest per-frame displacement of any joint;
* transition jumps: the same measure on the frames a transition touches,
  compared with the source data's own frame-to-frame motion (its 99th
  percentile and maximum), so "no worse than the mocap itself" is testable;
* foot skate: horizontal speed of the foot joints (found by name: foot, toe,
  ankle) while they are near the floor, i.e. lower than the lowest height
  that joint reaches in the clip plus a margin;
* toe skate: horizontal speed of the toe joints while within 5 cm of their
  lowest height and not moving vertically (a second, stricter view of the
  same defect);
* acceleration: the share of frames whose largest joint acceleration
  exceeds the source clips' own 99th percentile.

Every figure of a result is reported beside the source clips' own figure by
the same measure (``quality_vs_source``).

All functions take world positions (F, J, 3) as produced by
``forward_kinematics`` and the vertical axis ``up``.
"""
from __future__ import annotations

import re

import numpy as np

from .alignment import floor_axes
from .contacts import find_legs

FOOT_KEYS = ("foot", "toe", "ankle")
# Height above the joint's lowest point in the clip that still counts as
# "planted": a few centimetres absorbs mocap jitter and heel/toe roll.
CONTACT_MARGIN_M = 0.03
TOE_MARGIN_M = 0.05
TOE_STILL_M_S = 0.1     # vertical speed below which a toe "is not moving vertically"


def foot_joints(names) -> list:
    """Indices of the joints whose names say foot / toe / ankle."""
    out = []
    for j, name in enumerate(names):
        key = re.sub(r"[^a-z]", "", str(name).lower())
        if any(k in key for k in FOOT_KEYS):
            out.append(j)
    return out


def leg_feet(db) -> tuple:
    """(feet, toes): joint indices of the ankles and toes of the legs found
    by structure (core/contacts.find_legs), the joints named foot / toe
    when the skeleton has no legs."""
    legs, _ = find_legs(db)
    if not legs:
        return foot_joints(db.skeleton.names), toe_joints(db.skeleton.names)
    feet = sorted(j for leg in legs for j in leg.points)
    toes = sorted(leg.toe for leg in legs if leg.toe >= 0) or sorted(leg.ankle for leg in legs)
    return feet, toes


def frame_jumps(positions) -> np.ndarray:
    """(F-1,) largest joint displacement between consecutive frames."""
    p = np.asarray(positions, dtype=np.float64)
    if len(p) < 2:
        return np.zeros(0)
    return np.linalg.norm(np.diff(p, axis=0), axis=-1).max(axis=1)


def max_joint_jump(positions) -> float:
    """Largest per-frame displacement of any joint (the pop detector's measure)."""
    j = frame_jumps(positions)
    return float(j.max()) if len(j) else 0.0


def detect_pops(positions, limit) -> np.ndarray:
    """Frames ``t`` where some joint moves more than ``limit`` metres from
    frame t to t+1."""
    return np.flatnonzero(frame_jumps(positions) > float(limit))


def transition_jump_mask(transition_frames) -> np.ndarray:
    """(F-1,) steps that touch a transition frame (entering, inside, leaving)."""
    m = np.asarray(transition_frames, dtype=bool)
    if len(m) < 2:
        return np.zeros(0, dtype=bool)
    return m[:-1] | m[1:]


def transition_jumps(positions, transition_frames):
    """(mean, max) of the per-frame largest joint displacement over the steps
    touching transition frames; (0, 0) when there are none."""
    jumps = frame_jumps(positions)
    mask = transition_jump_mask(transition_frames)
    if not mask.any():
        return 0.0, 0.0
    sel = jumps[mask]
    return float(sel.mean()), float(sel.max())


def foot_skate(positions, feet, up: int = 2, fps: float = 30.0, margin: float = CONTACT_MARGIN_M):
    """Mean horizontal speed (m/s) of the foot joints while planted.

    A step t -> t+1 of foot joint j counts when the joint is below
    ``min height of j in this clip + margin`` on both frames.  Returns
    ``(mean speed, number of planted steps)``."""
    return _floor_slide(positions, feet, up, fps, margin)


def _floor_slide(positions, joints, up, fps, margin, vertical_limit=None):
    """(mean horizontal speed, steps) of ``joints`` over the steps where they
    are within ``margin`` of their lowest height on both frames (and, with
    ``vertical_limit``, move slower than that vertically)."""
    p = np.asarray(positions, dtype=np.float64)
    joints = list(joints)
    if len(p) < 2 or not joints:
        return 0.0, 0
    a, b = floor_axes(up)
    f = p[:, joints]
    height = f[..., up]
    low = height <= height.min(axis=0, keepdims=True) + margin
    sel = low[:-1] & low[1:]
    if vertical_limit is not None:
        sel &= np.abs(np.diff(height, axis=0)) * float(fps) < vertical_limit
    step = np.hypot(np.diff(f[..., a], axis=0), np.diff(f[..., b], axis=0)) * float(fps)
    n = int(sel.sum())
    return (float(step[sel].mean()) if n else 0.0), n


def toe_joints(names) -> list:
    """Indices of the joints named toe (the foot joints when none is)."""
    toes = [j for j, name in enumerate(names) if "toe" in re.sub(r"[^a-z]", "", str(name).lower())]
    return toes or foot_joints(names)


def toe_skate(positions, toes, up: int = 2, fps: float = 30.0):
    """Mean horizontal toe speed (m/s) over the steps where the toe is within
    ``TOE_MARGIN_M`` of its lowest height and its vertical speed is below
    ``TOE_STILL_M_S``.  Returns ``(mean speed, number of steps)``."""
    return _floor_slide(positions, toes, up, fps, TOE_MARGIN_M, vertical_limit=TOE_STILL_M_S)


def frame_accelerations(positions) -> np.ndarray:
    """(F-2,) largest joint acceleration (second difference, metres per frame^2)."""
    p = np.asarray(positions, dtype=np.float64)
    if len(p) < 3:
        return np.zeros(0)
    return np.linalg.norm(p[2:] - 2.0 * p[1:-1] + p[:-2], axis=-1).max(axis=1)


def source_jump_p99(db) -> float:
    """``source_stats(db)["source_jump_p99_m"]`` without the rest of the
    statistics (the graph build's blend check needs only this one; the foot
    and toe skate of an hour of takes cost seconds): the same jumps, in the
    same order, so the same value."""
    cached = getattr(db, "_quality_source_stats", None)
    if cached is not None:
        return cached["source_jump_p99_m"]
    allj = np.concatenate([frame_jumps(db.positions(c)) for c in range(len(db.clips))]) if db.clips else np.zeros(0)
    return float(np.percentile(allj, 99)) if len(allj) else 0.0


def source_stats(db) -> dict:
    """Frame-to-frame statistics of the source clips (cached on the database):
    per-frame largest joint displacement (p99, max, mean) and foot skate."""
    cached = getattr(db, "_quality_source_stats", None)
    if cached is not None:
        return cached
    jumps, accels = [], []
    feet, toes = leg_feet(db)
    skate_sum, skate_n, toe_sum, toe_n = 0.0, 0, 0.0, 0
    for c, clip in enumerate(db.clips):
        p = db.positions(c)
        jumps.append(frame_jumps(p))
        accels.append(frame_accelerations(p))
        s, n = foot_skate(p, feet, db.up, clip.fps)
        skate_sum += s * n
        skate_n += n
        s, n = toe_skate(p, toes, db.up, clip.fps)
        toe_sum += s * n
        toe_n += n
    allj = np.concatenate(jumps) if jumps else np.zeros(0)
    alla = np.concatenate(accels) if accels else np.zeros(0)
    acc_p99 = float(np.percentile(alla, 99)) if len(alla) else 0.0
    stats = {
        "source_jump_p99_m": float(np.percentile(allj, 99)) if len(allj) else 0.0,
        "source_jump_max_m": float(allj.max()) if len(allj) else 0.0,
        "source_jump_mean_m": float(allj.mean()) if len(allj) else 0.0,
        "source_foot_skate_m_s": skate_sum / skate_n if skate_n else 0.0,
        "source_toe_skate_m_s": toe_sum / toe_n if toe_n else 0.0,
        "source_accel_p99_m": acc_p99,
        "source_accel_over_p99_share": float(np.mean(alla > acc_p99)) if len(alla) else 0.0,
        "source_blended_share": 0.0,
    }
    try:
        db._quality_source_stats = stats
    except AttributeError:  # pragma: no cover
        pass
    return stats


def transition_excess(positions, transition_frames, reference_steps):
    """How much more the result moves at transition steps than the source
    clips themselves do there: max over those steps of
    ``jump(step) - reference(step)`` (metres), with ``reference`` the larger
    of the two blended sources' own jump (NaN = not a transition step).
    Returns ``(max excess, max reference)``; (0, 0) without transitions."""
    jumps = frame_jumps(positions)
    ref = np.asarray(reference_steps, dtype=np.float64)
    mask = transition_jump_mask(transition_frames) & np.isfinite(ref) if len(ref) == len(jumps) else None
    if mask is None or not mask.any():
        return 0.0, 0.0
    return float((jumps[mask] - ref[mask]).max()), float(ref[mask].max())


def motion_quality(db, positions, transition_frames, fps: float, reference_steps=None) -> dict:
    """All measures of one result, JSON-safe, with the source references.
    ``reference_steps``: (F-1,) the sources' own jumps at transition steps
    (see ``transition_excess``)."""
    feet, toes = leg_feet(db)
    mean_t, max_t = transition_jumps(positions, transition_frames)
    if reference_steps is not None:
        excess, ref_max = transition_excess(positions, transition_frames, reference_steps)
    else:
        excess, ref_max = 0.0, 0.0
    skate, planted = foot_skate(positions, feet, db.up, fps)
    toe, _ = toe_skate(positions, toes, db.up, fps)
    src = source_stats(db)
    acc = frame_accelerations(positions)
    acc_share = float(np.mean(acc > src["source_accel_p99_m"])) if len(acc) else 0.0
    blended = float(np.mean(np.asarray(transition_frames, dtype=bool))) if len(transition_frames) else 0.0
    out = {
        "max_joint_jump_m": max_joint_jump(positions),
        "transition_jump_mean_m": mean_t,
        "transition_jump_max_m": max_t,
        "transition_source_jump_max_m": ref_max,
        "transition_excess_max_m": excess,
        "foot_skate_m_s": skate,
        "planted_foot_steps": planted,
        "toe_skate_m_s": toe,
        "accel_over_source_p99_share": acc_share,
        "blended_share": blended,
    }
    out.update(src)
    # each figure beside the source clips' own by the same measure
    out["quality_vs_source"] = {
        "foot_skate_m_s": [skate, src["source_foot_skate_m_s"]],
        "toe_skate_m_s": [toe, src["source_toe_skate_m_s"]],
        "max_joint_jump_m": [out["max_joint_jump_m"], src["source_jump_max_m"]],
        "blended_share": [blended, 0.0],
        "accel_over_source_p99_share": [acc_share, src["source_accel_over_p99_share"]],
    }
    return out
