"""Rail bases against an exact oracle: a polynomial and its derivatives.

A B-spline of degree p reproduces every polynomial f of degree ≤ p exactly; its control points
are the blossom (polar form) of f at p consecutive knots, c_i = F(t_{i+1}, …, t_{i+p})
(de Boor–Fix / Marsden's identity), and a Bézier's are F(0, …, 0, 1, …, 1). The blossom of
Σ a_k u^k is Σ a_k e_k(x_1 … x_p) / C(p, k), e_k the elementary symmetric polynomials —
no B-spline or Bernstein evaluation involved. So basis(u) @ c must be f(u), and the
derivative bases must give f′, f″, … (outside [0, 1] too: the end pieces are the same
polynomial), to rounding.
"""

from itertools import combinations
from math import comb, prod

import numpy as np
import pytest

from flankcam.model import Rail, bernstein
from flankcam.recognize.rails import RailBasis, clamped_uniform_knots

# f(u) = Σ_k COEF[k] u^k, one column per coordinate (mm), degree 3
COEF = np.array([[12.0, -3.0, 40.0], [-25.0, 7.5, 3.0], [18.0, -30.0, -9.0], [-4.0, 22.0, 5.0]])
U = np.linspace(-0.25, 1.25, 601)  # the projections search u in [-0.25, 1.25]


def poly(u, der=0, coef=COEF):
    """f^(der)(u) from the monomial coefficients."""
    out = np.zeros((len(u), coef.shape[1]))
    for k in range(der, len(coef)):
        out += (prod(range(k - der + 1, k + 1)) * u ** (k - der))[:, None] * coef[k]
    return out


def blossom(xs, coef=COEF):
    """Polar form of f at the points xs (len(xs) = the spline degree ≥ deg f)."""
    p = len(xs)
    return sum(c * sum(prod(s) for s in combinations(xs, k)) / comb(p, k)
               for k, c in enumerate(coef))


def bspline_controls(knots, degree):
    t = list(knots)
    return np.array([blossom(t[i + 1:i + degree + 1]) for i in range(len(t) - degree - 1)])


def bezier_controls(degree):
    return np.array([blossom([0.0] * (degree - i) + [1.0] * i) for i in range(degree + 1)])


def close(got, want, mat, c):
    """got = want to 1e-12 of the summed terms Σ_i |B_i(u) c_i| (+ 1e-12 mm): a derivative of
    a short span of high degree sums terms of 1e8 to a value of 10, and rounding (~1e-16 of
    the terms) is all that may differ."""
    size = np.abs(mat) @ np.abs(c)
    assert np.all(np.abs(got - want) <= 1e-12 * (size + 1.0))


KNOTS = {
    "uniform 1 span": clamped_uniform_knots(3, 1),
    "uniform 6 spans": clamped_uniform_knots(3, 6),
    "uniform 32 spans": clamped_uniform_knots(3, 32),
    "uneven": np.array([0, 0, 0, 0, 0.07, 0.2, 0.21, 0.5, 0.83, 1, 1, 1, 1.0]),
    "double knot": np.array([0, 0, 0, 0, 0.3, 0.3, 0.7, 1, 1, 1, 1.0]),
}


@pytest.mark.parametrize("name", list(KNOTS))
def test_bspline_basis_and_derivatives_reproduce_a_cubic(name):
    knots = KNOTS[name]
    basis = RailBasis("bspline", 3, tuple(knots))
    c = bspline_controls(knots, 3)
    mats = basis.derivatives(U, 4)
    for der in range(5):
        close(basis(U, der) @ c, poly(U, der), mats[der], c)
        close(mats[der] @ c, poly(U, der), mats[der], c)
    assert not np.any(mats[4])


@pytest.mark.parametrize("degree", [4, 5])
def test_higher_degree_bsplines_reproduce_a_cubic(degree):
    knots = np.concatenate([np.zeros(degree), [0.0, 0.15, 0.4, 0.45, 0.9, 1.0], np.ones(degree)])
    basis = RailBasis("bspline", degree, tuple(knots))
    c = bspline_controls(knots, degree)
    rail = basis.rail(c)  # model.Rail evaluates a B-spline on its own (scipy's BSpline)
    for der, mat in enumerate(basis.derivatives(U, 3)):
        close(mat @ c, poly(U, der), mat, c)
        close(rail(U, der), poly(U, der), mat, c)


@pytest.mark.parametrize("degree", [3, 4, 7, 12])
def test_bezier_bases_and_rails_reproduce_a_cubic(degree):
    basis = RailBasis.bezier(degree)
    c = bezier_controls(degree)
    rail = Rail("bezier", c, degree)
    close(bernstein(degree, U) @ c, poly(U), bernstein(degree, U), c)
    for der, mat in enumerate(basis.derivatives(U, 4)):
        close(mat @ c, poly(U, der), mat, c)
        close(basis(U, der) @ c, poly(U, der), mat, c)
        close(rail(U, der), poly(U, der), mat, c)
    assert not np.any(basis(U, degree + 1))
    u = np.array([0.37])
    close(rail(0.37, 1), poly(u, 1)[0], basis(u, 1), c)


def test_the_recognizers_basis_is_the_bernstein_basis():
    """bernstein_rows (repeated products, for the recognizer's fits) against the rails' own
    evaluation (flankcam.model.bernstein, C(N, i)·uⁱ·(1 − u)ᴺ⁻ⁱ by pow) to rounding, inside
    the patch and in the extrapolated margins the foot points may step into."""
    from flankcam.recognize.rails import bernstein_rows

    u = np.linspace(-0.25, 1.25, 301)
    for degree in range(13):
        assert np.allclose(bernstein_rows(degree, u), bernstein(degree, u), rtol=1e-13,
                           atol=1e-13), degree
