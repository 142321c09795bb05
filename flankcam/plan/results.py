"""What ``plan`` and ``verify`` return."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from flankcam.model import Cloud, Recognition, RuledPatch, ToolPath
from flankcam.toolpath import DeviationMap

if TYPE_CHECKING:
    import trimesh

    from flankcam.plan.machine import Obstacles


def strip_timings(obj):
    """A copy of a JSON-ready object without wall-clock timings (they differ run to run)."""
    if isinstance(obj, dict):
        return {k: strip_timings(v) for k, v in obj.items()
                if k not in ("timings_s", "time_s", "timings")}
    if isinstance(obj, list | tuple):
        return [strip_timings(v) for v in obj]
    return obj


@dataclass
class PartFace:
    """One face of a whole part in a plan: what it is, what the plan did with it, and why.

    ``status``: ``planned`` (an operation of the program), ``not planned`` (ruled, but the
    tool cannot cut it: ``reason`` says where it would hit the part, or what refused it),
    ``left`` (for another operation: not ruled, flat from above, too small), ``obstacle``
    (not asked for with ``--faces``).
    """

    face: int
    points: int
    area_mm2: float
    kind: str | None = None
    status: str = "obstacle"
    reason: str | None = None
    evidence: str | None = None
    strategy: str | None = None
    operation: int | None = None
    filter_radius_mm: float | None = None
    filter: dict | None = None
    #: how far the tool was lifted along its axis to clear each face below it, mm
    lifted_mm: dict | None = None
    #: the strip under the lifted end face, left for another operation: samples of the
    #: deviation map in it, the material left there, the largest lift
    left_strip: dict | None = None
    patch: RuledPatch | None = None
    cloud: Cloud | None = None
    raw: Cloud | None = None
    recognition: Recognition | None = None
    deviation: DeviationMap | None = None
    verdict: object = None
    obstacles: dict | None = None
    motion: ToolPath | None = None

    def set(self, kind, status, reason):
        self.kind, self.status, self.reason = kind, status, reason

    def to_dict(self):
        """The face's row of the report (JSON-ready)."""
        out = {"face": self.face, "kind": self.kind, "status": self.status,
               "reason": self.reason, "points": self.points, "area_mm2": self.area_mm2,
               "filter_radius_mm": self.filter_radius_mm,
               "fitted_points": None if self.cloud is None else int(len(self.cloud)),
               "strategy": self.strategy if self.status == "planned" else None,
               "operation": self.operation,
               "lifted_mm": None if self.lifted_mm is None else {
                   str(f): v for f, v in self.lifted_mm.items()},
               "left_strip": self.left_strip}
        if self.verdict is not None and self.status == "planned":
            s = self.verdict.summary
            out.update(max_overcut_mm=s["max_overcut_mm"], max_undercut_mm=s["max_undercut_mm"],
                       within_tolerance=s["within_tolerance"], verdict=self.verdict.text,
                       deviation=s)
        if self.obstacles is not None:
            parts = [q for q in self.obstacles["parts"] if q["closest_mm"] is not None]
            closest = min(parts, key=lambda q: q["closest_mm"]) if parts else None
            out["closest_obstacle"] = None if closest is None else {
                "part": closest["part"], "face": closest["closest_face"],
                "distance_mm": closest["closest_mm"]}
            out["obstacles"] = self.obstacles
        return out


@dataclass(frozen=True)
class PartView:
    """The whole part for the report's picture: points (thinned), their face ids, the faces
    planned."""

    points: np.ndarray
    faces: np.ndarray
    planned: tuple


@dataclass
class PlanResult:
    """Everything ``plan`` computed (nothing is written until :func:`write_plan`).

    Attributes
    ----------
    report : dict
        The JSON report (every number of the HTML), deterministic: no dates, no timings.
    program : str
        Program text for the post.
    toolpath : ToolPath
        The planned CL path (cloud coordinates).
    patch : RuledPatch or None
        Rebuilt surface, tool side resolved (None for a 3-axis fallback without a ruled fit).
    recognition : Recognition
    cloud : Cloud
        The filtered points (what was fitted).
    deviation : DeviationMap
        Envelope deviation of the program as written (re-read by the parser).
    exit_code : int
    outputs : dict
        {kind: path} of the files :func:`write_plan` wrote.
    timings : dict
        Seconds per stage (not in the report: the report is byte-identical run to run).
    mesh : trimesh.Trimesh or None
        The rebuilt mesh of a 3-axis fallback (None: the surface is the ruled patch's).
    obstacles : Obstacles or None
        The rest of a whole part (``--faces``), which the tool was measured against.
    faces : list of PartFace
        A whole part: every face, planned or not, and why (empty for a one-face cloud).
    part : PartView or None
        A whole part: its points by face, for the picture.
    """

    report: dict
    program: str
    toolpath: ToolPath
    patch: RuledPatch | None
    recognition: Recognition
    cloud: Cloud
    deviation: DeviationMap
    exit_code: int
    outputs: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    mesh: trimesh.Trimesh | None = None
    obstacles: Obstacles | None = None
    faces: list = field(default_factory=list)
    part: PartView | None = None


@dataclass
class VerifyResult:
    """What ``verify`` measured on a program.

    Attributes
    ----------
    report : dict
        JSON-ready: ``max_overcut_mm``, ``max_undercut_mm`` (positive, mm), worst point, …
    deviation : DeviationMap
    toolpath : ToolPath
        The program read back (cloud coordinates).
    exit_code : int
    """

    report: dict
    deviation: DeviationMap
    toolpath: ToolPath
    exit_code: int
