"""The wavelength test's pieces against known truth: paired differences, verdict rules, the b
ratios each hypothesis predicts (checked on the physics), knee check, lobe curves, the figure."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bayesbrdf.core.errors import BadInput
from bayesbrdf.dettest.derivatives import AUTO_MIN_CELLS, AUTO_MIN_DELTA
from bayesbrdf.physics.lobes import evaluate_components
from bayesbrdf.physics.model import DEFAULT_WAVELENGTHS, ModelSpec
from bayesbrdf.physics.spectral import band_centroids
from bayesbrdf.residuals import diffraction_cells
from bayesbrdf.wavelength import (
    DSE_FACTOR,
    HYPOTHESES,
    VERDICTS,
    compare_hypotheses,
    cv_method,
    decide,
    hypothesis_options,
    hypothesis_specs,
    knee_check,
    lobe_curves,
    map_parameters,
    nested_below,
    nesting_warnings,
    paired_difference,
    predicted_ratios,
    ratio_summary,
)

BASE = ModelSpec.parse("lambert+ggx")
LAM_R, LAM_G, LAM_B = DEFAULT_WAVELENGTHS


# ---- paired differences -------------------------------------------------------------------------


def test_paired_difference_known_values():
    n = 400
    a = np.linspace(-3.0, 1.0, n)
    assert paired_difference(a + 0.25, a) == pytest.approx((0.25 * n, 0.0), abs=1e-9)
    d = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)  # mean 0, std 1
    delta, dse = paired_difference(a + 2.0 + d, a)
    assert delta == pytest.approx(2.0 * n)
    assert dse == pytest.approx(math.sqrt(n))


def test_paired_difference_is_not_the_difference_of_ses():
    """Correlated pointwise ELPDs: the paired dse is far below sqrt(se_a² + se_b²)."""
    rng = np.random.default_rng(0)
    common = rng.normal(0.0, 5.0, 1000)
    a, b = common + rng.normal(0.1, 0.1, 1000), common
    _, dse = paired_difference(a, b)
    cmp = compare_hypotheses({"H_lambda": a, "H_0": b, "H_free": b})
    naive = math.hypot(cmp["elpd"]["H_lambda"]["se"], cmp["elpd"]["H_0"]["se"])
    assert dse == pytest.approx(math.sqrt(1000) * np.std(a - b))
    assert dse < naive / 20


def test_paired_difference_refuses_unpaired_or_nan():
    with pytest.raises(ValueError):
        paired_difference(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError):
        paired_difference(np.array([0.0, np.nan]), np.zeros(2))


def test_compare_hypotheses_keys_and_orientation():
    rng = np.random.default_rng(1)
    e = {h: rng.normal(size=50) for h in HYPOTHESES}
    cmp = compare_hypotheses(e)
    assert set(cmp["elpd"]) == set(HYPOTHESES)
    assert set(cmp["delta"]) == {"H_lambda-H_0", "H_free-H_lambda", "H_free-H_0"}
    assert cmp["delta"]["H_free-H_0"]["delta"] == pytest.approx(e["H_free"].sum() - e["H_0"].sum())
    assert cmp["elpd"]["H_0"]["se"] == pytest.approx(math.sqrt(50) * e["H_0"].std())


# ---- verdict ------------------------------------------------------------------------------------


def _cmp(elpd: dict, dse: float | dict = 10.0):
    pairs = {}
    for a, b in (("H_lambda", "H_0"), ("H_free", "H_lambda"), ("H_free", "H_0")):
        s = dse[f"{a}-{b}"] if isinstance(dse, dict) else dse
        pairs[f"{a}-{b}"] = {"delta": elpd[a] - elpd[b], "dse": s}
    return elpd, pairs


@pytest.mark.parametrize(
    ("elpd", "expected"),
    [
        ({"H_lambda": 100.0, "H_0": 0.0, "H_free": 110.0}, "consistent"),  # free within 2 dse
        ({"H_lambda": 0.0, "H_0": 100.0, "H_free": 95.0}, "wavelength-independent"),
        ({"H_lambda": 0.0, "H_0": 50.0, "H_free": 200.0}, "inconsistent"),
        ({"H_lambda": 100.0, "H_0": 0.0, "H_free": 200.0}, "inconsistent"),  # not consistent
        ({"H_lambda": 10.0, "H_0": 0.0, "H_free": 5.0}, "inconclusive"),  # 10 < 2 dse
        ({"H_lambda": 0.0, "H_0": 0.0, "H_free": 30.0}, "inconsistent"),
        ({"H_lambda": 0.0, "H_0": 30.0, "H_free": 30.0}, "wavelength-independent"),
    ],
)
def test_decide_rules(elpd, expected):
    verdict, reasons = decide(*_cmp(elpd), n_cells=1000)
    assert verdict == expected
    assert reasons[-1]["code"] == "elpd" and reasons[-1]["verdict"] == expected


ALL = {"H_lambda": True, "H_0": True, "H_free": True}


@pytest.mark.parametrize("h", ["H_lambda", "H_0", "H_free"])
@pytest.mark.parametrize("gate", ["converged", "loo_reliable"])
def test_a_verdict_needs_every_hypothesis_converged_and_reliable(h, gate):
    elpd = {"H_lambda": 1000.0, "H_0": 0.0, "H_free": 1000.0}
    assert decide(*_cmp(elpd), n_cells=500, converged=ALL, loo_reliable=ALL)[0] == "consistent"
    checks = {"converged": ALL, "loo_reliable": ALL, gate: {**ALL, h: False}}
    verdict, reasons = decide(*_cmp(elpd), n_cells=500, **checks)
    code = {"converged": "not-converged", "loo_reliable": "cv-unreliable"}[gate]
    assert verdict == "inconclusive"
    assert [r["code"] for r in reasons] == [f"{code}:{h}", "elpd-alone"]
    assert reasons[-1]["verdict"] == "consistent"


def test_h_free_below_a_model_it_nests_gates_the_verdict():
    n = {"H_lambda": 11, "H_0": 11, "H_free": 17}
    delta = {
        "H_lambda-H_0": {"delta": 0.0, "dse": 1.0},
        "H_free-H_lambda": {"delta": -120.0, "dse": 10.0},  # 6 extra + 2 x 10 < 120
        "H_free-H_0": {"delta": -120.0, "dse": 10.0},
    }
    assert nested_below(delta, n) == ["H_lambda", "H_0"]
    elpd = {"H_lambda": 120.0, "H_0": 120.0, "H_free": 0.0}
    verdict, reasons = decide(elpd, delta, n_cells=500, nested_below=nested_below(delta, n))
    assert verdict == "inconclusive"
    assert [r["code"] for r in reasons][:2] == ["nesting-violated:H_lambda", "nesting-violated:H_0"]


def test_decide_uses_the_paired_dse_of_each_pair():
    elpd = {"H_lambda": 100.0, "H_0": 0.0, "H_free": 100.0}
    big = {"H_lambda-H_0": 60.0, "H_free-H_lambda": 1.0, "H_free-H_0": 1.0}
    assert decide(*_cmp(elpd, big), n_cells=1000)[0] == "inconclusive"  # 100 < 2·60
    small = dict(big, **{"H_lambda-H_0": 40.0})
    assert decide(*_cmp(elpd, small), n_cells=1000)[0] == "consistent"


def test_nesting_warnings_flag_an_h_free_below_the_models_it_nests():
    n = {"H_lambda": 11, "H_0": 11, "H_free": 17}
    # H_free 5 below H_lambda at dse 2.4 (metal-diffraction at 600 steps): the price of its 6
    # extra parameters, no warning; 110 below at dse 53.5 (alum-bronze): 6 + 2 x 53.5 = 113 > 110.
    for d, dse in ((-5.0, 2.4), (-110.0, 53.5)):
        delta = {
            "H_lambda-H_0": {"delta": 1750.0, "dse": 67.7},
            "H_free-H_lambda": {"delta": d, "dse": dse},
            "H_free-H_0": {"delta": 1640.2, "dse": 76.7},
        }
        assert nesting_warnings(delta, n) == []
    delta["H_free-H_lambda"] = {"delta": -120.0, "dse": 53.5}
    (w,) = nesting_warnings(delta, n)
    assert "nests H_lambda" in w and "lower by 120" in w and "6 extra" in w
    # either orientation of a pair
    flipped = {"H_lambda-H_free": {"delta": 120.0, "dse": 53.5}, "H_0-H_free": {"delta": 9.0,
               "dse": 1.0}, "H_lambda-H_0": {"delta": 111.0, "dse": 50.0}}  # fmt: skip
    assert [w.split(" but")[0] for w in nesting_warnings(flipped, n)] == [
        "H_free nests H_lambda",
        "H_free nests H_0",
    ]


def test_decide_small_region_and_knee_make_it_inconclusive():
    elpd = {"H_lambda": 1000.0, "H_0": 0.0, "H_free": 1000.0}
    assert decide(*_cmp(elpd), n_cells=AUTO_MIN_CELLS)[0] == "consistent"
    verdict, reasons = decide(*_cmp(elpd), n_cells=AUTO_MIN_CELLS - 1)
    assert verdict == "inconclusive"
    assert reasons[0]["code"] == "too-few-cells" and "too small" in reasons[0]["message"]
    assert reasons[-1] == {
        "code": "elpd-alone",
        "message": reasons[-1]["message"],
        "verdict": "consistent",
    }
    assert "would say consistent" in reasons[-1]["message"]
    verdict, reasons = decide(*_cmp(elpd), n_cells=5000, knee_in_range=False)
    assert verdict == "inconclusive" and reasons[0]["code"] == "knee-not-observed"
    assert decide(*_cmp(elpd), n_cells=5000, knee_in_range=True)[0] == "consistent"


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3),
    st.lists(st.floats(0.0, 20.0), min_size=3, max_size=3),
)
def test_decide_matches_the_definitions(values, dses):
    """Each definite verdict holds exactly when its §7 condition does, and they exclude."""
    elpd = dict(zip(HYPOTHESES, values, strict=True))
    keys = ("H_lambda-H_0", "H_free-H_lambda", "H_free-H_0")
    elpd, delta = _cmp(elpd, dict(zip(keys, dses, strict=True)))

    def diff(a, b):
        if a == b:
            return 0.0, 0.0
        if f"{a}-{b}" in delta:
            return delta[f"{a}-{b}"]["delta"], delta[f"{a}-{b}"]["dse"]
        return -delta[f"{b}-{a}"]["delta"], delta[f"{b}-{a}"]["dse"]

    best = max(HYPOTHESES, key=elpd.get)
    k = DSE_FACTOR

    def near(h):
        return diff(best, h)[0] <= k * diff(best, h)[1]

    def beats(a, b):
        return diff(a, b)[0] > k * diff(a, b)[1]

    cond = {
        "consistent": near("H_lambda") and beats("H_lambda", "H_0"),
        "wavelength-independent": beats("H_0", "H_lambda") and near("H_0"),
        "inconsistent": beats("H_free", "H_lambda") and beats("H_free", "H_0"),
    }
    assert sum(cond.values()) <= 1
    verdict, _ = decide(elpd, delta, n_cells=10_000)
    assert verdict in VERDICTS
    expected = next((v for v, c in cond.items() if c), "inconclusive")
    assert verdict == expected


# ---- hypotheses and their parametrisation -------------------------------------------------------


def test_hypothesis_specs():
    specs = hypothesis_specs(BASE)
    assert [specs[h].name for h in HYPOTHESES] == [
        "lambert+ggx+diffraction",
        "lambert+ggx+diffraction-achromatic",
        "lambert+ggx+diffraction-free",
    ]
    # A §7 diffraction effect in the base is replaced; options carry over.
    free = ModelSpec.parse(
        "lambert+ggx+diffraction", channel_amplitudes="free", free_wavelengths=True
    )
    specs = hypothesis_specs(free)
    assert specs["H_free"].name.endswith("diffraction-free")
    assert "psd_A_R" in specs["H_lambda"].parameter_names
    assert "psd_A_R" in specs["H_0"].parameter_names
    assert specs["H_lambda"].free_wavelengths
    assert not specs["H_0"].free_wavelengths and not specs["H_free"].free_wavelengths
    assert "lambda_R_over_G" not in specs["H_free"].parameter_names


@pytest.mark.parametrize(
    ("model", "options", "match"),
    [
        ("lambert+ggx+rayleigh-rice", {}, "rayleigh-rice"),
        ("lambert+two-scale", {}, "two-scale is not one of them"),
        ("lambert+auto", {}, "auto"),
        ("lambert+ggx", {"spectral": "bands:9", "free_wavelengths": True}, "effective"),
    ],
)
def test_hypothesis_specs_refuses(model, options, match):
    with pytest.raises(BadInput, match=match):
        hypothesis_specs(ModelSpec.parse(model, **options))


def _params(spec: ModelSpec, rng) -> dict:
    p = {}
    for n in spec.parameter_names:
        if n.startswith("kd_"):
            p[n] = rng.uniform(0.01, 0.2)
        elif n == "alpha":
            p[n] = 0.1
        elif n == "ks":
            p[n] = 1.0
        elif n.startswith("F0_"):
            p[n] = 0.8
        elif n.startswith("psd_A"):
            p[n] = rng.uniform(1.0, 6.0)
        elif n.startswith("psd_b"):
            p[n] = rng.uniform(0.5, 4.0)
        elif n.startswith("psd_c"):
            p[n] = rng.uniform(1.5, 3.5)
        elif n == "lambda_R_over_G":
            p[n] = 1.1
        elif n == "lambda_B_over_G":
            p[n] = 0.9
    return p


def _diffraction(spec, params):
    rng = np.random.default_rng(7)
    th, td = rng.uniform(0.0, 1.3, 200), rng.uniform(0.0, 1.3, 200)
    return evaluate_components(spec, params, th, td, np.zeros(200))["diffraction"]


@pytest.mark.parametrize("source", ["H_lambda", "H_0"])
@pytest.mark.parametrize("amplitudes", ["shared", "free"])
@pytest.mark.parametrize("free_wl", [False, True])
def test_map_parameters_into_h_free_is_exact(source, amplitudes, free_wl):
    """H_free contains H_λ and H_0: the mapped parameters give the same lobe in every channel."""
    base = ModelSpec.parse("lambert+ggx", channel_amplitudes=amplitudes, free_wavelengths=free_wl)
    specs = hypothesis_specs(base)
    p = _params(specs[source], np.random.default_rng(3))
    q = map_parameters(p, specs[source], specs["H_free"])
    np.testing.assert_allclose(
        _diffraction(specs["H_free"], q), _diffraction(specs[source], p), rtol=1e-12
    )


def test_h0_predicts_b_ratios_of_the_wavelength_ratios():
    """Under H_0 the H_free parametrisation has b_c = b λ_c/λ_G (the stated prediction)."""
    specs = hypothesis_specs(BASE)
    p = _params(specs["H_0"], np.random.default_rng(4))
    q = map_parameters(p, specs["H_0"], specs["H_free"])
    assert q["psd_b_R"] / q["psd_b_G"] == pytest.approx(LAM_R / LAM_G)
    assert q["psd_b_B"] / q["psd_b_G"] == pytest.approx(LAM_B / LAM_G)
    q = map_parameters(_params(specs["H_lambda"], np.random.default_rng(5)), specs["H_lambda"],
                       specs["H_free"])  # fmt: skip
    assert q["psd_b_R"] / q["psd_b_G"] == pytest.approx(1.0)
    pred = predicted_ratios(specs["H_lambda"])
    assert pred["b_R/b_G"] == {"H_lambda": 1.0, "H_0": pytest.approx(LAM_R / LAM_G)}
    assert pred["b_B/b_G"]["H_0"] == pytest.approx(0.444 / 0.526)


def test_map_parameters_h_lambda_to_h0_keeps_the_g_channel():
    specs = hypothesis_specs(BASE)
    p = _params(specs["H_lambda"], np.random.default_rng(6))
    q = map_parameters(p, specs["H_lambda"], specs["H_0"])
    assert set(q) == set(specs["H_0"].parameter_names)
    np.testing.assert_allclose(
        _diffraction(specs["H_0"], q)[:, 1], _diffraction(specs["H_lambda"], p)[:, 1], rtol=1e-12
    )


def test_predicted_ratios_bands_and_free_wavelengths():
    spec = hypothesis_specs(ModelSpec.parse("lambert+ggx", spectral="bands:9"))["H_lambda"]
    c = band_centroids(9)
    pred = predicted_ratios(spec)
    assert pred["b_R/b_G"]["H_0"] == pytest.approx(c[0] / c[1])
    assert pred["b_B/b_G"]["H_lambda"] == 1.0
    spec = hypothesis_specs(ModelSpec.parse("lambert+ggx", free_wavelengths=True))["H_lambda"]
    pred = predicted_ratios(spec, (1.0, 1.0))  # sampled ratios 1: H_λ coincides with H_0
    assert pred["b_R/b_G"]["H_lambda"] == pytest.approx(pred["b_R/b_G"]["H_0"])


# ---- posterior-based pieces on fake runs with known draws ---------------------------------------


def _fake_fit(spec: ModelSpec, draws: dict, det=None, reduced=None):
    import xarray as xr

    post = xr.Dataset(
        {n: (("chain", "draw"), np.asarray(v).reshape(4, -1)) for n, v in draws.items()}
    )
    run = xr.DataTree.from_dict({"posterior": post})
    return SimpleNamespace(run=run, spec=spec, dettest=det, reduced=reduced)


def _fake_det(x_lo=0.1, x_hi=1.2):
    th = np.linspace(0.0, 1.5, 90)
    td = np.linspace(0.0, 1.5, 90)
    x = 2.0 * np.sin(th)[:, None] * np.cos(td)[None, :]
    inside = (x > x_lo) & (x < x_hi)
    valid = np.broadcast_to(inside[..., None], (90, 90, 3)).copy()
    return SimpleNamespace(
        theta_h=th,
        theta_d=td,
        valid=valid,
        prior=np.full((90, 90, 3), 0.95),
        delta=np.full((90, 90), AUTO_MIN_DELTA + 0.3),
    )


def test_diffraction_cells_are_the_count_cells():
    from bayesbrdf.dettest.derivatives import n_diffraction_cells

    det = _fake_det()
    det.prior[:10] = 0.5
    det.delta[:, :5] = AUTO_MIN_DELTA - 0.1
    cells = diffraction_cells(det)
    assert cells[..., 0].sum() == n_diffraction_cells(det)
    assert not cells[:10].any() and not cells[:, :5].any()


def test_ratio_summary_contains_generating_ratios():
    rng = np.random.default_rng(8)
    specs = hypothesis_specs(BASE)
    n = 4000
    b_g = rng.lognormal(np.log(2.0), 0.02, n)
    free = _fake_fit(
        specs["H_free"],
        {"psd_b_R": 2.0 * b_g * rng.lognormal(0, 0.01, n), "psd_b_G": b_g,
         "psd_b_B": 0.5 * b_g * rng.lognormal(0, 0.01, n)},
    )  # fmt: skip
    lam = _fake_fit(specs["H_lambda"], {"psd_b": b_g})
    ratios, wl = ratio_summary({"H_free": free, "H_lambda": lam})
    assert wl is None
    r, b = ratios["b_R/b_G"], ratios["b_B/b_G"]
    assert r["hdi_low"] < 2.0 < r["hdi_high"] and b["hdi_low"] < 0.5 < b["hdi_high"]
    assert r["hdi_high"] - r["hdi_low"] == pytest.approx(2 * 1.88 * 0.02, rel=0.15)
    assert r["mean"] == pytest.approx(2.0, rel=0.005)
    assert r["H_lambda"] == 1.0 and r["H_0"] == pytest.approx(LAM_R / LAM_G)


def test_ratio_summary_reports_sampled_wavelengths():
    rng = np.random.default_rng(9)
    specs = hypothesis_specs(ModelSpec.parse("lambert+ggx", free_wavelengths=True))
    n = 4000
    lam = _fake_fit(
        specs["H_lambda"],
        {"psd_b": np.full(n, 2.0), "lambda_R_over_G": rng.normal(1.0, 0.01, n),
         "lambda_B_over_G": rng.normal(1.0, 0.01, n)},
    )  # fmt: skip
    free = _fake_fit(specs["H_free"], {f"psd_b_{c}": np.full(n, 2.0) for c in "RGB"})
    ratios, wl = ratio_summary({"H_free": free, "H_lambda": lam})
    v = wl["lambda_R/lambda_G"]
    assert v["hdi_low"] < 1.0 < v["hdi_high"] and v["H_0"] == 1.0
    assert v["assumed"] == pytest.approx(LAM_R / LAM_G)
    # Sampled ratios near 1 make H_λ predict H_0's b ratios.
    assert ratios["b_R/b_G"]["H_lambda"] == pytest.approx(LAM_R / LAM_G, rel=0.005)


@pytest.mark.parametrize(("b", "inside"), [(2.0, True), (0.05, False), (100.0, False)])
def test_knee_check(b, inside):
    specs = hypothesis_specs(ModelSpec.parse("lambert+ggx", channel_amplitudes="free"))
    det = _fake_det(0.1, 1.2)  # f from 0.1/0.645 = 0.155 to 1.2/0.444 = 2.7 1/µm
    rng = np.random.default_rng(10)
    draws = {"psd_b": b * rng.lognormal(0.0, 0.05, 4000)}
    fits = {h: _fake_fit(specs[h], draws) for h in ("H_lambda", "H_0")}
    res = knee_check(fits, det)
    assert res["in_range"] is inside
    lo, hi = res["f_range"]["H_lambda"]["R"]
    assert lo == pytest.approx(0.1 / LAM_R, rel=0.05) and hi == pytest.approx(1.2 / LAM_R, rel=0.05)
    assert res["f_range"]["H_0"]["R"][1] == pytest.approx(1.2 / LAM_G, rel=0.05)
    assert res["knee_f"]["H_lambda"]["mean"] == pytest.approx(1.0 / b, rel=0.02)


@pytest.mark.parametrize("spectral", ["effective", "bands:9"])
@pytest.mark.parametrize("hyp", ["H_lambda", "H_0"])
def test_lobe_curves_match_the_physics(spectral, hyp):
    """The figure's curve at f in channel c is the model's lobe at x = f λ_c."""
    spec = hypothesis_specs(ModelSpec.parse("lambert+ggx", spectral=spectral))[hyp]
    p = _params(spec, np.random.default_rng(11))
    draws = {n: np.full(8, v) for n, v in p.items()}
    fit = _fake_fit(spec, draws)
    f = np.geomspace(0.05, 3.0, 25)
    curves = lobe_curves(fit, f)
    assert curves.shape == (8, 3, 25)
    lam = band_centroids(9) if spectral != "effective" else np.array(DEFAULT_WAVELENGTHS)
    for c in range(3):
        x = f * lam[c]
        th = np.arcsin(np.clip(x / 2.0, 0.0, 1.0))
        ok = x < 1.99
        expected = evaluate_components(spec, p, th[ok], 0.0, 0.0)["diffraction"][:, c]
        np.testing.assert_allclose(curves[0, c, ok], expected, rtol=1e-10)


# ---- evidence by region, block SEs, the adequacy gate -------------------------------------------


def test_region_masks_partition_the_grid_in_their_order():
    from bayesbrdf.residuals import GRAZING_DEG, REGIONS, SPECULAR_PEAK_DEG, region_masks

    det = _fake_det(0.1, 1.2)
    reg = region_masks(det)
    assert tuple(reg) == REGIONS
    total = sum(m.astype(int) for m in reg.values())
    assert total.shape == (90, 90, 3) and np.all(total == 1)
    th = np.degrees(det.theta_h)[:, None, None]
    td = np.degrees(det.theta_d)[None, :, None]
    diff = diffraction_cells(det)
    np.testing.assert_array_equal(reg["diffraction"], diff)
    np.testing.assert_array_equal(reg["specular"], (th < SPECULAR_PEAK_DEG) & ~diff)
    np.testing.assert_array_equal(
        reg["grazing"], (td > GRAZING_DEG) & ~diff & ~(th < SPECULAR_PEAK_DEG)
    )
    assert reg["specular"].any() and reg["grazing"].any() and reg["rest"].any()


def test_residual_summary_finds_a_known_misfit():
    """Unit-normal residuals everywhere, plus 3 on channel R's diffraction cells only."""
    from bayesbrdf.residuals import region_masks, residual_summary

    det = _fake_det(0.1, 1.2)
    reg = region_masks(det)
    rng = np.random.default_rng(21)
    z = rng.normal(size=(90, 90, 3))
    z[..., 0][reg["diffraction"][..., 0]] += 3.0
    observed = np.ones((90, 90, 3), dtype=bool)
    observed[:, 85:] = False  # the θd cut: nothing observed there
    z[~observed] = np.nan
    s = residual_summary(z, observed, reg)
    for region, mask in reg.items():
        for c, ch in enumerate("RGB"):
            v = z[..., c][mask[..., c] & observed[..., c]]
            assert s[region][ch]["n"] == v.size
            assert s[region][ch]["mean"] == pytest.approx(v.mean())
            assert s[region][ch]["rms"] == pytest.approx(np.sqrt(np.mean(v**2)))
        pooled = z[mask & observed]
        assert s[region]["all"]["rms"] == pytest.approx(np.sqrt(np.mean(pooled**2)))
    d = s["diffraction"]
    assert d["R"]["mean"] == pytest.approx(3.0, abs=0.1)
    assert d["R"]["rms"] == pytest.approx(math.sqrt(10.0), abs=0.15)
    assert abs(d["G"]["mean"]) < 0.1 and d["G"]["rms"] == pytest.approx(1.0, abs=0.1)
    for region in ("specular", "grazing", "rest"):
        assert s[region]["R"]["rms"] == pytest.approx(1.0, abs=0.1)
    empty = residual_summary(z, np.zeros_like(observed), reg)
    assert empty["rest"]["all"] == {"n": 0, "mean": None, "rms": None}


