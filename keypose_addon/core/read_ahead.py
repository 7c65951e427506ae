"""An ordered map whose work runs ahead in a second process.

The add-on's BVH import alternates two halves of about equal cost: parsing
a file's text (numpy, no Blender) and keying its F-curves (Blender, on the
main thread).  Threads cannot overlap them: numpy's text parser holds the
GIL (two threads parsing took three times as long as one).  A forked
process can: it parses the next files while Blender keys this one, on the
second core.

Only where a fork is safe and useful: Linux (macOS forbids forking a
process that has started Cocoa, Windows has no fork), two cores or more,
and callers pass ``ahead=False`` in Blender's window (the import operator
there reads in-process; the background runs of the CLI and of pipelines
read ahead).  Anything going wrong in the second process (it died, a result
did not pickle, it stopped answering) costs speed only: that batch and the
rest are read here, and the results are the same either way.
"""
from __future__ import annotations

import multiprocessing
import os
import sys
import warnings
from concurrent.futures import ProcessPoolExecutor

BATCH = 4              # items per task: a round trip costs about a millisecond
DEPTH = 8              # batches computed ahead of the loop at most
WAIT_S = 120.0         # a batch the other process has not returned by then is read here


def can_fork() -> bool:
    return (sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()
            and (os.cpu_count() or 1) >= 2)


def _run_batch(fn, items, args):
    """``[(True, fn(item, *args)) ...]`` up to the first error, which ends
    the list as ``(False, exception)``: raised where the caller reaches it."""
    out = []
    for item in items:
        try:
            out.append((True, fn(item, *args)))
        except Exception as exc:  # noqa: BLE001 - handed back in order, raised by the caller's loop
            out.append((False, exc))
            break
    return out


def ordered_map(fn, items, args=(), *, ahead=True, batch: int = BATCH, depth: int = DEPTH):
    """Yield ``fn(item, *args)`` for ``items`` in order; an exception of
    ``fn`` is raised when the loop reaches its item (the items before it
    were yielded).  With ``ahead`` (and ``can_fork()``, and at least two
    batches of items) a forked process computes them ahead of the loop;
    ``fn`` must be a module-level function and its results picklable;
    at most ``depth`` batches wait ahead of the loop.  Closing the
    generator early stops the other process."""
    items = list(items)
    batch, depth = max(1, int(batch)), max(1, int(depth))
    if not (ahead and can_fork() and len(items) >= 2 * batch):
        for item in items:
            yield fn(item, *args)
        return
    starts = list(range(0, len(items), batch))
    pool = None
    futures = {}

    def submit(k):
        # at most ``depth`` batches ahead: the parsed takes wait in memory
        # until the loop reaches them (all of an hour's would be 130 MB)
        if pool is not None and k < len(starts):
            with warnings.catch_warnings():
                # Python 3.12+ warns of forking a process with threads: the
                # child only parses (numpy) and never touches Blender's threads
                warnings.simplefilter("ignore", DeprecationWarning)
                try:
                    futures[k] = pool.submit(_run_batch, fn, items[starts[k]:starts[k] + batch], args)
                except Exception:  # noqa: BLE001 - a broken pool: this batch is read here
                    pass

    try:
        try:
            pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"))
        except Exception:  # noqa: BLE001 - no second process: everything is read here
            pool = None
        for k in range(depth):
            submit(k)
        for k, s in enumerate(starts):
            future, results = futures.pop(k, None), None
            submit(k + depth)
            if future is not None:
                try:
                    results = future.result(timeout=WAIT_S)
                except Exception:  # noqa: BLE001 - the process failed this batch: read it here
                    results = None
            if results is None:
                results = _run_batch(fn, items[s:s + batch], args)
            for ok, value in results:
                if not ok:
                    raise value
                yield value
    finally:
        if pool is not None:
            _stop(pool)


def _stop(pool):
    """Shut the pool down without waiting for work nobody will read."""
    procs = list((getattr(pool, "_processes", None) or {}).values())    # shutdown forgets them
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    # The pool's own thread reaps its processes: joining them here as well
    # raced it for the exit status (the loser's is_alive() said True for a
    # process already gone).  Wait for that thread instead, boundedly.
    if manager is not None:
        manager.join(5)
    else:
        for proc in procs:
            proc.join(5)
