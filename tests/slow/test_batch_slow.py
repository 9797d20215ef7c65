"""The slow tier of the batch issue (``make test-slow``): a real ``--wavelength`` batch."""

import contextlib
import csv
import io
import json

import pytest

from bayesbrdf.batch.tasks import WAVELENGTH_COLUMNS, wavelength_columns
from bayesbrdf.cli import main

pytestmark = pytest.mark.slow


def test_wavelength_verdict_of_a_consistent_preset(tmp_path):
    """metal-diffraction has one PSD seen at x/λ_c: the ELPD says 'consistent', b ratios ≈ 1.

    The quick fits cannot converge, so the verdict itself is gated to 'inconclusive' with the
    reasons in the summary.csv column.
    """
    out = tmp_path / "runs"
    argv = [
        "batch",
        "synthetic:metal-diffraction",
        "--out",
        str(out),
        "--model",
        "lambert+ggx",
        "--wavelength",
        "--quick",
        "--det-prior-weight",
        "0",
        "--jobs",
        "2",
    ]
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main(argv)
    assert code == 0, err.getvalue()
    doc = json.loads((out / "synthetic-metal-diffraction__wavelength.json").read_text())
    summary = doc["summary"]
    assert summary["elpd_verdict"] == "consistent"
    assert summary["verdict"] in ("consistent", "inconclusive")
    if summary["verdict"] == "inconclusive":
        assert not all(summary["converged"].values()) or not all(summary["loo_reliable"].values())
    for key in ("b_R/b_G", "b_B/b_G"):
        r = summary["ratios"][key]
        assert r["hdi_low"] - 0.05 <= 1.0 <= r["hdi_high"] + 0.05
    with open(out / "summary.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    expected = wavelength_columns(summary)
    for row in rows:
        assert row["wavelength_verdict"] == summary["verdict"]
        assert row["wavelength_reasons"] == expected["wavelength_reasons"]
        for col in WAVELENGTH_COLUMNS[2:]:
            assert float(row[col]) == pytest.approx(float(expected[col]), rel=1e-12)
