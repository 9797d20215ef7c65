"""The reference model evaluation against formulas written out in the test."""

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.physics import lobes, spectral
from bayesbrdf.physics.geometry import half_diff_to_io
from bayesbrdf.physics.model import ModelSpec

RNG = np.random.default_rng(7)
LAM = np.array([0.645, 0.526, 0.444])

FULL = {
    "kd_R": 0.1,
    "kd_G": 0.2,
    "kd_B": 0.3,
    "alpha": 0.08,
    "ks": 2.0,
    "F0_R": 0.9,
    "F0_G": 0.7,
    "F0_B": 0.5,
    "psd_A": 3.0,
    "psd_b": 2.0,
    "psd_c": 2.5,
}


def random_angles(n=500):
    th = RNG.uniform(0.0, np.pi / 2, n)
    td = RNG.uniform(0.0, np.pi / 2, n)
    pd = RNG.uniform(0.0, 2 * np.pi, n)
    return th, td, pd


def k_corr(f, a, b, c):
    return a * (1.0 + (b * f) ** 2) ** (-(c + 1.0) / 2.0)


def test_full_model_against_written_out_formula():
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    th, td, pd = random_angles()
    wi, wo = half_diff_to_io(th, td, pd)
    ci, co = wi[:, 2], wo[:, 2]
    a = FULL["alpha"]
    h = (wi + wo) / np.linalg.norm(wi + wo, axis=1, keepdims=True)
    cos_h, cos_d = h[:, 2], np.sum(wi * h, axis=1)
    d = a**2 / (np.pi * ((a**2 - 1) * cos_h**2 + 1) ** 2)
    lam = lambda c: (-1 + np.sqrt(1 + a**2 * (1 - c**2) / c**2)) / 2  # noqa: E731
    above = (ci > 0) & (co > 0)
    ci_s, co_s = np.where(above, ci, 0.5), np.where(above, co, 0.5)
    g = 1 / (1 + lam(ci_s) + lam(co_s))
    f0 = np.array([FULL["F0_R"], FULL["F0_G"], FULL["F0_B"]])
    fres = f0 + (1 - f0) * (1 - cos_d[:, None]) ** 5
    spec_lobe = FULL["ks"] * fres * (g * d / (4 * ci_s * co_s))[:, None]
    x = np.hypot((wi + wo)[:, 0], (wi + wo)[:, 1])
    diff = k_corr(x[:, None] / LAM, FULL["psd_A"], FULL["psd_b"], FULL["psd_c"])
    kd = np.array([0.1, 0.2, 0.3]) / np.pi
    expected = np.where(above[:, None], kd + spec_lobe + diff, 0.0)
    got = lobes.evaluate(spec, FULL, th, td, pd)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)
    assert above.sum() > 100 and (~above).sum() > 50
    parts = lobes.evaluate_components(spec, FULL, th, td, pd)
    assert set(parts) == {"lambert", "specular", "diffraction"}
    np.testing.assert_allclose(sum(parts.values()), got)


def test_f_coordinate_is_the_tangential_half_vector_length():
    th, td, pd = random_angles(200)
    wi, wo = half_diff_to_io(th, td, pd)
    np.testing.assert_allclose(
        lobes.f_coordinate(th, td), np.hypot((wi + wo)[:, 0], (wi + wo)[:, 1]), atol=1e-12
    )


def test_diffraction_is_a_function_of_f_alone_and_wavelength_consistent():
    spec = ModelSpec.parse("diffraction")
    p = {"psd_A": 1.0, "psd_b": 2.0, "psd_c": 2.5}
    x = 0.6
    th = np.radians([20.0, 35.0, 60.0])
    td = np.arccos(x / (2 * np.sin(th)))
    rho = lobes.evaluate(spec, p, th, td, np.pi / 2)  # both directions above the horizon
    np.testing.assert_allclose(rho, np.broadcast_to(rho[0], rho.shape), rtol=1e-12)
    # Channel c at x equals channel G at x λ_G/λ_c: one curve in f.
    th_r = np.arcsin(x * LAM[1] / LAM[0] / 2.0)
    rho_g = lobes.evaluate(spec, p, th_r, 0.0, 0.0)
    assert rho[0, 0] == pytest.approx(rho_g[1], rel=1e-12)


