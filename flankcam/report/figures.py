"""The report's pictures as PNG bytes (matplotlib, Agg canvas: no display, no pyplot state).

* ``deviation`` — heat map of the signed deviation over (u, v): overcut red, undercut blue
  (diverging, centred on 0), the overcut tolerance drawn as a dashed contour and marked on the
  colour bar;
* ``along_u`` — per sample rule the min and max deviation along u, the tolerance, and the
  prediction-interval band of the measurement (paper §5) where it was computed;
* ``view3d`` — a static 3D view of the measured cloud, the rebuilt surface and the tool axes.

The PNGs carry no date or version, so they are byte-identical run to run.
"""

from __future__ import annotations

import io

import numpy as np

DPI = 100
_META = {"Software": None}


def _figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _png(fig):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata=_META)
    return buf.getvalue()


def deviation_png(dev, tol, title="Signed deviation (negative = overcut)", xlabel="u",
                  ylabel="v (rail a → rail b)", undercut_tol=None):
    """Heat map of ``dev.deviation`` (nu, nv) over (u, v), mm; tolerance ``tol`` marked, and the
    undercut tolerance (dotted) when it lies inside the colour range."""
    from matplotlib.colors import TwoSlopeNorm

    d = np.asarray(dev.deviation)
    span = max(float(np.nanmax(np.abs(d))), 1.5 * tol, 1e-6)
    fig = _figure(9.0, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    norm = TwoSlopeNorm(vmin=-span * 1000.0, vcenter=0.0, vmax=span * 1000.0)
    mesh = ax.pcolormesh(dev.u, dev.v, d.T * 1000.0, cmap="RdBu", shading="nearest", norm=norm)
    if np.nanmin(d) < -tol:
        ax.contour(dev.u, dev.v, d.T, levels=[-tol], colors="k", linestyles="--",
                   linewidths=1.2)
    bar = fig.colorbar(mesh, ax=ax, pad=0.02)
    bar.set_label("deviation, µm  (red: overcut, blue: undercut)")
    bar.ax.axhline(-tol * 1000.0, color="k", linestyle="--", linewidth=1.2)
    title = f"{title}; dashed: overcut tolerance −{tol * 1000:g} µm"
    if undercut_tol is not None and undercut_tol <= span:
        if np.nanmax(d) > undercut_tol:
            ax.contour(dev.u, dev.v, d.T, levels=[undercut_tol], colors="k", linestyles=":",
                       linewidths=1.2)
        bar.ax.axhline(undercut_tol * 1000.0, color="k", linestyle=":", linewidth=1.2)
        title += f"; dotted: undercut tolerance +{undercut_tol * 1000:g} µm"
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.14, top=0.9)  # tight_layout: 2× slower
    return _png(fig)


def along_u_png(dev, tol, band_u=None, band_half=None, xlabel="u (along the rails)",
                undercut_tol=None):
    """Max / min deviation per sample rule along u, tolerance lines, prediction band (the
    undercut tolerance drawn when the undercut reaches half of it)."""
    lo, hi = dev.per_rule()
    fig = _figure(9.0, 3.2)
    ax = fig.add_subplot(1, 1, 1)
    if band_u is not None and len(band_u):
        bu = np.asarray(band_u, dtype=float)
        bh = np.asarray(band_half, dtype=float) * 1000.0
        ok = np.isfinite(bh)
        ax.fill_between(bu[ok], -bh[ok], bh[ok], color="0.85", step="mid",
                        label="prediction interval (measurement band)")
    ax.plot(dev.u, hi * 1000.0, color="tab:blue", linewidth=1.3, label="max (undercut side)")
    ax.plot(dev.u, lo * 1000.0, color="tab:red", linewidth=1.3, label="min (overcut side)")
    ax.axhline(-tol * 1000.0, color="k", linestyle="--", linewidth=1.0,
               label=f"overcut tolerance −{tol * 1000:g} µm")
    if undercut_tol is not None and np.nanmax(hi) >= 0.5 * undercut_tol:
        ax.axhline(undercut_tol * 1000.0, color="k", linestyle=":", linewidth=1.0,
                   label=f"undercut tolerance +{undercut_tol * 1000:g} µm")
    ax.axhline(0.0, color="0.4", linewidth=0.6)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("deviation, µm")
    ax.set_title("Deviation along u (per sample rule: min and max along v)", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.16, top=0.9)
    return _png(fig)


