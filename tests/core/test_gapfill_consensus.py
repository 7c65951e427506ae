"""The consensus fill of a gap (core.gapfill_consensus): the mean of the
best candidates, kept in the share they agree on; and on real capture, that
it comes closer to the left-out truth than playing one candidate."""
import numpy as np
from scipy.spatial.transform import Rotation

from keypose_addon.core.gapfill import PoseFrames, fill_gap
from keypose_addon.core.gapfill_consensus import agreement, consensus, fit_weights, mean_quaternions, mean_run
from keypose_addon.core.synthesis import _Frames

from tests.core.test_gapfill import fight_left_out, fk  # noqa: F401 - the fixture


def test_mean_of_rotations_about_one_axis_is_the_mean_angle_on_either_hemisphere():
    a = Rotation.from_rotvec([0.0, 0.0, 0.2]).as_quat()
    b = Rotation.from_rotvec([0.0, 0.0, 0.6]).as_quat()
    got = mean_quaternions(np.stack([a, -b]), np.array([0.5, 0.5]))      # -b: the same rotation
    assert np.isclose(np.linalg.norm(got), 1.0)
    assert np.allclose(Rotation.from_quat(got).as_rotvec(), [0.0, 0.0, 0.4], atol=1e-12)
    # weights move the mean towards the heavier rotation
    heavy = Rotation.from_quat(mean_quaternions(np.stack([a, b]), np.array([0.1, 0.9]))).as_rotvec()[2]
    assert 0.5 < heavy < 0.6


def test_candidates_that_fit_the_two_poses_better_weigh_more():
    w = fit_weights([0.02, 0.02, 0.04, np.inf])
    assert np.isclose(w.sum(), 1.0) and np.isclose(w[0], w[1]) and w[1] > w[2] >= w[3] > 0.0
    # relative to the fits' own scale: the same weights in any unit
    assert np.allclose(fit_weights([2.0, 2.0, 4.0, np.inf]), w)
    assert np.allclose(fit_weights([0.1, 0.1, 0.1]), 1.0 / 3.0)


def test_agreement_keeps_what_the_candidates_share_and_drops_what_they_do_not():
    rng = np.random.default_rng(3)
    straight = rng.normal(size=(10, 4, 3))
    lift = np.zeros_like(straight)
    lift[:, 2, 2] = 0.3                            # every candidate lifts the same foot
    same = np.stack([straight + lift] * 5)
    share, signal, spread = agreement(same, straight)
    assert np.isclose(share, 1.0) and spread < 1e-24 and np.isclose(signal, 0.09 / 4)
    # half lift it, half lower it as much: their mean is the straight blend
    split = np.stack([straight + lift, straight - lift] * 3)
    share, signal, spread = agreement(split, straight)
    assert share < 1e-12 and np.isclose(spread, 0.09 / 4)
    # partly agreed: in between
    mixed = np.stack([straight + lift, straight + 0.5 * lift, straight + 1.5 * lift])
    assert 0.5 < agreement(mixed, straight)[0] < 1.0


def test_consensus_of_one_run_is_that_run_and_of_opposites_the_straight_blend():
    n, J = 6, 3
    rest = np.tile([0.0, 0.0, 0.0, 1.0], (n, J, 1))
    turn = np.tile(Rotation.from_rotvec([0.0, 0.3, 0.0]).as_quat(), (n, J, 1))
    back = np.tile(Rotation.from_rotvec([0.0, -0.3, 0.0]).as_quat(), (n, J, 1))
    root_rot = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))

    def run(rot, x):
        return _Frames(rot, np.zeros((n, J, 3)), root_rot, np.tile([x, 0.0, 0.0], (n, 1)))

    straight = run(rest, 0.0)
    line = np.zeros((n, J, 3))
    one, facts = consensus([run(turn, 0.2)], line[None] + [0.2, 0, 0], straight, line)
    assert facts["share"] == 1.0 and facts["candidates"] == 1
    assert np.allclose(one.rot, turn) and np.allclose(one.root_pos[:, 0], 0.2)
    both = mean_run([run(turn, 0.2), run(back, -0.2)])
    assert np.allclose(np.abs(both.rot[..., 3]), 1.0) and np.allclose(both.root_pos, 0.0)


def test_fight_gaps_consensus_is_closer_to_the_left_out_truth(fight_left_out):  # noqa: F811
    """On a take the graph has never seen (a backward walk of another style),
    30-frame gaps filled by consensus are closer to the real frames than the
    single best candidate played, and than the straight blend; ends exact."""
    sub, g, clip = fight_left_out
    n = 30
    err = {"consensus": [], "played": [], "straight": []}
    for s in range(10, clip.n_frames - n - 1, 20):
        start = PoseFrames(clip.rotations[s - 10:s], clip.translations[s - 10:s])
        end = PoseFrames(clip.rotations[s + n:s + n + 1], clip.translations[s + n:s + n + 1])
        truth = fk(sub, clip.rotations[s:s + n], clip.translations[s:s + n])
        agreed = fill_gap(sub, g, start, end, frames=n)
        played = fill_gap(sub, g, start, end, frames=n, consensus=1)
        assert agreed.report["consensus"]["candidates"] > 1 and played.report["consensus"] is None
        assert 0.0 < agreed.report["consensus"]["share"] <= 1.0
        assert agreed.report["end_error_m"] < 1e-3
        t = (np.arange(1, n + 1) / (n + 1.0))[:, None, None]
        a = fk(sub, start.rotations[-1:], start.translations[-1:])
        b = fk(sub, end.rotations, end.translations)
        for name, pos in (("consensus", fk(sub, agreed.rotations[:n], agreed.translations[:n])),
                          ("played", fk(sub, played.rotations[:n], played.translations[:n])),
                          ("straight", a + (b - a) * t)):
            err[name].append(np.linalg.norm(pos - truth, axis=-1).mean())
    mean = {k: float(np.mean(v)) for k, v in err.items()}
    print("mean joint error (m):", mean)
    assert mean["consensus"] < mean["played"] and mean["consensus"] < 0.8 * mean["straight"], mean
