"""Quality measures: pop detector, transition jumps, foot skate."""
import numpy as np
import pytest

from keypose_addon.core.database import Clip, MotionDatabase, Skeleton
from keypose_addon.core.quality import (detect_pops, foot_joints, foot_skate, frame_jumps,
                                        max_joint_jump, motion_quality, source_stats,
                                        transition_excess, transition_jumps)

NAMES = ["joint_Root", "Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "Hand_R", "LeftAnkle"]


def test_foot_joints_by_name():
    assert [NAMES[j] for j in foot_joints(NAMES)] == ["Foot_L", "Toes_L", "LeftAnkle"]
    assert foot_joints(["Hips", "Spine"]) == []


def walker(n=40, speed=0.01):
    """Two joints: a hips point moving 1 cm per frame and a 'foot' point."""
    p = np.zeros((n, 2, 3))
    p[:, 0, 0] = speed * np.arange(n)
    p[:, 0, 2] = 1.0
    p[:, 1] = p[:, 0] - [0, 0, 0.9]
    return p


def test_pop_detector_finds_the_jump():
    p = walker()
    assert max_joint_jump(p) == pytest.approx(0.01)
    assert len(detect_pops(p, 0.02)) == 0
    p[25:, 1, 1] += 0.08            # the foot pops 8 cm sideways between frames 24 and 25
    assert max_joint_jump(p) == pytest.approx(np.hypot(0.01, 0.08))
    assert list(detect_pops(p, 0.02)) == [24]
    assert frame_jumps(p).shape == (39,)


def test_transition_jumps_only_count_steps_touching_transition_frames():
    p = walker()
    p[10:, 0, 0] += 0.05                       # a jump outside the transition
    mask = np.zeros(40, bool)
    mask[20:25] = True
    mean, mx = transition_jumps(p, mask)
    assert mx == pytest.approx(0.01) and mean == pytest.approx(0.01)
    p[22:, 0, 0] += 0.03                       # and one inside it
    assert transition_jumps(p, mask)[1] == pytest.approx(0.04)
    assert transition_jumps(p, np.zeros(40, bool)) == (0.0, 0.0)
    ref = np.full(39, np.nan)
    ref[19:25] = 0.01
    excess, ref_max = transition_excess(p, mask, ref)
    assert excess == pytest.approx(0.03) and ref_max == pytest.approx(0.01)


def test_foot_skate_counts_planted_sliding_only():
    n, fps = 60, 30.0
    p = np.zeros((n, 1, 3))
    t = np.arange(n)
    # frames 0..29 planted and sliding at 0.3 m/s; 30..59 lifted 20 cm and swinging at 3 m/s
    p[:30, 0, 0] = 0.3 / fps * t[:30]
    p[30:, 0, 0] = p[29, 0, 0] + 3.0 / fps * (t[30:] - 29)
    p[30:, 0, 2] = 0.2
    p[:, 0, 2] += 0.07                          # ankle height above the floor does not matter
    speed, steps = foot_skate(p, [0], up=2, fps=fps)
    assert steps == 29
    assert speed == pytest.approx(0.3)
    p[:30, 0, 0] = 0.0                          # planted without sliding
    assert foot_skate(p, [0], up=2, fps=fps)[0] == pytest.approx(0.0)
    # vertical axis Y: the same motion with Y as height
    q = p[:, :, [0, 2, 1]]
    q[:30, 0, 0] = 0.3 / fps * t[:30]
    assert foot_skate(q, [0], up=1, fps=fps)[0] == pytest.approx(0.3)


def test_source_stats_and_motion_quality():
    J = len(NAMES)
    sk = Skeleton(names=NAMES, parents=[-1, 0, 1, 2, 3, 4, 1, 3],
                  offsets=[[0, 0, 0], [0, 0, 1], [0.1, 0, 0], [0, 0, -0.45], [0, 0, -0.45],
                           [0.1, 0, -0.05], [0.3, 0, 0.4], [0, 0, -0.4]])
    rng = np.random.default_rng(0)
    clips = []
    for c in range(2):
        n = 50
        trans = np.zeros((n, J, 3))
        trans[:, 1, 0] = np.cumsum(rng.uniform(0, 0.02, n))
        clips.append(Clip(f"c{c}", np.tile([0, 0, 0, 1.0], (n, J, 1)), trans))
    db = MotionDatabase(sk, clips)
    stats = source_stats(db)
    jumps = np.concatenate([frame_jumps(db.positions(c)) for c in range(2)])
    assert stats["source_jump_p99_m"] == pytest.approx(np.percentile(jumps, 99))
    assert stats["source_jump_max_m"] == pytest.approx(jumps.max())
    # the feet translate with the hips while planted: skate = hips speed
    hips_speed = np.concatenate([np.diff(c.translations[:, 1, 0]) for c in clips]) * 30
    assert stats["source_foot_skate_m_s"] == pytest.approx(hips_speed.mean())
    pos = db.positions(0)
    q = motion_quality(db, pos, np.zeros(len(pos), bool), 30.0)
    assert q["max_joint_jump_m"] == pytest.approx(frame_jumps(pos).max())
    assert q["transition_jump_max_m"] == 0.0
    assert set(q) >= {"foot_skate_m_s", "source_jump_p99_m", "source_jump_max_m"}


def test_fight_source_statistics_are_plausible(fight_db):
    s = source_stats(fight_db)
    assert 0.0 < s["source_jump_mean_m"] < s["source_jump_p99_m"] < s["source_jump_max_m"] < 0.6
    # mocap feet do not glide: under 0.5 m/s while planted on average
    assert s["source_foot_skate_m_s"] < 0.5
    assert [fight_db.skeleton.names[j] for j in foot_joints(fight_db.skeleton.names)] == \
        ["Foot_L", "Toes_L", "Foot_R", "Toes_R"]


def test_each_figure_beside_the_source_by_the_same_measure(fight_db):
    """A source clip played back as a 'result' scores like the source on
    every figure it shares (same measure), and nothing is blended."""
    from keypose_addon.core.quality import motion_quality, source_stats

    db = fight_db
    src = source_stats(db)
    assert 0.005 <= src["source_accel_over_p99_share"] <= 0.015     # p99: about 1% above it
    c = max(range(len(db.clips)), key=lambda i: db.clips[i].n_frames)
    q = motion_quality(db, db.positions(c), np.zeros(db.clips[c].n_frames, bool), db.clips[c].fps)
    pairs = q["quality_vs_source"]
    assert set(pairs) == {"foot_skate_m_s", "toe_skate_m_s", "max_joint_jump_m", "blended_share",
                          "accel_over_source_p99_share"}
    assert pairs["blended_share"] == [0.0, 0.0]
    assert pairs["max_joint_jump_m"][0] <= pairs["max_joint_jump_m"][1]
    assert pairs["accel_over_source_p99_share"][0] <= 0.05
    for key in ("foot_skate_m_s", "toe_skate_m_s"):
        assert 0 < pairs[key][0] < 3 * pairs[key][1]
