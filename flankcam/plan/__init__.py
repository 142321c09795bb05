"""Stage 5: the whole chain for a face, as library calls — ``plan`` and ``verify``.

::

    from flankcam.plan import plan, write_plan, output_paths, verify

    result = plan("samples/twisted_wall.xyz", tool_radius=6.0)      # PlanResult, nothing written
    written = write_plan(result, output_paths("samples/twisted_wall.xyz", "linuxcnc-xyzac-trt"))
    check = verify("twisted_wall.ngc", "linuxcnc-xyzac-trt", "twisted_wall.surface.json", 6.0)

``plan`` runs filter (paper §3) → recognise (§4) → position (``optimized`` on a non-developable
patch, the exact offset on a developable one) → post → re-reads the program it wrote with the
post's own parser, replays it in the controller's interpolation and measures the swept-envelope
deviation of *that* motion against the rebuilt surface. ``verify`` does the same measurement
from the files alone.

Modules: :mod:`.options` (PlanOptions: every option, checked once; the command line is built
from it), :mod:`.planner` (``plan``), :mod:`.flank` (a ruled face), :mod:`.fallback` (the 3-axis
finish of a face that is not ruled), :mod:`.machine` (posting, link moves, the primary axis,
fixture turns), :mod:`.verdict` (the one verdict and the exit codes), :mod:`.verify`,
:mod:`.outputs` (files), :mod:`.summary` (terminal text), :mod:`.results`, :mod:`.faces`
(a whole-part cloud: every face segmented and recognised).

The names below are loaded on first use, so that the command line's parser, which needs only
:mod:`.options`, loads no numerical module.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "PlanOptions": "options", "PostOptions": "options", "DEFAULT_POST": "options",
    "DEFAULT_UNDERCUT_TOL": "options", "FALLBACKS": "options", "PLAN_STRATEGIES": "options",
    "plan": "planner",
    "verify": "verify",
    "PlanResult": "results", "VerifyResult": "results", "strip_timings": "results",
    "EXIT_OK": "verdict", "EXIT_OUT_OF_TOLERANCE": "verdict", "EXIT_NOT_RULED": "verdict",
    "Verdict": "verdict", "judge": "verdict",
    "DEVIATION_SAMPLES": "flank", "default_origin": "flank",
    "link_moves": "machine", "pole_way_out": "machine", "post_with_facts": "machine",
    "output_paths": "outputs", "check_outputs": "outputs", "write_plan": "outputs",
    "format_plan_summary": "summary", "plan_summary_json": "summary",
    "format_verify_summary": "summary",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'flankcam.plan' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"flankcam.plan.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
