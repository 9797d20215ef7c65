"""Fresnel forms against published values and an independent Snell's-law construction."""

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.physics import fresnel


def snell_dielectric(cos_i, eta):
    """Unpolarised reflectance from Snell's law and the s/p amplitude coefficients."""
    sin_t = np.sqrt(1.0 - cos_i**2) / eta
    cos_t = np.sqrt(1.0 - sin_t**2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs**2 + rp**2)


def test_dielectric_published_values():
    f = fresnel.fresnel_dielectric(np.cos(np.radians([0.0, 60.0])), 1.5)
    assert f[0] == pytest.approx(0.04, abs=1e-12)
    assert f[1] == pytest.approx(0.0891867, abs=5e-8)


@pytest.mark.parametrize("eta", [1.0001, 1.33, 1.5, 2.4, 3.0])
def test_dielectric_matches_snell(eta):
    c = np.cos(np.radians(np.linspace(0.0, 89.5, 50)))
    np.testing.assert_allclose(fresnel.fresnel_dielectric(c, eta), snell_dielectric(c, eta))
    assert fresnel.fresnel_dielectric(0.0, eta) == pytest.approx(1.0)


def test_dielectric_total_internal_reflection():
    # Seen from glass (η = 1/1.5), beyond the critical angle of 41.8°.
    assert fresnel.fresnel_dielectric(np.cos(np.radians(50.0)), 1 / 1.5) == 1.0
    below = fresnel.fresnel_dielectric(1.0, 1 / 1.5)
    assert below == pytest.approx(0.04)


def test_gold_at_645_nm():
    n, k = fresnel.metal_ior("Au", 0.64516)
    assert n == pytest.approx(0.1712, abs=5e-5)
    assert k == pytest.approx(3.1147, abs=5e-5)
    f = fresnel.fresnel_conductor(np.cos(np.radians([0.0, 60.0, 80.0])), n, k)
    np.testing.assert_allclose(f, [0.9382, 0.9334, 0.9482], atol=5e-5)
    n645, k645 = fresnel.metal_ior("Au", 0.645)
    assert fresnel.fresnel_conductor(1.0, n645, k645) == pytest.approx(0.9381, abs=5e-5)


def test_conductor_normal_incidence_and_dielectric_limit():
    rng = np.random.default_rng(1)
    n, k = rng.uniform(0.05, 5.0, 200), rng.uniform(0.0, 10.0, 200)
    f0 = ((n - 1) ** 2 + k**2) / ((n + 1) ** 2 + k**2)
    np.testing.assert_allclose(fresnel.fresnel_conductor(1.0, n, k), f0, rtol=1e-12)
    c = np.cos(np.radians(np.linspace(0.0, 89.0, 40)))
    for eta in (1.2, 1.5, 2.5):
        np.testing.assert_allclose(
            fresnel.fresnel_conductor(c, eta, 0.0), fresnel.fresnel_dielectric(c, eta), rtol=1e-10
        )
    np.testing.assert_allclose(fresnel.fresnel_conductor(0.0, n, k), 1.0)


def test_schlick():
    c = np.cos(np.radians([0.0, 45.0, 90.0]))
    f0 = np.array([0.9, 0.5, 0.04])
    f = fresnel.fresnel_schlick(c[:, None], f0)
    np.testing.assert_allclose(f[0], f0)
    np.testing.assert_allclose(f[2], 1.0)
    np.testing.assert_allclose(f[1], f0 + (1 - f0) * (1 - np.sqrt(0.5)) ** 5)


def test_registry():
    assert set(fresnel.FRESNEL_FORMS) == {"schlick", "dielectric", "conductor", "none"}
    assert set(fresnel.FRESNEL_PARAMETERS) == set(fresnel.FRESNEL_FORMS)
    np.testing.assert_array_equal(fresnel.FRESNEL_FORMS["none"](np.zeros(4)), np.ones(4))


@pytest.mark.parametrize("metal", ["Au", "Ag", "Al", "Cu"])
def test_shipped_tables_equal_shared_data(metal, data_dir):
    eta = np.loadtxt(data_dir / "ior" / f"{metal}.eta.spd")
    k = np.loadtxt(data_dir / "ior" / f"{metal}.k.spd")
    wl, n_t, k_t = fresnel.metal_table(metal)
    np.testing.assert_allclose(wl * 1000.0, eta[:, 0], atol=1e-6)
    np.testing.assert_allclose(n_t, eta[:, 1], atol=1e-6)
    np.testing.assert_allclose(k_t, k[:, 1], atol=1e-6)
    # Nodes interpolate to themselves; midpoints to the mean.
    mid = 0.5 * (wl[3] + wl[4])
    n_mid, k_mid = fresnel.metal_ior(metal, mid)
    assert n_mid == pytest.approx(0.5 * (n_t[3] + n_t[4]))
    assert k_mid == pytest.approx(0.5 * (k_t[3] + k_t[4]))


def test_metal_bad_input():
    with pytest.raises(BadInput, match="unknown metal 'Pt'"):
        fresnel.metal_ior("Pt", 0.5)
    with pytest.raises(BadInput, match="outside the Au n,k table"):
        fresnel.metal_ior("Au", [0.5, 1.2])
