"""Windowed distance: the blockwise GEMM path against the per-pair reference."""
import numpy as np
import pytest

from keypose_addon.core.alignment import apply_floor_transform
from keypose_addon.core.windowed import (WindowedDistance, diagonal_window_sum, total_weight,
                                         window_alignment, windowed_distance,
                                         windowed_distance_reference)


def random_clip(rng, frames, joints=5, drift=(0.0, 0.0)):
    """A smooth random motion walking along ``drift`` (m per frame)."""
    t = np.arange(frames)[:, None, None]
    body = rng.normal(scale=0.3, size=(1, joints, 3)) + 0.2 * np.sin(0.3 * t + rng.uniform(0, 6, (1, joints, 3)))
    body = body + rng.normal(scale=0.02, size=(frames, joints, 3))
    body[..., 0] += drift[0] * t[..., 0]
    body[..., 1] += drift[1] * t[..., 0]
    return body


@pytest.mark.parametrize("k", [1, 2, 3, 7, 10, 16])
def test_diagonal_window_sum_matches_naive(k):
    X = np.random.default_rng(k).normal(size=(30 + k - 1, 25 + k - 1))
    naive = np.zeros((30, 25))
    for t in range(k):
        naive += X[t:t + 30, t:t + 25]
    assert np.allclose(diagonal_window_sum(X, k), naive)
    v = np.linspace(0.2, 1.0, k)
    weighted = sum(v[t] * X[t:t + 30, t:t + 25] for t in range(k))
    assert np.allclose(diagonal_window_sum(X, k, v), weighted)


@pytest.mark.parametrize("k,up", [(1, 2), (4, 2), (10, 2), (5, 1), (6, 0)])
def test_gemm_path_matches_reference_float64(k, up):
    rng = np.random.default_rng(10 + k)
    A = random_clip(rng, 37, drift=(0.05, 0.02))
    B = random_clip(rng, 29, drift=(-0.04, 0.03)) + [7.0, -4.0, 0.0]
    w = rng.uniform(0.5, 2.0, 5)
    ref = windowed_distance_reference(A, B, w, k, up=up)
    got = windowed_distance(A, B, w, k, up=up, dtype=np.float64, block=8)
    assert got.shape == ref.shape == (37 - k + 1, 29 - k + 1)
    assert np.allclose(got, ref, rtol=1e-10, atol=1e-10 * ref.max())


def test_frame_weights_match_reference():
    rng = np.random.default_rng(3)
    A, B = random_clip(rng, 20), random_clip(rng, 18)
    w = rng.uniform(0.5, 2.0, 5)
    v = np.array([0.1, 0.5, 1.0, 0.5, 0.1])
    ref = windowed_distance_reference(A, B, w, 5, frame_weights=v)
    got = windowed_distance(A, B, w, 5, frame_weights=v, dtype=np.float64)
    assert np.allclose(got, ref, rtol=1e-10, atol=1e-12)
    assert total_weight(w, 5, v) == pytest.approx(v.sum() * w.sum())


@pytest.mark.parametrize("stride", [1, 3, 5])
def test_float32_matches_float64_relative_to_window_energy(stride):
    """float32 GEMMs: the error is bounded by a small multiple of eps32
    (6e-8) times the window energies (sum of weighted squared body-relative
    coordinates), whatever the position on the floor (clips placed 30 m
    away): nothing of the size of a floor position enters the GEMMs.  The
    bound 2e-6 is ~30 eps32, room for sums of k*J products."""
    rng = np.random.default_rng(4)
    A = random_clip(rng, 120, drift=(0.04, 0.0)) + [30.0, 30.0, 0.0]
    B = random_clip(rng, 90, drift=(0.0, -0.05))
    w = rng.uniform(0.5, 2.0, 5)
    eng64 = WindowedDistance([A, B], w, 10, dtype=np.float64, stride=stride)
    eng32 = WindowedDistance([A, B], w, 10, dtype=np.float32, stride=stride)
    (a0, a1), (b0, b1) = eng64.clip_window_range(0), eng64.clip_window_range(1)
    d64 = eng64.tile(a0, a1, b0, b1)
    d32 = eng32.tile(a0, a1, b0, b1).astype(np.float64)
    energy = eng64.rho[a0:a1, None] + eng64.rho[None, b0:b1]
    assert np.max(np.abs(d32 - d64) / energy) < 2e-6
    assert np.allclose(d64, windowed_distance_reference(A, B, w, 10)[::stride, ::stride], rtol=1e-9)


