"""The compiled kernels' own math against numpy, scipy and bayesbrdf.physics (the oracles)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from bayesbrdf.evaluation import kernels as kn
from bayesbrdf.physics.fresnel import fresnel_conductor, fresnel_dielectric
from bayesbrdf.physics.ndf import smith_g


@njit
def _map(fn, x):
    """``fn`` (a compiled scalar function) applied to every element of ``x``."""
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = fn(x[i])
    return out


def _map_exp(x):
    return _map(kn.exp_, x)


def _map_log(x):
    return _map(kn.log_, x)


@njit(cache=True)
def _map_conductor(c, n, k):
    out = np.empty_like(c)
    for i in range(c.size):
        out[i] = kn._conductor(c[i], n[i] * n[i] - k[i] * k[i], n[i] * n[i] * k[i] * k[i])
    return out


@njit(cache=True)
def _map_dielectric(c, eta):
    out = np.empty_like(c)
    for i in range(c.size):
        out[i] = kn._dielectric(c[i], eta[i])
    return out


def _ulps(a, b):
    return np.abs(a - b) / np.spacing(np.abs(b))


def test_exp_matches_numpy_within_an_ulp_over_the_whole_range():
    x = np.concatenate(
        [np.linspace(-708, 709, 200001), np.random.default_rng(0).normal(0, 3, 10**5)]
    )
    got, ref = _map_exp(x), np.exp(x)
    assert np.max(np.abs(got / ref - 1.0)) < 3e-16


def test_log_matches_numpy_within_an_ulp_over_the_whole_range():
    rng = np.random.default_rng(1)
    x = np.concatenate(
        [
            np.exp(rng.uniform(-700, 700, 200000)),
            1.0 + rng.uniform(-1e-6, 1e-6, 1000),
            [2.2250738585072014e-308, 1.0, 2.0, 0.5, np.sqrt(2.0), 1.7976931348623157e308],
        ]
    )
    assert np.max(_ulps(_map_log(x), np.log(x))) <= 1.0


def test_exp_and_log_special_values():
    e = _map_exp(np.array([-np.inf, -1000.0, 0.0, 710.0, np.inf, np.nan]))
    np.testing.assert_array_equal(e[:5], [0.0, 0.0, 1.0, np.inf, np.inf])
    assert np.isnan(e[5])
    g = _map_log(np.array([0.0, np.inf, -1.0, np.nan, 1e-310]))
    assert g[0] == -np.inf and g[1] == np.inf and np.isnan(g[2]) and np.isnan(g[3])
    assert g[4] == pytest.approx(np.log(2.2250738585072014e-308))  # subnormal: smallest normal


@settings(max_examples=200, deadline=None)
@given(
    # Subnormal cos θd or k make n = 1, k ≈ 0 a 0/0 at grazing, where the two forms may take
    # either limit (0 for the index-matched interface, 1 for grazing): normal floats only.
    cos_d=st.floats(0.0, 1.0, allow_subnormal=False),
    n=st.floats(0.05, 5.0),
    k=st.one_of(st.floats(0.0, 10.0, allow_subnormal=False), st.floats(10.0, 1e3)),
)
def test_conductor_fresnel_matches_the_complex_formula(cos_d, n, k):
    a = np.array([cos_d])
    got = _map_conductor(a, np.array([n]), np.array([k]))[0]
    ref = float(fresnel_conductor(a, n, k)[0])
    assert got == pytest.approx(ref, rel=1e-12, abs=1e-14)


def test_conductor_fresnel_gold_oracle_of_the_design():
    # DESIGN §2.3: gold at 645.16 nm, n = 0.1712, k = 3.1147.
    c = np.cos(np.radians([0.0, 60.0, 80.0]))
    got = _map_conductor(c, np.full(3, 0.1712), np.full(3, 3.1147))
    np.testing.assert_allclose(got, [0.9382, 0.9334, 0.9482], atol=6e-5)


@settings(max_examples=200, deadline=None)
@given(cos_d=st.floats(0.0, 1.0), eta=st.floats(1.0, 3.0))
def test_dielectric_fresnel_matches_physics(cos_d, eta):
    got = _map_dielectric(np.array([cos_d]), np.array([eta]))[0]
    assert got == pytest.approx(float(fresnel_dielectric(cos_d, eta)), rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("ndf", ["ggx", "beckmann"])
@pytest.mark.parametrize("masking", ["height-correlated", "separable"])
def test_direct_means_match_smith_g(ndf, masking):
    """Σ w G/(4 cos θi cos θo) of the kernel against physics.smith_g, grazing angles included."""
    rng = np.random.default_rng(2)
    n_s, n_r = 5, 400
    cos_i = rng.uniform(0, 1, (n_s, n_r)) ** 3
    cos_o = rng.uniform(0, 1, (n_s, n_r)) ** 3
    cos_i[0, :4] = [1e-12, 1.0, 1e-90, 0.5]  # physics clips cos at 1e-100: stay above
    cos_o[0, :4] = [0.3, 1.0, 0.7, 1e-15]
    w = rng.uniform(0, 1, (n_s, n_r))
    smp = kn.Samples(cos_i, cos_o, w, np.zeros((0, 4, n_r)))
    ndf_code = {"ggx": kn.NDF_GGX, "beckmann": kn.NDF_BECKMANN}[ndf]
    mask_code = {"height-correlated": kn.MASK_HEIGHT_CORRELATED, "separable": kn.MASK_SEPARABLE}
    alphas = np.array([1e-4, 0.03, 0.3, 1.0])
    out = np.empty((alphas.size, n_r))
    kn.direct_means(alphas, ndf_code, mask_code[masking], smp, out, 0, 1)
    for a, alpha in enumerate(alphas):
        g = smith_g(cos_i, cos_o, alpha, ndf=ndf, masking=masking)
        ref = np.sum(w * g / (4.0 * cos_i * cos_o), axis=0)
        np.testing.assert_allclose(out[a], ref, rtol=1e-11)
