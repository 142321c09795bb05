#!/usr/bin/env python3
"""Segmentation of the project's whole-part test scans (samples/parts.py): per face, the
intersection over union of its points with the segment that matches it best (ground truth:
the generator's labels), for every face above 1 % of the part's area (issue target ≥ 0.95),
the number of segments, the time.

    python benchmarks/bench_segment.py
"""

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))

import parts  # noqa: E402

from flankcam.model import Cloud  # noqa: E402
from flankcam.segment import segment_cloud  # noqa: E402


def main():
    for name in ("pocket", "impeller_sector", "freeform_part"):
        part = getattr(parts, name)()
        t = time.perf_counter()
        seg = segment_cloud(Cloud(part.points, part.normals))
        dt = time.perf_counter() - t
        total = sum(f.area_mm2 for f in part.faces)
        print(f"{name}: {len(part.points)} points, {len(part.faces)} true faces, "
              f"{seg.faces} segments, {dt:.1f} s")
        ious = []
        for f in part.faces:
            if f.area_mm2 <= 0.01 * total:
                continue
            truth = part.labels == f.id
            counts = np.bincount(seg.labels[truth & (seg.labels >= 0)], minlength=seg.faces)
            best = int(np.argmax(counts))
            iou = counts[best] / (truth.sum() + (seg.labels == best).sum() - counts[best])
            ious.append(iou)
            print(f"  {f.name:24s} {f.kind:22s} {100 * f.area_mm2 / total:5.1f} %  "
                  f"IoU {iou:.3f}{'' if iou >= 0.95 else '  < 0.95'}")
        print(f"  faces at IoU >= 0.95: {sum(i >= 0.95 for i in ious)} of {len(ious)}")


if __name__ == "__main__":
    main()
