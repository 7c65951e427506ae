"""Euler curves for Euler-mode bones: the same rotations, no half-turn flips."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keypose_addon.core.euler import canonical_euler, continuous_euler, euler_quats

ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def rotations_of(xyz, order):
    """Rotations of Blender-slot Euler angles (F, 3) in rotation mode ``order``."""
    return Rotation.from_euler(order.lower(), xyz[:, ["XYZ".index(a) for a in order]])


def through_gimbal_lock(order, n=61):
    """A smooth turn whose middle angle sweeps 60 -> 120 degrees (through the
    lock at 90) while the other two drift: scipy's canonical angles flip."""
    t = np.linspace(0.0, 1.0, n)
    angles = np.column_stack([0.3 + 0.4 * t, np.radians(60 + 60 * t), -0.2 + 0.5 * t])
    return Rotation.from_euler(order.lower(), angles)


@pytest.mark.parametrize("order", ORDERS)
def test_gimbal_lock_sweep_has_no_flip(order):
    rot = through_gimbal_lock(order)
    with pytest.warns(UserWarning, match="Gimbal lock"):          # one row sits exactly on the lock
        canonical = rot.as_euler(order.lower())
    assert np.abs(np.diff(canonical, axis=0)).max() > np.radians(150)     # the flip this guards against
    xyz = continuous_euler(rot.as_quat(), order)
    assert np.abs(np.diff(xyz, axis=0)).max() < np.radians(5)
    assert (rotations_of(xyz, order).inv() * rot).magnitude().max() < 1e-9


@pytest.mark.parametrize("order", ORDERS)
def test_random_smooth_motion_keeps_its_rotations_and_never_steps_more(order):
    rng = np.random.default_rng(ORDERS.index(order))
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.15, size=(400, 3)), axis=0))
    q = rot.as_quat() * rng.choice([-1.0, 1.0], size=(400, 1))            # signs must not matter
    xyz = continuous_euler(q, order)
    assert (rotations_of(xyz, order).inv() * rot).magnitude().max() < 1e-9
    ours = np.abs(np.diff(xyz, axis=0)).sum(axis=1)
    canon = rot.as_euler(order.lower())
    wrapped = np.abs((np.diff(canon, axis=0) + np.pi) % (2 * np.pi) - np.pi).sum(axis=1)
    assert np.all(ours <= wrapped + 1e-9)


def test_long_spin_unwraps_whole_turns():
    angle = np.linspace(0.0, 6 * np.pi, 200)                    # three turns about Z
    rot = Rotation.from_euler("z", angle[:, None])
    xyz = continuous_euler(rot.as_quat(), "XYZ")
    assert np.allclose(xyz[:, 2], angle, atol=1e-9)
    assert np.allclose(xyz[:, :2], 0.0, atol=1e-9)


def test_single_frame_and_bad_mode():
    xyz = continuous_euler([0.0, 0.0, 0.0, 1.0], "ZXY")
    assert xyz.shape == (1, 3) and np.allclose(xyz, 0.0)
    with pytest.raises(ValueError, match="Euler rotation mode"):
        continuous_euler([[0.0, 0.0, 0.0, 1.0]], "QUATERNION")


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_quats_are_scipys(order):
    """The numpy composition gives scipy's quaternions, sign included (the
    read of an action must not change by replacing scipy's call), also at the
    lock and at zero, for (F, 3) and (F, J, 3) input."""
    rng = np.random.default_rng(7)
    angles = rng.uniform(-7.0, 7.0, (400, 3))
    angles[:20, "XYZ".index(order[1])] = np.pi / 2
    angles[20:30] = 0.0
    cols = ["XYZ".index(a) for a in order]
    expected = Rotation.from_euler(order.lower(), angles[:, cols]).as_quat()
    np.testing.assert_allclose(euler_quats(angles, order), expected, rtol=0, atol=1e-15)
    got = euler_quats(angles.reshape(100, 4, 3), order)
    np.testing.assert_allclose(got.reshape(400, 4), expected, rtol=0, atol=1e-15)


def test_euler_quats_refuses_other_modes():
    with pytest.raises(ValueError):
        euler_quats(np.zeros((1, 3)), "QUATERNION")


@pytest.mark.parametrize("order", ORDERS)
def test_canonical_euler_is_scipys(order):
    """The numpy decomposition gives scipy's angles, at and near the lock (both
    signs), for unnormalised and negated quaternions, (n, 4) and (F, J, 4)."""
    seq = order.lower()
    near = [np.pi / 2, -np.pi / 2, np.pi / 2 - 5e-8, -np.pi / 2 + 5e-8, np.pi / 2 - 1e-5]
    rng = np.random.default_rng(3)
    locked = [Rotation.from_euler(seq, np.column_stack([rng.uniform(-3, 3, 20), np.full(20, m), rng.uniform(-3, 3, 20)]))
              for m in near]
    quats = np.concatenate([Rotation.random(2000, random_state=4).as_quat()] + [r.as_quat() for r in locked])
    quats = np.concatenate([quats, -quats[:500], 2.5 * quats[:500], [[0.0, 0.0, 0.0, 1.0]]])
    with pytest.warns(UserWarning, match="Gimbal lock"):
        expected = Rotation.from_quat(quats).as_euler(seq)
    got = canonical_euler(quats, seq)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13)
    np.testing.assert_allclose(canonical_euler(quats[:2000].reshape(100, 20, 4), seq).reshape(2000, 3),
                               expected[:2000], rtol=0, atol=1e-13)
