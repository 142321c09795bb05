"""Figures for issue 4 (flank-milling tool positioning). Run: python benchmarks/bench_toolpath.py

Prints, for analytic patches (no recognition involved):
1. developable cone / general cylinder: envelope max |deviation| against 1 µm + chord tolerance;
2. non-developable twisted walls and cubic-rail blades, R = 6 mm: the spo / dpo / rails /
   optimized table, the optimized/spo ratio (target ≤ 1/3) and overcut against the tolerance;
3. envelope against per-position deviation (what a per-position check misses);
4. nlopt algorithm comparison on the same stations (SLSQP, MMA, COBYLA);
5. 500 stations optimised (target ≤ 5 s);
6. every case posted to every machine post and read back: the deviation on the great-circle
   model of the blocks (what the report used to say) and on the controller's own motion (what
   it says now), and the pole-crossing twisted wall end to end, unrefined and refined, measured
   on the machine's motion against the true surface;
7. issue 17: the strategy table of a taper-ball (R 3, 5° half-angle) next to the cylinder's
   (R 3) on the same patches — a cone of revolution drafted by the taper (the exact contact:
   target ≤ 1 µm + chord), the twisted walls and blades (target optimized ≤ 1/4 of spo).

``--only 7`` runs one section.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from flankcam.model import Cutter
from flankcam.toolpath.path import plan_toolpath
from flankcam.toolpath.strategies import optimized_lines

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import shapes  # noqa: E402  (tests/shapes.py: the analytic patches)

R = 6.0
CUTTER = Cutter(R, 50.0)
OVERCUT_TOL = 0.005
CHORD_TOL = 0.002
SAMPLES = (301, 31)


def developable(chord_tol):
    print(f"== 1. developable patches, strategy 'auto' (exact offset), R = {R} mm, "
          f"chord_tol = {chord_tol} mm")
    print(f"{'case':28s} {'stations':>8s} {'per-pos |dev|':>14s} {'envelope |dev|':>15s} "
          f"{'limit':>8s}  verdict")
    for patch in (shapes.cone_wall(), shapes.cylinder_wall()):
        _, rep = plan_toolpath(patch, CUTTER, "auto", chord_tol=chord_tol, samples=SAMPLES)
        env = rep["envelope"]["max_abs_mm"]
        limit = 0.001 + chord_tol
        print(f"{patch.source:28s} {rep['stations']:8d} {rep['per_position']['max_abs_mm']:14.2e} "
              f"{env:15.6f} {limit:8.4f}  {'PASS' if env <= limit else 'FAIL'}")


def cases():
    return [
        shapes.twisted_wall(length=100.0, height=30.0, shift=10.0),
        shapes.twisted_wall(length=40.0, height=30.0, shift=10.0),
        shapes.twisted_wall(length=60.0, height=40.0, shift=20.0),
        shapes.cubic_blade(height=40.0, twist=1.0),
        shapes.cubic_blade(height=40.0, twist=1.6),
        shapes.cubic_blade(height=25.0, twist=1.0),
    ]


def table():
    print(f"\n== 2. non-developable patches, R = {R} mm, overcut_tol = {OVERCUT_TOL} mm, "
          f"chord_tol = {CHORD_TOL} mm, envelope on a {SAMPLES[0]}×{SAMPLES[1]} (u, v) grid")
    print(f"{'case':28s} {'strategy':10s} {'stations':>8s} {'overcut':>9s} {'undercut':>9s} "
          f"{'max|dev|':>9s} {'time s':>7s}  nlopt codes")
    verdicts = []
    for patch in cases():
        rows = {}
        for name in ("spo", "dpo", "rails", "optimized"):
            t = time.perf_counter()
            _, rep = plan_toolpath(patch, CUTTER, name, overcut_tol=OVERCUT_TOL,
                                   chord_tol=CHORD_TOL, on_overcut="report", samples=SAMPLES)
            dt = time.perf_counter() - t
            e = rep["envelope"]
            rows[name] = e
            codes = rep.get("optimizer", {}).get("return_codes", "")
            codes = " ".join(f"{k}×{v}" for k, v in codes.items()) if codes else ""
            print(f"{patch.source:28s} {name:10s} {rep['stations']:8d} "
                  f"{e['max_overcut_mm']:9.5f} {e['max_undercut_mm']:9.5f} "
                  f"{e['max_abs_mm']:9.5f} {dt:7.2f}  {codes}")
        ratio = rows["optimized"]["max_abs_mm"] / rows["spo"]["max_abs_mm"]
        ok = ratio <= 1.0 / 3.0 and rows["optimized"]["max_overcut_mm"] <= OVERCUT_TOL
        verdicts.append(ok)
        print(f"{'':28s} optimized/spo = {ratio:.3f} (target ≤ 0.333), optimized overcut "
              f"{rows['optimized']['max_overcut_mm']:.5f} ≤ {OVERCUT_TOL}: "
              f"{'PASS' if ok else 'FAIL'}")
    print(f"all non-developable cases: {'PASS' if all(verdicts) else 'FAIL'} "
          f"({sum(verdicts)}/{len(verdicts)})")


def envelope_vs_position():
    print("\n== 3. envelope vs per-position deviation (spo, R = 6 mm)")
    print(f"{'case':28s} {'per-position max|dev|':>22s} {'envelope max|dev|':>18s}")
    for patch in (shapes.twisted_wall(length=40.0, shift=10.0), shapes.cubic_blade()):
        _, rep = plan_toolpath(patch, CUTTER, "spo", chord_tol=CHORD_TOL, on_overcut="report",
                               samples=SAMPLES)
        print(f"{patch.source:28s} {rep['per_position']['max_abs_mm']:22.2e} "
              f"{rep['envelope']['max_abs_mm']:18.5f}")


def algorithms(n):
    print(f"\n== 4. nlopt algorithms on the same {n} stations (cubic-rail blade, epigraph form)")
    print(f"{'algorithm':10s} {'time s':>8s} {'ms/station':>10s} {'evals/station':>13s} "
          f"{'worst obj mm':>12s} {'mean obj mm':>11s}  codes")
    patch = shapes.cubic_blade()
    u = np.linspace(0.0, 1.0, n)
    for algo, maxeval in (("LD_SLSQP", 300), ("LD_MMA", 300), ("LN_COBYLA", 3000)):
        t = time.perf_counter()
        lines = optimized_lines(patch, u, R, OVERCUT_TOL, algorithm=algo, maxeval=maxeval,
                                smooth=False)
        dt = time.perf_counter() - t
        o = lines.meta["optimizer"]
        codes = " ".join(f"{k}×{v}" for k, v in Counter(o["return_codes"]).items())
        print(f"{algo:10s} {dt:8.2f} {1000 * dt / n:10.1f} {np.mean(o['evaluations']):13.1f} "
              f"{max(o['objective_mm']):12.6f} {np.mean(o['objective_mm']):11.6f}  {codes}")


def speed():
    print("\n== 5. 500 stations optimised (LD_SLSQP, warm starts, smoothing pass; target ≤ 5 s)")
    for patch in (shapes.cubic_blade(), shapes.twisted_wall(length=40.0, shift=10.0)):
        u = np.linspace(0.0, 1.0, 500)
        t = time.perf_counter()
        lines = optimized_lines(patch, u, R, OVERCUT_TOL, chord_tol=None)
        dt = time.perf_counter() - t
        o = lines.meta["optimizer"]
        codes = " ".join(f"{k}×{v}" for k, v in Counter(o["return_codes"]).items())
        print(f"{patch.source:28s} {dt:6.2f} s  evals/station {np.mean(o['evaluations']):5.1f}"
              f"  smoothed {o['smoothed_stations']}  max pose jump {o['max_jump_mm']:.6f} mm "
              f"(spo geometry {o['max_seed_jump_mm']:.6f})  {codes}  "
              f"{'PASS' if dt <= 5.0 else 'FAIL'}")


def machine_motion():
    import tempfile

    from flankcam.plan import default_origin, plan
    from flankcam.post import parse_program, post_program
    from flankcam.toolpath.deviation import envelope_deviation, swept_distance

    posts = ("linuxcnc-xyzac-trt", "fanuc-30i-ac-trt", "fanuc-30i-vector",
             "sinumerik-840d-traori", "heidenhain-tnc640-tcpm")
    print("\n== 6. deviation on the machine's motion (optimized, overcut mm: great-circle model of "
          "the blocks / controller's motion)")
    print(f"{'case':28s} " + " ".join(f"{p[:22]:>22s}" for p in posts))
    import re

    for patch in cases():
        g = np.linspace(0.0, 1.0, 41)
        top = float(patch.point(g[:, None], g[None, :])[..., 2].max())
        # links as plan makes them: the part's top + clearance (5) + R
        tp, _ = plan_toolpath(patch, CUTTER, "optimized", overcut_tol=OVERCUT_TOL,
                              chord_tol=CHORD_TOL, samples=SAMPLES, safe_z=top + 5.0 + R)
        cells = []
        for post in posts:
            try:
                text = post_program(tp, post, origin=default_origin(patch))
            except Exception as exc:  # noqa: BLE001 - the table names what did not fit
                joint = re.search(r"joint (\w) would reach", str(exc))
                cells.append(f"{'refused: joint ' + joint.group(1) if joint else 'refused':>22s}")
                continue
            parsed = parse_program(text, post, origin=default_origin(patch), cutter=CUTTER)
            gc = envelope_deviation(patch, parsed.toolpath, nu=SAMPLES[0], nv=SAMPLES[1])
            mm = envelope_deviation(patch, parsed.motion(), nu=SAMPLES[0], nv=SAMPLES[1])
            cells.append(f"{gc.max_overcut:10.4f} / {mm.max_overcut:9.4f}")
        print(f"{patch.source:28s} " + " ".join(cells))

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
    import make_samples

    print("\nend to end on linuxcnc-xyzac-trt, R 6: the pole-crossing twisted wall (120 x 40 mm, "
          "30° twist, mean rule along C, σ 3 µm, flute 42; overcut mm against the true "
          "surface), then blade flanks (cubic rails, σ 3 µm)")
    with tempfile.TemporaryDirectory() as tmp:
        scan = Path(tmp) / "pole.xyz"
        surface = make_samples.pole_wall_scan(scan)
        u, v = np.meshgrid(np.linspace(0, 1, 241), np.linspace(0, 1, 41), indexing="ij")
        true = surface(u.ravel(), v.ravel())
        for label, lin_tol in (("unrefined blocks", 1e3), ("refined (lin_tol 0.002)", 0.002)):
            r = plan(scan, tool_radius=6.0, flute_length=42.0, tool_length=62.0, compare=False,
                     post_options={"lin_tol": lin_tol})
            parsed = parse_program(r.program, "linuxcnc-xyzac-trt", cutter=r.toolpath.cutter)
            gc = -min(0.0, float(swept_distance(true, parsed.toolpath).min()))
            mm = -min(0.0, float(swept_distance(true, parsed.motion()).min()))
            sing = r.report["machining"]["singular_axis"]
            print(f"  {label:26s} blocks {len(parsed.toolpath):4d}  great-circle model "
                  f"{gc:.4f}  machine motion {mm:.4f}  report {r.report['max_overcut_mm']:.4f}"
                  f"  closest to C {sing['closest_deg']:.3f}°")
        for height, flute in ((38.0, 45.0), (40.0, 45.0), (44.0, 48.0)):
            scan = Path(tmp) / f"blade{height:g}.xyz"
            make_samples.blade_scan(scan, height)
            r = plan(scan, tool_radius=6.0, flute_length=flute, compare=False)
            links = r.report["machining"]["links"]
            lateral = any(n.startswith("links from the tool side") for n in r.report["notes"])
            print(f"  blade {height:g} mm tall, flute {flute:g}: exit {r.exit_code}, overcut "
                  f"{r.report['max_overcut_mm']:.4f}, links "
                  f"{'lateral' if lateral else 'from above'}, closest rapid "
                  f"{links['closest_mm']:.2f} mm (clearance {links['clearance_mm']:g}), axial "
                  f"{links['axial_closest_mm']:.3f} mm, gouge {links['gouge']}")


TAPER = Cutter(3.0, 50.0, shape="taper-ball", taper_deg=5.0)
CYLINDER_3 = Cutter(3.0, 50.0)


def tapered():
    import oracles  # tests/oracles.py: the taper-ball as the points within R of its core cone

    tip = -TAPER.side_height  # the rule's foot on the ball's tangent circle (the default)
    print(f"\n== 7. issue 17: taper-ball R {TAPER.radius:g} mm, {TAPER.taper_deg:g}° half-angle "
          f"(tip_offset {tip:.3f} mm) next to the cylinder R {CYLINDER_3.radius:g} mm; "
          f"overcut_tol {OVERCUT_TOL}, chord_tol {CHORD_TOL} mm; envelope mm on a "
          f"{SAMPLES[0]}×{SAMPLES[1]} grid")
    patch, exact = shapes.drafted_cone(draft_deg=TAPER.taper_deg)
    print(f"{patch.source} (developable, draft = taper), strategy auto:")
    for cut in (CYLINDER_3, TAPER):
        tp, rep = plan_toolpath(patch, cut, "auto", chord_tol=CHORD_TOL, samples=SAMPLES)
        env = rep["envelope"]
        line = (f"  {cut.shape:11s} stations {rep['stations']:4d}  overcut "
                f"{env['max_overcut_mm']:.6f}  undercut {env['max_undercut_mm']:.6f}")
        if cut.taper:
            th, z = np.meshgrid(np.radians(np.linspace(-50, 50, 201)), np.linspace(0, 25, 26),
                                indexing="ij")
            tips, axes = oracles.cut_motion(tp, steps=20)
            gap = oracles.taper_ball_gap(exact(th.ravel(), z.ravel()), tips, axes,
                                         cut.radius, cut.taper)
            cut_axes = tp.axes[[k == "cut" for k in tp.kinds]]
            tilt = np.degrees(np.arccos(np.clip(cut_axes[:, 2], -1, 1))).max()
            line += (f"  | oracle |dev| {np.abs(gap).max():.6f} ≤ {0.001 + CHORD_TOL:.4f}: "
                     f"{'PASS' if np.abs(gap).max() <= 0.001 + CHORD_TOL else 'FAIL'}, "
                     f"axis tilt ≤ {tilt:.1e}°")
        print(line)
    head = (f"{'case':28s} {'strategy':10s} | {'cylinder R3: over':>17s} {'under':>8s} "
            f"{'max':>8s} | {'taper-ball R3 5°: over':>22s} {'under':>8s} {'max':>8s} "
            f"{'time s':>6s}")
    print(head)
    verdicts = []
    for patch in cases():
        rows = {}
        for name in ("spo", "dpo", "rails", "optimized"):
            cells = []
            for cut in (CYLINDER_3, TAPER):
                t = time.perf_counter()
                _, rep = plan_toolpath(patch, cut, name, overcut_tol=OVERCUT_TOL,
                                       chord_tol=CHORD_TOL, on_overcut="report",
                                       samples=SAMPLES)
                dt = time.perf_counter() - t
                e = rep["envelope"]
                rows[cut.shape, name] = e
                cells.append(f"{e['max_overcut_mm']:9.5f} {e['max_undercut_mm']:8.5f} "
                             f"{e['max_abs_mm']:8.5f}")
            print(f"{patch.source:28s} {name:10s} | {cells[0]:>35s} | {cells[1]:>40s} "
                  f"{dt:6.2f}")
        out = []
        for shape in ("flat", "taper-ball"):
            ratio = rows[shape, "optimized"]["max_abs_mm"] / rows[shape, "spo"]["max_abs_mm"]
            over = rows[shape, "optimized"]["max_overcut_mm"]
            out.append(f"{shape} optimized/spo {ratio:.3f}, overcut {over:.5f}")
            if shape == "taper-ball":
                verdicts.append(ratio <= 0.25 and over <= OVERCUT_TOL + 1e-6)
        print(f"{'':28s} {'; '.join(out)}: {'PASS' if verdicts[-1] else 'FAIL'} "
              f"(taper: ratio ≤ 0.25, overcut ≤ {OVERCUT_TOL})")
    print(f"taper-ball, all non-developable cases: {'PASS' if all(verdicts) else 'FAIL'} "
          f"({sum(verdicts)}/{len(verdicts)})")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algorithm-stations", type=int, default=6,
                    help="stations for the algorithm comparison (MMA is slow: ~3 s each)")
    ap.add_argument("--only", type=int, choices=range(1, 8), help="run one section")
    args = ap.parse_args()
    t = time.perf_counter()
    sections = {1: lambda: developable(CHORD_TOL), 2: table, 3: envelope_vs_position,
                4: lambda: algorithms(args.algorithm_stations), 5: speed, 6: machine_motion,
                7: tapered}
    for k, run in sections.items():
        if args.only in (None, k):
            run()
    print(f"\ntotal {time.perf_counter() - t:.1f} s")


if __name__ == "__main__":
    main()
