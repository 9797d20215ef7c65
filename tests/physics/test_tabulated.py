"""The tabulated NDF and its Smith masking against closed forms and independent quadratures."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bayesbrdf.core.errors import BadInput
from bayesbrdf.physics.ndf import beckmann_d, beckmann_lambda, ggx_d, ggx_lambda, smith_g
from bayesbrdf.physics.tabulated import (
    MIN_KNOTS,
    SplineNdf,
    TabulatedNdf,
    c_lambda_matrix,
    default_quadrature,
    g_over_4cc,
    ggx_equivalent_alpha,
    spline_ndf,
)

THETA = np.radians(np.linspace(0.0, 89.9, 181))
COS = np.cos(THETA)
ALPHAS = (0.005, 0.02, 0.1, 0.4, 1.0)
NDFS = {"ggx": (ggx_d, ggx_lambda), "beckmann": (beckmann_d, beckmann_lambda)}


def _tab(name: str, alpha: float) -> TabulatedNdf:
    d_fn, _ = NDFS[name]
    return TabulatedNdf.from_function(lambda c: d_fn(c, alpha), normalise=False)


@pytest.mark.parametrize("alpha", ALPHAS)
def test_quadrature_normalises_ggx_to_1e10(alpha):
    q = default_quadrature()
    assert abs(q.norm_weight @ ggx_d(np.cos(q.theta_h), alpha) - 1.0) <= 1e-10


@pytest.mark.parametrize("name", list(NDFS))
@pytest.mark.parametrize("alpha", ALPHAS)
def test_tabulating_ggx_and_beckmann_reproduces_d_lambda_g(name, alpha):
    d_fn, lam_fn = NDFS[name]
    tab = _tab(name, alpha)
    lam_true = lam_fn(COS, alpha)
    big = lam_true > 1e-6  # below that Λ is compared in absolute terms (it moves G by < 1e-6)
    for exact in (True, False):
        lam = tab.lam(COS, exact=exact)
        np.testing.assert_allclose(lam[big], lam_true[big], rtol=1e-4)
        np.testing.assert_allclose(lam[~big], lam_true[~big], rtol=0, atol=1e-10)
        g1 = tab.g1(COS, exact=exact)
        np.testing.assert_allclose(g1, 1.0 / (1.0 + lam_true), rtol=1e-4)
    # D: where it is within e^-30 of its peak (further down, log D is -1e5 and D is 0).
    with np.errstate(divide="ignore"):
        log_true = np.log(d_fn(COS, alpha))
    near = log_true > log_true.max() - 30.0
    np.testing.assert_allclose(tab.d(COS[near]), np.exp(log_true[near]), rtol=1e-4)
    # G of pairs, both maskings.
    ci, co = np.meshgrid(COS[::9], COS[::7])
    for masking in ("height-correlated", "separable"):
        g = tab.g(ci, co, masking)
        ref = smith_g(ci, co, alpha, ndf=name, masking=masking)
        np.testing.assert_allclose(g, ref, rtol=1e-4, atol=1e-300)


def test_c_lambda_is_finite_at_the_horizon_and_zero_at_normal_incidence():
    for name in NDFS:
        for alpha in (0.005, 1.0):
            tab = _tab(name, alpha)
            cl = tab.c_lambda(np.array([0.0, 1e-12, 1.0]), exact=True)
            assert np.all(np.isfinite(cl)) and cl[2] == 0.0
            # The projected area of the microsurface at 90°: ∫ max(0, sinθh cosφ) D dω.
            assert cl[0] > 0.0
    # GGX: lim cos θ Λ = α/2 at the horizon.
    tab = _tab("ggx", 0.3)
    assert tab.c_lambda(np.array([0.0]), exact=True)[0] == pytest.approx(0.15, rel=1e-6)


def _smith_identity_residual(tab: TabulatedNdf, cos_o: float) -> float:
    """∫ G1(ωo) max(0, ωo·h) D(h) dω_h / cos θo − 1 by an independent 2-D quadrature."""
    q = tab.quad
    phi, wphi = np.polynomial.legendre.leggauss(256)
    phi, wphi = np.pi * (phi + 1.0), np.pi * wphi
    th = q.theta_h[:, None]
    dot = cos_o * np.cos(th) + np.sqrt(1.0 - cos_o**2) * np.sin(th) * np.cos(phi[None, :])
    area = (np.maximum(dot, 0.0) * wphi).sum(axis=1)
    proj = np.sum(q.weight * np.sin(q.theta_h) * tab.d_nodes * area)
    return float(tab.g1(np.array([cos_o]), exact=True)[0] * proj / cos_o - 1.0)


_COEF = st.lists(st.floats(-12.0, 12.0), min_size=MIN_KNOTS + 2, max_size=MIN_KNOTS + 2)


@settings(max_examples=15, deadline=None)
@given(coef=_COEF, cos_o=st.floats(0.05, 1.0))
def test_random_splines_are_normalised_and_satisfy_the_smith_identity(coef, cos_o):
    ndf = spline_ndf(MIN_KNOTS + 3)
    c = np.cumsum(coef)  # wandering coefficients: peaks anywhere, rising or falling
    tab = ndf.tabulated(c)
    assert tab.normalisation() == pytest.approx(1.0, abs=1e-12)
    # Normalisation by an independent rule: midpoints in u = sqrt(2θh/π). Its own error goes
    # as 1/n² times the integrand's curvature: 1.2e-6 at n = 20000 for a spline rising by
    # e^10 towards grazing (a case hypothesis found), so n = 400000 keeps it below 1e-8.
    n = 400_000
    u = (np.arange(n) + 0.5) / n
    th = 0.5 * np.pi * u * u
    d = np.exp(ndf.log_d_theta(th, c))
    total = np.sum(d * np.cos(th) * np.sin(th) * np.pi * u) * 2 * np.pi / n
    assert total == pytest.approx(1.0, rel=1e-6)
    assert abs(_smith_identity_residual(tab, cos_o)) < 1e-4


def test_hard_cases_stay_finite():
    ndf = spline_ndf(12)
    for c in (np.full(11, -300.0), np.linspace(0, 400, 11), np.linspace(0, -400, 11)):
        tab = ndf.tabulated(c)
        cos = np.array([0.0, 1e-300, 1e-9, 0.5, 1.0])
        for value in (tab.d(cos), tab.c_lambda(cos), tab.c_lambda(cos, exact=True)):
            assert np.all(np.isfinite(value))
        gm = g_over_4cc(
            cos[1:], cos[1:][::-1], tab.c_lambda(cos[1:]), tab.c_lambda(cos[1:]), "separable"
        )
        assert np.all(np.isfinite(gm)) and np.all(gm >= 0)
    tab = _tab("ggx", 1e-3)  # narrower than the rule resolves: finite, G1 in [0, 1]
    g1 = tab.g1(COS)
    assert np.all(np.isfinite(g1)) and np.all((g1 >= 0) & (g1 <= 1))


def test_c_lambda_matrix_is_linear_in_d():
    q = default_quadrature()
    d1, d2 = ggx_d(np.cos(q.theta_h), 0.1), beckmann_d(np.cos(q.theta_h), 0.3)
    mat = c_lambda_matrix(COS[::10])
    mix = TabulatedNdf(np.log(0.3 * d1 + 0.7 * d2), normalise=False)
    np.testing.assert_allclose(
        mix.c_lambda(COS[::10], exact=True),
        0.3 * COS[::10] * ggx_lambda(COS[::10], 0.1)
        + 0.7 * COS[::10] * beckmann_lambda(COS[::10], 0.3),
        rtol=1e-6,
        atol=1e-15,
    )
    np.testing.assert_allclose(mat @ (0.3 * d1 + 0.7 * d2), mix.c_lambda(COS[::10], exact=True))


@pytest.mark.parametrize("alpha", (0.05, 0.2, 0.6))
def test_spline_fit_recovers_a_ggx(alpha):
    ndf = SplineNdf(16)
    coef = ndf.fit(lambda th: np.log(ggx_d(np.cos(th), alpha)))
    th = np.radians(np.linspace(0.0, 85.0, 200))
    err = ndf.log_d_theta(th, coef) - np.log(ggx_d(np.cos(th), alpha))
    assert np.sqrt(np.mean(err**2)) < 0.01
    assert np.max(np.abs(err)) < 0.05


def test_spline_refuses_too_few_knots():
    with pytest.raises(BadInput, match="ndf_knots must be an integer >= 4"):
        SplineNdf(3)


@pytest.mark.parametrize("alpha", (0.01, 0.05, 0.2, 0.6, 0.8))
def test_ggx_equivalent_alpha_inverts_the_half_width_of_ggx(alpha):
    # independent oracle: bisection for D_GGX(θ) = D_GGX(0)/2 on the closed form
    lo, hi = 0.0, 0.5 * np.pi - 1e-9
    half = 0.5 * ggx_d(np.array([1.0]), alpha)[0]
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ggx_d(np.array([np.cos(mid)]), alpha)[0] > half else (lo, mid)
    assert float(ggx_equivalent_alpha(lo)) == pytest.approx(alpha, rel=1e-9)
    # a GGX rougher than 2^(-1/4) never falls to half its peak: the width saturates there
    assert float(ggx_equivalent_alpha(0.5 * np.pi)) == pytest.approx(2**-0.25)


@settings(max_examples=15, deadline=None)
@given(coef=_COEF)
def test_half_width_is_where_the_spline_falls_to_half_its_peak(coef):
    ndf = spline_ndf(MIN_KNOTS + 3)
    c = np.cumsum(coef)
    half = float(ndf.half_width(c))
    # independent: a much finer grid in θh itself (not in u), on the normalised log D
    th = np.linspace(0.0, 0.5 * np.pi, 400_001)
    log_d = ndf.log_d_theta(th, c)
    peak = int(np.argmax(log_d))
    below = np.nonzero(log_d[peak:] <= log_d[peak] - np.log(2.0))[0]
    expected = th[peak + below[0]] if below.size else 0.5 * np.pi
    # the grid of half_width (4096 points in u) resolves θ to (π/2)·2u·du ≤ 8e-4
    assert half == pytest.approx(expected, abs=1e-3)


def test_half_width_of_batches_and_of_a_fitted_ggx():
    ndf = spline_ndf(16)
    coefs = np.stack([ndf.fit(lambda th, a=a: np.log(ggx_d(np.cos(th), a))) for a in (0.1, 0.4)])
    batch = np.repeat(coefs[None], 1500, axis=0)  # (1500, 2, K - 1): over one batch of 1024
    half = ndf.half_width(batch)
    assert half.shape == (1500, 2) and np.all(half == half[0])
    np.testing.assert_allclose(ggx_equivalent_alpha(half[0]), [0.1, 0.4], rtol=0.02)
