"""sample_blends/fighter.blend opens on every supported Blender and holds what
the add-on and the GUI test rely on: a ~20-bone "Fighter" armature with a body
mesh that deforms, several actions laid out as NLA strips, >= 12 key-pose
markers of each of the six types inside those strips, and poses that match
their marker (a punch reaches farther than the stance next to it, a kick lifts
a foot, feet are on the floor in stance).

Self-contained on purpose: only bpy, the file is opened here (the add-on is
not needed).  Regenerate the file with tools/make_sample_blend.py."""
import math
import os
import pathlib
import re

import pytest

bpy = pytest.importorskip("bpy")

ROOT = pathlib.Path(__file__).resolve().parents[2]
# KEYPOSE_SAMPLE_BLEND checks another file (e.g. a freshly regenerated one)
BLEND = pathlib.Path(os.environ.get("KEYPOSE_SAMPLE_BLEND", ROOT / "sample_blends" / "fighter.blend"))
TYPES = ("stance", "forward", "backward", "punch", "kick", "guard")
HANDS = ("hand.L", "hand.R")
FEET = ("toe.L", "toe.R", "foot.L", "foot.R")


@pytest.fixture(scope="module")
def scene():
    if not BLEND.is_file():
        pytest.fail(f"{BLEND} is missing: run tools/make_sample_blend.py (see its docstring)")
    bpy.ops.wm.open_mainfile(filepath=str(BLEND))
    return bpy.context.scene


@pytest.fixture(scope="module")
def fighter(scene):
    obj = bpy.data.objects.get("Fighter")
    assert obj is not None and obj.type == 'ARMATURE', "no armature object named 'Fighter'"
    return obj


def markers_by_type(scene):
    out = {t: [] for t in TYPES}
    for m in scene.timeline_markers:
        match = re.fullmatch(r"(.+?)(?:\.(\d{3}))?", m.name)
        if match and match.group(1) in out:
            out[match.group(1)].append(m.frame)
    return {t: sorted(v) for t, v in out.items()}


def pose_at(scene, obj, frame):
    """World-space heads/tails of the evaluated pose at a scene frame."""
    scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mw = ev.matrix_world
    return {pb.name: (mw @ pb.head, mw @ pb.tail, mw.to_3x3() @ pb.matrix.to_3x3()) for pb in ev.pose.bones}


def test_armature_is_a_standing_humanoid(fighter):
    bones = fighter.data.bones
    assert 18 <= len(bones) <= 24
    for name in ("hips", "spine", "chest", "neck", "head") + HANDS + FEET + (
            "upper_arm.L", "forearm.R", "thigh.L", "shin.R", "shoulder.L"):
        assert name in bones, f"bone {name} missing"
    tops = [b.tail_local.z for b in bones] + [b.head_local.z for b in bones]
    assert 1.6 < max(tops) < 1.9, "the rest pose should be about 1.75 m tall, Z up"
    assert min(tops) > -0.02, "the rest pose stands on the floor"
    assert bones["head"].head_local.z > bones["hips"].head_local.z > bones["shin.L"].head_local.z
    assert bones["hand.L"].head_local.x > 0.5 and bones["hand.R"].head_local.x < -0.5, "T-pose, .L at +X"
    assert all(pb.rotation_mode == 'QUATERNION' for pb in fighter.pose.bones)


def test_markers_of_every_type(scene):
    found = markers_by_type(scene)
    for kind in TYPES:
        assert len(found[kind]) >= 12, f"only {len(found[kind])} '{kind}' markers"
    names = [m.name for m in scene.timeline_markers]
    assert len(names) == len(set(names)), "marker names must be unique (Blender-style .001 suffixes)"


def test_nla_strips_cover_markers_and_scene_range(scene, fighter):
    adt = fighter.animation_data
    assert adt is not None and adt.action is None, "the takes play from NLA strips, no active action"
    strips = [s for track in adt.nla_tracks for s in track.strips]
    assert len(strips) >= 3
    actions = {s.action.name for s in strips if s.action is not None}
    assert len(actions) == len(strips), "one action per strip"
    assert abs((scene.frame_end - scene.frame_start + 1) / scene.render.fps - 70) < 15
    for s in strips:
        assert scene.frame_start <= s.frame_start and s.frame_end <= scene.frame_end
        lo, hi = s.action.frame_range
        assert math.isclose(s.frame_end - s.frame_start, hi - lo, abs_tol=1e-3), "strips play at scale 1"
    for kind, frames in markers_by_type(scene).items():
        for f in frames:
            assert any(s.frame_start <= f <= s.frame_end for s in strips), f"{kind} marker at {f} outside strips"