@pytest.mark.parametrize("stride,separation", [(1, 0), (1, 1), (2, 1), (3, 2)])
def test_windows_crossing_clips_are_invalid(stride, separation):
    rng = np.random.default_rng(5)
    clips = [random_clip(rng, 12), random_clip(rng, 3), random_clip(rng, 9)]
    eng = WindowedDistance(clips, np.ones(5), 4, stride=stride, separation=separation)
    ranges = [eng.clip_window_range(c) for c in range(3)]
    assert [b - a for a, b in ranges] == [len(range(0, 9, stride)), 0, len(range(0, 6, stride))]
    expect = np.zeros(eng.n_windows, dtype=bool)
    for c, (a, b) in enumerate(ranges):
        expect[a:b] = True
        assert np.all(eng.clip_of_window[a:b] == c)
        assert np.array_equal(eng.frame_of_window[a:b], np.arange(0, 12, stride)[:b - a])
    assert np.array_equal(eng.valid, expect)
    d = eng.tile(0, eng.n_windows, 0, eng.n_windows)
    assert np.all(np.isinf(d[~expect])) and np.all(np.isinf(d[:, ~expect]))
    assert np.all(np.isfinite(d[np.ix_(expect, expect)]))
    ref = windowed_distance_reference(clips[0], clips[2], np.ones(5), 4)[::stride, ::stride]
    (a0, a1), (b0, b1) = ranges[0], ranges[2]
    assert np.allclose(d[a0:a1, b0:b1], ref, rtol=2e-5, atol=1e-6)


@pytest.mark.parametrize("k,stride", [(6, 3), (6, 2), (7, 3), (10, 4), (5, 5), (4, 3)])
def test_lattice_equals_the_full_grid_subsampled(k, stride):
    """The grouped GEMMs (q frames stacked per inner row) give exactly the
    full grid at the lattice points, also when q does not divide k."""
    rng = np.random.default_rng(k * 10 + stride)
    A = random_clip(rng, 41, drift=(0.03, 0.0))
    B = random_clip(rng, 33, drift=(0.0, 0.02)) + [3.0, 1.0, 0.0]
    w = rng.uniform(0.5, 2.0, 5)
    full = windowed_distance(A, B, w, k, dtype=np.float64)
    lattice = windowed_distance(A, B, w, k, dtype=np.float64, stride=stride)
    assert np.allclose(lattice, full[::stride, ::stride], rtol=1e-10, atol=1e-12)
    assert np.allclose(lattice, windowed_distance_reference(A, B, w, k)[::stride, ::stride], rtol=1e-9)


def test_alignment_recovers_a_moved_copy():
    rng = np.random.default_rng(6)
    A = random_clip(rng, 40, drift=(0.03, 0.01))
    theta, x0, z0 = 1.1, 4.0, -2.5
    # B is A moved by T^-1, so T(theta, x0, z0) maps B back onto A
    c, s = np.cos(theta), np.sin(theta)
    shifted = A.copy()
    shifted[..., 0] -= x0
    shifted[..., 1] -= z0
    B = shifted.copy()
    B[..., 0] = c * shifted[..., 0] + s * shifted[..., 1]
    B[..., 1] = -s * shifted[..., 0] + c * shifted[..., 1]
    w = np.ones(5)
    d, th, tx, tz = window_alignment(A, B, [3, 20], [3, 20], w, 8)
    assert np.all(d < 1e-9)
    assert np.allclose(th, theta) and np.allclose(tx, x0) and np.allclose(tz, z0)
    back = apply_floor_transform(B[3:11], th[0], tx[0], tz[0])
    assert np.allclose(back, A[3:11])
    grid = windowed_distance(A, B, w, 8, dtype=np.float64)
    assert np.allclose(np.diag(grid), 0.0, atol=1e-9)


@pytest.mark.parametrize("stride", [1, 3])
def test_real_fight_clips_match_reference(fight_db, stride):
    """Real mocap (2 clips, 60-frame subsets): GEMM path (float32 and
    float64) against the per-pair reference; float32 within 1e-4 relative
    (the smallest distances here are ~1e-3 of the window energy, and the
    float32 error is ~1e-7 of it)."""

    w = fight_db.joint_weights
    A = fight_db.positions(0)[100:160]
    B = fight_db.positions(10)[50:110]
    ref = windowed_distance_reference(A, B, w, 10, up=fight_db.up)[::stride, ::stride]
    d64 = windowed_distance(A, B, w, 10, up=fight_db.up, dtype=np.float64, block=16, stride=stride)
    d32 = windowed_distance(A, B, w, 10, up=fight_db.up, dtype=np.float32, block=16, stride=stride)
    assert np.allclose(d64, ref, rtol=1e-10)
    assert np.max(np.abs(d32 - ref) / ref) < 1e-4


def test_lattice_with_frame_weights_matches_reference():
    rng = np.random.default_rng(8)
    A, B = random_clip(rng, 30), random_clip(rng, 26)
    w = rng.uniform(0.5, 2.0, 5)
    v = np.array([0.2, 0.6, 1.0, 1.0, 0.6, 0.2])
    ref = windowed_distance_reference(A, B, w, 6, frame_weights=v)[::3, ::3]
    got = windowed_distance(A, B, w, 6, frame_weights=v, dtype=np.float64, stride=3)
    assert np.allclose(got, ref, rtol=1e-10, atol=1e-12)
    got32 = windowed_distance(A, B, w, 6, frame_weights=v, stride=3)
    assert np.allclose(got32, ref, rtol=1e-4, atol=1e-5 * ref.max())
