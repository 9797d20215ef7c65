"""Hard cases of DESIGN §10, property-based: finite, non-negative, no NaN, no warnings."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bayesbrdf.physics import fresnel, lobes, ndf, psd
from bayesbrdf.physics.model import ModelSpec

SETTINGS = settings(max_examples=150, deadline=None)

log_alpha = st.floats(np.log(1e-4), 0.0)
cosines = st.one_of(
    st.floats(-1.0, 1.0),
    st.sampled_from([0.0, 1.0, -0.0, 5e-324, 1e-300, 1e-17, 1.0 - 1e-16]),
)
angles_h = st.one_of(st.floats(0.0, np.pi / 2), st.just(0.0))
angles_d = st.one_of(st.floats(0.0, np.radians(89.9)), st.just(np.radians(89.9)))


@SETTINGS
@given(log_alpha, cosines, cosines)
def test_ndf_and_masking_finite(la, ci, co):
    alpha = np.exp(la)
    for name, (d_fn, lam_fn) in ndf.NDFS.items():
        d = d_fn(ci, alpha)
        assert np.isfinite(d) and d >= 0.0
        lam = lam_fn(ci, alpha)
        assert lam >= 0.0 and not np.isnan(lam)
        assert np.isinf(lam) == (ci <= 0.0)
        hc = ndf.smith_g(ci, co, alpha, ndf=name)
        sep = ndf.smith_g(ci, co, alpha, ndf=name, masking="separable")
        assert 0.0 <= sep <= hc <= 1.0


@SETTINGS
@given(
    st.floats(0.0, 1.0),
    st.floats(0.05, 5.0),
    st.one_of(st.floats(0.0, 10.0), st.floats(10.0, 1e4)),
    st.floats(1.0, 3.0),
    st.floats(0.0, 1.0),
)
def test_fresnel_bounded(c, n, k, eta, f0):
    for f in (
        fresnel.fresnel_conductor(c, n, k),
        fresnel.fresnel_dielectric(c, eta),
        fresnel.fresnel_schlick(c, f0),
    ):
        assert np.isfinite(f) and 0.0 <= f <= 1.0
    # A strongly absorbing metal reflects almost everything.
    if k > 100.0 * max(n, 1.0):
        assert fresnel.fresnel_conductor(c, n, k) > 0.9 or c == 0.0


@SETTINGS
@given(
    st.floats(0.0, 1e8),
    st.floats(np.log(1e-6), np.log(1e4)),
    st.floats(0.01, 500.0),
    st.one_of(st.floats(0.05, 10.0), st.floats(1.0 + 1e-12, 1.0 + 1e-6)),
)
def test_psd_finite(f, log_a, b, c):
    s = psd.psd_2015(f, np.exp(log_a), b, c)
    assert np.isfinite(s) and 0.0 <= s <= np.exp(log_a) * (1 + 1e-12)
    ls = psd.log_psd_2015(f, log_a, b, c)
    assert np.isfinite(ls) and ls <= log_a + 1e-12
    assert psd.log_psd_2015(f, -np.inf, b, c) == -np.inf
    if c > 1.0:
        assert np.isfinite(psd.psd_k_correlation(f, 1e-4, b, c))


def _params(spec, draw):
    """Parameters drawn over the default prior ranges of DESIGN §6."""
    p = {}
    for n in spec.parameter_names:
        base = n.rsplit("_", 1)[0] if n[-2:] in ("_R", "_G", "_B") else n
        if base in ("kd", "F0"):
            p[n] = draw(st.floats(0.0, 1.0))
        elif base == "alpha":
            p[n] = float(np.exp(draw(log_alpha)))
        elif base == "ks":
            p[n] = float(np.exp(draw(st.floats(np.log(1e-3), np.log(100.0)))))
        elif base == "psd_A":
            p[n] = float(np.exp(draw(st.floats(np.log(1e-6), np.log(1e4)))))
        elif base == "psd_b":
            p[n] = float(np.exp(draw(st.floats(np.log(0.01), np.log(500.0)))))
        elif base == "psd_c":
            low = 1.0 + 1e-9 if spec.diffraction == "rayleigh-rice" else 0.05
            p[n] = draw(st.floats(low, 10.0))
        elif base == "eta":
            p[n] = draw(st.floats(1.0, 3.0))
        elif base == "n":
            p[n] = draw(st.floats(0.05, 5.0))
        elif base == "k":
            p[n] = draw(st.floats(0.0, 10.0))
        elif base.startswith("lambda"):
            p[n] = draw(st.floats(0.7, 1.3))
    return p


MODELS = [
    ModelSpec.parse("lambert+ggx+diffraction"),
    ModelSpec.parse("lambert+beckmann+diffraction-free", masking="separable"),
    ModelSpec.parse("ggx+diffraction-achromatic", channel_amplitudes="free", fresnel="dielectric"),
    ModelSpec.parse("ggx+rayleigh-rice", fresnel="conductor"),
    ModelSpec.parse("ggx+diffraction", fresnel="conductor", metal="Cu", spectral="bands:9"),
    ModelSpec.parse("lambert+ggx+diffraction", free_wavelengths=True),
]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(MODELS), st.data(), angles_h, angles_d, st.floats(0.0, np.pi))
def test_model_finite_and_non_negative(spec, data, th, td, pd):
    params = _params(spec, data.draw)
    rho = lobes.evaluate(spec, params, th, td, pd)
    assert rho.shape == (3,)
    assert np.all(np.isfinite(rho)) and np.all(rho >= 0.0)
    with np.errstate(divide="ignore"):
        log_rho = np.log(rho)
    assert not np.any(np.isnan(log_rho))
    assert np.all(np.isfinite(log_rho) | (rho == 0.0))


def test_extreme_corners_on_a_grid():
    # α = 1e-4 at θh = 0 and θd = 89.9°: the sharpest peak, the most grazing pair.
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    p = {
        "kd_R": 0.0,
        "kd_G": 0.0,
        "kd_B": 0.0,
        "alpha": 1e-4,
        "ks": 100.0,
        "F0_R": 1.0,
        "F0_G": 0.0,
        "F0_B": 0.5,
        "psd_A": 1e4,
        "psd_b": 500.0,
        "psd_c": 0.05,
    }
    th = np.array([0.0, 1e-6, 1e-4, 0.5, np.pi / 2])[:, None, None]
    td = np.radians([0.0, 45.0, 89.9, 90.0])[None, :, None]
    pd = np.array([0.0, np.pi / 2, np.pi])[None, None, :]
    rho = lobes.evaluate(spec, p, th, td, pd)
    assert np.all(np.isfinite(rho)) and np.all(rho >= 0.0)
    # At θh = 0 the peak value is ks F D / (4 cos²θd) with G ≈ 1 and D = 1/(π α²).
    peak = rho[0, 0, 0, 0] - p["psd_A"]
    assert peak > 0.99 * 100.0 / (np.pi * 1e-8 * 4.0)