def test_model_inadequate_gates_the_verdict():
    from bayesbrdf.wavelength import MAX_RMS_Z_DIFFRACTION

    elpd = {"H_lambda": 1000.0, "H_0": 0.0, "H_free": 1000.0}
    ok = MAX_RMS_Z_DIFFRACTION * 0.99
    assert decide(*_cmp(elpd), n_cells=500, rms_diffraction=ok)[0] == "consistent"
    assert decide(*_cmp(elpd), n_cells=500, rms_diffraction=None)[0] == "consistent"
    verdict, reasons = decide(*_cmp(elpd), n_cells=500, rms_diffraction=3.2)
    assert verdict == "inconclusive"
    assert [r["code"] for r in reasons] == ["model-inadequate", "elpd-alone"]
    assert "3.20" in reasons[0]["message"] and reasons[-1]["verdict"] == "consistent"
    assert decide(*_cmp(elpd), n_cells=500, rms_diffraction=3.2, max_rms=4.0)[0] == "consistent"
    assert decide(*_cmp(elpd), n_cells=500, rms_diffraction=float("nan"))[0] == "inconclusive"


def test_smooth_misfit_separates_a_smooth_offset_from_white_noise():
    from bayesbrdf.residuals import smooth_misfit

    rng = np.random.default_rng(8)
    th = np.linspace(0.0, 1.5, 90)[:, None, None]
    smooth = 0.15 * np.cos(2.0 * th) * np.ones((90, 90, 3))  # varies slowly across cells
    noise = rng.normal(0.0, 0.03, (90, 90, 3))
    mask = np.zeros((90, 90, 3), dtype=bool)
    mask[20:60, 10:50] = True
    truth = math.sqrt(np.mean(smooth[mask] ** 2))
    s = smooth_misfit(smooth + noise, mask)
    assert s["n"] == mask.sum()
    assert s["noise"] == pytest.approx(0.03, rel=0.05)
    assert s["smooth"] == pytest.approx(truth, rel=0.05)
    assert s["rms"] == pytest.approx(math.sqrt(truth**2 + 0.03**2), rel=0.05)
    # white noise alone: (nearly) no smooth misfit, however large the noise
    pure = smooth_misfit(10.0 * noise, mask)
    assert pure["smooth"] < 0.3 * pure["noise"]  # sqrt of a ~2 % difference of variances
    # unobserved cells are skipped; isolated cells cannot split noise from misfit
    r = smooth + noise
    r[30:40] = np.nan
    assert smooth_misfit(r, mask)["n"] == mask.sum() - 10 * 40 * 3
    lone = np.zeros_like(mask)
    lone[::2, ::2] = True
    s = smooth_misfit(noise, lone)
    assert s["noise"] is None and s["smooth"] == s["rms"]
    assert smooth_misfit(noise, np.zeros_like(mask)) == {
        "n": 0, "rms": None, "noise": None, "smooth": None
    }  # fmt: skip


