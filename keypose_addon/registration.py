"""Registers the add-on's modules in dependency order.

Kept apart from ``__init__`` so that importing the package (for example the
bpy-free core in plain pytest) never imports bpy."""
from . import ghosts, gui, operators, picker, properties, selection

# Order matters: properties first (operators and panels read them), then the
# operators the panels call, then the UI.
MODULES = (properties, operators, selection, gui, picker, ghosts)


def register():
    for mod in MODULES:
        mod.register()


def unregister():
    for mod in reversed(MODULES):
        mod.unregister()