def test_free_channel_amplitudes_achromatic_and_free_forms():
    th, td = np.radians(30.0), np.radians(20.0)
    x = 2 * np.sin(th) * np.cos(td)
    amps = {"psd_A_R": 1.0, "psd_A_G": 2.0, "psd_A_B": 4.0}
    spec = ModelSpec.parse("diffraction", channel_amplitudes="free")
    got = lobes.evaluate(spec, {**amps, "psd_b": 1.5, "psd_c": 3.0}, th, td, 0.0)
    np.testing.assert_allclose(got, k_corr(x / LAM, np.array([1.0, 2.0, 4.0]), 1.5, 3.0))

    spec = ModelSpec.parse("diffraction-achromatic")
    got = lobes.evaluate(spec, {"psd_A": 2.0, "psd_b": 1.5, "psd_c": 3.0}, th, td, 0.0)
    np.testing.assert_allclose(got, k_corr(x / LAM[1], 2.0, 1.5, 3.0) * np.ones(3))

    spec = ModelSpec.parse("diffraction-free")
    per = {}
    a, b, c = np.array([1.0, 2.0, 3.0]), np.array([0.5, 1.0, 4.0]), np.array([1.5, 2.0, 6.0])
    for i, ch in enumerate("RGB"):
        per |= {f"psd_A_{ch}": a[i], f"psd_b_{ch}": b[i], f"psd_c_{ch}": c[i]}
    got = lobes.evaluate(spec, per, th, td, 0.0)
    np.testing.assert_allclose(got, k_corr(x / LAM, a, b, c))


def test_free_wavelengths():
    spec = ModelSpec.parse("diffraction", free_wavelengths=True)
    p = {"psd_A": 1.0, "psd_b": 2.0, "psd_c": 2.0, "lambda_R_over_G": 1.3, "lambda_B_over_G": 0.8}
    th, td = 0.4, 0.3
    x = 2 * np.sin(th) * np.cos(td)
    lam = LAM[1] * np.array([1.3, 1.0, 0.8])
    np.testing.assert_allclose(lobes.evaluate(spec, p, th, td, 0.0), k_corr(x / lam, 1.0, 2.0, 2.0))
    spec_bands = ModelSpec.parse("diffraction", free_wavelengths=True, spectral="bands:9")
    with pytest.raises(BadInput, match="free wavelengths"):
        lobes.evaluate(spec_bands, p, th, td, 0.0)


def test_rayleigh_rice():
    spec = ModelSpec.parse("ggx+rayleigh-rice", fresnel="dielectric")
    p = {"alpha": 0.1, "ks": 1.0, "eta": 1.5, "psd_A": 2e-5, "psd_b": 1.0, "psd_c": 2.0}
    th, td, pd = random_angles(300)
    wi, wo = half_diff_to_io(th, td, pd)
    ci, co = wi[:, 2], wo[:, 2]
    above = (ci > 0) & (co > 0)
    x = 2 * np.sin(th) * np.cos(td)
    c, eta = np.cos(td), 1.5
    g = np.sqrt(eta**2 + c**2 - 1)
    fres = 0.5 * ((g - c) / (g + c)) ** 2 * (1 + ((c * (g + c) - 1) / (c * (g - c) + 1)) ** 2)
    s = k_corr(x[:, None] / LAM, 2e-5, 1.0, 2.0)
    rr = 16 * np.pi**2 / LAM**4 * (ci * co * fres)[:, None] * s
    got = lobes.evaluate_components(spec, p, th, td, pd)["diffraction"]
    np.testing.assert_allclose(got, np.where(above[:, None], rr, 0.0), rtol=1e-10, atol=1e-15)


def test_bands_mode():
    th, td = np.radians([5.0, 30.0, 60.0]), np.radians(25.0)
    x = 2 * np.sin(th) * np.cos(td)
    p = {"psd_A": 1.0, "psd_b": 2.0, "psd_c": 2.5}
    wl, w = spectral.band_weights(41)
    expected = (k_corr(x[:, None, None] / wl, 1.0, 2.0, 2.5) * w).sum(-1) / w.sum(-1)
    got = lobes.evaluate(ModelSpec.parse("diffraction", spectral="bands:41"), p, th, td, 0.0)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    # A flat lobe (b → 0) is the same in every mode.
    flat = {"psd_A": 1.0, "psd_b": 1e-9, "psd_c": 2.5}
    for mode in ("effective", "bands:9", "bands:81"):
        rho = lobes.evaluate(ModelSpec.parse("diffraction", spectral=mode), flat, th, td, 0.0)
        np.testing.assert_allclose(rho, 1.0, rtol=1e-12)
    # The achromatic lobe in bands mode sits at the G centroid.
    cen = spectral.band_centroids(41)
    got = lobes.evaluate(
        ModelSpec.parse("diffraction-achromatic", spectral="bands:41"), p, th, td, 0
    )
    np.testing.assert_allclose(got, k_corr(x[:, None] / cen[1], 1.0, 2.0, 2.5) * np.ones(3))


