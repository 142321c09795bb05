#!/usr/bin/env python3
"""Make the bundled sample scans (and, for the benchmarks, big ones of the same parts).

Both parts are scanned as a laser line scanner does: horizontal profiles (constant Z), each a
row of points along the wall, with Gaussian noise σ on every coordinate. Run from anywhere:

    python samples/make_samples.py            # rewrites samples/*.xyz

The generator is deterministic (fixed seeds); the files it writes are committed.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def twisted_wall(u, v, length=120.0, height=40.0, lean=8.0, wave=5.0):
    """Twisted (non-developable) ruled wall S(u, v) = (1 − v)·a(u) + v·b(u), mm.

    a(u) = (L·u, 0, 0) on the floor; b(u) = (L·u + w·sin(πu), lean·(u − ½), H) on top: the
    top rail leans from −lean/2 to +lean/2 in Y, so the rules twist along the wall
    (det[a′, b − a, b′] = −L·lean·H ≠ 0).
    """
    a = np.stack([length * u, np.zeros_like(u), np.zeros_like(u)], axis=-1)
    b = np.stack(
        [length * u + wave * np.sin(np.pi * u), lean * (u - 0.5), np.full_like(u, height)],
        axis=-1,
    )
    return (1.0 - v)[..., None] * a + v[..., None] * b


def drafted_cone(u, v, radius=50.0, height=30.0, draft_deg=5.0, sweep_deg=90.0):
    """Drafted conical (developable) wall: a 90° sector of a cone, 5° draft, mm.

    a(u) = bottom circle of radius R at z = 0, b(u) = top circle of radius R − H·tan(draft) at
    z = H, both at angle φ = sweep·u: every rule runs through the apex.
    """
    phi = np.radians(sweep_deg) * u
    top = radius - height * np.tan(np.radians(draft_deg))
    a = np.stack([radius * np.cos(phi), radius * np.sin(phi), np.zeros_like(u)], axis=-1)
    b = np.stack([top * np.cos(phi), top * np.sin(phi), np.full_like(u, height)], axis=-1)
    return (1.0 - v)[..., None] * a + v[..., None] * b


def pole_wall(u, v, length=120.0, height=40.0, twist_deg=30.0, lean=0.5):
    """Twisted wall fixtured with its mean rule along +Z (the C axis of a table-table machine):
    the rules turn from −twist/2 to +twist/2 about X, and the top rail is shifted ``lean`` mm
    in X, so the tool axis passes about lean/height rad from the C axis at mid-wall, mm.

    a(u) = (L·u − L/2, 0, 0); b(u) = a(u) + (lean, H·sin φ(u), H·cos φ(u)), φ = twist·(u − ½).
    """
    phi = np.radians(twist_deg) * (u - 0.5)
    a = np.stack([length * u - 0.5 * length, np.zeros_like(u), np.zeros_like(u)], axis=-1)
    b = a + np.stack([np.full_like(u, lean), height * np.sin(phi), height * np.cos(phi)],
                     axis=-1)
    return (1.0 - v)[..., None] * a + v[..., None] * b


def pole_wall_scan(path, sigma=0.003, seed=20093, **shape):
    """Write a profile scan of :func:`pole_wall` with normals (tool side −Y) to ``path``."""
    rng = np.random.default_rng(seed)

    def surface(u, v):
        return pole_wall(u, v, **shape)

    pts, u, v = profile_scan(surface, 41, 121, sigma, rng)
    normals = surface_normals(surface, u, v, toward=(0.0, -1.0, 0.0))
    write_xyz(path, np.hstack([pts, normals]),
              ["flankcam test part: twisted wall, mean rule along +Z (pole crossing)",
               f"noise sigma {sigma} mm; x y z nx ny nz, normals to the tool side (-Y)"])
    return surface


def blade(u, v, height=40.0, twist=1.6):
    """Blade flank between two cubic Bézier rails (hub at z = 0, tip at z = ``height``) whose
    stagger twists the rules (non-developable); machined from its +Y side, mm."""
    hub = np.array([[0.0, 0.0, 0.0], [22.0, 9.0, 0.0], [48.0, 10.0, 0.0], [72.0, 0.0, 0.0]])
    tip = np.array([[4.0, -5.0, 0.0], [25.0, 6.0, 0.0], [50.0, 9.0, 0.0], [70.0, 3.0, 0.0]])
    tip = hub + twist * (tip - hub)
    tip[:, 2] = height
    uu = np.asarray(u, dtype=np.float64)[..., None]
    basis = [(1 - uu) ** 3, 3 * uu * (1 - uu) ** 2, 3 * uu**2 * (1 - uu), uu**3]
    a = sum(b * hub[k] for k, b in enumerate(basis))
    b = sum(b * tip[k] for k, b in enumerate(basis))
    return (1.0 - v)[..., None] * a + v[..., None] * b


def blade_scan(path, height=40.0, sigma=0.003, seed=20094):
    """Write a profile scan of :func:`blade` with normals (tool side +Y) to ``path``."""
    rng = np.random.default_rng(seed)

    def surface(u, v):
        return blade(u, v, height=height)

    pts, u, v = profile_scan(surface, int(height) + 1, 121, sigma, rng)
    normals = surface_normals(surface, u, v, toward=(0.0, 1.0, 0.0))
    write_xyz(path, np.hstack([pts, normals]),
              [f"flankcam test part: twisted blade flank, cubic rails, {height:g} mm tall",
               f"noise sigma {sigma} mm; x y z nx ny nz, normals to the tool side (+Y)"])
    return surface


def surface_normals(surface, u, v, toward, h=1e-6):
    """Unit normals S_u × S_v of ``surface`` at (u, v), flipped to the side of ``toward``."""
    su = (surface(u + h, v) - surface(u - h, v)) / (2 * h)
    sv = (surface(u, v + h) - surface(u, v - h)) / (2 * h)
    n = np.cross(su, sv)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    flip = np.einsum("ij,j->i", n, np.asarray(toward, dtype=np.float64)) < 0
    n[flip] *= -1.0
    return n


def profile_scan(surface, profiles, per_profile, sigma, rng, jitter=0.3):
    """Points of horizontal profiles v = i/(profiles − 1), u jittered along each profile."""
    v = np.repeat(np.linspace(0.0, 1.0, profiles), per_profile)
    base = np.tile(np.linspace(0.0, 1.0, per_profile), profiles)
    step = 1.0 / max(per_profile - 1, 1)
    u = np.clip(base + rng.uniform(-jitter, jitter, base.shape) * step, 0.0, 1.0)
    pts = surface(u, v)
    return pts + rng.normal(0.0, sigma, pts.shape), u, v


def add_outliers(points, fraction, rng, margin=10.0, clusters=0, cluster_sizes=(5, 30)):
    """Append uniform outliers in the padded bounding box and small floating clusters.

    Returns
    -------
    points : (n + k, 3) float
    is_noise : (n + k,) bool
        True for every added point.
    cluster_id : (n + k,) int
        −1 except for points of a floating cluster.
    """
    lo = points.min(axis=0) - margin
    hi = points.max(axis=0) + margin
    n_out = int(round(fraction * len(points)))
    outliers = rng.uniform(lo, hi, (n_out, 3))
    blobs, ids = [], []
    span = hi - lo
    for c in range(clusters):
        size = int(rng.integers(cluster_sizes[0], cluster_sizes[1] + 1))
        # a clump 0.5 mm across, floating well off the part (≥ 4 mm from its bounding box)
        side = rng.integers(0, 3)
        centre = lo + rng.uniform(0.2, 0.8, 3) * span
        centre[side] = hi[side] - 2.0 if c % 2 else lo[side] + 2.0
        blobs.append(centre + rng.normal(0.0, 0.15, (size, 3)))
        ids.append(np.full(size, c))
    added = np.concatenate([outliers] + blobs) if blobs else outliers
    cluster_id = np.concatenate(
        [np.full(len(points) + n_out, -1)] + ids if ids else [np.full(len(points) + n_out, -1)]
    )
    is_noise = np.r_[np.zeros(len(points), bool), np.ones(len(added), bool)]
    return np.concatenate([points, added]), is_noise, cluster_id


def write_xyz(path, points, header):
    with open(path, "w", encoding="ascii") as fh:
        fh.write("".join(f"# {line}\n" for line in header))
        np.savetxt(fh, points, fmt="%.4f")


def main(out=HERE):
    out = Path(out)
    rng = np.random.default_rng(20091)
    wall, u, v = profile_scan(twisted_wall, 41, 121, 0.02, rng)
    # the scanner's normals point out of the material: the wall is machined from its -Y side
    normals = surface_normals(twisted_wall, u, v, toward=(0.0, -1.0, 0.0))
    wall, is_noise, _ = add_outliers(wall, 0.01, rng, clusters=2)
    junk = rng.normal(size=(is_noise.sum(), 3))
    normals = np.vstack([normals, junk / np.linalg.norm(junk, axis=1, keepdims=True)])
    write_xyz(
        out / "twisted_wall.xyz",
        np.hstack([wall, normals]),
        [
            "flankcam sample: twisted (non-developable) ruled wall, 120 x 40 mm, lean 8 mm",
            "41 horizontal scan profiles x 121 points, noise sigma 0.02 mm,",
            "1 % uniform outliers in the bounding box + 10 mm, 2 floating clusters",
            "x y z in mm, nx ny nz: scanner normals out of the material (tool side -Y)",
        ],
    )
    rng = np.random.default_rng(20092)
    cone, _, _ = profile_scan(drafted_cone, 31, 101, 0.01, rng)
    write_xyz(
        out / "drafted_cone.xyz",
        cone,
        [
            "flankcam sample: drafted conical (developable) wall, R 50 mm, H 30 mm, draft 5 deg",
            "90 deg sector, 31 horizontal scan profiles x 101 points, noise sigma 0.01 mm",
            "x y z in mm",
        ],
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
