"""The full tier of the fitting issue (``make test-slow``): convergence, recovery, calibration.

These run default (full-convergence) fits and take hours on a 2-core machine; their outputs are
written to results/ (results/full_recovery.csv, results/calibration.csv,
results/dominance_prior.csv).
"""

import csv
import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("preset", ["metal-diffraction", "plastic", "sharp"])
def test_full_recovery(preset):
    from bayesbrdf.core.versions import git_commit
    from bayesbrdf.fitting import FitOptions, fit_table, run_summary
    from bayesbrdf.io.sources import open_source
    from bayesbrdf.physics.model import ModelSpec

    table = open_source(f"synthetic:{preset}")
    truth = table.provenance["truth"]
    out = fit_table(table, ModelSpec.from_dict(truth), FitOptions(seed=11))
    s = run_summary(out.run)
    rows, misses = [], 0
    for name, value in truth["parameters"].items():
        p = s["parameters"][name]
        inside = p["hdi_low"] <= value <= p["hdi_high"]
        misses += not inside
        rows.append(
            [
                preset,
                name,
                value,
                p["mean"],
                p["sd"],
                p["hdi_low"],
                p["hdi_high"],
                int(inside),
                int(s["converged"]),
                s["n_steps"],
                round(s["wall_s"], 1),
                git_commit(short=True),
            ]
        )
    _append(ROOT / "results" / "full_recovery.csv", rows, preset)  # written pass or fail
    assert s["converged"]
    for name, value in truth["parameters"].items():
        p = s["parameters"][name]
        assert abs(p["mean"] - value) <= 3.5 * p["sd"], (preset, name, p, value)
    assert misses <= 1


def _append(path: Path, rows: list, preset: str) -> None:
    header = [
        "preset",
        "parameter",
        "truth",
        "mean",
        "sd",
        "hdi_low",
        "hdi_high",
        "inside",
        "converged",
        "n_steps",
        "wall_s",
        "commit",
    ]
    old = []
    if path.exists():
        with open(path, newline="") as f:
            old = [r + [""] * (len(header) - len(r)) for r in csv.reader(f)][1:]
    old = [r for r in old if r[0] != preset] + [[str(v) for v in r] for r in rows]
    from bayesbrdf.core.atomic import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(old)


def test_a_calibration_row_is_reproduced_by_the_current_code():
    """Refit dataset 0 (β = 1) now and compare with its committed row: the CSV is not just read.

    Two converged fits of the same data agree to Monte Carlo error (bulk ESS ≥ 400: the MCSE of
    a mean is ≤ sd/20, of the difference of two ≤ sd/14), so the posterior means may differ by
    at most 0.5 sd (7 MCSE) and the sds by 25 % (a sd's relative MCSE at ESS 400 is ~3.5 %).
    """
    import calibration

    rows = [
        r
        for r in calibration.read_rows(ROOT / "results" / "calibration.csv")
        if int(r["dataset"]) == 0 and float(r["beta"]) == 1.0
    ]
    assert rows and all(int(r["converged"]) for r in rows)
    new = {r["parameter"]: r for r in calibration.fit_one(0, 1.0, quick=False)}
    assert all(r["converged"] for r in new.values())
    for old in rows:
        now = new[old["parameter"]]
        sd = float(old["sd"])
        assert now["truth"] == pytest.approx(float(old["truth"]), rel=1e-12)
        assert abs(now["mean"] - float(old["mean"])) <= 0.5 * sd, old["parameter"]
        assert now["sd"] == pytest.approx(sd, rel=0.25), old["parameter"]


def test_calibration_with_and_without_the_dominance_prior():
    import calibration

    # Resumable: datasets already in results/calibration.csv are not fitted again.
    calibration.main(["--n", "40", "--betas", "1,0", "--jobs", str(os.cpu_count() or 1)])
    rows = calibration.read_rows(ROOT / "results" / "calibration.csv")
    for beta in (1.0, 0.0):
        sub = [r for r in rows if float(r["beta"]) == beta and int(r["dataset"]) < 40]
        assert len({r["dataset"] for r in sub}) >= 40
        pooled = np.mean([int(r["inside"]) for r in sub])
        assert 0.90 <= pooled <= 0.98, (beta, pooled)
        for name in {r["parameter"] for r in sub}:
            cov = np.mean([int(r["inside"]) for r in sub if r["parameter"] == name])
            assert cov >= 0.80, (beta, name, cov)
