"""``bayesbrdf wavelength`` end to end on synthetic presets with known truth (the quick tier).

The presets' ELPD differences are tens of thousands, so quick fits (60 steps each) are decisive:
``metal-diffraction`` (H_λ true) must come out ``consistent`` and ``wavelength-inconsistent``
(H_free true, b_R/b_G = 2, b_B/b_G = 0.5) ``inconsistent``.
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
        ["synthetic:metal-diffraction", "--quick", "--seed", "1", "--json", "--plot", str(png)]
    )
    assert code == 0
    return json.loads(out), png


@pytest.fixture(scope="module")
def inconsistent():
    code, out = _wavelength(
        ["synthetic:wavelength-inconsistent", "--quick", "--seed", "2", "--json"]
    )
    assert code == 0
    return json.loads(out)


def _gated_on_convergence(s: dict) -> None:
    """A quick run (60 steps) cannot converge: the verdict is gated, the reasons say why."""
    codes = [r["code"] for r in s["reasons"]]
    assert s["verdict"] == "inconclusive", s["reasons"]
    assert any(c.startswith("not-converged:") for c in codes) and codes[-1] == "elpd-alone"
    for h in HYPS:
        assert (f"not-converged:{h}" in codes) == (not s["converged"][h])
        assert (f"cv-unreliable:{h}" in codes) == (not s["loo_reliable"][h])


def test_metal_diffraction_is_consistent_by_elpd_and_gated(consistent):
    s, _ = consistent
    _gated_on_convergence(s)
    assert s["elpd_verdict"] == "consistent", s["reasons"]
    d = s["delta"]["H_lambda-H_0"]
    assert d["delta"] > 10 * d["dse"] > 0
    # H_free nests H_λ: no decisive gain from the extra parameters.
    free = s["delta"]["H_free-H_lambda"]
    assert free["delta"] <= 2 * free["dse"]
    assert s["n_diffraction_cells"] >= 200


def test_json_keys(consistent):
    s, png = consistent
    assert {"verdict", "elpd", "ratios", "delta", "n_diffraction_cells", "loo_reliable"} <= set(s)
    assert "wall_s" in s and s["wall_s"] > 0
    for h in HYPS:
        assert set(s["elpd"][h]) == {"elpd", "se"} and s["elpd"][h]["se"] > 0
        assert isinstance(s["loo_reliable"][h], bool)
    assert set(s["delta"]) == {"H_lambda-H_0", "H_free-H_lambda", "H_free-H_0"}
    for v in s["delta"].values():
        assert set(v) == {"delta", "dse"}
    # Paired differences agree with the ELPDs they come from.
    e = {h: s["elpd"][h]["elpd"] for h in HYPS}
    assert s["delta"]["H_free-H_0"]["delta"] == pytest.approx(e["H_free"] - e["H_0"], rel=1e-9)
    assert s["max_steps"] == 60 and s["plot"] == str(png)
    assert png.stat().st_size > 10_000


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
    for pair in ("H_free-H_lambda", "H_free-H_0"):
        assert s["delta"][pair]["delta"] > 10 * s["delta"][pair]["dse"]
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
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(argv, match, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(["wavelength", "synthetic:metal-diffraction", "--quick", *argv])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert err.startswith("bayesbrdf: error:") and err.count("\n") == 1 and match in err
    assert list(tmp_path.iterdir()) == []