def _residual_maps(offsets, mask):
    """ResidualMaps whose residual on ``mask`` is a constant per hypothesis."""
    from bayesbrdf.residuals import ResidualMap

    maps = {}
    for h, off in offsets.items():
        r = np.full((90, 90, 3), np.nan)
        r[mask] = off
        maps[h] = ResidualMap(
            name="s", hypothesis=h, theta_h=np.zeros(90), theta_d=np.zeros(90), z=r, r=r,
            regions={"diffraction": mask}, summary={},
        )  # fmt: skip
    return maps


def test_misfit_summary_contrast_is_the_distance_between_predictions():
    from bayesbrdf.wavelength import misfit_summary

    mask = np.zeros((90, 90, 3), dtype=bool)
    mask[10:30, 10:30] = True
    m = misfit_summary(_residual_maps({"H_lambda": 0.02, "H_0": -0.1, "H_free": 0.05}, mask))
    assert m["n"] == mask.sum()
    assert m["smooth"]["H_0"] == pytest.approx(0.1) and m["noise"]["H_0"] == 0.0
    assert m["contrast"]["H_lambda-H_0"] == pytest.approx(0.12)
    assert m["contrast"]["H_free-H_lambda"] == pytest.approx(0.03)
    assert m["contrast"]["H_free-H_0"] == pytest.approx(0.15)


