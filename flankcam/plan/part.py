"""A whole part in one program: every ruled face the tool can reach, each its own operation,
linked through the safe height, with the rest of the part an obstacle for the flute, the
shank and the holder over the controller's motion.

For each face of the segmentation (:func:`flankcam.segment.segment_cloud`), in order:

1. **chosen** — the faces asked for (``--faces``), or every face of at least 1 % of the
   part's area; smaller ones are listed, not planned;
2. **recognised** on its own points, filtered by the §3 filter at the radius its own points
   call for (the knee of the face's own curve: a blade is not decimated at the radius of the
   whole part), and judged: a face that is not ruled, or a flat face the tool sees from
   above, is *left for another operation*; a face whose tool side is not determined, or which
   the tool cannot follow (larger than the face, the planner refuses it), is *not planned*;
3. **planned** with one cutter (the flute long enough for the longest rule of them all) and
   one safe height (above the whole part);
4. the faces are **ordered** nearest first (where the last one's path ends, and how far the
   tool axis turns), each face's path an operation of the one program;
5. the program is **measured** on the controller's motion: each operation's motion against
   every point that is not on its face (a neighbouring face may be touched within the overcut
   tolerance, the others not at all); a face whose operation enters another face is taken out
   of the program, reported with where and by how much, and the rest posted again; then
   every face's deviation against the whole motion (what the machine cuts on it), and every
   link move against the whole part.
"""

from __future__ import annotations

import math
import time
from bisect import bisect_right

import numpy as np
from scipy.spatial import cKDTree

from flankcam.errors import (
    InputError,
    NotRuledError,
    PostError,
    RecognitionError,
    ToolpathError,
    UsageError,
)
from flankcam.filter import screen_and_filter
from flankcam.model import Cloud, Rail, Recognition, RuledPatch, ToolPath
from flankcam.plan.faces import face_kind, not_ruled_evidence
from flankcam.plan.flank import (
    DEVIATION_SAMPLES,
    face_box,
    longest_rail,
    longest_rule,
    machining_section,
    program_cutter,
)
from flankcam.plan.machine import (
    Obstacles,
    bottom_centre,
    link_moves,
    obstacle_clearance,
    post_with_plan,
    program_name,
    tool_stack,
)
from flankcam.plan.results import PartFace, PartView, PlanResult, strip_timings
from flankcam.plan.verdict import (
    EXIT_OK,
    EXIT_OUT_OF_TOLERANCE,
    EXIT_PARTLY_PLANNED,
    judge,
    part_verdict,
    r6,
)
from flankcam.post import parse_program
from flankcam.progress import Progress, stage
from flankcam.recognize.analytic import recognize_analytic
from flankcam.recognize.output import patch_mesh
from flankcam.recognize.recognition import MIN_POINTS, recognize
from flankcam.report import build_report
from flankcam.segment import thin
from flankcam.toolpath import DeviationMap, envelope_deviation, plan_toolpath
from flankcam.toolpath.deviation import interpolate_motion
from flankcam.toolpath.path import relink_lateral

#: By default, faces smaller than this share of the part's area are listed, not planned.
MIN_AREA_SHARE = 0.01
#: A flat face whose tool-side normal is within this angle of +Z is left for face milling.
FLAT_FROM_ABOVE_DEG = 30.0
#: By default, a face whose rules lean more than this from the vertical is left (the tool
#: would lie nearly flat along it, under the rest of the part).
MAX_RULE_TILT_DEG = 60.0
#: Axis turn weighted like this many mm of travel per radian when the faces are ordered.
TURN_WEIGHT_MM = 50.0


def obstacle_cell(tool_radius):
    """The obstacles are thinned to one point per cube of this side (mm): R/4, at most 0.5."""
    return min(0.5, tool_radius / 4.0)


def choose(seg, faces, source):
    """The faces asked for, checked; None: all of them."""
    if faces is None:
        return None
    for f in faces:
        if f >= seg.faces:
            raise UsageError(f"{source}: no face {f}: the cloud has {seg.faces} faces "
                             f"(0–{seg.faces - 1}; `flankcam segment` lists them)")
    return set(faces)


