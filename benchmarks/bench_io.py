#!/usr/bin/env python3
"""Benchmark of reading a 1M-point ASCII ``.xyz`` (issue 2: ≤ 1.5× the pandas C reader).

Generates, in a temporary folder, a 1M-point scan-like cloud (a wavy 200 × 100 mm sheet with
0.01 mm noise, coordinates in mm) written two ways:

- ``scanner``: ``%.6f``, space separated, as scanner software exports;
- ``flankcam``: flankcam's own ``write_cloud`` output (shortest repr, 15–17 digits).

The target holds for both.

For each file it times, in interleaved rounds (best of ``--repeat``, same machine state):
``flankcam.io.read_cloud``, ``pandas.read_csv(path, sep=' ', header=None, engine='c')`` and
``np.loadtxt``, checks that flankcam's values equal numpy's bit for bit, and prints the ratio
flankcam / pandas. pandas is needed here only (it is not a flankcam dependency).

Run: python benchmarks/bench_io.py [--points 1000000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flankcam.io import native, read_cloud, write_cloud  # noqa: E402
from flankcam.model import Cloud  # noqa: E402

TARGET = 1.5


def scan_points(n, seed=0):
    """A noisy wavy sheet, mm: z = 5 sin(x/15) cos(y/20) + N(0, 0.01)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-100.0, 100.0, n)
    y = rng.uniform(-50.0, 50.0, n)
    z = 5.0 * np.sin(x / 15.0) * np.cos(y / 20.0) + rng.normal(0.0, 0.01, n)
    return np.column_stack([x, y, z])


def best_times(readers, repeat):
    times = {name: [] for name in readers}
    results = {}
    for _ in range(repeat):
        for name, fn in readers.items():
            t0 = time.perf_counter()
            results[name] = fn()
            times[name].append(time.perf_counter() - t0)
    return {k: min(v) for k, v in times.items()}, results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    try:
        import pandas as pd
    except ImportError:
        sys.exit("bench_io: pandas is needed for the reference reader (pip install pandas)")

    pts = scan_points(args.points)
    print(f"bench_io: {args.points} points, best of {args.repeat}, {os.cpu_count()} cores")
    print(f"flankcam text parser: {native.status()}")
    with tempfile.TemporaryDirectory() as tmp:
        scanner = Path(tmp) / "scan.xyz"
        np.savetxt(scanner, pts, fmt="%.6f")
        own = Path(tmp) / "own.xyz"
        write_cloud(Cloud(pts), own)
        read_cloud(scanner)  # warm-up: loads (and on a first run compiles) the kernel
        verdicts = []
        for label, path in (("scanner %.6f", scanner), ("flankcam repr", own)):
            readers = {
                "flankcam": lambda p=path: read_cloud(p).points,
                "pandas": lambda p=path: pd.read_csv(
                    p, sep=" ", header=None, engine="c"
                ).to_numpy(),
                "loadtxt": lambda p=path: np.loadtxt(p),
            }
            best, res = best_times(readers, args.repeat)
            same = np.array_equal(res["flankcam"], res["loadtxt"])
            pandas_same = np.array_equal(res["pandas"], res["loadtxt"])
            ratio = best["flankcam"] / best["pandas"]
            size = path.stat().st_size / 1e6
            print(
                f"{label:14s} {size:6.1f} MB  flankcam {best['flankcam']:.3f} s  "
                f"pandas {best['pandas']:.3f} s  loadtxt {best['loadtxt']:.3f} s  "
                f"ratio flankcam/pandas {ratio:.2f}  (loadtxt/pandas "
                f"{best['loadtxt'] / best['pandas']:.2f})  values == loadtxt: flankcam {same}, "
                f"pandas {pandas_same}"
            )
            verdicts.append((label, ratio, same))
    ok = all(ratio <= TARGET and same for _, ratio, same in verdicts)
    shown = ", ".join(f"{label} {ratio:.2f}" for label, ratio, _ in verdicts)
    print(f"target (every file): ratio <= {TARGET}, values exact: "
          f"{'PASS' if ok else 'FAIL'} ({shown})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
