#!/usr/bin/env python3
"""What a new user waits for (issue 14): the README's `flankcam plan samples/twisted_wall.xyz
--tool-radius 6` with an empty numba cache (every kernel it uses is compiled), then again
(the kernels load from the cache); and `flankcam filter` of a 1M-point scan the same way (a
large cloud takes the kernels' two-thread variants, compiled on its first run).

Each run is a fresh process, as from a shell, with its own empty NUMBA_CACHE_DIR in a
temporary folder (the user's cache is not touched), on a copy of the sample. The large scan is
the twisted wall of samples/make_samples.py, 200 profiles × 4950 points, σ = 0.01 mm, written
as .xyz. Timings on a shared 2-core machine are noisy: compare runs of one session, and read
`load` (the 1-minute load average before each run) and the CPU seconds (user + system),
which the load moves less.

Run: python benchmarks/bench_first_run.py [--sample twisted_wall] [--skip-large]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))

from make_samples import profile_scan, twisted_wall  # noqa: E402


def run(args, cwd, cache):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "flankcam", *args], cwd=cwd, env=env,
                          capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        sys.exit(f"flankcam {' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip()}")
    files = sum(1 for _ in Path(cache).rglob("*.nbc")) if Path(cache).exists() else 0
    return seconds, cpu, load, files


def show(label, seconds, cpu, load, files):
    print(f"  {label:<24} {seconds:6.1f} s wall, {cpu:6.1f} s CPU   (load {load:4.2f}; "
          f"{files} compiled kernels cached)")


def first_and_second(args, cwd, cache):
    print(f"flankcam {' '.join(args)}  ({os.cpu_count()} cores)")
    show("first run, empty cache", *run(args, cwd, cache))
    show("second run", *run(args, cwd, cache))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sample", default="twisted_wall")
    ap.add_argument("--skip-large", action="store_true", help="skip the 1M-point filter")
    opts = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        shutil.copy(ROOT / "samples" / f"{opts.sample}.xyz", tmp)
        first_and_second(["plan", f"{opts.sample}.xyz", "--tool-radius", "6", "-q"], tmp,
                         tmp / "cache-plan")
        if opts.skip_large:
            return
        pts, _, _ = profile_scan(twisted_wall, 200, 4950, 0.01, np.random.default_rng(0))
        np.savetxt(tmp / "scan.xyz", pts, fmt="%.4f")
        time.sleep(2.5)  # a settled file is read mapped, as a user's scan is
        first_and_second(["filter", "scan.xyz", "-o", "filtered.xyz", "-q"], tmp,
                         tmp / "cache-filter")


if __name__ == "__main__":
    main()