@pytest.mark.parametrize(
    ("elpd", "smooth", "contrast", "gated"),
    [
        # consistent: H_lambda's misfit against its distance from H_0
        ({"H_lambda": 1000.0, "H_0": 0.0, "H_free": 1000.0}, (0.02, 0.2, 0.02), (0.1, 0, 0), False),
        ({"H_lambda": 1000.0, "H_0": 0.0, "H_free": 1000.0}, (0.2, 0.25, 0.2), (0.1, 0, 0), True),
        # wavelength-independent: H_0's misfit against its distance from H_lambda
        ({"H_lambda": 0.0, "H_0": 1000.0, "H_free": 1000.0}, (0.3, 0.05, 0.05), (0.1, 0, 0), False),
        ({"H_lambda": 0.0, "H_0": 1000.0, "H_free": 1000.0}, (0.3, 0.15, 0.15), (0.1, 0, 0), True),
        # inconsistent: H_free's misfit against the closer of the two it rejects
        ({"H_lambda": 0.0, "H_0": 0.0, "H_free": 1000.0}, (0.3, 0.3, 0.05), (0, 0.06, 0.3), False),
        ({"H_lambda": 0.0, "H_0": 0.0, "H_free": 1000.0}, (0.3, 0.3, 0.05), (0, 0.04, 0.3), True),
    ],
)
def test_misfit_exceeds_contrast_gates_the_verdict(elpd, smooth, contrast, gated):
    from bayesbrdf.wavelength import NAMED_BY, PAIRS

    misfit = {
        "smooth": dict(zip(HYPOTHESES, smooth, strict=True)),
        "contrast": {f"{a}-{b}": c for (a, b), c in zip(PAIRS, contrast, strict=True)},
    }
    expected, _ = decide(*_cmp(elpd), n_cells=500)
    assert expected != "inconclusive"
    verdict, reasons = decide(*_cmp(elpd), n_cells=500, misfit=misfit)
    codes = [r["code"] for r in reasons]
    assert (verdict == "inconclusive") is gated and ("misfit-exceeds-contrast" in codes) is gated
    assert reasons[-1]["verdict"] == expected
    # the threshold is on the ratio of the named hypothesis's misfit to its nearest contrast
    named, rejected = NAMED_BY[expected]
    pair = {frozenset(k.split("-", 1)): c for k, c in misfit["contrast"].items()}
    ratio = misfit["smooth"][named] / min(pair[frozenset((named, g))] for g in rejected)
    assert (ratio > 1.0) is gated
    for factor, kept in ((1.01, True), (0.99, False)):
        verdict, _ = decide(*_cmp(elpd), n_cells=500, misfit=misfit, max_misfit=ratio * factor)
        assert (verdict == expected) is kept


