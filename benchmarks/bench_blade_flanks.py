#!/usr/bin/env python3
"""Rules of the impeller sector's six blade flanks (samples/parts.py) against the generator's
exact rules: per flank, by the generator's labels and — with ``--segment`` — as the segment
that holds most of them, each as it is and filtered as the planner does
(flankcam.filter.screen_and_filter). Per cloud: the largest angle between a recognised rule
(21 rules, u = 0 … 1) and the true rule nearest its midpoint (deg), the largest rule length
error (mm), whether the rails cross (some rules turned over), the fit RMS, the time.

    python benchmarks/bench_blade_flanks.py [--segment]
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))
sys.path.insert(0, str(ROOT / "tests"))

import parts  # noqa: E402
from test_recognize_parts import FLANKS, rule_errors  # noqa: E402

from flankcam.filter import screen_and_filter  # noqa: E402
from flankcam.model import Cloud  # noqa: E402
from flankcam.recognize.recognition import recognize  # noqa: E402


def row(label, face, cloud):
    t = time.perf_counter()
    patch = recognize(cloud, require_tool_side=False).patches[0]
    dt = time.perf_counter() - t
    angle, dlength = rule_errors(face, patch)
    up = angle < 90.0
    crossed = bool(up.any() and not up.all())
    angle = np.where(up, angle, 180.0 - angle)
    print(f"{label:44s} {len(cloud):6d} {angle.max():8.2f} {np.abs(dlength).max():8.2f} "
          f"{'yes' if crossed else 'no':>6s} {patch.statistics['fit']['rms']:8.4f} {dt:6.1f}",
          flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segment", action="store_true", help="also the segments of the part")
    args = ap.parse_args(argv)
    part = parts.impeller_sector()
    sources = [("labels", part.labels)]
    if args.segment:
        from flankcam.segment import segment_cloud

        sources.append(("segment", segment_cloud(Cloud(part.points, part.normals)).labels))
    print(f"{'flank [points]':44s} {'n':>6s} {'max deg':>8s} {'max dL':>8s} {'cross':>6s} "
          f"{'rms mm':>8s} {'s':>6s}")
    for name in FLANKS:
        face = part.face(name)
        for source, labels in sources:
            ids, counts = np.unique(labels[part.labels == face.id], return_counts=True)
            mask = labels == ids[np.argmax(counts)]
            cloud = Cloud(part.points[mask], part.normals[mask])
            row(f"{name} [{source}]", face, cloud)
            row(f"{name} [{source}, filtered]", face, screen_and_filter(cloud).cloud)


if __name__ == "__main__":
    main()
