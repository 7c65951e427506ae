"""When and where each planted foot is held: plants, slides and eases.

One foot at a time.  Input: the floor positions of the foot's contact
points on every output frame and the pivot of each frame (the planted point,
-1 in the air).  Output: a floor offset per frame (added to the pose's foot)
and a ``held`` mask: the frames where the lock is fully on.

Plants.  A plant is a run of frames over which one floor position of the
pivot is held exactly (``hold``: the offset cancels the pose's drift; a
pivot change inside the run carries the offset on, so the new pivot is held
where it is then).  Every contact gives one plant, locked where the pose
shows the foot on the contact's first frame -- or, when the contact holds
requested key poses (whose frames must keep their pose), on each of them.
Two key poses inside one contact whose feet stand apart cannot both be
kept with one plant: the contact is split into two plants and the foot
slides from one to the other between them, at the place that needs the
smallest offsets.  A plant whose offset would grow beyond ``limit`` (the
pose walks away from the planted foot) is split the same way: the foot
re-plants where the pose shows it.

Eases.  Between plants the offset follows a cubic Hermite curve from the
state (offset, rate) the last plant leaves to the state the next one needs:
the rates are the ones that keep the held foot still, so the foot's velocity
is continuous at both ends (it slows into a plant and leaves it at rest,
then catches up with the pose).  Out of a plant the offset eases to zero
over ``ease_frames`` of its size, into the next one it grows from zero.
Requested key-pose frames outside contacts get offset zero; the eases fit
between them, and a plant too close to one gives up its end frames.  Inside
one contact, or when two plants are too close for both eases, the offset
slides straight from one hold to the other; a foot that lands again soon
after a lift lands with what is left of the last offset (rather than
rushing it to zero), and a slide through the air into a plant a key pose
holds takes frames from the plants if it would add more than
``AIR_SPEED_M`` a frame to the pose's own motion.

Definition used by the tests and the report: a foot is *planted* on an
output frame when its contact flag says planted and the lock is fully on
there (``held``); ease and slide frames are not planted.
"""
from __future__ import annotations

import numpy as np

REFERENCE_FPS = 30.0
EASE_MIN = 4            # frames a lock takes to ease in or out, at least (at 30 fps)
EASE_MAX = 20           # and at most
EASE_SPEED_M = 0.015    # ease speed budget: metres per frame of extra foot motion
RATE_REACH = 2.0        # a boundary rate moves an ease at most ~0.3 x this times its larger end value
AIR_SPEED_M = 0.05      # a foot in the air slides from plant to plant at most this much faster per frame


def smoothstep(x):
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def frames_at(n, scale) -> int:
    """``n`` frames at 30 fps as frames at a rate ``scale`` times faster (at least 1)."""
    return max(1, int(np.floor(n * scale + 0.5)))


def ease_frames(offset, scale: float = 1.0) -> int:
    """Frames to ease a foot that is ``offset`` metres off the pose
    (``scale``: frames of the motion's rate per frame at 30 fps)."""
    need = int(np.ceil(1.5 * float(offset) * scale / EASE_SPEED_M))
    return int(min(max(need, frames_at(EASE_MIN, scale)), frames_at(EASE_MAX, scale)))


def runs(values):
    """(start, end_exclusive, value) of the runs of equal values of a 1D array."""
    v = np.asarray(values)
    if not len(v):
        return []
    edges = np.flatnonzero(v[1:] != v[:-1]) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(v)]])
    return list(zip(starts.tolist(), ends.tolist(), v[starts].tolist()))


def _hold_forward(points, pivots, start):
    """Offsets (n, D) holding the pivot points from frame 0 on (offset
    ``start`` there), continuous across pivot changes."""
    out = np.empty((len(points), points.shape[-1]))
    prev = np.asarray(start, dtype=np.float64)
    for s, e, piv in runs(pivots):
        out[s:e] = points[s, piv] + prev - points[s:e, piv]
        prev = out[e - 1]
    return out


