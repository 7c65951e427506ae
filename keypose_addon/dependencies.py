"""Does the scientific stack the add-on runs on import and work?

Blender gives every extension one shared site-packages in which the newest
copy of a package wins, and a user's PYTHONPATH or another add-on can put its
own copy of scipy or scikit-learn in front of the one this extension
bundles.  Registering on a broken stack would fail half-way with a traceback,
so registration asks :func:`problem` first and, when it answers, registers
only a panel that shows the answer (the CLI prints it and exits).

No bpy here: the check runs in plain Python too (tests, tools).
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import re
import sys
from dataclasses import dataclass

_FIX = ("remove that copy (or the add-on or PYTHONPATH entry that brings it) or reinstall "
        "KeyPose Motion Graph, then restart Blender")


@dataclass(frozen=True)
class Requirement:
    dist: str          # the name users know (pip's)
    module: str        # the import name
    minimum: tuple     # lowest version we run on
    below: tuple       # first version we do not accept
    why: str           # where the lowest version comes from


# Lowest: what Debian's Blender 3.4 runs on (NumPy 1.24, SciPy 1.10, scikit-learn 1.2,
# the oldest stack tested).  Upper: the next major release, where these projects
# announce breaking changes; within the range the smoke calls below catch the rest.
REQUIREMENTS = (
    Requirement("numpy", "numpy", (1, 23), (3, 0), "Blender's own"),
    Requirement("scipy", "scipy", (1, 10), (2, 0), "bundled with the extension"),
    Requirement("scikit-learn", "sklearn", (1, 2), (2, 0), "bundled with the extension"),
)


def parse_version(text: str) -> tuple:
    """``'1.16.3'`` -> (1, 16, 3); pre-release and local tails are dropped
    (``'2.5.0rc1'`` -> (2, 5, 0), ``'1.10.0.dev0+git'`` -> (1, 10, 0))."""
    numbers = []
    for part in str(text).split(".")[:3]:
        match = re.match(r"\d+", part)
        if not match:
            break
        numbers.append(int(match.group()))
    return tuple(numbers)


def _dotted(version: tuple) -> str:
    return ".".join(str(n) for n in version)


def _origin(module_name: str) -> str:
    """Folder a module is (or would be) imported from, without importing it."""
    mod = sys.modules.get(module_name)
    path = getattr(mod, "__file__", None) if mod is not None else None
    if path is None:
        try:
            spec = importlib.util.find_spec(module_name)
        except (ImportError, ValueError):
            spec = None
        path = spec.origin if spec is not None and spec.origin else None
    if not path:
        return "nowhere on sys.path"
    return os.path.dirname(os.path.dirname(os.path.abspath(path)))


def _check_version(req: Requirement) -> str | None:
    try:
        mod = importlib.import_module(req.module)
    except Exception as exc:  # noqa: BLE001 - a broken build raises anything (ImportError, AttributeError...)
        reason = " ".join(f"{type(exc).__name__}: {exc}".split())[:160]
        return f"{req.dist} cannot be imported from {_origin(req.module)} ({reason})"
    version = parse_version(getattr(mod, "__version__", ""))
    if not version or not (req.minimum <= version < req.below):
        shown = getattr(mod, "__version__", "of unknown version")
        return (f"{req.dist} {shown} from {_origin(req.module)} is not supported: KeyPose needs "
                f"{req.dist} {_dotted(req.minimum)} or newer, below {_dotted(req.below)}")
    return None


def _smoke_scipy() -> None:
    """The scipy calls the core depends on, on a few points."""
    import numpy as np
    from scipy import ndimage, sparse
    from scipy.sparse import csgraph
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation, Slerp

    cycle = sparse.csr_matrix(np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], dtype=float))
    count, _labels = csgraph.connected_components(cycle, directed=True, connection="strong")
    dist = csgraph.dijkstra(cycle, indices=0)
    if count != 1 or not np.allclose(dist, [0, 1, 2]):
        raise RuntimeError("scipy.sparse.csgraph gives wrong results")
    if cKDTree(np.array([[0.0, 0.0], [1.0, 1.0]])).query([0.9, 0.8])[1] != 1:
        raise RuntimeError("scipy.spatial.cKDTree gives wrong results")
    ends = Rotation.from_rotvec([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2]])
    half = Slerp([0.0, 1.0], ends)([0.5]).as_rotvec()[0]
    if not np.allclose(half, [0.0, 0.0, np.pi / 4]):
        raise RuntimeError("scipy.spatial.transform.Slerp gives wrong results")
    if ndimage.minimum_filter(np.array([3.0, 1.0, 2.0]), size=3)[0] != 1.0:
        raise RuntimeError("scipy.ndimage gives wrong results")


def _smoke_sklearn() -> None:
    """The latent map's own MDS call on the corners of a unit square."""
    import numpy as np
    from .core.latent import smacof_map

    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    delta = np.linalg.norm(square[:, None] - square[None], axis=-1)
    coords, _stress, _iters = smacof_map(delta, seed=0)
    embedded = np.linalg.norm(coords[:, None] - coords[None], axis=-1)
    if not np.allclose(embedded, delta, atol=0.05):
        raise RuntimeError("sklearn.manifold.MDS gives wrong results")


_SMOKE = {"scipy": _smoke_scipy, "sklearn": _smoke_sklearn}
_RESULT: list = []


def check() -> list[str]:
    """Every problem with the stack, one sentence each (empty when all works)."""
    problems = []
    for req in REQUIREMENTS:
        found = _check_version(req)
        if found is None and req.module in _SMOKE and not problems:
            try:
                _SMOKE[req.module]()
            except Exception as exc:  # noqa: BLE001 - any failure of the smoke call is the finding
                reason = " ".join(f"{type(exc).__name__}: {exc}".split())[:160]
                found = f"{req.dist} from {_origin(req.module)} does not work ({reason})"
        if found:
            problems.append(found)
    return problems


def problem() -> str | None:
    """One line for the panel and the CLI, or None when the stack works.
    Checked once per Blender session (the modules stay imported anyway)."""
    if not _RESULT:
        problems = check()
        _RESULT.append(None if not problems else
                       "KeyPose Motion Graph cannot start: " + "; ".join(problems) + ". To fix: " + _FIX + ".")
    return _RESULT[0]
