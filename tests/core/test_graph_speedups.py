"""The graph build's shortcuts give the answers of the plain computations
they replace: linear-time stable sorts, caps redone only where candidates
left, one search per strongly connected component in the type score."""
import numpy as np
import pytest
from scipy import sparse
from scipy.sparse import csgraph

from keypose_addon.core import threshold
from keypose_addon.core.graph import build_motion_graph
from keypose_addon.core.transitions import _Caps, cap, rank_below, stable_order


@pytest.mark.parametrize("span", [5, 40_000, 3_000_000_000, 2 ** 40])
def test_stable_order_is_numpys_stable_argsort(span):
    rng = np.random.default_rng(span % 1000)
    keys = rng.integers(0, span, 50_000) - span // 3          # negative keys too
    keys[:500] = keys[0]                                       # long ties
    assert np.array_equal(stable_order(keys), np.argsort(keys, kind="stable"))
    # rank = how many earlier items share the key
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    expect = np.empty(len(keys), dtype=np.int64)
    run = 0
    for n in range(len(sk)):
        run = run + 1 if n and sk[n] == sk[n - 1] else 0
        expect[order[n]] = run
    for limit in (0, 1, 2, 3, 499, 500, 501, 600):
        assert np.array_equal(rank_below(keys, limit), expect < limit)


def _candidates(rng, n, clips=12, frames=200):
    ca, cb = rng.integers(0, clips, n), rng.integers(0, clips, n)
    ti, ts = rng.integers(0, frames, n), rng.integers(0, frames, n)
    return ca, ti, cb, ts


