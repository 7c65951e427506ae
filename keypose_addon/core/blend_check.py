"""What a transition's blend shows, for thousands of candidates at once.

The graph build keeps a transition only if its blend is smooth
(``transitions.cap_clean_blends``): every candidate the caps keep is blended as
``synthesis.synthesize`` does it and its per-frame joint steps measured.  On
12 minutes of mocap that is some 20,000 blends of k rows, more work than
the whole distance grid if done with the synthesis' own per-run helpers.
Here the same arithmetic runs on flat arrays:

* sign continuity of every channel comes from one table of the flips
  between consecutive source rows (``_continuous`` recomputes them per run);
* slerp is written once for all transitions, rows and joints;
* forward kinematics sets the root's blended world transform directly
  (what ``solve_root`` + ``forward_kinematics`` reproduce, ancestors at
  rest) and walks the joints one depth level at a time (all joints of a
  level in one batch; the hour set's 22 joints are 6 levels below the
  root), the 3x3 products spelled out on component arrays (numpy's
  batched 3x3 matmul costs far more per product and sums in another order).

The results equal what synthesize plays to rounding (1e-15 m):
``tests/core/test_blend_check.py`` plays one-transition paths through
``synthesize`` and compares their joint steps.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .alignment import floor_axes
from .database import _quat_matrices, forward_kinematics
from .synthesis import _Rig, blend_weights


def _dot4(a, b):
    """Sum over the quaternion axis (axis 0 here, components first), in the
    order ``synthesis._continuous`` uses."""
    return ((a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]) + a[3] * b[3]


def _quat_mul(q, r):
    """Hamilton product of xyzw quaternions, components first (broadcast)."""
    x1, y1, z1, w1 = q
    x2, y2, z2, w2 = r
    return np.stack([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                     w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])


def _matrices(q):
    """Rotation matrix entries ``m[r, c]`` (each shaped like ``q[0]``) of
    unit xyzw quaternions, components first."""
    x, y, z, w = q
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    m = np.empty((3, 3) + np.shape(x))
    m[0, 0], m[0, 1], m[0, 2] = x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw)
    m[1, 0], m[1, 1], m[1, 2] = 2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw)
    m[2, 0], m[2, 1], m[2, 2] = 2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2
    return m


def _matmul(a, b):
    """3x3 products of entry arrays ``(3, 3, ...)`` (broadcast), every entry
    summed in the order ``a[r,0] b[0,c] + a[r,1] b[1,c] + a[r,2] b[2,c]``
    (elementwise: whole stacks of joints in a few calls, the bits of one
    product at a time; ``np.matmul`` / ``einsum`` may sum otherwise)."""
    return (a[:, 0, None] * b[None, 0] + a[:, 1, None] * b[None, 1]) + a[:, 2, None] * b[None, 2]


def _apply(a, v):
    """3x3 entry arrays ``(3, 3, ...)`` times vectors ``(3, ...)``."""
    return (a[:, 0] * v[0] + a[:, 1] * v[1]) + a[:, 2] * v[2]


def _levels(parent, root, fixed):
    """The joints forward kinematics computes (not the root, not the fixed
    ancestors), grouped by depth below a joint already known: every joint
    of a group only needs its parent, so a group is one batch.  Returns
    ``[(joints, parents), ...]`` (parent -1: the armature itself)."""
    depth = np.zeros(len(parent), dtype=np.int64)
    for j in range(len(parent)):
        if j != root and j not in fixed:
            depth[j] = (depth[parent[j]] if parent[j] >= 0 else 0) + 1
    return [(np.flatnonzero(depth == d), parent[depth == d]) for d in range(1, int(depth.max(initial=0)) + 1)]


class BlendTables:
    """Per-row facts of the source clips the batched blend reads, computed
    once per build: the blended channels
    (the root's world orientation in place of its local rotation; the
    root's ancestors are not channels, the output keeps them at rest), the
    running product of their sign flips, the skeleton."""

    def __init__(self, db):
        sk = db.skeleton
        rig = _Rig(db)
        self.root = root = int(rig.root)
        self.n_joints = n_joints = sk.n_joints
        ancestors = set(rig.ancestors)
        self.channel = np.full(n_joints, -1, dtype=np.int64)
        joints = [j for j in range(n_joints) if j not in ancestors]
        self.channel[joints] = np.arange(len(joints))
        rot = np.concatenate([c.rotations for c in db.clips]).astype(np.float64, copy=False)
        positions = np.concatenate([db.positions(c) for c in range(len(db.clips))])
        quat = np.array(rot[:, joints], dtype=np.float64)
        quat[:, self.channel[root]] = _root_orientation(rig, sk, rot)
        # stored row-major (F, 4 * channels), components first in a row: a
        # blend gathers whole rows, one contiguous run each instead of
        # 4 * channels scattered values
        self.quat_rows = np.ascontiguousarray(quat.transpose(0, 2, 1)).reshape(len(quat), -1)
        del quat
        quat = self.quat_rows.reshape(len(self.quat_rows), 4, -1).transpose(1, 2, 0)   # (4, channels, F) view
        flips = np.ones(quat.shape[1:], dtype=np.int8)
        flips[:, 1:] = np.where(_dot4(quat[:, :, 1:], quat[:, :, :-1]) < 0, -1, 1)
        self.sign = np.cumprod(flips, axis=1, dtype=np.int8)                # (channels, F)
        self.offsets = np.concatenate([[0], np.cumsum([c.n_frames for c in db.clips])])
        self.root_pos = np.ascontiguousarray(positions[:, root].T)          # (3, F)
        # the body (root and after) as the output plays the row a blend
        # enters from: the source itself, unless some joint hangs off the
        # root's ancestors (at rest in the output) or off another top bone
        self.parent = np.asarray(sk.parents, dtype=np.int64)
        under_root = np.zeros(n_joints, dtype=bool)
        under_root[root] = True
        for j in range(root + 1, n_joints):
            under_root[j] = self.parent[j] >= 0 and under_root[self.parent[j]]
        played = positions
        if not under_root[root:].all():
            played = np.concatenate([_played(rig, sk, c, clip.n_frames) for c, clip in enumerate(db.clips)])
        self.before = np.ascontiguousarray(played[:, root:].transpose(2, 1, 0))   # (3, J - root, F)
        # the sources' own largest joint step from each row to the next
        self.frame_step = np.zeros(len(positions))
        self.frame_step[:-1] = np.linalg.norm(positions[1:] - positions[:-1], axis=-1).max(axis=-1)
        self.has_children = np.zeros(n_joints, dtype=bool)
        self.has_children[self.parent[self.parent >= 0]] = True
        rest = _quat_matrices(np.asarray(sk.rest_rotations, dtype=np.float64))
        # only rest rotations off identity are multiplied in (BVH imports have none)
        self.has_rest = np.array([not np.array_equal(r, np.eye(3)) for r in rest], dtype=bool)
        self.rest_m = rest
        self.bone = np.asarray(sk.offsets, dtype=np.float64)
        world = np.asarray(sk.world_matrix, dtype=np.float64)
        # children hang off the root's world orientation through
        # world_matrix @ world_rot^-1 (solve_root's inverse)
        self.root_lin = world[:3, :3] @ np.linalg.inv(rig.world_rot)
        # the ancestors at rest: fixed world transforms (world_matrix included);
        # slot -1 (n_joints): the armature itself, the parent of top bones
        self.fixed = {}
        for j in rig.ancestors:
            p = int(self.parent[j])
            g_p, x_p = self.fixed.get(p, (world[:3, :3], world[:3, 3]))
            self.fixed[j] = (g_p @ rest[j], x_p + g_p @ self.bone[j])
        self.preset = [(n_joints, world[:3, :3], world[:3, 3])] + [(j, g, x) for j, (g, x) in self.fixed.items()]
        self.levels = _levels(self.parent, root, self.fixed)
        self.measured = np.array([j for j in range(root, n_joints) if j not in self.fixed], dtype=np.int64)
        self.up = int(db.up)
        self.floor = floor_axes(db.up)
        # BVH joints below the root have rotation channels only: constant heads
        others = [j for j in joints if j != root]
        trans = np.concatenate([c.translations for c in db.clips]).astype(np.float64, copy=False)
        self.const_heads = not np.any(trans[:, others] != trans[:1, others])
        if self.const_heads:
            self.head = self.bone + np.einsum("jab,jb->ja", rest, trans[0])
        else:
            self.trans = np.ascontiguousarray(trans[:, joints].transpose(2, 1, 0))   # (3, channels, F)


def _played(rig, sk, clip, n):
    """World positions of a clip's rows as ``synthesize`` writes them
    (ancestors at rest, the root's world transform kept)."""
    rot, trans = rig.solve_root(rig.clip_frames(clip, 0, n))
    return forward_kinematics(sk, rot, trans)


def _root_orientation(rig, sk, rot):
    """World orientation (F, 4) of the root at every row, as
    ``_Rig.clip_frames`` has it (forward kinematics down to the root only:
    its ancestors and itself, rest then local rotation, world_matrix's
    rotation in front)."""
    rest = _quat_matrices(np.asarray(sk.rest_rotations, dtype=np.float64))
    world = np.broadcast_to(rig.world_rot, (len(rot), 3, 3))
    for j in rig.ancestors + [rig.root]:
        world = world @ (rest[j] @ _quat_matrices(rot[:, j]))
    return Rotation.from_matrix(world).as_quat()


def _up_quat(theta, up):
    q = np.zeros((4,) + theta.shape)
    q[up] = np.sin(0.5 * theta)
    q[3] = np.cos(0.5 * theta)
    return q


def _blend_chunk(tab: BlendTables, ca, sa, cb, sb, align, w_in):
    """Largest body-joint step (m, k) of m transitions (see transition_blend_steps)."""
    # Over 80 lines: the blend is replayed step by step exactly as synthesis does it; the steps share (k, m) row tables.
    k = len(w_in)
    m = len(ca)
    rel = np.arange(k)[:, None]
    fa0, fb0 = tab.offsets[ca] + sa, tab.offsets[cb] + sb
    ra, rb = fa0[None] + rel, fb0[None] + rel                     # (k, m) rows
    qa, qb = (np.ascontiguousarray(tab.quat_rows[r].transpose(2, 0, 1)).reshape(4, -1, k, m)
              for r in (ra, rb))                                  # (4, channels, k, m)
    theta = align[:, 0]
    # B placed by its alignment: the root's world orientation turns about up
    rc = int(tab.channel[tab.root])
    qb[:, rc] = _quat_mul(_up_quat(theta, tab.up)[:, None], qb[:, rc])
    # sign-continuous runs (synthesis._continuous), one arc side per channel
    # for the whole blend (synthesis.blend_rotations)
    qa *= tab.sign[:, ra] * tab.sign[:, fa0][:, None]
    qb *= tab.sign[:, rb] * tab.sign[:, fb0][:, None]
    side = np.where(_dot4(qa, qb).sum(axis=1) < 0, -1.0, 1.0)       # (channels, m)
    qb *= side[:, None]
    # slerp along the arc as signed (synthesis.slerp(..., shortest=False))
    w = w_in[:, None]
    omega = np.arccos(np.clip(_dot4(qa, qb), -1.0, 1.0))             # (channels, k, m)
    so = np.sin(omega)
    small = so < 1e-9
    safe = np.where(small, 1.0, so)
    wa = np.where(small, 1.0 - w, np.sin((1.0 - w) * omega) / safe)
    wb = np.where(small, w, np.sin(w * omega) / safe)
    q = wa * qa + wb * qb
    q /= np.sqrt(_dot4(q, q))
    rot = _matrices(q)                                            # entries (channels, k, m)
    # root world position: linear blend of A's and the aligned B's
    ax, bx = tab.floor
    c, s = np.cos(theta), np.sin(theta)
    pa, pb = tab.root_pos[:, ra], tab.root_pos[:, rb]             # (3, k, m)
    pb_al = pb.copy()
    pb_al[ax] = c * pb[ax] - s * pb[bx] + align[:, 1]
    pb_al[bx] = s * pb[ax] + c * pb[bx] + align[:, 2]
    pos_root = pa + (pb_al - pa) * w
    if not tab.const_heads:
        tra, trb = tab.trans[:, :, ra], tab.trans[:, :, rb]       # (3, channels, k, m)
        trans = tra + (trb - tra) * w
    # world-space frames of every joint, slots as joint ids (slot -1: the
    # armature): world = world_matrix's 3x3 times the joint's world rotation,
    # pos in world coordinates; forward kinematics one depth level at a time
    world = np.empty((3, 3, tab.n_joints + 1, k, m))
    pos = np.empty((3, tab.n_joints + 1, k, m))
    for j, g, x in tab.preset:
        world[:, :, j] = g[:, :, None, None]
        pos[:, j] = x[:, None, None]
    pos[:, tab.root] = pos_root
    if tab.has_children[tab.root]:
        world[:, :, tab.root] = _matmul(tab.root_lin[:, :, None, None], rot[:, :, rc])
    for joints, parents in tab.levels:
        g_p = world[:, :, parents]                                  # (3, 3, joints, k, m)
        if tab.const_heads:
            head = tab.head[joints].T[:, :, None, None]
        else:
            tj = trans[:, tab.channel[joints]]
            rj = tab.rest_m[joints].transpose(1, 2, 0)[:, :, :, None, None]
            head = ((tab.bone[joints].T[:, :, None, None] + rj[:, 0] * tj[0]) + rj[:, 1] * tj[1]) + rj[:, 2] * tj[2]
        pos[:, joints] = pos[:, parents] + _apply(g_p, head)
        inner = tab.has_children[joints]
        if inner.any():
            local = rot[:, :, tab.channel[joints[inner]]]
            turned = tab.has_rest[joints[inner]]
            if turned.any():
                rest = tab.rest_m[joints[inner][turned]].transpose(1, 2, 0)[:, :, :, None, None]
                local[:, :, turned] = _matmul(rest, local[:, :, turned])
            world[:, :, joints[inner]] = _matmul(g_p[:, :, inner], local)
    # the largest step of any body joint: entering from the row before, then within
    body = pos[:, tab.measured]                                     # (3, measured, k, m)
    d = np.empty_like(body)
    before = tab.before[:, (tab.measured - tab.root)[:, None], np.where(sa > 0, fa0 - 1, fa0)[None]]
    np.subtract(body[:, :, 0], before, out=d[:, :, 0])
    np.subtract(body[:, :, 1:], body[:, :, :-1], out=d[:, :, 1:])
    np.multiply(d, d, out=d)
    best = np.sqrt((d[0] + d[1]) + d[2]).max(axis=0)                  # (k, m); the root is always measured
    return best.T


def transition_blend_steps(db, clip_a, start_a, clip_b, start_b, align, window, *, blend=None,
                           chunk: int = 256, tables: BlendTables | None = None):
    """What ``synthesize`` would show at n candidate transitions, without a path.

    Transition t blends rows ``A[start_a .. +k-1]`` with ``B[start_b .. +k-1]``
    (B moved by ``align[t] = (theta, x0, z0)``) as ``synthesize`` does (same
    ease, slerp, root handling, ``blend`` frames).  Returns ``(steps,
    reference)``, both (n, k): the largest joint displacement of the body
    (root and below) at the k steps a transition touches -- step 0 enters
    from ``A[start_a - 1]``, steps 1.. are inside the blend (the step out of
    it is B's own) -- and the larger source's own step there (the reference
    of ``Motion.reference_steps``).  ``chunk`` transitions at a time (bounded
    memory; small chunks stay in cache); ``tables``: ``BlendTables(db)``,
    to reuse over calls."""
    k = int(window)
    blend_k = k if blend is None else int(min(max(int(blend), 1), k))
    w_in = 1.0 - blend_weights(k, blend_k)
    clip_a, start_a, clip_b, start_b = (np.asarray(x, dtype=np.int64).reshape(-1)
                                        for x in (clip_a, start_a, clip_b, start_b))
    align = np.asarray(align, dtype=np.float64).reshape(-1, 3)
    n = len(clip_a)
    steps = np.zeros((n, k))
    reference = np.zeros((n, k))
    if n == 0:
        return steps, reference
    tab = BlendTables(db) if tables is None else tables
    chunk = max(1, int(chunk))
    for lo in range(0, n, chunk):
        sl = slice(lo, min(n, lo + chunk))
        steps[sl] = _blend_chunk(tab, clip_a[sl], start_a[sl], clip_b[sl], start_b[sl], align[sl], w_in)
    reference[:] = np.maximum(_own_steps(tab, clip_a, start_a, k), _own_steps(tab, clip_b, start_b, k))
    return steps, reference


def _own_steps(tab: BlendTables, clips, first, k):
    """The sources' own largest joint step at the k steps (entering, inside);
    a clamped pair of rows (at a clip's ends) is a zero step."""
    offs = tab.offsets
    s_rel = np.arange(-1, k - 1)
    last = (offs[clips + 1] - offs[clips] - 1)[:, None]
    a = np.clip(first[:, None] + s_rel[None], 0, last)
    b = np.clip(first[:, None] + s_rel[None] + 1, 0, last)
    return np.where(b > a, tab.frame_step[offs[clips][:, None] + a], 0.0)
