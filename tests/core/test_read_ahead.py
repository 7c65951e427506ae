"""The import's read-ahead (core/read_ahead.py): the same results in the same
order as a plain loop, errors where the loop reaches them, and a second
process only where one can be forked."""
import os
import threading

import pytest

from keypose_addon.core import read_ahead
from keypose_addon.core.read_ahead import can_fork, ordered_map


def square_with_pid(x, offset):
    if x == 13:
        raise ValueError("thirteen is refused")
    return x * x + offset, os.getpid()


def unpicklable(x):
    return threading.Lock() if x % 2 else x     # a lock cannot travel between processes


def test_plain_loop_without_ahead():
    got = list(ordered_map(square_with_pid, range(10), (1,), ahead=False))
    assert [v for v, _pid in got] == [x * x + 1 for x in range(10)]
    assert {pid for _v, pid in got} == {os.getpid()}


@pytest.mark.skipif(not can_fork(), reason="read-ahead needs fork and two cores (Linux)")
@pytest.mark.parametrize("depth", [1, 2, 8])
def test_ahead_runs_in_a_second_process_in_order(depth):
    got = list(ordered_map(square_with_pid, range(12), (5,), batch=3, depth=depth))
    assert [v for v, _pid in got] == [x * x + 5 for x in range(12)]
    pids = {pid for _v, pid in got}
    assert os.getpid() not in pids and len(pids) == 1


@pytest.mark.parametrize("ahead", [False, True])
def test_an_error_is_raised_where_the_loop_reaches_it(ahead):
    seen = []
    with pytest.raises(ValueError, match="thirteen is refused"):
        for value, _pid in ordered_map(square_with_pid, range(10, 20), (0,), ahead=ahead, batch=2):
            seen.append(value)
    assert seen == [100, 121, 144]


@pytest.mark.skipif(not can_fork(), reason="read-ahead needs fork and two cores (Linux)")
def test_results_that_cannot_travel_are_computed_here():
    got = list(ordered_map(unpicklable, range(8), batch=2))
    assert [g for g in got if isinstance(g, int)] == [0, 2, 4, 6]
    assert sum(not isinstance(g, int) for g in got) == 4


@pytest.mark.skipif(not can_fork(), reason="read-ahead needs fork and two cores (Linux)")
def test_closing_early_stops_the_second_process(monkeypatch):
    pools = []
    real = read_ahead.ProcessPoolExecutor

    def recording(*args, **kwargs):
        pools.append(real(*args, **kwargs))
        return pools[-1]

    monkeypatch.setattr(read_ahead, "ProcessPoolExecutor", recording)
    gen = ordered_map(square_with_pid, range(40), (0,), batch=2)
    assert next(gen)[0] == 0
    procs = list(pools[0]._processes.values())
    assert len(procs) == 1 and procs[0].is_alive()
    gen.close()
    procs[0].join(10)
    assert not procs[0].is_alive()
