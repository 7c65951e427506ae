"""The motion-graph build as a job the panel runs in steps (the modal
keypose.build_graph), with progress and cancel.

A ``BuildJob`` drives ``pipeline.build_for_scene_steps``: the scene is read
on the main thread a few actions per step, the bpy-free graph and map are
built in a worker thread, and the entry is stored on the main thread at the
end.  ``advance(budget)`` runs steps for at most about ``budget`` seconds
(returning at once while the worker thread computes), so Blender redraws
between steps.  ``cancel()`` stops it: the worker thread stops at its next
block (``core.progress.Cancelled``), nothing was stored, and an action list
the build filled is emptied again -- the scene and the cache are as before.

One job at a time (``current()``); ``last_progress()`` keeps the progress of
the last build, synchronous ones included, for the panel and the tests.  An
undo, redo or file load while a job runs cancels it first: the job holds
references to the scene's data that those replace.
"""
from __future__ import annotations

import time

import bpy

from . import cache, pipeline
from .core.progress import Progress, advance

STAGE_LABELS = {"read": "Reading the actions", "distance": "Comparing windows",
                "graph": "Choosing transitions", "map": "Laying out the map"}

_CURRENT: list = []     # the job under way (at most one)
_LAST: list = [None]    # Progress of the last build


class BuildJob:
    def __init__(self, scene, *, force=False, on_stage=None):
        settings = scene.keypose
        self.armature = settings.armature.name if settings.armature is not None else ""
        # build_for_scene fills an empty action list: a cancelled build empties it again
        self._filled = not len(settings.actions)
        self._index = settings.action_index
        self._scene = scene
        self.progress = Progress(on_stage=on_stage)
        self.entry = None
        self.finished = False
        self.started = time.perf_counter()
        self.steps = 0
        self.longest_step = (0.0, "")     # (seconds, stage): the longest the window waited on a step
        self._steps = self._run(scene, force)
        _LAST[0] = self.progress

    def _run(self, scene, force):
        while not cache.wait_for_workers(0):     # a cancelled build's thread is still stopping
            yield None
        return (yield from pipeline.build_for_scene_steps(scene, progress=self.progress, force=force))

    def advance(self, budget=0.1) -> bool:
        """Run steps for about ``budget`` seconds; True once the build is done
        (``self.entry``).  Errors of the build (ValueError with the user's
        message) propagate; the job is then over."""
        t = time.perf_counter()
        try:
            done, entry = advance(self._steps, budget)
        except BaseException:
            self.finished = True
            raise
        finally:
            spent = time.perf_counter() - t
            self.steps += 1
            if spent > self.longest_step[0]:
                self.longest_step = (spent, self.progress.name)
        if done:
            self.entry, self.finished = entry, True
            self.progress.end()
        return done

    def cancel(self):
        """Stop the build and leave the scene and the cache as they were."""
        if self.entry is not None:      # already built and stored: nothing to undo
            return
        self.progress.cancel()
        self._steps.close()
        self.finished = True
        settings = self._scene.keypose
        if self._filled and len(settings.actions):
            settings.actions.clear()
            settings.action_index = self._index

    def status(self) -> str:
        """One line for the panel / status bar: stage and percentage."""
        label = STAGE_LABELS.get(self.progress.name, "Building")
        return f"{label}: {int(100 * self.progress.fraction)}%"

    @property
    def seconds(self) -> float:
        return time.perf_counter() - self.started


_HANDLERS = ("undo_pre", "redo_pre", "load_pre")


def start(scene, *, force=False, on_stage=None) -> BuildJob:
    """Start the one job (ValueError when another one is under way)."""
    if current() is not None:
        raise ValueError("A motion-graph build is already under way (Esc cancels it)")
    job = BuildJob(scene, force=force, on_stage=on_stage)
    _CURRENT.append(job)
    for name in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if _stop_handler not in handlers:
            handlers.append(_stop_handler)
    return job


def current():
    """The job under way, or None."""
    while _CURRENT and _CURRENT[0].finished:
        _CURRENT.pop(0)
    if not _CURRENT:
        for name in _HANDLERS:
            handlers = getattr(bpy.app.handlers, name)
            if _stop_handler in handlers:
                handlers.remove(_stop_handler)
    return _CURRENT[0] if _CURRENT else None


def stop_all():
    """Cancel the job under way (undo, redo, file load, add-on disabled)."""
    job = current()
    if job is not None:
        job.cancel()
    _CURRENT.clear()
    current()


def _stop_handler(*_args):
    stop_all()


def last_progress():
    """The ``Progress`` of the last build (None before the first)."""
    return _LAST[0]


def remember(progress):
    """Record the progress of a build that ran without a job (the synchronous operator)."""
    _LAST[0] = progress
