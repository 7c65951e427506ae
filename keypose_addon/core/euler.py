"""Rotations as Euler curves an animator can edit.

Blender bones in an Euler rotation mode (the BVH importer gives every bone
its file's channel order) get F-curves of angles.  A rotation has two Euler
decompositions, ``(a, b, c)`` and ``(a + pi, pi - b, c + pi)``, each also up
to whole turns; scipy returns the canonical one (middle angle within
+-90 degrees), which jumps to the other near gimbal lock: the pose at every
key is right, but the curves spike by half a turn, Blender interpolates a
spin between the two keys, and any retiming or sub-frame sampling shows it.
Here every frame takes the decomposition nearest the previous frame's (what
Blender's own ``to_euler(order, compatible)`` and its Discontinuity (Euler)
Filter do), then whole turns are unwrapped.
"""
from __future__ import annotations

import numpy as np

_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def _wrapped_l1(d):
    """Sum over the three angles of |d| taken modulo a whole turn."""
    return np.abs((d + np.pi) % (2.0 * np.pi) - np.pi).sum(axis=-1)


def continuous_euler(quats, order: str) -> np.ndarray:
    """Euler angles (F, 3) in Blender's (X, Y, Z) slots for rotation mode
    ``order`` (``'XYZ'`` ... ``'ZYX'``: X applied first for ``'XYZ'``) of
    xyzw quaternions (F, 4), continuous from frame to frame.  Quaternions
    (F, J, 4) of several joints give (F, J, 3), each joint continuous on its own.

    The choice between the two decompositions is symmetric (switching from
    either one costs the same), so it reduces to one comparison per step of
    the canonical angles and a running parity: vectorised, no loop over
    frames."""
    order = order.upper()
    if order not in _ORDERS:
        raise ValueError(f"not a Blender Euler rotation mode: {order!r}")
    quats = np.asarray(quats, dtype=np.float64)
    joints = quats.shape[1:-1] if quats.ndim == 3 else None
    quats = quats.reshape(-1, 4)
    angles = canonical_euler(quats, order.lower())
    # frames on axis 0, joints (if any) on axis 1
    angles = angles.reshape((-1,) + (joints or ()) + (3,))
    other = np.stack([angles[..., 0] + np.pi, np.pi - angles[..., 1], angles[..., 2] + np.pi], axis=-1)
    if len(angles) > 1:
        stay = _wrapped_l1(angles[1:] - angles[:-1])
        switch = _wrapped_l1(other[1:] - angles[:-1])
        first = np.zeros((1,) + stay.shape[1:], dtype=np.int64)
        parity = np.concatenate([first, np.cumsum(switch < stay, axis=0)]) % 2
        angles = np.where(parity[..., None] == 1, other, angles)
        angles = np.unwrap(angles, axis=0)
    xyz = np.empty_like(angles)
    for k, axis in enumerate(order):
        xyz[..., "XYZ".index(axis)] = angles[..., k]
    return xyz


def canonical_euler(quats, seq: str) -> np.ndarray:
    """Angles (..., 3) of xyzw quaternions (..., 4) about the extrinsic axis
    sequence ``seq`` ('xyz' applies x first, as Blender's XYZ does): what
    ``Rotation.from_quat(q).as_euler(seq)`` gives (to 2e-15; the same
    quaternion algorithm, Bernardes and Viollet 2022), in numpy: scipy's
    per-rotation cost was a fifth of importing a thousand short takes.  At
    gimbal lock (middle angle within 1e-7 of +-90 degrees) the whole turn
    goes into the first angle and the third is 0, as scipy does: any split
    of it is the same rotation."""
    q = np.asarray(quats, dtype=np.float64)
    q = q / np.sqrt(np.einsum("...i,...i->...", q, q))[..., None]
    i, j, k = ("xyz".index(a) for a in seq)
    sign = (i - j) * (j - k) * (k - i) // 2          # +1 for an even permutation of xyz
    w = q[..., 3]
    a, b = w - q[..., j], q[..., i] + q[..., k] * sign
    c, d = q[..., j] + w, q[..., k] * sign - q[..., i]
    mid = 2.0 * np.arctan2(np.hypot(c, d), np.hypot(a, b))
    half_sum, half_diff = np.arctan2(b, a), np.arctan2(d, c)
    at_zero, at_pi = np.abs(mid) <= 1e-7, np.abs(mid - np.pi) <= 1e-7
    first = np.where(at_zero, 2.0 * half_sum, np.where(at_pi, -2.0 * half_diff, half_sum - half_diff))
    third = np.where(at_zero | at_pi, 0.0, (half_sum + half_diff) * sign)
    out = np.stack([first, mid - 0.5 * np.pi, third], axis=-1)
    out[out < -np.pi] += 2.0 * np.pi
    out[out > np.pi] -= 2.0 * np.pi
    return out


def euler_quats(euler, order: str) -> np.ndarray:
    """xyzw quaternions (..., 4) of Euler angles (..., 3) stored in Blender's
    (X, Y, Z) slots, rotation mode ``order`` (X applied first for ``'XYZ'``):
    what ``Rotation.from_euler(order.lower(), angles in order)`` gives (the
    same composition, the same sign), written out in numpy: scipy's per-call
    and per-rotation costs were most of reading a thousand short takes."""
    order = order.upper()
    if order not in _ORDERS:
        raise ValueError(f"not a Blender Euler rotation mode: {order!r}")
    half = 0.5 * np.asarray(euler, dtype=np.float64)
    q = None
    for axis in order:
        k = "XYZ".index(axis)
        e = np.zeros(half.shape[:-1] + (4,))
        e[..., k] = np.sin(half[..., k])
        e[..., 3] = np.cos(half[..., k])
        # extrinsic: each later axis turns the result about the fixed frame (left product)
        q = e if q is None else quat_multiply(e, q)
    return q


def quat_multiply(a, b):
    """Hamilton product a b of xyzw quaternions (..., 4), vectorised over the
    leading axes (frames, joints): one pass instead of a Rotation per joint."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)