class Window:
    """Values (hi - lo, D) of frames lo .. hi-1, indexed by the frame itself
    (an int, an index array or a slice with both ends)."""

    def __init__(self, lo, values):
        self.lo, self.values = int(lo), values

    @property
    def hi(self) -> int:
        return self.lo + len(self.values)

    def __getitem__(self, i):
        if isinstance(i, slice):
            if not self.lo <= i.start <= i.stop <= self.hi:
                raise IndexError(f"frames {i.start}..{i.stop} outside {self.lo}..{self.hi}")
            return self.values[i.start - self.lo:i.stop - self.lo]
        if isinstance(i, (int, np.integer)):
            if not self.lo <= i < self.hi:
                raise IndexError(f"frame {i} outside {self.lo}..{self.hi}")
            return self.values[i - self.lo]
        idx = np.asarray(i) - self.lo
        if len(idx) and (idx.min() < 0 or idx.max() >= len(self.values)):
            raise IndexError(f"frames {i} outside {self.lo}..{self.hi}")
        return self.values[idx]


def hold(points, pivots, anchor, value=None, lo=0, hi=None):
    """Offsets holding the foot still over frames lo .. hi-1 (a ``Window``),
    ``value`` (default 0) on frame ``anchor``; ``pivots`` without -1 (see
    ``_filled``)."""
    hi = len(points) if hi is None else hi
    start = np.zeros(points.shape[-1]) if value is None else value
    out = np.empty((hi - lo, points.shape[-1]))
    a = anchor - lo
    out[a:] = _hold_forward(points[anchor:hi], pivots[anchor:hi], start)
    out[:a + 1] = _hold_forward(points[lo:anchor + 1][::-1], pivots[lo:anchor + 1][::-1], start)[::-1]
    return Window(lo, out)


def _filled(pivots):
    """Pivots with the air frames given the nearest contact's pivot (before, else after)."""
    p = np.asarray(pivots, dtype=np.int64)
    on = p >= 0
    if not on.any():
        return np.zeros(len(p), dtype=np.int64)
    idx = np.where(on, np.arange(len(p)), -1)
    fwd = np.maximum.accumulate(idx)
    first = int(np.flatnonzero(on)[0])
    return np.where(fwd >= 0, p[np.maximum(fwd, 0)], p[first])


class _Plant:
    __slots__ = ("start", "end", "anchor", "offsets", "contact", "landing")

    def __init__(self, start, end, anchor, offsets, contact, landing=False):
        self.start, self.end, self.anchor, self.offsets, self.contact = start, end, anchor, offsets, contact
        self.landing = landing      # locked where the foot lands (no key pose holds it): may carry an offset


def _best_slide(ha, hb, a, b, m):
    """First frame of the ``m``-frame slide between anchors a < b that needs
    the smallest offsets (hold ``ha`` before it, ``hb`` after)."""
    size_a = np.linalg.norm(ha[a:b + 1], axis=1)
    size_b = np.linalg.norm(hb[a:b + 1], axis=1)
    before = np.maximum.accumulate(size_a)                     # max |ha| over a .. t
    after = np.maximum.accumulate(size_b[::-1])[::-1]          # max |hb| over t .. b
    w0 = np.arange(1, b - a - m + 1)                           # slide frames a+w0 .. a+w0+m-1
    cost = np.maximum(before[w0 - 1], after[w0 + m])
    return a + int(w0[int(np.argmin(cost))])


def _split_limit(plant, points, piv, limit, scale, out):
    """Plants of one piece whose holds stay within ``limit``: where the hold
    would leave it the foot slides on and re-plants where the pose shows it
    at the slide's end (forward from the anchor, then backward from it)."""
    first, last, a = plant.start, plant.end, plant.anchor
    pieces = []
    while plant is not None:                     # forward from the anchor
        over = np.flatnonzero(np.linalg.norm(plant.offsets[a + 1:last], axis=1) > limit)
        if not len(over):
            break
        t = a + 1 + int(over[0])
        m = ease_frames(np.linalg.norm(plant.offsets[t]), scale)
        pieces.append(_Plant(plant.start, t, a, plant.offsets, plant.contact))
        a = t + m
        plant = _Plant(a, last, a, hold(points, piv, a, None, plant.offsets.lo, plant.offsets.hi),
                       plant.contact) if a < last else None
    if plant is not None:
        pieces.append(plant)
    head = pieces[0]
    while True:                                  # backward from the first anchor
        a = head.anchor
        over = np.flatnonzero(np.linalg.norm(head.offsets[first:a], axis=1) > limit)
        if not len(over):
            break
        t = first + int(over[-1])
        m = ease_frames(np.linalg.norm(head.offsets[t]), scale)
        head.start = t + 1
        if t - m < first:
            break
        head = _Plant(first, t - m + 1, t - m, hold(points, piv, t - m, None, head.offsets.lo, head.offsets.hi),
                      head.contact)
        pieces.insert(0, head)
    out.extend(pieces)


