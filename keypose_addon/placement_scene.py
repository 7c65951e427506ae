"""The scene's side of placement: the armature's floor pose at the playhead,
targets from an Empty or the 3D cursor, and the core Placement that the
panel's settings (or the CLI's options) ask for.

A target's position is its origin on the floor; its facing is its local X
axis seen from above (an Empty turned by H degrees about Z faces heading H,
counter-clockwise from world +X).
"""
import numpy as np

from .core import placement as pl
from .core.postures import heading_joints


def armature_floor_pose(obj, db):
    """Floor pose (heading, x, y) of the armature as it is posed now (at the playhead)."""
    names = db.skeleton.names
    hip, _ = heading_joints(db)
    pos = np.zeros((len(names), 3))
    for j in {int(db.root)} | set(hip or ()):
        pb = obj.pose.bones.get(names[j])
        if pb is None:
            raise ValueError(f"The armature {obj.name!r} has no bone {names[j]!r}: rebuild the motion graph")
        pos[j] = tuple(obj.matrix_world @ pb.head)
    return pl.floor_poses(db, pos[None])[0]


def target_from_matrix(db, matrix, use='BOTH', name=""):
    """Target (core.placement.Target) at a world matrix: its origin and its X axis."""
    m = np.array([list(row) for row in matrix], dtype=np.float64)
    a, b = db.floor
    heading = np.degrees(np.arctan2(m[b, 0], m[a, 0]))
    return pl.Target.make((m[a, 3], m[b, 3]), heading, name=name, use=use)


def panel_target(scene, db):
    """The Generate panel's end target (Empty or 3D cursor), or None."""
    s = scene.keypose
    if s.place_target == 'OBJECT':
        if s.place_object is None:
            raise ValueError("Choose the target Empty (Generate > Placement), or set End Target to None")
        return target_from_matrix(db, s.place_object.matrix_world, s.place_use, s.place_object.name)
    if s.place_target == 'CURSOR':
        return target_from_matrix(db, scene.cursor.matrix, s.place_use, "3D cursor")
    return None


def placement_for(scene, db, indices, *, start_at=None, here=None, end_target=None, item_targets=True):
    """The Placement for key poses ``indices``: start ``start_at`` ('source' /
    'here'; None: the panel's), ``here`` the floor pose to start at (None: the
    armature's now), per-segment targets from the sequence items' Empties
    (``item_targets``) and ``end_target`` (None: the panel's) for the last
    key pose when its item has none."""
    s = scene.keypose
    mode = str(start_at or s.start_at).lower()
    if mode == "here" and here is None:
        if s.armature is None:
            raise ValueError("Choose an armature first (KeyPose panel > Armature)")
        here = armature_floor_pose(s.armature, db)
    start = pl.start_placement(db, indices[0], mode, here)
    targets = [None] * (len(indices) - 1)
    if item_targets and len(s.sequence) == len(indices):
        for i, item in enumerate(list(s.sequence)[1:]):
            if item.target is not None:
                targets[i] = target_from_matrix(db, item.target.matrix_world, s.place_use, item.target.name)
    end = panel_target(scene, db) if end_target is None else end_target
    if targets and targets[-1] is None:
        targets[-1] = end
    return pl.Placement(start=start, start_mode=mode, targets=targets)
