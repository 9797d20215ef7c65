"""``bayesbrdf wavelength`` end to end on synthetic presets with known truth (the quick tier).

The presets' ELPD differences are tens of thousands, so quick fits (60 steps each) are decisive:
``metal-diffraction`` (H_λ true) must come out ``consistent`` and ``wavelength-inconsistent``
(H_free true, b_R/b_G = 2, b_B/b_G = 0.5) ``inconsistent``. The second is compared by blocked
K-fold (``--cv kfold --folds 2``: two warm-started refits per hypothesis, the cheapest K-fold
there is), the first by ``--cv auto --folds 2``: H_0's PSIS is unreliable on this preset at seed
1, but quick fits do not converge, so ``auto`` skips the K-fold that could not lift the gate.
"""

import contextlib
import io
import json

import pytest

from bayesbrdf.cli import main
from bayesbrdf.physics.model import DEFAULT_WAVELENGTHS

HYPS = ("H_lambda", "H_0", "H_free")
LAM_R, LAM_G, LAM_B = DEFAULT_WAVELENGTHS


def _wavelength(argv):
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["wavelength", *argv])
    return code, buf.getvalue()


@pytest.fixture(scope="module")
def consistent(tmp_path_factory):
    png = tmp_path_factory.mktemp("wl") / "fig2a.png"
    code, out = _wavelength(
        ["synthetic:metal-diffraction", "--quick", "--seed", "1", "--json", "--plot", str(png),
         "--cv", "auto", "--folds", "2"]
    )  # fmt: skip
    assert code == 0
    return json.loads(out), png


@pytest.fixture(scope="module")
def inconsistent():
    code, out = _wavelength(
        ["synthetic:wavelength-inconsistent", "--quick", "--seed", "2", "--json", "--cv", "kfold",
         "--folds", "2"]
    )  # fmt: skip
    assert code == 0
    return json.loads(out)


def _gated_on_convergence(s: dict) -> None:
    """A quick run (60 steps) cannot converge: the verdict is gated, the reasons say why."""
    codes = [r["code"] for r in s["reasons"]]
    assert s["verdict"] == "inconclusive", s["reasons"]
    assert any(c.startswith("not-converged:") for c in codes) and codes[-1] == "elpd-alone"
    for h in HYPS:
        assert (f"not-converged:{h}" in codes) == (not s["converged"][h])
        assert (f"cv-unreliable:{h}" in codes) == (not s["cv_reliable"][h])


def test_metal_diffraction_is_consistent_by_elpd_and_gated(consistent):
    s, _ = consistent
    _gated_on_convergence(s)
    assert s["elpd_verdict"] == "consistent", s["reasons"]
    d = s["delta"]["H_lambda-H_0"]
    assert d["delta"] > 10 * d["dse"] > 0
    # H_free nests H_λ: no decisive gain from the extra parameters.
    free = s["delta"]["H_free-H_lambda"]
    assert free["delta"] <= 2 * free["dse"]
    assert s["n_diffraction_cells"] >= s["min_diffraction_cells"]


