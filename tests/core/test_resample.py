"""Clips brought to one frame rate, and the real fight set at 24, 60 and 120
fps (and half at 60): the graph still holds the key poses and joins the
types without unrequested motion, as at 30 fps."""
import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.builders import clip_bvh_text, random_motion, write_resampled_set
from keypose_addon.core import timebase
from keypose_addon.core.bvh import load_motion_set, read_bvh
from keypose_addon.core.database import Clip
from keypose_addon.core.graph import build_motion_graph
from keypose_addon.core.resample import (common_rate, resample_arrays, resample_clip, resample_row,
                                         resampled_length)
from keypose_addon.core.search import PathError, find_path
from keypose_addon.core.synthesis import synthesize


def test_duration_kept_and_frames_on_shared_times_unchanged():
    rot, trans = random_motion(61, 4, seed=3)
    clip = Clip("a", rot, trans, fps=60.0)
    half, done = resample_clip(clip, 30.0)
    assert half.n_frames == 31 and half.fps == 30.0 and done.from_frames == 61 and done.to_frames == 31
    # every second frame of the 60 fps clip is a 30 fps frame: the same pose
    np.testing.assert_allclose(np.abs(np.einsum("fjc,fjc->fj", half.rotations, rot[::2])), 1.0, atol=1e-12)
    np.testing.assert_allclose(half.translations, trans[::2], atol=1e-12)
    assert resample_clip(clip, 60.0) == (clip, None)
    for n, a, b in ((88, 30, 24), (2632, 30, 120), (100, 24, 30), (7, 25, 29.97)):
        m = resampled_length(n, a, b)
        assert abs((m - 1) / b - (n - 1) / a) <= 0.5 / b + 1e-12


def test_slerp_between_frames_and_no_sign_flips():
    angles = np.array([0.0, 0.8, 1.6, 2.4, 3.0])   # radians about z, 10 fps
    q = Rotation.from_euler("z", angles[:, None]).as_quat()[:, None, :]
    q[2] *= -1                                      # a sign flip in the source changes nothing
    trans = np.arange(5, dtype=float)[:, None, None] * np.array([1.0, 0.0, 0.0])
    rot, tr = resample_arrays(q, trans, 10.0, 40.0)
    assert rot.shape == (17, 1, 4)
    got = Rotation.from_quat(rot[:, 0]).as_euler("xyz")[:, 2]
    want = np.interp(np.arange(17) / 40.0, np.arange(5) / 10.0, angles)
    np.testing.assert_allclose(got, want, atol=1e-9)
    np.testing.assert_allclose(tr[:, 0, 0], np.arange(17) / 4.0, atol=1e-12)
    assert np.all(np.einsum("fc,fc->f", rot[1:, 0], rot[:-1, 0]) > 0)


def test_rows_and_the_common_rate():
    assert resample_row(45, 30.0, 60.0, 200) == 90
    assert resample_row(45, 60.0, 30.0, 200) == 23           # halves round up
    np.testing.assert_array_equal(resample_row([0, 10, 99], 30, 24, 80), [0, 8, 79])
    assert common_rate([30.00003, 60.0, 30.00003]) == 30.0 and common_rate([29.97, 25.0]) == 29.97
    assert common_rate([60.0, 30.0]) == 60.0                 # a tie: the first file's rate
    with pytest.raises(ValueError):
        common_rate([])


def test_bvh_writer_round_trip(tmp_path):
    """The tests' BVH writer gives back what the core reader reads."""
    from keypose_addon.core.database import Skeleton
    skel = Skeleton(names=["hips", "leg"], parents=[-1, 0], offsets=np.array([[0.0, 0.9, 0.0], [0.1, -0.4, 0.0]]),
                    world_matrix=np.eye(4))
    rot, trans = random_motion(12, 2, seed=1, translation_step=0.02)
    clip = Clip("take", rot, trans, fps=120.0)
    path = tmp_path / "take.bvh"
    path.write_text(clip_bvh_text(skel, clip, scale=0.01), encoding="utf-8")
    s2, c2, _ = read_bvh(path, scale=0.01, y_up=False)
    assert c2.fps == pytest.approx(120.0, rel=1e-8) and c2.n_frames == 12
    np.testing.assert_allclose(s2.offsets, skel.offsets, atol=1e-12)
    np.testing.assert_allclose(c2.translations, trans, atol=1e-7)
    np.testing.assert_allclose(np.abs(np.einsum("fjc,fjc->fj", c2.rotations, rot)), 1.0, atol=1e-10)


