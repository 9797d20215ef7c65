"""Oracles of DESIGN §2.2 for the microfacet terms, by numerical integration in the test."""

import numpy as np
import pytest
from scipy.special import erf

from bayesbrdf.physics import lobes, ndf
from bayesbrdf.physics.model import ModelSpec

ALPHAS = [1e-3, 0.01, 0.05, 0.1, 0.3, 0.5, 1.0]


def slope_grid(alpha: float, n: int = 40001):
    """θ on a grid adapted to α: tan θ = α e^s, s uniform; returns (θ, dθ/ds, s)."""
    s = np.linspace(-20.0, 20.0, n)
    theta = np.arctan(alpha * np.exp(s))
    return theta, np.sin(theta) * np.cos(theta), s


@pytest.mark.parametrize("name", ["ggx", "beckmann"])
@pytest.mark.parametrize("alpha", ALPHAS)
def test_ndf_projected_area_is_one(name, alpha):
    d_fn, _ = ndf.NDFS[name]
    theta, jac, s = slope_grid(alpha)
    integrand = 2.0 * np.pi * d_fn(np.cos(theta), alpha) * np.cos(theta) * np.sin(theta) * jac
    assert np.trapezoid(integrand, s) == pytest.approx(1.0, abs=2e-6)


def test_ggx_closed_form_and_beckmann_closed_form():
    # The textbook forms written out here, at angles where they are well conditioned.
    theta = np.radians([0.0, 10.0, 30.0, 60.0, 85.0])
    c = np.cos(theta)
    for a in (0.05, 0.3, 1.0):
        ggx = a**2 / (np.pi * ((a**2 - 1.0) * c**2 + 1.0) ** 2)
        beck = np.exp(-(np.tan(theta) ** 2) / a**2) / (np.pi * a**2 * c**4)
        np.testing.assert_allclose(ndf.ggx_d(c, a), ggx, rtol=1e-12)
        np.testing.assert_allclose(ndf.beckmann_d(c, a), beck, rtol=1e-12)
        t = np.tan(theta)
        np.testing.assert_allclose(
            ndf.ggx_lambda(c, a), (-1.0 + np.sqrt(1.0 + a**2 * t**2)) / 2.0, rtol=1e-10
        )
        with np.errstate(divide="ignore"):
            x = 1.0 / (a * t)
        ref = np.where(
            t > 0, (erf(x) - 1.0) / 2.0 + np.exp(-(x**2)) / (2.0 * x * np.sqrt(np.pi)), 0.0
        )
        got = ndf.beckmann_lambda(c, a)
        np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-14)


@pytest.mark.parametrize("name", ["ggx", "beckmann"])
@pytest.mark.parametrize("alpha", [0.01, 0.1, 0.5, 1.0])
@pytest.mark.parametrize("theta_v_deg", [0.0, 30.0, 60.0, 80.0, 89.0])
def test_smith_g1_projected_area_identity(name, alpha, theta_v_deg):
    """∫ G1(v, m) max(0, v·m) D(m) dω_m = cos θv."""
    d_fn, _ = ndf.NDFS[name]
    tv = np.radians(theta_v_deg)
    theta, jac, s = slope_grid(alpha, 6001)
    phi = (np.arange(720) + 0.5) * (2.0 * np.pi / 720)
    vm = np.sin(tv) * np.sin(theta)[:, None] * np.cos(phi) + np.cos(tv) * np.cos(theta)[:, None]
    ring = np.maximum(vm, 0.0).mean(axis=1) * 2.0 * np.pi  # ∫ dφ
    projected = np.trapezoid(ring * d_fn(np.cos(theta), alpha) * np.sin(theta) * jac, s)
    g1 = ndf.smith_g1(np.cos(tv), alpha, ndf=name)
    assert g1 * projected == pytest.approx(np.cos(tv), rel=2e-4)


def _normal_incidence_albedo(alpha, masking):
    spec = ModelSpec.parse("ggx", fresnel="none", masking=masking)
    s = np.linspace(-25.0, 12.0, 200001)
    th = np.arctan(alpha * np.exp(s))
    keep = th < np.pi / 4
    th, s = th[keep], s[keep]
    to = 2.0 * th
    wo = np.stack([np.sin(to), np.zeros_like(to), np.cos(to)], axis=-1)
    rho = lobes.evaluate_directions(spec, {"alpha": alpha, "ks": 1.0}, [0.0, 0.0, 1.0], wo)
    # dω_o = 2π sin θo dθo, θo = 2 θh, dθh/ds = sin θh cos θh.
    jac = 2.0 * np.sin(th) * np.cos(th)
    return np.trapezoid(2.0 * np.pi * rho[:, 1] * np.cos(to) * np.sin(to) * jac, s)


