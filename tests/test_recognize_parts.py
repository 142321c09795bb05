"""Recognition of the blade flanks of the impeller sector (samples/parts.py) against the
generator's exact rules: each flank's points by the generator's labels, as they are and as
the planner filters them (flankcam.filter.screen_and_filter).

A blade flank is twisted little enough that a second family of lines, oblique to the rules,
fits its points within the noise; recognition must return the rules (hub → tip), not that
family, whose end rules shrink to corners of the face and whose rails cross."""

import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from flankcam.filter import screen_and_filter
from flankcam.model import Cloud
from flankcam.recognize.recognition import recognize

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
import parts  # noqa: E402

FLANKS = [f"blade {j} {side}" for j in (1, 2, 3) for side in ("pressure side", "suction side")]


@cache
def impeller():
    return parts.impeller_sector()


def true_rules(surface, points, n_u=801):
    """The generator's rule nearest each of ``points`` (the rule whose line passes closest):
    its unit direction (hub → tip) and its length, mm."""
    u = np.linspace(0.0, 1.0, n_u)
    hub, tip = surface(u, np.zeros(n_u)), surface(u, np.ones(n_u))
    along = tip - hub
    length = np.linalg.norm(along, axis=1)
    d = along / length[:, None]
    rel = points[:, None, :] - hub[None]
    off = rel - np.einsum("puj,uj->pu", rel, d)[..., None] * d[None]
    k = np.argmin(np.linalg.norm(off, axis=2), axis=1)
    return d[k], length[k]


def rule_errors(face, patch, n=21):
    """Per fitted rule u = 0 … 1: angle to the true rule through its midpoint (deg, from the
    rule as oriented a → b against hub → tip) and fitted minus true length (mm)."""
    a, b = patch.rule(np.linspace(0.0, 1.0, n))
    length = np.linalg.norm(b - a, axis=1)
    d = (b - a) / length[:, None]
    dt, lt = true_rules(face.surface, 0.5 * (a + b))
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", d, dt), -1.0, 1.0)))
    return angle, length - lt


@cache
def recognised(name, filtered):
    part = impeller()
    face = part.face(name)
    mask = part.labels == face.id
    cloud = Cloud(part.points[mask], part.normals[mask])
    if filtered:
        cloud = screen_and_filter(cloud).cloud
    return face, recognize(cloud, require_tool_side=False).patches[0]


@pytest.mark.parametrize("filtered", [False, True], ids=["all points", "filtered"])
@pytest.mark.parametrize("name", FLANKS)
def test_blade_flank_rules_run_hub_to_tip(name, filtered):
    face, patch = recognised(name, filtered)
    assert patch.ruled
    angle, dlength = rule_errors(face, patch)
    # One orientation for every rule (a → b all hub → tip or all tip → hub): rails that
    # cross turn some rules over.
    up = angle < 90.0
    assert up.all() or not up.any(), angle.round(1)
    angle = np.where(up, angle, 180.0 - angle)
    # Filtered: ~300–900 points left of ~8 500, so the ends are held by fewer of them.
    assert angle.max() <= (4.0 if filtered else 1.0), angle.round(2)
    assert np.abs(dlength).max() <= (4.0 if filtered else 1.0), dlength.round(2)
