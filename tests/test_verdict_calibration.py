"""The verdict-calibration harness (scripts/verdict_calibration.py): the truths it draws are
the classes and misspecifications it claims, the scoring is the issue's, and it resumes."""

import csv
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import verdict_calibration as vc  # noqa: E402

from bayesbrdf.io.synthetic import table_from_truth  # noqa: E402
from bayesbrdf.physics.model import DEFAULT_WAVELENGTHS  # noqa: E402


@pytest.mark.parametrize("mis", vc.MISSPECIFICATIONS)
@pytest.mark.parametrize("cls", vc.CLASSES)
def test_truths_are_the_class_and_misspecification_they_claim(cls, mis):
    truth = vc.draw_truth(cls, mis, 3)
    assert truth == vc.draw_truth(cls, mis, 3)
    assert truth["parameters"] != vc.draw_truth(cls, mis, 4)["parameters"]
    effects = truth["model"].split("+")
    p = truth["parameters"]
    lobe = {
        "H_lambda": "diffraction",
        "H_0": "diffraction-achromatic",
        "H_free": "diffraction-free",
    }
    if cls == "none":
        assert not any(k.startswith("psd") for k in p)
        assert len(effects) == 2
    else:
        assert effects[-1] == lobe[cls]
    if cls == "H_free":
        lam_r, lam_g, lam_b = DEFAULT_WAVELENGTHS
        r, b = p["psd_b_R"] / p["psd_b_G"], p["psd_b_B"] / p["psd_b_G"]
        # away from H_λ's 1 and H_0's λ ratios by at least 20 %
        for got, predicted in ((r, 1.0), (r, lam_r / lam_g), (b, 1.0), (b, lam_b / lam_g)):
            assert abs(np.log(got / predicted)) > np.log(1.2)
    assert truth["spectral"] == ("bands:81" if mis == "bands81" else "effective")
    if mis == "two-lobe":
        assert effects[1] == "tabulated"
        weights, alphas = zip(*truth["ndf_mixture"], strict=True)
        assert sum(weights) == pytest.approx(1.0)
        assert max(alphas) >= 3 * min(alphas) or max(alphas) == 1.0
    else:
        assert effects[1] == "ggx" and "ndf_mixture" not in truth


def test_every_truth_builds_a_finite_table():
    for cls in vc.CLASSES:
        for mis in ("none", "bands81", "two-lobe"):
            table = table_from_truth(vc.draw_truth(cls, mis, 0))
            assert np.all(np.isfinite(table.values)) and table.mask.any()


def test_scoring_follows_the_issue():
    wrong = {
        "H_lambda": {"inconsistent", "wavelength-independent"},
        "H_0": {"consistent", "inconsistent"},
        "H_free": {"consistent", "wavelength-independent"},
        "none": {"consistent", "wavelength-independent", "inconsistent"},
    }
    for cls in vc.CLASSES:
        for v in vc.VERDICTS:
            assert vc.is_wrong(cls, v) == (v in wrong[cls]), (cls, v)


def test_confusion_counts_and_rates():
    rows = [
        {"misspecification": "none", "truth_class": "H_0", "verdict": v}
        for v in ("wavelength-independent", "wavelength-independent", "consistent", "inconclusive")
    ]
    (t,) = vc.confusion(rows)
    assert (t["n"], t["wavelength-independent"], t["consistent"], t["inconclusive"]) == (4, 2, 1, 1)
    assert t["wrong_definite"] == 0.25 and t["correct"] == 0.5


def test_runs_are_resumed_not_repeated(tmp_path, monkeypatch):
    calls = []

    def fake(cls, mis, i, quick, free):
        calls.append((cls, mis, i))
        return {"truth_class": cls, "misspecification": mis, "dataset": i,
                "verdict": "inconclusive", "elpd_verdict": "consistent", "reasons": "x",
                "wall_s": 1.0, "commit": "abc"}  # fmt: skip

    monkeypatch.setattr(vc, "run_one", fake)
    args = ["--n", "2", "--classes", "H_0", "none", "--misspecifications", "none", "--quick"]
    assert vc.main([*args, "--out", str(tmp_path)]) == 0
    assert len(calls) == 4
    assert vc.main([*args, "--n", "3", "--out", str(tmp_path)]) == 0
    assert len(calls) == 6
    with open(tmp_path / "verdict_calibration.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 6
    text = (tmp_path / "verdict_confusion.md").read_text()
    assert "| none | H_0 | 3 | 0 | 0 | 0 | 3 | 0 % | 0 % |" in text
    gated, alone = text.split("ELPD alone")
    assert "| none | none | 3 | 0 | 0 | 0 | 3 | 0 % | 100 % |" in gated
    assert "| none | none | 3 | 3 | 0 | 0 | 0 | 100 % | 0 % |" in alone
    assert "| none | H_0 | 3 | 3 | 0 | 0 | 0 | 100 % | 0 % |" in alone


def test_a_row_without_diffraction_cells(monkeypatch):
    """A no-lobe truth can leave no diffraction-shaped cell: its residual field stays empty."""
    import bayesbrdf.wavelength as wl

    summary = {
        "verdict": "inconclusive",
        "elpd_verdict": "consistent",
        "reasons": [{"code": "too-few-cells"}, {"code": "elpd-alone"}],
        "n_diffraction_cells": 0,
        "converged": {"H_lambda": True, "H_0": False, "H_free": True},
        "cv": {"method": "psis"},
        "rms_z_diffraction": None,
        "misfit_to_contrast": None,
    }

    class Result:
        pass

    res = Result()
    res.summary = summary
    monkeypatch.setattr(vc, "dataset_table", lambda *a: None)
    monkeypatch.setattr(wl, "wavelength_test", lambda *a, **k: res)
    row = vc.run_one("none", "none", 0, quick=True, free_wavelengths=False)
    assert row["rms_z_diffraction"] is None and row["converged"] == 2
    assert row["misfit_to_contrast"] is None
    assert row["reasons"] == "too-few-cells;elpd-alone" and row["quick"] == 1
