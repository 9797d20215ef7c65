"""Synthetic presets and tables: priors, masks, noise statistics, visibility of the lobe."""

import functools

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.io.sources import open_source
from bayesbrdf.io.synthetic import (
    PRESETS,
    preset_truth,
    synthetic_table,
    table_from_truth,
)
from bayesbrdf.physics.geometry import bin_angles

# Default priors of DESIGN §6, written out: (low, high) of each parameter's support.
PRIORS = {
    "alpha": (1e-4, 1.0),
    "ks": (1e-3, 100.0),
    "F0": (0.0, 1.0),
    "kd": (0.0, 1.0),
    "psd_A": (1e-6, 1e4),
    "psd_b": (0.01, 500.0),
    "psd_c": (0.05, 10.0),
    "ndf_tau": (0.0, np.inf),
}
LAM = np.array([0.645, 0.526, 0.444])


def base(name):
    return name[:-2] if name[-2:] in ("_R", "_G", "_B") else name


@functools.cache
def noiseless(name):
    return synthetic_table(name, noise=0.0)


def cos_io(convention="centre"):
    th, td, pd = bin_angles(convention)
    th, td, pd = th[:, None, None], td[None, :, None], pd[None, None, :]
    a = np.cos(th) * np.cos(td)
    b = np.sin(th) * np.sin(td) * np.cos(pd)
    return a - b, a + b


def test_presets_are_strictly_inside_the_default_priors():
    required = {
        "metal-diffraction",
        "plastic",
        "metal-no-diffraction",
        "wavelength-free",
        "wavelength-inconsistent",
        "sharp",
    }
    assert required <= set(PRESETS)
    seeds = [p.seed for p in PRESETS.values()]
    assert len(set(seeds)) == len(seeds)
    for name, p in PRESETS.items():
        spec = p.spec
        params = p.parameters
        assert set(params) == set(spec.parameter_names), name
        assert spec.has_lambert and spec.specular in ("ggx", "tabulated"), name
        assert spec.fresnel == "schlick" and spec.masking == "height-correlated"
        assert 0.01 <= p.noise <= 0.02
        for k, v in params.items():
            if k.startswith("ndf_c"):  # unbounded, under the joint smoothness prior
                continue
            low, high = PRIORS[base(k)]
            assert low < v < high, (name, k, v)
    assert PRESETS["sharp"].parameters["alpha"] == 2e-3
    assert PRESETS["metal-no-diffraction"].spec.diffraction is None
    assert PRESETS["wavelength-free"].spec.diffraction == "diffraction-achromatic"
    assert PRESETS["plastic"].parameters["F0_G"] == 0.04


def test_wavelength_inconsistent_breaks_both_hypotheses():
    p = PRESETS["wavelength-inconsistent"].parameters
    assert PRESETS["wavelength-inconsistent"].spec.diffraction == "diffraction-free"
    for c, i in (("R", 0), ("B", 2)):
        ratio = p[f"psd_b_{c}"] / p["psd_b_G"]
        assert abs(ratio - 1.0) > 0.3  # H_lambda predicts 1
        assert abs(ratio - LAM[i] / LAM[1]) > 0.3  # H_0 predicts λ_c/λ_G


def test_mask_is_exactly_the_horizon_at_bin_angles():
    for convention in ("centre", "lower"):
        t = (
            noiseless("plastic")
            if convention == "centre"
            else synthetic_table("plastic", noise=0.0, convention=convention)
        )
        ci, co = cos_io(convention)
        expected = (ci > 0) & (co > 0)
        for c in range(3):
            np.testing.assert_array_equal(t.mask[..., c], expected)
        assert np.all(t.values[~t.mask] == 0.0)
        assert np.all(t.values[t.mask] > 0.0) and np.all(np.isfinite(t.values))
        assert t.convention == convention