def _plants(points, pivots, keys, limit, scale):
    """The plants of one foot, in time order."""
    piv = _filled(pivots)
    out = []
    contacts = runs(np.asarray(pivots) >= 0)
    n = len(points)
    for n_contact, (s, e, on) in enumerate(contacts):
        if not on:
            continue
        # the frames this contact's holds are used on: to the next contacts on either side
        lo = max(contacts[n_contact - 1][0] - 1, 0) if n_contact else 0
        hi = min(contacts[n_contact + 1][1] + 1, n) if n_contact + 1 < len(contacts) else n
        inside = keys[(keys >= s) & (keys < e)]
        anchors = [int(k) for k in inside] or [s]
        holds = [hold(points, piv, k, None, lo, hi) for k in anchors]
        bounds = [s]
        for j in range(len(anchors) - 1):
            a, b = anchors[j], anchors[j + 1]
            jump = np.linalg.norm(holds[j + 1][a:b + 1] - holds[j][a:b + 1], axis=1).max()
            m = min(ease_frames(jump, scale), b - a - 1)
            w0 = _best_slide(holds[j], holds[j + 1], a, b, m) if m > 0 else b
            bounds += [w0, w0 + m]
        bounds.append(e)
        for j, (k, h) in enumerate(zip(anchors, holds)):
            piece = _Plant(bounds[2 * j], bounds[2 * j + 1], k, h, n_contact, landing=not len(inside))
            _split_limit(piece, points, piv, limit, scale, out)
    return sorted((p for p in out if p.start < p.end), key=lambda p: p.start)


def hermite(t, x0, v0, x1, v1, span):
    """(len(t), D) the cubic Hermite curve from ``x0`` with rate ``v0`` (per
    frame) at t = 0 to ``x1`` with rate ``v1`` at t = ``span``.  Each rate is
    capped so it moves the curve at most about as far as its larger end
    value (a fast pose over a long span must not swing the offset wide)."""
    x0, v0, x1, v1 = (np.asarray(v, dtype=np.float64) for v in (x0, v0, x1, v1))
    cap = RATE_REACH * max(np.linalg.norm(x0), np.linalg.norm(x1)) / float(span)

    def capped(v):
        size = np.linalg.norm(v)
        return v * (cap / size) if size > cap else v

    v0, v1 = capped(v0), capped(v1)
    u = (np.asarray(t, dtype=np.float64) / float(span))[:, None]
    u2, u3 = u * u, u * u * u
    return ((2 * u3 - 3 * u2 + 1) * x0 + (u3 - 2 * u2 + u) * span * v0 + (3 * u2 - 2 * u3) * x1
            + (u3 - u2) * span * v1)


def _leaving(p, n):
    """(offset, rate) on a plant's last frame; the rate keeps the foot still there."""
    e = p.end - 1
    return p.offsets[e], p.offsets[min(e + 1, n - 1)] - p.offsets[e]


def _arriving(p):
    """(offset, rate) on a plant's first frame; the rate keeps the foot still there."""
    s = p.start
    return p.offsets[s], p.offsets[s] - p.offsets[max(s - 1, 0)]


def _span(state, scale) -> int:
    """Frames to ease a foot from ``(offset, rate)`` to rest on the pose."""
    x, v = state
    return ease_frames(np.linalg.norm(x) + 2.0 * np.linalg.norm(v), scale)


def _fit_eases(plants, keys, n, scale):
    """Plants shortened where a key-pose frame outside them leaves no room
    for the ease toward it (never past their anchors)."""
    for i, p in enumerate(plants):
        after = keys[(keys >= p.end) & (keys < (plants[i + 1].start if i + 1 < len(plants) else n))]
        if len(after):
            p.end = max(min(p.end, int(after[0]) + 1 - _span(_leaving(p, n), scale)), p.anchor + 1)
        before = keys[(keys < p.start) & (keys >= (plants[i - 1].end if i else 0))]
        if len(before) and p.start > 0:
            p.start = min(max(p.start, int(before[-1]) + _span(_arriving(p), scale)), p.anchor)