def test_cv_unreliable_message_names_the_method():
    elpd = {"H_lambda": 1000.0, "H_0": 0.0, "H_free": 1000.0}
    bad = {**ALL, "H_0": False}
    _, reasons = decide(*_cmp(elpd), n_cells=500, loo_reliable=bad, cv="kfold")
    assert reasons[0]["code"] == "cv-unreliable:H_0" and "K-fold" in reasons[0]["message"]
    _, reasons = decide(*_cmp(elpd), n_cells=500, loo_reliable=bad)
    assert "PSIS-LOO" in reasons[0]["message"]


@pytest.mark.parametrize(
    ("cv", "psis_reliable", "gated_by", "method"),
    [
        ("auto", True, [], "psis"),
        ("auto", False, [], "kfold"),
        # a gate K-fold cannot lift: the refits would not change the verdict
        ("auto", False, ["not-converged:H_free"], "psis"),
        ("auto", False, ["too-few-cells"], "psis"),
        ("kfold", True, ["not-converged:H_free"], "kfold"),
        ("psis", False, [], "psis"),
    ],
)
def test_auto_cross_validation_refits_only_where_it_can_change_the_verdict(
    cv, psis_reliable, gated_by, method
):
    assert cv_method(cv, psis_reliable=psis_reliable, gated_by=gated_by) == method
    # the gates it skips for are the ones decide() applies whatever the ELPDs are
    elpd = {"H_lambda": 1000.0, "H_0": 0.0, "H_free": 1000.0}
    converged = {h: f"not-converged:{h}" not in gated_by for h in HYPOTHESES}
    n_cells = 10 if "too-few-cells" in gated_by else 500
    verdict, _ = decide(*_cmp(elpd), n_cells=n_cells, converged=converged)
    assert (verdict == "inconclusive") == bool(gated_by)