def test_json_keys(consistent):
    s, png = consistent
    assert {"verdict", "elpd", "ratios", "delta", "n_diffraction_cells", "loo_reliable"} <= set(s)
    assert s["format_version"] == 3
    assert "wall_s" in s and s["wall_s"] > 0
    for h in HYPS:
        e = s["elpd"][h]
        assert set(e) == {"elpd", "se", "se_pointwise", "se_block"} and e["se"] > 0
        assert e["se"] == max(e["se_pointwise"], e["se_block"])
        assert isinstance(s["loo_reliable"][h], bool)
    assert set(s["delta"]) == {"H_lambda-H_0", "H_free-H_lambda", "H_free-H_0"}
    for v in s["delta"].values():
        assert set(v) == {"delta", "dse", "dse_pointwise", "dse_block"}
        assert v["dse"] == max(v["dse_pointwise"], v["dse_block"])
    # auto: PSIS, since the unconverged fits gate the verdict whatever K-fold would say
    psis_ok = all(s["loo_reliable"].values())
    assert s["cv"]["requested"] == "auto" and s["cv"]["method"] == "psis" and s["kfold"] is None
    unconverged = [f"not-converged:{h}" for h in HYPS if not s["converged"][h]]
    assert s["cv"]["kfold_skipped_for"] == ([] if psis_ok else unconverged)
    assert any(w.startswith("K-fold skipped") for w in s["warnings"]) == (not psis_ok)
    # evidence by region: the diffraction-shaped cells' own comparison and residuals
    assert s["n_obs_diffraction"] > 0 and set(s["delta_diffraction"]) == set(s["delta"])
    best = s["residual_best"]
    assert best == max(HYPS, key=lambda h: s["elpd"][h]["elpd"])
    assert set(s["residuals"][best]) == {"diffraction", "specular", "grazing", "rest"}
    rms = s["residuals"][best]["diffraction"]["all"]["rms"]
    assert s["rms_z_diffraction"] == rms and 0.7 < rms < 1.5  # the true model: rms ≈ 1
    n = sum(s["residuals"][best][r]["all"]["n"] for r in s["residuals"][best])
    assert n == s["loo"][best]["n_obs"]  # the regions partition the observations
    # misfit against contrast: the true hypothesis's lobe sits on the data, H_0's does not
    m = s["misfit"]
    assert m["n"] == s["residuals"][best]["diffraction"]["all"]["n"]
    for h in HYPS:
        assert 0.0 <= m["smooth"][h] <= m["rms"][h] and s["sigma0"][h]["mean"] > 0
    assert m["smooth"]["H_lambda"] < 0.5 * m["contrast"]["H_lambda-H_0"]
    from bayesbrdf.wavelength import misfit_ratio

    named = misfit_ratio(s["elpd_verdict"], m)
    assert s["misfit_to_contrast"] == (None if named is None else min(named[0], 1e6))
    assert not any(r["code"] == "misfit-exceeds-contrast" for r in s["reasons"])
    # Paired differences agree with the ELPDs they come from.
    e = {h: s["elpd"][h]["elpd"] for h in HYPS}
    assert s["delta"]["H_free-H_0"]["delta"] == pytest.approx(e["H_free"] - e["H_0"], rel=1e-9)
    assert s["max_steps"] == 60 and s["plot"] == str(png)
    assert png.stat().st_size > 10_000
    second = png.with_name("fig2a_residuals.png")
    assert s["plot_residuals"] == str(second) and second.stat().st_size > 10_000


def test_consistent_ratios_and_predictions(consistent):
    s, _ = consistent
    for key, lam_ratio in (("b_R/b_G", LAM_R / LAM_G), ("b_B/b_G", LAM_B / LAM_G)):
        r = s["ratios"][key]
        assert set(r) == {"mean", "hdi_low", "hdi_high", "H_lambda", "H_0"}
        assert r["H_lambda"] == 1.0 and r["H_0"] == pytest.approx(lam_ratio)
        assert r["hdi_low"] <= r["mean"] <= r["hdi_high"]
        assert abs(r["mean"] - 1.0) < 0.02  # generated with one b in every channel


def test_wavelength_inconsistent_is_inconsistent_by_elpd_and_gated(inconsistent):
    s = inconsistent
    _gated_on_convergence(s)
    assert s["elpd_verdict"] == "inconsistent", s["reasons"]
    for pair in ("H_free-H_lambda", "H_free-H_0"):  # decisive even with block-sum SEs
        assert s["delta"][pair]["delta"] > 4 * s["delta"][pair]["dse"]


def test_kfold_on_request(inconsistent):
    """``--cv kfold --folds 2``: two refits per hypothesis, the same folds for all three."""
    s = inconsistent
    assert s["cv"] == {"requested": "kfold", "method": "kfold", "kfold_skipped_for": [], "k": 2,
                       "block_shape": [15, 15], "n_blocks": s["cv"]["n_blocks"]}  # fmt: skip
    assert s["cv"]["n_blocks"] >= 30
    for h in HYPS:
        kf = s["kfold"][h]
        assert kf["k"] == 2 and len(kf["fold_wall_s"]) == 2 and kf["n_obs"] == s["loo"][h]["n_obs"]
        assert s["elpd"][h]["elpd"] == pytest.approx(kf["elpd"])  # the verdict's ELPD is K-fold's
        assert s["cv_reliable"][h] == kf["reliable"]
        # a fold (warm start, no MAP search) costs less than the full fit
        assert max(kf["fold_wall_s"]) < s["fit_wall_s"][h]
    assert s["ratios"]["b_R/b_G"]["mean"] == pytest.approx(2.0, rel=0.02)
    assert s["ratios"]["b_B/b_G"]["mean"] == pytest.approx(0.5, rel=0.02)


