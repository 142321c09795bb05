#!/usr/bin/env python3
"""Benchmark of `flankcam plan` end to end (issue 6's targets).

1. Each bundled sample (samples/*.xyz): ``python -m flankcam plan SAMPLE --tool-radius 6`` as a
   user runs it (a fresh process: interpreter start, imports, every stage, every file written);
   best wall-clock of ``--repeat`` runs (target ≤ 3 s), then the stage times of one in-process
   run, the verdict, and ``flankcam verify`` on the program against plan's figures.
2. A 1M-point raw scan: the twisted wall of samples/make_samples.py (200 horizontal profiles,
   σ = 0.01 mm, 1 % uniform outliers + 5 floating clusters, as benchmarks/bench_filter.py)
   written as an .xyz file, planned the same way (best of ≤ 2 runs; target ≤ 15 s), with its
   stage times. Timings on a shared 2-core machine are noisy: compare runs of one session.

Run: python benchmarks/bench_plan.py [--points 1000000] [--repeat 3] [--skip-large]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))
sys.path.insert(0, str(ROOT))

from make_samples import add_outliers, profile_scan, twisted_wall, write_xyz  # noqa: E402

from flankcam import plan as planning  # noqa: E402


def cli(args, cwd):
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "flankcam", *args], cwd=cwd,
                          capture_output=True, text=True)
    return time.perf_counter() - t0, proc


def stage_times(cloud, extra):
    """One in-process plan + write: the seconds per stage."""
    t0 = time.perf_counter()
    result = planning.plan(cloud, tool_radius=6.0, **extra)
    t1 = time.perf_counter()
    planning.write_plan(result, planning.output_paths(cloud, planning.DEFAULT_POST))
    t2 = time.perf_counter()
    times = {k[:-2]: v for k, v in result.timings.items() if k != "total_s"}
    times["report+write"] = t2 - t1
    times["total"] = t2 - t0
    return result, times


def fmt_times(times):
    return ", ".join(f"{k} {v:.3f} s" for k, v in times.items())


def bench_file(path, repeat, cli_extra=(), lib_extra=None):
    folder = path.parent
    best, proc = np.inf, None
    for _ in range(repeat):
        dt, proc = cli(["plan", path.name, "--tool-radius", "6", "-q", *cli_extra], folder)
        if proc.returncode not in (0, 4):
            print(f"  plan failed (exit {proc.returncode}): {proc.stderr.strip()}")
            return None
        best = min(best, dt)
    first_json = (folder / f"{path.stem}.report.json").read_bytes()
    first_prog = (folder / f"{path.stem}.ngc").read_bytes()
    report = json.loads(first_json)
    result, times = stage_times(path, lib_extra or {})
    dt, vproc = cli(["verify", f"{path.stem}.ngc", "--post", planning.DEFAULT_POST,
                     "--surface", f"{path.stem}.surface.json", "--tool-radius", "6", "--json"],
                    folder)
    ver = json.loads(vproc.stdout)
    print(f"  flankcam plan (fresh process, best of {repeat}): {best:.2f} s, exit "
          f"{proc.returncode} — {report['verdict']}")
    print(f"  points {report['part']['points_read']} read, {report['part']['points_fitted']} "
          f"fitted; ruled {report['recognition']['ruled']}, developable "
          f"{report['recognition']['developable']}; strategy {report['machining']['strategy']}, "
          f"{report['machining']['stations']} stations")
    print(f"  max overcut {report['max_overcut_mm']:.6f} mm, max undercut "
          f"{report['max_undercut_mm']:.6f} mm (tolerances: overcut {report['overcut_tol_mm']} "
          f"mm, undercut {report['undercut_tol_mm']} mm)")
    comp = [c for c in report["machining"]["comparison"] if not c.get("error")]
    print("  strategy table (planned paths; overcut / undercut vs the rebuilt surface, then with "
          "the band): " + ", ".join(
              f"{c['strategy']}{'*' if c['chosen'] else ''} {c['max_overcut_mm']:.4f}/"
              f"{c['max_undercut_mm']:.4f} ({c['max_overcut_with_band_mm']:.4f}/"
              f"{c['max_undercut_with_band_mm']:.4f})" for c in comp))
    print(f"  stage times (in-process run): {fmt_times(times)}")
    print(f"  verify ({dt:.2f} s): max overcut {ver['max_overcut_mm']:.6f} mm, max undercut "
          f"{ver['max_undercut_mm']:.6f} mm; |Δ| = "
          f"{abs(ver['max_overcut_mm'] - report['max_overcut_mm']) * 1000:.4f} / "
          f"{abs(ver['max_undercut_mm'] - report['max_undercut_mm']) * 1000:.4f} µm; exit "
          f"{vproc.returncode} (plan {proc.returncode})")
    cli(["plan", path.name, "--tool-radius", "6", "-q", *cli_extra], folder)
    same = (first_json == (folder / f"{path.stem}.report.json").read_bytes()
            and first_prog == (folder / f"{path.stem}.ngc").read_bytes())
    print(f"  deterministic (program and report JSON byte-identical on a rerun): {same}")
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-large", action="store_true")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name in ("twisted_wall.xyz", "drafted_cone.xyz"):
            shutil.copy(ROOT / "samples" / name, tmp / name)
            print(f"sample {name} (target ≤ 3 s):")
            bench_file(tmp / name, args.repeat)
        if args.skip_large:
            return 0
        rng = np.random.default_rng(1)
        per_profile = max(10, args.points // 200 - 50)
        surface, _, _ = profile_scan(twisted_wall, 200, per_profile, 0.01, rng)
        points, _, _ = add_outliers(surface, 0.01, rng, clusters=5)
        big = tmp / "scan_1m.xyz"
        write_xyz(big, points, ["twisted wall, 200 profiles, sigma 0.01 mm, 1 % outliers"])
        mb = big.stat().st_size / 1e6
        print(f"raw scan {big.name}: {len(points)} points, {mb:.1f} MB (target ≤ 15 s):")
        # no normals in this raw scan: the tool side (-Y) is given as a viewpoint
        bench_file(big, min(2, args.repeat), ("--viewpoint", "60,-200,20"),
                   {"viewpoint": (60.0, -200.0, 20.0)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
