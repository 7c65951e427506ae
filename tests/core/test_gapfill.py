"""Continuing from a pose outside the graph and filling a gap between two
poses: continuity at the start, exact length, the end pose, no pops; on a
small hand-built graph and on the real fight set (left-out clip)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keypose_addon.core.alignment import apply_floor_transform, posture_distance
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, forward_kinematics
from keypose_addon.core.gapfill import PoseFrames, clip_pose, fill_gap, window_row
from keypose_addon.core.gapfill_frames import carry_velocity
from keypose_addon.core.graph import build_motion_graph
from keypose_addon.core.quality import frame_jumps, source_stats
from keypose_addon.core.search import PathError
from keypose_addon.core.synthesis import _Frames
from keypose_addon.core.windowed import windowed_distance_reference

from tests.core.test_synthesis import skeleton, walking_clip


@pytest.fixture(scope="module")
def small():
    clips = [walking_clip("walk_a", 80, 0.0, 0.0, 0.01),
             walking_clip("walk_b", 70, 1.3, 2.0, -0.02, root_loc=(-1.0, 0, 2.0)),
             walking_clip("walk_c", 60, 2.5, -1.0, 0.015, root_rot_deg=-60.0)]
    kps = [KeyPose(0, 5, "stance", "stance"), KeyPose(1, 50, "punch", "punch"), KeyPose(2, 40, "kick", "kick")]
    db = MotionDatabase(skeleton(), clips, kps)
    g = build_motion_graph(db)           # blend-checked transitions, as users get them
    # a take the graph has never seen: other phase, heading and turn
    other = walking_clip("other", 90, 0.7, 0.5, -0.012, speed=0.028)
    return db, g, other


def body(db, positions):
    return positions[..., db.root:, :]


def fk(db, rot, trans):
    return body(db, forward_kinematics(db.skeleton, rot, trans))


def check_fill(db, motion, start: PoseFrames, n_frames, end_positions=None, slack=1.0):
    """The behaviour a user sees: frame count, continuity, no pop, end pose.
    ``slack``: allowed factor on the source's largest step (the synthetic
    walks move at a constant speed, so their largest step is their usual one
    and a fill's correction of a centimetre per frame goes above it)."""
    assert motion.n_frames == n_frames
    pos = fk(db, motion.rotations, motion.translations)
    start_pos = fk(db, start.rotations[-1:], start.translations[-1:])
    stats = source_stats(db)
    steps = frame_jumps(np.concatenate([start_pos, pos]))
    assert steps[0] < stats["source_jump_p99_m"], "the first frame jumps away from the start pose"
    assert steps.max() <= slack * stats["source_jump_max_m"] + 1e-9, "a step larger than any in the source"
    if end_positions is not None:
        assert np.linalg.norm(pos[-1] - end_positions, axis=-1).max() < 1e-3
    return pos


def test_window_row_matches_the_per_pair_reference(small):
    db, g, other = small
    k = 6
    ctx = forward_kinematics(db.skeleton, other.rotations[30:36], other.translations[30:36])
    row = window_row(db, ctx, k)
    off = db.clip_offsets
    w = db.joint_weights
    for c in range(len(db.clips)):
        ref = windowed_distance_reference(ctx, db.positions(c), w, k, up=db.up)[0] / (k * w.sum())
        got = row[off[c]:off[c + 1]]
        assert np.allclose(got[:len(ref)], ref, rtol=1e-6, atol=1e-9)
        assert np.all(np.isinf(got[len(ref):]))


def test_gap_between_two_poses_of_an_unseen_take(small):
    db, g, other = small
    start = PoseFrames(other.rotations[10:20], other.translations[10:20], "start")
    for n in (5, 20, 30, 45):
        end = PoseFrames(other.rotations[19 + n + 1:19 + n + 2], other.translations[19 + n + 1:19 + n + 2], "end")
        m = fill_gap(db, g, start, end, frames=n)
        target = fk(db, end.rotations, end.translations)[0]
        check_fill(db, m, start, n + 1, target, slack=1.15)
        assert m.report["gap_frames"] == n
        assert m.report["end_error_m"] < 1e-3
        assert m.rotations.shape == (n + 1, db.skeleton.n_joints, 4)
        # the joints above the root are written at rest, as the synthesis does
        assert np.allclose(m.rotations[:, 0], [0, 0, 0, 1]) and np.allclose(m.translations[:, 0], 0)


