"""The 2D latent map of key poses, and picking on it.

Map: the key poses are embedded in 2D by metric MDS (SMACOF, scikit-learn)
on the paper's posture distance between single-frame point clouds.  The
posture distance ``D`` (alignment.py) is a weighted sum of SQUARED joint
distances after the best floor-plane alignment, so we embed ``sqrt(D)``:

* ``sqrt(D)`` is a metric.  The aligning transforms (rotation about the
  vertical plus a floor translation) act isometrically on the weighted
  point-cloud space, and the minimum over such a group of a Euclidean norm is
  a (pseudo)metric on the orbits, triangle inequality included.  Metric MDS
  fits Euclidean map distances to the dissimilarities, so it should be fed
  a metric.
* ``D`` itself squares every distance and is not a metric (on the fight
  set 163,236 of the 1.48 M key-pose triples break the triangle
  inequality, by up to 4.1; none do for ``sqrt(D)``).  Metric MDS on ``D``
  spends its stress on the few largest pairs (a kick against a crouch) and
  squashes the neighbourhoods a user picks from: the leave-one-out 5-NN
  type vote on the map drops from 0.84 (``sqrt(D)``) to 0.79.  (Stress-1
  values of the two are not comparable, they fit different numbers: 0.22
  for ``sqrt(D)``, 0.14 for ``D``.)

The SMACOF run is deterministic: it starts from classical (Torgerson) MDS,
runs once (``n_init=1``) with a fixed ``random_state``, and the result is
rotated onto its principal axes with fixed signs, so the same data always
gives the same picture.  Coordinates are normalised to the image: ``(u, v)``
in ``[0, 1]^2`` with ``u`` left to right and ``v`` TOP TO BOTTOM (rows of
the image returned by pictures.render_map; the glue flips Blender's
bottom-up mouse y), aspect ratio preserved, inside a margin.

The detail queries over all frames (nearby postures, postures for a
target) are in ``postures.py``.
"""
from __future__ import annotations

import inspect
import re
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import eigh
from scipy.sparse.linalg import eigsh
from scipy.spatial import cKDTree
import sklearn
from sklearn.manifold import MDS

from .alignment import pairwise_posture_distance

# SMACOF budget: the full 300 iterations up to this many points, then the
# iteration count shrinks with n^2 so a 2,000 pose map stays within seconds.
# Every iteration costs ~n^2 (~0.1-0.3 s at n = 2,000 with scikit-learn)
# and the classical-MDS start is already close: at 2,000 fight-set frames
# stress-1 is 0.40 at the start, 0.226 after the 6 iterations we run, 0.220
# after 10 and 0.215 after 40.
_FULL_ITER_POINTS = 300
_MAX_ITER = 300
_MIN_ITER = 6
_DENSE_EIGEN_POINTS = 300
_EPS = 1e-6          # scikit-learn >= 1.7 convergence tolerance (relative stress change)


# ---------------------------------------------------------------------------
# distances
# ---------------------------------------------------------------------------
def key_pose_distances(db, indices=None) -> np.ndarray:
    """Posture distance ``D`` (squared, paper's formula) between key poses,
    ``(K, K)``, symmetric with a zero diagonal.  ``indices`` selects key poses
    (default all)."""
    clouds = db.key_pose_positions()
    if indices is not None:
        clouds = clouds[np.asarray(indices, dtype=np.int64)]
    d = pairwise_posture_distance(clouds, clouds, db.joint_weights, up=db.up)
    d = 0.5 * (d + d.T)           # the closed form is symmetric up to rounding
    np.fill_diagonal(d, 0.0)
    return d


def kruskal_stress(dissimilarities, coords) -> float:
    """Kruskal's stress-1: sqrt(sum (d_ij - |x_i - x_j|)^2 / sum d_ij^2) over
    pairs.  0 is a perfect fit; ~0.1 fair, ~0.2 poor (Kruskal 1964)."""
    delta = np.asarray(dissimilarities, dtype=np.float64)
    x = np.asarray(coords, dtype=np.float64)
    if len(x) < 2:
        return 0.0
    sq = np.einsum("ij,ij->i", x, x)
    dist = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2.0 * x @ x.T, 0.0))
    denom = float((delta ** 2).sum())
    if denom <= 0.0:
        return 0.0
    return float(np.sqrt(((dist - delta) ** 2).sum() / denom))


