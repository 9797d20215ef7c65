"""``bayesbrdf bench accuracy``: the quick sweep end to end, and the prediction errors that
the full sweep's fronts rest on (cheap: no MCMC)."""

import csv
import json
import math

import numpy as np
import pytest

from bayesbrdf.bench.accuracy import (
    COLUMNS,
    KNOBS,
    QUICK_VALUES,
    fronts,
    parse_setting,
    posterior_error,
)
from bayesbrdf.bench.exact import (
    FINE_CAMERA,
    exact_grid,
    exact_table,
    fine_band_weights,
    prediction_error,
    reduced_reference,
)
from bayesbrdf.cli import main
from bayesbrdf.core.errors import BadInput
from bayesbrdf.evaluation.plan import ReducedScene, compile_plan
from bayesbrdf.io.synthetic import PRESETS
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.posterior.log_posterior import FitData
from bayesbrdf.reduction import reduce_table

PRESET = PRESETS["metal-diffraction"]  # wavelength-dependent: coupled PSD at f_c = x / λ_c
TRUTH = {n: float(PRESET.parameters[n]) for n in PRESET.spec.parameter_names}


@pytest.fixture(scope="module")
def exact():
    """The exact model on the MERL grid, its noisy table and reduction."""
    grid = exact_grid(PRESET.spec, TRUTH)
    table = exact_table(
        PRESET.spec, PRESET.truth(), noise=PRESET.noise, seed=PRESET.seed, grid=grid
    )
    reduced = reduce_table(table)
    return grid, reduced


def _prediction(reduced, spectral="effective", phi_mode="all-bins", K=4):
    spec = ModelSpec.parse(PRESET.model, spectral=spectral)
    scene = ReducedScene(reduced, phi_mode=phi_mode, K=K)
    theta = np.array([[TRUTH[n] for n in spec.parameter_names]])
    rho = compile_plan(spec, scene, eps=reduced.eps).evaluate(theta)[0]
    return rho, scene, FitData.from_scene(reduced, scene).mask


def test_spectral_error_against_the_1nm_reference_falls_with_the_number_of_bands(exact):
    grid, reduced = exact
    ref = reduced_reference(grid, reduced)
    errors = []
    for spectral in ("effective", "bands:9", "bands:41", "bands:81"):
        rho, scene, mask = _prediction(reduced, spectral=spectral)  # exact φd: spectrum only
        cells = scene.cells
        errors.append(prediction_error(rho, ref[cells[:, 0], cells[:, 1]], mask))
    assert all(a > b for a, b in zip(errors, errors[1:], strict=False)), errors
    assert errors[0] > 0.03  # Stiles & Burch wavelengths vs the camera × D65 spectrum
    assert errors[-1] < 1e-4


def test_spectral_quadrature_reaches_the_1nm_reference_with_a_few_nodes(exact):
    """Per-channel Gauss nodes: bands:81's error (2.2e-5) with 2 nodes, 1e-7 with 3."""
    grid, reduced = exact
    ref = reduced_reference(grid, reduced)

    def error(spectral):
        rho, scene, mask = _prediction(reduced, spectral=spectral)
        return prediction_error(rho, ref[scene.cells[:, 0], scene.cells[:, 1]], mask)

    errors = [error(f"quadrature:{n}") for n in (1, 2, 3, 4)]  # measured 9e-3 ... 4e-9
    assert all(a > 10 * b for a, b in zip(errors, errors[1:], strict=False)), errors
    assert errors[1] < error("bands:41")  # 2.8e-5 against 9.3e-5
    assert errors[2] < 0.1 * error("bands:81") and errors[2] < 1e-6


def test_phi_error_against_the_all_bins_mean_falls_as_K_grows(exact):
    _, reduced = exact
    ref, _, mask = _prediction(reduced, phi_mode="all-bins")
    errors = [
        prediction_error(_prediction(reduced, phi_mode="quadrature", K=k)[0], ref, mask)
        for k in (1, 2, 4, 8, 16)
    ]
    assert all(a > b for a, b in zip(errors, errors[1:], strict=False)), errors
    tabulated = prediction_error(_prediction(reduced, phi_mode="tabulated")[0], ref, mask)
    assert tabulated < 1e-4 < errors[-1]


