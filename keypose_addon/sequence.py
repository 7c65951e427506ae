"""The chosen key poses: start, via..., end (``scene.keypose.sequence``).

Key poses are referred to by timeline-marker name; item 0 is the start, the
last item the end.  These functions change only the scene's settings; the
operators that call them redraw the map.
"""


def settings(context_or_scene):
    """``scene.keypose`` of a context or a scene."""
    scene = getattr(context_or_scene, "scene", context_or_scene)
    return scene.keypose


def active_marker_name(scene):
    """Name of the key pose highlighted in the key-pose list ('' if none)."""
    markers = scene.timeline_markers
    i = scene.keypose.key_pose_index
    if 0 <= i < len(markers):
        return markers[i].name
    return ""


def sequence_names(scene):
    return [item.marker for item in scene.keypose.sequence]


def start_name(scene):
    seq = scene.keypose.sequence
    return seq[0].marker if len(seq) else ""


def end_name(scene):
    seq = scene.keypose.sequence
    return seq[len(seq) - 1].marker if len(seq) >= 2 else ""


def set_start(scene, name):
    seq = scene.keypose.sequence
    if len(seq) == 0:
        seq.add().marker = name
    else:
        seq[0].marker = name
    scene.keypose.sequence_index = 0


def set_end(scene, name):
    seq = scene.keypose.sequence
    if len(seq) < 2:
        if len(seq) == 0:
            # an end without a start: the start stays to be chosen, keep an
            # empty slot so "end" really is the last item
            seq.add().marker = ""
        seq.add().marker = name
    else:
        seq[len(seq) - 1].marker = name
    scene.keypose.sequence_index = len(seq) - 1


def append(scene, name):
    seq = scene.keypose.sequence
    seq.add().marker = name
    scene.keypose.sequence_index = len(seq) - 1


def apply_pick(scene, name, mode):
    """One pick (panel button, picker click or script) in mode START/END/APPEND."""
    if mode == 'START':
        set_start(scene, name)
    elif mode == 'END':
        set_end(scene, name)
    elif mode == 'APPEND':
        append(scene, name)
    else:
        raise ValueError(f"unknown pick mode {mode!r}")