# ---------------------------------------------------------------------------
# MDS
# ---------------------------------------------------------------------------
def classical_mds(delta, n_components: int = 2) -> np.ndarray:
    """Torgerson MDS of a dissimilarity matrix: the top eigenvectors of the
    double-centred ``-delta^2 / 2``.  Signs fixed so the largest-magnitude
    coordinate of each axis is positive (eigen solvers may flip them)."""
    delta = np.asarray(delta, dtype=np.float64)
    n = len(delta)
    sq = delta ** 2
    row = sq.mean(axis=1)
    b = -0.5 * (sq - row[:, None] - row[None, :] + row.mean())
    k = min(n_components, n)
    if n > _DENSE_EIGEN_POINTS:
        # Lanczos for the top pair: ~100x faster than a dense solve at
        # n = 2,000; a fixed start vector keeps it deterministic.
        v0 = np.cos(np.arange(n) * 0.7071) + 1.5
        vals, vecs = eigsh(b, k=k, which="LA", v0=v0, tol=1e-10)
    else:
        vals, vecs = eigh(b, subset_by_index=[n - k, n - 1])
    order = np.argsort(vals)[::-1]
    vals, vecs = np.maximum(vals[order], 0.0), vecs[:, order]
    x = vecs * np.sqrt(vals)
    if k < n_components:
        x = np.hstack([x, np.zeros((n, n_components - k))])
    return _fix_signs(x)


def _fix_signs(x):
    idx = np.argmax(np.abs(x), axis=0)
    signs = np.sign(x[idx, np.arange(x.shape[1])])
    signs[signs == 0] = 1.0
    return x * signs


def _principal_axes(x):
    """Rotate a 2D configuration onto its principal axes (widest first) so the
    picture is landscape and does not depend on the solver's rotation."""
    x = x - x.mean(axis=0)
    if len(x) < 2:
        return x
    _, vecs = np.linalg.eigh(x.T @ x)
    return _fix_signs(x @ vecs[:, ::-1])


def _sklearn_version():
    nums = re.findall(r"\d+", sklearn.__version__)[:2]
    return tuple(int(n) for n in nums) + (0,) * (2 - len(nums))


def _mds_estimator(n: int, seed: int, max_iter: int):
    """``sklearn.manifold.MDS`` configured for precomputed dissimilarities,
    metric SMACOF, one deterministic run, across the scikit-learn versions we
    meet: 1.2 (Debian's Blender 3.4) to 1.7+ (wheels for Blender 4.x/5.x)."""
    params = inspect.signature(MDS).parameters
    kwargs = dict(n_components=2, n_init=1, max_iter=int(max_iter), random_state=int(seed))
    if "metric_mds" in params:           # newer API: metric= names the dissimilarity
        kwargs.update(metric="precomputed", metric_mds=True)
    else:
        kwargs.update(metric=True, dissimilarity="precomputed")
    if "normalized_stress" in params:
        # 1.2 raises for True with metric MDS and warns when left unset; we
        # compute Kruskal stress-1 ourselves either way.
        kwargs["normalized_stress"] = False
    # The convergence test changed in 1.7: before, the raw stress change
    # divided by sqrt(sum of squared distances) (~n for our unit-RMS input);
    # since, divided by half the sum of squared distances (~n^2/2).  Scale eps
    # so both stop at the same relative improvement.
    eps = _EPS if _sklearn_version() >= (1, 7) else _EPS * max(n, 2) / 2.0
    kwargs["eps"] = eps
    return MDS(**kwargs)


