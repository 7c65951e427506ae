"""Clips brought to one frame rate: slerp for rotations, linear for translations.

A motion graph compares windows frame by frame, so every clip of a set
must play at one rate.  ``resample_clip`` re-times one clip to a new rate
keeping its duration: the last frame stays at the same time (within half a
frame of the new rate), every new frame interpolates the two source frames
around its time (``scipy.spatial.transform.Slerp`` per joint, vectorised
over frames; translations linearly).  ``resample_row`` maps a frame index
(a key pose) to the nearest frame of the resampled clip.  ``common_rate``
picks the rate of a set: the most common one.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .database import Clip

RATE_DECIMALS = 3     # rates equal to 1e-3 fps are one rate (29.97 vs 30 are two)


@dataclass(frozen=True)
class Resampled:
    """What one clip's resampling did (for the import report)."""
    name: str
    from_fps: float
    to_fps: float
    from_frames: int
    to_frames: int

    def describe(self) -> str:
        return (f"{self.name}: {nominal_fps(self.from_fps):.4g} -> {nominal_fps(self.to_fps):.4g} fps "
                f"({self.from_frames} -> {self.to_frames} frames)")


def nominal_fps(fps) -> float:
    """The rate a file means: BVH frame times are written with a few digits
    (0.0333333 s is 30.00003 fps), so a rate within 1e-4 (relative) of a
    whole number is that number; others (29.97) stay as they are."""
    fps = float(fps)
    whole = round(fps)
    return float(whole) if whole > 0 and abs(fps - whole) <= 1e-4 * fps else fps


def same_rate(a, b) -> bool:
    return round(nominal_fps(a), RATE_DECIMALS) == round(nominal_fps(b), RATE_DECIMALS)


def common_rate(rates) -> float:
    """The most common of ``rates`` (as ``nominal_fps``, rounded to 1e-3 fps);
    a tie goes to the rate that comes first."""
    rounded = [round(nominal_fps(r), RATE_DECIMALS) for r in rates]
    if not rounded:
        raise ValueError("no frame rates given")
    counts = Counter(rounded)
    best = max(counts.values())
    chosen = next(r for r in rounded if counts[r] == best)
    return nominal_fps(next(float(r) for r, k in zip(rates, rounded) if k == chosen))


def resampled_length(n_frames: int, from_fps: float, to_fps: float) -> int:
    """Frames of a clip of ``n_frames`` at ``from_fps`` played at ``to_fps``:
    the same duration from its first to its last frame, to the nearest frame."""
    span = (int(n_frames) - 1) * float(to_fps) / float(from_fps)
    return int(np.floor(span + 0.5 + 1e-9)) + 1


def resample_row(row, from_fps: float, to_fps: float, n_frames_after: int):
    """Nearest resampled frame of source frame(s) ``row``."""
    out = np.floor(np.asarray(row, dtype=np.float64) * float(to_fps) / float(from_fps) + 0.5 + 1e-9)
    out = np.clip(out.astype(np.int64), 0, int(n_frames_after) - 1)
    return int(out) if np.ndim(out) == 0 else out


def resample_arrays(rotations, translations, from_fps: float, to_fps: float):
    """(rotations (F', J, 4) xyzw, translations (F', J, 3)) of a clip
    re-timed from ``from_fps`` to ``to_fps`` (see the module docstring).
    Output quaternions keep the sign of the previous frame (no flips)."""
    rotations = np.asarray(rotations, dtype=np.float64)
    translations = np.asarray(translations, dtype=np.float64)
    n, n_joints = rotations.shape[:2]
    m = resampled_length(n, from_fps, to_fps)
    src_t = np.arange(n) / float(from_fps)
    t = np.minimum(np.arange(m) / float(to_fps), src_t[-1])
    if n == 1:
        return np.repeat(rotations, m, axis=0), np.repeat(translations, m, axis=0)
    # translations: linear between the two frames around each time
    pos = t * float(from_fps)
    lo = np.minimum(np.floor(pos + 1e-9).astype(np.int64), n - 2)
    u = np.clip(pos - lo, 0.0, 1.0)[:, None, None]
    trans = translations[lo] * (1.0 - u) + translations[lo + 1] * u
    rot = np.empty((m, n_joints, 4))
    for j in range(n_joints):     # one Slerp per joint, each over all frames
        rot[:, j] = Slerp(src_t, Rotation.from_quat(rotations[:, j]))(t).as_quat()
    # keep each joint's quaternion on the hemisphere of the frame before
    flips = np.einsum("fjc,fjc->fj", rot[1:], rot[:-1]) < 0
    sign = np.concatenate([np.ones((1, n_joints)), np.where(np.cumsum(flips, axis=0) % 2, -1.0, 1.0)])
    return rot * sign[:, :, None], trans


def resample_clip(clip: Clip, fps: float) -> tuple[Clip, Resampled | None]:
    """``clip`` at ``fps`` and what was done (None when its rate is already
    ``fps``: the clip itself is returned)."""
    if same_rate(clip.fps, fps):
        return clip, None
    rot, trans = resample_arrays(clip.rotations, clip.translations, clip.fps, fps)
    out = Clip(name=clip.name, rotations=rot, translations=trans, fps=float(fps), first_frame=clip.first_frame)
    return out, Resampled(clip.name, float(clip.fps), float(fps), clip.n_frames, out.n_frames)
