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

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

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
    # scipy's lower-case sequence is extrinsic: 'xyz' applies x first, as
    # Blender's XYZ does.  Exactly at the lock scipy warns and puts the whole
    # turn into the first angle: any split of it is the same rotation.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        angles = Rotation.from_quat(quats).as_euler(order.lower())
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
