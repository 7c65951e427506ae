"""Inertialization: the transition alternative to Kovar's cross-fade.

A cross-fade shows a mixture of the two takes on every frame of the
transition.  Inertialization switches to the incoming take at once and
carries the difference between the takes at the switch frame as an offset
that decays to zero: the incoming take plays unmixed underneath, only
displaced by an offset that dies out smoothly.

At the switch (the first frame of the blend inside the transition window,
frame 0 when the blend spans the window) the offset is
``x0 = out[s] - inc[s]`` and its rate ``v0 = (out[s+1] - inc[s+1]) - x0``, so
the output starts exactly on the outgoing pose moving at the outgoing
velocity.  Over the ``n`` blend frames it follows the cubic Hermite curve
``x(t) = h00(t/n) x0 + h10(t/n) n v0`` that reaches zero with zero velocity at
``t = n``, where the incoming take continues untouched (``n = 1``: a hard cut).  Rotations carry the
offset as a rotation vector (``out = exp(x) * inc``, left-multiplied),
translations and the root position additively.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def decay(k: int, x0, v0):
    """Offsets (k, ...) at t = 0 .. k-1 of the Hermite decay from ``x0``, rate ``v0``."""
    tau = (np.arange(k, dtype=np.float64) / float(k)).reshape((-1,) + (1,) * np.ndim(x0))
    h00 = 2 * tau ** 3 - 3 * tau ** 2 + 1
    h10 = tau ** 3 - 2 * tau ** 2 + tau
    return h00 * x0 + h10 * float(k) * v0


def _rotation_offset(qa, qb):
    """Rotation vectors of qa * qb^-1 over (k, ..., 4) quaternions."""
    shape = qa.shape[:-1]
    rel = Rotation.from_quat(qa.reshape(-1, 4)) * Rotation.from_quat(qb.reshape(-1, 4)).inv()
    return rel.as_rotvec().reshape(shape + (3,))


def _apply_rotation_offset(rotvec, q):
    shape = q.shape
    return (Rotation.from_rotvec(rotvec.reshape(-1, 3)) * Rotation.from_quat(q.reshape(-1, 4))).as_quat() \
        .reshape(shape)


def _offsets(a, b, span):
    """Offsets (len(a), ...) decaying from ``a[0] - b[0]`` over ``span`` frames, zero after."""
    x0 = a[0] - b[0]
    v0 = (a[1] - b[1]) - x0 if len(a) > 1 and span > 1 else np.zeros_like(x0)
    out = np.zeros_like(np.asarray(a, dtype=np.float64))
    n = min(span, len(a))
    out[:n] = decay(span, x0, v0)[:n]
    return out


def inertialize(out, inc, lead=0, span=None):
    """(rot, trans, root_rot, root_pos) of a transition window: ``out``'s
    frames up to ``lead``, then ``inc``'s frames plus the offset from ``out``
    at frame ``lead``, decaying over ``span`` frames (default: the rest of
    the window).  Both runs have attributes ``rot (k, J, 4)``,
    ``trans (k, J, 3)``, ``root_rot (k, 4)``, ``root_pos (k, 3)``."""
    k = len(out.rot)
    lead = int(min(max(lead, 0), k - 1))
    span = k - lead if span is None else int(max(span, 1))
    o = slice(lead, k)

    def rotations(qa, qb):
        r = _rotation_offset(qa[o][:2], qb[o][:2])
        tail = _apply_rotation_offset(_offsets(np.concatenate([r, np.zeros((k - lead - len(r),) + r.shape[1:])]),
                                               np.zeros((k - lead,) + r.shape[1:]), span), qb[o])
        return np.concatenate([qa[:lead], tail])

    def additive(xa, xb):
        return np.concatenate([xa[:lead], xb[o] + _offsets(xa[o], xb[o], span)])

    return (rotations(out.rot, inc.rot), additive(out.trans, inc.trans),
            rotations(out.root_rot, inc.root_rot), additive(out.root_pos, inc.root_pos))
