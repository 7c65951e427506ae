"""KeyPose Motion Graph: new motion from key poses marked on existing actions."""

bl_info = {
    "name": "KeyPose Motion Graph",
    "author": "KeyPose Motion Graph developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar > KeyPose",
    "description": "Build a motion graph from actions and key-pose markers, pick poses on a 2D map, generate new actions",
    "category": "Animation",
}


def register():
    from . import registration    # here, not at the top: importing the package must not import bpy
    registration.register()


def unregister():
    from . import registration    # see register()
    registration.unregister()
