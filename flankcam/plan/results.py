"""What ``plan`` and ``verify`` return."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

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
