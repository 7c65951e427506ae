"""Spacing of suggested key poses by type (see suggest.py): how far apart the
user marks key poses of one type, learned from the labelled clips, and the
non-maximum suppression that keeps one suggestion of a type where the user
would mark one, the stillest.

A hold in a long guard is often two or three shallow minima of speed: the
user marks one of them.  Of two suggestions of one type closer than a share
of that type's typical spacing the one where the body moves least is kept (a
key pose is where the motion pauses: the guard, the end of a reach, the top
of a kick).  Types marked in quick succession (a kick's chamber, top and
recoil) keep a short spacing; "unknown" suggestions, whose spacing nobody
has shown, are left as they are.

Whatever the type, a hold is one key pose: of the suggestions of one type
between which the body never leaves the pose (every frame between them
within ``HOLD_SHARE`` of the typical distance between key poses of one of
them) the stillest is kept, and none is kept beside a marked key pose of
that type in the same hold.  A guard held for two seconds is often several
minima of speed more than a type's spacing apart; a guard on each side of
a strike is two.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from .alignment import pairwise_posture_distance
from .suggest_candidates import SMOOTH_S

TYPE_SPACING_SHARE = 0.2     # suppress within this share of the type's typical spacing
HOLD_SHARE = 0.05            # one hold: no frame between two poses farther from both than this share
                             # of the typical posture distance between key poses
HOLD_SPACING_SHARE = 0.4     # ... and closer than this share of the type's typical spacing
BLOCK_ELEMENTS = 1_000_000   # window entries smoothed at once (rows x frames x joints x 3)


def type_spacing(key_poses, fps_of) -> dict:
    """For each labelled type marked at least twice in one clip, the typical
    time (seconds) between two consecutive marks of it in a clip: the median
    gap.  ``fps_of(clip)``: the clip's frame rate."""
    times = {}
    for kp in key_poses:
        times.setdefault((kp.type, kp.clip), []).append(kp.row / fps_of(kp.clip))
    gaps = {}
    for (kind, _), t in times.items():
        if len(t) >= 2:
            gaps.setdefault(kind, []).append(np.diff(np.sort(t)))
    return {kind: float(np.median(np.concatenate(g))) for kind, g in gaps.items()}


