"""Progress and cancellation of the graph build (core.progress)."""
import time

import numpy as np
import pytest

from keypose_addon.core import minima
from keypose_addon.core.graph import build_motion_graph
from keypose_addon.core.progress import Cancelled, Progress, drain, scaled, stage


def test_progress_times_stages_and_reports_them():
    heard = []
    p = Progress(on_stage=lambda name, seconds: heard.append((name, seconds)))
    p.stage("read")
    p(0.5)
    assert (p.name, p.fraction) == ("read", 0.5)
    p.stage("distance")
    p.end()
    assert [n for n, _ in p.stages] == ["read", "distance"] == [n for n, _ in heard]
    assert all(s >= 0 for _, s in heard)
    assert set(p.seconds()) == {"read", "distance"}


def test_scaled_maps_fractions_and_passes_stages():
    p = Progress()
    sub = scaled(p, 0.2, 0.6)
    stage(sub, "graph")
    sub(0.5)
    assert p.name == "graph" and p.fraction == pytest.approx(0.4)
    assert scaled(None, 0, 1) is None
    stage(lambda f: None, "ignored")     # plain callables have no stages: nothing happens


def test_cancel_raises_at_the_next_call_and_stage():
    p = Progress()
    p.cancel()
    with pytest.raises(Cancelled):
        p(0.1)
    with pytest.raises(Cancelled):
        p.stage("graph")


def test_drain_returns_the_generators_result():
    def steps():
        yield 0.5
        yield 1.0
        return "done"
    assert drain(steps()) == "done"


def test_build_reports_its_stages(fight_db):
    fractions = []

    class Watch(Progress):
        def __call__(self, fraction):
            super().__call__(fraction)
            fractions.append((self.name, self.fraction))

    w = Watch()
    g = build_motion_graph(fight_db, progress=w)
    w.end()
    assert [n for n, _ in w.stages] == ["distance", "graph"]
    assert [f for _, f in fractions] == sorted(f for _, f in fractions) and fractions[-1] == ("graph", 1.0)
    assert {n for n, _ in fractions} == {"distance", "graph"}
    assert g.stats["key_poses_reachable"] > 0


class CancelIn(Progress):
    """A user pressing Esc once stage ``name`` passes ``above``."""

    def __init__(self, name, above):
        super().__init__()
        self.when = (name, above)

    def __call__(self, fraction):
        if self.name == self.when[0] and fraction > self.when[1]:
            self.cancel()
        super().__call__(fraction)


def test_cancel_in_the_distance_scan_stops_the_pending_blocks(fight_db, monkeypatch):
    """Esc during the scan: the blocks not started yet are never computed."""
    ran = []
    real = minima.minima_in_block

    def counted(*args, **kwargs):
        ran.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(minima, "minima_in_block", counted)

    class SlowEsc(CancelIn):
        # a busy main thread (a slow machine, Blender redrawing): the worker
        # threads must not run on through the queue while it is away
        def __call__(self, fraction):
            if self.name == "distance":
                time.sleep(0.3)
            super().__call__(fraction)

    p = SlowEsc("distance", 0.0)
    n_frames = sum(c.n_frames for c in fight_db.clips)
    with pytest.raises(Cancelled):
        build_motion_graph(fight_db, progress=p, workers=2, block=16)
    blocks = int(np.ceil(n_frames / 3 / 16))   # lattice windows (stride 3) per block of 16
    assert p.name == "distance"
    print("blocks computed", len(ran), "of", blocks)
    # two workers keep at most AHEAD x 2 blocks in hand, plus the one queued
    # as the first result is taken
    assert len(ran) <= minima.AHEAD * 2 + 1 < blocks, (len(ran), blocks)


def test_cancel_in_the_threshold_bisection(fight_db):
    p = CancelIn("graph", 0.9)
    with pytest.raises(Cancelled):
        build_motion_graph(fight_db, progress=p)
    assert p.name == "graph" and [n for n, _ in p.stages] == ["distance"]
