#!/usr/bin/env python3
"""The segmentation steps of ``bench_segment.py`` done by Open3D and CGAL, for comparison.

Run by ``bench_segment.py --compare PYTHON`` in an environment of the benchmark's own
(``benchmarks/requirements-compare.txt``): neither library is a dependency of flankcam, and
CGAL's bindings are GPL, so flankcam never imports them. numpy only, besides them.

    PYTHON compare_segment.py PART.npz OUT.json

PART.npz holds ``points``, ``normals`` (the scan's) and ``labels``; OUT.json gets one row per
step (library, step, time_s, result and, for a segmentation, the path of a labels .npy, one
label per input point, −1 where no shape took it). A library that does not import is skipped
with one line saying so.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np

SIGMA = 0.02  # the test parts' noise, mm: the shapes' distance tolerance is 3 σ


def spacing_of(points, sample=20000, seed=0):
    """The median distance to the nearest neighbour on a sample, mm (numpy only)."""
    rng = np.random.default_rng(seed)
    at = rng.choice(len(points), min(sample, len(points)), replace=False)
    order = np.argsort(points[:, 0])
    xs = points[order, 0]
    best = []
    for i in at[:2000]:
        p = points[i]
        lo, hi = np.searchsorted(xs, [p[0] - 1.0, p[0] + 1.0])
        d = np.linalg.norm(points[order[lo:hi]] - p, axis=1)
        d = d[d > 0]
        best.append(d.min() if len(d) else np.inf)
    return float(np.median(best))


def open3d_rows(points, normals, out_dir):
    import open3d as o3d

    rows = []
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    t = time.perf_counter()
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
    rows.append({"library": "Open3D", "step": "normals (PCA, 16 neighbours)",
                 "time_s": time.perf_counter() - t, "result": f"{len(points)} normals"})
    # planes one at a time, as Open3D offers them: the largest plane's inliers taken out,
    # until a plane holds under 1 % of the points (or 30 planes); 300 RANSAC draws a plane
    # (1000 took 265 s on the 1M-point pocket on this loaded 2-core machine)
    labels = np.full(len(points), -1)
    left = np.arange(len(points))
    rest = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    t = time.perf_counter()
    planes = 0
    while planes < 30 and len(left) > 3:
        _, inliers = rest.segment_plane(distance_threshold=3 * SIGMA, ransac_n=3,
                                        num_iterations=300)
        if len(inliers) < 0.01 * len(points):
            break
        labels[left[inliers]] = planes
        planes += 1
        left = np.delete(left, inliers)
        rest = rest.select_by_index(inliers, invert=True)
    dt = time.perf_counter() - t
    path = Path(out_dir) / "open3d_planes.npy"
    np.save(path, labels)
    rows.append({"library": "Open3D", "step": "segment_plane (RANSAC), repeated",
                 "time_s": dt, "result": f"{planes} planes", "labels": str(path),
                 "planes_only": True})
    return rows


def _write_ply(path, points, normals):
    head = ("ply\nformat binary_little_endian 1.0\n"
            f"element vertex {len(points)}\n"
            + "".join(f"property double {c}\n" for c in ("x", "y", "z", "nx", "ny", "nz"))
            + "property int index\nend_header\n")
    rows = np.empty(len(points), dtype=[(c, "<f8") for c in ("x", "y", "z", "nx", "ny", "nz")]
                    + [("index", "<i4")])
    for i, c in enumerate("xyz"):
        rows[c] = points[:, i]
        rows["n" + c] = normals[:, i]
    rows["index"] = np.arange(len(points))
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        fh.write(rows.tobytes())


def cgal_rows(points, normals, out_dir):
    from CGAL.CGAL_Point_set_3 import Point_set_3
    from CGAL.CGAL_Shape_detection import efficient_RANSAC, region_growing

    rows = []
    spacing = spacing_of(points)
    path = Path(out_dir) / "cgal_in.ply"
    _write_ply(path, points, normals)

    def load():
        ps = Point_set_3(str(path))
        if ps.size() != len(points) or not ps.has_normal_map():
            raise RuntimeError(f"CGAL read {ps.size()} points from the PLY")
        return ps

    def labels_of(ps, shape_map):
        # Efficient RANSAC reorders the point set: the PLY's index property maps it back
        index = np.array(list(ps.range(ps.int_map("index"))), dtype=np.int64)
        shape = np.array(list(ps.range(shape_map)), dtype=np.int64)
        out = np.full(len(points), -1)
        out[index] = shape
        return out

    ps = load()
    shape_map = ps.add_int_map("shape")
    t = time.perf_counter()
    shapes = efficient_RANSAC(ps, shape_map, min_points=max(50, len(points) // 500),
                              epsilon=3 * SIGMA, cluster_epsilon=3 * spacing,
                              normal_threshold=0.9, planes=True, cylinders=True, cones=True,
                              spheres=False, tori=False)
    dt = time.perf_counter() - t
    kinds = {}
    for s in shapes:
        kind = str(s).split()[1] if len(str(s).split()) > 1 else "?"
        kinds[kind] = kinds.get(kind, 0) + 1
    labels = labels_of(ps, shape_map)
    out = Path(out_dir) / "cgal_ransac.npy"
    np.save(out, labels)
    rows.append({"library": "CGAL", "step": "efficient_RANSAC (planes, cylinders, cones)",
                 "time_s": dt, "labels": str(out),
                 "result": f"{len(shapes)} shapes ("
                           + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items())) + ")"})
    ps = load()
    plane_map = ps.add_int_map("plane")
    t = time.perf_counter()
    planes = region_growing(ps, plane_map, min_points=max(50, len(points) // 500), k=12)
    dt = time.perf_counter() - t
    labels = labels_of(ps, plane_map)
    out = Path(out_dir) / "cgal_region_growing.npy"
    np.save(out, labels)
    rows.append({"library": "CGAL", "step": "region_growing (planes, 12 neighbours)",
                 "time_s": dt, "labels": str(out), "planes_only": True,
                 "result": f"{planes} planes"})
    return rows


def main(argv):
    data = np.load(argv[0])
    points, normals = data["points"], data["normals"]
    out_dir = Path(argv[1]).parent
    rows = []
    for name, make in (("open3d", open3d_rows), ("CGAL", cgal_rows)):
        try:
            rows += make(points, normals, out_dir)
        except ImportError as exc:
            print(f"{name} skipped: {exc}")
    Path(argv[1]).write_text(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