def prepare_face(row, raw, mask, opts, viewpoint, warn, asked=False, exact=None):
    """Filter and recognise one face; sets ``row``'s kind and status. Returns (patch, points,
    filter result) or None when the face is not for flank milling. ``asked``: the face was
    asked for by id (a steep lean of its rules does not leave it out). ``exact``: the exact
    faces of a CAD part (:class:`flankcam.plan.cad.ExactFaces`): the points are exact, not
    filtered, and a face ruled along its parameter lines keeps its own rails."""
    normals = None if raw.normals is None else raw.normals[mask]
    cloud = Cloud(raw.points[mask], normals, raw.source)
    if len(cloud) < MIN_POINTS:
        row.set("not recognised", "left",
                f"{len(cloud)} points, fewer than the {MIN_POINTS} a fit needs")
        return None
    try:
        if exact is None:
            fres = screen_and_filter(cloud, use_filter=opts.use_filter, accuracy=opts.accuracy,
                                     seed=opts.seed,
                                     warn=lambda line: warn(f"face {row.face}: {line}"))
            pts = cloud if fres is None else fres.cloud
            if fres is not None:
                row.filter_radius_mm = r6(fres.radius)
            rec = None
            if opts.method == "auto" and viewpoint is None:
                # a cylinder or cone by a direct fit of it, as `flankcam segment` names the
                # face (flankcam.plan.faces): the full recognizer's developable test misses
                # a wide cone (the pocket's drafted end walls). Taken only when the face's
                # kind from it is that model: a narrow twisted strip passes for a cylinder
                # that a plane fits as well on the hundred points a coarse filter leaves;
                # it, and the rest, go to the full recognizer
                quick = recognize_analytic(pts, seed=opts.seed)
                if (quick.patch is not None and quick.kind in ("cylinder", "cone")
                        and face_kind(quick.patch, pts.points) == quick.kind):
                    rec = Recognition((quick.patch,), "analytic", raw.source,
                                      dict(quick.timings), {"tests": quick.tests})
            if rec is None:
                rec = recognize(pts, method=opts.method, viewpoint=viewpoint,
                                require_tool_side=False, seed=opts.seed)
            patch = rec.patches[0]
            kind = face_kind(patch, pts.points)
        else:  # exact samples of a CAD face
            fres = None
            patch, pts, rec, kind, why = exact.recognise(row.face, cloud, opts.method,
                                                         viewpoint, opts.seed)
            if patch is None:
                row.set(kind, "not planned", why)
                return None
    except (RecognitionError, InputError) as exc:
        row.set("not recognised", "left", str(exc))
        return None
    row.kind = kind
    row.patch, row.cloud, row.recognition, row.raw = patch, pts, rec, cloud
    row.filter = None if fres is None else strip_timings(fres.to_dict())
    if not patch.ruled:
        row.evidence = not_ruled_evidence(patch)
        row.set(row.kind, "left", f"not ruled ({row.evidence}): for a 3-axis ball-end finish, "
                f"`plan --faces {row.face} --fallback 3axis`")
        return None
    if patch.statistics.get("tool_side", {}).get("source") == "undetermined":
        row.set(row.kind, "not planned", "the tool side of this face is not determined: give "
                "--viewpoint X,Y,Z or a scan with normals")
        return None
    n = patch.normal(0.5, 0.5)
    if row.kind == "plane" and n[2] > math.cos(math.radians(FLAT_FROM_ABOVE_DEG)):
        row.set(row.kind, "left", f"a flat face the tool sees from above (normal n_z = "
                f"{n[2]:.2f}): a face-milling operation, not flank milling")
        return None
    if row.kind == "plane" and "cad_rails" not in patch.statistics:  # not the face's own rails
        patch = plane_up_the_fall_line(patch, pts.points)
        row.patch = patch
    across = float(np.linalg.norm(pts.points.max(axis=0) - pts.points.min(axis=0)))
    reach = longest_rule(patch)
    if reach > 1.5 * across:
        row.set(row.kind, "not planned", f"the rebuilt surface runs far beyond its points "
                f"(rules up to {reach:.1f} mm on a face {across:.1f} mm across): "
                "its fit is not trusted for a tool path")
        return None
    rail = longest_rail(patch)
    if not asked and rail < 2.0 * opts.tool_radius:
        row.set(row.kind, "left", f"its rails are {rail:.1f} mm long, shorter than the tool's "
                f"diameter ({2.0 * opts.tool_radius:g} mm): a pass along it would be all "
                f"over-travel into the faces beside it (plan it with --faces {row.face})")
        return None
    a, b = patch.rule(np.linspace(0.0, 1.0, 101))
    dz = np.abs(b[:, 2] - a[:, 2]) / np.linalg.norm(b - a, axis=1)
    tilt = math.degrees(math.acos(min(1.0, float(dz.min()))))
    if not asked and tilt > MAX_RULE_TILT_DEG:
        row.set(row.kind, "left", f"its rules lean up to {tilt:.0f}° from the vertical, more "
                f"than {MAX_RULE_TILT_DEG:g}°: the tool would lie nearly flat (plan it with "
                f"--faces {row.face})")
        return None
    row.set(row.kind, "planned", None)
    return patch, pts, fres


#: A station is lifted at most this share of the flute along its axis to clear the faces
#: below it; an obstacle higher up the flute is not cleared by lifting (it is reported).
LIFT_SHARE = 0.5
#: The clearance a lifted station keeps above the faces below it, mm.
LIFT_MARGIN_MM = 0.02
#: A point this close to the flute's radius is on it (a shared edge the flute runs along,
#: exact to rounding on a CAD part), not under the end face, mm.
EDGE_ROUNDING_MM = 1e-6


def surface_samples(patch, spacing, most=(2001, 401)):
    """Points of a rebuilt surface on a (u, v) grid about ``spacing`` mm apart (at most
    ``most`` = (rules, points a rule)), (m, 3)."""
    nu = int(np.clip(math.ceil(longest_rail(patch) / spacing) + 1, 2, most[0]))
    nv = int(np.clip(math.ceil(longest_rule(patch) / spacing) + 1, 2, most[1]))
    u, v = np.meshgrid(np.linspace(0.0, 1.0, nu), np.linspace(0.0, 1.0, nv), indexing="ij")
    return patch.point(u, v).reshape(-1, 3)


def on_face(u):
    """Whether a station's rail parameter is on the face (not its over-travel)."""
    return 0.0 <= u <= 1.0


def face_noise(patch):
    """The scan's noise the obstacle measures allow on a face's rest, mm: three fit RMS of its
    rebuilt surface (0 on a CAD face's exact points)."""
    return 3.0 * float(patch.statistics.get("fit", {}).get("rms") or 0.0)