@pytest.mark.parametrize("seed", range(4))
def test_caps_redone_after_removals_equal_fresh_caps(seed):
    rng = np.random.default_rng(seed)
    ca, ti, cb, ts = _candidates(rng, 20_000)
    opts = dict(segment=3, max_per_segment=2, max_per_pair=8, part=60)
    caps = _Caps(ca, ti, cb, ts, **opts)
    remaining = np.ones(len(ca), dtype=bool)
    kept = caps.first(np.arange(len(ca)))
    assert np.array_equal(kept, np.flatnonzero(cap(ca, ti, cb, ts, **opts)))
    for _ in range(5):
        # remove some kept ones (as the blend check does) and some others
        removed = np.unique(np.r_[rng.choice(kept, size=len(kept) // 7, replace=False),
                                  rng.choice(np.flatnonzero(remaining), size=300, replace=False)])
        remaining[removed] = False
        kept = caps.without(removed, remaining)
        idx = np.flatnonzero(remaining)
        fresh = idx[cap(ca[idx], ti[idx], cb[idx], ts[idx], **opts)]
        assert np.array_equal(kept, fresh)


def _pairs_joined_per_b(rev, spans, allowed, a_idx, a_node, b_idx, b_node, strong=None):
    """The plain form: one breadth-first search per b (no grouping: ``strong`` unused)."""
    hit = np.zeros((len(b_idx), len(a_idx)), dtype=bool)
    for j, node in enumerate(b_node):
        reach = np.zeros(rev.shape[0], dtype=bool)
        reach[csgraph.breadth_first_order(rev, int(node), directed=True, return_predecessors=False)] = True
        hit[j] = reach[a_node]
    return int(threshold.along_clips(hit, spans, allowed, a_idx, b_idx).sum())


def test_one_search_per_component_joins_the_same_pairs(fight_db, monkeypatch):
    """The automatic threshold on the fight set, every type pair scored both ways."""
    from keypose_addon.core import graph as G
    seen = {}
    real_auto = G.auto_threshold

    def grab(*args, **kw):
        seen["args"], seen["kw"] = args, kw
        return real_auto(*args, **kw)

    monkeypatch.setattr(G, "auto_threshold", grab)
    build_motion_graph(fight_db, check_blends=False)
    fast, calls = threshold._pairs_joined, []

    def both(*args):
        calls.append((fast(*args), _pairs_joined_per_b(*args)))
        return calls[-1][0]

    monkeypatch.setattr(threshold, "_pairs_joined", both)
    kw = {k: v for k, v in seen["kw"].items() if k != "progress"}
    _, info = threshold.auto_threshold(*seen["args"], **kw)
    assert len(calls) > 20 and sum(f for f, _ in calls) > 0
    assert [f for f, _ in calls] == [p for _, p in calls]
    assert info["type_pairs_joined"] > 0


def test_random_graphs_join_the_same_pairs_either_way(fight_db):
    """Random reversed graphs with many small components: the per-component
    search counts exactly the pairs the per-b search counts."""
    from keypose_addon.core.type_spans import TypeSpans
    spans = TypeSpans(fight_db)
    rng = np.random.default_rng(3)
    n = 400
    for trial in range(20):
        m = int(rng.integers(100, 900))
        src, dst = rng.integers(0, n, m), rng.integers(0, n, m)
        rev = sparse.csr_matrix((np.ones(m), (dst, src)), shape=(n, n))
        a_idx = rng.choice(len(spans.kp_clip), 30, replace=False)
        b_idx = rng.choice(len(spans.kp_clip), 25, replace=False)
        a_node, b_node = rng.integers(0, n, 30), rng.integers(0, n, 25)
        b_node[:5] = b_node[5]                                      # shared nodes too
        allowed = spans.bits[0] | spans.bits[1 + trial % (len(spans.types) - 1)]
        assert (threshold._pairs_joined(rev, spans, allowed, a_idx, a_node, b_idx, b_node)
                == _pairs_joined_per_b(rev, spans, allowed, a_idx, a_node, b_idx, b_node))


def test_source_jump_p99_is_source_stats_value(fight_db):
    from keypose_addon.core.database import MotionDatabase
    from keypose_addon.core.quality import source_jump_p99, source_stats
    fresh = MotionDatabase(fight_db.skeleton, fight_db.clips, fight_db.key_poses, up_axis=fight_db.up_axis,
                           root=fight_db.root, joint_weights=fight_db.joint_weights)
    value = source_jump_p99(fresh)                      # computed on its own
    assert value > 0
    assert value == source_stats(fresh)["source_jump_p99_m"]
    assert source_jump_p99(fresh) == value              # and from the cached statistics


def test_running_minimum_starts_afresh_at_every_clip():
    from keypose_addon.core.bridges import _clip_running_min
    rng = np.random.default_rng(5)
    none = 1000
    clip_of = np.sort(rng.integers(0, 30, 2000))
    values = np.where(rng.random(2000) < 0.7, none, rng.integers(0, none, 2000))
    got = _clip_running_min(values, clip_of, none)
    expect = values.copy()
    for n in range(1, len(values)):
        if clip_of[n] == clip_of[n - 1]:
            expect[n] = min(expect[n - 1], values[n])
    assert np.array_equal(got, expect)


@pytest.mark.parametrize("max_minima", [300, 1000])
def test_scan_memory_bound_keeps_exactly_the_smallest(fight_db, max_minima):
    """Blocks drop minima above the last cut's limit themselves: the kept
    minima are still exactly the ``max_minima`` smallest (ties included),
    in the order of the unbounded scan, and the dropped count is the rest."""
    from keypose_addon.core.minima import scan_minima
    from keypose_addon.core.windowed import WindowedDistance
    eng = WindowedDistance([fight_db.positions(c) for c in range(len(fight_db.clips))],
                           fight_db.joint_weights, 6, up=fight_db.up, stride=3, separation=1)
    kw = dict(radius=1, gap=12, ceiling=np.inf, block=32, col_tile=256, progress=None, workers=2)
    ga, gb, d, smallest, dropped = scan_minima(eng, **kw)
    ga2, gb2, d2, smallest2, dropped2 = scan_minima(eng, max_minima=max_minima, **kw)
    upper = d[ga <= gb]
    limit = np.partition(upper, max_minima - 1)[max_minima - 1]
    keep = d <= limit
    assert dropped == 0 and dropped2 == len(d) - keep.sum() > 0 and smallest2 == smallest
    assert np.array_equal(ga2, ga[keep]) and np.array_equal(gb2, gb[keep]) and np.array_equal(d2, d[keep])


def test_blend_checker_in_blocks_equals_one_block(fight_db):
    """The checker's blocks (bounded memory) give every candidate the bits
    one call over all of them gives, when a block holds a multiple of the
    BLAS row group (the alignment's matrix-vector products take rows by 4
    here, and the rows past the last full group another path: blocks of 97
    change the last bits of some alignments)."""
    from keypose_addon.core.transitions import BlendChecker
    rng = np.random.default_rng(11)
    k, n = 6, 701                       # a last partial group
    lengths = np.array([c.n_frames for c in fight_db.clips])
    ca, cb = rng.integers(0, len(lengths), n), rng.integers(0, len(lengths), n)
    ti, ts = rng.integers(0, lengths[ca] - k), rng.integers(0, lengths[cb] - k)
    whole = BlendChecker(fight_db, k)
    whole.chunk = n
    blocks = BlendChecker(fight_db, k)
    blocks.chunk = 96                   # a multiple of 4 but not of the blend's own chunks of 256
    clean_w, align_w = whole(ca, ti, cb, ts)
    clean_b, align_b = blocks(ca, ti, cb, ts)
    assert 0 < clean_w.sum() < n        # both answers occur
    assert np.array_equal(clean_w, clean_b) and np.array_equal(align_w, align_b)


def test_checked_alignment_reads_like_a_full_nan_array():
    from keypose_addon.core.transitions import CheckedAlignment
    rng = np.random.default_rng(2)
    n = 5000
    full, sparse_rows = np.full((n, 4), np.nan), CheckedAlignment(n)
    for _ in range(12):
        idx = rng.choice(n, int(rng.integers(1, 400)), replace=False)      # new and already set rows
        values = rng.normal(size=(len(idx), 4))
        values[rng.random(len(idx)) < 0.05, 0] = np.nan                    # a NaN distance reads as unchecked
        full[idx] = values
        sparse_rows[idx] = values
        sel = rng.integers(0, n, 900)
        assert np.array_equal(sparse_rows[sel], full[sel], equal_nan=True)
        assert np.array_equal(sparse_rows.unchecked(), np.isnan(full[:, 0]))
    mask = rng.random(n) < 0.3
    full[mask] = 1.5
    sparse_rows[mask] = np.full((int(mask.sum()), 4), 1.5)                  # a boolean index too
    assert np.array_equal(sparse_rows[np.arange(n)], full, equal_nan=True)