def test_exact_grid_is_the_reference_model_where_the_spectrum_does_not_matter():
    from bayesbrdf.physics.geometry import bin_angles
    from bayesbrdf.physics.lobes import evaluate

    spec = PRESETS["metal-no-diffraction"].spec
    params = dict(PRESETS["metal-no-diffraction"].parameters)
    th, td, pd = bin_angles("centre")
    sel = (slice(0, 90, 7), slice(0, 90, 11), slice(0, 180, 13))
    ref = evaluate(spec, params, th[sel[0], None, None], td[None, sel[1], None], pd[sel[2]])
    np.testing.assert_allclose(exact_grid(spec, params)[sel], ref, rtol=1e-12, atol=0)


def test_fine_band_weights_are_the_band_tables_limit():
    from importlib import resources

    from bayesbrdf.physics.spectral import band_centroids

    lam, w = fine_band_weights()
    assert lam.shape == (401,) and w.shape == (3, 401)
    assert np.all(w >= 0) and np.allclose(w.sum(axis=1), 1.0)
    np.testing.assert_allclose((w * lam).sum(axis=1), band_centroids(81), atol=5e-4)
    head = (resources.files("bayesbrdf.physics") / "data" / "bands_9.csv").read_text()[:600]
    assert FINE_CAMERA in head


def test_posterior_error_and_coverage():
    summary = {
        "a": {"mean": 1.0, "sd": 0.5, "hdi_low": 0.2, "hdi_high": 1.8},
        "b": {"mean": 2.0, "sd": 0.1, "hdi_low": 1.8, "hdi_high": 2.2},
        "sigma0": {"mean": 0.1, "sd": 0.01, "hdi_low": 0.08, "hdi_high": 0.12},
    }
    err, covered = posterior_error(summary, {"a": 1.5, "b": 2.5})
    assert err == pytest.approx(5.0) and covered == 0.5


def test_fronts_flag_a_faster_and_more_accurate_setting():
    rows = [
        {"knob": "k", "value": "d", "wall_s": 10.0, "pred_error_knob": 0.1, "post_error": 2.0,
         "covered": 0.5},
        {"knob": "k", "value": "slow", "wall_s": 20.0, "pred_error_knob": 0.01, "post_error": 1.0,
         "covered": 1.0},
        {"knob": "k", "value": "fast", "wall_s": 5.0, "pred_error_knob": 0.2, "post_error": 1.0,
         "covered": 0.5},
    ]  # fmt: skip
    f = fronts(rows, {"k": "d"})["k"]
    assert not f["on_front"]
    assert f["dominated_by"] == {"pred_error": [], "post_error": ["fast"], "covered": []}
    # prediction is judged by the error the knob adds, not the total (pred_error)
    lower_total = [r | {"pred_error": 0.5} for r in rows[:1]] + [
        rows[2] | {"post_error": 3.0, "pred_error": 0.01}
    ]
    assert fronts(lower_total, {"k": "d"})["k"]["on_front"]
    assert fronts(rows[:2], {"k": "d"})["k"]["on_front"]
    as_read = [{k: str(v) for k, v in r.items()} | {"cpu_s": "1"} for r in rows]  # csv strings
    assert fronts(as_read, {"k": "d"}, time_key="cpu_s")["k"]["on_front"]  # equal CPU times


def test_bad_knob_values_are_bad_input(capsys):
    for knob, value in (("phi_d", "K=0"), ("spectral", "bands:7"), ("spectral", "quadrature:7"),
                        ("data", "raw:0%"), ("mcmc", "many"), ("nope", "1")):  # fmt: skip
        with pytest.raises(BadInput):
            parse_setting(knob, value)
    assert main(["bench", "accuracy", "--knob", "nope"]) == 2
    assert main(["bench", "accuracy", "--max-steps", "0"]) == 2
    assert main(["bench", "accuracy", "--knob", "spectral=effective,quadrature:9"]) == 2
    assert main(["bench", "accuracy", "--knob", "spectral="]) == 2
    err = capsys.readouterr().err
    assert err.count("bayesbrdf: error:") == 4 and len(err.strip().splitlines()) == 4
    assert "quadrature:9" in err


