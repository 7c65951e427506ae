"""Kovar's posture distance in closed form.

    D(p, q) = min over (theta, x0, z0) of sum_i w_i ||p_i - T(theta, x0, z0) q_i||^2

``T`` rotates about the vertical axis (``up``) by ``theta`` and then
translates in the floor plane; the paper writes it Y-up, here the vertical
axis is a parameter (Blender: Z).  ``theta`` turns the first floor axis
towards the second (counter-clockwise seen from above for Z-up).

Weighted sums, not means, exactly as in the paper: with ``W = sum w``,
``P = sum w p`` (floor components), ``Q`` likewise, and

    A = sum w (pa qa + pb qb) - (Pa Qa + Pb Qb) / W
    B = sum w (pb qa - pa qb) - (Pb Qa - Pa Qb) / W

the optimum is ``theta = atan2(B, A)``, ``t = (P - R(theta) Q) / W`` and

    D = Spp + Sqq - |P|^2/W - |Q|^2/W + sum w (pu - qu)^2 - 2 sqrt(A^2 + B^2)

with ``Spp = sum w |p_floor|^2``.  Every term is a weighted sum of products,
so all-pairs distances reduce to matrix products (``pairwise_posture_distance``).
"""
from __future__ import annotations

import numpy as np


def floor_axes(up: int):
    """The two floor axes for vertical axis ``up``, in right-handed order."""
    return {0: (1, 2), 1: (2, 0), 2: (0, 1)}[int(up)]


def _split(points, up):
    a, b = floor_axes(up)
    return points[..., a], points[..., b], points[..., up]


def posture_distance(p, q, weights, up: int = 2):
    """Distance between point clouds ``p`` and ``q`` of shape (..., n, 3),
    batched over leading axes, and the transform aligning ``q`` onto ``p``.
    Returns ``(D, theta, x0, z0)`` (arrays of the batch shape)."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), p.shape[-2:-1])
    total = w.sum()
    pa, pb, pu = _split(p, up)
    qa, qb, qu = _split(q, up)
    Pa, Pb = pa @ w, pb @ w
    Qa, Qb = qa @ w, qb @ w
    A = (pa * qa + pb * qb) @ w - (Pa * Qa + Pb * Qb) / total
    B = (pb * qa - pa * qb) @ w - (Pb * Qa - Pa * Qb) / total
    theta = np.arctan2(B, A)
    c, s = np.cos(theta), np.sin(theta)
    x0 = (Pa - (c * Qa - s * Qb)) / total
    z0 = (Pb - (s * Qa + c * Qb)) / total
    spp = (pa * pa + pb * pb) @ w - (Pa * Pa + Pb * Pb) / total
    sqq = (qa * qa + qb * qb) @ w - (Qa * Qa + Qb * Qb) / total
    vertical = ((pu - qu) ** 2) @ w
    d = spp + sqq + vertical - 2.0 * np.hypot(A, B)
    return np.maximum(d, 0.0), theta, x0, z0


def pairwise_posture_distance(P, Q, weights, up: int = 2, dtype=np.float64):
    """All-pairs distances between clouds ``P`` (m, n, 3) and ``Q`` (k, n, 3),
    as a (m, k) matrix, with three matrix products (inner sizes 2n, 2n, n)."""
    P = np.asarray(P, dtype=dtype)
    Q = np.asarray(Q, dtype=dtype)
    w = np.asarray(weights, dtype=dtype)
    total = w.sum()
    pa, pb, pu = _split(P, up)
    qa, qb, qu = _split(Q, up)
    Pa, Pb, Qa, Qb = pa @ w, pb @ w, qa @ w, qb @ w
    left = np.concatenate([pa * w, pb * w], axis=1)
    A = left @ np.concatenate([qa, qb], axis=1).T
    B = np.concatenate([pb * w, -pa * w], axis=1) @ np.concatenate([qa, qb], axis=1).T
    A -= (np.outer(Pa, Qa) + np.outer(Pb, Qb)) / total
    B -= (np.outer(Pb, Qa) - np.outer(Pa, Qb)) / total
    spp = (pa * pa + pb * pb) @ w - (Pa * Pa + Pb * Pb) / total
    sqq = (qa * qa + qb * qb) @ w - (Qa * Qa + Qb * Qb) / total
    vertical = (pu * pu) @ w
    vertical_q = (qu * qu) @ w
    cross = (pu * w) @ qu.T
    d = spp[:, None] + sqq[None, :] + vertical[:, None] + vertical_q[None, :] - 2.0 * cross
    d -= 2.0 * np.hypot(A, B)
    return np.maximum(d, 0.0)


def apply_floor_transform(points, theta, x0, z0, up: int = 2):
    """``T(theta, x0, z0) points``: rotate about the vertical axis, then move
    in the floor plane.  ``points`` (..., 3); scalars or broadcastable arrays."""
    points = np.asarray(points, dtype=np.float64)
    a, b = floor_axes(up)
    c, s = np.cos(theta), np.sin(theta)
    out = points.copy()
    out[..., a] = c * points[..., a] - s * points[..., b] + x0
    out[..., b] = s * points[..., a] + c * points[..., b] + z0
    return out


def floor_rotation_matrix(theta, up: int = 2) -> np.ndarray:
    """3x3 matrix of the rotation used by ``apply_floor_transform``."""
    a, b = floor_axes(up)
    m = np.eye(3)
    c, s = np.cos(theta), np.sin(theta)
    m[a, a], m[a, b], m[b, a], m[b, b] = c, -s, s, c
    return m