def test_load_motion_set_brings_every_file_to_one_rate(tmp_path):
    from keypose_addon.core.database import MotionDatabase, Skeleton, KeyPose
    skel = Skeleton(names=["hips", "leg"], parents=[-1, 0], offsets=np.array([[0.0, 0.9, 0.0], [0.1, -0.4, 0.0]]))
    clips = []
    for i, (n, fps) in enumerate(((31, 30.0), (61, 60.0), (41, 30.0))):
        rot, trans = random_motion(n, 2, seed=i)
        clips.append(Clip(f"c{i}", rot, trans, fps=fps))
    db = MotionDatabase(skel, clips, [KeyPose(1, 60, "end"), KeyPose(0, 10, "a")])
    js = write_resampled_set(tmp_path, db, lambda c: clips[c].fps)
    loaded = load_motion_set(tmp_path, js)
    assert loaded.frame_rate == pytest.approx(30.0, rel=1e-6)
    assert [c.n_frames for c in loaded.clips] == [31, 31, 41]
    assert [(r.name, round(r.from_fps), round(r.to_fps)) for r in loaded.resampled] == [("c1", 60, 30)]
    assert [(kp.clip, kp.row) for kp in loaded.key_poses] == [(0, 10), (1, 30)]
    up = load_motion_set(tmp_path, js, fps=60)
    assert [c.n_frames for c in up.clips] == [61, 61, 81] and len(up.resampled) == 2
    assert [(kp.clip, kp.row) for kp in up.key_poses] == [(0, 20), (1, 60)]


# ---------------------------------------------------------------------------
# the real fight set at other rates
def _measure(db, graph):
    first = {}
    for i, kp in enumerate(db.key_poses):
        if graph.key_pose_edge[i] >= 0:
            first.setdefault(kp.type, i)
    unrequested, failed = [], []
    for a, b in itertools.permutations(sorted(first), 2):
        try:
            path = find_path(graph, db, first[a], first[b])
        except PathError as exc:
            failed.append(f"{a}->{b}: {exc}")
            continue
        motion = synthesize(db, graph, [path])
        assert motion.rotations.shape[0] == path.output_frames and motion.fps == db.clips[0].fps
        unrequested.append(len(motion.report["unspecified_types"]))
    st = graph.stats
    return dict(kept=st["key_poses_reachable"] / st["key_poses"], frames=st["frames_kept"] / st["frames"],
                types=len(first), pairs=len(unrequested), failed=failed,
                unrequested=float(np.mean(unrequested)) if unrequested else np.nan)


@pytest.fixture(scope="module")
def at_30(fight_db):
    return _measure(fight_db, build_motion_graph(fight_db, timebase.graph_options(timebase.database_fps(fight_db))))


@pytest.mark.parametrize("rate", ["24", "60", "120", "half at 60"])
def test_fight_set_resampled(rate, fight_db, at_30, tmp_path):
    """Written as BVH at the new rate (slerp in time), read back and built
    with the default settings in seconds: >= 95% of the key poses kept, all
    56 type pairs generated with <= 0.1 unrequested types a motion, the key
    poses kept and the frames kept within 5% of the 30 fps graph's."""
    if rate == "half at 60":
        js = write_resampled_set(tmp_path, fight_db, lambda c: 30.0 if c % 2 == 0 else 60.0)
    else:
        js = write_resampled_set(tmp_path, fight_db, lambda c: float(rate))
    db = load_motion_set(tmp_path, js)
    fps = timebase.database_fps(db)
    assert fps == pytest.approx(30.0 if rate == "half at 60" else float(rate), rel=1e-5)
    assert len(db.key_poses) == len(fight_db.key_poses)
    for clip, source in zip(db.clips, fight_db.clips):     # durations kept within one frame
        assert abs((clip.n_frames - 1) / clip.fps - (source.n_frames - 1) / source.fps) <= 1.0 / clip.fps
    got = _measure(db, build_motion_graph(db, timebase.graph_options(fps)))
    print(f"\n{rate} fps: {got['kept']:.1%} key poses kept (30 fps: {at_30['kept']:.1%}), "
          f"{got['frames']:.1%} frames kept ({at_30['frames']:.1%}), {got['pairs']} pairs, "
          f"mean unrequested types {got['unrequested']:.3f}")
    assert got["kept"] >= 0.95
    assert got["types"] == 8 and got["pairs"] == 56 and not got["failed"], got["failed"]
    assert got["unrequested"] <= 0.1
    assert abs(got["kept"] - at_30["kept"]) <= 0.05 * at_30["kept"]
    assert abs(got["frames"] - at_30["frames"]) <= 0.05 * at_30["frames"]
