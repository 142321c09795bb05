"""A whole-part cloud split into faces: curvature, region growing, merging, absorption.

A face of a machined part is where the surface is smooth *and* its curvature changes
smoothly; its edges are sharp (the normal jumps) or tangent with a jump of curvature (a fillet
meeting a wall, a cone corner meeting a plane). Four steps, on the k nearest neighbours of
every point (``scipy.spatial.cKDTree``):

1. **Normals and curvatures.** The scan's normals when it has them (else PCA normals,
   oriented consistently over the neighbour graph and toward ``viewpoint`` or +Z). The two
   principal curvatures (k₁ ≥ k₂, signed along the normal) of a quadric
   h = a x² + b xy + c y² + d x + e y + f fitted in each point's tangent frame to the points
   within ``4 × spacing`` whose normals are within 35° of its own (so the other side of a
   thin blade, or the face across a sharp edge, does not enter the fit).
2. **Region growing.** From the points that fit their quadric best, a region takes a
   neighbour whose normal is within 20° of the point it comes from and whose curvatures are
   within ``0.03 + 0.25·|k|`` (1/mm) of the region's mean curvatures: a plane does not grow into
   a fillet, nor a cone corner into the plane beside it. A face whose curvature drifts (a
   twisted blade flank, a bump) may come out in several regions. Two faces of one curvature
   that a third one's edge joins (two r 3 fillets along the floor edge of the torus corner
   between them, where its second curvature vanishes) may come out in one: a region whose
   core (its points with no compatible neighbour on another region of ``min_face_points``
   or more) falls into two or more pieces that large is split, each point to the piece
   nearest it over the region.
3. **Merging.** Two large regions that touch are one face when each one's curvature,
   extrapolated to their shared boundary (a line in the distance to the other region, fitted
   between one and four neighbourhood radii from it, outside the band where the curvature
   estimate mixes both faces), agrees with the other's within ``0.02 + 0.15·|k|``: a curvature
   that drifts continues across the boundary, a tangent edge jumps. Where it drifts through
   the boundary (falling away from it on one side as it rises on the other: a bump's flank),
   the tolerance grows by what the slower side's fitted slope drifts over ``MERGE_DRIFT``
   curvature radii, the band between the two fits; a face of constant curvature beside a
   tangent edge has no slope to give.
   Two strips between sharp edges (a region of which ``STRIP_SHARE`` of the points lie
   next to a sharp edge: a blade's trailing edge or tip, five points across), too narrow for
   a curvature to extrapolate, are one face when one quadric height field fits the points of
   both within three curvature radii of their boundary within ``JOINT_FIT_RATIO`` of each
   side's own fit (not a band along a tangent edge: it fits both faces it lies between, and
   would chain them). Two pieces of one grown region (step 2) are one face only by the
   cubic test below (two faces of one curvature joined through a neck are not one surface
   across it). Two regions whose extrapolated curvatures disagree are still one face
   when, in patches along their smooth boundary, one cubic height field fits both sides
   within ``CUBIC_FIT_RATIO`` of each side's own (a curvature that changes too fast to
   extrapolate across a narrow region: a bump's flank near the base); a tangent edge of
   curvature jump Δk leaves the cubic a misfit of about 0.0093·Δk·L²/2 over a patch of
   half-width L, which is made the noise σ for Δk = ``CUBIC_JUMP``; a patch counts only
   where each side reaches a curvature radius beyond the other (a piece of the band along a
   tangent edge fits both faces beside it).
   A region merged with none, not a strip, touching two others only and with no point a
   curvature radius clear of them (a grown piece of the band along their smooth boundary, too
   narrow for a curvature to extrapolate: a bump's edge with the base) is not a face either;
   its points go to the absorption.
4. **Absorption.** Points in regions too small to be a face (under ``min_face_points``) or
   along a boundary (step 3) take,
   ring by ring from the faces, the label most of their normal-compatible neighbours carry;
   points that reach no face stay −1 (noise). The strips are joined again after it (the
   pieces too small to be regions have joined one of their neighbours by then).
5. **Boundary placement.** At a smooth boundary, where the noise does not decide the local
   curvature, each point next to another face goes to the face whose surface passes nearest
   it: a quadric height field in the point's tangent frame fitted to each neighbouring
   face's points beyond the band (within ``FIT_RADII`` curvature radii, normals within 35°),
   to their offsets and to their normals as slopes (∂h/∂x = −n·e₁ / n·n_p, weighted by
   (σ/σθ)², σθ = 2σ/ρ), scored by its offset at the point (/σ) and the angle between its
   normal and the point's, squared and added. The angle is scored against how well the
   face's own normals follow the fitted surface (their RMS slope residual: the scan's normal
   noise and the quadric's misfit, measured, kept within [``MIN_ANGLE``, 1] × 2σ/ρ; at
   2σ/ρ without the scan's normals, since PCA normals are smoothed across an edge): a
   tangent edge is placed by where the normals start to turn, which the scan's normals see
   long before the offsets leave the noise. A move needs ``REASSIGN_MARGIN`` over the face
   the point is on; ``REASSIGN_PASSES`` passes. A face that turns by more than ``MAX_BEND``
   over the fit's reach (an r 3 fillet) is not fitted (a quadric's bias there would pull
   its edges in): its band points go to a neighbour whose surface explains them
   (score under ``EXPLAINED``, χ² of two degrees of freedom at 99 %), and a neighbour's
   point that no fitted surface explains goes to it. A face a pass leaves under
   ``min_face_points`` (a region grown in the band along a smooth boundary, most of whose
   points went to the faces beside it) is not a face: what is left of it is absorbed as in
   step 4.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from numba import njit
from scipy.sparse.csgraph import minimum_spanning_tree
from scipy.spatial import cKDTree

from flankcam.errors import InputError
from flankcam.model import Cloud, Segmentation

#: Neighbours of each point in the region graph.
NEIGHBOURS = 12
#: The curvature neighbourhood radius, in point spacings.
CURVATURE_RADIUS = 4.0
#: Neighbours across more than this angle (degrees) do not join a region.
GROW_ANGLE_DEG = 20.0
#: Neighbours whose normals differ by more than this (degrees) stay out of a curvature fit.
FIT_ANGLE_DEG = 35.0
#: Curvature tolerances (1/mm): absolute, and relative to the curvature, of growth and merge.
GROW_TOL = (0.03, 0.25)
MERGE_TOL = (0.02, 0.15)
#: A curvature that drifts through a boundary is allowed, on top of ``MERGE_TOL``, what the
#: slower side's slope drifts over this many curvature radii (the band between the fits).
MERGE_DRIFT = 2.0


def point_spacing(points, tree=None):
    """The scan's spacing, mm: the side of the median area a point stands for
    (:func:`point_areas`); a grid of pitch s gives s, random samples of density 1/s² too."""
    tree = tree or cKDTree(points)
    return float(np.sqrt(np.median(point_areas(points, tree))))


def pca_normals(points, tree, k=16):
    """Unit normals by PCA of the k nearest neighbours, each of either sign: the region
    growth orients them face by face (:func:`segment_cloud`)."""
    _, idx = tree.query(points, k=k, workers=-1)
    q = points[idx] - points[idx].mean(axis=1, keepdims=True)
    _, vec = np.linalg.eigh(np.einsum("pki,pkj->pij", q, q))
    return np.ascontiguousarray(vec[:, :, 0])


def _orientation_flips(points, normals, label, viewpoint):
    """Which normals to turn so that each face (consistent within itself after the growth)
    faces ``viewpoint`` as a whole (default +Z: its normals' mean points up); a point of no
    face on its own."""
    view = None if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    toward = np.array([0.0, 0.0, 1.0]) if view is None else view - points
    score = normals @ toward if view is None else np.einsum("ij,ij->i", normals, toward)
    faces = label >= 0
    flip = score < 0
    if np.any(faces):
        total = np.bincount(label[faces], score[faces])
        flip[faces] = total[label[faces]] < 0
    return flip


#: The curvature fit's radius ρ keeps the noise of its curvature estimate, which goes as
#: σ·s/ρ³ (noise σ, spacing s), at what 4 spacings give a σ 0.02 mm scan at 0.5 mm (0.00125).
CURVATURE_NOISE = 0.02 * 0.5 / 2.0**3


def curvature_scale(points, normals, tree, spacing, sample=4000, seed=0, signed=True,
                    rank=None):
    """(ρ, σ, working spacing): the noise σ, mm (median RMS of quadric fits at 4 spacings on
    a sample of points), the curvature radius ρ = max(4 s, (σ s / CURVATURE_NOISE)^⅓) and the
    spacing the curvatures are computed at (ρ / 4). ``rank``: where the points of the
    caller's input order are in ``points`` (the sample is drawn in that order)."""
    rng = np.random.default_rng(seed)
    at = rng.choice(len(points), min(sample, len(points)), replace=False)
    at = at if rank is None else rank[at]
    _, _, rms = principal_curvatures(points, normals, tree, CURVATURE_RADIUS * spacing, at=at,
                                     signed=signed)
    rms = rms[np.isfinite(rms)]
    sigma = float(np.median(rms)) if len(rms) else 0.0
    radius = max(CURVATURE_RADIUS * spacing, (sigma * spacing / CURVATURE_NOISE) ** (1 / 3))
    return radius, sigma, radius / CURVATURE_RADIUS


def _cell_keys(points, cell):
    """One int64 per cube of side ``cell`` (None when the grid is too large to address)."""
    keys = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    dims = keys.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:
        return None
    return (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]


def thin(points, cell):
    """Indices of one point per cube of side ``cell`` (the first of each, in input order)."""
    flat = _cell_keys(points, cell)
    if flat is None:  # a grid too fine for one int64 key: the rows themselves
        keys = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
    else:  # one 1-D key: 3.5 s -> 0.2 s on 1M points against np.unique(axis=0)
        _, first = np.unique(flat, return_index=True)
    return np.sort(first)


def _spread_bits(v):
    """The low 21 bits of v (uint64) spread to every third bit (Morton order)."""
    v = v & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def spatial_order(points, bits=16):
    """A permutation that puts the points in Morton (Z-curve) order over their bounding box:
    neighbours in space are mostly neighbours in memory. Nearest-neighbour queries of a
    shuffled 1M-point scan run about 6× faster in this order (12.2 s -> 1.8 s for k = 13
    on this 2-core machine, measured), and so does every kernel over the neighbour graph."""
    lo = points.min(axis=0)
    extent = float(np.max(points.max(axis=0) - lo)) or 1.0
    q = ((points - lo) * ((2**bits - 1) / extent)).astype(np.uint64)
    key = (_spread_bits(q[:, 0]) << np.uint64(2)) | (_spread_bits(q[:, 1]) << np.uint64(1)) \
        | _spread_bits(q[:, 2])
    return np.argsort(key, kind="stable")


def _tangent_frames(normals):
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(normals, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(normals, e1)


def principal_curvatures(points, normals, tree, radius, max_neighbours=64, at=None,
                         signed=True):
    """(k₁, k₂, rms) per point (of ``at``, indices; default every point): the principal
    curvatures (1/mm, k₁ ≥ k₂, positive where the surface bends away from its normal) and the
    RMS residual (mm) of the local quadric fit (see the module docstring). ``signed``: the
    normals are oriented (the scan's), and a neighbour whose normal points the other way (the
    far side of a thin blade) stays out of the fit; without orientation, a neighbour off the
    tangent plane by more than half its distance stays out instead."""
    at = np.arange(len(points)) if at is None else np.asarray(at)
    all_points, all_normals = points, normals
    centres, normals = points[at], normals[at]
    dist, idx = tree.query(centres, k=max_neighbours, distance_upper_bound=radius, workers=-1)
    e1, e2 = _tangent_frames(normals)
    cos_fit = math.cos(math.radians(FIT_ANGLE_DEG))
    pieces = _on_threads(lambda a, b: _quadric_kernel(
        all_points, all_normals, centres[a:b], normals[a:b], e1[a:b], e2[a:b], idx[a:b],
        dist[a:b], cos_fit, signed), len(centres), min_rows=20_000)
    return tuple(np.concatenate(column) for column in zip(*pieces, strict=True))


def _on_threads(call, n, min_rows):
    """[call(a, b) for the consecutive pieces a:b of range(n)], the pieces on threads (one
    piece under ``min_rows``): ``call`` runs a compiled kernel that releases the GIL
    (``nogil=True``) on rows a:b. Python threads rather than a parallel (``prange``) kernel:
    numba's threading layer is never started (a process pool may fork after segmenting),
    and the kernels compile as fast as serial ones (prange: the reassignment's 4.4 s ->
    17 s, the quadric fits' 4.3 s -> 8.2 s, measured)."""
    threads = max(1, int(numba.config.NUMBA_NUM_THREADS))
    if threads == 1 or n < min_rows:
        return [call(0, n)]
    bounds = np.linspace(0, n, 4 * threads + 1).astype(np.int64)  # 4 a thread: load balance
    with ThreadPoolExecutor(threads) as pool:
        return list(pool.map(call, bounds[:-1], bounds[1:]))


@njit(cache=True)
def _solve_normal_equations(ata, atb, coef):
    """coef = ata⁻¹·atb for the 6 × 6 normal equations of a quadric fit whose upper triangle
    ``ata`` holds (symmetrised and regularised by 1e-12 here; ``ata``, ``atb`` are consumed):
    Gaussian elimination with partial pivoting."""
    for i in range(6):
        ata[i, i] += 1e-12
        for j in range(i):
            ata[i, j] = ata[j, i]
    for col in range(6):
        piv = col
        for r in range(col + 1, 6):
            if abs(ata[r, col]) > abs(ata[piv, col]):
                piv = r
        if piv != col:
            for j in range(6):
                ata[col, j], ata[piv, j] = ata[piv, j], ata[col, j]
            atb[col], atb[piv] = atb[piv], atb[col]
        for r in range(col + 1, 6):
            f = ata[r, col] / ata[col, col]
            for j in range(col, 6):
                ata[r, j] -= f * ata[col, j]
            atb[r] -= f * atb[col]
    for i in range(5, -1, -1):
        acc = atb[i]
        for j in range(i + 1, 6):
            acc -= ata[i, j] * coef[j]
        coef[i] = acc / ata[i, i]


@njit(cache=True, nogil=True)
def _quadric_kernel(all_points, all_normals, centres, normals, e1, e2, idx, dist, cos_fit,
                    signed):
    # compiled, one point at a time: 5.4 s -> 0.4 s on 129k points x 64 neighbours (the
    # numpy version built (chunk, 64, 6) design arrays and batched 6 x 6 solves)
    n, kmax = idx.shape
    k1, k2, rms = np.zeros(n), np.zeros(n), np.full(n, np.inf)
    ata = np.empty((6, 6))
    atb = np.empty(6)
    row = np.empty(6)
    coef = np.empty(6)
    xs, ys, hs = np.empty(kmax), np.empty(kmax), np.empty(kmax)
    for p in range(n):
        ata[:] = 0.0
        atb[:] = 0.0
        m = 0
        for jj in range(kmax):
            if not np.isfinite(dist[p, jj]):
                break
            q = idx[p, jj]
            dx = all_points[q, 0] - centres[p, 0]
            dy = all_points[q, 1] - centres[p, 1]
            dz = all_points[q, 2] - centres[p, 2]
            c = (all_normals[q, 0] * normals[p, 0] + all_normals[q, 1] * normals[p, 1]
                 + all_normals[q, 2] * normals[p, 2])
            h = dx * normals[p, 0] + dy * normals[p, 1] + dz * normals[p, 2]
            if signed:
                if not c > cos_fit:
                    continue
            elif not (abs(c) > cos_fit and abs(h) <= 0.5 * math.sqrt(dx * dx + dy * dy + dz * dz)):
                continue
            x = dx * e1[p, 0] + dy * e1[p, 1] + dz * e1[p, 2]
            y = dx * e2[p, 0] + dy * e2[p, 1] + dz * e2[p, 2]
            row[0], row[1], row[2], row[3], row[4], row[5] = x * x, x * y, y * y, x, y, 1.0
            for i in range(6):
                atb[i] += row[i] * h
                for j in range(i, 6):
                    ata[i, j] += row[i] * row[j]
            xs[m], ys[m], hs[m] = x, y, h
            m += 1
        _solve_normal_equations(ata, atb, coef)
        if m >= 10:
            rss = 0.0
            for i in range(m):
                x, y = xs[i], ys[i]
                r = hs[i] - (coef[0] * x * x + coef[1] * x * y + coef[2] * y * y
                             + coef[3] * x + coef[4] * y + coef[5])
                rss += r * r
            rms[p] = math.sqrt(rss / (m - 6))
        # eigenvalues of the Hessian [[2a, b], [b, 2c]] of h; h grows along the normal: a
        # surface curving toward the normal has h'' > 0, and the curvature is positive where
        # it bends away from the normal (a convex part seen from its outside), the usual sign
        # for outward normals
        mean = coef[0] + coef[2]
        half = math.sqrt((coef[0] - coef[2]) ** 2 + coef[1] * coef[1])
        k1[p], k2[p] = -(mean - half), -(mean + half)
    return k1, k2, rms


@njit(cache=True)
def _grow_kernel(curv, normals, order, idx, near, cos_grow, a_tol, r_tol, signed):
    # compiled: the Python loop took 35 s on a 512k-point impeller, this takes under 1 s.
    # A point reached across a normal of the opposite sign is turned to agree (its normal
    # flipped, its curvatures (k1, k2) -> (-k2, -k1)): each region comes out oriented.
    n, k = idx.shape
    label = np.full(n, -1, np.int64)
    stack = np.empty(n, np.int64)
    region = 0
    for seed in order:
        if label[seed] >= 0:
            continue
        label[seed] = region
        t0, t1 = curv[seed, 0], curv[seed, 1]
        count = 1
        stack[0] = seed
        top = 1
        while top > 0:
            top -= 1
            p = stack[top]
            m0, m1 = t0 / count, t1 / count
            tol0 = a_tol + r_tol * abs(m0)
            tol1 = a_tol + r_tol * abs(m1)
            for jj in range(k):
                q = idx[p, jj]
                if label[q] >= 0 or not near[p, jj]:
                    continue
                c = (normals[p, 0] * normals[q, 0] + normals[p, 1] * normals[q, 1]
                     + normals[p, 2] * normals[q, 2])
                if (c if signed else abs(c)) < cos_grow:
                    continue
                if c >= 0:
                    q0, q1 = curv[q, 0], curv[q, 1]
                else:
                    q0, q1 = -curv[q, 1], -curv[q, 0]
                if abs(q0 - m0) > tol0 or abs(q1 - m1) > tol1:
                    continue
                if c < 0:
                    normals[q, 0] = -normals[q, 0]
                    normals[q, 1] = -normals[q, 1]
                    normals[q, 2] = -normals[q, 2]
                    curv[q, 0], curv[q, 1] = q0, q1
                label[q] = region
                stack[top] = q
                top += 1
                t0 += q0
                t1 += q1
                count += 1
        region += 1
    return label


@njit(cache=True)
def _neck_kernel(label, idx, ok, min_points):
    # module docstring, step 2: a region's core (its points none of whose compatible
    # neighbours is on another region of `min_points` or more), the core's connected pieces,
    # and in a region of two or more pieces of at least `min_points` points each point to
    # the piece nearest it over the region's compatible pairs (rings from the pieces, all at
    # once; a point no ring reaches to none, -1)
    n, k = idx.shape
    regions = label.max() + 1
    big = np.zeros(max(regions, 1), np.int64)
    for p in range(n):
        if label[p] >= 0:
            big[label[p]] += 1
    core = np.zeros(n, np.bool_)
    for p in range(n):
        if label[p] < 0:
            continue
        core[p] = True
        for jj in range(k):
            v = label[idx[p, jj]]
            if ok[p, jj] and v >= 0 and v != label[p] and big[v] >= min_points:
                core[p] = False
                break
    piece = np.full(n, -1, np.int64)
    stack = np.empty(n, np.int64)
    sizes = np.zeros(n, np.int64)
    count = 0
    for s in range(n):
        if not core[s] or piece[s] >= 0:
            continue
        piece[s] = count
        stack[0] = s
        top = 1
        size = 0
        while top > 0:
            top -= 1
            p = stack[top]
            size += 1
            for jj in range(k):
                q = idx[p, jj]
                if ok[p, jj] and core[q] and piece[q] < 0:
                    piece[q] = count
                    stack[top] = q
                    top += 1
        sizes[count] = size
        count += 1
    anchors = np.zeros(max(regions, 1), np.int64)
    first = np.full(count, -1, np.int64)
    for p in range(n):
        c = piece[p]
        if c >= 0 and first[c] < 0:
            first[c] = p
    for c in range(count):
        if sizes[c] >= min_points:
            anchors[label[first[c]]] += 1
    out = label.copy()
    split = np.zeros(n, np.bool_)
    for p in range(n):
        split[p] = label[p] >= 0 and anchors[label[p]] >= 2
    if not split.any():
        return out
    owner = np.full(n, -1, np.int64)
    front = np.empty(n, np.int64)
    nf = 0
    for p in range(n):
        if split[p] and piece[p] >= 0 and sizes[piece[p]] >= min_points:
            owner[p] = piece[p]
            front[nf] = p
            nf += 1
    nxt = np.empty(n, np.int64)
    while nf > 0:
        nn = 0
        for i in range(nf):
            p = front[i]
            for jj in range(k):
                q = idx[p, jj]
                if ok[p, jj] and split[q] and label[q] == label[p] and owner[q] < 0:
                    owner[q] = owner[p]
                    nxt[nn] = q
                    nn += 1
        front[:nn] = nxt[:nn]
        nf = nn
    for p in range(n):
        if split[p]:
            out[p] = regions + owner[p] if owner[p] >= 0 else -1
    return out


def _split_necks(label, idx, angle_ok, min_points):
    """(labels, the grown region each label comes from): module docstring, step 2, a region
    whose core (the points with no compatible neighbour on another region) falls into two
    or more pieces of ``min_points`` or more split, each point to the nearest piece."""
    if not np.any(label >= 0):
        return label, np.zeros(0, np.int64)
    out = _neck_kernel(label, idx, angle_ok, min_points)
    # regions numbered 0.. again, each with the region it was grown in
    ids, first, inv = np.unique(out[out >= 0], return_index=True, return_inverse=True)
    res = np.full(len(out), -1, np.int64)
    res[out >= 0] = inv.ravel()
    return res, label[out >= 0][first]


def _grow(curv, normals, rms, idx, near, signed, rank=None):
    """Region labels; ``signed``: the normals are oriented (the scan's) and a neighbour must
    agree in sign; else ``curv`` and ``normals`` are oriented per region in place. Seeds in
    order of ``rms``, ties (points sharing a thinned point's fit) by ``rank``."""
    if rank is None:
        order = np.argsort(rms, kind="stable")
    else:  # np.lexsort((rank, rms)) in half the time: a stable sort of rms in rank order
        by_rank = np.empty(len(rank), np.int64)
        by_rank[rank] = np.arange(len(rank))
        order = by_rank[np.argsort(rms[by_rank], kind="stable")]
    order = order[np.isfinite(rms[order])]
    return _grow_kernel(curv, normals, order.astype(np.int64),
                        np.ascontiguousarray(idx, dtype=np.int64), np.ascontiguousarray(near),
                        math.cos(math.radians(GROW_ANGLE_DEG)), GROW_TOL[0], GROW_TOL[1],
                        signed)


def _distance_tree(points):
    """A tree for nearest-distance queries: the distances, unlike the order of tied
    neighbours, do not depend on how it is built, and unbalanced it builds in half the time
    (250k points of the 1M-point pocket: 0.16 s -> 0.08 s)."""
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


def _boundary_value(points, curv, inside, other, radius, other_tree=None):
    """(The curvature of region ``inside`` extrapolated to its boundary with ``other``
    (indices), its slope per mm away from it), or None when too few points lie one to four
    radii from it. ``other_tree``: a tree of ``points[other]`` (:func:`_distance_tree`)."""
    other_tree = _distance_tree(points[other]) if other_tree is None else other_tree
    d, _ = other_tree.query(points[inside], distance_upper_bound=4 * radius, workers=-1)
    m = np.isfinite(d) & (d > radius)
    if m.sum() < 10:
        return None
    design = np.stack([np.ones(m.sum()), d[m]], axis=1)
    coef, *_ = np.linalg.lstsq(design, curv[inside[m]], rcond=None)
    return coef[0], coef[1]


@njit(cache=True)
def _neighbour_masks(points, normals, idx, dist, max_dist):
    # one pass instead of (n, k, 3) offset arrays (300 MB and ~2 s at 1M points, measured)
    n, k = idx.shape
    near = np.zeros((n, k), np.bool_)
    for p in range(n):
        for jj in range(k):
            d = dist[p, jj]
            if d > max_dist:
                continue
            q = idx[p, jj]
            along = abs((points[q, 0] - points[p, 0]) * normals[p, 0]
                        + (points[q, 1] - points[p, 1]) * normals[p, 1]
                        + (points[q, 2] - points[p, 2]) * normals[p, 2])
            near[p, jj] = along <= 0.5 * d
    return near


@njit(cache=True)
def _angle_mask(normals, idx, near, cos_min, signed):
    n, k = idx.shape
    ok = np.zeros((n, k), np.bool_)
    for p in range(n):
        for jj in range(k):
            if not near[p, jj]:
                continue
            q = idx[p, jj]
            c = (normals[p, 0] * normals[q, 0] + normals[p, 1] * normals[q, 1]
                 + normals[p, 2] * normals[q, 2])
            ok[p, jj] = (c if signed else abs(c)) > cos_min
    return ok


@njit(cache=True)
def _boundary_edges(label, idx, mask):
    # the neighbour pairs (p, q) of two different faces: a few % of the 12 n pairs
    n, k = idx.shape
    count = 0
    for p in range(n):
        if label[p] < 0:
            continue
        for jj in range(k):
            q = idx[p, jj]
            if mask[p, jj] and label[q] >= 0 and label[q] != label[p]:
                count += 1
    src = np.empty(count, np.int64)
    dst = np.empty(count, np.int64)
    i = 0
    for p in range(n):
        if label[p] < 0:
            continue
        for jj in range(k):
            q = idx[p, jj]
            if mask[p, jj] and label[q] >= 0 and label[q] != label[p]:
                src[i] = p
                dst[i] = q
                i += 1
    return src, dst


@njit(cache=True)
def _dilate(mask, idx, ok, rings):
    # `mask` grown by `rings` rings over the neighbour pairs that are `ok`
    n, k = idx.shape
    for _ in range(rings):
        grown = mask.copy()
        for p in range(n):
            if mask[p]:
                continue
            for jj in range(k):
                if ok[p, jj] and mask[idx[p, jj]]:
                    grown[p] = True
                    break
        mask = grown
    return mask


def _members(label):
    """{region: its point indices} for every region, from one sort."""
    order = np.argsort(label, kind="stable")
    sorted_labels = label[order]
    starts = np.flatnonzero(np.r_[True, sorted_labels[1:] != sorted_labels[:-1]])
    ends = np.r_[starts[1:], len(order)]
    return {int(sorted_labels[s]): order[s:e] for s, e in zip(starts, ends, strict=True)
            if sorted_labels[s] >= 0}


def _quadric_rms(points, normal):
    """RMS residual (mm) of the height field h = quadric(x, y) over the plane ⊥ ``normal``."""
    e1, e2 = _tangent_frames(normal[None, :])
    q = points - points.mean(axis=0)
    x, y, h = q @ e1[0], q @ e2[0], q @ normal
    a = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1)
    coef, *_ = np.linalg.lstsq(a, h, rcond=None)
    r = h - a @ coef
    return float(np.sqrt(r @ r / max(len(h) - 6, 1)))


#: A region is a strip between sharp edges when this share of its points lies within a
#: curvature radius of one.
STRIP_SHARE = 0.5
#: A joint quadric within this factor of the worse side's own RMS is one surface.
JOINT_FIT_RATIO = 1.2


def _one_surface(points, normals, inside, other, radius, cap=1500, seed=0, trees=None):
    """Whether the points of two regions within 3 curvature radii of each other lie on one
    quadric (module docstring, step 3): its RMS within ``JOINT_FIT_RATIO`` of each side's.
    ``trees``: trees of ``points[inside]`` and ``points[other]`` (:func:`_distance_tree`)."""
    rng = np.random.default_rng(seed)
    sides = []
    trees = trees or (None, None)
    for mine, theirs, tree in ((inside, other, trees[1]), (other, inside, trees[0])):
        tree = _distance_tree(points[theirs]) if tree is None else tree
        d, _ = tree.query(points[mine], distance_upper_bound=3 * radius, workers=-1)
        near = mine[np.isfinite(d)]
        if len(near) < 12:
            return False
        sides.append(near if len(near) <= cap else rng.choice(near, cap, replace=False))
    both = np.concatenate(sides)
    normal = normals[both].mean(axis=0)
    normal /= max(np.linalg.norm(normal), 1e-12)
    rms_a, rms_b = (_quadric_rms(points[m], normal) for m in sides)
    return _quadric_rms(points[both], normal) <= JOINT_FIT_RATIO * max(rms_a, rms_b)


#: The smallest curvature jump (1/mm) at a tangent edge that the cubic test keeps apart (a
#: plane beside an r 10 cone corner), and the RMS misfit of a cubic to u₊² over u ∈ [−1, 1]:
#: across a tangent edge of jump Δk a cubic over a patch of half-width L misses by
#: CUBIC_MISFIT · Δk · L² / 2, which the patch's width makes the noise σ.
CUBIC_JUMP = 0.1
CUBIC_MISFIT = 0.0093
#: Patches of a smooth boundary tested with one cubic.
CUBIC_PATCHES = 8
#: One cubic within this factor of each side's own RMS is one surface (measured on the test
#: parts: 0.99–1.02 across a bump's flank, 1.19–1.48 across the pocket's tangent cone corners,
#: 2.1–3.1 across its r 3 fillets and the bump's edge with the base).
CUBIC_FIT_RATIO = 1.1


def _cubic_rms(points, normal):
    """RMS residual (mm) of the cubic height field h = cubic(x, y) over the plane ⊥ ``normal``."""
    e1, e2 = _tangent_frames(normal[None, :])
    q = points - points.mean(axis=0)
    x, y, h = q @ e1[0], q @ e2[0], q @ normal
    scale = max(float(np.max(np.abs(x))), float(np.max(np.abs(y))), 1e-12)
    x, y = x / scale, y / scale  # unit coordinates: well-conditioned normal equations
    a = np.stack([x**3, x * x * y, x * y * y, y**3, x * x, x * y, y * y, x, y,
                  np.ones_like(x)], axis=1)
    # the 10 x 10 normal equations: lstsq's SVD of the (n, 10) design took 20 ms a patch
    ata = a.T @ a
    coef = np.linalg.solve(ata + 1e-12 * np.trace(ata) * np.eye(10), a.T @ h)
    r = h - a @ coef
    return float(np.sqrt(r @ r / max(len(h) - 10, 1)))


def _one_cubic(points, normals, tree, label, a, b, mids, radius, sigma, cap=1500, seed=0):
    """Whether regions ``a`` and ``b`` are one surface across their smooth boundary (its
    neighbour pairs' midpoints ``mids``): in patches of half-width L = √(2σ / (CUBIC_MISFIT ·
    CUBIC_JUMP)) (σ the noise, mm; 6.6 mm at σ 0.02) at points along it, one cubic height
    field fits both sides within ``CUBIC_FIT_RATIO`` of each side's own (median over the
    patches). A curvature that drifts fast (a bump's flank) continues across; a tangent edge,
    whose curvature jumps, leaves the cubic a misfit of about σ at that width. (Half-widths
    of three curvature radii, which shrink with the spacing, joined the pocket's corners and
    walls at 0.25 mm: measured.)"""
    rng = np.random.default_rng(seed)
    reach = math.sqrt(2.0 * max(sigma, 1e-4) / (CUBIC_MISFIT * CUBIC_JUMP))
    centres = mids[thin(mids, reach)]
    if len(centres) > CUBIC_PATCHES:
        centres = centres[rng.choice(len(centres), CUBIC_PATCHES, replace=False)]
    ratios = []
    for near in tree.query_ball_point(centres, reach, workers=-1):
        near = np.asarray(near, dtype=np.int64)
        sides = [near[label[near] == a], near[label[near] == b]]
        if min(len(m) for m in sides) < 40:
            continue
        # each side reaching a curvature radius beyond the other: not a piece of the band
        # along a tangent edge, which fits both faces beside it and would chain them
        # (farther than the radius is all the test reads: the search bounded just beyond it,
        # the distances within it as they were, the others inf)
        bound = radius * (1.0 + 1e-9)
        d_ab, _ = _distance_tree(points[sides[1]]).query(points[sides[0]], workers=-1,
                                                         distance_upper_bound=bound)
        d_ba, _ = _distance_tree(points[sides[0]]).query(points[sides[1]], workers=-1,
                                                         distance_upper_bound=bound)
        if min(np.sum(d_ab > radius), np.sum(d_ba > radius)) < 20:
            continue
        sides = [m if len(m) <= cap else rng.choice(m, cap, replace=False) for m in sides]
        both = np.concatenate(sides)
        normal = normals[both].mean(axis=0)
        normal /= max(np.linalg.norm(normal), 1e-12)
        own = max(_cubic_rms(points[m], normal) for m in sides)
        ratios.append(_cubic_rms(points[both], normal) / max(own, 1e-12))
    return len(ratios) >= 2 and float(np.median(ratios)) <= CUBIC_FIT_RATIO


def _merge(points, normals, label, curv, idx, near, angle_ok, min_points, radius, spacing,
           strips_only=False, tree=None, sigma=0.0, grown_in=None):
    """Large touching regions joined when their curvatures agree at the boundary (module
    docstring, step 3). A region whose normals face the other way along the boundary (an
    estimated normal field, a vertical face) is turned with its whole group before the
    comparison; ``normals`` and ``curv`` are turned in place. ``strips_only``: only strips
    between sharp edges are joined (a second pass after the absorption, when the pieces of a
    strip that were too small to be regions have joined one of their neighbours)."""
    sizes = np.bincount(label[label >= 0])
    big = sizes >= min_points
    src, dst = _boundary_edges(label, idx, angle_ok)
    la, lb = label[src], label[dst]
    e = big[la] & big[lb]
    cos = np.einsum("ij,ij->i", normals[src[e]], normals[dst[e]])
    lo, hi = np.minimum(la[e], lb[e]), np.maximum(la[e], lb[e])
    pairs = np.unique(np.stack([lo, hi], axis=1), axis=0)
    parent = np.arange(len(sizes))
    group = {int(r): [int(r)] for r in range(len(sizes))}

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    members = _members(label)
    trees = {}

    def tree_of(r):  # each region's tree built once, for every pair it is in
        if r not in trees:
            trees[r] = _distance_tree(points[members[r]])
        return trees[r]

    # the share of each region's points within a curvature radius of a sharp edge (a ring of
    # 12 neighbours is about two spacings wide)
    rings = max(0, int(round(radius / (2.0 * spacing))) - 1)
    across = _dilate(np.any(near & ~angle_ok, axis=1), idx, near, rings).astype(np.float64)
    strip = np.bincount(label[label >= 0], across[label >= 0], minlength=len(sizes))
    strip /= np.maximum(sizes, 1)
    a_tol, r_tol = MERGE_TOL
    for a, b in pairs:
        ra, rb = root(a), root(b)
        if ra == rb:
            continue
        sel = (lo == a) & (hi == b)
        same = np.median(cos[sel]) >= 0
        if min(strip[a], strip[b]) >= STRIP_SHARE:
            # two strips between sharp edges (a blade's trailing edge or tip, five points
            # across), too narrow for a curvature to extrapolate: one face when one quadric
            # fits both sides of the boundary as well as each side's own. Not a band along a
            # tangent edge (no sharp edge beside it), which fits both faces it lies between
            agree = same and _one_surface(points, normals, members[a], members[b], radius,
                                          trees=(tree_of(a), tree_of(b)))
        elif strips_only:
            continue
        elif grown_in is not None and grown_in[a] == grown_in[b] and tree is not None:
            # two pieces of one grown region, split at a neck: one face only when one cubic
            # fits both across the neck (two faces that a neck through a third one joined
            # are not one surface there)
            ends = np.flatnonzero(e)[sel]
            mids = 0.5 * (points[src[ends]] + points[dst[ends]])
            agree = same and _one_cubic(points, normals, tree, label, a, b, mids, radius, sigma)
        else:
            va = _boundary_value(points, curv, members[a], members[b], radius, tree_of(b))
            vb = _boundary_value(points, curv, members[b], members[a], radius, tree_of(a))
            if va is None or vb is None:
                agree = False
            else:
                (va, sa), (vb, sb) = va, vb
                if not same:
                    vb, sb = -vb[::-1], -sb[::-1]
                # a curvature that drifts through the boundary (falling away from it on one
                # side as it rises on the other): what the slower side's drifts over the band
                # between the two fits
                through = np.sign(sa) == -np.sign(sb)
                drift = np.where(through, MERGE_DRIFT * radius
                                 * np.minimum(np.abs(sa), np.abs(sb)), 0.0)
                agree = np.all(np.abs(va - vb)
                               <= a_tol + r_tol * np.abs(0.5 * (va + vb)) + drift)
            if not agree and same and tree is not None:
                # a curvature that changes too fast to extrapolate across a narrow region
                # (a bump's flank near the base): one cubic across the boundary
                ends = np.flatnonzero(e)[sel]
                mids = 0.5 * (points[src[ends]] + points[dst[ends]])
                agree = _one_cubic(points, normals, tree, label, a, b, mids, radius, sigma)
        if agree:
            if not same:  # b's group turned to face as a does
                for r in group[rb]:
                    m = members[r]
                    normals[m] = -normals[m]
                    curv[m] = -curv[m][:, ::-1]
            parent[rb] = ra
            group[ra] += group.pop(rb)
    roots = np.array([root(i) for i in range(len(sizes))])
    out = np.where(label >= 0, roots[np.maximum(label, 0)], -1)
    out[(label >= 0) & ~big[np.maximum(label, 0)]] = -1
    if not strips_only:
        # a region none of whose points lies a curvature radius clear of the others, merged
        # with none, not a strip, between two regions only: the band along their boundary,
        # its points to the absorption
        big_label = np.where(label >= 0, np.where(big[np.maximum(label, 0)], label, -1), -1)
        clear = ~_band_kernel(big_label, idx, angle_ok, rings)
        inner = np.bincount(label[label >= 0], clear[label >= 0], minlength=len(sizes))
        alone = np.bincount(roots, minlength=len(sizes))[roots] == 1
        touching = np.bincount(pairs.ravel(), minlength=len(sizes))
        band_only = big & alone & (inner < 10) & (strip < STRIP_SHARE) & (touching <= 2)
        out[(label >= 0) & band_only[np.maximum(label, 0)]] = -1
    return out


@njit(cache=True)
def _absorb_kernel(label, idx, angle_ok):
    # ring by ring: every free point takes the label most of its compatible neighbours carry
    # (the smallest on a tie), all of a ring at once; compiled (13 s -> 0.1 s at 1M points)
    n, k = idx.shape
    label = label.copy()
    best = np.empty(n, np.int64)
    free = np.flatnonzero(label < 0)
    while len(free):
        changed = 0
        for i in range(len(free)):
            p = free[i]
            best[i] = -1
            top = 0
            for jj in range(k):
                v = label[idx[p, jj]]
                if not angle_ok[p, jj] or v < 0:
                    continue
                c = 0
                for kk in range(k):
                    if angle_ok[p, kk] and label[idx[p, kk]] == v:
                        c += 1
                if c > top or (c == top and v < best[i]):
                    top = c
                    best[i] = v
            if best[i] >= 0:
                changed += 1
        if changed == 0:
            break
        rest = np.empty(len(free) - changed, np.int64)
        r = 0
        for i in range(len(free)):
            if best[i] >= 0:
                label[free[i]] = best[i]
            else:
                rest[r] = free[i]
                r += 1
        free = rest
    return label


def _absorb(label, idx, angle_ok):
    return _absorb_kernel(label, idx, angle_ok)


@njit(cache=True)
def _band_kernel(label, idx, angle_ok, rings):
    # the points with a compatible neighbour on another face (a smooth boundary; a sharp one
    # is decided by the normals), then `rings` rings more over compatible neighbours
    n, k = idx.shape
    band = np.zeros(n, np.bool_)
    for p in range(n):
        if label[p] < 0:
            continue
        for jj in range(k):
            q = idx[p, jj]
            if angle_ok[p, jj] and label[q] >= 0 and label[q] != label[p]:
                band[p] = True
                break
    for _ in range(rings):
        grown = band.copy()
        for p in range(n):
            if band[p] or label[p] < 0:
                continue
            for jj in range(k):
                if angle_ok[p, jj] and band[idx[p, jj]]:
                    grown[p] = True
                    break
        band = grown
    return band


@njit(cache=True)
def _surface_at(points, normals, e1, e2, i, p, fit_points, fit_normals, fit_label, nidx, ndist,
                c, reach, cos_fit, slope_weight, xs, ys, gxs, gys, ata, atb, row, coef):
    # the quadric height field h(x, y) of face c's fit points around band point p (its
    # tangent frame), fitted to their offsets and, weighted by `slope_weight`, to their
    # normals as slopes; returns (points used, RMS slope residual, rad)
    ata[:] = 0.0
    atb[:] = 0.0
    m = 0
    for jj in range(nidx.shape[1]):
        if not np.isfinite(ndist[i, jj]):
            break
        q = nidx[i, jj]
        if fit_label[q] != c or ndist[i, jj] > reach:
            continue
        cq = (fit_normals[q, 0] * normals[p, 0] + fit_normals[q, 1] * normals[p, 1]
              + fit_normals[q, 2] * normals[p, 2])
        if cq < cos_fit:
            continue
        dx = fit_points[q, 0] - points[p, 0]
        dy = fit_points[q, 1] - points[p, 1]
        dz = fit_points[q, 2] - points[p, 2]
        x = dx * e1[i, 0] + dy * e1[i, 1] + dz * e1[i, 2]
        y = dx * e2[i, 0] + dy * e2[i, 1] + dz * e2[i, 2]
        h = dx * normals[p, 0] + dy * normals[p, 1] + dz * normals[p, 2]
        # the slope of the height field its normal gives: -(n·e) / (n·n_p)
        gx = -(fit_normals[q, 0] * e1[i, 0] + fit_normals[q, 1] * e1[i, 1]
               + fit_normals[q, 2] * e1[i, 2]) / cq
        gy = -(fit_normals[q, 0] * e2[i, 0] + fit_normals[q, 1] * e2[i, 1]
               + fit_normals[q, 2] * e2[i, 2]) / cq
        row[0], row[1], row[2], row[3], row[4], row[5] = x * x, x * y, y * y, x, y, 1.0
        for a in range(6):
            atb[a] += row[a] * h
            for b in range(a, 6):
                ata[a, b] += row[a] * row[b]
        # the rows dh/dx = 2a x + b y + d = gx and dh/dy = b x + 2c y + e = gy, their nonzero
        # products written out (the upper triangle)
        w = slope_weight
        ata[0, 0] += w * 4 * x * x
        ata[0, 1] += w * 2 * x * y
        ata[0, 3] += w * 2 * x
        ata[1, 1] += w * (x * x + y * y)
        ata[1, 2] += w * 2 * x * y
        ata[1, 3] += w * y
        ata[1, 4] += w * x
        ata[2, 2] += w * 4 * y * y
        ata[2, 4] += w * 2 * y
        ata[3, 3] += w
        ata[4, 4] += w
        atb[0] += w * 2 * x * gx
        atb[1] += w * (y * gx + x * gy)
        atb[2] += w * 2 * y * gy
        atb[3] += w * gx
        atb[4] += w * gy
        xs[m], ys[m], gxs[m], gys[m] = x, y, gx, gy
        m += 1
    if m < 6:
        return m, np.inf
    _solve_normal_equations(ata, atb, coef)
    rss = 0.0
    for t in range(m):
        x, y = xs[t], ys[t]
        rx = gxs[t] - (2 * coef[0] * x + coef[1] * y + coef[3])
        ry = gys[t] - (coef[1] * x + 2 * coef[2] * y + coef[4])
        rss += rx * rx + ry * ry
    return m, math.sqrt(rss / (2 * m))


@njit(cache=True, nogil=True)
def _reassign_kernel(points, normals, e1, e2, label, band, fit_points, fit_normals,
                     fit_label, nidx, ndist, reach, fitted, cos_fit, sigma, sigma_angle,
                     min_angle, min_fit, margin, explained, slope_weight, out):
    # each band point to the face whose surface, fitted beyond the band around it, passes
    # nearest to it and with the normal nearest its own (module docstring, step 5); `out`
    # (a copy of `label`) takes the moves: the pieces on threads share it, each writing its
    # own band points
    kmax = nidx.shape[1]
    cands = np.empty(kmax, np.int64)
    ata = np.empty((6, 6))
    atb = np.empty(6)
    row = np.empty(6)
    coef = np.empty(6)
    xs, ys, gxs, gys = np.empty(kmax), np.empty(kmax), np.empty(kmax), np.empty(kmax)
    for i in range(len(band)):
        p = band[i]
        nc = 0
        for jj in range(kmax):
            if not np.isfinite(ndist[i, jj]):
                break
            c = fit_label[nidx[i, jj]]
            if ndist[i, jj] > reach[c]:
                continue
            seen = False
            for t in range(nc):
                if cands[t] == c:
                    seen = True
                    break
            if not seen:
                cands[nc] = c
                nc += 1
        if nc < 2 and not (nc == 1 and cands[0] != label[p]):
            continue
        best, best_score, own = -1, np.inf, np.inf
        bent = -1  # the nearest face too bent for a quadric (candidates in order of distance)
        for t in range(nc):
            c = cands[t]
            if not fitted[c]:
                if bent < 0 and c != label[p]:
                    bent = c
                continue
            m, spread = _surface_at(points, normals, e1, e2, i, p, fit_points, fit_normals,
                                    fit_label, nidx, ndist, c, reach[c], cos_fit,
                                    slope_weight, xs, ys, gxs, gys, ata, atb, row, coef)
            if m < min_fit:
                continue
            # at the point (x = y = 0): the surface's offset along the point's normal (/σ),
            # and its slope, the angle between its normal and the point's, against how well
            # the face's own normals follow the fitted surface (the scan's normal noise and
            # the quadric's misfit, measured; at most the curvature fit's 2σ/ρ)
            s_angle = min(max(spread, min_angle), sigma_angle)
            score = ((coef[5] / sigma) ** 2
                     + (coef[3] * coef[3] + coef[4] * coef[4]) / s_angle ** 2)
            if c == label[p]:
                own = score
            elif score < best_score:
                best, best_score = c, score
        if label[p] >= 0 and fitted[label[p]]:
            # a move needs a margin over the face the point is on (a biased quadric would
            # otherwise pull an edge in pass after pass)
            if best >= 0 and best_score + margin < own:
                out[p] = best
            elif bent >= 0 and own > explained and best_score > explained:
                # its own surface does not explain it, nor another fitted one: the bent face
                # beside it
                out[p] = bent
        elif best >= 0 and best_score < explained:
            # on a bent face (an r 3 fillet), which no quadric fits over the reach: to the
            # neighbouring face whose surface explains it within the noise
            out[p] = best
    return out


#: The band reassigned at a smooth boundary, in curvature radii beyond the points next to
#: the other face (0: those points alone; wider bands left too few points to fit beyond them).
BAND_RADII = 0.0
#: A band point moves when the other face's score (offset² / σ² + slope² / σθ²) is lower by this.
REASSIGN_MARGIN = 4.0
#: A face that turns by more than this (radians) over the fit's reach is not fitted.
MAX_BEND = 0.6
#: A score below this (χ² of two degrees of freedom, 99 %) is a point the surface explains.
EXPLAINED = 9.2
#: Passes of the reassignment (each moves the band's boundary further to its place).
REASSIGN_PASSES = 3
#: The faces' surfaces fitted within this many curvature radii of a band point.
FIT_RADII = 2.0
#: The slope rows' weight in the fit: (σ / σθ)² with σθ = 2σ/ρ, times this.
SLOPE_WEIGHT = 1.0
#: The smallest normal noise the score assumes, as a share of 2σ/ρ (the fit's own slope
#: error; on the test pocket 0.05 left its fillets at IoU 0.94–0.96, 1.0 at 0.89–0.91).
MIN_ANGLE = 0.2


def _reassign_band(points, normals, label, curv, idx, angle_ok, spacing, radius, sigma,
                   fit_index=None, scan_normals=True):
    """Module docstring, step 5: the points along a smooth boundary, each to the face whose
    surface (a quadric fitted to the face's points beyond the band, within ``FIT_RADII``
    curvature radii) passes nearest it, in offset and in normal. ``fit_index``: the points
    the surfaces are fitted to (a fine scan: the thinned ones), default all;
    ``scan_normals``: the normals are the scan's (else PCA normals, smoothed across an edge:
    their angle is scored at 2σ/ρ whatever the fit's own normals show)."""
    # a ring of 12 neighbours is about two spacings wide
    rings = max(0, int(round(BAND_RADII * radius / (2.0 * spacing))))
    band = _band_kernel(label, idx, angle_ok, rings)
    # a face that bends too much for a quadric over the fit's reach (a small fillet) is not
    # fitted: its band points go to a neighbour whose surface explains them
    faces = label >= 0
    count = label.max() + 1 if faces.any() else 1
    sizes = np.bincount(label[faces], minlength=count)
    bend = np.bincount(label[faces], np.maximum(np.abs(curv[faces, 0]), np.abs(curv[faces, 1])),
                       minlength=count)
    bend = bend / np.maximum(sizes, 1) * FIT_RADII * radius
    fitted = bend <= MAX_BEND
    at = np.flatnonzero(band)
    if not len(at) or not fitted.any():
        return label
    fit = np.arange(len(points)) if fit_index is None else fit_index
    fit = fit[~band[fit] & (label[fit] >= 0)]
    if len(fit) < 10:
        return label
    tree = cKDTree(points[fit], balanced_tree=False, compact_nodes=False)
    ndist, nidx = tree.query(points[at], k=128, distance_upper_bound=FIT_RADII * radius,
                             workers=-1)
    e1, e2 = _tangent_frames(normals[at])
    sigma = max(sigma, 1e-4)
    sigma_angle = 2.0 * sigma / radius
    reach = np.full(count, FIT_RADII * radius)
    fit_points, fit_normals, fit_label = points[fit], normals[fit], label[fit]
    out = label.copy()
    _on_threads(lambda a, b: _reassign_kernel(
        points, normals, e1[a:b], e2[a:b], label, at[a:b], fit_points, fit_normals,
        fit_label, nidx[a:b], ndist[a:b], reach, fitted,
        math.cos(math.radians(FIT_ANGLE_DEG)), sigma, sigma_angle,
        (MIN_ANGLE if scan_normals else 1.0) * sigma_angle, 20,
        REASSIGN_MARGIN, EXPLAINED,
        SLOPE_WEIGHT * (sigma / sigma_angle) ** 2, out), len(at), min_rows=2_000)
    return out


def segment_cloud(cloud, spacing=None, viewpoint=None, min_face_points=None):
    """Split a whole-part cloud into faces.

    Parameters
    ----------
    cloud : Cloud
        At the scan's resolution (filter noise, not detail, first); normals out of the
        material when the scan has them.
    spacing : float, optional
        Point spacing, mm; default: :func:`point_spacing`.
    viewpoint : (3,) float, optional
        Orients PCA normals (scans without normals); default +Z.
    min_face_points : int, optional
        Smallest face kept, points; default max(30, n / 2000).

    Returns
    -------
    Segmentation
    """
    if not isinstance(cloud, Cloud):
        cloud = Cloud(cloud)
    n = len(cloud.points)
    if n < 100:
        raise InputError(f"{cloud.source or '<cloud>'}: {n} points; segmenting a part needs at "
                         "least 100")
    # every step runs on the points in Morton order (the queries and the kernels over the
    # neighbour graph touch memory in order); random choices and ties are made in input
    # order, so the result is the one of the input order, mapped back at the end
    order = spatial_order(cloud.points)
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n)
    points = np.ascontiguousarray(cloud.points[order])
    scan_normals = None if cloud.normals is None else np.ascontiguousarray(cloud.normals[order])
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)  # 6× faster to build
    dist, idx = tree.query(points, k=NEIGHBOURS + 1, workers=-1)
    # the point areas (π d₈² / 8) come from the same query as the neighbour graph
    area = np.pi * dist[:, 8] ** 2 / 8
    dist, idx = dist[:, 1:], np.ascontiguousarray(idx[:, 1:])  # (dist read twice: no copy)
    spacing = float(spacing) if spacing else float(np.sqrt(np.median(area)))
    normals = scan_normals if scan_normals is not None else pca_normals(points, tree)
    signed = scan_normals is not None
    radius, sigma, work = curvature_scale(points, normals, tree, spacing, signed=signed,
                                          rank=rank)
    if work > 1.25 * spacing:
        # a fine scan: the curvatures on one point per cube of `work`, each point taking its
        # nearest one's (the fit needs the radius, not every point within it)
        keep = np.sort(rank[thin(cloud.points, work)])
    else:
        keep = None
    if keep is not None:
        sub = cKDTree(points[keep], balanced_tree=False, compact_nodes=False)
        k1, k2, rms = principal_curvatures(points[keep], normals[keep], sub, radius,
                                           signed=signed)
        # a thinned point is its own nearest (alone in its cube, so no other at distance 0):
        # only the others are looked up
        near = np.empty(n, np.int64)
        near[keep] = np.arange(len(keep))
        rest = np.ones(n, np.bool_)
        rest[keep] = False
        near[rest] = sub.query(points[rest], workers=-1)[1]
        k1, k2, rms = k1[near], k2[near], rms[near]
    else:
        k1, k2, rms = principal_curvatures(points, normals, tree, radius, signed=signed)
    curv = np.ascontiguousarray(np.stack([k1, k2], axis=1))
    normals = np.array(normals, dtype=np.float64)  # oriented per face by the growth
    # neighbours farther than 3 spacings are not neighbours (an outlier joins no face), nor
    # a point off the tangent plane (the other side of a thin blade, across its thickness)
    near = _neighbour_masks(points, normals, idx, dist, 3.0 * spacing)
    within = dist <= 3.0 * spacing
    del dist
    min_points = int(min_face_points or max(30, n // 2000))
    label = _grow(curv, normals, rms, idx, near, signed, rank)
    if not signed:
        flip = _orientation_flips(points, normals, label, viewpoint)
        normals[flip] = -normals[flip]
        curv[flip] = -curv[flip][:, ::-1]
    cos_grow = math.cos(math.radians(GROW_ANGLE_DEG))
    angle_ok = _angle_mask(normals, idx, near, cos_grow, signed)
    label, grown_in = _split_necks(label, idx, angle_ok, min_points)
    label = _merge(points, normals, label, curv, idx, near, angle_ok, min_points, radius,
                   spacing, tree=tree, sigma=sigma, grown_in=grown_in)
    label = _absorb(label, idx, angle_ok)
    label = _merge(points, normals, label, curv, idx, near, angle_ok, 1, radius, spacing,
                   strips_only=True)
    for _ in range(REASSIGN_PASSES):
        label = _reassign_band(points, normals, label, curv, idx, angle_ok, spacing, radius,
                               sigma, keep, signed)
        # a face the reassignment left under min_face_points (a piece of the band along a
        # smooth boundary, most of whose points went to the faces beside it) is not a face:
        # the rest of it is absorbed
        sizes = np.bincount(label[label >= 0])
        small = (sizes > 0) & (sizes < min_points)
        if small.any():
            label = _absorb(np.where(small[np.maximum(label, 0)], -1, label), idx, angle_ok)
    if not signed:
        # the absorbed points take their face's side: the sign that agrees with most of
        # their neighbours on it, then each face as a whole toward the viewpoint
        cos_nb = np.einsum("pkj,pj->pk", normals[idx], normals)
        same = (label[idx] == label[:, None]) & near & (label[:, None] >= 0)
        vote = np.sum(np.where(same, cos_nb, 0.0), axis=1)
        turn = vote < 0
        normals[turn] = -normals[turn]
        flip = _orientation_flips(points, normals, label, viewpoint)
        normals[flip] = -normals[flip]
    # faces numbered by size, largest first
    counts = np.bincount(label[label >= 0])  # np.unique's ids and counts, without a sort
    ids = np.flatnonzero(counts)
    counts = counts[ids]
    by_size = ids[np.argsort(-counts, kind="stable")]
    renumber = np.full(label.max() + 2 if len(ids) else 1, -1)
    renumber[by_size] = np.arange(len(by_size))
    label = np.where(label >= 0, renumber[np.maximum(label, 0)], -1)
    adjacency = _adjacency(points, label, normals, idx, within, spacing, signed)
    return Segmentation(label[rank], normals[rank], area[rank], spacing, adjacency,
                        {"curvature_radius_mm": radius, "noise_sigma_mm": sigma,
                         "curvature_spacing_mm": max(work, spacing), "neighbours": NEIGHBOURS,
                         "min_face_points": min_points,
                         "curvatures_mean": [np.mean(k1), np.mean(k2)]})


def face_sample(cloud, seg, max_points=5000, seed=0):
    """(Cloud, Segmentation) of at most ``max_points`` random points of each face (the
    points of no face left out), each face's area kept (its points' areas scaled up), the
    adjacency unchanged: what recognising every face of a fine scan needs, since the
    recognizer's cost grows with the points and its verdicts do not need them all (its
    tests take 2500–5000-point samples)."""
    rng = np.random.default_rng(seed)
    keep, scale = [], np.ones(len(seg.labels))
    for face in range(seg.faces):
        members = np.flatnonzero(seg.labels == face)
        if len(members) > max_points:
            chosen = np.sort(rng.choice(members, max_points, replace=False))
            scale[chosen] = seg.point_area[members].sum() / seg.point_area[chosen].sum()
            members = chosen
        keep.append(members)
    keep = np.sort(np.concatenate(keep)) if keep else np.zeros(0, np.int64)
    sub = Segmentation(seg.labels[keep], seg.normals[keep], seg.point_area[keep] * scale[keep],
                       seg.spacing, seg.adjacency, dict(seg.meta, sample_of=len(seg.labels)))
    return cloud.subset(keep), sub


def point_areas(points, tree, k=8):
    """The area each point stands for, mm²: π·d_k² / k, d_k the distance to its k-th
    neighbour (a sample of density k / (π d_k²))."""
    d, _ = tree.query(points, k=k + 1, workers=-1)
    return np.pi * d[:, k] ** 2 / k


def _lexicographic_keys(keys):
    """One int64 per row of the (n, 3) int64 ``keys`` that orders as the rows do
    (lexicographically: np.unique(keys, axis=0)'s order), or None when they do not fit."""
    lo = keys.min(axis=0)
    dims = keys.max(axis=0) - lo + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:
        return None
    shifted = keys - lo
    return (shifted[:, 0] * dims[1] + shifted[:, 1]) * dims[2] + shifted[:, 2]


def boundary_length(midpoints, spacing):
    """Length of the curve a band of points traces, mm: the points averaged per cube of four
    spacings (wider than the band, so the averages line up along it), then the total length
    of their minimum spanning tree (neighbours within two cubes). Within 4 % of the exact
    length on the free-form test part's straight, sine and elliptic edges."""
    cell = 4.0 * spacing
    keys = np.floor(midpoints / cell).astype(np.int64)
    flat = _lexicographic_keys(keys)
    if flat is None:
        _, inv = np.unique(keys, axis=0, return_inverse=True)
    else:  # the same cubes in the same order, without sorting rows
        _, inv = np.unique(flat, return_inverse=True)
    inv = inv.ravel()
    count = np.bincount(inv)
    centres = np.stack([np.bincount(inv, midpoints[:, j]) / count for j in range(3)], axis=1)
    if len(centres) < 2:
        return 0.0
    pairs = cKDTree(centres).sparse_distance_matrix(cKDTree(centres), 2.0 * cell,
                                                     output_type="coo_matrix")
    return float(minimum_spanning_tree(pairs.tocsr()).sum())


def _adjacency(points, label, normals, idx, within, spacing, signed=True):
    """(a, b, boundary length mm, "sharp" | "smooth") of the faces that touch (neighbours
    ``within`` three spacings): the length of the curve the midpoints of their neighbour
    pairs trace (:func:`boundary_length`); sharp when the normals across differ by more than
    30° (median; without the scan's normals, the angle between the lines the normals lie
    on)."""
    ps, pd = _boundary_edges(label, idx, within)
    a_of, b_of = np.minimum(label[ps], label[pd]), np.maximum(label[ps], label[pd])
    out = []
    for a, b in np.unique(np.stack([a_of, b_of], axis=1), axis=0):
        m = (a_of == a) & (b_of == b)
        if m.sum() < 6:
            continue
        mids = 0.5 * (points[ps[m]] + points[pd[m]])
        cos = np.einsum("ij,ij->i", normals[ps[m]], normals[pd[m]])
        cos = cos if signed else np.abs(cos)
        kind = "sharp" if np.median(cos) < math.cos(math.radians(30.0)) else "smooth"
        out.append((int(a), int(b), boundary_length(mids, spacing), kind))
    return tuple(out)