def lift_clear(tp, tree, points, faces, face, safe_z, allowed):
    """The path with each pass raised along the tool axis where the flute's lower half would
    enter another face of the part (a floor under a tilted wall: the end face of the cutter
    dips R·sin(tilt) below its tip): per cut station on the face the lift that puts every
    point inside the flute by more than its ``allowed`` depth (mm, per point of ``points``:
    the overcut tolerance of a neighbouring face and the scan's noise, as the obstacle check
    allows them) ``LIFT_MARGIN_MM`` below the end face, the largest of the station and its
    two neighbours on either side, carried to the approach, retract and the axial rapids of
    its pass. The over-travel stations past the face's ends are not lifted: where they enter
    another face, :func:`trim_clear` drops them.
    Returns (ToolPath, {lifted face: max lift mm}, per-station lift mm) — the path unchanged
    when nothing is in the way. The strip of the face below a lifted end face is left
    (:func:`left_strip`)."""
    R, L = float(tp.cutter.radius), float(tp.cutter.flute_length)
    kinds = tp.kinds
    cut = np.flatnonzero(np.array([k == "cut" for k in kinds]))
    lift = np.zeros(len(tp))
    if not len(cut):
        return tp, {}, lift
    reach = math.hypot(R + LIFT_MARGIN_MM, LIFT_SHARE * L)
    by_face = {}
    for i in cut:
        if not on_face(tp.u[i]):  # over-travel
            continue
        tip, a = tp.tips[i], tp.axes[i]
        near = tree.query_ball_point(tip + 0.5 * LIFT_SHARE * L * a, reach)
        near = np.array([j for j in near if faces[j] != face], dtype=np.int64)
        if not len(near):
            continue
        d = points[near] - tip
        h = d @ a
        rho = np.linalg.norm(d - h[:, None] * a, axis=1)
        # within the radius only: a point beside the flute (on a shared edge the tool runs
        # along, to rounding, or the noise of a tangent neighbour) is not under its end
        # face, and lifting would not clear it
        depth = np.maximum(allowed[near], EDGE_ROUNDING_MM)
        inside = (rho < R - depth) & (h > -LIFT_MARGIN_MM) & (h < LIFT_SHARE * L)
        if np.any(inside):
            k = int(np.argmax(np.where(inside, h, -np.inf)))
            lift[i] = float(h[k]) + LIFT_MARGIN_MM
            f = int(faces[near[k]])
            by_face[f] = max(by_face.get(f, 0.0), lift[i])
    if not by_face:
        return tp, {}, lift
    # the largest over two stations either side: the tip moves linearly between them
    padded = np.r_[np.zeros(2), lift[cut], np.zeros(2)]
    lift[cut] = np.max(np.lib.stride_tricks.sliding_window_view(padded, 5), axis=1)
    # approach, retract and the axial rapids take the lift of the nearest cut station of
    # their pass; the rapids at the safe height stay there
    for i in np.flatnonzero(np.array([k != "cut" for k in kinds])):
        if tp.tips[i][2] >= safe_z - 1e-6:
            continue
        j = cut[np.argmin(np.abs(cut - i))]
        lift[i] = lift[j]
    tips = tp.tips + lift[:, None] * tp.axes
    meta = dict(tp.meta, lifted_mm={str(f): r6(v) for f, v in sorted(by_face.items())})
    return ToolPath(tips, tp.axes, kinds, tp.feeds, tp.cutter, tp.rpm, tp.u, tp.strategy,
                    meta), by_face, lift


#: A pass is trimmed at its ends only: its over-travel, and within this share of its stations
#: on the face at either end.
TRIM_SHARE = 0.25


