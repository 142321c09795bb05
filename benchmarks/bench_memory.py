#!/usr/bin/env python3
"""Peak memory of a 5M-point scan through read + filter + recognize (issue 7: within 4 GB).

The scan: the twisted wall of samples/make_samples.py (as benchmarks/bench_filter.py), 200
profiles, σ = 0.01 mm noise, 1 % uniform outliers and 5 floating clusters, written to a
temporary ``.xyz`` with ``flankcam.io.write_cloud`` by one child process. A second child
(started from this small parent, so that its figure does not include a copy of the generator's
arrays) runs what ``flankcam recognize`` runs: ``read_cloud`` → ``filter_cloud`` →
``recognize``. The parent reports that child's peak resident set size (``ru_maxrss`` of
``os.wait4``); the child prints after each stage its peak RSS so far (``VmHWM``) and its RSS
(``VmRSS``): the stage during which the peak rises is the one that sets it.

Run: python benchmarks/bench_memory.py [--points 5000000] [--limit-gb 4]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
from pathlib import Path

def status():
    out = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, val = line.partition(":")
        if key in ("VmHWM", "VmRSS"):
            out[key] = int(val.split()[0]) / 1024.0  # MiB
    return out

path = sys.argv[1]
stages = []
def stage(name, fn):
    t0 = time.perf_counter()
    value = fn()
    dt = time.perf_counter() - t0
    s = status()
    stages.append({"stage": name, "seconds": dt, "peak_mib": s["VmHWM"],
                   "rss_after_mib": s["VmRSS"]})
    return value

stage("import", lambda: __import__("flankcam.recognize.recognition"))
from flankcam.io import read_cloud
from flankcam.filter import filter_cloud
from flankcam.recognize.recognition import recognize
cloud = stage("read_cloud", lambda: read_cloud(path))
n_in = len(cloud)
result = stage("filter_cloud", lambda: filter_cloud(cloud))
filtered = result.cloud
del cloud, result
rec = stage("recognize", lambda: recognize(filtered, require_tool_side=False))
p = rec.patches[0]
print(json.dumps({"n_input": n_in, "n_filtered": len(filtered), "ruled": bool(p.ruled),
                  "developable": bool(p.developable), "stages": stages}))
"""


MAKE = r"""
import sys
sys.path.insert(0, sys.argv[3])
from bench_memory import make_scan
print(make_scan(sys.argv[1], int(sys.argv[2])))
"""


def make_scan(path, points):
    sys.path.insert(0, str(ROOT / "samples"))
    sys.path.insert(0, str(ROOT))
    import numpy as np
    from make_samples import add_outliers, profile_scan, twisted_wall

    from flankcam.io import write_cloud
    from flankcam.model import Cloud

    rng = np.random.default_rng(1)
    per_profile = max(10, points // 200 - 50)
    surface, _, _ = profile_scan(twisted_wall, 200, per_profile, 0.01, rng)
    pts, _, _ = add_outliers(surface, 0.01, rng, clusters=5)
    write_cloud(Cloud(pts), path)
    return len(pts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=5_000_000)
    ap.add_argument("--limit-gb", type=float, default=4.0)
    ap.add_argument("--keep", metavar="FILE", help="write the scan here and keep it")
    args = ap.parse_args(argv)

    folder = tempfile.mkdtemp(prefix="flankcam-mem-")
    path = Path(args.keep) if args.keep else Path(folder) / "scan.xyz"
    t0 = time.perf_counter()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if not path.exists():
        made = subprocess.run([sys.executable, "-c", MAKE, str(path), str(args.points),
                               str(Path(__file__).parent)], capture_output=True, text=True,
                              env=env, check=True)
        n = int(made.stdout.split()[-1])
        print(f"scan: {n} points, {path.stat().st_size / 2**20:.0f} MiB .xyz, written in "
              f"{time.perf_counter() - t0:.1f} s")
    else:
        print(f"scan: {path} ({path.stat().st_size / 2**20:.0f} MiB), reused")
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=out,
                                stderr=err, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        proc.stdout, proc.stderr = out.read(), err.read()
    wall = time.perf_counter() - t0
    peak_mib = usage.ru_maxrss / 1024.0  # KiB on Linux
    if not args.keep:
        path.unlink()
        os.rmdir(folder)
    if proc.returncode != 0:
        print(proc.stderr)
        print(f"child failed with exit code {proc.returncode}")
        return 1
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"read {report['n_input']} points -> filtered {report['n_filtered']} -> recognized "
          f"(ruled {report['ruled']}, developable {report['developable']}) in {wall:.1f} s")
    print(f"{'stage':<14} {'seconds':>8} {'peak so far MiB':>16} {'RSS after MiB':>14}")
    for s in report["stages"]:
        print(f"{s['stage']:<14} {s['seconds']:>8.1f} {s['peak_mib']:>16.0f} "
              f"{s['rss_after_mib']:>14.0f}")
    limit_mib = args.limit_gb * 1024.0
    verdict = "within" if peak_mib <= limit_mib else "OVER"
    print(f"peak RSS of the whole run: {peak_mib:.0f} MiB ({peak_mib / 1024:.2f} GiB) — "
          f"{verdict} the {args.limit_gb:g} GiB target")
    return 0 if peak_mib <= limit_mib else 1


if __name__ == "__main__":
    sys.exit(main())