def smacof_map(delta, *, seed: int = 0, max_iter: int | None = None):
    """Metric MDS of a dissimilarity matrix, classical-MDS start.
    Returns ``(coords (n, 2), stress_1, n_iter)``; coords in the units of
    ``delta``, centred, on principal axes."""
    delta = np.asarray(delta, dtype=np.float64)
    n = len(delta)
    if n == 1:
        return np.zeros((1, 2)), 0.0, 0
    off = delta[~np.eye(n, dtype=bool)]
    scale = float(np.sqrt(np.mean(off ** 2))) if off.size else 0.0
    if not np.isfinite(scale) or scale <= 0.0:
        # every pose identical: one spot
        return np.zeros((n, 2)), 0.0, 0
    unit = delta / scale
    init = classical_mds(unit)
    if n <= 3:
        # classical MDS is exact for 2 or 3 points (a metric on 3 points is
        # always Euclidean in the plane)
        x = init
        iters = 0
    else:
        if max_iter is None:
            max_iter = _MAX_ITER if n <= _FULL_ITER_POINTS else max(
                _MIN_ITER, int(_MAX_ITER * (_FULL_ITER_POINTS / n) ** 2))
        mds = _mds_estimator(n, seed, max_iter)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            x = mds.fit_transform(unit, init=init)
        iters = int(getattr(mds, "n_iter_", max_iter))
    x = _principal_axes(x) * scale
    return x, kruskal_stress(delta, x), iters


@dataclass(frozen=True)
class MapView:
    """The square of the map an image shows: ``[u0, u0 + size] x [v0, v0 +
    size]`` in map units (``size = 1 / zoom``; zoom 1 is the whole map).
    Image coordinates ``(x, y)`` are 0..1 across the image, like map ones."""

    u0: float = 0.0
    v0: float = 0.0
    size: float = 1.0

    MAX_ZOOM = 16.0

    @classmethod
    def around(cls, centre, zoom: float) -> "MapView":
        """The view of ``zoom`` centred on ``centre`` (u, v), kept inside the map."""
        zoom = float(np.clip(zoom, 1.0, cls.MAX_ZOOM))
        size = 1.0 / zoom
        u0 = float(np.clip(float(centre[0]) - 0.5 * size, 0.0, 1.0 - size))
        v0 = float(np.clip(float(centre[1]) - 0.5 * size, 0.0, 1.0 - size))
        return cls(u0, v0, size)

    @property
    def zoom(self) -> float:
        return 1.0 / self.size

    @property
    def centre(self):
        return (self.u0 + 0.5 * self.size, self.v0 + 0.5 * self.size)

    def to_map(self, x, y):
        """Image point -> map point."""
        return self.u0 + float(x) * self.size, self.v0 + float(y) * self.size

    def to_image(self, u, v):
        """Map point(s) -> image point(s) (outside 0..1 when not in view)."""
        return (np.asarray(u, dtype=np.float64) - self.u0) / self.size, \
            (np.asarray(v, dtype=np.float64) - self.v0) / self.size

    def zoomed(self, factor: float, x: float = 0.5, y: float = 0.5) -> "MapView":
        """Zoom by ``factor`` (> 1 in) keeping the map point under image point
        ``(x, y)`` where it is, as far as the map's edges allow."""
        zoom = float(np.clip(self.zoom * float(factor), 1.0, self.MAX_ZOOM))
        size = 1.0 / zoom
        u, v = self.to_map(x, y)
        return MapView.around((u - (x - 0.5) * size, v - (y - 0.5) * size), zoom)


