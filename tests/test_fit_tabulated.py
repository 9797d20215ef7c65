"""Fitting the tabulated NDF to synthetic:two-lobe-diffraction (neither GGX nor Beckmann).

``fit_table`` seeds a tabulated NDF's MAP search itself: the MAP of the same model with a GGX
lobe, mapped into the tabulated model (:func:`bayesbrdf.physics.tabulated.tabulated_from_ggx`),
beside GGX-shaped prior draws (:func:`~bayesbrdf.physics.tabulated.tabulated_candidates`). No
truth goes in. Both tests take minutes (two MAP searches and a fit), hence ``slow``.
"""

import numpy as np
import pytest

from bayesbrdf.fitting import FitOptions, fit_table, run_summary, with_quick
from bayesbrdf.io.sources import open_source
from bayesbrdf.io.synthetic import preset_truth
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.physics.tabulated import spline_ndf

SOURCE = "synthetic:two-lobe-diffraction"
SPEC = ModelSpec.parse("lambert+tabulated+diffraction")
NAMES = (*SPEC.parameter_names, "sigma0")
PHYSICAL = ("kd_R", "kd_G", "kd_B", "ks", "F0_R", "F0_G", "F0_B", "psd_A", "psd_b", "psd_c")


def _draws(out) -> dict[str, np.ndarray]:
    post = out.run["posterior"].to_dataset()
    return {n: np.asarray(post[n].values).ravel() for n in NAMES}


def _d_band(draws, theta_h):
    coef = np.stack([draws[n] for n in SPEC.ndf_coefficient_names], axis=1)
    log_d = spline_ndf(SPEC.ndf_knots).log_d_theta(theta_h, coef)
    return np.quantile(log_d, [0.03, 0.97], axis=0)


@pytest.mark.slow
def test_quick_fit_is_finite_recorded_and_near_the_truth():
    truth = preset_truth("two-lobe-diffraction")["parameters"]
    table = open_source(SOURCE)
    out = fit_table(table, SPEC, with_quick(FitOptions()))
    draws = _draws(out)
    assert all(np.all(np.isfinite(v)) for v in draws.values())
    assert out.run.attrs["model"] and "tabulated" in str(out.run.attrs["model"])
    mean = {n: float(v.mean()) for n, v in draws.items()}
    # What a quick run guarantees: the physical parameters in the right region, not an HDI.
    for name in ("ks", "psd_b", "psd_c"):
        assert mean[name] == pytest.approx(truth[name], rel=0.5), name
    assert mean["psd_A"] == pytest.approx(truth["psd_A"], rel=0.8)
    for c in "RGB":
        assert abs(mean[f"F0_{c}"] - truth[f"F0_{c}"]) < 0.2
    th = np.radians(np.linspace(0.0, 60.0, 61))
    log_true = spline_ndf(SPEC.ndf_knots).log_d_theta(
        th, np.array([truth[n] for n in SPEC.ndf_coefficient_names])
    )
    coef = np.array([mean[n] for n in SPEC.ndf_coefficient_names])
    log_mean = spline_ndf(SPEC.ndf_knots).log_d_theta(th, coef)
    assert np.sqrt(np.mean((log_mean - log_true) ** 2)) < 0.5
    mg = run_summary(out.run)["micro_geometry"]
    assert mg["available"] and mg["ndf"] == "tabulated" and mg["half_width"]["unit"] == "deg"
    true_half = np.degrees(
        spline_ndf(SPEC.ndf_knots).half_width(
            np.array([truth[n] for n in SPEC.ndf_coefficient_names])
        )
    )
    assert mg["half_width"]["mean"] == pytest.approx(float(true_half), rel=0.3)


def test_derived_half_width_and_equivalent_alpha_of_a_ggx_shaped_spline():
    """The run's derived quantities of a tabulated NDF, on splines fitted to known GGX lobes."""
    from bayesbrdf.fitting import _derived, micro_geometry
    from bayesbrdf.physics.ndf import ggx_d

    spec = ModelSpec.parse("lambert+tabulated+diffraction", ndf_knots=16)
    names = (*spec.parameter_names, "sigma0")
    ndf = spline_ndf(16)
    x = np.ones((2, len(names)))
    cols = [names.index(n) for n in spec.ndf_coefficient_names]
    for row, alpha in enumerate((0.08, 0.3)):
        x[row, cols] = ndf.fit(lambda th, a=alpha: np.log(ggx_d(np.cos(th), a)))
    d = _derived(spec)(x)
    assert set(d) == {"ndf_half_width", "alpha_equivalent"}
    np.testing.assert_allclose(d["alpha_equivalent"], [0.08, 0.3], rtol=0.03)
    np.testing.assert_allclose(d["ndf_half_width"], np.degrees(ndf.half_width(x[:, cols])))
    stat = {"mean": 0.1, "hdi_low": 0.09, "hdi_high": 0.11}
    params = {n: stat for n in ("alpha_equivalent", "ndf_half_width", "psd_b", "psd_c")}
    mg = micro_geometry(params, spec.to_dict())
    assert mg["available"] and mg["alpha"]["mean"] == 0.1 and "half_width" in mg
    assert _derived(ModelSpec.parse("lambert+ggx+diffraction")) is None


@pytest.mark.slow
def test_default_fit_recovers_the_parameters_and_d():
    truth = preset_truth("two-lobe-diffraction")["parameters"]
    table = open_source(SOURCE)
    out = fit_table(table, SPEC, FitOptions())
    draws = _draws(out)
    # The reduced data pin the parameters to ~1e-4 relative, the size of the plan's own
    # accuracy budget (DESIGN §2.7: exact within 1e-3 in log ρ, measured <= 2e-4): the
    # interval is widened by 1e-3 of the value, and the misses are reported together.
    misses = []
    for name in PHYSICAL:
        lo, hi = np.quantile(draws[name], [0.03, 0.97])
        pad = 1e-3 * abs(truth[name])
        print(f"{name}: truth {truth[name]:.6g}, 94 % interval [{lo:.6g}, {hi:.6g}]")
        if not lo - pad <= truth[name] <= hi + pad:
            misses.append((name, lo, hi, truth[name]))
    assert not misses, misses
    th = np.radians(np.linspace(0.0, 70.0, 71))
    log_true = spline_ndf(SPEC.ndf_knots).log_d_theta(
        th, np.array([truth[n] for n in SPEC.ndf_coefficient_names])
    )
    lo, hi = _d_band(draws, th)
    # The band is as narrow as the parameters' (~1e-3 in log D): padded by 0.01 (1 % in D).
    miss = np.maximum(lo - log_true, log_true - hi)
    print(f"log D: band width median {np.median(hi - lo):.2e}, largest miss {miss.max():.2e}")
    assert np.all(miss <= 0.01), miss