def trim_clear(tp, tree, points, faces, face, safe_z, clearance, allowed, above=None):
    """The path with each pass shortened at its ends where the flute, beside the face, would
    enter another face by more than its ``allowed`` depth (mm, per point of ``points``), or
    where its over-travel past the face's end would touch another face at all (a wall's
    over-travel running on into the corner beyond its end): the stations from the pass's
    end to the last such one within ``TRIM_SHARE`` of the pass are dropped, and the pass
    relinked down and up its new end stations' axes as before. A point counts from
    ``above`` mm up the flute (per point; default its allowed depth: a point at the tip is
    under the end face, which :func:`lift_clear` clears). Returns (ToolPath, the index in
    ``tp`` of each station kept (of the station kept next to it for a new end station), −1
    for the new links); ``meta["trimmed_stations"]``
    counts the stations dropped."""
    R, L = float(tp.cutter.radius), float(tp.cutter.flute_length)
    kinds = list(tp.kinds)
    reach = math.hypot(R, 0.5 * L)

    def enters(tip, a, over_travel=False, in_hand=False):
        near = np.array([j for j in tree.query_ball_point(tip + 0.5 * L * a, reach)
                         if faces[j] != face], dtype=np.int64)
        if not len(near):
            return False
        d = points[near] - tip
        h = d @ a
        rho = np.linalg.norm(d - h[:, None] * a, axis=1)
        # an over-travel station past the face's end is there for a clean entry only: it
        # goes where it would touch another face at all (a wall's over-travel runs on along
        # the tangent, into the corner the wall meets); a new end station keeps a fifth of
        # the allowance in hand
        depth = np.maximum((0.0 if over_travel else 0.8 if in_hand else 1.0) * allowed[near],
                           EDGE_ROUNDING_MM)
        low = depth if above is None else above[near]
        return bool(np.any((h > low) & (h < L - depth) & (rho < R - depth)))

    tips, axes, out_kinds, feeds, us, origin = [], [], [], [], [], []
    dropped = 0
    i = 0
    n = len(tp)
    while i < n:
        if kinds[i] != "approach":
            tips.append(tp.tips[i])
            axes.append(tp.axes[i])
            out_kinds.append(kinds[i])
            feeds.append(tp.feeds[i])
            us.append(tp.u[i])
            origin.append(i)
            i += 1
            continue
        # a pass: approach i, cuts, retract r; the two rapids before it were already copied
        r = i + 1
        while r < n and kinds[r] == "cut":
            r += 1
        stations = np.arange(i, r)
        bad = np.array([enters(tp.tips[k], tp.axes[k], not on_face(tp.u[k]))
                        for k in stations])
        m = len(stations)
        # the share of the stations on the face, and all the over-travel past either end
        on = np.flatnonzero([on_face(x) for x in tp.u[stations]])
        first, last = (int(on[0]), int(on[-1])) if len(on) else (0, m - 1)
        edge = max(1, int(TRIM_SHARE * len(on)))
        head = np.flatnonzero(bad[:first + edge])
        tail = np.flatnonzero(bad[last + 1 - edge:])
        k0 = int(head[-1]) + 1 if len(head) else 0
        k1 = last + 1 - edge + int(tail[0]) if len(tail) else m
        keep = stations[k0:k1]
        if len(keep) < 3 or (k0 == 0 and k1 == m) or r >= n or kinds[r] != "retract":
            keep = stations
        dropped += m - len(keep)
        pt, pa, pu = tp.tips[keep], tp.axes[keep], tp.u[keep]
        origin_keep = list(keep)
        # a station dropped on the face: the pass ends as far toward it as the motion
        # between the two (tip linear, axis on the great circle) stays clear; the
        # controller's own motion is measured after the post
        if len(keep) < m and keep[0] > stations[0] and on_face(tp.u[keep[0] - 1]):
            end = ends_clear(enters, keep[0], keep[0] - 1, tp)
            if end is not None:
                pt, pa, pu = np.vstack([end[0], pt]), np.vstack([end[1], pa]), np.r_[end[2], pu]
                origin_keep.insert(0, keep[0])
        if len(keep) < m and keep[-1] < stations[-1] and on_face(tp.u[keep[-1] + 1]):
            end = ends_clear(enters, keep[-1], keep[-1] + 1, tp)
            if end is not None:
                pt, pa, pu = np.vstack([pt, end[0]]), np.vstack([pa, end[1]]), np.r_[pu, end[2]]
                origin_keep.append(keep[-1])
        keep = np.asarray(origin_keep)
        first_clear = pt[0] + clearance * pa[0]
        last_clear = pt[-1] + clearance * pa[-1]
        above_first = first_clear + (safe_z - first_clear[2]) / pa[0, 2] * pa[0]
        above_last = last_clear + (safe_z - last_clear[2]) / pa[-1, 2] * pa[-1]
        # replace the two rapids copied before the pass, then the pass and its way out
        del tips[-2:], axes[-2:], out_kinds[-2:], feeds[-2:], us[-2:], origin[-2:]
        plunge, feed = tp.feeds[i], tp.feeds[min(i + 1, r - 1)]
        tips += [above_first, first_clear, *pt, last_clear, above_last]
        axes += [pa[0], pa[0], *pa, pa[-1], pa[-1]]
        out_kinds += ["rapid", "rapid", "approach"] + ["cut"] * (len(keep) - 1) + [
            "retract", "rapid"]
        feeds += [0.0, 0.0, plunge] + [feed] * (len(keep) - 1) + [tp.feeds[r], 0.0]
        us += [np.nan, np.nan, *pu, np.nan, np.nan]
        origin += [-1, -1, *keep, -1, -1]
        i = r + 2  # past the retract and the rapid up
    if not dropped:
        return tp, np.arange(len(tp))
    return ToolPath(np.array(tips), np.array(axes), tuple(out_kinds), np.array(feeds),
                    tp.cutter, tp.rpm, np.array(us), tp.strategy,
                    dict(tp.meta, trimmed_stations=int(dropped))), np.array(origin)


def trim_obstacles(tree, points, faces, allowed, surfaces, tol):
    """What :func:`trim_clear` measures a face's path against: (tree, points, faces, allowed,
    above) — the rest of the part's points with their allowance, and the samples of the
    rebuilt ``surfaces`` ({face: samples}) allowed ``tol``, counting from ``tol`` below the
    tip (the rim of the end face overcuts the foot of the neighbour it runs along); the
    points alone (``above`` None) when there are no surfaces."""
    if not surfaces:
        return tree, points, faces, allowed, None
    pts = np.vstack([points, *surfaces.values()])
    extra = len(pts) - len(points)
    return (cKDTree(pts), pts,
            np.concatenate([faces] + [np.full(len(v), g) for g, v in surfaces.items()]),
            np.concatenate([allowed, np.full(extra, tol)]),
            np.concatenate([np.maximum(allowed, EDGE_ROUNDING_MM), np.full(extra, -tol)]))


def ends_clear(enters, good, bad, tp, steps=8):
    """The pose (tip, axis, u) of the motion from station ``good`` toward ``bad`` farthest
    from ``good`` at which ``enters`` (with a fifth of the allowance in hand) is still
    false, by bisection over :func:`flankcam.toolpath.deviation.interpolate_motion`; None
    when it is not past ``good`` by a hundredth of the way."""
    ends = [good, bad]

    def pose(t):
        tip, a = interpolate_motion(tp.tips[ends], tp.axes[ends], [t])
        return tip[0], a[0]

    lo, hi = 0.0, 1.0
    for _ in range(steps):
        t = 0.5 * (lo + hi)
        if enters(*pose(t), in_hand=True):
            hi = t
        else:
            lo = t
    if lo < 0.01:
        return None
    return (*pose(lo), (1.0 - lo) * tp.u[good] + lo * tp.u[bad])


def left_strip(dev, tp, lift):
    """The samples of a deviation map under the end face of a lifted station: for each
    sample rule u, the last pass's cut station nearest in u; a sample below its end face
    (axial coordinate < 0) where that station is lifted is in the strip left for another
    operation. Returns the (nu, nv) bool mask."""
    kinds = np.array([k == "cut" for k in tp.kinds])
    cut = np.flatnonzero(kinds & np.isfinite(tp.u))
    mask = np.zeros(dev.deviation.shape, bool)
    if not len(cut) or not np.any(lift[cut] > 0):
        return mask
    # the last pass: the last run of consecutive cut stations
    breaks = np.flatnonzero(np.diff(cut) > 1)
    last = cut[breaks[-1] + 1:] if len(breaks) else cut
    order = last[np.argsort(tp.u[last])]
    su = tp.u[order]
    for i, u in enumerate(dev.u):
        k = int(np.clip(np.searchsorted(su, u), 0, len(su) - 1))
        if k > 0 and abs(su[k - 1] - u) < abs(su[k] - u):
            k -= 1
        j = order[k]
        if lift[j] <= 0:
            continue
        s = (dev.points[i] - tp.tips[j]) @ tp.axes[j]
        mask[i] = s < 0.0
    return mask


