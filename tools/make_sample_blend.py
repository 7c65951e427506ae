"""Write sample_blends/fighter.blend from the procedural motion in sample_motion.py.

    blender -b --factory-startup --python tools/make_sample_blend.py -- \
        --output sample_blends/fighter.blend [--seed 4] [--key-step 2]

The committed file is made with Debian's Blender 3.4.1 (a file saved by a newer
Blender does not open in 3.4); the script also runs in bpy 4.2 .. 5.0.
Everything is generated here: armature "Fighter" (21 bones, T-pose, Z-up,
facing -Y), body mesh "Fighter_Body" (one ellipsoid per bone, vertex groups +
Armature modifier), one action per take laid out one after another as NLA
strips, and timeline markers (punch, punch.001, ...) at the key poses.
Rerunning with the same seed gives the same data.
"""
import argparse
import os
import sys

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import sample_motion  # noqa: E402  (bpy-free generator next to this file)
from tests.builders import make_armature  # noqa: E402

ARMATURE = "Fighter"
BODY = "Fighter_Body"
TRACK = "Takes"


def parse_args():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output", default=os.path.join(os.path.dirname(__file__), "..", "sample_blends",
                                                     "fighter.blend"))
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--key-step", type=int, default=3,
                    help="key every N frames where a bone moves slowly (Bezier in between)")
    ap.add_argument("--dense-above", type=float, default=2.0,
                    help="key every frame around where a bone turns faster than this (degrees/frame)")
    return ap.parse_args(argv)


# --------------------------------------------------------------- versions
def action_channels(action, id_name):
    """The one place that knows Blender's action API differences.

    Returns (new_fcurve(data_path, index, group) -> FCurve, slot or None).
    3.4 .. 4.3: ``action.fcurves`` + action groups.  4.4+: slotted (layered)
    actions: one slot for the armature object, one layer with one keyframe
    strip whose channelbag holds the F-curves (5.0 removed ``action.fcurves``)."""
    if not hasattr(action, "slots"):
        def new_fcurve(data_path, index, group):
            return action.fcurves.new(data_path, index=index, action_group=group)
        return new_fcurve, None
    slot = action.slots.new(id_type='OBJECT', name=id_name)
    layer = action.layers.new("Layer")
    strip = layer.strips.new(type='KEYFRAME')
    bag = strip.channelbag(slot, ensure=True)
    groups = {}

    def new_fcurve(data_path, index, group):
        fc = bag.fcurves.new(data_path, index=index)
        if group not in groups:
            groups[group] = bag.groups.new(group)
        fc.group = groups[group]
        return fc
    return new_fcurve, slot


# --------------------------------------------------------------- scene
def reset_scene():
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.name = "Fighter"
    scene.render.fps = sample_motion.FPS
    scene.render.fps_base = 1.0
    scene.unit_settings.system = 'METRIC'
    return scene


def build_armature(scene, sk):
    bones = [(name, sk.names[sk.parents[j]] if sk.parents[j] >= 0 else None, sk.heads[j], sk.tails[j],
              float(sk.rolls[j]), sk.connected[j]) for j, name in enumerate(sk.names)]
    obj = make_armature(ARMATURE, bones, scene=scene, select=True)
    data = obj.data
    # the generator computed the rest frames itself: they must be Blender's
    for j, name in enumerate(sk.names):
        m = np.array(data.bones[name].matrix_local)[:3, :3]
        if not np.allclose(m, sk.rest[j], atol=1e-5):
            raise RuntimeError(f"rest orientation of {name} differs from Blender's:\n{m}\n{sk.rest[j]}")
    for pb in obj.pose.bones:
        pb.rotation_mode = 'QUATERNION'
    data.display_type = 'OCTAHEDRAL'
    obj.show_in_front = True
    return obj