def test_noise_is_mean_one_log_normal():
    clean = noiseless("metal-diffraction")
    noisy = synthetic_table("metal-diffraction")
    s = PRESETS["metal-diffraction"].noise
    r = np.log(noisy.values[noisy.mask] / clean.values[clean.mask])
    n = r.size
    assert abs(r.mean() + s * s / 2) < 5 * s / np.sqrt(n)
    assert r.std() == pytest.approx(s, rel=0.01)
    ratio = noisy.values[noisy.mask] / clean.values[clean.mask]
    assert abs(ratio.mean() - 1.0) < 5 * s / np.sqrt(n)
    # A different seed gives different noise (reproducibility: the CLI's byte-for-byte test).
    other = synthetic_table("metal-diffraction", seed=7)
    assert not np.array_equal(other.values, noisy.values)
    assert other.provenance["truth"]["seed"] == 7


def _cell_shares(table, name):
    """φd means of the diffraction share and of the total, over fully measurable cells."""
    from bayesbrdf.physics.lobes import evaluate_components

    th, td, pd = bin_angles(table.convention)
    p = PRESETS[name]
    parts = evaluate_components(
        p.spec, p.parameters, th[:, None, None], td[None, :, None], pd[None, None, :]
    )
    total = sum(parts.values()).mean(axis=2)
    diffraction = parts.get("diffraction", np.zeros_like(parts["lambert"])).mean(axis=2)
    return np.divide(diffraction, total, out=np.zeros_like(total), where=total > 0)


def _discriminable_cells():
    th, td, _ = bin_angles("centre")
    s = np.sin(th)[:, None] * np.sin(td)[None]
    c = np.cos(th)[:, None] * np.cos(td)[None]
    delta = s / np.hypot(s, c)
    full = (th[:, None] + td[None]) < np.pi / 2
    return full & (delta > 0.3) & (td[None] < np.radians(80.0))


def test_metal_diffraction_lobe_is_visible_away_from_the_peak():
    t = noiseless("metal-diffraction")
    share = _cell_shares(t, "metal-diffraction")
    cells = _discriminable_cells()
    for c in range(3):
        assert np.count_nonzero(cells & (share[..., c] > 0.5)) >= 300
    # The knee b f = 1 lies well inside the observed f range [0, f_max].
    th, td, _ = bin_angles("centre")
    x = 2 * np.sin(th)[:, None] * np.cos(td)[None]
    f_max = x[(th[:, None] + td[None]) < np.pi / 2].max() / LAM
    b = PRESETS["metal-diffraction"].parameters["psd_b"]
    assert np.all(b * f_max > 3.0)


def test_plastic_diffraction_is_weak():
    share = _cell_shares(noiseless("plastic"), "plastic")
    assert share[_discriminable_cells()].max() < 0.2


def test_truth_round_trip_and_provenance():
    t = noiseless("sharp")
    truth = t.provenance["truth"]
    assert t.provenance["kind"] == "synthetic" and t.provenance["preset"] == "sharp"
    assert truth["noise"] == 0.0 and truth["parameters"]["alpha"] == 2e-3
    for key in ("model", "fresnel", "masking", "spectral", "wavelengths", "seed", "parameters"):
        assert key in truth
    again = table_from_truth(truth)
    np.testing.assert_array_equal(again.values, t.values)
    assert preset_truth("sharp")["noise"] == PRESETS["sharp"].noise


def test_source_parser_opens_presets():
    t = open_source("synthetic:metal-no-diffraction", synthetic_noise=0.0)
    assert t.provenance["source"] == "synthetic:metal-no-diffraction"
    assert t.values.shape == (90, 90, 180, 3)


def test_bad_input():
    with pytest.raises(BadInput, match="valid presets: metal-diffraction, plastic"):
        synthetic_table("gold")
    with pytest.raises(BadInput, match="noise must be >= 0"):
        synthetic_table("plastic", noise=-0.1)
    truth = preset_truth("plastic")
    with pytest.raises(BadInput, match="unknown key 'colour'"):
        table_from_truth({**truth, "colour": 1})
    params = {k: v for k, v in truth["parameters"].items() if k != "alpha"}
    with pytest.raises(BadInput, match="missing parameter 'alpha'"):
        table_from_truth({**truth, "parameters": params})
    with pytest.raises(BadInput, match="'psd_c' must be a number"):
        table_from_truth({**truth, "parameters": {**truth["parameters"], "psd_c": "2"}})
    with pytest.raises(BadInput, match="unknown Fresnel form 'fresnell'"):
        table_from_truth({**truth, "fresnel": "fresnell"})
