"""Minimal, strict BVH reader (bpy-free) into the core's arrays.

Used by the core tests, the benchmarks and anywhere a BVH must be read
without Blender.  It follows Blender's importer conventions so that the two
agree: Y-up files are turned Z-up the way ``io_anim_bvh`` does it
(x, y, z) -> (x, -z, y), the unit scale is applied to every length, position
channels give the joint's full local position (``loc = channel - offset``),
rotation channels compose in file order (intrinsic).  End sites are not
joints.
"""
from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .database import Clip, KeyPose, MotionDatabase, Skeleton
from .euler import quat_multiply
from .resample import common_rate, nominal_fps, resample_clip, resample_row, same_rate

# Y-up file -> Blender Z-up, the default axis conversion of Blender's importer.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class BVHError(ValueError):
    """A BVH file that cannot be read; the message names the file and line."""


def _show(tok: str) -> str:
    """A token for an error message: garbled files can hold one huge token."""
    return repr(tok) if len(tok) <= 32 else repr(tok[:32]) + "..."


def _header_tokens(lines, first=0):
    """(line number, token) of the hierarchy and the MOTION header, and the
    index of the first line of motion data (after ``Frame Time:``);
    ``lines`` begin at line ``first + 1`` of the file."""
    toks = []
    for i, line in enumerate(lines, first):
        words = line.split()
        toks.extend((i + 1, tok) for tok in words)
        if len(words) >= 2 and words[0].lower() == "frame" and words[1].lower() == "time:":
            return toks, i + 1
    return toks, first + len(lines)


class _Tokens:
    """A cursor over (line, token) pairs; errors name the line."""

    def __init__(self, toks, pos=0):
        self.toks, self.pos = toks, pos

    def take(self, expected=None):
        if self.pos >= len(self.toks):
            raise BVHError("unexpected end of file" + (f" (expected {expected!r})" if expected else ""))
        line, tok = self.toks[self.pos]
        self.pos += 1
        if expected is not None and tok.upper() != expected.upper():
            raise BVHError(f"line {line}: expected {expected!r}, found {_show(tok)}")
        return line, tok

    def number(self):
        line, tok = self.take()
        try:
            value = float(tok)
        except ValueError:
            raise BVHError(f"line {line}: expected a number, found {_show(tok)}") from None
        if not np.isfinite(value):
            raise BVHError(f"line {line}: value {_show(tok)} is not finite")
        return value


_CHANNELS = {"xposition", "yposition", "zposition", "xrotation", "yrotation", "zrotation"}


def _parse_hierarchy(toks):
    """The HIERARCHY section: ``((names, parents, offsets, channels,
    end_sites), position of the next token)``; offsets in file units."""
    cur = _Tokens(toks)
    take, number = cur.take, cur.number
    names, parents, offsets, channels = [], [], [], []
    end_sites: dict = {}
    take("HIERARCHY")

    def joint(parent):
        # after ROOT/JOINT keyword
        _, jname = take()
        if jname in names:
            raise BVHError(f"joint name {jname!r} appears twice")
        index = len(names)
        names.append(jname)
        parents.append(parent)
        take("{")
        take("OFFSET")
        offsets.append([number(), number(), number()])
        take("CHANNELS")
        line, count = take()
        if not count.isdigit():
            raise BVHError(f"line {line}: channel count {count!r} is not a number")
        chans = [take()[1] for _ in range(int(count))]
        for c in chans:
            if c.lower() not in _CHANNELS:
                raise BVHError(f"line {line}: unknown channel {_show(c)}")
        channels.append(chans)
        while True:
            line, tok = take()
            key = tok.upper()
            if key == "JOINT":
                joint(index)
            elif key == "END":
                take("Site")
                take("{")
                take("OFFSET")
                end_sites.setdefault(index, []).append([number(), number(), number()])
                take("}")
            elif key == "}":
                return
            else:
                raise BVHError(f"line {line}: unexpected {_show(tok)} in joint {jname!r}")

    take("ROOT")
    joint(-1)
    if cur.pos < len(toks) and toks[cur.pos][1].upper() == "ROOT":
        raise BVHError(f"line {toks[cur.pos][0]}: several ROOT joints are not supported")
    return (names, parents, offsets, channels, end_sites), cur.pos


