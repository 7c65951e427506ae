"""Registers the add-on's classes in dependency order.

Kept apart from ``__init__`` so that importing the package (for example the
bpy-free core in plain pytest) never imports bpy."""
import bpy

_classes = ()


def _modules():
    return []


def register():
    for mod in _modules():
        mod.register()


def unregister():
    for mod in reversed(_modules()):
        mod.unregister()
