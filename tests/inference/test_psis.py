"""The vectorised PSIS-LOO against arviz-stats' reference implementation."""

import warnings

import numpy as np
import pytest

from bayesbrdf.inference.psis import psis_loo


def _arviz_loo(ll: np.ndarray, reff: float):
    import arviz_base
    import arviz_stats

    s, n = ll.shape
    dt = arviz_base.from_dict(
        {"posterior": {"mu": np.zeros((1, s))}, "log_likelihood": {"y": ll.reshape(1, s, n)}}
    )
    with warnings.catch_warnings():
        # arviz warns about high Pareto k, which this test provokes on purpose, and
        warnings.simplefilter("ignore", UserWarning)
        warnings.simplefilter("ignore", RuntimeWarning)  # arviz-stats overflows inside its GPD fit
        return arviz_stats.loo(dt, pointwise=True, reff=reff)


@pytest.mark.parametrize("reff", [1.0, 0.6])
def test_matches_arviz_on_heavy_tailed_data(reff):
    rng = np.random.default_rng(3)
    s, n = 400, 250
    y = rng.standard_t(3, size=n)  # outliers give large Pareto k
    mu = rng.normal(0.0, 0.1, s)[:, None]
    sd = np.exp(rng.normal(0.0, 0.1, s))[:, None]
    ll = -0.5 * ((y - mu) / sd) ** 2 - np.log(sd) - 0.5 * np.log(2 * np.pi)
    ours = psis_loo(ll, reff=reff)
    ref = _arviz_loo(ll, reff)
    ref_k = ref.pareto_k.values.ravel()
    # Where k > 1 the tail is hopeless and arviz's fit overflows (it warns); agree to 1e-5 there.
    sane = ref_k < 1.0
    np.testing.assert_allclose(ours.elpd_i[sane], ref.elpd_i.values.ravel()[sane], atol=1e-9)
    np.testing.assert_allclose(ours.pareto_k[sane], ref_k[sane], rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours.elpd_i, ref.elpd_i.values.ravel(), rtol=1e-5)
    assert ours.elpd == pytest.approx(float(ref.elpd), rel=1e-5)
    assert ours.se == pytest.approx(float(ref.se), rel=1e-5)
    assert ours.pareto_k.max() > 0.5  # the case exercises smoothing


def test_exact_loo_of_conjugate_normal():
    """Normal mean with known variance: exact LOO predictive densities in closed form."""
    rng = np.random.default_rng(4)
    n, s = 40, 4000
    y = rng.normal(1.0, 1.0, n)
    # Flat prior on mu, sigma = 1: posterior mu ~ N(ybar, 1/n).
    mu = rng.normal(y.mean(), 1 / np.sqrt(n), s)[:, None]
    ll = -0.5 * (y - mu) ** 2 - 0.5 * np.log(2 * np.pi)
    loo = psis_loo(ll)
    ybar_i = (y.sum() - y) / (n - 1)
    var_i = 1.0 + 1.0 / (n - 1)
    exact = -0.5 * (y - ybar_i) ** 2 / var_i - 0.5 * np.log(2 * np.pi * var_i)
    assert loo.elpd == pytest.approx(exact.sum(), abs=0.05)
    assert np.all(loo.pareto_k < 0.5)


def test_ties_from_float32_do_not_break_the_fit():
    rng = np.random.default_rng(5)
    ll = rng.normal(0.0, 1e-3, (500, 50)).astype(np.float32).astype(float)
    loo = psis_loo(ll)
    assert np.all(np.isfinite(loo.elpd_i))
