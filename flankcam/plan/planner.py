"""``plan``: scan → filtered cloud → ruled face → CL path → program → report, for one face.

The stages are called in order; what each branch does with a face is in
:mod:`flankcam.plan.flank` (flank milling, the ruled face) and :mod:`flankcam.plan.fallback`
(the 3-axis ball-end finish of a face that is not ruled).
"""

from __future__ import annotations

import time

import numpy as np

from flankcam.cad.read import is_cad_file
from flankcam.errors import NotRuledError, ToolpathError, UsageError
from flankcam.filter import screen_and_filter
from flankcam.io import read_cloud
from flankcam.model import Cloud, Recognition
from flankcam.plan.cad import ExactFaces, read_cad_part
from flankcam.plan.faces import not_ruled_evidence
from flankcam.plan.fallback import plan_3axis
from flankcam.plan.flank import plan_flank
from flankcam.plan.machine import turn_fixture
from flankcam.plan.options import PlanOptions
from flankcam.plan.part import MIN_AREA_SHARE, obstacle_cell, plan_part
from flankcam.plan.results import strip_timings
from flankcam.plausibility import check_spread
from flankcam.post import load_post
from flankcam.progress import stage
from flankcam.recognize.recognition import MIN_POINTS, recognize
from flankcam.segment import segment_cloud


def refuse_undetermined_side(patch, source):
    """A tool side the scan does not decide is refused, never guessed.

    Machining the wrong side of a wall cuts into the part; the planner must be told.
    """
    reason = patch.statistics.get("tool_side", {}).get("reason", "")
    raise UsageError(
        f"{source}: the tool side of this face is not determined"
        + (f" ({reason})" if reason else "")
        + "; give --viewpoint X,Y,Z (a point on the tool side, mm) or a scan with normals"
    )


def check_3axis_side(cloud, viewpoint, source):
    """The 3-axis fallback cuts from +Z: refuse a face whose tool side is not up.

    Scanner normals (pointing out of the material) must point up on the whole (median
    n_z > 0); a ``--viewpoint`` must lie above the face. Without either, the side is +Z, which
    is what a 3-axis ball-end finish means.
    """
    if cloud.normals is not None and len(cloud.normals):
        nz = float(np.median(cloud.normals[:, 2]))
        if not nz > 0:
            raise ToolpathError(
                f"{source}: the scan's normals point down (median n_z = {nz:+.2f}): the "
                "material is above this face, and the 3-axis fallback cuts from +Z")
    if viewpoint is not None:
        top = float(cloud.points[:, 2].max())
        if not float(viewpoint[2]) > top:
            raise UsageError(
                f"--viewpoint {','.join(f'{c:g}' for c in viewpoint)} is not above the face "
                f"(its top is z = {top:.3f} mm): the 3-axis fallback cuts from +Z")


#: A large cloud is first segmented on a random sample of this many points: a one-face
#: scan is told from a part in a second, and only a part is segmented at full resolution.
DETECT_POINTS = 60000


def looks_like_part(raw, viewpoint, seed):
    """Whether a sample of the cloud segments into a whole part (:func:`is_whole_part`)."""
    if len(raw) <= DETECT_POINTS:
        return True  # segmented in full straight away
    pick = np.sort(np.random.default_rng(seed).choice(len(raw), DETECT_POINTS, replace=False))
    normals = None if raw.normals is None else raw.normals[pick]
    return is_whole_part(segment_cloud(Cloud(raw.points[pick], normals, raw.source),
                                       viewpoint=viewpoint))


def is_whole_part(seg):
    """Two faces or more, each at least 1 % of the part's area (a stray patch of noise or a
    sliver of the next face does not make a one-face scan a part)."""
    areas = [seg.area(f) for f in range(seg.faces)]
    return sum(a >= MIN_AREA_SHARE * sum(areas) for a in areas) >= 2