def plane_up_the_fall_line(patch, points):
    """A plane face rebuilt with its rules up its fall line (the steepest direction in it):
    any line of a plane is a rule, and the recognizer's may run along a wall; flank milling
    wants the tool axis as upright as the plane allows. The rails are the lines fitted to the
    face's lower and upper boundary (its lowest and highest points across ten bins along the
    wall). Returns the patch, or ``patch`` itself when the plane is nearly horizontal."""
    n_tool = patch.normal(0.5, 0.5)
    c = points.mean(axis=0)
    n = np.linalg.svd(points - c, full_matrices=False)[2][-1]
    n = n if n @ n_tool > 0 else -n
    d = np.array([0.0, 0.0, 1.0]) - n[2] * n
    if np.linalg.norm(d) < 0.2:
        return patch
    d /= np.linalg.norm(d)
    e = np.cross(n, d)
    q = points - c
    pe, pd = q @ e, q @ d
    edges = np.linspace(pe.min(), pe.max(), 11)
    mids, low, high = [], [], []
    for k in range(10):
        m = (pe >= edges[k]) & (pe <= edges[k + 1])
        if m.sum() >= 3:
            mids.append(0.5 * (edges[k] + edges[k + 1]))
            low.append(np.percentile(pd[m], 1.0))
            high.append(np.percentile(pd[m], 99.0))
    if len(mids) < 2:
        return patch
    lo_fit = np.polyfit(mids, low, 1)
    hi_fit = np.polyfit(mids, high, 1)
    ends = np.array([pe.min(), pe.max()])

    def rail(fit):
        return Rail("bezier", c + ends[:, None] * e + np.polyval(fit, ends)[:, None] * d, 1)

    sign = 1.0 if np.cross(e, d) @ n > 0 else -1.0
    return RuledPatch((rail(lo_fit), rail(hi_fit)), sign, True, True,
                      dict(patch.statistics), patch.source)


def order_faces(paths):
    """Nearest first from the first face: [(face, ToolPath)] reordered."""
    left = list(paths)
    out = [left.pop(0)]
    while left:
        end_tip, end_axis = out[-1][1].tips[-1], out[-1][1].axes[-1]

        def cost(item, tip=end_tip, axis=end_axis):
            tp = item[1]
            turn = math.acos(min(1.0, max(-1.0, float(axis @ tp.axes[0]))))
            return float(np.linalg.norm(tp.tips[0] - tip)) + TURN_WEIGHT_MM * turn

        out.append(left.pop(min(range(len(left)), key=lambda k: cost(left[k]))))
    return out


def combine(paths):
    """One CL path of several faces' paths, each named as its own operation ("face N");
    returns (ToolPath, per-station face id)."""
    tips, axes, kinds, feeds, us, names, owner = [], [], [], [], [], [], []
    start = 0
    for face, tp in paths:
        tips.append(tp.tips)
        axes.append(tp.axes)
        kinds.extend(tp.kinds)
        feeds.append(tp.feeds)
        us.append(tp.u)
        names.append([start, f"face {face}"])
        owner.extend([face] * len(tp))
        start += len(tp)
    first = paths[0][1]
    strategies = sorted({tp.strategy for _f, tp in paths})
    combined = ToolPath(np.vstack(tips), np.vstack(axes), tuple(kinds), np.concatenate(feeds),
                        first.cutter, first.rpm, np.concatenate(us), ",".join(strategies),
                        {"operation_names": names})
    return combined, np.array(owner)


def motion_faces(parsed, motion, pp, owner):
    """The face each dense station of the controller's motion belongs to (by the program line
    it comes from: each face's operations begin at the line the writer recorded)."""
    if pp is not None:
        starts = []
        for op in pp.operations:
            station = next((m.station for m in op.moves if m.station >= 0), None)
            if station is not None and op.first_line is not None:
                starts.append((op.first_line, int(owner[station])))
    else:  # CL data: one station per GOTO, in order
        if len(parsed.toolpath) != len(owner):
            raise ToolpathError("the CL program's stations do not match the planned path")
        starts = [(int(ln), int(f)) for k, (ln, f) in enumerate(zip(parsed.lines, owner,
                                                                      strict=True))
                  if k == 0 or owner[k] != owner[k - 1]]
    lines = [s for s, _f in starts]
    where = np.asarray(motion.meta["lines"])
    return np.array([starts[max(0, bisect_right(lines, int(ln)) - 1)][1] for ln in where])


def sub_motion(motion, idx):
    """The dense stations ``idx`` (contiguous) of a motion, as a ToolPath with their blocks."""
    blocks = np.asarray(motion.meta.get("blocks", np.arange(len(motion))))[idx]
    kinds = tuple(motion.kinds[i] for i in idx)
    return ToolPath(motion.tips[idx], motion.axes[idx], kinds, motion.feeds[idx],
                    motion.cutter, meta={"blocks": blocks.tolist()})


