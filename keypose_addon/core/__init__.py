"""bpy-free core of KeyPose Motion Graph.

Everything here works on plain numpy arrays so it can be tested with plain
pytest and reused outside Blender.  Conventions (see docs/ARCHITECTURE.md):
quaternions are scipy order (x, y, z, w); positions are metres in armature
(or world) space with a configurable vertical axis, Blender's Z by default.
"""