def test_metal_conductor_effective_and_bands():
    th, td = np.radians(1.0), np.radians(0.5)
    p = {"alpha": 0.2}
    spec = ModelSpec.parse(
        "ggx", fresnel="conductor", metal="Au", wavelengths=(0.64516, 0.55, 0.45)
    )
    assert spec.fixed_parameters() == {"ks": 1.0}
    spec_ref = ModelSpec.parse("ggx", fresnel="conductor")
    n, k = 0.1712, 3.1147  # the published gold value at 645.16 nm
    ref = {"alpha": 0.2, "n_R": n, "k_R": k, "n_G": 1, "k_G": 0, "n_B": 1, "k_B": 0}
    got = lobes.evaluate(spec, p, th, td, 0.0)
    spec_only = lobes.evaluate(spec_ref, ref | {"ks": 1.0}, th, td, 0.0)
    unit = lobes.evaluate(ModelSpec.parse("ggx", fresnel="none"), p | {"ks": 1.0}, th, td, 0.0)
    assert got[0] == pytest.approx(spec_only[0], rel=1e-3)
    assert got[0] / unit[0] == pytest.approx(0.9382, abs=2e-4)
    # Gold reflects red more than blue; bands mode averages spectral F over each channel.
    bands = ModelSpec.parse("ggx", fresnel="conductor", metal="Au", spectral="bands:41")
    gb = lobes.evaluate(bands, p, th, td, 0.0) / unit
    assert gb[0] > gb[1] > gb[2]
    assert np.all((gb > 0.3) & (gb < 1.0))


def test_lambert_albedo_and_horizon():
    spec = ModelSpec.parse("lambert")
    p = {"kd_R": 0.2, "kd_G": 0.5, "kd_B": 1.0}
    rho = lobes.evaluate(spec, p, 0.2, 0.3, np.array([0.0, 1.0]))
    np.testing.assert_allclose(rho, np.array([[0.2, 0.5, 1.0]] * 2) / np.pi)
    # θh + θd > 90° at φd = 0 puts the incoming direction below the horizon.
    below = lobes.evaluate(spec, p, np.radians(60.0), np.radians(50.0), 0.0)
    np.testing.assert_array_equal(below, 0.0)


@pytest.mark.parametrize(
    "model",
    ["lambert+ggx+diffraction", "beckmann+rayleigh-rice", "lambert+ggx+diffraction-free"],
)
def test_reciprocity_and_non_negativity(model):
    masking = "separable" if "beckmann" in model else "height-correlated"
    spec = ModelSpec.parse(model, masking=masking)
    params = {n: 0.5 for n in spec.parameter_names}
    params |= {"alpha": 0.3, "psd_c": 2.0} if "psd_c" in params else {"alpha": 0.3}
    wi = RNG.normal(size=(400, 3))
    wo = RNG.normal(size=(400, 3))
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    a = lobes.evaluate_directions(spec, params, wi, wo)
    b = lobes.evaluate_directions(spec, params, wo, wi)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-14)
    assert np.all(a >= 0) and np.all(np.isfinite(a))
    below = (wi[:, 2] <= 0) | (wo[:, 2] <= 0)
    assert below.any() and np.all(a[below] == 0.0) and np.all(a[~below] > 0.0)


def test_evaluate_directions_matches_half_angle_evaluation():
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    th = RNG.uniform(0, 1.2, 100)
    td = RNG.uniform(0, 0.3, 100)
    pd = RNG.uniform(0, np.pi, 100)
    wi, wo = half_diff_to_io(th, td, pd, phi_h=RNG.uniform(0, 2 * np.pi, 100))
    np.testing.assert_allclose(
        lobes.evaluate_directions(spec, FULL, wi, wo),
        lobes.evaluate(spec, FULL, th, td, pd),
        rtol=1e-8,
    )


def test_grid_broadcast_shape():
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    th, td, pd = np.linspace(0, 1.5, 7), np.linspace(0, 1.5, 5), np.linspace(0, np.pi, 4)
    rho = lobes.evaluate(spec, FULL, th[:, None, None], td[None, :, None], pd[None, None, :])
    assert rho.shape == (7, 5, 4, 3)
    np.testing.assert_allclose(rho[3, 2, 1], lobes.evaluate(spec, FULL, th[3], td[2], pd[1]))


def test_parameter_errors():
    spec = ModelSpec.parse("lambert+ggx+diffraction")
    missing = {k: v for k, v in FULL.items() if k != "psd_b"}
    with pytest.raises(BadInput, match="missing parameter 'psd_b'"):
        lobes.evaluate(spec, missing, 0.1, 0.1, 0.1)
    with pytest.raises(BadInput, match="unknown parameter 'eta'"):
        lobes.evaluate(spec, FULL | {"eta": 1.5}, 0.1, 0.1, 0.1)
    with pytest.raises(BadInput, match="'alpha' = 0.0 out of range"):
        lobes.evaluate(spec, FULL | {"alpha": 0.0}, 0.1, 0.1, 0.1)
    with pytest.raises(BadInput, match="auto"):
        lobes.evaluate(ModelSpec.parse("lambert+auto"), FULL, 0.1, 0.1, 0.1)
