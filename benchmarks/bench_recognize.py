#!/usr/bin/env python3
"""Recognition figures for issue 3: accuracy against ground truth, verdicts, and speed.

    python benchmarks/bench_recognize.py            # full table + 1M-point timing
    python benchmarks/bench_recognize.py --quick    # fewer points, no 1M run
    python benchmarks/bench_recognize.py --only-1m  # the 1M-point timing alone
    python benchmarks/bench_recognize.py --only-part1 --points 200000   # scan density

Part 1 — every ground-truth face of ``tests/synthetic.py`` sampled three ways
(unorganised + random rotation/translation; axis-aligned scan profiles z = c; angled profiles
+ random rotation/translation), Gaussian noise σ per axis. Columns: points, method used,
verdicts (truth in brackets), rebuilt-vs-true surface RMS and max in units of σ (targets
≤ 0.5 and ≤ 3 + 1 µm/σ), worst rule-direction error (rad, target ≤ 1e-3) and, for the
non-developable faces, its Cramér–Rao bound for that cloud's sampling, the residual RMS
of the ruled fit and of the free bicubic model (in σ), the F-test p-value, time, and the
row's verdict: ok, MISS (verdict or surface), MISS(dir) (a rule beyond 1e-3) or MISS(bound)
(beyond 1e-3 where the Cramér–Rao bound itself is above it).
Part 2 — the rule directions of the non-developable faces against σ and the number of points,
next to their Cramér–Rao bound (the error is statistical: it sits at the bound and falls as
σ/√n; at σ = 10 µm and 20 000 points no unbiased fit reaches 1e-3 on the worst rule).
Part 3 — a 1M-point unorganised scan of a twisted wall: filter (paper §3) + recognition.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# isort: off
import flankcam  # noqa: F401  (first: one BLAS thread, flankcam/__init__.py, before numpy loads)
# isort: on
import numpy as np

from flankcam.recognize.recognition import recognize

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import synthetic as S  # noqa: E402  (tests/synthetic.py: the ground-truth faces)


def sample(face, mode, sigma, n, rng):
    rot, shift = S.random_rotation(rng), rng.uniform(-400.0, 400.0, 3)
    moved = face if mode == "axis" else face.transformed(rot, shift)
    if mode == "unorganised+rot":
        return moved, S.sample_unorganised(moved, n, sigma, rng)
    if mode == "axis":
        return moved, S.sample_profiles(moved, (0.0, 0.0, 1.0), 60, n // 60, sigma, rng)
    return moved, S.sample_profiles(moved, rot @ np.array([0.3, -0.2, 1.0]), 60, n // 60,
                                    sigma, rng)


def row(face, mode, sigma, n, rng):
    moved, cloud = sample(face, mode, sigma, n, rng)
    verdict_dir = "MISS"
    t = time.perf_counter()
    rec = recognize(cloud, require_tool_side=False, seed=1)
    dt = time.perf_counter() - t
    p = rec.patches[0]
    rt = p.statistics["ruled_test"]
    ok = (p.ruled == face.ruled and p.developable == face.developable)
    if face.ruled:
        rms, worst = S.surface_error(moved, p)
        rd = S.rule_direction_error(moved, p)
        ok = ok and rms <= 0.5 * sigma and worst <= 3.0 * sigma + 1e-3
        bound = f"{'-':>8s}"
        limit = None
        if not face.developable:  # Cramér–Rao bound of the rule error for this very sampling
            uv = S.true_parameters(moved, cloud.points)
            b = S.rule_direction_bound(moved, len(cloud), sigma, params=uv)
            bound = f"{b['median_max']:8.1e}"
            limit = b["median_max"]
        if rd > DIRECTION_TARGET:
            # beyond the target: a plain miss, unless no unbiased fit reaches it here either
            verdict_dir = "MISS(bound)" if limit is not None and limit > DIRECTION_TARGET \
                else "MISS(dir)"
            ok = False
        err = f"{rms / sigma:7.3f} {worst / sigma:7.3f} {rd:9.1e} {bound}"
    else:  # no true rules: the rebuilt patch is only the best ruled approximation
        err = f"{'-':>7s} {'-':>7s} {'-':>9s} {'-':>8s}"
    return (f"{face.name:17s} {mode:16s} {len(cloud):6d} {rec.method:11s} "
            f"{_yn(p.ruled)}({_yn(face.ruled)})  {_yn(p.developable)}({_yn(face.developable)})  "
            f"{err} {rt['ruled_rms'] / sigma:8.2f} {rt['free_rms'] / sigma:8.2f} "
            f"{rt['p_value']:8.2g} {dt:6.2f}  {'ok' if ok else verdict_dir}")


#: Issue 3: every rebuilt rule within 1e-3 rad of the true one.
DIRECTION_TARGET = 1e-3


def _yn(b):
    return "y" if b else "n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only-1m", action="store_true", help="run part 3 only")
    ap.add_argument("--points", type=int, help="points per cloud in part 1 (default 20000)")
    ap.add_argument("--sigma", type=float, default=0.01, help="noise σ of part 1, mm")
    ap.add_argument("--only-part1", action="store_true", help="run part 1 only")
    args = ap.parse_args()
    if args.only_1m:
        return part3()
    rng = np.random.default_rng(2026)
    sigma = args.sigma
    n = args.points or (6000 if args.quick else 20000)
    print(f"Part 1: σ = {sigma} mm, ~{n} points per cloud (profiles: 60 planes)")
    print("true-surface RMS/max in σ, worst rule direction (rad) and, for a non-developable "
          "face, its Cramér–Rao bound for this sampling\n(median of the worst of 21 rules, cubic "
          "rails; Part 2); fit = ruled-fit RMS/σ, free = free bicubic RMS/σ, p = ruled F-test")
    print(f"{'face':17s} {'sampling':16s} {'points':>6s} {'method':11s} ruled  devel.  "
          f"{'RMS/σ':>7s} {'max/σ':>7s} {'rule dir':>9s} {'bound':>8s} {'fit':>8s} {'free':>8s} "
          f"{'p':>8s} {'time s':>6s}")
    for face in S.ruled_cases() + S.non_ruled_cases():
        for mode in ("unorganised+rot", "axis", "angled+rot"):
            print(row(face, mode, sigma, n, rng), flush=True)

    if args.only_part1:
        return 0
    print("\nPart 2: worst rule-direction error (rad) of the non-developable faces, unorganised "
          "+ rotation, against σ and the number of points, next to its Cramér–Rao bound\n"
          "(synthetic.rule_direction_bound: median and 90th percentile of the worst of 21 rules "
          "for any unbiased fit) with cubic rails and with the degree the fit chose")
    sizes = [(0.01, n), (0.005, n), (0.002, n)]
    if not args.quick:
        sizes.append((0.01, 10 * n))
    print(f"{'face':17s} {'σ mm':>6s} {'points':>7s} {'measured':>9s} {'cubic: median':>14s} "
          f"{'p90':>8s} {'rails':>6s} {'median':>8s} {'p90':>8s}")
    bounds = {}
    for face in (S.twisted_wall(), S.blade()):
        for s, m in sizes:
            moved, cloud = sample(face, "unorganised+rot", s, m, rng)
            p = recognize(cloud, require_tool_side=False, seed=1).patches[0]
            fitted = p.statistics["rails"]["fitted"]
            deg = max(int(fitted[k].split()[-1]) for k in "ab") if all(
                fitted[k].startswith("bezier") for k in "ab") else None
            cells = []
            for d in (3, deg):
                if d is None:
                    cells.append(f"{'-':>8s} {'-':>8s}")
                    continue
                if (face.name, d) not in bounds:  # the bound scales as σ/√n
                    bounds[face.name, d] = S.rule_direction_bound(face, 1, 1.0, degree=d)
                b, k = bounds[face.name, d], s / np.sqrt(m)
                cells.append(f"{b['median_max'] * k:8.1e} {b['p90_max'] * k:8.1e}")
            print(f"{face.name:17s} {s:6g} {m:7d} {S.rule_direction_error(moved, p):9.1e} "
                  f"{cells[0]:>23s} {deg if deg else '-':>6} {cells[1]}", flush=True)

    if not args.quick:
        part3()


def part3():
    from flankcam.filter import filter_cloud

    print("\nPart 3: 1,000,000-point unorganised scan of a 120 × 40 mm twisted wall, σ = 0.01 mm")
    face = S.twisted_wall(length=120.0, height=40.0)
    cloud = S.sample_unorganised(face, 1_000_000, 0.01, np.random.default_rng(0))
    t0 = time.perf_counter()
    kept = filter_cloud(cloud, seed=0).cloud
    t1 = time.perf_counter()
    rec = recognize(kept, require_tool_side=False, seed=0)
    t2 = time.perf_counter()
    p = rec.patches[0]
    rms, worst = S.surface_error(face, p)
    print(f"filter {t1 - t0:.2f} s ({len(cloud)} -> {len(kept)} points), recognition "
          f"{t2 - t1:.2f} s, total {t2 - t0:.2f} s (target ≤ 5 s)")
    print(f"verdicts ruled={p.ruled} developable={p.developable}; rebuilt vs true RMS "
          f"{rms * 1000:.2f} µm, max {worst * 1000:.2f} µm")
    print("recognition steps (s): " + ", ".join(f"{k} {v:.2f}" for k, v in rec.timings.items()))


if __name__ == "__main__":
    main()
