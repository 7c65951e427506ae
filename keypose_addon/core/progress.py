"""Progress and cancellation of long jobs (the graph build, the scene read).

A long job gets a ``progress`` callable and calls ``progress(fraction)``
(0..1 within its current stage) between blocks of work.  ``Progress`` is
the one the add-on passes: it remembers the stage and fraction for whoever
shows them (the panel, the CLI), times every stage, and raises ``Cancelled``
from inside the job once ``cancel()`` was called -- so a job stops at its
next block and leaves nothing behind (its results were never stored).  Any
plain callable still works where a job takes ``progress``; ``stage(progress,
name)`` names a new stage only when the callable has stages.

``drain(steps)`` runs a generator of steps (one that yields fractions and
returns its result, like ``scene_read.read_scene_steps``) to the end;
``advance(steps, budget)`` runs it for a time slice (a modal operator's tick);
``scaled_steps`` runs one inside another's share of the fraction.
"""
from __future__ import annotations

import threading
import time


class Cancelled(Exception):
    """The user cancelled the job; nothing was changed."""


class Progress:
    """Stage and fraction of a job; ``cancel()`` makes the job's next
    ``progress(...)`` call (or stage change) raise ``Cancelled``.

    ``fraction`` is the job's own 0..1 (the caller maps sub-jobs onto parts
    of it with ``scaled``); ``name`` the current stage; ``stages`` the
    finished ones with their seconds.  ``on_stage(name, seconds)`` is called
    when a stage ends, from the thread the job runs in."""

    def __init__(self, on_stage=None):
        self.on_stage = on_stage
        self.name = ""
        self.fraction = 0.0
        self.stages: list = []         # (name, seconds) of the finished stages
        self._started = None
        self._cancel = threading.Event()
        self._lock = threading.Lock()

    def __call__(self, fraction):
        if self._cancel.is_set():
            raise Cancelled("cancelled")
        self.fraction = min(1.0, max(0.0, float(fraction)))

    def stage(self, name):
        """End the current stage (timing it) and start ``name``."""
        self.end()
        if self._cancel.is_set():
            raise Cancelled("cancelled")
        with self._lock:
            self.name, self._started = str(name), time.perf_counter()

    def end(self):
        """End the current stage (if any)."""
        with self._lock:
            if self._started is None:
                return
            done = (self.name, time.perf_counter() - self._started)
            self.stages.append(done)
            self._started = None
        if self.on_stage is not None:
            self.on_stage(*done)

    def cancel(self):
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def seconds(self) -> dict:
        """{stage: seconds} of the finished stages (a repeated stage adds up)."""
        out: dict = {}
        for n, s in self.stages:
            out[n] = out.get(n, 0.0) + s
        return out


class _Scaled:
    """``progress`` seen through ``lo + (hi - lo) * fraction``; stages pass through."""

    def __init__(self, progress, lo, hi):
        self.progress, self.lo, self.hi = progress, float(lo), float(hi)

    def __call__(self, fraction):
        self.progress(self.lo + (self.hi - self.lo) * float(fraction))

    def stage(self, name):
        stage(self.progress, name)


def scaled(progress, lo, hi):
    """``progress`` mapped onto ``lo..hi`` (None stays None)."""
    return None if progress is None else _Scaled(progress, lo, hi)


def stage(progress, name):
    """Start stage ``name`` on ``progress`` if it has stages (a ``Progress``
    or ``scaled`` one; plain callables and None are left alone)."""
    begin = getattr(progress, "stage", None)
    if begin is not None:
        begin(name)


def check(progress, fraction):
    """``progress(fraction)`` when there is a progress callable (may raise ``Cancelled``)."""
    if progress is not None:
        progress(fraction)


def advance(steps, budget):
    """Run a generator of steps for about ``budget`` seconds, or until it
    yields None ("waiting on other work").  Returns ``(True, result)`` once
    it has ended, else ``(False, None)``."""
    end = time.perf_counter() + budget
    while True:
        try:
            value = next(steps)
        except StopIteration as stop:
            return True, stop.value
        if value is None or time.perf_counter() >= end:
            return False, None


def scaled_steps(steps, lo=0.0, hi=1.0, report=None):
    """Drive the generator of steps ``steps``, yielding its fractions mapped
    onto ``lo..hi`` (and passing them to ``report``, when given); a None
    ("waiting on other work") passes through.  Returns what it returns."""
    while True:
        try:
            f = next(steps)
        except StopIteration as stop:
            return stop.value
        if f is None:
            yield None
            continue
        f = lo + (hi - lo) * f
        if report is not None:
            report(f)
        yield f


def drain(steps):
    """Run a generator of steps to its end; returns what it returns."""
    while True:
        try:
            next(steps)
        except StopIteration as stop:
            return stop.value