def plan(cloud, options=None, *, progress=False, warn=None, **changes):
    """Plan one face end to end: scan → filtered cloud → ruled patch → CL path → program.

    ::

        result = plan("samples/twisted_wall.xyz", tool_radius=6.0)   # nothing written yet
        result = plan(cloud, PlanOptions(tool_radius=6.0, post="fanuc-30i-vector"))

    Parameters
    ----------
    cloud : str or Path or Cloud
        Scan file (any format :mod:`flankcam.io` reads) or a Cloud.
    options : PlanOptions, optional
        Every option (see :class:`~flankcam.plan.options.PlanOptions`); ``changes`` are
        options by name, applied on top of it (or on the defaults).
    progress : bool
        Progress bars on stderr.
    warn : callable, optional
        Hears the plausibility warnings (a cloud that looks like metres, a second face the
        filter dropped) as soon as they arise, so that they reach the user even when a later
        stage fails; they are also kept in the notes.

    Returns
    -------
    PlanResult
    """
    if options is None:
        options = PlanOptions(**changes)
    elif changes:
        options = options.replace(**changes)
    elif not isinstance(options, PlanOptions):
        raise TypeError(f"`options` must be PlanOptions, got {type(options).__name__}")
    opts = options
    timings = {}
    t_all = time.perf_counter()
    post_def = load_post(opts.post)  # a bad post name fails before the long stages

    t = time.perf_counter()
    exact = seg = None
    if isinstance(cloud, Cloud):
        raw, source = cloud, cloud.source or "<cloud>"
    elif is_cad_file(cloud):
        # a STEP/IGES part: its faces sampled exactly, planned as the faces of a part
        source = str(cloud)
        for flag, value in (("--fixture-turn", opts.fixture_turn), ("--sample", opts.sample)):
            if value is not None:
                raise UsageError(f"{flag} is for a scan, not a CAD part: the faces of "
                                 f"{source} are planned where the file puts them")
        with stage("read", progress):
            part, raw, seg, turned = read_cad_part(cloud, opts.faces,
                                                   obstacle_cell(opts.tool_radius),
                                                   opts.viewpoint)
        exact = ExactFaces(part, turned)
    else:
        source = str(cloud)
        with stage("read", progress):
            raw = read_cloud(cloud, sample=opts.sample, seed=opts.seed)
    timings["read_s"] = time.perf_counter() - t

    viewpoint = opts.viewpoint
    turn_info = None
    if opts.fixture_turn is not None:
        raw, viewpoint, turn_info = turn_fixture(raw, viewpoint, opts.fixture_turn)
    warnings = []

    def keep_warning(line):
        warnings.append(line)
        if warn is not None:
            warn(line)

    params = opts.to_dict()
    # the viewpoint in the frame planned (turned with the part)
    params["viewpoint"] = None if viewpoint is None else [float(c) for c in viewpoint]
    params["fixture_turn"] = turn_info
    turn_notes = []
    if turn_info is not None:
        turn_notes.append(
            f"planned for the part fixtured turned {turn_info['deg']:+g}° about the machine's "
            f"{turn_info['about']} axis through the scan point "
            f"{', '.join(f'{c:.3f}' for c in turn_info['through'])} (all outputs are in the "
            "turned frame)")

    # a whole part (--faces, or a cloud the segmentation finds two faces or more in, each at
    # least 1 % of its area): every face on its own, in one program
    t = time.perf_counter()
    if exact is None and (opts.faces is not None or len(raw) >= 2 * MIN_POINTS):
        check_spread(raw)  # coincident or collinear points are refused before anything else
        with stage("segment", progress):
            if opts.faces is not None or looks_like_part(raw, viewpoint, opts.seed):
                seg = segment_cloud(raw, viewpoint=viewpoint)
        if opts.faces is None and seg is not None and not is_whole_part(seg):
            seg = None
    timings["segment_s"] = time.perf_counter() - t
    if exact is not None:
        notes = exact.notes(seg, viewpoint)
    elif seg is not None:
        notes = [f"a whole part: {seg.faces} faces (flankcam segment, at the scan's spacing "
                 f"{seg.spacing:.3f} mm), each face filtered and recognised on its own; the "
                 "other faces are obstacles for the flute, the shank and the holder"]
        notes += turn_notes
    if seg is not None:

        def fallback_face(row):
            check_3axis_side(row.cloud, viewpoint, source)
            rec = Recognition(row.recognition.patches, row.recognition.method, source, {},
                              dict(row.recognition.meta, filter=row.filter))
            return plan_3axis(row.raw, row.cloud, rec, row.patch, opts, params=params,
                              notes=notes + warnings, post_def=post_def, timings=timings,
                              evidence=row.evidence, progress=progress, t_start=t_all)

        return plan_part(raw, seg, opts, source=source, viewpoint=viewpoint, post_def=post_def,
                         params=params, notes=notes, timings=timings, progress=progress,
                         warn=keep_warning, t_start=t_all,
                         on_not_ruled=fallback_face if opts.fallback == "3axis" else None,
                         exact=exact)

    t = time.perf_counter()
    fres = screen_and_filter(raw, use_filter=opts.use_filter, accuracy=opts.accuracy,
                             seed=opts.seed, progress=progress, warn=keep_warning)
    pts = raw if fres is None else fres.cloud
    timings["filter_s"] = time.perf_counter() - t

    t = time.perf_counter()
    with stage("recognize", progress):
        rec = recognize(pts, method=opts.method, viewpoint=viewpoint, require_tool_side=False,
                        seed=opts.seed)
    timings["recognize_s"] = time.perf_counter() - t
    notes = list(warnings) + turn_notes
    patch = rec.patches[0]
    # A face that is not ruled is refused as such (exit 5) whatever its side: the side of a
    # ruled fit to it may be undecidable, and no --viewpoint would make it millable. The
    # 3-axis fallback machines from +Z: its side is checked on the cloud (check_3axis_side),
    # not on the ruled fit of a face that is not ruled.
    if patch.statistics.get("tool_side", {}).get("source") == "undetermined" and patch.ruled:
        refuse_undetermined_side(patch, source)
    meta = dict(rec.meta)
    if fres is not None:
        meta["filter"] = strip_timings(fres.to_dict())
    rec = Recognition((patch,) + tuple(rec.patches[1:]), rec.method, source, {}, meta)

    if not patch.ruled:
        evidence = not_ruled_evidence(patch)
        if opts.fallback != "3axis":
            raise NotRuledError(
                f"{source}: the face is not a ruled surface ({evidence}), so it cannot be flank "
                "milled; use --fallback 3axis for a ball-end 3-axis finishing path")
        check_3axis_side(pts, viewpoint, source)
        return plan_3axis(raw, pts, rec, patch, opts, params=params, notes=notes,
                          post_def=post_def, timings=timings, evidence=evidence,
                          progress=progress, t_start=t_all)
    return plan_flank(raw, pts, rec, patch, opts, params=params, notes=notes,
                      post_def=post_def, timings=timings, progress=progress, t_start=t_all)