# body: one ellipsoid per bone; (radius along bone X, along bone Z, pad before
# head, pad after tail, centre offset in bone space, material)
_BODY = {
    "hips": (0.16, 0.12, 0.09, 0.02, (0.0, 0.0, 0.0), 0),
    "spine": (0.145, 0.105, 0.04, 0.04, (0.0, 0.0, 0.0), 0),
    "chest": (0.19, 0.125, 0.04, 0.04, (0.0, 0.0, 0.01), 0),
    "neck": (0.05, 0.05, 0.02, 0.02, (0.0, 0.0, 0.0), 1),
    "head": (0.09, 0.105, 0.0, 0.01, (0.0, 0.0, -0.01), 1),
    "shoulder": (0.06, 0.06, -0.04, 0.04, (0.0, 0.0, 0.0), 0),
    "upper_arm": (0.058, 0.058, 0.02, 0.02, (0.0, 0.0, 0.0), 0),
    "forearm": (0.047, 0.047, 0.02, 0.0, (0.0, 0.0, 0.0), 1),
    "hand": (0.05, 0.045, 0.0, 0.01, (0.0, 0.0, 0.0), 2),
    "thigh": (0.088, 0.088, 0.03, 0.02, (0.0, 0.0, 0.0), 0),
    "shin": (0.062, 0.062, 0.02, 0.03, (0.0, 0.0, 0.0), 0),
}
# feet read better as boxes lying on the floor: (centre, half sizes) at rest,
# armature axes (the foot bone itself points down to the ball of the foot)
_FEET = {
    "foot": ((0.0, -0.035, 0.045), (0.052, 0.105, 0.045), 3),
    "toe": ((0.0, -0.16, 0.024), (0.046, 0.055, 0.024), 3),
}
_MATERIALS = (("Fighter_Suit", (0.16, 0.24, 0.45, 1.0)), ("Fighter_Skin", (0.85, 0.62, 0.48, 1.0)),
              ("Fighter_Gloves", (0.75, 0.08, 0.06, 1.0)), ("Fighter_Shoes", (0.08, 0.08, 0.08, 1.0)))


def _ellipsoid(rings=8, segments=12):
    lat = np.linspace(0, np.pi, rings + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.sin(lat)[:, None] * np.cos(lon), -np.cos(lat)[:, None] * np.ones_like(lon),
                     np.sin(lat)[:, None] * np.sin(lon)], -1).reshape(-1, 3)
    verts = np.vstack([[0.0, -1.0, 0.0], ring, [0.0, 1.0, 0.0]])   # unit sphere along Y
    faces = []
    n_r = rings - 1
    idx = lambda r, s: 1 + r * segments + s % segments
    for s in range(segments):
        faces.append((0, idx(0, s + 1), idx(0, s)))
        for r in range(n_r - 1):
            faces.append((idx(r, s), idx(r, s + 1), idx(r + 1, s + 1), idx(r + 1, s)))
        faces.append((idx(n_r - 1, s), idx(n_r - 1, s + 1), len(verts) - 1))
    return verts, faces


def build_body(scene, arm, sk):
    unit, unit_faces = _ellipsoid()
    verts, faces, owner, mats = [], [], [], []
    for j, name in enumerate(sk.names):
        kind = name.split(".")[0]
        if kind in _FEET:
            centre, size, mat = _FEET[kind]
            world = unit * size + [sk.heads[j][0], 0.0, 0.0] + np.array(centre)
        else:
            rx, rz, pad0, pad1, off, mat = _BODY[kind]
            length = np.linalg.norm(sk.tails[j] - sk.heads[j])
            half = 0.5 * (length + pad0 + pad1)
            centre_y = 0.5 * (length + pad1 - pad0)
            local = unit * [rx, half, rz] + np.array(off) + [0.0, centre_y, 0.0]
            world = local @ sk.rest[j].T + sk.heads[j]
        base = sum(len(v) for v in verts)
        verts.append(world)
        faces.extend(tuple(base + i for i in f) for f in unit_faces)
        owner.append(np.full(len(world), j))
        mats.extend([mat] * len(unit_faces))
    verts = np.vstack(verts)
    owner = np.concatenate(owner)
    mesh = bpy.data.meshes.new(BODY)
    mesh.from_pydata(verts.tolist(), [], faces)
    mesh.update()
    for mname, color in _MATERIALS:
        mat = bpy.data.materials.get(mname) or bpy.data.materials.new(mname)
        mat.diffuse_color = color
        mesh.materials.append(mat)
    mesh.polygons.foreach_set("material_index", np.array(mats, dtype=np.int32))
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), dtype=bool))
    obj = bpy.data.objects.new(BODY, mesh)
    scene.collection.objects.link(obj)
    obj.parent = arm
    for j, name in enumerate(sk.names):
        group = obj.vertex_groups.new(name=name)
        group.add(np.flatnonzero(owner == j).tolist(), 1.0, 'REPLACE')
    mod = obj.modifiers.new("Armature", 'ARMATURE')
    mod.object = arm
    mod.use_vertex_groups = True
    return obj


def build_stage(scene):
    """Floor, sun and a camera looking at the start position (for quick renders)."""
    half = 4.0
    mesh = bpy.data.meshes.new("Floor")
    mesh.from_pydata([(-half, -half, 0), (half, -half, 0), (half, half, 0), (-half, half, 0)], [], [(0, 1, 2, 3)])
    floor = bpy.data.objects.new("Floor", mesh)
    floor.hide_select = True
    scene.collection.objects.link(floor)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    sun.rotation_euler = (0.7, 0.2, 0.6)
    scene.collection.objects.link(sun)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.location = (4.2, -5.2, 1.6)
    cam.rotation_euler = (np.radians(85), 0.0, np.radians(39))
    scene.collection.objects.link(cam)
    scene.camera = cam


