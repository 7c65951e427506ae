"""Kovar's closed-form posture distance: invariances, exactness, batching."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from keypose_addon.core.alignment import (apply_floor_transform, floor_axes, pairwise_posture_distance,
                                          posture_distance)


def cloud(seed, n=7, spread=1.0):
    rng = np.random.default_rng(seed)
    return rng.normal(scale=spread, size=(n, 3)), rng.uniform(0.5, 2.0, size=n)


def brute_force_distance(p, q, w, up):
    """min over a fine theta grid of the weighted distance, translation solved
    exactly for each theta (independent of the closed form)."""
    best = np.inf
    for theta in np.linspace(-np.pi, np.pi, 20001):
        qt = apply_floor_transform(q, theta, 0.0, 0.0, up)
        a, b = floor_axes(up)
        shift = ((p - qt) * w[:, None]).sum(0) / w.sum()
        qt[:, a] += shift[a]
        qt[:, b] += shift[b]
        best = min(best, float((w * ((p - qt) ** 2).sum(1)).sum()))
    return best


@pytest.mark.parametrize("up", [0, 1, 2])
def test_distance_to_itself_is_zero(up):
    p, w = cloud(1)
    d, theta, x0, z0 = posture_distance(p, p, w, up)
    assert abs(d) < 1e-12
    assert abs(theta) < 1e-9 and abs(x0) < 1e-9 and abs(z0) < 1e-9


@pytest.mark.parametrize("up", [0, 1, 2])
def test_closed_form_is_the_minimum(up):
    p, w = cloud(2)
    q, _ = cloud(3)
    d = posture_distance(p, q, w, up)[0]
    assert d == pytest.approx(brute_force_distance(p, q, w, up), rel=1e-6)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), theta=st.floats(-np.pi, np.pi), x0=st.floats(-50, 50),
       z0=st.floats(-50, 50), up=st.sampled_from([0, 1, 2]), which=st.sampled_from(["p", "q"]))
def test_invariant_under_vertical_rotation_and_floor_translation(seed, theta, x0, z0, up, which):
    p, w = cloud(seed)
    q, _ = cloud(seed + 1)
    d0 = posture_distance(p, q, w, up)[0]
    if which == "p":
        d1 = posture_distance(apply_floor_transform(p, theta, x0, z0, up), q, w, up)[0]
    else:
        d1 = posture_distance(p, apply_floor_transform(q, theta, x0, z0, up), w, up)[0]
    # absolute positions up to 50 m change the rounding of the centroid
    # terms: 1e-6 of the clouds' energy (the value d is a difference of)
    energy = float((w * (p ** 2).sum(1)).sum() + (w * (q ** 2).sum(1)).sum())
    assert abs(d1 - d0) <= 1e-6 * max(d0, 1e-3 * energy)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), theta=st.floats(-3.1, 3.1), x0=st.floats(-20, 20),
       z0=st.floats(-20, 20), up=st.sampled_from([0, 1, 2]))
def test_recovers_a_known_transform(seed, theta, x0, z0, up):
    q, w = cloud(seed)
    p = apply_floor_transform(q, theta, x0, z0, up)
    d, th, tx, tz = posture_distance(p, q, w, up)
    assert d < 1e-9
    assert np.allclose(apply_floor_transform(q, th, tx, tz, up), p, atol=1e-8)
    assert np.cos(th - theta) == pytest.approx(1.0, abs=1e-12)
    assert tx == pytest.approx(x0, abs=1e-8) and tz == pytest.approx(z0, abs=1e-8)


def test_vertical_offsets_are_not_aligned_away():
    p, w = cloud(4)
    q = p.copy()
    q[:, 2] += 0.1                       # lifted 10 cm: T cannot undo it
    assert posture_distance(p, q, w, 2)[0] == pytest.approx(0.01 * w.sum())


@pytest.mark.parametrize("up", [0, 2])
def test_batched_and_pairwise_agree_with_single_calls(up):
    rng = np.random.default_rng(5)
    P = rng.normal(size=(6, 9, 3)) + [3.0, -2.0, 1.0]
    Q = rng.normal(size=(4, 9, 3))
    w = rng.uniform(0.5, 2, 9)
    single = np.array([[posture_distance(p, q, w, up)[0] for q in Q] for p in P])
    batched = posture_distance(P[:, None], Q[None, :], w, up)[0]
    assert np.allclose(batched, single, rtol=1e-12, atol=1e-12)
    assert np.allclose(pairwise_posture_distance(P, Q, w, up), single, rtol=1e-10, atol=1e-10)
    f32 = pairwise_posture_distance(P, Q, w, up, dtype=np.float32)
    assert np.allclose(f32, single, rtol=1e-4, atol=1e-4 * single.max())
