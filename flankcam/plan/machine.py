"""The program on the machine: posting with its facts, and what the plan measures on the
controller's motion besides the deviation — the link moves against the part, the closest
approach to the primary rotary axis, and the fixture turn that keeps the axis away from it."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flankcam.errors import UsageError
from flankcam.model import Cloud, Cutter, ToolPath
from flankcam.plan.options import PostOptions
from flankcam.plan.verdict import r6
from flankcam.post import LIN_TOL, Kinematics, block_time, plan_program, post_program
from flankcam.post.kinematics import rotation
from flankcam.post.writer import WriteOptions, write_program
from flankcam.toolpath.deviation import swept_distance


def program_name(source):
    """The default program name of a scan: its file stem, letters, digits, '_' and '-' only,
    at most 24 characters."""
    stem = re.sub(r"[^A-Za-z0-9_-]", "_", Path(str(source)).stem)[:24]
    return stem or "FLANKCAM"


def bottom_centre(lo, hi):
    """Program zero of a box (lo, hi): the centre in X, Y, the bottom in Z (mm).

    Centred, the part stays inside the small sample machine's travel when the table turns.
    Rounded to 1 µm: the program header records it with 4 decimals, so a program read back
    (``verify``) lands in exactly the same frame.
    """
    return np.round(np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]]), 3)


def post_with_facts(toolpath, post_def, origin, options, default_name):
    """Program text and the post plan's facts (:func:`program_facts`), planning the moves
    once (post_program would plan them again; on a 3000-station 3-axis path that is seconds).

    ``options``: :class:`~flankcam.plan.options.PostOptions`; ``default_name`` the program
    name when it gives none.
    """
    text, facts, _plan = post_with_plan(toolpath, post_def, origin, options, default_name)
    return text, facts


def post_with_plan(toolpath, post_def, origin, options, default_name):
    """:func:`post_with_facts` and the post's plan of the moves (None for CL data), whose
    operations know the program line they begin at."""
    o = PostOptions.from_dict(options)
    name = o.program_name or default_name
    if post_def.dialect.kind == "apt":
        text = post_program(toolpath, post_def, origin=origin, program_name=name,
                            inches=o.inches, precision=o.precision,
                            line_numbers=o.line_numbers, comments=o.comments, modal=o.modal,
                            stamp=o.stamp)
        return text, apt_facts(toolpath), None
    pp = plan_program(toolpath, post_def, tcp=o.tcp,
                      lin_tol=LIN_TOL if o.lin_tol is None else o.lin_tol, origin=origin,
                      inches=o.inches)
    facts = program_facts(pp)
    text = write_program(pp, WriteOptions(o.precision, o.line_numbers, True, o.comments,
                                          o.modal, name, o.stamp))
    return text, facts, pp


def program_facts(plan):
    """Cutting time, rotary ranges, singularities and reconfigurations of a post plan."""
    post = plan.post
    names = list(post.chain)
    rates = np.array([post.rotaries[n].max_rate for n in names])
    feed_min = rapid_mm = feed_mm = 0.0
    angles = []
    prev = None
    for op in plan.operations:
        for k, m in enumerate(op.moves):
            angles.append(np.degrees(m.angles))
            if prev is not None:
                length = float(np.linalg.norm(m.tip - prev.tip))
                if m.rapid or k == 0:
                    rapid_mm += length
                else:
                    feed_min += block_time(prev, m, rates)[0]
                    feed_mm += length
            prev = m
    ang = np.array(angles)
    ranges = {n: {"min_deg": r6(ang[:, j].min()), "max_deg": r6(ang[:, j].max())}
              for j, n in enumerate(names)}
    r = plan.report
    return {
        "moves": int(len(plan.moves)),
        "operations": int(len(plan.operations)),
        "tcp": bool(plan.tcp),
        "rotary_ranges": ranges,
        "singular_stations": list(r.get("singular_stations", [])),
        "singular_max_axis_error_deg": r6(r.get("singular_max_axis_error_deg", 0.0)),
        "reconfigurations": list(r.get("reconfigurations", [])),
        "linearisation_points": int(r.get("linearisation_points", 0)),
        "rate_capped_blocks": int(r.get("rate_capped_blocks", 0)),
        "inverse_time_clamped_blocks": int(r.get("inverse_time_clamped_blocks", 0)),
        "feed_time_min": r6(feed_min),
        "feed_length_mm": r6(feed_mm),
        "rapid_length_mm": r6(rapid_mm),
        "cutting_time_note": "feed moves at the programmed feed, each block no shorter than its "
                             "rotary moves at the axes' max_rate; rapids not timed (their length "
                             "is given)",
    }


def apt_facts(toolpath):
    feed_min = rapid_mm = feed_mm = 0.0
    for i in range(1, len(toolpath)):
        length = float(np.linalg.norm(toolpath.tips[i] - toolpath.tips[i - 1]))
        if toolpath.kinds[i] == "rapid":
            rapid_mm += length
        else:
            feed_min += length / toolpath.feeds[i]
            feed_mm += length
    return {"moves": int(len(toolpath)), "operations": None, "tcp": None, "rotary_ranges": {},
            "singular_stations": [], "singular_max_axis_error_deg": 0.0,
            "reconfigurations": [], "linearisation_points": 0, "rate_capped_blocks": 0,
            "inverse_time_clamped_blocks": 0, "feed_time_min": r6(feed_min),
            "feed_length_mm": r6(feed_mm), "rapid_length_mm": r6(rapid_mm),
            "cutting_time_note": "CL data: feed moves at the programmed feed (no machine)"}


#: Closer than this to the primary rotary axis, the report says so in a note (degrees).
SINGULAR_NOTE_DEG = 5.0


def link_moves(motion, points, clearance, gouge_tol):
    """Closest approach of the link moves (every rapid, in the controller's motion) to the
    points of the part.

    Rapids along the tool axis (the last one down to the approach, the first one up from the
    retract) and the approach and retract feed moves themselves may come as close as the cut
    but must not enter the part (``gouge_tol``,
    mm: the overcut tolerance plus 3 fit RMS of the scan); every other link move must stay
    ``clearance`` mm away. Returns a JSON-ready dict with ``gouge`` (bool) and ``notes``.
    """

    blocks = np.asarray(motion.meta.get("blocks", np.arange(len(motion))))
    kinds = list(motion.kinds)
    axial = np.zeros(len(motion), bool)
    # the dense stations of one block are consecutive (blocks never decrease): its slice
    first = np.r_[0, np.flatnonzero(np.diff(blocks)) + 1]
    last = np.r_[first[1:] - 1, len(blocks) - 1]
    rapid_block = [kinds[j] == "rapid" for j in last]
    for k in range(1, len(first)):
        i0, j = first[k] - 1, last[k]
        d = motion.tips[j] - motion.tips[i0]
        a = motion.axes[i0]
        # the axis unchanged to the program's precision (4 decimals: ~1e-6)
        same_axis = float(np.max(np.abs(motion.axes[j] - a))) < 1e-5
        if not rapid_block[k]:
            # a feed move next to a rapid that keeps the axis: the approach into the cut or
            # the retract out of it (down the axis, or in along the tool-side normal)
            if same_axis and (rapid_block[k - 1] or (k + 1 < len(first) and rapid_block[k + 1])):
                axial[first[k]:j + 1] = True
            continue
        off_axis = float(np.linalg.norm(d - (d @ a) * a))
        if same_axis and off_axis < 2e-3:
            axial[first[k]:j + 1] = True
    relabel = tuple("approach" if axial[i] else k for i, k in enumerate(kinds))
    tp = ToolPath(motion.tips, motion.axes, relabel, motion.feeds, motion.cutter)
    points = np.asarray(points, dtype=np.float64)
    out = {"points": int(len(points)), "clearance_mm": float(clearance),
           "gouge_tol_mm": r6(gouge_tol), "closest_mm": None, "closest_block": None,
           "axial_closest_mm": None, "gouge": False, "notes": []}
    for key, kind in (("closest", "rapid"), ("axial_closest", "approach")):
        mask = np.array([k == kind for k in relabel])
        if not np.any(mask):
            continue
        d = swept_distance(points, tp, kinds=(kind,))
        out[f"{key}_mm"] = r6(float(d.min()))
        if key == "closest":
            # the dense station nearest the closest point names the program line
            p = points[int(np.argmin(d))]
            cand = np.flatnonzero(mask)
            near = cand[int(np.argmin(np.linalg.norm(motion.tips[cand] - p, axis=1)))]
            # the motion block (counted from the first full pose: the program's line numbers
            # move with its header comments, e.g. --stamp, and the report must not)
            out["closest_block"] = int(blocks[near])
    worst = min(v for v in (out["closest_mm"], out["axial_closest_mm"], np.inf)
                if v is not None)
    if worst < -gouge_tol:
        out["gouge"] = True
        out["notes"].append(f"GOUGE: a link move enters the part by {-worst:.4f} mm "
                            f"(closest approach of the rapids to the {len(points)} points of "
                            "the part)")
    elif out["closest_mm"] is not None and out["closest_mm"] < clearance - 1e-6:
        out["notes"].append(f"a link move comes {out['closest_mm']:.3f} mm from the part, "
                            f"closer than the clearance {clearance:g} mm (motion block "
                            f"{out['closest_block']})")
    return out


def singular_approach(parsed, motion, dev, post_def):
    """Closest approach of the tool axis to the primary rotary axis over the machine's
    motion, and the worst deviation of the surface near that pose (within the flute length
    plus the radius of its tip). None for CL data (no machine)."""
    kin = parsed.kinematics
    if kin is None:
        return None
    ang = kin.singular_angle(motion.axes)
    cut = np.array([k != "rapid" for k in motion.kinds])
    if not np.any(cut):
        return None
    i = int(np.flatnonzero(cut)[np.argmin(ang[cut])])
    radius = float(motion.cutter.flute_length + motion.cutter.radius)
    pts = dev.points.reshape(-1, 3)
    near = np.linalg.norm(pts - motion.tips[i], axis=1) <= radius
    d = dev.deviation.reshape(-1)[near]
    worst = float(d[np.argmin(d)]) if d.size else None
    return {"axis": post_def.chain[0], "closest_deg": r6(math.degrees(float(ang[i]))),
            "block": int(motion.meta["blocks"][i]), "radius_mm": radius,
            "deviation_mm": r6(worst)}


def turn_fixture(cloud, viewpoint, fixture_turn):
    """The cloud (and viewpoint) turned about the machine's X or Y axis through the bottom
    centre of the cloud's bounding box; returns (cloud, viewpoint, JSON-ready facts).

    ``fixture_turn``: ("X" or "Y", degrees), as :class:`~flankcam.plan.options.PlanOptions`
    checks it.
    """
    about, deg = fixture_turn
    vec = np.array([1.0, 0.0, 0.0]) if about == "X" else np.array([0.0, 1.0, 0.0])
    rot = rotation(vec, math.radians(float(deg)))
    lo, hi = cloud.points.min(axis=0), cloud.points.max(axis=0)
    through = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])
    pts = (cloud.points - through) @ rot.T + through
    normals = None if cloud.normals is None else cloud.normals @ rot.T
    if viewpoint is not None:
        viewpoint = (np.asarray(viewpoint, dtype=np.float64) - through) @ rot.T + through
    turned = Cloud(pts, normals, cloud.source)
    return turned, viewpoint, {"about": about, "deg": float(deg),
                               "through": [r6(c) for c in through]}


#: The suggested setup keeps the tool axis at least this far from the primary axis (deg).
POLE_MARGIN_DEG = 10.0


def pole_way_out(toolpath, post_def, margin_deg=POLE_MARGIN_DEG):
    """A part orientation on the table that keeps a path's cut axes away from the primary
    rotary axis: the smallest turn (5° steps up to 45°) of the part about the machine's X or
    Y axis after which every cut axis is at least ``margin_deg`` from the primary axis and
    reachable within the rotary limits. None when no such turn exists or the path is already
    clear. (A table-table machine's primary axis is fixed on the table; a head's moves with
    it, and this is only a suggestion either way.)
    """
    if post_def.dialect.kind == "apt":
        return None
    kin = Kinematics(post_def)
    cut = np.array([k == "cut" for k in toolpath.kinds])
    if not np.any(cut):
        return None
    axes = toolpath.axes[cut]
    margin = math.radians(margin_deg)
    if kin.singular_angle(axes).min() >= margin:
        return None
    limits = [post_def.rotaries[n] for n in post_def.chain]
    for deg in range(5, 50, 5):
        for about, vec in (("X", (1.0, 0.0, 0.0)), ("Y", (0.0, 1.0, 0.0))):
            for sign in (1, -1):
                rot = rotation(np.array(vec), math.radians(sign * deg))
                turned = axes @ rot.T
                closest = float(kin.singular_angle(turned).min())
                if closest < margin:
                    continue
                sol, ok = kin.inverse(turned)
                if not np.all(ok):
                    continue
                # the tilt (secondary) angle of either solution within its limits
                tilt = np.degrees(sol[:, :, 1])
                ax = limits[1]
                if not np.all(np.any((tilt >= ax.min) & (tilt <= ax.max), axis=1)):
                    continue
                return {"about": about, "deg": sign * deg,
                        "closest_deg": r6(math.degrees(closest)), "applied": False}
    return None



@dataclass(frozen=True)
class Obstacles:
    """The rest of a whole part while one face is cut: its points (thinned), their face ids,
    and the faces next to the one cut (which the tool may touch within the overcut
    tolerance, as a wall's cutter touches the floor under it)."""

    points: np.ndarray
    faces: np.ndarray
    neighbours: frozenset
    face: int
    total_faces: int


def tool_stack(cutter, shank_radius, holder_radius, holder_length):
    """The tool as cylinders along its axis from the tip: [(name, from, to, radius)], mm —
    the flute, the shank up to the holder, the holder up to the gauge line."""
    R, F, G = cutter.radius, cutter.flute_length, cutter.gauge_length
    start = G - holder_length
    if start < F - 1e-9:
        raise UsageError(f"--holder-length {holder_length:g} mm reaches down over the flute: "
                         f"the gauge length is {G:g} mm and the flute {F:g} mm; a holder at most "
                         f"{G - F:g} mm long, or a longer --tool-length")
    # a tapered flute measured as the cylinder of its largest radius (at its top): the
    # clearance it reports errs on the safe side
    flute_r = max(R, float(np.nanmax(cutter.radius_at(np.array([0.0, F])))))
    stack = [("flute", 0.0, F, flute_r)]
    if start > F + 1e-9:
        stack.append(("shank", F, start, shank_radius or R))
    stack.append(("holder", start, G, holder_radius or 2.0 * R))
    return stack


def penetration(points, tips, axes, radius, length, chunk=512):
    """Depth (mm, ≥ 0) of each point inside the union of the cylinders (tip, unit axis,
    ``radius``, ``length``): the largest over positions of the distance from the point to the
    nearest side, end face or top of that position's cylinder (0 outside every one); and the
    position where it is deepest."""
    out = np.zeros(len(points))
    where = np.zeros(len(points), dtype=np.int64)
    for s0 in range(0, len(points), chunk):
        p = points[s0:s0 + chunk]
        d = p[:, None, :] - tips[None]
        s = np.einsum("pkj,kj->pk", d, axes)
        rho = np.linalg.norm(d - s[..., None] * axes[None], axis=2)
        depth = np.minimum(np.minimum(radius - rho, s), length - s)
        where[s0:s0 + chunk] = depth.argmax(axis=1)
        out[s0:s0 + chunk] = np.maximum(depth.max(axis=1), 0.0)
    return out, where


#: The obstacle measure takes the points within this distance of the box the tool sweeps, mm.
REACH_MARGIN_MM = 5.0


def obstacle_clearance(motion, stack, obstacles, overcut_tol, noise=0.0):
    """How close each part of the tool comes to the rest of the part over the controller's
    motion, and where it enters it: a neighbouring face may be touched within
    ``overcut_tol``, any other not at all — both beyond ``noise`` (mm: the scan's points
    scatter about the surface; the plan gives three times the fit RMS). Returns a JSON-ready
    dict with ``collision`` and ``notes``."""
    pts, faces = obstacles.points, obstacles.faces
    # only the points within REACH_MARGIN_MM of the box the tool sweeps can come closer than
    # that to it: the others are left out of the measure (closest_mm is then at most that far)
    top = max(b for _n, _a, b, _r in stack)
    ends = np.vstack([motion.tips, motion.tips + top * motion.axes])
    reach = max(r for _n, _a, _b, r in stack) + REACH_MARGIN_MM
    near = np.all((pts >= ends.min(axis=0) - reach) & (pts <= ends.max(axis=0) + reach), axis=1)
    pts, faces = pts[near], faces[near]
    allowed = np.where(np.isin(faces, list(obstacles.neighbours)), -overcut_tol, 0.0) - noise
    out = {"faces": int(obstacles.total_faces), "face": int(obstacles.face),
           "neighbours": sorted(int(f) for f in obstacles.neighbours),
           "points": int(len(pts)), "points_of_the_rest": int(len(near)),
           "reach_margin_mm": REACH_MARGIN_MM, "noise_allowance_mm": r6(noise), "parts": [],
           "faces_hit": [], "collision": False, "notes": []}
    worst = None
    blocks = np.asarray(motion.meta.get("blocks", np.arange(len(motion))))
    for name, a, b, r in stack:
        part = ToolPath(motion.tips + a * motion.axes, motion.axes, motion.kinds,
                        motion.feeds, Cutter(r, b - a, b - a))
        d = swept_distance(pts, part) if len(pts) else np.zeros(0)
        # inside, swept_distance gives ρ − R, which overstates a point near an end face: the
        # depth is taken again as the distance to the nearest surface of the position
        inside = np.flatnonzero(d < 0)
        at = np.zeros(len(pts), dtype=np.int64)
        if len(inside):
            depth, at[inside] = penetration(pts[inside], part.tips, part.axes, r, b - a)
            d[inside] = -depth
        out["parts"].append({"part": name, "from_mm": r6(a), "to_mm": r6(b),
                             "radius_mm": r6(r),
                             "closest_mm": r6(float(d.min())) if len(d) else None,
                             "closest_face": int(faces[np.argmin(d)]) if len(d) else None})
        bad = d < allowed - 1e-9
        for f in np.unique(faces[bad]):
            m = bad & (faces == f)
            i = int(np.flatnonzero(m)[np.argmin(d[m])])
            hit = {"face": int(f), "part": name, "depth_mm": r6(-float(d[i])),
                   "point": [r6(c) for c in pts[i]], "block": int(blocks[at[i]]),
                   "position": int(at[i])}
            out["faces_hit"].append(hit)
            if worst is None or hit["depth_mm"] > worst["depth_mm"]:
                worst = hit
    out["faces_hit"].sort(key=lambda h: -h["depth_mm"])
    if worst is not None:
        out["collision"] = True
        for h in out["faces_hit"]:
            kind = "next to the face cut" if h["face"] in obstacles.neighbours else "of the part"
            out["notes"].append(
                f"COLLISION: the {h['part']} enters face {h['face']} ({kind}) by "
                f"{h['depth_mm']:.3f} mm at {', '.join(f'{c:.3f}' for c in h['point'])} "
                f"(motion block {h['block']})")
    return out
