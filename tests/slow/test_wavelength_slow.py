"""The full tier of the wavelength test (``make test-slow``): every verdict on its preset.

Four presets with known truth, each at two noise levels, with default (full-convergence)
fits: three per case, 24 in all, hours on a 2-core machine. A verdict is never a wrong
definite one; it may be ``inconclusive`` where the fits' own diagnostics gate it (the reasons
must then be those diagnostics), and at the preset's own noise the ELPD comparison alone must
give the true verdict. Where there is a lobe, H_free must converge and its 94 % HDIs of
b_R/b_G and b_B/b_G must contain the generating ratios. Each case writes its row of
results/wavelength_synthetic.csv.
"""

import csv
from pathlib import Path

import pytest

from bayesbrdf.core.versions import git_commit
from bayesbrdf.physics.model import DEFAULT_WAVELENGTHS

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "results" / "wavelength_synthetic.csv"
LAM_R, LAM_G, LAM_B = DEFAULT_WAVELENGTHS
#: preset -> (true verdict, generating (b_R/b_G, b_B/b_G) in H_free's parametrisation or None)
CASES = {
    "metal-diffraction": ("consistent", (1.0, 1.0)),
    "wavelength-free": ("wavelength-independent", (LAM_R / LAM_G, LAM_B / LAM_G)),
    "wavelength-inconsistent": ("inconsistent", (2.0, 0.5)),
    "metal-no-diffraction": ("inconclusive", None),
}
#: The presets' own noise (0.02; 0.01 for metal-no-diffraction) and a high one.
NOISES = ("preset", 0.1)
HEADER = [
    "preset",
    "noise",
    "expected",
    "verdict",
    "n_diffraction_cells",
    *(f"elpd_{h}" for h in ("H_lambda", "H_0", "H_free")),
    *(
        f"{k}_{p}"
        for p in ("H_lambda-H_0", "H_free-H_lambda", "H_free-H_0")
        for k in ("delta", "dse")
    ),
    *(f"{r}_{k}" for r in ("bR_bG", "bB_bG") for k in ("mean", "hdi_low", "hdi_high", "truth")),
    "loo_reliable",
    "converged",
    "wall_s",
    "commit",
]


def _write_row(row: dict) -> None:
    from bayesbrdf.core.atomic import atomic_path

    rows = []
    if OUT.exists():
        with open(OUT, newline="") as f:
            rows = [r for r in csv.DictReader(f)]
    key = (row["preset"], str(row["noise"]))
    rows = [r for r in rows if (r["preset"], r["noise"]) != key] + [row]
    rows.sort(key=lambda r: (list(CASES).index(r["preset"]), float(r["noise"])))
    with atomic_path(OUT) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=HEADER)
        w.writeheader()
        w.writerows(rows)


@pytest.mark.parametrize("noise", NOISES)
@pytest.mark.parametrize("preset", list(CASES))
def test_verdict_on_preset(preset, noise):
    from bayesbrdf.fitting import FitOptions
    from bayesbrdf.io.sources import open_source
    from bayesbrdf.physics.model import ModelSpec
    from bayesbrdf.wavelength import wavelength_test

    expected, truth = CASES[preset]
    table = open_source(
        f"synthetic:{preset}", synthetic_noise=None if noise == "preset" else float(noise)
    )
    level = table.provenance["truth"]["noise"]
    res = wavelength_test(table, ModelSpec.parse("lambert+ggx"), FitOptions(seed=5))
    s = res.summary
    row = {
        "preset": preset,
        "noise": level,
        "expected": expected,
        "verdict": s["verdict"],
        "n_diffraction_cells": s["n_diffraction_cells"],
        **{f"elpd_{h}": round(v["elpd"], 2) for h, v in s["elpd"].items()},
        "loo_reliable": ";".join(f"{h}={int(v)}" for h, v in s["loo_reliable"].items()),
        "converged": ";".join(f"{h}={int(v)}" for h, v in s["converged"].items()),
        "wall_s": round(s["wall_s"], 1),
        "commit": git_commit(short=True),
    }
    for pair, v in s["delta"].items():
        row[f"delta_{pair}"] = round(v["delta"], 2)
        row[f"dse_{pair}"] = round(v["dse"], 2)
    for i, (key, col) in enumerate((("b_R/b_G", "bR_bG"), ("b_B/b_G", "bB_bG"))):
        r = s["ratios"][key]
        row.update({f"{col}_{k}": round(r[k], 5) for k in ("mean", "hdi_low", "hdi_high")})
        row[f"{col}_truth"] = "" if truth is None else round(truth[i], 5)
    _write_row(row)

    # Never a wrong definite verdict. A gated one (unconverged or unreliable fits) says why,
    # and at the preset's own noise the ELPD comparison alone still gives the truth.
    assert s["verdict"] in (expected, "inconclusive"), s["reasons"]
    if s["verdict"] != expected:
        gates = [r["code"].split(":")[0] for r in s["reasons"][:-1]]
        assert gates and set(gates) <= {"not-converged", "cv-unreliable", "nesting-violated"}
    if noise == "preset":
        assert s["elpd_verdict"] == expected, s["reasons"]
    if truth is not None:
        # A non-converged H_free can contain the truth only by being wide (seed 5 before
        # find_map's block restarts: [0.02, 10.5] for a true 2).
        assert s["converged"]["H_free"], s["converged"]
        for i, key in enumerate(("b_R/b_G", "b_B/b_G")):
            r = s["ratios"][key]
            assert r["hdi_low"] <= truth[i] <= r["hdi_high"], (key, r, truth[i])