@dataclass
class LatentMap:
    """Key poses placed in the unit square of the map image.

    ``coords[i]`` is ``(u, v)`` of key pose ``key_poses[i]`` (index into
    ``db.key_poses``), ``u`` left->right, ``v`` top->bottom, both in
    ``[margin, 1 - margin]``; ``types[i]`` its type.  ``stress`` is Kruskal
    stress-1 of the embedding against ``distances`` (``sqrt`` of the
    posture distance, the dissimilarities MDS fitted).  ``scale`` converts
    map units back to distance units (``|du, dv| * scale``)."""

    coords: np.ndarray
    key_poses: np.ndarray
    types: list
    stress: float
    distances: np.ndarray
    scale: float = 1.0
    margin: float = 0.08
    n_iter: int = 0
    map_types: tuple | None = None
    _tree: cKDTree = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        self.coords = np.asarray(self.coords, dtype=np.float64).reshape(-1, 2)
        self.key_poses = np.asarray(self.key_poses, dtype=np.int64).reshape(-1)
        self._tree = cKDTree(self.coords) if len(self.coords) else None

    def __len__(self):
        return len(self.key_poses)

    def nearest(self, u, v, *, max_distance=None, return_distance=False):
        """Key-pose index (into ``db.key_poses``) of the point nearest to
        ``(u, v)``, or -1 if the map is empty or no point is within
        ``max_distance`` (map units, e.g. a pick radius / image size).
        With ``return_distance`` returns ``(index, distance)``."""
        if self._tree is None:
            return (-1, np.inf) if return_distance else -1
        dist, i = self._tree.query((float(u), float(v)), k=1)
        index = int(self.key_poses[i])
        if max_distance is not None and dist > max_distance:
            index = -1
        return (index, float(dist)) if return_distance else index

    def nearest_k(self, u, v, k: int = 5):
        """``(indices, distances)`` of the ``k`` points nearest to ``(u, v)``,
        nearest first (fewer if the map has fewer points)."""
        k = min(int(k), len(self))
        if k <= 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        dist, i = self._tree.query((float(u), float(v)), k=k)
        return self.key_poses[np.atleast_1d(i)], np.atleast_1d(dist).astype(np.float64)

    def position(self, key_pose: int):
        """``(u, v)`` of a key pose on this map; KeyError if it is not on it."""
        hit = np.flatnonzero(self.key_poses == int(key_pose))
        if not len(hit):
            raise KeyError(f"key pose {key_pose} is not on this map")
        return tuple(self.coords[hit[0]])

    def index_of(self, key_pose: int) -> int:
        """Row of ``coords`` holding a key pose, -1 if absent."""
        hit = np.flatnonzero(self.key_poses == int(key_pose))
        return int(hit[0]) if len(hit) else -1


def _normalise(x, margin):
    """Fit a configuration into [margin, 1 - margin]^2, aspect preserved,
    centred.  v grows downwards; the map's second axis points up on screen."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) == 0:
        return x.reshape(0, 2), 1.0
    lo, hi = x.min(axis=0), x.max(axis=0)
    extent = float((hi - lo).max())
    if extent <= 0.0:
        return np.full((len(x), 2), 0.5), 1.0
    span = 1.0 - 2.0 * margin
    centre = 0.5 * (lo + hi)
    u = 0.5 + (x[:, 0] - centre[0]) / extent * span
    v = 0.5 - (x[:, 1] - centre[1]) / extent * span
    return np.column_stack([u, v]), extent / span


def build_latent_map(db, *, types=None, seed: int = 0, margin: float = 0.08,
                     max_iter: int | None = None) -> LatentMap:
    """MDS map of the key poses of ``db``: all of them (``types=None``) or
    those of the given types (a name or a list of names).  Deterministic for
    a given database and ``seed``.  Raises ValueError (with a message for the
    user) when there is nothing to map."""
    if isinstance(types, str):
        types = [types]
    if types is not None:
        types = list(types)
        unknown = [t for t in types if t not in set(db.types)]
        if unknown:
            raise ValueError(f"no key poses of type {', '.join(map(repr, unknown))}; "
                             f"types present: {', '.join(db.types) or 'none'}")
        indices = np.array([k for k, kp in enumerate(db.key_poses) if kp.type in set(types)],
                           dtype=np.int64)
    else:
        indices = np.arange(len(db.key_poses), dtype=np.int64)
    if len(indices) == 0:
        raise ValueError("no key poses to map: mark key poses with timeline markers named by type "
                         "(e.g. 'punch', 'kick.001') first")
    delta = np.sqrt(key_pose_distances(db, indices))
    x, stress, iters = smacof_map(delta, seed=seed, max_iter=max_iter)
    coords, scale = _normalise(x, margin)
    return LatentMap(coords=coords, key_poses=indices,
                     types=[db.key_poses[k].type for k in indices], stress=stress,
                     distances=delta, scale=scale, margin=margin, n_iter=iters,
                     map_types=None if types is None else tuple(types))
