"""The graph build's batched blend check against what synthesize really plays.

Each case builds a one-transition graph (tests/core/test_search.make_graph),
synthesizes the motion from a key pose before the transition to one after
it, and compares the played motion's joint steps at the transition with
``blend_check.transition_blend_steps`` for the same transition."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keypose_addon.core import graph as graph_module
from keypose_addon.core.blend_check import BlendTables, transition_blend_steps
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton, forward_kinematics
from keypose_addon.core.quality import frame_jumps
from keypose_addon.core.search import find_path
from keypose_addon.core.synthesis import synthesize
from tests.core.test_search import make_graph
from tests.core.test_synthesis import NAMES, OFFSETS, PARENTS, skeleton, walking_clip


def played_steps(db, a, i, b, j, k, lead=3, tail=3):
    """(steps at the transition as played, the graph's alignment, the
    synthesized motion): the largest body-joint step entering the blend and
    inside it, from a motion that plays ``lead`` rows of A before the blend."""
    kps = [KeyPose(a, max(0, i - lead), "from", "from"), KeyPose(b, min(db.clips[b].n_frames - 1, j + tail), "to", "to")]
    sub = MotionDatabase(db.skeleton, db.clips, kps, up_axis=db.up_axis, root=db.root,
                         joint_weights=db.joint_weights)
    g = make_graph(sub, [(a, i, b, j)], window=k)
    res = find_path(g, sub, 0, 1, avoid_unspecified=False)
    assert res.transitions == 1
    m = synthesize(sub, g, res, blend_mode="crossfade", foot_lock=False)   # the blend the check models
    pos = forward_kinematics(sub.skeleton, m.rotations, m.translations)[:, sub.root:]
    touched = np.flatnonzero(np.isfinite(m.reference_steps))
    assert len(touched) == k
    t = int(np.flatnonzero(g.edge_kind == graph_module.TRANSITION_EDGE)[0])
    return frame_jumps(pos)[touched], g.edge_align[t], sub


def assert_matches_synthesis(db, cases, k):
    tables = BlendTables(db)
    for a, i, b, j in cases:
        played, align, sub = played_steps(db, a, i, b, j, k)
        steps, _ = transition_blend_steps(sub, [a], [i], [b], [j - k + 1], align[None], k, tables=tables)
        assert np.abs(steps[0] - played).max() <= 1e-9, (a, i, b, j, steps[0], played)


def test_matches_synthesis_on_the_fight_set(fight_db):
    """Transitions the real graph build keeps, played through synthesize."""
    db = fight_db
    g = graph_module.build_motion_graph(db)
    k = g.window
    trans = np.flatnonzero(g.edge_kind == graph_module.TRANSITION_EDGE)
    rng = np.random.default_rng(7)
    cases = []
    for e in rng.permutation(trans):
        a, i, b, j = (int(x) for x in (g.edge_clip[e], g.edge_start[e], g.edge_to_clip[e], g.edge_to_frame[e]))
        if a != b and i >= 3 and j + 3 < db.clips[b].n_frames:
            cases.append((a, i, b, j))
        if len(cases) == 12:
            break
    assert len(cases) == 12
    assert_matches_synthesis(db, cases, k)


def general_rig_db():
    """The synthesis tests' walking rig with what BVH imports never have: rest
    rotations off identity, an animated bone location below the root, a
    scaled, rotated armature object."""
    rng = np.random.default_rng(3)
    rest = Rotation.from_rotvec(rng.normal(0, 0.4, (len(NAMES), 3))).as_quat()
    base = skeleton()
    world = base.world_matrix.copy()
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 35, degrees=True).as_matrix() * 1.7
    turn[:3, 3] = (0.4, -1.0, 0.2)
    sk = Skeleton(names=NAMES, parents=PARENTS, offsets=OFFSETS, rest_rotations=rest, world_matrix=turn @ world)
    clips = []
    for n, (count, phase, heading, turn_rate) in enumerate([(60, 0.0, 0.0, 0.01), (50, 1.3, 2.0, -0.02),
                                                             (45, 2.5, -1.0, 0.015)]):
        c = walking_clip(f"walk_{n}", count, phase, heading, turn_rate)
        trans = c.translations.copy()
        trans[:, 2] = 0.03 * np.sin(0.3 * np.arange(count) + n)[:, None] * np.array([1.0, 0.5, -0.2])
        clips.append(Clip(c.name, c.rotations, trans, fps=c.fps))
    return MotionDatabase(sk, clips, ())


def test_matches_synthesis_on_a_general_rig():
    db = general_rig_db()
    assert not BlendTables(db).const_heads
    k = 8
    assert_matches_synthesis(db, [(0, 20, 1, 19), (1, 30, 2, 40), (2, 10, 0, 50), (0, 4, 2, 12)], k)


def test_shorter_blend_and_clip_start():
    """``blend`` < window, and a transition leaving at row 0 (entering from
    the row itself: a zero step from the source)."""
    db = general_rig_db()
    k = 8
    steps_full, ref = transition_blend_steps(db, [0, 0], [0, 20], [1, 1], [12, 12], np.zeros((2, 3)), k)
    steps_short, _ = transition_blend_steps(db, [0, 0], [0, 20], [1, 1], [12, 12], np.zeros((2, 3)), k, blend=2)
    assert steps_full.shape == steps_short.shape == ref.shape == (2, k)
    assert np.all(np.isfinite(steps_full)) and np.all(steps_full >= 0)
    # a two-frame blend in the middle of the window: the first rows play A alone
    pa = forward_kinematics(db.skeleton, db.clips[0].rotations, db.clips[0].translations)[:, db.root:]
    own = np.linalg.norm(np.diff(pa[19:24], axis=0), axis=-1).max(axis=-1)
    assert np.allclose(steps_short[1, :3], own[:3], atol=1e-9)
    # the reference is the larger source step; leaving A at row 0 adds none, so B's own remains
    pb = forward_kinematics(db.skeleton, db.clips[1].rotations, db.clips[1].translations)
    assert ref[0, 0] == pytest.approx(np.linalg.norm(pb[12] - pb[11], axis=-1).max(), abs=1e-12)


def test_empty_and_order_independent(fight_db):
    db = fight_db
    steps, ref = transition_blend_steps(db, [], [], [], [], np.zeros((0, 3)), 6)
    assert steps.shape == ref.shape == (0, 6)
    rng = np.random.default_rng(11)
    n = 300
    ca = rng.integers(0, len(db.clips), n)
    cb = rng.integers(0, len(db.clips), n)
    la = np.array([c.n_frames for c in db.clips])
    ia = (rng.random(n) * (la[ca] - 6)).astype(int)
    ib = (rng.random(n) * (la[cb] - 6)).astype(int)
    align = np.c_[rng.uniform(-3, 3, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)]
    tables = BlendTables(db)
    whole, _ = transition_blend_steps(db, ca, ia, cb, ib, align, 6, tables=tables, chunk=64)
    order = rng.permutation(n)
    again, _ = transition_blend_steps(db, ca[order], ia[order], cb[order], ib[order], align[order], 6,
                                      tables=tables, chunk=1000)
    assert np.array_equal(whole[order], again)


def test_joints_outside_the_root_subtree():
    """A prop hierarchy after the hips (a second top-level bone, animated) and
    a bone hanging off the static joint_Root: the check measures them as
    synthesize plays them."""
    base = skeleton()
    names = NAMES + ["Prop", "PropTip", "RootMarker"]
    parents = PARENTS + [-1, len(NAMES), 0]
    offsets = OFFSETS + [[0.5, 1.0, 0.0], [0.0, 0.3, 0.0], [0.0, 0.1, 0.2]]
    sk = Skeleton(names=names, parents=parents, offsets=offsets, world_matrix=base.world_matrix)
    clips = []
    for n, (count, phase) in enumerate([(60, 0.0), (50, 1.3)]):
        c = walking_clip(f"walk_{n}", count, phase, 0.5 * n, 0.01)
        rot = np.concatenate([c.rotations, np.tile([0.0, 0.0, 0.0, 1.0], (count, 3, 1))], axis=1)
        rot[:, len(NAMES)] = Rotation.from_euler("y", 20 * np.sin(0.2 * np.arange(count) + n)[:, None]).as_quat()
        rot[:, len(NAMES) + 1] = Rotation.from_euler("x", (0.5 * np.arange(count) / count)[:, None]).as_quat()
        trans = np.concatenate([c.translations, np.zeros((count, 3, 3))], axis=1)
        clips.append(Clip(c.name, rot, trans, fps=c.fps))
    db = MotionDatabase(sk, clips, (), root=1)
    assert_matches_synthesis(db, [(0, 20, 1, 19), (1, 10, 0, 40)], 8)