def _parse_motion_header(toks, pos):
    """``MOTION``, ``Frames: n``, ``Frame Time: t`` from ``toks[pos:]``."""
    cur = _Tokens(toks, pos)
    cur.take("MOTION")
    cur.take("Frames:")
    line, tok = cur.take()
    if not tok.isdigit() or int(tok) < 1:
        raise BVHError(f"line {line}: frame count {tok!r} must be a positive integer")
    cur.take("Frame")
    cur.take("Time:")
    frame_time = cur.number()
    if frame_time <= 0:
        raise BVHError("frame time must be positive")
    return int(tok), frame_time


def _motion_values(lines, first_line, count):
    """The first ``count`` numbers of the motion lines as float64.  The
    motion data is nearly all of a file's bytes: numpy's text parser reads it
    in one pass; only a file it stops early in is split into words, to say
    whether a value is bad or the data is short."""
    body = "\n".join(lines[first_line:])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")     # "could not be read to its end": checked below
        try:
            data = np.fromstring(body, dtype=np.float64, sep=" ")
        except ValueError:
            data = np.empty(0)
    if len(data) >= count:
        return data[:count], count
    words = body.split()
    bad = next((w for w in words[:count] if not _is_number(w)), None)
    if bad is not None:
        raise BVHError(f"motion data contains a value that is not a number ({_show(bad)})")
    return None, len(words)


def _intrinsic_euler_quats(axes: str, degrees):
    """Quaternions of intrinsic rotations about ``axes`` (e.g. 'ZXY') by
    ``degrees`` (..., len(axes)): R = R_axes[0] @ R_axes[1] @ ..., as scipy's
    ``Rotation.from_euler('ZXY', ...)``, for many joints in one pass."""
    half = np.radians(np.asarray(degrees, dtype=np.float64)) * 0.5
    quat = None
    for i, axis in enumerate(axes):
        q = np.zeros(half.shape[:-1] + (4,))
        q[..., "XYZ".index(axis)] = np.sin(half[..., i])
        q[..., 3] = np.cos(half[..., i])
        quat = q if quat is None else quat_multiply(quat, q)
    return quat


def _is_number(word):
    try:
        float(word)
    except ValueError:
        return False
    return True


@dataclass
class BVHFile:
    """Everything a BVH file says: the core's skeleton and clip plus what an
    armature needs (channel names per joint, end-site offsets, frame time)."""
    skeleton: Skeleton
    clip: Clip
    channels: list                                  # per joint, channel names in file order
    end_sites: dict = field(default_factory=dict)   # joint index -> end-site offsets (n, 3), scaled
    frame_time: float = 1.0 / 30.0
    scale: float = 1.0


def read_bvh(path, *, scale: float = 1.0, y_up: bool = True):
    """Read a BVH file.  Returns ``(skeleton, clip, channels)``: the skeleton
    (rest offsets in file units times ``scale``, with the axis conversion in
    ``skeleton.world_matrix``), one clip, and the per-joint channel names."""
    found = read_bvh_file(path, scale=scale, y_up=y_up)
    return found.skeleton, found.clip, found.channels