def test_seeded_h_free_runs_as_many_map_starts_as_the_other_hypotheses():
    from bayesbrdf.fitting import FitOptions

    options = FitOptions(n_map_starts=3, n_map_starts_free=9)
    assert hypothesis_options(options, "H_free", seeded=True).n_map_starts_free == 3
    assert hypothesis_options(options, "H_free", seeded=False) == options
    for h in ("H_lambda", "H_0"):
        assert hypothesis_options(options, h, seeded=True) == options
    fewer = FitOptions(n_map_starts=4, n_map_starts_free=2)  # never more than asked for
    assert hypothesis_options(fewer, "H_free", seeded=True) == fewer


def test_compare_hypotheses_with_blocks_and_a_subset():
    from bayesbrdf.cv import block_paired_difference, block_se

    rng = np.random.default_rng(22)
    n = 600
    groups = np.repeat(np.arange(12), 50)
    shared = np.repeat(rng.normal(0.0, 1.0, 12), 50)  # block-correlated difference
    e = {"H_lambda": rng.normal(size=n) + shared, "H_0": rng.normal(size=n), "H_free": shared}
    cmp = compare_hypotheses(e, groups)
    for a, b in (("H_lambda", "H_0"), ("H_free", "H_lambda"), ("H_free", "H_0")):
        v = cmp["delta"][f"{a}-{b}"]
        d, dse_b = block_paired_difference(e[a], e[b], groups)
        _, dse_p = paired_difference(e[a], e[b])
        assert v["delta"] == pytest.approx(d)
        assert (v["dse_block"], v["dse_pointwise"]) == pytest.approx((dse_b, dse_p))
        assert v["dse"] == pytest.approx(max(dse_b, dse_p))
    h = cmp["elpd"]["H_free"]
    assert h["se_block"] == pytest.approx(block_se(e["H_free"], groups))
    assert h["se"] == max(h["se_block"], h["se_pointwise"])
    keep = groups < 6
    sub = compare_hypotheses(e, groups, keep)
    assert sub["n_obs"] == 300
    assert sub["elpd"]["H_0"]["elpd"] == pytest.approx(e["H_0"][keep].sum())
    d, dse_b = block_paired_difference(e["H_lambda"][keep], e["H_0"][keep], groups[keep])
    assert sub["delta"]["H_lambda-H_0"]["dse_block"] == pytest.approx(dse_b)


