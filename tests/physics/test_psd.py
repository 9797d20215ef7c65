"""Power spectral densities: normalisation, limits and the relations between forms."""

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.physics import psd


@pytest.mark.parametrize(("sigma", "b", "c"), [(0.01, 1.0, 2.0), (0.1, 0.3, 1.5), (1.0, 20.0, 5)])
def test_k_correlation_integrates_to_sigma2(sigma, b, c):
    # ∫ S d²f = 2π ∫ S(f) f df over f = e^t / b, t uniform (dF = f² dt).
    t = np.linspace(-30.0, 60.0 / (c + 1.0) + 10.0, 200001)
    f = np.exp(t) / b
    integral = np.trapezoid(2.0 * np.pi * psd.psd_k_correlation(f, sigma**2, b, c) * f * f, t)
    assert integral == pytest.approx(sigma**2, rel=1e-6)


def test_2015_form_limits():
    f = np.array([0.0, 1e-3, 1.0, 1e3, 1e300])
    s = psd.psd_2015(f, 2.0, 1.5, 2.5)
    assert s[0] == 2.0
    assert s[2] == pytest.approx(2.0 * (1.0 + 1.5**2) ** -1.75)
    # Power-law tail A (b f)^-(c+1) once b f ≫ 1.
    assert s[3] == pytest.approx(2.0 * (1.5e3) ** -3.5, rel=1e-6)
    assert s[4] == 0.0
    np.testing.assert_array_equal(psd.psd_2015(f, 0.0, 1.5, 2.5), 0.0)


def test_log_form_matches_and_zero_amplitude_is_minus_inf():
    f = np.geomspace(1e-4, 1e4, 50)
    np.testing.assert_allclose(
        psd.log_psd_2015(f, np.log(3.0), 2.0, 0.5), np.log(psd.psd_2015(f, 3.0, 2.0, 0.5))
    )
    out = psd.log_psd_2015(f, -np.inf, 2.0, 0.5)
    assert np.all(out == -np.inf)
    # Far tail stays finite in log space where the value itself underflows.
    assert np.isfinite(psd.log_psd_2015(1e200, 0.0, 500.0, 10.0))


def test_log1p_square():
    x = np.array([0.0, 1e-200, 1e-8, 0.5, 1.0, 3.0, 1e100, 1e300])
    with np.errstate(over="ignore"):
        naive = np.log1p(x**2)
    got = psd.log1p_square(x)
    ok = np.isfinite(naive)
    np.testing.assert_allclose(got[ok], naive[ok], rtol=1e-14)
    assert got[-1] == pytest.approx(600 * np.log(10.0))
    assert got[2] == pytest.approx(1e-16)


def test_low2012_relation_and_rms_height():
    x = np.linspace(0.0, 2.0, 30)
    lam, b, c = 0.526, 1.7, 2.2
    np.testing.assert_allclose(
        psd.psd_low2012(x, 0.8, (b / lam) ** 2, (c + 1) / 2), psd.psd_2015(x / lam, 0.8, b, c)
    )
    amp = psd.k_correlation_amplitude(0.02**2, 1.3, 2.5)
    assert psd.rms_height(amp, 1.3, 2.5) == pytest.approx(0.02)
    with pytest.raises(BadInput, match="psd_c > 1"):
        psd.psd_k_correlation(1.0, 1.0, 1.0, 1.0)
    with pytest.raises(BadInput, match="psd_c > 1"):
        psd.rms_height(1.0, 1.0, 0.5)