def view3d_png(cloud_points, surface_grid, tips, axes, axis_length, max_points=2500,
               max_axes=40, title="Cloud, rebuilt surface and tool axes"):
    """Static 3D view: measured points, the surface grid (nu, nv, 3), tool-axis segments."""
    fig = _figure(7.0, 5.6)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    pts = np.asarray(cloud_points)
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    g = np.asarray(surface_grid)
    ax.plot_surface(g[..., 0], g[..., 1], g[..., 2], color="tab:orange", alpha=0.45,
                    linewidth=0, shade=True, rstride=1, cstride=1)
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=1.0, c="tab:blue", depthshade=False,
               label="measured points")
    tips = np.asarray(tips)
    axes = np.asarray(axes)
    if len(tips):
        pick = np.unique(np.linspace(0, len(tips) - 1, min(max_axes, len(tips))).astype(int))
        for i in pick:
            a, b = tips[i], tips[i] + axis_length * axes[i]
            ax.plot([a[0], b[0]], [a[1], b[1]], [a[2], b[2]], color="k", linewidth=0.8)
        ax.plot([], [], color="k", linewidth=0.8, label="tool axes (tip → flute top)")
    allp = np.vstack([pts, g.reshape(-1, 3)])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    # true proportions, except that a thin side is shown at least 1/5 of the longest
    ext = hi - lo
    ax.set_box_aspect(np.maximum(ext, 0.2 * max(float(np.max(ext)), 1e-3)))
    from matplotlib.ticker import MaxNLocator

    for axis, n in ((ax.xaxis, 7), (ax.yaxis, 3), (ax.zaxis, 5)):
        axis.set_major_locator(MaxNLocator(n))
    ax.set_xlabel("X, mm")
    ax.set_ylabel("Y, mm")
    ax.set_zlabel("Z, mm")
    ax.set_title(title, fontsize=10)
    ax.view_init(elev=22, azim=-68)
    ax.legend(fontsize=7, loc="upper left")
    fig.subplots_adjust(left=0.0, right=0.95, bottom=0.03, top=0.95)
    return _png(fig)


def part_png(points, faces, planned, title=None):
    """The whole part coloured by face (one colour each, pale) with the faces planned marked in
    red to orange, in program order: PNG bytes."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7.5, 5.2), dpi=110)
    ax = fig.add_subplot(projection="3d")
    faces = np.asarray(faces)
    rest = ~np.isin(faces, list(planned))
    step = max(1, int(rest.sum()) // 30000)
    cmap = plt.get_cmap("tab10")
    rp, rf = points[rest][::step], faces[rest][::step]
    colours = cmap((rf % 9) + 1)  # tab10's red (3) left for the faces planned
    colours[rf % 9 + 1 == 3] = cmap(0)
    ax.scatter(*rp.T, s=1.2, c=colours, alpha=0.5, linewidths=0)
    warm = plt.get_cmap("autumn")
    for k, f in enumerate(planned):
        fp = points[faces == f]
        fstep = max(1, len(fp) // 8000)
        colour = "#d62728" if k == 0 else warm(0.15 + 0.6 * k / max(1, len(planned) - 1))
        ax.scatter(*fp[::fstep].T, s=5.0, c=[colour], linewidths=0, depthshade=False,
                   zorder=10, label=f"face {f}, operation {k + 1}")
    ext = points.max(axis=0) - points.min(axis=0)
    ax.set_box_aspect(np.maximum(ext, 0.2 * max(float(np.max(ext)), 1e-3)))
    ax.set_xlabel("X, mm")
    ax.set_ylabel("Y, mm")
    ax.set_zlabel("Z, mm")
    ax.set_title(title or "the part by face (colours), the faces planned in red to orange",
                 fontsize=10)
    ax.view_init(elev=30, azim=-60)
    ax.legend(fontsize=7, loc="upper left", markerscale=4)
    fig.subplots_adjust(left=0.0, right=0.95, bottom=0.03, top=0.95)
    return _png(fig)


def render_pictures(result):
    """{"deviation", "along_u", "view3d"} PNG bytes for a PlanResult (and "part", the whole
    part by face, when the plan had the rest of a part as obstacles)."""
    rep = result.report
    tol = float(rep["overcut_tol_mm"])
    utol = rep.get("undercut_tol_mm")
    dev = result.deviation
    fallback = rep["machining"].get("kind", "").startswith("3-axis")
    labels = {}
    if fallback:
        labels = {"xlabel": "x (normalised over the face)", "ylabel": "y (normalised)"}
    out = {"deviation": deviation_png(dev, tol, undercut_tol=utol, **labels)}
    band = (rep["machining"].get("intervals") or {}).get("rules") or []
    bu = [r["u"] for r in band]
    bh = [np.nan if r["prediction_half_width_mm"] is None else r["prediction_half_width_mm"]
          for r in band]
    out["along_u"] = along_u_png(dev, tol, bu, bh,
                                 xlabel="x (normalised)" if fallback else "u (along the rails)",
                                 undercut_tol=utol)
    tp = result.toolpath
    cut = np.array([k == "cut" for k in tp.kinds])
    if result.patch is not None and not fallback:
        g = np.linspace(0.0, 1.0, 25)
        grid = result.patch.point(*np.meshgrid(g, g, indexing="ij"))
        length = float(tp.cutter.flute_length)
    else:
        grid = np.asarray(dev.points)
        grid = grid[:: max(1, grid.shape[0] // 25), :: max(1, grid.shape[1] // 25)]
        length = float(rep["tool"].get("flute_length_mm") or 10.0)
    out["view3d"] = view3d_png(result.cloud.points, grid, tp.tips[cut], tp.axes[cut], length)
    part = getattr(result, "part", None)
    if part is not None:
        out["part"] = part_png(part.points, part.faces, part.planned)
    return out