def test_quadrature_settings_and_named_knob_values():
    from bayesbrdf.bench.accuracy import FULL_BUDGET, FULL_VALUES, _split_knobs

    s = parse_setting("spectral", "quadrature:3")
    assert s.spectral == "quadrature:3" and not s.centroids
    assert s.config(FULL_BUDGET) != parse_setting("spectral", "effective").config(FULL_BUDGET)
    assert {"quadrature:2", "quadrature:3", "quadrature:4"} <= set(FULL_VALUES["spectral"])
    knobs, named = _split_knobs(["spectral=effective, quadrature:2,bands:81", "mcmc", "spectral"])
    assert knobs == ("spectral", "mcmc")
    assert named == {"spectral": ("effective", "quadrature:2", "bands:81")}


def test_quick_accuracy_benchmark_produces_every_column(tmp_path, capsys):
    """The whole quick sweep through the CLI: two values per knob, one seed, 10 steps."""
    assert main(["bench", "accuracy", "--quick", "--json", "--out", str(tmp_path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    rows = doc["rows"]
    assert {r["knob"] for r in rows} == set(KNOBS)
    assert len(rows) == sum(len(v) for v in QUICK_VALUES.values())
    for r in rows:
        assert tuple(r) == COLUMNS
        assert r["wall_s"] > 0 and r["cpu_s"] > 0 and r["seeds"] == 1
        assert math.isfinite(r["pred_error"]) and r["pred_error"] >= 0
        assert math.isfinite(r["post_error"]) and r["post_error"] >= 0
        assert 0.0 <= r["covered"] <= 1.0
    defaults = {r["knob"]: r for r in rows if r["default"]}
    assert set(defaults) == set(KNOBS)
    # The default configuration is fitted once and shared by every front.
    assert len({(d["wall_s"], d["post_error"]) for d in defaults.values()}) == 1
    by = {(r["knob"], r["value"]): r for r in rows}
    # bands:9 is far closer to the exact spectrum than the effective wavelengths.
    assert by["spectral", "bands:9"]["pred_error"] < 0.1 * by["spectral", "effective"]["pred_error"]
    assert by["phi_d", "K=4"]["pred_error_knob"] > 100 * by["phi_d", "tabulated"]["pred_error_knob"]
    # The shared default run gets each knob's own error: its φd error in the φd front, the
    # spectral error in the spectral front, and 0 where the knob does not change the model.
    assert by["phi_d", "tabulated"]["pred_error_knob"] < 1e-4
    effective = by["spectral", "effective"]
    assert effective["pred_error_knob"] == effective["pred_error"] > 1e-3
    assert all(r["pred_error_knob"] == 0.0 for r in rows if r["knob"] in ("data", "mcmc"))
    assert set(doc["fronts"]) == set(doc["fronts_cpu"]) == set(KNOBS)
    for f in (*doc["fronts"].values(), *doc["fronts_cpu"].values()):
        assert isinstance(f["on_front"], bool)

    with open(tmp_path / "accuracy_vs_time.csv") as fh:
        lines = fh.read().splitlines()
    comments = [ln for ln in lines if ln.startswith("#")]
    assert any("budget per fit" in ln for ln in comments)
    assert any("machine:" in ln for ln in comments)
    table = list(csv.DictReader(ln for ln in lines if not ln.startswith("#")))
    assert tuple(table[0]) == COLUMNS and len(table) == len(rows)
    assert json.loads((tmp_path / "accuracy_vs_time.json").read_text())["rows"] == rows
    png = (tmp_path / "accuracy_vs_time.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