def test_a_gap_cut_from_a_take_of_the_database_is_filled_by_that_take(small):
    """With an exact length and a target pose every run of every clip is a
    candidate, ranked by how the corrected fill will look: a gap cut out of
    a take the database holds is refilled with that take's own rows (one
    piece, no transition, nothing left to correct)."""
    db, g, other = small
    clip = db.clips[1]
    start = clip_pose(db, 1, 24, before=9)
    end = clip_pose(db, 1, 55)
    m = fill_gap(db, g, start, end, frames=30)
    assert [sg["transition"] for sg in m.report["segments"]] == [False]
    assert m.report["segments"][0]["clip"] == clip.name and m.report["segments"][0]["start"] == 25
    truth = fk(db, clip.rotations[25:56], clip.translations[25:56])
    assert np.linalg.norm(fk(db, m.rotations, m.translations) - truth, axis=-1).max() < 1e-3


def test_continue_to_a_key_pose_reaches_its_posture(small):
    db, g, other = small
    start = PoseFrames(other.rotations[40:50], other.translations[40:50], "playhead")
    k = next(i for i in range(len(db.key_poses)) if g.key_pose_edge[i] >= 0)
    kp = db.key_poses[k]
    ref = body(db, db.positions(kp.clip))[kp.row]
    for frames in (None, 40):
        m = fill_gap(db, g, start, kp.label, frames=frames)
        pos = check_fill(db, m, start, m.n_frames, slack=1.15)
        if frames is not None:
            assert m.n_frames == frames + 1
        # wherever it arrives on the floor, the last frame is the key pose
        w = np.ones(len(ref))
        _, th, x0, z0 = posture_distance(pos[-1], ref, w, up=db.up)
        assert np.linalg.norm(pos[-1] - apply_floor_transform(ref, th, x0, z0, up=db.up), axis=-1).max() < 1e-3
        assert m.key_pose_frames == [m.n_frames - 1]


def test_end_pose_of_another_take_is_reached_wherever_the_motion_arrives(small):
    db, g, other = small
    start = PoseFrames(other.rotations[10:20], other.translations[10:20])
    far = clip_pose(db, 2, 33)                # a frame of another take, metres away on the floor
    m = fill_gap(db, g, start, far, frames=30, place_end=False)
    pos = check_fill(db, m, start, 31, slack=1.15)
    ref = fk(db, far.rotations, far.translations)[0]
    _, th, x0, z0 = posture_distance(pos[-1], ref, np.ones(len(ref)), up=db.up)
    assert np.linalg.norm(pos[-1] - apply_floor_transform(ref, th, x0, z0, up=db.up), axis=-1).max() < 1e-3


def test_requests_that_cannot_be_answered_say_why(small):
    db, g, other = small
    start = PoseFrames(other.rotations[10:20], other.translations[10:20])
    with pytest.raises(PathError, match="frames"):
        fill_gap(db, g, start, "punch", frames=0)
    with pytest.raises(PathError, match="unknown end key pose"):
        fill_gap(db, g, start, "uppercut")
    with pytest.raises(PathError, match="joints"):
        fill_gap(db, g, PoseFrames(other.rotations[:5, :4], other.translations[:5, :4]), "punch")
    with pytest.raises(PathError, match="quaternions"):
        PoseFrames(np.zeros((2, db.skeleton.n_joints, 4)))


# ---------------------------------------------------------------------------
# real data: the graph of the fight set without one clip, windows of that clip
def left_out(db, name):
    """(database without the clip named ``name``, its graph, that clip)."""
    leave = next(c for c, clip in enumerate(db.clips) if name in clip.name)
    keep = [c for c in range(len(db.clips)) if c != leave]
    remap = {c: i for i, c in enumerate(keep)}
    sub = MotionDatabase(db.skeleton, [db.clips[c] for c in keep],
                         [KeyPose(remap[kp.clip], kp.row, kp.type, kp.label) for kp in db.key_poses
                          if kp.clip in remap], up_axis=db.up_axis, root=db.root, joint_weights=db.joint_weights)
    return sub, build_motion_graph(sub), db.clips[leave]


@pytest.fixture(scope="module")
def fight_left_out(fight_db):
    return left_out(fight_db, "walk-back_active")


@pytest.mark.parametrize("n", [5, 15, 30, 45])
def test_fight_gaps_of_a_left_out_clip(fight_left_out, n):
    sub, g, clip = fight_left_out
    for s in range(10, clip.n_frames - n - 1, 40):
        start = PoseFrames(clip.rotations[s - 10:s], clip.translations[s - 10:s])
        end = PoseFrames(clip.rotations[s + n:s + n + 1], clip.translations[s + n:s + n + 1])
        m = fill_gap(sub, g, start, end, frames=n)
        check_fill(sub, m, start, n + 1, fk(sub, end.rotations, end.translations)[0])