def test_body_mesh_follows_the_bones(scene, fighter):
    body = bpy.data.objects.get("Fighter_Body")
    assert body is not None and body.type == 'MESH'
    mods = [m for m in body.modifiers if m.type == 'ARMATURE']
    assert mods and mods[0].object == fighter
    assert {g.name for g in body.vertex_groups} >= {b.name for b in fighter.data.bones}
    punch = markers_by_type(scene)["punch"][0]
    pose = pose_at(scene, fighter, punch)
    ev = body.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    try:
        group = {g.name: g.index for g in body.vertex_groups}
        for name in HANDS + ("head", "foot.L"):
            gi = group[name]
            pts = [ev.matrix_world @ mesh.vertices[v.index].co for v in body.data.vertices
                   if any(e.group == gi and e.weight > 0.5 for e in v.groups)]
            assert pts, f"no vertices weighted to {name}"
            centre = sum(pts, pts[0] * 0) / len(pts)
            head, tail, _ = pose[name]
            mid = (head + tail) / 2
            assert (centre - mid).length < 0.08, f"{name} mesh is {(centre - mid).length:.2f} m off its bone"
        rest = [body.matrix_world @ v.co for v in body.data.vertices]
        moved = max((ev.matrix_world @ mesh.vertices[i].co - rest[i]).length for i in range(len(rest)))
        assert moved > 0.2, "the body does not deform with the pose"
    finally:
        ev.to_mesh_clear()


def _forward_reach(pose, hand):
    """How far the fist is in front of the chest, along the chest's facing
    (the fighter faces -Y at rest), in the floor plane."""
    from mathutils import Vector
    head, _, rot = pose["chest"]
    rest = bpy.data.objects["Fighter"].data.bones["chest"].matrix_local.to_3x3()
    forward = (rot @ rest.inverted()) @ Vector((0.0, -1.0, 0.0))
    forward.z = 0.0
    forward.normalize()
    return (pose[hand][1] - head).dot(forward)


def test_punch_reaches_farther_than_the_nearest_stance(scene, fighter):
    found = markers_by_type(scene)
    stances = found["stance"]
    for f in found["punch"]:
        near = min(stances, key=lambda s: abs(s - f))
        punch = pose_at(scene, fighter, f)
        hand = max(HANDS, key=lambda h: _forward_reach(punch, h))
        reach = _forward_reach(punch, hand)
        idle = _forward_reach(pose_at(scene, fighter, near), hand)
        assert reach > idle + 0.1, f"punch at {f}: {hand} reach {reach:.2f} m vs {idle:.2f} m at stance {near}"
        # a punch goes out at about shoulder height
        shoulder = punch["upper_arm" + hand[-2:]][0]
        assert abs(punch[hand][1].z - shoulder.z) < 0.2


def test_kick_lifts_a_foot_and_stance_stands_on_the_floor(scene, fighter):
    found = markers_by_type(scene)
    for f in found["kick"]:
        pose = pose_at(scene, fighter, f)
        assert max(pose[b][0].z for b in ("foot.L", "foot.R")) > 0.55, f"kick at {f} does not lift a foot"
    for f in found["stance"]:
        pose = pose_at(scene, fighter, f)
        for toe in ("toe.L", "toe.R"):
            assert abs(pose[toe][1].z) < 0.05, f"{toe} off the floor at stance {f}"
    for f in found["guard"]:
        pose = pose_at(scene, fighter, f)
        head = pose["head"][0]
        for hand in HANDS:
            assert (pose[hand][1] - head).length < 0.3, f"guard at {f}: {hand} not in front of the face"


def test_moves_flow_into_each_other_in_combos(scene):
    """Besides stance-bracketed moves the takes hold combos: a punch, a kick
    and a guard are each followed directly (no stance marker in between, same
    strip) by a move of another type.  Without them a requested punch -> kick
    has to pass an idle stance."""
    events = sorted((f, kind) for kind, frames in markers_by_type(scene).items() for f in frames)
    strips = [s for track in bpy.data.objects["Fighter"].animation_data.nla_tracks for s in track.strips]

    def strip_of(frame):
        return next(i for i, s in enumerate(strips) if s.frame_start <= frame < s.frame_end)

    follows = {}
    for (f0, a), (f1, b) in zip(events, events[1:]):
        if a != b and "stance" not in (a, b) and strip_of(f0) == strip_of(f1):
            follows.setdefault(a, set()).add(b)
    for kind in ("punch", "kick", "guard"):
        assert follows.get(kind), f"no '{kind}' marker is followed directly by another move (only stances)"
    # every ordered pair of different moves is played directly somewhere
    moves = ("forward", "backward", "punch", "kick", "guard")
    missing = [f"{a}->{b}" for a in moves for b in moves if a != b and b not in follows.get(a, ())]
    assert not missing, f"combos missing: {', '.join(missing)}"
