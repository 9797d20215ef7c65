"""Tabulated-NDF truths: the two-lobe preset, and GGX-mixture truths masked by their own D."""

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.io.synthetic import (
    PRESETS,
    TWO_LOBES,
    mixture_coefficients,
    mixture_d,
    preset_truth,
    synthetic_table,
    table_from_truth,
)
from bayesbrdf.physics.fresnel import fresnel_schlick
from bayesbrdf.physics.geometry import bin_angles, cos_theta_io
from bayesbrdf.physics.ndf import ggx_lambda
from bayesbrdf.physics.psd import psd_2015

PRESET = "two-lobe-diffraction"


def _independent_rho(truth: dict, ih: int, jd: int, kp: int) -> np.ndarray:
    """ρ at one bin: cos θ Λ of a mixture is the mixture of the lobes' (it is linear in D)."""
    p = truth["parameters"]
    th, td, pd = (a[i] for a, i in zip(bin_angles("centre"), (ih, jd, kp), strict=True))
    ci, co = cos_theta_io(th, td, pd)
    mix = truth["ndf_mixture"]
    cl_i = sum(w * ci * ggx_lambda(ci, a) for w, a in mix)
    cl_o = sum(w * co * ggx_lambda(co, a) for w, a in mix)
    g_4cc = 1.0 / (4.0 * (ci * co + co * cl_i + ci * cl_o))
    f = fresnel_schlick(np.cos(td), np.array([p[f"F0_{c}"] for c in "RGB"]))
    spec = p["ks"] * f * mixture_d(mix, np.cos(th)) * g_4cc
    kd = np.array([p[f"kd_{c}"] for c in "RGB"]) / np.pi
    x = 2.0 * np.sin(th) * np.cos(td) / np.asarray(truth["wavelengths"])
    return kd + spec + psd_2015(x, p["psd_A"], p["psd_b"], p["psd_c"])


def test_a_mixture_truth_is_its_mixture_with_its_own_masking():
    truth = dict(preset_truth(PRESET), ndf_mixture=[list(lobe) for lobe in TWO_LOBES])
    table = table_from_truth(truth, noise=0.0)
    assert np.all(np.isfinite(table.values))
    for ih, jd, kp in ((3, 10, 20), (20, 40, 90), (60, 30, 5), (10, 85, 170)):
        if table.mask[ih, jd, kp, 0]:
            np.testing.assert_allclose(
                table.values[ih, jd, kp], _independent_rho(truth, ih, jd, kp), rtol=1e-6
            )
    assert table.provenance["truth"]["ndf_mixture"] == truth["ndf_mixture"]
    # Without the mixture the same truth is the spline itself: close, not equal.
    spline = synthetic_table(PRESET, noise=0.0)
    ratio = np.log(spline.values[table.mask] / table.values[table.mask])
    assert 1e-4 < np.sqrt(np.mean(ratio**2)) < 0.2


def test_the_preset_is_the_spline_closest_to_two_lobes():
    from bayesbrdf.physics.ndf import beckmann_d, ggx_d
    from bayesbrdf.physics.tabulated import spline_ndf

    truth = preset_truth(PRESET)
    assert truth["model"] == "lambert+tabulated+diffraction" and "ndf_mixture" not in truth
    k = truth["ndf_knots"]
    coef = np.array([truth["parameters"][f"ndf_c{i}"] for i in range(1, k)])
    np.testing.assert_allclose(coef, mixture_coefficients(TWO_LOBES, k), atol=2e-6)
    th = np.radians(np.linspace(0.0, 80.0, 200))
    log_d = spline_ndf(k).log_d_theta(th, coef)
    err = log_d - np.log(mixture_d(TWO_LOBES, np.cos(th)))
    assert np.sqrt(np.mean(err**2)) < 0.1
    # Neither GGX nor Beckmann: the best of either over α is far off in log D.
    for d_fn in (ggx_d, beckmann_d):
        with np.errstate(divide="ignore"):  # a narrow Beckmann underflows: infinitely off
            best = min(
                np.sqrt(np.mean((log_d - np.log(d_fn(np.cos(th), a))) ** 2))
                for a in np.geomspace(0.02, 0.6, 60)
            )
        assert best > 0.3
    assert PRESETS[PRESET].ndf_mixture is None


@pytest.mark.parametrize(
    "mixture",
    [[[0.5, 0.1]], [[1.0, 0.0]], [[0.5, 0.1], [0.5, "x"]], "ggx", [], [[0.5, 0.1, 1.0]]],
)
def test_bad_mixtures_are_refused(mixture):
    truth = dict(preset_truth(PRESET), ndf_mixture=mixture)
    with pytest.raises(BadInput, match="ndf_mixture"):
        table_from_truth(truth)


def test_a_mixture_needs_the_tabulated_model():
    truth = dict(preset_truth("metal-diffraction"), ndf_mixture=[[1.0, 0.1]])
    with pytest.raises(BadInput, match="needs the tabulated NDF"):
        table_from_truth(truth)
