"""Stage 1: the paper's §3 adaptive filter of a raw scan (Joumaa, Harik, Derigent 2009).

:mod:`.filtering` holds the four steps (knee radius, greedy sphere decimation, single noise,
multi-noise) and :func:`filter_cloud`, which runs them; :mod:`.grid` the fixed-radius
neighbour search on a hash grid that the steps run on. The result is a
:class:`flankcam.model.FilterResult`; recognition (:mod:`flankcam.recognize`) takes its cloud.
"""

from flankcam.filter.filtering import (
    chains,
    decimate,
    filter_cloud,
    knee_radius,
    median_spacing,
    neighbour_counts,
    screen_and_filter,
    single_noise,
    steepest_fall,
)

__all__ = [
    "chains",
    "decimate",
    "filter_cloud",
    "knee_radius",
    "median_spacing",
    "neighbour_counts",
    "screen_and_filter",
    "single_noise",
    "steepest_fall",
]