@pytest.mark.parametrize("masking", ["height-correlated", "separable"])
@pytest.mark.parametrize(
    ("alpha", "expected"), [(0.1, 0.988304), (0.5, 0.687849), (1.0, 1.0 - np.log(2.0))]
)
def test_ggx_albedo_at_normal_incidence(alpha, expected, masking):
    # At normal incidence Λ(θi) = 0, so both masking forms give the published values.
    assert _normal_incidence_albedo(alpha, masking) == pytest.approx(expected, abs=2e-6)


def _albedo(spec, params, theta_i, n_s=801, n_phi=128):
    """Directional albedo ∫ ρ cos θo dω_o, integrating over the half vector (dω_o = 4 o·h dω_h)."""
    alpha = params["alpha"]
    theta, jac, s = slope_grid(alpha, n_s)
    phi = (np.arange(n_phi) + 0.5) * (2.0 * np.pi / n_phi)
    h = np.stack(
        [
            np.sin(theta)[:, None] * np.cos(phi),
            np.sin(theta)[:, None] * np.sin(phi),
            np.broadcast_to(np.cos(theta)[:, None], (theta.size, n_phi)),
        ],
        axis=-1,
    )
    wi = np.array([np.sin(theta_i), 0.0, np.cos(theta_i)])
    ih = h @ wi
    wo = 2.0 * ih[..., None] * h - wi
    rho = lobes.evaluate_directions(spec, params, wi, wo)[..., 1]
    integrand = rho * np.maximum(wo[..., 2], 0.0) * 4.0 * np.maximum(ih, 0.0)
    ring = integrand.mean(axis=1) * 2.0 * np.pi
    return np.trapezoid(ring * np.sin(theta) * jac, s)


@pytest.mark.parametrize("name", ["ggx", "beckmann"])
@pytest.mark.parametrize("alpha", [0.02, 0.3, 1.0])
@pytest.mark.parametrize("theta_i_deg", [0.0, 60.0, 88.0])
def test_albedo_at_most_one_and_height_correlated_above_separable(name, alpha, theta_i_deg):
    ti = np.radians(theta_i_deg)
    a = {}
    for masking in ("height-correlated", "separable"):
        spec = ModelSpec.parse(name, fresnel="none", masking=masking)
        a[masking] = _albedo(spec, {"alpha": alpha, "ks": 1.0}, ti)
    assert 0.0 < a["separable"] <= a["height-correlated"] + 1e-12
    assert a["height-correlated"] <= 1.0 + 1e-4
    if theta_i_deg == 0.0:
        assert a["separable"] == pytest.approx(a["height-correlated"], rel=1e-12)
        if name == "ggx":  # the coarse integrator against the fine 1-D one
            assert a["separable"] == pytest.approx(
                _normal_incidence_albedo(alpha, "separable"), abs=5e-4
            )


def test_specular_energy_with_fresnel_at_most_one():
    spec = ModelSpec.parse("ggx", fresnel="schlick")
    params = {"alpha": 0.3, "ks": 1.0, "F0_R": 1.0, "F0_G": 0.5, "F0_B": 0.04}
    for ti in np.radians([0.0, 60.0, 85.0]):
        alb = _albedo(spec, params, ti)
        assert 0.0 < alb <= 1.0


def test_masking_forms_and_limits():
    c = np.array([1.0, 0.5, 1e-3, 0.0, -0.2])
    for name in ndf.NDFS:
        lam = ndf.NDFS[name][1](c, 0.3)
        assert lam[0] == 0.0
        assert np.all(np.isinf(lam[3:]))
        g1 = ndf.smith_g1(c, 0.3, ndf=name)
        hc = ndf.smith_g(c, c[::-1], 0.3, ndf=name)
        sep = ndf.smith_g(c, c[::-1], 0.3, ndf=name, masking="separable")
        np.testing.assert_allclose(sep, g1 * g1[::-1])
        np.testing.assert_allclose(hc, 1.0 / (1.0 + lam + lam[::-1]))
        assert np.all(hc >= sep)
    with pytest.raises(ValueError, match="valid: ggx, beckmann"):
        ndf.smith_g(0.5, 0.5, 0.1, ndf="phong")
    with pytest.raises(ValueError, match="masking"):
        ndf.smith_g(0.5, 0.5, 0.1, masking="v-cavity")


def test_alpha_broadcasts():
    alpha = np.array([[1e-4], [0.1], [1.0]])
    cos = np.array([1.0, 0.7, 0.1])
    assert ndf.ggx_d(cos, alpha).shape == (3, 3)
    assert ndf.smith_g(cos, cos, alpha, ndf="beckmann").shape == (3, 3)
    np.testing.assert_allclose(ndf.ggx_d(1.0, alpha[:, 0]), 1.0 / (np.pi * alpha[:, 0] ** 2))
