#!/usr/bin/env python3
"""Segmentation of the project's whole-part test scans (samples/parts.py).

1. The test parts at their own spacing: per face, the intersection over union of its points
   with the segment that matches it best (ground truth: the generator's labels), for every
   face above 1 % of the part's area (issue target ≥ 0.95), the number of segments, the time.
2. The impeller sector and the pocket at about 1M points (a finer spacing), each in a
   subprocess of its own: the time of ``segment_cloud``, of classifying every face
   (``flankcam.plan.faces.describe_faces`` on at most 5000 points a face,
   ``flankcam.segment.face_sample``, over one process per core: its CPU time counts theirs),
   the peak memory of the process (``ru_maxrss``: loading the points included, not the
   workers'), the IoU of the faces above 1 %.
3. ``--compare PYTHON``: the same steps in Open3D and CGAL, run by PYTHON (an environment of
   the benchmark's own: they are not flankcam's dependencies, and CGAL's bindings are GPL)::

       python3 -m venv /tmp/bench-venv
       /tmp/bench-venv/bin/pip install -r benchmarks/requirements-compare.txt
       python benchmarks/bench_segment.py --compare /tmp/bench-venv/bin/python

   A library that PYTHON cannot import is skipped with one line saying so.

    python benchmarks/bench_segment.py [--points 1000000] [--no-classify] [--no-parts]
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# isort: off
import flankcam  # noqa: F401  (first, as the command line: one BLAS thread before numpy loads)
# isort: on
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))

import parts  # noqa: E402

from flankcam.model import Cloud  # noqa: E402
from flankcam.segment import segment_cloud  # noqa: E402

#: The parts made at about 1M points: (generator, the points at its default spacing).
WHOLE_PARTS = ("impeller_sector", "pocket")


def face_ious(labels, truth, faces, min_share=0.01):
    """[(name, kind, share of the area, IoU, segments holding ≥ 3 % of it)] of the faces
    above ``min_share`` of the area: each against the segment that holds most of its points."""
    total = sum(f.area_mm2 for f in faces)
    out = []
    n_seg = int(labels.max()) + 1 if labels.max() >= 0 else 0
    for f in faces:
        if f.area_mm2 <= min_share * total:
            continue
        mine = truth == f.id
        counts = np.bincount(labels[mine & (labels >= 0)], minlength=max(n_seg, 1))
        best = int(np.argmax(counts))
        iou = counts[best] / (mine.sum() + (labels == best).sum() - counts[best])
        pieces = int(np.sum(counts >= 0.03 * mine.sum()))
        out.append((f.name, f.kind, f.area_mm2 / total, float(iou), pieces))
    return out


def print_ious(rows, indent="  "):
    for name, kind, share, iou, _ in rows:
        print(f"{indent}{name:24s} {kind:22s} {100 * share:5.1f} %  "
              f"IoU {iou:.3f}{'' if iou >= 0.95 else '  < 0.95'}")
    print(f"{indent}faces at IoU >= 0.95: {sum(r[3] >= 0.95 for r in rows)} of {len(rows)}")


def test_parts():
    for name in ("pocket", "impeller_sector", "freeform_part"):
        part = getattr(parts, name)()
        t = time.perf_counter()
        seg = segment_cloud(Cloud(part.points, part.normals))
        dt = time.perf_counter() - t
        print(f"{name}: {len(part.points)} points, {len(part.faces)} true faces, "
              f"{seg.faces} segments, {dt:.1f} s")
        print_ious(face_ious(seg.labels, part.labels, part.faces))


def make_whole_part(name, points, folder):
    """The part at the spacing that gives about ``points`` points, saved for the cases."""
    default = getattr(parts, name)()
    spacing = default.spacing * np.sqrt(len(default.points) / points)
    part = getattr(parts, name)(spacing=spacing)
    path = Path(folder) / f"{name}.npz"
    np.savez(path, points=part.points, normals=part.normals, labels=part.labels)
    return part, path


def children_cpu():
    """CPU time of the ended child processes (describe_faces's workers), s."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_case(path, out, classify):
    """One whole part in this (fresh) process: segment, classify, peak memory."""
    from flankcam.plan.faces import describe_faces
    from flankcam.segment import face_sample

    data = np.load(path)
    cloud = Cloud(data["points"], data["normals"])
    segment_cloud(Cloud(cloud.points[:2000], cloud.normals[:2000]))  # compiled kernels loaded
    t, cpu = time.perf_counter(), time.process_time()
    seg = segment_cloud(cloud)
    t_seg = time.perf_counter() - t
    result = {"segment_s": t_seg, "segment_cpu_s": time.process_time() - cpu,
              "faces": seg.faces, "meta": seg.meta}
    from scipy.spatial import cKDTree

    from flankcam.segment import pca_normals, spatial_order

    t = time.perf_counter()  # the normals step alone, for the comparison with Open3D
    pts = np.ascontiguousarray(cloud.points[spatial_order(cloud.points)])
    pca_normals(pts, cKDTree(pts, balanced_tree=False, compact_nodes=False))
    result["normals_s"] = time.perf_counter() - t
    if classify:
        t, cpu = time.perf_counter(), time.process_time() + children_cpu()
        sub_cloud, sub_seg = face_sample(cloud, seg)
        records, _ = describe_faces(sub_cloud, sub_seg)
        result["classify_s"] = time.perf_counter() - t
        result["classify_cpu_s"] = time.process_time() + children_cpu() - cpu
        kinds = {}
        for r in records:
            kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
        result["kinds"] = kinds
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    np.save(Path(out).with_suffix(".npy"), seg.labels)
    Path(out).write_text(json.dumps(result, default=float))


def whole_parts(points, classify, compare, folder):
    made = {}
    for name in WHOLE_PARTS:
        part, path = make_whole_part(name, points, folder)
        made[name] = (part, path, None)
        out = Path(folder) / f"{name}.json"
        load = os.getloadavg()[0]
        cmd = [sys.executable, __file__, "--case", str(path), "--out", str(out)]
        if not classify:
            cmd.append("--no-classify")
        subprocess.run(cmd, check=True)
        res = json.loads(out.read_text())
        labels = np.load(out.with_suffix(".npy"))
        rows = face_ious(labels, part.labels, part.faces)
        line = (f"{name} at {part.spacing:.3f} mm: {len(part.points)} points, "
                f"{len(part.faces)} true faces, {res['faces']} segments; "
                f"segment_cloud {res['segment_s']:.1f} s (CPU {res['segment_cpu_s']:.1f} s)")
        if classify:
            line += (f", classify {res['classify_s']:.1f} s "
                     f"(CPU {res['classify_cpu_s']:.1f} s) "
                     f"(describe_faces, ≤ 5000 points a face), "
                     f"total {res['segment_s'] + res['classify_s']:.1f} s")
        print(line + f"; peak memory {res['peak_rss_mb']:.0f} MB; load average {load:.1f}")
        if classify:
            print("  kinds: " + ", ".join(f"{k} {v}" for k, v in sorted(res["kinds"].items())))
        print_ious(rows)
        made[name] = (part, path, res)
    return made


def compare_libraries(python, made, folder):
    helper = Path(__file__).with_name("compare_segment.py")
    print(f"\nOpen3D / CGAL ({python}):")
    head = f"  {'part':16s} {'library':8s} {'step':44s} {'time s':>7s}  result"
    print(head)
    for name, (part, path, res) in made.items():
        rows = face_ious(np.load(Path(folder) / f"{name}.npy"), part.labels, part.faces)
        print(f"  {name:16s} {'flankcam':8s} {'normals (PCA, 16 neighbours)':44s} "
              f"{res['normals_s']:7.1f}  {len(part.points)} normals")
        print(f"  {name:16s} {'flankcam':8s} {'segment_cloud (every face, any kind)':44s} "
              f"{res['segment_s']:7.1f}  {res['faces']} faces; of the {len(rows)} faces > 1 %: "
              f"{sum(r[3] >= 0.95 for r in rows)} at IoU >= 0.95, median IoU "
              f"{np.median([r[3] for r in rows]):.2f}")
        out = Path(folder) / f"{name}.compare.json"
        proc = subprocess.run([python, str(helper), str(path), str(out)], capture_output=True,
                              text=True)
        for line in proc.stdout.splitlines():
            print(f"  {line}")
        if proc.returncode != 0:
            print(f"  {name}: the comparison failed: {proc.stderr.strip().splitlines()[-1:]}")
            continue
        for row in json.loads(out.read_text()):
            result = row.get("result", "")
            if "labels" in row:
                labels = np.load(row["labels"])
                ious = face_ious(labels, part.labels, part.faces)
                kinds = {"plane"} if row.get("planes_only") else {"plane", "cylinder", "cone"}
                fit = [r for r in ious if r[1] in kinds]
                named = "/".join(sorted(kinds))
                if fit:
                    result += (f"; of the {len(fit)} {named} faces > 1 %: "
                               f"{sum(r[3] >= 0.95 for r in fit)} at IoU >= 0.95, median IoU "
                               f"{np.median([r[3] for r in fit]):.2f}")
                else:  # the other faces' IoU says how the shapes cut them
                    result += (f"; no {named} face > 1 %; median IoU of the "
                               f"{len(ious)} faces > 1 %: {np.median([r[3] for r in ious]):.2f}")
            print(f"  {name:16s} {row['library']:8s} {row['step']:44s} {row['time_s']:7.1f}  "
                  f"{result}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--points", type=int, default=1_000_000,
                        help="points of the whole parts (default 1000000; 0: none)")
    parser.add_argument("--no-classify", action="store_true")
    parser.add_argument("--no-parts", action="store_true", help="skip the test parts")
    parser.add_argument("--compare", metavar="PYTHON",
                        help="an interpreter with open3d and/or cgal (see the docstring)")
    parser.add_argument("--case", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.case:
        run_case(args.case, args.out, not args.no_classify)
        return 0
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on "
          f"{os.cpu_count()} cores (wall times grow with it; CPU times, summed over threads, "
          "less so)")
    if not args.no_parts:
        test_parts()
    if args.points:
        with tempfile.TemporaryDirectory() as folder:
            made = whole_parts(args.points, not args.no_classify, args.compare, folder)
            if args.compare:
                compare_libraries(args.compare, made, folder)
    return 0


if __name__ == "__main__":
    sys.exit(main())