def post_faces(paths, patches, post_def, origin, opts, name, rows, notes):
    """Post the faces' paths as one program; a face whose path the machine cannot follow
    (a joint past its travel) is relinked from its tool side, else taken out. Returns
    (paths, the combined CL path, text, facts, post plan, per-station owner)."""
    while paths:
        toolpath, owner = combine(paths)
        try:
            text, facts, pp = post_with_plan(toolpath, post_def, origin, opts.post_options, name)
            return paths, toolpath, text, facts, pp, owner
        except PostError as whole:
            culprits, relinked = [], False
            for k, (face, tp) in enumerate(paths):
                try:
                    post_with_plan(tp, post_def, origin, opts.post_options, name)
                except PostError as above:
                    lateral = relink_lateral(tp, patches[face], opts.clearance)
                    try:
                        post_with_plan(lateral, post_def, origin, opts.post_options, name)
                        paths[k] = (face, lateral)
                        relinked = True
                        notes.append(f"face {face}: links from the tool side at cutting depth: "
                                     f"from above, {above}")
                    except PostError as side:
                        culprits.append(face)
                        rows[face].set(rows[face].kind, "not planned",
                                       f"the machine cannot follow it: from above, {above}; "
                                       f"from the tool side, {side}")
            if not culprits and not relinked:
                # every face posts alone, but not together: an internal error to chase
                raise PostError(
                    f"the faces post one by one but not as one program: {whole}") from None
            paths = [(f, tp) for f, tp in paths if f not in culprits]
    return paths, None, None, None, None, None