def body_motion(positions, fps, weights, root, rows) -> np.ndarray:
    """How much the body moves about its pelvis at each of ``rows``: the
    weighted mean joint speed relative to ``root``, per second, on positions
    smoothed like the candidates' signals.  Only a window around each row is
    smoothed (as far as the Gaussian reaches), in blocks of rows, so a long
    take costs what its suggestions cost."""
    p = np.asarray(positions)
    rows = np.asarray(rows, dtype=np.int64)
    sigma = SMOOTH_S * fps
    half = int(np.ceil(4.0 * sigma)) + 2                     # scipy truncates the Gaussian at 4 sigma
    offsets = np.arange(-half, half + 1)
    w = np.asarray(weights, dtype=np.float64)
    step = max(1, BLOCK_ELEMENTS // (len(offsets) * max(p.shape[1], 1) * 3))
    out = np.zeros(len(rows))
    for lo in range(0, len(rows), step):
        r = rows[lo:lo + step]
        idx = np.clip(r[:, None] + offsets[None, :], 0, len(p) - 1)    # the clip's ends repeat ("nearest")
        window = p[idx].astype(np.float64)
        smooth = ndimage.gaussian_filter1d(window - window[:, :, root:root + 1], sigma, axis=1, mode="nearest")
        # central difference at the row itself, one-sided at the clip's ends (as np.gradient)
        ahead = np.where(r + 1 < len(p), half + 1, half)
        behind = np.where(r > 0, half - 1, half)
        n = np.arange(len(r))
        gap = np.maximum(ahead - behind, 1)[:, None, None]
        speed = np.linalg.norm((smooth[n, ahead] - smooth[n, behind]) / gap, axis=2) * fps
        out[lo:lo + step] = speed @ w / max(float(w.sum()), 1e-12)
    return out


def suppress_per_type(clips, rows, types, stillness, spacing, fps_of, share=TYPE_SPACING_SHARE):
    """Indices of the suggestions to keep (``clips``, ``rows``, ``types``:
    one entry each) so that no two kept suggestions of one type in one clip
    are closer than ``share`` of that type's ``spacing`` (seconds; types
    without one are all kept), the stiller (higher ``stillness``) first."""
    clips = np.asarray(clips, dtype=np.int64)
    rows = np.asarray(rows, dtype=np.int64)
    types = np.asarray(types, dtype=object)
    stillness = np.asarray(stillness, dtype=np.float64)
    keep = np.ones(len(rows), bool)
    groups = {}
    for n, key in enumerate(zip(clips.tolist(), types.tolist())):
        groups.setdefault(key, []).append(n)
    for (c, t), members in groups.items():
        reach = share * spacing.get(t, 0.0) * fps_of(int(c))
        if reach <= 0 or len(members) < 2:
            continue
        members = np.asarray(members)[np.argsort(-stillness[members], kind="stable")]
        alive = np.ones(len(members), bool)
        for i in range(len(members)):        # one pass per kept suggestion of this type in this clip
            if alive[i]:
                alive[i + 1:] &= np.abs(rows[members[i + 1:]] - rows[members[i]]) >= reach
        keep[members[~alive]] = False
    return np.flatnonzero(keep)


def hold_excursion(positions, a, b, weights, up) -> float:
    """How far the body leaves the poses at rows ``a`` < ``b`` of ``positions``
    on its way between them: the largest, over the frames between, of the
    posture distance (per unit weight) to the nearer of the two.  Near 0 for
    one hold; a strike between them makes it as large as the strike."""
    w = np.asarray(weights, dtype=np.float64)
    seg = np.asarray(positions[a:b + 1])
    ends = np.asarray(positions)[[a, b]]
    d = pairwise_posture_distance(seg, ends, w, up=up, dtype=np.float32)
    return float(d.min(axis=1).max()) / max(float(w.sum()), 1e-12)


def suppress_holds(clips, rows, types, stillness, spacing, fps_of, excursion, limit, share=None,
                   marked=()):
    """Indices of the suggestions to keep (``clips``, ``rows``, ``types``: one
    entry each) so that no two kept suggestions of one type in one clip that
    are closer than ``share`` of that type's ``spacing`` (seconds) are in one
    hold (``excursion(clip, row_a, row_b)`` at most ``limit``), the stiller
    (higher ``stillness``) first; a ``marked`` key pose ((clip, row, type)
    each) counts as kept before any of them."""
    share = HOLD_SPACING_SHARE if share is None else share
    clips = np.asarray(clips, dtype=np.int64)
    rows = np.asarray(rows, dtype=np.int64)
    stillness = np.asarray(stillness, dtype=np.float64)
    keep = np.ones(len(rows), bool)
    groups = {}
    for n, key in enumerate(zip(clips.tolist(), list(types))):
        groups.setdefault(key, []).append(n)
    marks = {}
    for c, r, t in marked:
        marks.setdefault((int(c), t), []).append(int(r))
    for (c, t), members in groups.items():
        reach = share * spacing.get(t, 0.0) * fps_of(int(c))
        if reach <= 0:
            continue
        kept = np.asarray(marks.get((c, t), []), dtype=np.int64)
        for n in sorted(members, key=lambda n: -stillness[n]):     # one pass per suggestion of this type
            r = int(rows[n])
            near = kept[(np.abs(kept - r) < reach) & (kept != r)]
            if any(excursion(c, min(r, int(k)), max(r, int(k))) <= limit for k in near):
                keep[n] = False
            else:
                kept = np.append(kept, r)
    return np.flatnonzero(keep)