def test_text_output_of_a_summary(consistent):
    from bayesbrdf.cli.wavelength import format_wavelength

    s, _ = consistent
    text = format_wavelength(s)
    assert (
        "verdict: inconclusive" in text and "[elpd-alone] ELPD alone would say consistent" in text
    )
    assert "H_free ratios" in text and "b_R/b_G" in text


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--model", "lambert+ggx+rayleigh-rice"], "rayleigh-rice"),
        (["--spectral", "bands:9", "--free-wavelengths"], "effective"),
        (["--plot", "/nonexistent-dir/x.png"], "does not exist"),
        (["--spectral", "bands:7"], "spectral"),
        (["--ensembles", "1"], "ensembles"),
        (["--cv", "kfold", "--folds", "1"], "at least 2 folds"),
        (["--cv", "kfold", "--folds", "37"], "more folds than the 36 blocks"),
        (["--folds", "0"], "at least 2 folds"),
        (["--likelihood", "mixture"], "cannot be cross-validated"),
        (["--specular", "phong"], "invalid choice"),
        (["--model", "diffraction"], "needs a base model"),
        (["--model", "lambert+two-scale"], "two-scale is not one of them"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(argv, match, tmp_path, capsys, monkeypatch):
    import bayesbrdf.cli.wavelength

    def refuse(*a, **k):
        raise AssertionError("the source was opened before the options were checked")

    monkeypatch.setattr(bayesbrdf.cli.wavelength, "open_source_from_args", refuse)
    monkeypatch.chdir(tmp_path)
    code = main(["wavelength", "synthetic:metal-diffraction", "--quick", *argv])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert err.startswith("bayesbrdf: error:") and err.count("\n") == 1 and match in err
    assert list(tmp_path.iterdir()) == []


def test_cli_constants_agree_with_the_package():
    """The parser repeats them so that building it imports no scipy (``--help`` stays light)."""
    import bayesbrdf.cli.wavelength as cli
    from bayesbrdf.cv import BLOCK_SHAPE, DEFAULT_K
    from bayesbrdf.wavelength import CV_METHODS

    assert (cli.CV_METHODS, cli.DEFAULT_K, cli.BLOCK_SHAPE) == (CV_METHODS, DEFAULT_K, BLOCK_SHAPE)


@pytest.mark.parametrize("specular", ["ggx", "beckmann"])
def test_specular_option_sets_the_base_lobe(specular, monkeypatch, capsys):
    """``--specular`` reaches the three hypotheses (the test itself is stubbed out)."""
    import bayesbrdf.wavelength as wl

    seen = {}

    def fake_test(table, base, options, **kw):
        seen["base"], seen["kw"] = base, kw
        raise SystemExit(0)

    monkeypatch.setattr(wl, "wavelength_test", fake_test)
    with pytest.raises(SystemExit):
        main(["wavelength", "synthetic:metal-diffraction", "--quick", "--specular", specular,
              "--cv", "psis"])  # fmt: skip
    assert seen["base"].specular == specular and seen["base"].name == f"lambert+{specular}"
    assert seen["kw"]["cv"] == "psis" and seen["kw"]["k"] == 10
    assert {s.specular for s in wl.hypothesis_specs(seen["base"]).values()} == {specular}


@pytest.mark.parametrize(
    ("argv", "cv"),
    [
        (["--quick"], "psis"),
        ([], "auto"),
        (["--quick", "--cv", "kfold"], "kfold"),
        (["--quick", "--folds", "3"], "auto"),
    ],
)
def test_quick_defaults_to_psis(argv, cv, monkeypatch):
    """A quick run's fits cannot converge, so its verdict is gated whatever K-fold would say:
    ``--quick`` skips the refits unless ``--cv`` or ``--folds`` asks for them."""
    import bayesbrdf.wavelength as wl

    seen = {}

    def fake_test(table, base, options, **kw):
        seen.update(kw)
        raise SystemExit(0)

    monkeypatch.setattr(wl, "wavelength_test", fake_test)
    with pytest.raises(SystemExit):
        main(["wavelength", "synthetic:metal-diffraction", *argv])
    assert seen["cv"] == cv