def plan_part(raw, seg, opts, *, source, viewpoint, post_def, params, notes, timings, progress,
              warn, t_start, on_not_ruled=None, exact=None):
    """Plan the faces of a segmented whole part in one program (see the module docstring).
    Returns a PlanResult with ``faces`` (one PartFace per face of the part).

    ``on_not_ruled(row)``: what to do when the one face asked for is not ruled (the 3-axis
    fallback); without it, that face is refused with NotRuledError. ``exact``: the faces
    are a CAD part's (:class:`flankcam.plan.cad.ExactFaces`): ``raw`` holds their exact
    samples, and each face's deviation is measured on the exact face."""
    R, tol = opts.tool_radius, opts.overcut_tol
    wanted = choose(seg, None if opts.faces == "all" else opts.faces, source)
    params.setdefault("faces", "all")
    params.update(shank_radius_mm=opts.shank_radius, holder_radius_mm=opts.holder_radius,
                  holder_length_mm=opts.holder_length)
    labelled = seg.labels >= 0
    total_area = float(sum(seg.area(f) for f in range(seg.faces)))
    rows = {}
    prepared = {}
    t = time.perf_counter()
    bar = Progress("faces", seg.faces, enabled=progress)
    for f in range(seg.faces):
        mask = seg.labels == f
        row = PartFace(face=f, points=int(mask.sum()), area_mm2=r6(seg.area(f)))
        rows[f] = row
        if wanted is not None and f not in wanted:
            row.set(None, "obstacle", "not asked for (--faces)")
        elif wanted is None and seg.area(f) < MIN_AREA_SHARE * total_area:
            row.set(None, "left", f"{100 * seg.area(f) / total_area:.2f} % of the part's area, "
                    f"under {100 * MIN_AREA_SHARE:g} % (plan it with --faces {f})")
        else:
            got = prepare_face(row, raw, mask, opts, viewpoint, warn, asked=wanted is not None,
                               exact=exact)
            if got is not None:
                prepared[f] = got
        bar.update(f + 1)
    timings["recognize_s"] = time.perf_counter() - t
    asked = [f for f in sorted(rows) if rows[f].status != "obstacle"]
    if len(asked) == 1 and rows[asked[0]].kind == "not ruled":
        # one face asked for, not ruled: refused as such (exit 5), or its 3-axis finish
        row = rows[asked[0]]
        if on_not_ruled is None:
            raise NotRuledError(f"{source}: face {row.face} is not a ruled surface "
                                f"({row.evidence}"
                                "), so it cannot be flank milled; use --fallback 3axis for a "
                                "ball-end 3-axis finishing path")
        return on_not_ruled(row)
    if not prepared:
        raise ToolpathError(f"{source}: no face to flank-mill: " + "; ".join(
            f"face {f} {rows[f].reason}" for f in asked))

    # one cutter, one safe height for the whole program
    patches = {f: p for f, (p, _pts, _fres) in prepared.items()}
    cutter, longest = program_cutter(opts, list(patches.values()), notes,
                                     "of the faces planned")
    flute, flute_assumed = cutter.flute_length, opts.flute_length is None
    stack = tool_stack(cutter, opts.shank_radius, opts.holder_radius, opts.holder_length)
    part_pts = raw.points[labelled]
    keep = thin(part_pts, obstacle_cell(R))
    thin_pts, thin_faces = part_pts[keep], seg.labels[labelled][keep]
    lo, hi = part_pts.min(axis=0), part_pts.max(axis=0)
    origin = bottom_centre(lo, hi) if opts.origin is None else np.asarray(opts.origin)
    sin_tilt = 0.0
    for p in patches.values():
        ra, rb = p.rule(np.linspace(0.0, 1.0, 201))
        d = (rb - ra) / np.linalg.norm(rb - ra, axis=1, keepdims=True)
        sin_tilt = max(sin_tilt, float(np.sqrt(np.maximum(1.0 - d[:, 2] ** 2, 0.0)).max()))
    safe_z = float(hi[2]) + opts.clearance + R * min(1.0, 1.1 * sin_tilt) + 0.1

    neighbours = {f: set() for f in rows}
    tangent = {f: set() for f in rows}
    for a, b, _len, edge in seg.adjacency:
        neighbours[a].add(b)
        neighbours[b].add(a)
        if edge == "smooth":
            tangent[a].add(b)
            tangent[b].add(a)
    # the rebuilt surfaces of the faces planned, where their own points are (a rebuilt
    # patch may run past its face: a CAD face's untrimmed rectangle)
    rebuilt = {}
    for f, p in patches.items():
        grid = surface_samples(p, obstacle_cell(R))
        own = cKDTree(thin_pts[thin_faces == f])
        rebuilt[f] = grid[own.query(grid, distance_upper_bound=2.0 * obstacle_cell(R))[0]
                          < np.inf]
    t = time.perf_counter()
    tree = cKDTree(thin_pts)
    paths, reports, lifts = [], {}, {}
    bar = Progress("toolpaths", len(prepared), enabled=progress)
    for k, (f, (patch, pts, _fres)) in enumerate(sorted(prepared.items())):
        flo, fhi = face_box(patch)
        if R > float(np.max(fhi - flo)):
            rows[f].set(rows[f].kind, "not planned", f"--tool-radius {R:g} mm is larger than "
                        f"the face ({float(np.max(fhi - flo)):.1f} mm across at most)")
            continue
        common = dict(overcut_tol=tol, chord_tol=opts.chord_tol, stepdown=opts.stepdown,
                      stock=opts.stock, passes=opts.passes, feed=opts.feed, rpm=opts.rpm,
                      safe_z=safe_z, clearance=opts.clearance, points=pts.points,
                      confidence=opts.confidence, band_policy=opts.band, on_overcut="report",
                      samples=DEVIATION_SAMPLES)
        try:
            try:
                tp, rep = plan_toolpath(patch, cutter, opts.strategy, **common)
            except UsageError as exc:
                if "below the clearance points" not in str(exc):
                    raise
                # its passes end above the part's safe height (the path runs on past the
                # face's ends): its own rapids a flute higher, as a one-face plan has them
                common["safe_z"] = max(safe_z, float(fhi[2]) + opts.clearance + flute)
                tp, rep = plan_toolpath(patch, cutter, opts.strategy, **common)
        except UsageError as exc:  # what the path of this face cannot do
            rows[f].set(rows[f].kind, "not planned", str(exc))
            continue
        except ToolpathError as exc:
            if opts.strategy != "auto" or patch.developable:
                rows[f].set(rows[f].kind, "not planned", str(exc))
                continue
            # the optimiser gave up on this face: the double-point offset, said so
            try:
                tp, rep = plan_toolpath(patch, cutter, "dpo", **common)
            except (ToolpathError, UsageError) as again:
                rows[f].set(rows[f].kind, "not planned", f"{exc}; dpo: {again}")
                continue
            notes.append(f"face {f}: the optimized strategy failed ({exc}); planned with dpo "
                         "(double-point offset) instead")
        rows[f].strategy = rep["strategy"]
        # what the obstacle check allows each point of the rest (obstacle_clearance)
        allowed = np.where(np.isin(thin_faces, list(neighbours[f])), tol, 0.0) + face_noise(
            patches[f])
        tp, lifted, lift = lift_clear(tp, tree, thin_pts, thin_faces, f, common["safe_z"],
                                      allowed)
        # the ends are also trimmed where they would overcut the rebuilt surface of a
        # planned face it meets at a tangent edge (what that face's deviation is measured
        # on) beyond the tolerance: two faces rebuilt apart from their own noisy points
        # disagree by about the noise along a tangent edge, and the cut of one would
        # overcut the other there
        t_tree, t_pts, t_faces, t_allowed, t_above = trim_obstacles(
            tree, thin_pts, thin_faces, allowed,
            {g: rebuilt[g] for g in sorted(tangent[f]) if g in rebuilt}, tol)
        tp, origin_of = trim_clear(tp, t_tree, t_pts, t_faces, f, common["safe_z"],
                                   opts.clearance, t_allowed, t_above)
        lifts[f] = np.where(origin_of >= 0, lift[np.maximum(origin_of, 0)], 0.0)
        dropped = int(tp.meta.get("trimmed_stations", 0))
        if dropped:
            notes.append(f"face {f}: {dropped} station(s) at the ends of its passes dropped, "
                         "where the flute would run on into the next face")
        if lifted:
            rows[f].lifted_mm = {int(g): r6(v) for g, v in sorted(lifted.items())}
            notes.append(f"face {f}: the tool is lifted along its axis up to "
                         f"{max(lifted.values()):.3f} mm to clear face"
                         f"{'s' if len(lifted) > 1 else ''} "
                         f"{', '.join(map(str, sorted(lifted)))} below it: the strip of the "
                         "face under the lifted end face is left for another operation: the "
                         "material left there is reported, not judged")
        paths.append((f, tp))
        reports[f] = rep
        bar.update(k + 1)
    timings["toolpath_s"] = time.perf_counter() - t
    if not paths:
        raise ToolpathError(f"{source}: no face can be flank-milled: " + "; ".join(
            f"face {f} {rows[f].reason}" for f in asked if rows[f].reason))
    paths = order_faces(paths)

    # post, measure each operation against the rest of the part, take out what collides
    t = time.perf_counter()
    name = program_name(source)
    clear = {}
    while True:
        with stage("post", progress):
            paths, combined, text, facts, pp, owner = post_faces(
                paths, patches, post_def, origin, opts, name, rows, notes)
        if not paths:
            raise ToolpathError(f"{source}: no face can be flank-milled: " + "; ".join(
                f"face {f} {rows[f].reason}" for f in asked if rows[f].reason))
        parsed = parse_program(text, post_def, origin=origin, cutter=cutter,
                               source="<program>")
        motion = parsed.motion()
        where = motion_faces(parsed, motion, pp, owner)
        hit, moved = [], {}
        with stage("obstacles", progress):
            for f, _tp in paths:
                moved[f] = sub_motion(motion, np.flatnonzero(where == f))
                rest = thin_faces != f
                obs = Obstacles(thin_pts[rest], thin_faces[rest], frozenset(neighbours[f]), f,
                                seg.faces)
                clear[f] = obstacle_clearance(moved[f], stack, obs, tol, face_noise(patches[f]))
                if clear[f]["collision"]:
                    hit.append(f)
        if not hit:
            break
        for f in hit:
            worst = clear[f]["faces_hit"][0]
            rows[f].set(rows[f].kind, "not planned",
                        f"the {worst['part']} would enter face {worst['face']} by "
                        f"{worst['depth_mm']:.3f} mm at "
                        f"{', '.join(f'{c:.3f}' for c in worst['point'])}")
            rows[f].obstacles = {k: v for k, v in clear[f].items() if k != "notes"}
            rows[f].motion = moved[f]
        paths = [(f, tp) for f, tp in paths if f not in hit]
        if not paths:
            raise ToolpathError(f"{source}: no face can be flank-milled: " + "; ".join(
                f"face {f} {rows[f].reason}" for f in asked if rows[f].reason))
    timings["post_s"] = time.perf_counter() - t

    t = time.perf_counter()
    planned = [f for f, _tp in paths]
    fit_rms = max(float(patches[f].statistics.get("fit", {}).get("rms") or 0.0)
                  for f in planned)
    with stage("deviation", progress):
        for k, f in enumerate(planned):
            row = rows[f]
            row.operation = k + 1
            if exact is None:
                row.deviation = envelope_deviation(patches[f], motion, nu=DEVIATION_SAMPLES[0],
                                                   nv=DEVIATION_SAMPLES[1])
            else:  # at exact points of the CAD face
                row.deviation = exact.deviation(f, patches[f], motion)
            # the strip under a lifted end face is left for another operation: its material
            # is reported, not judged (an overcut there still is)
            strip = left_strip(row.deviation, dict(paths)[f], lifts[f])
            judged = row.deviation
            if strip.any():
                d = row.deviation.deviation
                row.left_strip = {"samples": int(strip.sum()),
                                  "max_undercut_mm": r6(float(max(0.0, d[strip].max()))),
                                  "height_mm": r6(float(max(lifts[f])))}
                judged = DeviationMap(judged.u, judged.v, np.where(strip, np.minimum(d, 0.0), d),
                                      judged.points, judged.method)
            row.verdict = judge(judged, tol, opts.undercut_tol)
            row.obstacles = {k2: v for k2, v in clear[f].items() if k2 != "notes"}
            row.motion = moved[f]
        links = link_moves(motion, thin_pts, opts.clearance, tol + 3.0 * fit_rms)
    timings["deviation_s"] = time.perf_counter() - t

    # the program's verdict: each side from its worst face; "partly planned" when a ruled
    # face, or a face asked for, is missing
    worst = max(planned, key=lambda f: (rows[f].deviation.max_overcut,
                                        rows[f].deviation.max_undercut))
    out_of_tol = [f for f in planned if not rows[f].verdict.within_tolerance]
    missing = [f for f in asked if rows[f].status == "not planned"
               or (wanted is not None and rows[f].status == "left")]
    if out_of_tol or links["gouge"]:
        exit_code = EXIT_OUT_OF_TOLERANCE
    elif missing:
        exit_code = EXIT_PARTLY_PLANNED
    else:
        exit_code = EXIT_OK
    verdict = part_verdict({f: rows[f].verdict for f in planned}, exit_code, missing)
    notes.extend(verdict.notes)
    notes.extend(links["notes"])
    small = []
    for f in asked:
        r = rows[f]
        if r.status == "left" and r.kind is None:
            small.append(f)
        elif r.status != "planned":
            notes.append(f"face {f} ({r.kind or 'not recognised'}) {r.status}: {r.reason}")
    if small:
        share = sum(rows[f].area_mm2 for f in small) / total_area
        notes.append(f"{len(small)} face(s) each under {100 * MIN_AREA_SHARE:g} % of the part's "
                     f"area ({100 * share:.1f} % together: edges, tips, slivers) left: "
                     f"{', '.join(map(str, small))} (plan one with --faces N)")
    patch = patches[worst]
    rec = Recognition(tuple(patches[f] for f in planned), opts.method, source, {},
                      {"faces": planned})
    machining = machining_section(
        f"flank (5-axis), {len(planned)} face(s) of the part in one program", reports[worst],
        facts, parsed, motion, post_def, links, face_detailed=int(worst), order=planned)
    if len(planned) == 1:
        machining["obstacles"] = rows[worst].obstacles
    tool = {"radius_mm": R, "diameter_mm": 2 * R, "flute_length_mm": flute,
            "flute_assumed": flute_assumed, "gauge_length_mm": float(cutter.gauge_length),
            "number": int(cutter.number), "longest_rule_mm": r6(longest)}
    fitted = sum(len(prepared[f][1]) for f in planned)
    report = build_report(
        source=source, raw_points=len(raw), fitted_points=fitted, rec=rec, patch=patch,
        params=params, tool=tool, post_def=post_def, origin=origin, verdict=verdict,
        machining=machining, deviation=rows[worst].deviation, notes=notes,
        faces=[rows[f].to_dict() for f in sorted(rows)])
    timings["total_s"] = time.perf_counter() - t_start
    view = PartView(thin_pts, thin_faces, tuple(planned))
    # the rebuilt surface of every face planned, in one mesh (the .surface.stl)
    import trimesh

    mesh = (None if len(planned) == 1 else
            trimesh.util.concatenate([patch_mesh(patches[f]) for f in planned]))
    result = PlanResult(report, text, combined, patch, rec, prepared[worst][1],
                        rows[worst].deviation, exit_code, timings=timings,
                        mesh=mesh, faces=[rows[f] for f in sorted(rows)], part=view)
    return result