def _join(prev, nxt, keys, points, piv, n, scale):
    """How the frames between two plants are filled: "carry" (the landing
    takes what is left of the last offset), "slide" (straight from hold to
    hold) or "ease" (out to the pose, then in); plants may give frames to a
    slide through the air that would be too fast."""
    g0, g1 = prev.end, nxt.start
    if np.any((keys >= g0) & (keys < g1)):
        return "ease"
    n_out, n_in = _span(_leaving(prev, n), scale), _span(_arriving(nxt), scale)
    if nxt.contact == prev.contact:
        return "slide"
    if g1 - g0 + 1 >= n_out + n_in:
        return "ease"
    if nxt.landing and nxt.anchor == g1:
        # a landing soon after a lift, no key pose between: the foot lands with what
        # is left of the last lock's offset (straight into a fresh lock would be too fast)
        x0, v0 = _leaving(prev, n)
        left = hermite([g1 - g0 + 1], x0, v0, 0.0 * x0, 0.0 * v0, n_out)[0] if g1 - g0 + 1 < n_out else 0.0 * x0
        nxt.offsets = hold(points, piv, g1, left, nxt.offsets.lo, nxt.offsets.hi)
        return "carry"
    # through the air into a plant a key pose holds: at most AIR_SPEED_M per frame on
    # top of the pose, the frames it lacks taken from the plants (never past their anchors)
    jump = np.linalg.norm(nxt.offsets[g1] - prev.offsets[g0 - 1])
    need = int(np.ceil(1.5 * jump / AIR_SPEED_M)) - (g1 - g0 + 1)
    if need > 0:
        take = min(need, nxt.anchor - nxt.start)
        nxt.start += take
        prev.end -= min(need - take, prev.end - 1 - prev.anchor)
    return "slide"


def plan_lock(points, pivots, key_frames=(), limit=0.3, scale: float = 1.0):
    """``(offsets (F, D), held (F,) bool)`` of one foot.  ``points (F, P, D)``:
    floor positions of its contact points, ``pivots (F,)`` the planted point
    of each frame (index into P) or -1; ``key_frames``: frames that keep
    their pose (offset 0); ``limit``: the largest offset a plant holds;
    ``scale``: frames of the motion's rate per frame at 30 fps."""
    points = np.asarray(points, dtype=np.float64)
    pivots = np.asarray(pivots)
    n = len(points)
    out = np.zeros((n, points.shape[-1]))
    held = np.zeros(n, dtype=bool)
    keys = np.unique(np.asarray([int(k) for k in key_frames if 0 <= int(k) < n], dtype=np.int64))
    plants = _plants(points, pivots, keys, limit, scale)
    _fit_eases(plants, keys, n, scale)
    plants = [p for p in plants if p.start < p.end]
    piv = _filled(pivots)
    joins = [_join(prev, nxt, keys, points, piv, n, scale) for prev, nxt in zip(plants[:-1], plants[1:])]
    for p in plants:
        out[p.start:p.end] = p.offsets[p.start:p.end]
        held[p.start:p.end] = True
    zero = (np.zeros(points.shape[-1]), np.zeros(points.shape[-1]))
    for prev, nxt, how in zip([None] + plants, plants + [None], ["ease"] + joins + ["ease"]):
        g0 = prev.end if prev is not None else 0
        g1 = nxt.start if nxt is not None else n
        gap = np.arange(g0, g1)
        if how == "slide":              # straight from the one hold to the other
            out[gap] = hermite(gap - (g0 - 1), *_leaving(prev, n), *_arriving(nxt), g1 - g0 + 1)
            continue
        if how == "carry":              # the ease out ends in the landing's offset
            out[gap] = hermite(gap - (g0 - 1), *_leaving(prev, n), *zero, _span(_leaving(prev, n), scale))
            continue
        gap_keys = keys[(keys >= g0) & (keys < g1)]
        if prev is not None:            # ease out: at rest on the pose by the first key-pose frame
            span = min(_span(_leaving(prev, n), scale), (int(gap_keys[0]) if len(gap_keys) else g1) - g0 + 1)
            t = gap[:max(span - 1, 0)]
            out[t] += hermite(t - (g0 - 1), *_leaving(prev, n), *zero, span)
        if nxt is not None and g1 > 0:  # ease in: from rest on the pose after the last key-pose frame
            span = min(_span(_arriving(nxt), scale), g1 - (int(gap_keys[-1]) if len(gap_keys) else g0 - 1))
            t = np.arange(g1 - span + 1, g1)
            out[t] += hermite(t - (g1 - span), *zero, *_arriving(nxt), span)
    return out, held
