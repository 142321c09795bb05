"""Tail probabilities and quantiles of the F, normal and Student t laws.

Thin wrappers over ``scipy.special``: the same numbers as ``scipy.stats`` (a test pins them),
without the ~0.8 s it takes to import ``scipy.stats`` — most of a short ``flankcam plan``.
"""

from __future__ import annotations

from scipy import special


def f_sf(x, dfn, dfd):
    """P(F > x) for F with (dfn, dfd) degrees of freedom."""
    return special.fdtrc(dfn, dfd, x)


def norm_sf(z):
    """P(Z > z) for a standard normal Z."""
    return special.ndtr(-z)


def t_ppf(q, df):
    """The q-quantile of Student's t with df degrees of freedom."""
    return special.stdtrit(df, q)