# ---- options: mixture likelihood, cv, specular --------------------------------------------------


def test_mixture_likelihood_and_bad_cv_options_are_refused():
    from bayesbrdf.fitting import FitOptions
    from bayesbrdf.wavelength import check_wavelength_options

    check_wavelength_options(FitOptions())
    check_wavelength_options(FitOptions(likelihood="student-t"), cv="kfold", k=36)
    for opts, kw, match in (
        (FitOptions(likelihood="mixture"), {}, "mixture.*cannot be cross-validated"),
        (FitOptions(likelihood="mixture"), {"cv": "psis"}, "mixture"),
        (FitOptions(), {"cv": "loo"}, "valid: auto, psis, kfold"),
        (FitOptions(), {"cv": "kfold", "k": 1}, "at least 2"),
        (FitOptions(), {"cv": "auto", "k": 40}, "more folds than the 36 blocks"),
        (FitOptions(), {"fold_steps": 1.5}, "fold_steps"),
    ):
        with pytest.raises(BadInput, match=match):
            check_wavelength_options(opts, **kw)
    check_wavelength_options(FitOptions(), cv="psis", k=1)  # K is not used by PSIS


def test_mixture_is_refused_by_the_test_before_any_fit(monkeypatch):
    import bayesbrdf.wavelength as wl
    from bayesbrdf.fitting import FitOptions

    monkeypatch.setattr(wl, "fit_table", lambda *a, **k: pytest.fail("fitted before the check"))
    with pytest.raises(BadInput, match="mixture"):
        wl.wavelength_test(None, BASE, FitOptions(likelihood="mixture"))


