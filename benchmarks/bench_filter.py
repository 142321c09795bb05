#!/usr/bin/env python3
"""Benchmark of the paper's §3 filter on a 1M-point noisy scan (issue 2's targets).

The scan: the twisted wall of samples/make_samples.py (120 × 40 mm), 200 horizontal profiles
× 4950 points, σ = 0.01 mm noise, 1 % uniform outliers in the bounding box + 10 mm, 5 floating
clusters of 5–30 points. Reference pipeline, run on the same cloud in the same process:
voxel down-sample at 0.5 mm (centroid per voxel, as Open3D's ``voxel_down_sample``) then
statistical outlier removal (20 neighbours, 2 σ, as Open3D's ``remove_statistical_outlier``),
both with numpy/scipy. Prints times (best of ``--repeat``) and the quality figures:

- outliers removed (% of the injected uniform outliers),
- floating clusters removed (all of their points),
- surface coverage: % of noise-free surface samples within 1 mm of a kept point;

and, for information, both pipelines on the same points shuffled (no scan order).

Run: python benchmarks/bench_filter.py [--points 1000000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))
sys.path.insert(0, str(ROOT))

from make_samples import add_outliers, profile_scan, twisted_wall  # noqa: E402

from flankcam.filter import filter_cloud  # noqa: E402
from flankcam.model import Cloud  # noqa: E402


def voxel_down_sample(points, size):
    """Centroid of the points of each occupied voxel (Open3D's voxel_down_sample)."""
    idx = np.floor((points - points.min(axis=0)) / size).astype(np.int64)
    dims = idx.max(axis=0) + 1
    key = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    out = np.empty((len(counts), 3))
    for j in range(3):
        out[:, j] = np.bincount(inverse, weights=points[:, j]) / counts
    return out


def statistical_outlier_removal(points, neighbours=20, std_ratio=2.0):
    """Open3D's remove_statistical_outlier: mean distance to k neighbours ≤ μ + 2σ."""
    d, _ = cKDTree(points).query(points, k=neighbours + 1, workers=-1)
    mean = d[:, 1:].mean(axis=1)
    return points[mean <= mean.mean() + std_ratio * mean.std()]


def reference(points):
    return statistical_outlier_removal(voxel_down_sample(points, 0.5))


def best_time(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)

    rng = np.random.default_rng(1)
    per_profile = max(10, args.points // 200 - 50)
    surface, _, _ = profile_scan(twisted_wall, 200, per_profile, 0.01, rng)
    points, is_noise, cluster = add_outliers(surface, 0.01, rng, clusters=5)
    is_uniform = is_noise & (cluster < 0)
    # dense noise-free samples of the true surface for the coverage figure
    u, v = rng.uniform(0, 1, (2, 200_000))
    truth = twisted_wall(u, v)
    print(f"cloud: {len(points)} points ({is_uniform.sum()} uniform outliers, "
          f"{(cluster >= 0).sum()} points in {cluster.max() + 1} floating clusters)")

    cloud = Cloud(points)
    filter_cloud(cloud)  # warm-up: loads (on a first run compiles) the kernels
    # interleaved rounds: both pipelines see the same machine state (a shared, noisy box)
    t_ref = t_fc = np.inf
    for _ in range(args.repeat):
        dt, ref = best_time(lambda: reference(points), 1)
        t_ref = min(t_ref, dt)
        dt, res = best_time(lambda: filter_cloud(cloud), 1)
        t_fc = min(t_fc, dt)
    again = filter_cloud(cloud)
    kept = res.kept_index

    def coverage(kept_points):
        d, _ = cKDTree(kept_points).query(truth, workers=-1)
        return 100.0 * np.mean(d <= 1.0)

    out_removed = 100.0 * (1 - is_uniform[kept].sum() / is_uniform.sum())
    clusters_left = int((cluster[kept] >= 0).sum())
    print(f"reference (voxel 0.5 mm + SOR 20/2σ): {t_ref:7.3f} s  kept {len(ref):7d}  "
          f"coverage@1mm {coverage(ref):6.2f} %")
    print(f"flankcam filter (paper §3):           {t_fc:7.3f} s  kept {len(kept):7d}  "
          f"coverage@1mm {coverage(res.cloud.points):6.2f} %")
    print(f"time ratio flankcam / reference: {t_fc / t_ref:.2f}  (target ≤ 1.0)")
    print(f"chosen r = {res.radius:.4f} mm; k = {res.noise_threshold:.4f} mm; "
          f"Max d_min = {res.chain_threshold:.4f} mm")
    print("stage times (last run): "
          + ", ".join(f"{k} {v:.3f} s" for k, v in res.timings.items()))
    print(f"outliers removed: {out_removed:.2f} % (target ≥ 98 %)")
    print(f"floating-cluster points left: {clusters_left} (target 0)")
    print(f"deterministic (second run identical): {np.array_equal(again.kept_index, kept)}")
    # the same points in no particular order (a merged or resampled cloud): no scan-line runs
    # for the cell sort to exploit; the knee crops differ too (seeds are drawn by index)
    mixed = points[rng.permutation(len(points))]
    mixed_cloud = Cloud(mixed)
    t_ref_m = t_fc_m = np.inf
    for _ in range(max(1, args.repeat // 2)):
        dt, _ = best_time(lambda: reference(mixed), 1)
        t_ref_m = min(t_ref_m, dt)
        dt, res_m = best_time(lambda: filter_cloud(mixed_cloud), 1)
        t_fc_m = min(t_fc_m, dt)
    print(f"same points shuffled: reference {t_ref_m:.3f} s, flankcam {t_fc_m:.3f} s, "
          f"ratio {t_fc_m / t_ref_m:.2f} (r = {res_m.radius:.4f} mm, kept {len(res_m.kept_index)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