def read_bvh_file(path, *, scale: float = 1.0, y_up: bool = True) -> BVHFile:
    """Read a BVH file with its end sites and frame time (see read_bvh)."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            text = fh.read()
    except OSError as exc:
        raise BVHError(f"{path}: cannot read ({exc.strerror or exc})") from None
    name = os.path.splitext(os.path.basename(path))[0]
    try:
        return _parse(text, name, scale, y_up)
    except BVHError as exc:
        raise BVHError(f"{path}: {exc}") from None


_HIERARCHIES: dict = {}     # hierarchy lines -> what they parse to (bounded: a library has few skeletons)


def _motion_start(lines):
    """Index of the line that begins with ``MOTION`` (len(lines) if none)."""
    for i, line in enumerate(lines):
        if line.lstrip()[:6].upper() == "MOTION":
            return i
    return len(lines)


def _parse(text, name, scale, y_up):
    lines = text.splitlines()
    # a library's files share one hierarchy: parsed once, the files' own
    # lines compared as text (the tokenising was a fifth of a short take's read)
    i = _motion_start(lines)
    key = "\n".join(lines[:i])
    known = _HIERARCHIES.get(key)
    if known is not None:
        toks, motion_line = _header_tokens(lines[i:], first=i)
        pos = 0
    else:
        toks, motion_line = _header_tokens(lines)
        known, pos = _parse_hierarchy(toks)
        if pos < len(toks) and toks[pos][0] == i + 1:     # the hierarchy ends where MOTION begins
            if len(_HIERARCHIES) >= 16:
                _HIERARCHIES.clear()
            _HIERARCHIES[key] = known
    names, parents, offsets, channels, end_sites = known
    names, parents, channels = list(names), list(parents), [list(c) for c in channels]     # each file its own lists
    n_frames, frame_time = _parse_motion_header(toks, pos)
    n_channels = sum(len(c) for c in channels)
    data, have = _motion_values(lines, motion_line, n_frames * n_channels)
    if data is None:
        raise BVHError(f"motion data is truncated: header says {n_frames} frames, "
                       f"found {have // max(n_channels, 1)} complete frames")
    if not np.all(np.isfinite(data)):
        raise BVHError("motion data contains NaN or infinite values")
    data = data.reshape(n_frames, n_channels)

    n_joints = len(names)
    offsets = np.asarray(offsets) * scale
    rotations = np.tile([0.0, 0.0, 0.0, 1.0], (n_frames, n_joints, 1))
    translations = np.zeros((n_frames, n_joints, 3))
    column = 0
    by_order: dict = {}      # rotation axes -> (joints, their columns): one conversion per order
    for j, chans in enumerate(channels):
        rot_axes = ""
        rot_cols = []
        for c in chans:
            axis = "XYZ".index(c[0].upper())
            if c.lower().endswith("position"):
                translations[:, j, axis] = data[:, column] * scale - offsets[j, axis]
            else:
                rot_axes += c[0].upper()
                rot_cols.append(column)
            column += 1
        if rot_axes:
            if len(set(rot_axes)) != len(rot_axes):
                raise BVHError(f"joint {names[j]!r} repeats a rotation axis")
            joints, cols = by_order.setdefault(rot_axes, ([], []))
            joints.append(j)
            cols.append(rot_cols)
    for rot_axes, (joints, cols) in by_order.items():
        rotations[:, joints] = _intrinsic_euler_quats(rot_axes, data[:, np.asarray(cols)])

    world = np.eye(4)
    if y_up:
        world[:3, :3] = Y_UP_TO_Z_UP
    skeleton = Skeleton(names=names, parents=parents, offsets=offsets, world_matrix=world)
    clip = Clip(name=name, rotations=rotations, translations=translations, fps=1.0 / frame_time)
    ends = {j: np.asarray(v, dtype=np.float64) * scale for j, v in end_sites.items()}
    return BVHFile(skeleton, clip, channels, ends, frame_time, scale)


def read_frame_rate(path) -> float:
    """The frame rate of a BVH file from its header alone (the lines up to
    ``Frame Time:``), without reading the motion data."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            for line in fh:
                words = line.split()
                if len(words) >= 3 and words[0].lower() == "frame" and words[1].lower() == "time:":
                    try:
                        frame_time = float(words[2])
                    except ValueError:
                        break
                    if np.isfinite(frame_time) and frame_time > 0:
                        return 1.0 / frame_time
                    break
    except OSError as exc:
        raise BVHError(f"{path}: cannot read ({exc.strerror or exc})") from None
    raise BVHError(f"{path}: no valid 'Frame Time:' line (the frame rate of the file)")


def load_bvh_folder(paths, *, scale: float = 1.0, y_up: bool = True):
    """Read several BVH files of one skeleton.  Returns ``(skeleton, clips)``.
    Files whose hierarchy differs from the first one are refused with the
    names of the differing joints."""
    skeleton = None
    clips = []
    for path in paths:
        skel, clip, _ = read_bvh(path, scale=scale, y_up=y_up)
        if skeleton is None:
            skeleton = skel
        else:
            check_same_skeleton(skeleton, skel, os.fspath(path))
        clips.append(clip)
    if skeleton is None:
        raise BVHError("no BVH files given")
    return skeleton, clips


