"""Suggested key poses (core/suggest.py): synthetic motions with known
extremes, and the acceptance on the real fight set (skipped when absent)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keypose_addon.core import suggest
from keypose_addon.core.database import Clip, KeyPose, MotionDatabase, Skeleton

# A small body with unremarkable joint names: the suggester must find the
# limbs from the hierarchy.  Z up, the character faces -Y.
#   0 a (pelvis) -> 1 b (spine) -> 2 c (chest) -> 3 d (head)
#   c -> 4 e -> 5 f (left arm, hand)      c -> 6 g -> 7 h (right arm, hand)
#   a -> 8 i -> 9 k (left leg, foot)      a -> 10 m -> 11 n (right leg, foot)
NAMES = ("a", "b", "c", "d", "e", "f", "g", "h", "i", "k", "m", "n")
PARENTS = (-1, 0, 1, 2, 2, 4, 2, 6, 0, 8, 0, 10)
OFFSETS = ((0, 0, 1.0), (0, 0, 0.2), (0, 0, 0.3), (0, 0, 0.25),
           (0.2, 0, 0.0), (0.3, 0, -0.45), (-0.2, 0, 0.0), (-0.3, 0, -0.45),
           (0.1, 0, 0.0), (0, 0, -0.95), (-0.1, 0, 0.0), (0, 0, -0.95))
LEFT_HAND, RIGHT_HAND, RIGHT_FOOT = 5, 7, 11


def _skeleton():
    return Skeleton(NAMES, PARENTS, np.array(OFFSETS, dtype=float))


def _pulses(t, times, width=0.12):
    t = np.asarray(t)[:, None]
    return np.exp(-0.5 * ((t - np.asarray(times)[None, :]) / width) ** 2).sum(axis=1) if len(times) else 0 * t[:, 0]


def _clip(name, seconds, fps, punches=(), kicks=(), left=False):
    """A take: the right (or left) arm swings forward to full reach at
    ``punches`` (seconds), the right leg kicks up at ``kicks``; a slow sway
    of the spine in between so nothing is perfectly still."""
    t = np.arange(int(round(seconds * fps))) / fps
    n = len(t)
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (n, len(NAMES), 1))
    arm = 6 if not left else 4
    # the shoulder turns the arm from hanging to pointing forward (-Y)
    rot[:, arm] = Rotation.from_rotvec(np.outer(_pulses(t, punches) * 1.5, [-1.0, 0, 0])).as_quat()
    rot[:, 10] = Rotation.from_rotvec(np.outer(_pulses(t, kicks, 0.15) * 1.6, [-1.0, 0, 0])).as_quat()
    rot[:, 1] = Rotation.from_rotvec(np.outer(0.03 * np.sin(2 * np.pi * 0.3 * t), [0, 1.0, 0])).as_quat()
    return Clip(name, rot, fps=fps)


def _db(clips, key_poses=()):
    return MotionDatabase(_skeleton(), clips, key_poses, up_axis="Z", root=0)


def _labelled_db(fps=30.0):
    """Clip 0 labelled (punches and the stance between them), clip 1 to suggest for."""
    train = _clip("train", 6.0, fps, punches=(1.0, 3.0, 5.0))
    test = _clip("test", 6.0, fps, punches=(1.5, 4.2))
    kps = [KeyPose(0, int(round(s * fps)), "punch") for s in (1.0, 3.0, 5.0)]
    kps += [KeyPose(0, int(round(s * fps)), "stance") for s in (2.0, 4.0)]
    return _db([train, test], kps)


def test_limbs_and_mirror_from_the_hierarchy():
    sk = _skeleton()
    db = _db([_clip("x", 1.0, 30.0)])
    limbs = suggest.find_limbs(sk, db.positions(0), up=2)
    assert set(limbs.effectors) == {5, 7, 9, 11}          # the head has no twin: not a limb end
    assert set(limbs.feet) == {9, 11}
    assert dict(zip(limbs.effectors, limbs.anchors)) == {5: 2, 7: 2, 9: 0, 11: 0}
    perm = suggest.mirror_permutation(sk)
    assert [int(perm[j]) for j in (4, 5, 8, 9, 1, 3)] == [6, 7, 10, 11, 1, 3]


def test_punches_found_and_typed():
    db = _labelled_db()
    result = suggest.suggest_key_poses(db, clips=[1])
    punches = sorted(s.frame for s in result.suggestions if s.type == "punch")
    assert len(punches) == 2
    assert np.allclose(punches, [45, 126], atol=2)
    for s in result.suggestions:
        assert s.clip == 1 and 0.0 <= s.confidence <= 1.0


def test_mirror_image_types_the_other_hand():
    db = _labelled_db()
    left = _clip("left", 4.0, 30.0, punches=(2.0,), left=True)
    db = _db(db.clips + [left], db.key_poses)
    got = [s for s in suggest.suggest_key_poses(db, clips=[2]).suggestions if abs(s.frame - 60) <= 2]
    assert [s.type for s in got] == ["punch"]
    got = [s for s in suggest.suggest_key_poses(db, clips=[2], mirror=False).suggestions if abs(s.frame - 60) <= 2]
    assert [s.type for s in got] != ["punch"]


@pytest.mark.parametrize("spacing", [0.1, 0.25, 0.6])
def test_minimum_spacing_in_seconds(spacing):
    fps = 30.0
    busy = _clip("busy", 6.0, fps, punches=np.arange(0.5, 5.6, 0.3), kicks=np.arange(0.65, 5.6, 0.45))
    db = _db([_labelled_db().clips[0], busy], _labelled_db().key_poses)
    frames = np.array([s.frame for s in suggest.suggest_key_poses(db, clips=[1], min_spacing=spacing).suggestions])
    assert len(frames) >= 3
    assert np.diff(np.sort(frames)).min() >= round(spacing * fps)


def test_marked_frames_are_not_suggested_again():
    db = _labelled_db()
    got = suggest.suggest_key_poses(db, clips=[0]).suggestions
    marked = [kp.row for kp in db.key_poses]
    assert all(min(abs(s.frame - m) for m in marked) >= round(suggest.MIN_SPACING_S * 30) for s in got)


def test_unknown_when_far_and_grouped_as_a_new_type():
    db = _labelled_db()
    kicks = _clip("kicks", 6.0, 30.0, kicks=(1.0, 2.5, 4.0, 5.2))
    db = _db(db.clips + [kicks], db.key_poses)
    result = suggest.suggest_key_poses(db, clips=[2])
    at_kicks = [s for s in result.suggestions if min(abs(s.frame - 30 * k) for k in (1.0, 2.5, 4.0, 5.2)) <= 2]
    assert len(at_kicks) == 4
    assert {s.type for s in at_kicks} == {suggest.UNKNOWN}
    assert all(s.confidence == 0.0 for s in at_kicks)
    groups = {s.group for s in at_kicks}
    assert len(groups) == 1 and -1 not in groups               # one possible new type holds all four
    assert any(set(g.members) >= {result.suggestions.index(s) for s in at_kicks} for g in result.new_types)


def _sliding(clip, speed, axis):
    """``clip`` with the whole body carried along floor axis ``axis`` (0: X,
    sideways for this body; 1: Y, ahead is -Y) at ``speed`` per second."""
    n = clip.n_frames
    tr = np.zeros((n, len(NAMES), 3))
    tr[:, 0, axis] = speed * np.arange(n) / clip.fps
    return Clip(clip.name + "-sliding", clip.rotations, tr, fps=clip.fps)


def test_body_travel_ahead_and_sideways():
    sk = _skeleton()
    perm = suggest.mirror_permutation(sk)
    still = _clip("x", 4.0, 30.0, punches=(2.0,))
    height = float(np.median(np.ptp(_db([still]).positions(0)[:, :, 2], axis=1)))
    for axis, speed, want in ((1, -1.0, (1.0, 0.0)), (1, 1.0, (-1.0, 0.0)), (0, 1.0, (0.0, -1.0)), (0, -1.0, (0.0, 1.0))):
        # ahead is where the body faces (-Y); sideways points from the hip of one side to the other's (+X to -X)
        db = _db([_sliding(still, speed, axis)])
        travel = suggest.body_travel(db.positions(0), 30.0, perm, 0, up=2, span=1.0)
        # away from the clip's ends, where the window is cut short
        assert np.allclose(np.abs(travel[30:-30]) * height, np.abs(want), atol=1e-6)
        assert np.allclose(np.sign(travel[30:-30].sum(axis=0)) * np.abs(want), want)
    # a body with no mirrored pair of joints (no sideways to tell): the speed alone
    travel = suggest.body_travel(_db([_sliding(still, 1.0, 0)]).positions(0), 30.0, np.arange(len(NAMES)), 0,
                                 up=2, span=1.0)
    assert np.allclose(travel[30:-30] * height, [1.0, 0.0], atol=1e-6)
    # the sideways part of a left-right swapped body is reversed: its mirror image
    assert suggest.lateral_speed(_db([_sliding(still, 1.0, 0)]).positions(0), [60], 30.0, perm, 0, 2, 1.0)[0] * \
        height == pytest.approx(1.0)


def test_a_pose_that_travels_unlike_every_example_of_its_type_is_not_that_type():
    """The labelled punches are thrown standing; the same punches thrown while
    the body is carried sideways at a walker's pace are not those key poses
    (a step to the side is not a step forward, however alike the frames):
    they are unknown, unless they go no faster than the travel margin."""
    fps = 30.0
    db = _labelled_db(fps)
    moving = _clip("moving", 6.0, fps, punches=(1.5, 4.2))
    height = float(np.median(np.ptp(db.positions(0)[:, :, 2], axis=1)))
    for speed, want in ((0.6, suggest.UNKNOWN), (0.3 * suggest.TRAVEL_MARGIN, "punch")):
        both = _db(db.clips + [_sliding(moving, speed * height, 0)], db.key_poses)
        got = [s.type for s in suggest.suggest_key_poses(both, clips=[2]).suggestions
               if min(abs(s.frame - fps * t) for t in (1.5, 4.2)) <= 2]
        assert got == [want, want], (speed, got)


def _candidates(db, c):
    limbs = suggest.find_limbs(db.skeleton, db.positions(c), db.up)
    return suggest.clip_candidates(db.positions(c), db.clips[c].fps, limbs, db.joint_weights, db.root,
                                   db.skeleton.names, up=db.up, height=suggest.body_height(db.skeleton, limbs))


def test_a_long_guard_between_two_strikes_is_a_hold():
    """Two punches 2.4 s apart and a slow sway between: the lull between them
    is broad and shallow, so its least speed does not stand out within
    PROMINENCE_WINDOW_S, but between the two punches it is the hold."""
    fps = 30.0
    db = _db([_clip("guard", 5.0, fps, punches=(1.0, 3.4))])
    rows, kinds, _, _ = _candidates(db, 0)
    between = slice(int(1.5 * fps), int(2.9 * fps))
    positions = db.positions(0)
    speed = np.linalg.norm(np.gradient(positions - positions[:, :1], axis=0), axis=2) @ db.joint_weights
    stillest = between.start + int(np.argmin(speed[between]))
    holds = [int(r) for r, k in zip(rows, kinds) if k == "hold" and between.start <= r < between.stop]
    assert holds and min(abs(r - stillest) for r in holds) <= 3, (holds, stillest)


@pytest.mark.parametrize("fps", [24.0, 60.0])
def test_no_candidates_where_the_take_starts_or_stops(fps):
    """A take cut mid-motion (punches peaking 2 frames after it starts and 3
    before it stops): an extreme within half the minimum spacing of either
    end is the cut, not a pose."""
    db = _db([_clip("cut", 3.0, fps, punches=(2.0 / fps, 1.5, 3.0 - 4.0 / fps))])
    rows = _candidates(db, 0)[0]
    n, half = db.clips[0].n_frames, int(round(suggest.MIN_SPACING_S / 2 * fps))
    assert len(rows) and rows.min() >= half and rows.max() < n - half, (rows.min(), rows.max(), n)


def test_a_hold_after_the_walk_stops_is_still_a_stance():
    """One long take: carried at a walker's pace for 3 s, then still, a punch
    at 4.2 s.  Travel is averaged over TRAVEL_SPAN_S, so the holds from half a
    span after the stop on are typed from the standing examples again."""
    fps = 30.0
    db = _labelled_db(fps)
    height = float(np.median(np.ptp(db.positions(0)[:, :, 2], axis=1)))
    take = _clip("take", 6.0, fps, punches=(4.2,))
    t = np.arange(take.n_frames) / fps
    tr = np.zeros((take.n_frames, len(NAMES), 3))
    tr[:, 0, 0] = np.minimum(t, 3.0) * 0.6 * height
    both = _db(db.clips + [Clip("take", take.rotations, tr, fps=fps)], db.key_poses)
    got = suggest.suggest_key_poses(both, clips=[2]).suggestions
    after = [(round(s.frame / fps, 2), s.type) for s in got if s.frame / fps >= 3.0 + suggest.TRAVEL_SPAN_S / 2]
    assert any(ty == "punch" for _, ty in after) and len(after) >= 3, after
    assert all(ty in ("stance", "punch") for _, ty in after), after
    assert all(ty == suggest.UNKNOWN for sec, ty in ((s.frame / fps, s.type) for s in got) if sec < 2.5)


def test_unknown_poses_that_travel_apart_are_not_one_new_type():
    """The same unlabelled kicks, standing in one take and carried sideways in
    another: two possible new types, not one."""
    fps = 30.0
    db = _labelled_db(fps)
    height = float(np.median(np.ptp(db.positions(0)[:, :, 2], axis=1)))
    times = (1.0, 2.5, 4.0, 5.2)
    kicks = _clip("kicks", 6.0, fps, kicks=times)
    both = _db(db.clips + [kicks, _sliding(kicks, 0.6 * height, 0)], db.key_poses)
    result = suggest.suggest_key_poses(both, clips=[2, 3])
    at_kicks = {c: [s for s in result.suggestions if s.clip == c and min(abs(s.frame - fps * t) for t in times) <= 2]
                for c in (2, 3)}
    assert all(len(v) == 4 and {s.type for s in v} == {suggest.UNKNOWN} for v in at_kicks.values()), at_kicks
    groups = {c: {s.group for s in v} for c, v in at_kicks.items()}
    assert all(len(g) == 1 and -1 not in g for g in groups.values()), groups
    assert groups[2] != groups[3]


def test_travel_check_takes_the_best_type_that_travels_alike():
    """The vote's winner travels unlike the candidate: the best-voted type whose
    examples do travel alike wins instead; with none among the neighbours, unknown."""
    d = np.array([[0.1, 0.2, 0.3],
                  [0.1, 0.2, 0.3]])
    types = np.array(["left", "left", "forward"], dtype=object)
    unlike = np.array([[True, True, False],
                       [True, True, True]])
    out = suggest._type_candidates(d, types, np.arange(3), 3, 1.0, {"left": 1.0, "forward": 1.0}, 0.55, unlike)
    assert list(out["type"]) == ["forward", suggest.UNKNOWN]
    out = suggest._type_candidates(d, types, np.arange(3), 3, 1.0, {"left": 1.0, "forward": 1.0}, 0.55)
    assert list(out["type"]) == ["left", "left"]


def test_frame_rate_independent():
    """The same motion captured at 30 and at 60 fps: the same suggestions, in seconds."""
    res = {}
    for fps in (30.0, 60.0):
        db = _labelled_db(fps)
        db = _db(db.clips + [_clip("both", 6.0, fps, punches=(1.2, 3.9), kicks=(2.6,))], db.key_poses)
        res[fps] = [(s.frame / fps, s.type) for s in suggest.suggest_key_poses(db, clips=[1, 2]).suggestions]
    assert [t for _, t in res[30.0]] == [t for _, t in res[60.0]]
    assert np.allclose([s for s, _ in res[30.0]], [s for s, _ in res[60.0]], atol=1.5 / 30)


def test_nothing_labelled_gives_unknown_candidates():
    db = _db([_clip("x", 4.0, 30.0, punches=(1.0, 3.0))])
    result = suggest.suggest_key_poses(db)
    assert result.suggestions and {s.type for s in result.suggestions} == {suggest.UNKNOWN}
    assert any(abs(s.frame - 30) <= 2 for s in result.suggestions)


def test_score_counts_unknown_for_unlabelled_types():
    got = [suggest.Suggestion(0, 10, "punch", 0.9), suggest.Suggestion(0, 40, suggest.UNKNOWN, 0.0),
           suggest.Suggestion(0, 80, "stance", 0.5)]
    truth = [(0, 12, "punch"), (0, 38, "kick"), (0, 60, "stance")]
    s = suggest.score_suggestions(got, truth, known_types={"punch", "stance"})
    assert (s["found"], s["correct"]) == (2, 2)
    assert s["recall"] == pytest.approx(2 / 3) and s["precision"] == pytest.approx(2 / 3)
    assert s["type_accuracy"] == 1.0 and s["type_accuracy_strict"] == 0.5


def test_type_spacing_in_seconds():
    """The time between marks of one type, per clip, whatever the frame rate."""
    from keypose_addon.core.suggest_spacing import type_spacing

    fps = {0: 30.0, 1: 60.0}
    kps = [KeyPose(0, r, "hold") for r in (30, 75, 120)] + [KeyPose(1, r, "hold") for r in (0, 90)]
    kps += [KeyPose(0, 10, "kick"), KeyPose(0, 16, "kick"), KeyPose(1, 300, "punch")]
    got = type_spacing(kps, fps.get)
    assert got == pytest.approx({"hold": 1.5, "kick": 0.2})      # one punch: no spacing to learn


def test_suppress_per_type_keeps_the_stillest():
    """Two holds 0.3 s apart where the user marks holds 2 s apart: the stiller
    stays; a punch between them, holds in another clip and unknown ones stay."""
    from keypose_addon.core.suggest_spacing import suppress_per_type

    clips = [0, 0, 0, 1, 0, 0]
    rows = [100, 109, 104, 105, 300, 305]
    types = ["hold", "hold", "punch", "hold", suggest.UNKNOWN, suggest.UNKNOWN]
    still = [-2.0, -1.0, -9.0, -5.0, -9.0, -9.0]
    kept = suppress_per_type(clips, rows, types, still, {"hold": 2.0, "punch": 1.0}, lambda c: 30.0, share=0.2)
    assert kept.tolist() == [1, 2, 3, 4, 5]
    kept = suppress_per_type(clips, rows, types, still, {"hold": 2.0}, lambda c: 30.0, share=0.1)
    assert kept.tolist() == [0, 1, 2, 3, 4, 5]                 # 9 frames apart, 6 allowed


def test_hold_excursion_small_in_a_hold_large_across_a_strike():
    """Between two frames of one guard the body stays near both; between two
    guards with a punch thrown between them it does not."""
    from keypose_addon.core.suggest_spacing import hold_excursion

    fps = 30.0
    db = _db([_clip("take", 4.0, fps, punches=(2.0,))])
    p, w = db.positions(0), db.joint_weights
    hold = hold_excursion(p, 10, 40, w, db.up)
    across = hold_excursion(p, 30, 90, w, db.up)
    reach_out = float(suggest.Dissimilarity(np.asarray(w), db.up).posture(p[[30]], p[[60]])[0, 0])
    assert hold < 1e-3 * reach_out, (hold, reach_out)
    assert across > 0.2 * reach_out, (across, reach_out)
    assert hold_excursion(p, 30, 30, w, db.up) == 0.0


def test_suppress_holds_keeps_one_per_hold():
    """Suggestions of one type within 0.4 of its spacing and in one hold: the
    stillest stays; across a strike both stay; one in the hold of a marked key
    pose of its type goes; other types, other clips and types without a
    spacing are left alone."""
    from keypose_addon.core.suggest_spacing import suppress_holds

    strike = (150, 170)                      # the body leaves the guard between these frames
    def excursion(c, a, b):
        return 1.0 if a < strike[1] and b > strike[0] else 0.01

    clips = [0, 0, 0, 0, 1, 0, 0, 0]
    rows = [100, 125, 145, 180, 110, 120, 300, 330]
    types = ["stance", "stance", "stance", "stance", "stance", "punch", suggest.UNKNOWN, suggest.UNKNOWN]
    still = [-3.0, -1.0, -2.0, -5.0, -5.0, -9.0, -9.0, -9.0]
    spacing, fps = {"stance": 4.0, "punch": 4.0}, lambda c: 30.0     # 0.4 of 4 s: 48 frames
    kept = suppress_holds(clips, rows, types, still, spacing, fps, excursion, 0.05, share=0.4)
    assert kept.tolist() == [1, 3, 4, 5, 6, 7]
    # a stance marked at 140: the hold's suggestions within reach of it go, the one across the strike stays
    kept = suppress_holds(clips, rows, types, still, spacing, fps, excursion, 0.05, share=0.4,
                          marked=[(0, 140, "stance")])
    assert kept.tolist() == [3, 4, 5, 6, 7]
    # beyond the reach they are two key poses, held or not
    kept = suppress_holds(clips, rows, types, still, spacing, fps, excursion, 0.05, share=0.1)
    assert kept.tolist() == list(range(8))


def test_body_motion_at_rows_matches_the_whole_clip(monkeypatch):
    """Smoothing only a window around each row, a few rows at a time, gives
    what smoothing the whole clip gives, at the clip's ends too; a still
    body reads as still."""
    from scipy import ndimage

    from keypose_addon.core import suggest_spacing
    from keypose_addon.core.suggest_spacing import body_motion

    rng = np.random.default_rng(3)
    p = np.cumsum(rng.normal(size=(150, 5, 3)), axis=0)
    w, fps = rng.random(5) + 0.5, 60.0
    smooth = ndimage.gaussian_filter1d(p - p[:, 1:2], 0.05 * fps, axis=0, mode="nearest")
    whole = np.linalg.norm(np.gradient(smooth, axis=0), axis=2) * fps @ w / w.sum()
    rows = np.array([0, 1, 4, 70, 146, 148, 149])
    assert np.allclose(body_motion(p, fps, w, 1, rows), whole[rows])
    monkeypatch.setattr(suggest_spacing, "BLOCK_ELEMENTS", 1000)          # two rows per block
    assert np.allclose(body_motion(p, fps, w, 1, rows), whole[rows])
    still = np.repeat(p[:1], 40, axis=0) + np.array([5.0, 0, 0])    # the whole body still, anywhere
    assert np.allclose(body_motion(still, fps, w, 1, [0, 20, 39]), 0.0)


# ---------------------------------------------------------------------------
# real data: the fight set
# ---------------------------------------------------------------------------
def _bench():
    """tools/bench_suggest.py: the same evaluation the benchmark prints."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[2] / "tools" / "bench_suggest.py"
    spec = importlib.util.spec_from_file_location("bench_suggest", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def loo(fight_db):
    return _bench().leave_one_clip_out(fight_db)


def test_leave_one_clip_out_recall(loo):
    rows, overall = loo
    assert len(rows) == 11
    low = [(r["clip"], round(r["recall"], 2)) for r in rows if r["recall"] < 0.8]
    assert not low, f"recall under 80% of the hidden key poses within 5 frames: {low}"


def test_leave_one_clip_out_walks_exact(loo):
    """Walking takes: every step found, nothing else suggested."""
    rows, _ = loo
    walks = [r for r in rows if "walk" in r["clip"]]
    assert len(walks) == 6
    assert all(r["recall"] == 1.0 and r["precision"] == 1.0 for r in walks), walks


def test_leave_one_clip_out_types_learnt_elsewhere(loo):
    """Clips whose every type is labelled in another clip: most recalled key poses get their type."""
    rows, _ = loo
    full = [r for r in rows if not r["unlabelled_types"]]
    right = sum(r["type_accuracy_strict"] * r["found"] for r in full)
    assert right / sum(r["found"] for r in full) >= 0.8


@pytest.mark.xfail(strict=True, reason="not met yet: kick and slash takes get 50-55% precision (unknown "
                                       "wind-ups and recoveries, stances between strikes); punches 69-90%, walks 100%")
def test_leave_one_clip_out_precision(loo):
    rows, _ = loo
    assert min(r["precision"] for r in rows) >= 0.6


def test_leave_one_clip_out_walking_directions(loo):
    """A walk whose direction no other clip holds (forward, diagonal left or
    right) is not typed as one of the others: its steps travel unlike theirs."""
    rows, _ = loo
    walks = [r for r in rows if "walk" in r["clip"]]
    assert all(r["type_accuracy"] >= 0.75 for r in walks), [(r["clip"], r["type_accuracy"]) for r in walks]
    new = [r for r in walks if r["unlabelled_types"]]
    assert len(new) == 3
    right = sum(r["type_accuracy"] * r["found"] for r in new)
    assert right / sum(r["found"] for r in new) >= 0.85


def test_leave_one_clip_out_one_stance_per_hold(fight_db):
    """The kick take opens with a guard held for 1.5 s (several shallow minima
    of speed): one stance is suggested there, at the marked one."""
    c = next(i for i, clip in enumerate(fight_db.clips) if "kick" in clip.name)
    labelled = [i for i, kp in enumerate(fight_db.key_poses) if kp.clip != c]
    got = suggest.suggest_key_poses(fight_db, clips=[c], labelled=labelled).suggestions
    first_kick = min(kp.row for kp in fight_db.key_poses if kp.clip == c and kp.type == "kick")
    guard = [kp.row for kp in fight_db.key_poses if kp.clip == c and kp.type == "stance" and kp.row < first_kick]
    opening = [s.frame for s in got if s.type == "stance" and s.frame < first_kick - 10]
    assert len(guard) == 1 and len(opening) == 1 and abs(opening[0] - guard[0]) <= 5, (opening, guard)


def test_leave_one_clip_out_the_guard_between_two_slashes(fight_db):
    """slash_normal_002 holds its guard for about a second between the slashes
    at frames 100 and 177 (marked stance at 151, the least whole-body speed):
    the stance is suggested there, not at the steps in and out of the lull."""
    c = next(i for i, clip in enumerate(fight_db.clips) if "slash_normal_002" in clip.name)
    labelled = [i for i, kp in enumerate(fight_db.key_poses) if kp.clip != c]
    got = suggest.suggest_key_poses(fight_db, clips=[c], labelled=labelled).suggestions
    marked = [kp.row for kp in fight_db.key_poses if kp.clip == c and kp.type == "stance" and 110 < kp.row < 170]
    lull = [(s.frame, s.type) for s in got if 110 < s.frame < 170 and s.type == "stance"]
    assert len(marked) == 1 and len(lull) == 1 and abs(lull[0][0] - marked[0]) <= 5, (lull, marked)


def test_leave_one_clip_out_the_kicks_are_one_new_type(fight_db):
    """With the kick take's key poses hidden no labelled pose is a kick: its
    three kicks at full height (frames 60, 194, 326) are unknown, and offered
    together as one possible new type, although they differ from each other
    far more than the guards do (the grouping cut grows with the distance
    from the labelled poses)."""
    c = next(i for i, clip in enumerate(fight_db.clips) if "kick" in clip.name)
    labelled = [i for i, kp in enumerate(fight_db.key_poses) if kp.clip != c]
    result = suggest.suggest_key_poses(fight_db, clips=[c], labelled=labelled)
    apexes = [next((s for s in result.suggestions if abs(s.frame - f) <= 5), None) for f in (60, 194, 326)]
    assert all(s is not None and s.type == suggest.UNKNOWN for s in apexes), apexes
    groups = {s.group for s in apexes}
    assert len(groups) == 1 and -1 not in groups, [(s.frame, s.group) for s in apexes]
    members = {result.suggestions[i].frame for i in result.new_types[groups.pop()].members}
    assert {s.frame for s in apexes} <= members and len(members) <= 4, sorted(members)


def test_leave_one_clip_out_in_betweens_are_not_offered(fight_db):
    """Between its kicks the kick take shifts its weight in place through
    poses like no labelled one and like no other suggestion, yet near the
    guards and strikes (wind-ups, recoveries): they are not offered.  No
    hidden key pose is lost with them; the possible new types stay."""
    c = next(i for i, clip in enumerate(fight_db.clips) if "kick" in clip.name)
    labelled = [i for i, kp in enumerate(fight_db.key_poses) if kp.clip != c]
    truth = [(kp.clip, kp.row, kp.type) for kp in fight_db.key_poses if kp.clip == c]
    known = {fight_db.key_poses[i].type for i in labelled}
    got, every = (suggest.suggest_key_poses(fight_db, clips=[c], labelled=labelled, lone_unknown=lone)
                  for lone in (suggest.LONE_UNKNOWN, 0.0))
    dropped = {s.frame for s in every.suggestions} - {s.frame for s in got.suggestions}
    assert len(dropped) >= 3 and all(
        s.type == suggest.UNKNOWN and s.group < 0 for s in every.suggestions if s.frame in dropped), sorted(dropped)
    a, b = (suggest.score_suggestions(r.suggestions, truth, known_types=known) for r in (got, every))
    assert a["found"] == b["found"] and a["precision"] > b["precision"], (a, b)
    assert len(got.new_types) == len(every.new_types) and all(
        got.suggestions[m].group == n for n, g in enumerate(got.new_types) for m in g.members)


@pytest.mark.xfail(strict=True, reason="not met yet: the left jabs of punch_001 are unlike punch_002's punches "
                                       "(typed stance: 56%); a diagonal walk left 75%, a slash while advancing 79%")
def test_leave_one_clip_out_type_accuracy(loo):
    rows, _ = loo
    assert min(r["type_accuracy"] for r in rows) >= 0.8


def test_three_labelled_per_type(fight_db):
    s = _bench().few_labels(fight_db, per_type=3)
    assert s["labelled"] == 24
    assert s["recall"] >= 0.7, s
    assert s["type_accuracy"] >= 0.75, s


def test_long_take_blockwise_and_sampled_groups(monkeypatch):
    """One long take: typing in small blocks and grouping a sample of the
    unknown suggestions give what the one-piece computation gives."""
    db = _labelled_db()
    kicks = np.arange(1.0, 59.0, 1.7)
    take = _clip("take", 60.0, 30.0, punches=kicks[::2] + 0.85, kicks=kicks)
    db = _db(db.clips + [take], db.key_poses)
    whole = suggest.suggest_key_poses(db, clips=[2])
    monkeypatch.setattr(suggest, "BLOCK_ELEMENTS", 50)
    monkeypatch.setattr(suggest, "MAX_GROUPED", 8)
    blocks = suggest.suggest_key_poses(db, clips=[2])
    assert [(s.frame, s.type) for s in blocks.suggestions] == [(s.frame, s.type) for s in whole.suggestions]
    assert np.allclose([s.confidence for s in blocks.suggestions], [s.confidence for s in whole.suggestions])
    at_kicks = [s for s in blocks.suggestions if np.min(np.abs(s.frame - 30 * kicks)) <= 2]
    assert len(at_kicks) == len(kicks) and {s.type for s in at_kicks} == {suggest.UNKNOWN}
    assert len({s.group for s in at_kicks}) == 1 and at_kicks[0].group >= 0