def test_fight_continue_from_any_frame_to_a_punch(fight_left_out):
    sub, g, clip = fight_left_out
    start = PoseFrames(clip.rotations[60:70], clip.translations[60:70], "playhead")
    m = fill_gap(sub, g, start, "punch")
    check_fill(sub, m, start, m.n_frames)
    assert m.report["to"] == "punch" and m.report["unspecified_types"] == []
    assert m.report["end_error_m"] < 1e-3


def test_carried_velocity_leaves_the_start_moving_and_keeps_the_end():
    """A fill that would leave a moving start at rest (a straight blend, a
    mean of candidates) moves off at the start's own speed (and, asked to,
    its acceleration), decays back onto the fill by ``span`` frames and never
    touches the end pose."""
    J, n, span = 4, 20, 8

    def frames(x, angle):
        """Frames at root positions x (m, along x) turned ``angle`` (rad) about z, every joint alike."""
        q = Rotation.from_rotvec(np.outer(angle, [0.0, 0.0, 1.0])).as_quat()
        x = np.asarray(x, dtype=np.float64)
        trans = np.zeros((len(x), J, 3))
        trans[:, :, 0] = x[:, None]
        return _Frames(np.repeat(q[:, None], J, axis=1), trans, q, np.stack([x, 0 * x, 0 * x], axis=1))

    context = frames([-0.02, 0.0], [-0.05, 0.0])          # 2 cm and 0.05 rad per frame up to the start
    still = frames(np.zeros(n), np.zeros(n))
    moved = carry_velocity(still, context, span)
    assert 0.6 * 0.02 < moved.root_pos[0, 0] <= 0.02 + 1e-12, "the first step goes on at the start's speed"
    angle = Rotation.from_quat(moved.rot[0]).as_rotvec()[:, 2]
    assert np.all((angle > 0.6 * 0.05) & (angle <= 0.05 + 1e-12))
    assert np.all(np.diff(moved.root_pos[:span, 0])[3:] < 0), "then it eases back"
    for name in ("rot", "trans", "root_rot", "root_pos"):
        assert np.allclose(getattr(moved, name)[span:], getattr(still, name)[span:]), name
    # a run already moving on at the start's speed is left alone
    going = frames(0.02 * np.arange(1, n + 1), 0.05 * np.arange(1, n + 1))
    same = carry_velocity(going, context, span)
    for name in ("rot", "trans", "root_rot", "root_pos"):
        assert np.allclose(getattr(same, name), getattr(going, name)), name
    # speeding up (1 then 2 cm per frame): with the acceleration the run is expected to step 3 cm
    faster = frames([-0.03, -0.02, 0.0], np.zeros(3))
    steady = frames(0.02 * np.arange(1, n + 1), np.zeros(n))
    assert np.allclose(carry_velocity(steady, faster, span).root_pos, steady.root_pos)
    ahead = carry_velocity(steady, faster, span, acceleration=1.0).root_pos[:, 0] - steady.root_pos[:, 0]
    assert ahead[0] > 0.6 * 0.01 and np.allclose(ahead[span:], 0.0)


def test_fight_gaps_leave_the_start_at_its_own_speed(fight_db, monkeypatch):
    """Gaps cut from a strike take the graph has never seen (the second slash
    clip, left out): the fill's first step follows the motion before the gap
    (per joint, the difference of the two steps) closer than without carrying
    the start's velocity, and the end pose stays exact."""
    import keypose_addon.core.gapfill as gapfill

    sub, g, clip = left_out(fight_db, "slash_normal_002")
    n = 15

    def mismatch():
        out = []
        for s in range(10, clip.n_frames - n - 1, 30):
            start = PoseFrames(clip.rotations[s - 10:s], clip.translations[s - 10:s])
            end = PoseFrames(clip.rotations[s + n:s + n + 1], clip.translations[s + n:s + n + 1])
            m = fill_gap(sub, g, start, end, frames=n)
            check_fill(sub, m, start, n + 1, fk(sub, end.rotations, end.translations)[0])
            ctx = fk(sub, start.rotations[-2:], start.translations[-2:])
            first = fk(sub, m.rotations[:1], m.translations[:1])[0]
            out.append(np.linalg.norm((first - ctx[1]) - (ctx[1] - ctx[0]), axis=-1).mean())
        return float(np.mean(out))

    carried = mismatch()
    monkeypatch.setattr(gapfill, "CARRY_S", 0.0)
    plain = mismatch()
    print("first-step mismatch (m), carried / not:", carried, plain)
    assert carried < 0.6 * plain, (carried, plain)