# --------------------------------------------------------------- animation
def key_rows(q, loc, step, dense_above):
    """Rows to key for one bone: every ``step``-th row, plus every row around
    fast or sharply changing motion (a kick snaps the knee straight in a few
    frames, a foot leaves the floor abruptly: Bezier through sparse keys would
    round those off) and the last row."""
    n = len(q)
    q = np.concatenate([q, loc * 10.0], axis=-1)    # 1 cm of hip travel ~ 0.1 rad
    speed = np.degrees(2 * np.linalg.norm(np.diff(q, axis=0), axis=-1))              # (n-1,)
    accel = np.degrees(2 * np.linalg.norm(np.diff(q, 2, axis=0), axis=-1))           # (n-2,)
    fast = np.r_[np.flatnonzero(speed > dense_above), np.flatnonzero(accel > dense_above / 4) + 1]
    near = np.unique(np.clip(np.concatenate([fast - 1, fast, fast + 1]), 0, n - 1))
    return np.unique(np.r_[np.arange(0, n, step), near, n - 1])


def write_action(take, sk, arm, key_step, dense_above):
    action = bpy.data.actions.new(take.name)
    action.use_fake_user = True            # keep every take even if a strip is removed
    new_fcurve, slot = action_channels(action, arm.name)
    root = int(np.flatnonzero(sk.parents < 0)[0])
    quat = take.rotations[..., [3, 0, 1, 2]]          # scipy xyzw -> Blender wxyz
    n_keys = 0

    def put(data_path, index, group, rows, values):
        fc = new_fcurve(data_path, index, group)
        fc.keyframe_points.add(len(rows))
        co = np.column_stack([rows + 1.0, values[rows]])   # action frames 1..n
        fc.keyframe_points.foreach_set("co", co.ravel().astype(np.float32))
        fc.update()
        return len(rows)

    for j, name in enumerate(sk.names):
        base = f'pose.bones["{name}"]'
        rows = key_rows(take.rotations[:, j], take.translations[:, j], key_step, dense_above)
        if j == root:
            for i in range(3):
                n_keys += put(base + ".location", i, name, rows, take.translations[:, j, i])
        for i in range(4):
            n_keys += put(base + ".rotation_quaternion", i, name, rows, quat[:, j, i])
    return action, slot, n_keys


def layout_nla(scene, arm, actions):
    """One NLA track, strips back to back; returns [(strip start frame, take)]."""
    adt = arm.animation_data_create()
    adt.action = None
    track = adt.nla_tracks.new()
    track.name = TRACK
    start = 1
    placed = []
    for take, (action, slot, _) in actions:
        strip = track.strips.new(take.name, start, action)
        if slot is not None and getattr(strip, "action_slot", None) != slot:
            strip.action_slot = slot
        strip.extrapolation = 'HOLD_FORWARD' if placed else 'HOLD'
        strip.blend_type = 'REPLACE'
        placed.append((start, take))
        start += take.n_frames
    scene.frame_start = 1
    scene.frame_end = start - 1
    scene.frame_current = 1
    return placed


def add_markers(scene, placed):
    events = sorted((start + row, kind) for start, take in placed for row, kind in take.key_poses)
    seen = {}
    for frame, kind in events:
        k = seen.get(kind, 0)
        seen[kind] = k + 1
        scene.timeline_markers.new(kind if k == 0 else f"{kind}.{k:03d}", frame=int(frame))
    return seen


def main():
    args = parse_args()
    sk, takes = sample_motion.generate_takes(seed=args.seed)
    scene = reset_scene()
    arm = build_armature(scene, sk)
    build_body(scene, arm, sk)
    build_stage(scene)
    actions = [(take, write_action(take, sk, arm, args.key_step, args.dense_above)) for take in takes]
    n_keys = sum(a[1][2] for a in actions)
    placed = layout_nla(scene, arm, actions)
    counts = add_markers(scene, placed)
    bpy.context.view_layer.objects.active = arm
    out = os.path.abspath(args.output)
    committed = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "sample_blends", "fighter.blend"))
    if out == committed and bpy.app.version[:2] != (3, 4):
        print(f"WARNING: writing the committed sample with Blender {bpy.app.version_string}; "
              "Blender 3.4 (the GUI test) cannot open files from newer versions. "
              "Use Debian's /usr/bin/blender (3.4.1) for the committed file.")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    bpy.context.preferences.filepaths.save_version = 0      # no fighter.blend1 backup next to it
    bpy.ops.wm.save_as_mainfile(filepath=out, compress=True, check_existing=False)
    print(f"wrote {out}: {len(sk.names)} bones, {len(takes)} actions, frames "
          f"{scene.frame_start}-{scene.frame_end}, {n_keys} keys, markers {counts}, {os.path.getsize(out) / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