@pytest.mark.parametrize("specular", ["ggx", "beckmann"])
def test_with_specular_replaces_the_lobe_of_every_hypothesis(specular):
    from bayesbrdf.physics.model import SPECULAR_EFFECTS
    from bayesbrdf.wavelength import with_specular

    base = ModelSpec.parse("lambert+ggx", channel_amplitudes="free")
    spec = with_specular(base, specular)
    assert spec.specular == specular and spec.channel_amplitudes == "free"
    assert spec.name == f"lambert+{specular}"
    for h, s in hypothesis_specs(spec).items():
        assert s.specular == specular and s.diffraction == {
            "H_lambda": "diffraction", "H_0": "diffraction-achromatic",
            "H_free": "diffraction-free"}[h]  # fmt: skip
    assert with_specular(base, None) is base
    # every other option survives (the tabulated NDF's knots too)
    knots = ModelSpec.parse("lambert+ggx", ndf_knots=9, spectral="bands:9")
    for s in hypothesis_specs(with_specular(knots, specular)).values():
        assert (s.ndf_knots, s.spectral) == (9, "bands:9")
    assert with_specular(ModelSpec.parse("lambert"), specular).name == f"lambert+{specular}"
    assert specular in SPECULAR_EFFECTS
    with pytest.raises(BadInput, match="valid: " + ", ".join(SPECULAR_EFFECTS)):
        with_specular(base, "phong")


def _ratios(r_low, r_high, b_low, b_high):
    from bayesbrdf.physics.model import DEFAULT_WAVELENGTHS

    lam_r, lam_g, lam_b = DEFAULT_WAVELENGTHS
    return {
        "b_R/b_G": {"hdi_low": r_low, "hdi_high": r_high, "H_lambda": 1.0, "H_0": lam_r / lam_g},
        "b_B/b_G": {"hdi_low": b_low, "hdi_high": b_high, "H_lambda": 1.0, "H_0": lam_b / lam_g},
    }


@pytest.mark.parametrize(
    ("elpd", "ratios", "verdict"),
    [
        # consistent: H_free's ratios must contain 1
        ({"H_lambda": 100.0, "H_0": 0.0, "H_free": 100.0}, (0.99, 1.01, 0.99, 1.01), "consistent"),
        ({"H_lambda": 100.0, "H_0": 0.0, "H_free": 100.0}, (1.10, 1.30, 0.99, 1.01), None),
        # wavelength-independent: they must contain λ_R/λ_G = 1.226 and λ_B/λ_G = 0.844
        (
            {"H_lambda": 0.0, "H_0": 100.0, "H_free": 100.0},
            (1.2, 1.25, 0.8, 0.9),
            "wavelength-independent",
        ),
        ({"H_lambda": 0.0, "H_0": 100.0, "H_free": 100.0}, (0.92, 1.15, 0.8, 1.08), None),
        # inconsistent: each restricted hypothesis excluded by at least one ratio
        ({"H_lambda": 0.0, "H_0": 0.0, "H_free": 100.0}, (1.15, 1.27, 0.89, 0.97), "inconsistent"),
        ({"H_lambda": 0.0, "H_0": 0.0, "H_free": 100.0}, (0.95, 1.30, 0.80, 1.05), None),
        # the HDI is widened by RATIO_TOLERANCE of the prediction: 1.0005 still contains 1
        ({"H_lambda": 100.0, "H_0": 0.0, "H_free": 100.0}, (1.0005, 1.01, 0.99, 1.0), "consistent"),
    ],
)
def test_a_verdict_needs_h_free_ratios_that_agree(elpd, ratios, verdict):
    got, reasons = decide(*_cmp(elpd), n_cells=1000, ratios=_ratios(*ratios))
    if verdict is not None:
        assert got == verdict and [r["code"] for r in reasons] == ["elpd"]
    else:
        assert got == "inconclusive"
        assert [r["code"] for r in reasons] == ["ratios-disagree", "elpd-alone"]
        assert "HDI" in reasons[0]["message"] and "\n" not in reasons[0]["message"]
