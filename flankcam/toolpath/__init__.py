"""Stage 3: cutter positioning along the rules of a ruled patch, swept-envelope deviation.

Public entry points::

    plan_toolpath(patch, cutter, strategy="auto", ...) -> (ToolPath, report)
    envelope_deviation(patch, toolpath, ...) -> DeviationMap   (also serves `verify`)
    format_apt / write_apt / parse_apt / read_apt               (APT CLDATA)

Modules: cutter (profile, distance), deviation (swept envelope), strategies (developable,
spo, dpo, rails, optimized with nlopt), intervals (regression band, paper §5), path (stations,
passes, links), gouge (opencamlib floor check), apt (CLDATA), swept (compiled deviation kernels).
"""

from flankcam.model import STRATEGIES
from flankcam.toolpath.apt import format_apt, parse_apt, read_apt, write_apt
from flankcam.toolpath.deviation import (
    DeviationMap,
    envelope_deviation,
    per_position_deviation,
    swept_distance,
)
from flankcam.toolpath.path import plan_toolpath
from flankcam.toolpath.strategies import ALGORITHMS

__all__ = [
    "ALGORITHMS",
    "STRATEGIES",
    "DeviationMap",
    "envelope_deviation",
    "format_apt",
    "parse_apt",
    "per_position_deviation",
    "plan_toolpath",
    "read_apt",
    "swept_distance",
    "write_apt",
]