def check_same_skeleton(reference: Skeleton, other: Skeleton, where: str = "") -> None:
    """Raise BVHError naming the joints that differ between two hierarchies."""
    missing = [n for n in reference.names if n not in other.names]
    extra = [n for n in other.names if n not in reference.names]
    if missing or extra or list(reference.names) != list(other.names):
        parts = []
        if missing:
            parts.append("missing " + ", ".join(missing))
        if extra:
            parts.append("extra " + ", ".join(extra))
        if not parts:
            parts.append("same joints in a different order")
        raise BVHError(f"{where}: skeleton differs from the first file ({'; '.join(parts)})")
    moved = [n for n, p, q in zip(reference.names, reference.parents, other.parents) if p != q]
    if moved:
        raise BVHError(f"{where}: skeleton differs from the first file (different parent for {', '.join(moved)})")


def load_motion_set(folder, keyposes_json=None, *, scale: float = 0.01, y_up: bool = True, fps=None):
    """A folder of BVH files (sorted by name) plus an optional key-pose JSON
    ``{file name: [{"frame": 0-based BVH frame, "type": name}, ...]}`` as a
    MotionDatabase.  The default scale turns centimetres into metres.

    Every clip is brought to one frame rate (``resample.resample_clip``:
    slerp for rotations, linear for translations): ``fps``, or by default the
    most common rate of the files.  Key-pose frames are the files' own and
    move to the nearest resampled frame.  ``db.frame_rate`` is that rate and
    ``db.resampled`` lists what was resampled (``resample.Resampled``)."""
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise BVHError(f"{folder}: not a folder")
    files = sorted(f for f in os.listdir(folder) if f.lower().endswith(".bvh"))
    if not files:
        raise BVHError(f"{folder}: no .bvh files in this folder")
    skeleton, clips = load_bvh_folder([os.path.join(folder, f) for f in files], scale=scale, y_up=y_up)
    if fps is None:
        # the most common rate, exactly as its files give it (30.00003 for a
        # frame time of 0.0333333), so that resampled and other clips agree
        common = common_rate([c.fps for c in clips])
        rate = next(c.fps for c in clips if same_rate(c.fps, common))
    else:
        rate = float(fps)
    if not (np.isfinite(rate) and rate > 0):
        raise BVHError(f"the frame rate must be positive, not {fps!r}")
    source_rates = [c.fps for c in clips]
    resampled = []
    for i, clip in enumerate(clips):
        clips[i], done = resample_clip(clip, rate)
        if done is not None:
            resampled.append(done)
    key_poses = []
    if keyposes_json is not None:
        try:
            with open(keyposes_json, encoding="utf-8") as fh:
                table = json.load(fh)
        except (OSError, ValueError) as exc:
            raise BVHError(f"{keyposes_json}: cannot read key poses ({exc})") from None
        index = {f: i for i, f in enumerate(files)}
        for fname in sorted(table):
            if fname not in index:
                raise BVHError(f"{keyposes_json}: key poses for {fname!r}, which is not in {folder}")
            c = index[fname]
            counters: dict[str, int] = {}
            for entry in table[fname]:
                kind = str(entry["type"])
                n = counters.get(kind, 0)
                counters[kind] = n + 1
                row = int(entry["frame"])
                if not same_rate(source_rates[c], rate):
                    row = resample_row(row, source_rates[c], rate, clips[c].n_frames)
                key_poses.append(KeyPose(clip=c, row=row, type=kind, label=f"{kind}.{n:03d}" if n else kind))
    # labels unique over the whole set, the way Blender names markers
    seen: dict[str, int] = {}
    unique = []
    for kp in key_poses:
        n = seen.get(kp.type, 0)
        seen[kp.type] = n + 1
        unique.append(KeyPose(kp.clip, kp.row, kp.type, kp.type if n == 0 else f"{kp.type}.{n:03d}"))
    db = MotionDatabase(skeleton, clips, unique, up_axis="Z" if y_up else "Y")
    db.frame_rate = nominal_fps(rate)
    db.resampled = resampled
    return db
