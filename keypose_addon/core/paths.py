"""What a key-pose path search returns: the pieces of source motion to
play (``Segment``), the whole answer (``PathResult``), and ``PathError``
for a query that cannot be answered."""
from __future__ import annotations

from dataclasses import dataclass, field


class PathError(ValueError):
    """A path query that cannot be answered; the message tells the user what to do."""


@dataclass(frozen=True)
class Segment:
    """One played piece of a path.

    ``kind == "clip"``: rows ``start .. end-1`` of clip ``clip``.
    ``kind == "transition"``: a blend of rows ``start .. end-1`` of ``clip``
    (outgoing) with rows ``to_start .. to_end-1`` of ``to_clip`` (incoming),
    ``align = (theta, x0, z0)`` maps the incoming clip onto the outgoing one.
    """

    kind: str
    clip: int
    start: int
    end: int
    edge: int = -1
    to_clip: int = -1
    to_start: int = -1
    to_end: int = -1
    align: tuple = (0.0, 0.0, 0.0)

    @property
    def is_transition(self) -> bool:
        return self.kind == "transition"

    @property
    def length(self) -> int:
        return self.end - self.start


@dataclass
class PathResult:
    start: int                      # key-pose index of A
    end: int                        # key-pose index of B
    edges: list                     # graph edges in play order (first/last played partially)
    segments: list                  # list[Segment] in play order
    frames: int                     # natural length: rows played, A and B included
    key_poses_passed: list          # [(key-pose index, type)] in play order, A and B included
    unspecified_types: list         # sorted types passed that are neither A's nor B's
    transitions: int
    target_frames: int | None = None   # frames=N request (the synthesis retimes to it)
    avoid_unspecified: bool = True
    unspecified_key_poses: int = 0  # number of passed key poses of unspecified type
    penalty: float = 0.0            # PENALTY used (0 without avoidance)
    cost: float = 0.0               # total weight of the chosen path
    info: dict = field(default_factory=dict)

    @property
    def output_frames(self) -> int:
        """Frames of this segment in the synthesized motion (after retiming)."""
        return int(self.target_frames) if self.target_frames else int(self.frames)
