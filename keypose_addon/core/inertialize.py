"""Inertialization: the transition alternative to Kovar's cross-fade.

A cross-fade shows a mixture of the two takes on every frame of the
transition.  Inertialization switches to the incoming take at once and
carries the difference between the takes at the switch frame as an offset
that decays to zero: the incoming take plays unmixed underneath, only
displaced by an offset that dies out smoothly.

At the switch (frame 0 of the transition window) the offset is
``x0 = out[0] - inc[0]`` and its rate ``v0 = (out[1] - inc[1]) - x0``, so the
output starts exactly on the outgoing pose moving at the outgoing velocity.
Over the ``k`` frames of the window it follows the cubic Hermite curve
``x(t) = h00(t/k) x0 + h10(t/k) k v0`` that reaches zero with zero velocity at
``t = k``, where the incoming take continues untouched.  Rotations carry the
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


def _offsets(a, b, k):
    x0 = a[0] - b[0]
    v0 = (a[1] - b[1]) - x0 if k > 1 else np.zeros_like(x0)
    return decay(k, x0, v0)


def inertialize(out, inc):
    """(rot, trans, root_rot, root_pos) of a transition window: ``inc``'s
    frames plus the decaying offset from ``out`` (both runs with attributes
    ``rot (k, J, 4)``, ``trans (k, J, 3)``, ``root_rot (k, 4)``, ``root_pos (k, 3)``)."""
    k = len(out.rot)
    r = _rotation_offset(out.rot[:2], inc.rot[:2])
    rot = _apply_rotation_offset(_offsets(r, np.zeros_like(r), k), inc.rot)
    rr = _rotation_offset(out.root_rot[:2], inc.root_rot[:2])
    root_rot = _apply_rotation_offset(_offsets(rr, np.zeros_like(rr), k), inc.root_rot)
    trans = inc.trans + _offsets(out.trans, inc.trans, k)
    root_pos = inc.root_pos + _offsets(out.root_pos, inc.root_pos, k)
    return rot, trans, root_rot, root_pos
