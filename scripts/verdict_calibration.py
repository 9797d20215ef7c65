"""Calibration of the wavelength verdicts under misspecification (DESIGN §7, issue 20 item 4).

For each truth class and each way the fit can be wrong, draws synthetic materials over the
presets' physical ranges, runs ``wavelength_test`` (H_λ, H_0, H_free with a
``lambert+ggx`` base, effective wavelengths, ``--cv auto``) and records the verdict. Writes,
under ``--out`` (default ``results/``):

- ``verdict_calibration.csv``: one row per dataset: truth class, misspecification, verdict,
  what the ELPD alone says (``elpd_verdict``, before the gates), the reason codes, the §4 cell
  count, convergence, the cross-validation used, the best hypothesis's rms standardized
  residual on the diffraction cells, wall time and the commit that computed the row; with
  ``--free-wavelengths`` also the verdict of the same data fitted with free wavelength ratios
  (a sensitivity column);
- ``verdict_confusion.csv`` and ``verdict_confusion.md``: per misspecification, the truth
  class × verdict counts, for the gated verdict and for the ELPD alone, with the rate of wrong
  definite verdicts (target ≤ 5 %) and of correct ones (target ≥ 70 % where well specified).

Truth classes: ``H_lambda`` (one PSD seen at f_c = x/λ_c), ``H_0`` (the same lobe in every
channel), ``H_free`` (per-channel b and c, with b_R/b_G and b_B/b_G away from both
hypotheses' predictions), ``none`` (no diffraction lobe). A wrong definite verdict is
``inconsistent`` or ``wavelength-independent`` on H_λ, ``consistent`` or ``inconsistent`` on
H_0, ``consistent`` or ``wavelength-independent`` on H_free, and any definite verdict on
``none``; the correct verdicts are ``consistent``, ``wavelength-independent``,
``inconsistent`` and ``inconclusive``.

Misspecifications: ``none`` (data from the fitted family), ``bands81`` (spectra integrated
over 81 bands; the fits use effective wavelengths), ``two-lobe`` (the specular NDF a mixture
of two GGX lobes with its own masking; the fits have one GGX lobe), ``nbrdf`` (the table seen
through the 6-21-21-3 network of the ``nbrdf:`` sources, trained on the noisy synthetic table
by the authors' recipe: :func:`bayesbrdf.io.nbrdf_train.smooth_with_nbrdf`).

Resumable: rows already in the CSV are skipped, whatever commit computed them (each keeps its
``commit``); ``--jobs N`` runs N single-threaded worker processes.

    .venv/bin/python scripts/verdict_calibration.py --n 40 --jobs 2         # the full tier
    .venv/bin/python scripts/verdict_calibration.py --n 1 --quick \\
        --out results/verdict_calibration_quick                             # a smoke run
"""

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

from bayesbrdf.core.atomic import atomic_path, write_rows_csv
from bayesbrdf.core.versions import git_commit

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("H_lambda", "H_0", "H_free", "none")
MISSPECIFICATIONS = ("none", "bands81", "two-lobe", "nbrdf")
VERDICTS = ("consistent", "wavelength-independent", "inconsistent", "inconclusive")
#: The verdict each truth class should get.
CORRECT = {
    "H_lambda": "consistent",
    "H_0": "wavelength-independent",
    "H_free": "inconsistent",
    "none": "inconclusive",
}
EFFECT = {
    "H_lambda": "diffraction",
    "H_0": "diffraction-achromatic",
    "H_free": "diffraction-free",
    "none": None,
}
FIELDS = [
    "truth_class", "misspecification", "dataset", "verdict", "elpd_verdict", "reasons",
    "verdict_free_wavelengths", "n_diffraction_cells", "converged", "cv", "rms_z_diffraction",
    "misfit_to_contrast", "quick", "wall_s", "commit",
]  # fmt: skip
#: Adam epochs of the nbrdf smoothing (the authors' 100).
NBRDF_EPOCHS = 100


def _round(value: float | None, digits: int) -> float | None:
    """None (no diffraction-shaped cell, say) stays None: an empty CSV field."""
    return None if value is None else round(float(value), digits)


def is_wrong(truth_class: str, verdict: str) -> bool:
    """A definite verdict that contradicts the truth class."""
    return verdict != "inconclusive" and verdict != CORRECT[truth_class]


def draw_truth(truth_class: str, misspecification: str, i: int) -> dict:
    """The truth dict of one dataset (its own generator: datasets are independent).

    Physical ranges as the posterior calibration (scripts/calibration.py): kd_c ~ U(0.01, 0.3),
    alpha ~ logU(0.03, 0.3), ks ~ logU(0.3, 3), F0_c ~ U(0.05, 0.95), psd_A ~ logU(0.3, 10),
    psd_b ~ logU(0.7, 4) µm, psd_c ~ U(1.5, 3.5), noise ~ U(0.01, 0.03). H_free: per channel
    psd_A × logU(0.7, 1.4), b_R/b_G ~ logU(0.55, 0.75), b_B/b_G ~ logU(1.3, 1.8) (H_λ predicts
    1 and 1, H_0 1.226 and 0.844), psd_c + U(−0.3, 0.3). ``two-lobe``: D = w GGX(α) +
    (1 − w) GGX(α·r), w ~ U(0.5, 0.8), r ~ logU(3, 6), the second α capped at 1.
    """
    from bayesbrdf.io.synthetic import mixture_coefficients
    from bayesbrdf.physics.model import ModelSpec

    key = [2026, CLASSES.index(truth_class), MISSPECIFICATIONS.index(misspecification), i]
    rng = np.random.default_rng(key)

    def logu(lo: float, hi: float) -> float:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    params = {f"kd_{c}": float(rng.uniform(0.01, 0.3)) for c in "RGB"}
    alpha = logu(0.03, 0.3)
    params |= {"alpha": alpha, "ks": logu(0.3, 3.0)}
    params |= {f"F0_{c}": float(rng.uniform(0.05, 0.95)) for c in "RGB"}
    amp, b, c = logu(0.3, 10.0), logu(0.7, 4.0), float(rng.uniform(1.5, 3.5))
    if truth_class == "H_free":
        ratios = {"R": logu(0.55, 0.75), "G": 1.0, "B": logu(1.3, 1.8)}
        for ch in "RGB":
            params |= {
                f"psd_A_{ch}": amp * logu(0.7, 1.4),
                f"psd_b_{ch}": b * ratios[ch],
                f"psd_c_{ch}": c + float(rng.uniform(-0.3, 0.3)),
            }
    elif truth_class != "none":
        params |= {"psd_A": amp, "psd_b": b, "psd_c": c}
    noise = float(rng.uniform(0.01, 0.03))
    specular = "ggx"
    extra: dict = {}
    if misspecification == "two-lobe":
        w, r = float(rng.uniform(0.5, 0.8)), logu(3.0, 6.0)
        mixture = [[w, alpha], [1.0 - w, min(alpha * r, 1.0)]]
        knots = 10
        coef = mixture_coefficients(mixture, knots)
        del params["alpha"]
        params |= {f"ndf_c{k}": float(v) for k, v in enumerate(coef, start=1)}
        params["ndf_tau"] = 1.0
        specular, extra = "tabulated", {"ndf_mixture": mixture}
    effects = ["lambert", specular] + ([EFFECT[truth_class]] if EFFECT[truth_class] else [])
    spectral = "bands:81" if misspecification == "bands81" else "effective"
    spec = ModelSpec.parse("+".join(effects), spectral=spectral)
    return (
        spec.to_dict()
        | {"parameters": params, "noise": noise, "seed": 5000 + i, "convention": "centre"}
        | extra
    )


def dataset_table(truth_class: str, misspecification: str, i: int):
    """The table of one dataset: the truth's noisy table, smoothed for ``nbrdf``."""
    from bayesbrdf.io.nbrdf_train import smooth_with_nbrdf
    from bayesbrdf.io.synthetic import table_from_truth

    table = table_from_truth(draw_truth(truth_class, misspecification, i))
    if misspecification == "nbrdf":
        table = smooth_with_nbrdf(table, epochs=NBRDF_EPOCHS, seed=i)
    return table


def run_one(
    truth_class: str, misspecification: str, i: int, quick: bool, free_wavelengths: bool
) -> dict:
    """Run the wavelength test on one dataset; one CSV row."""
    from dataclasses import replace

    from bayesbrdf.fitting import FitOptions, with_quick
    from bayesbrdf.physics.model import ModelSpec
    from bayesbrdf.wavelength import QUICK_MAX_STEPS, wavelength_test

    t0 = time.perf_counter()
    table = dataset_table(truth_class, misspecification, i)
    options = FitOptions(seed=i)
    if quick:
        options = replace(with_quick(options), max_steps=QUICK_MAX_STEPS, chunk=QUICK_MAX_STEPS)
    base = ModelSpec.parse("lambert+ggx")
    s = wavelength_test(table, base, options, name=f"{truth_class}/{misspecification}/{i}").summary
    row = {
        "truth_class": truth_class,
        "misspecification": misspecification,
        "dataset": i,
        "verdict": s["verdict"],
        "elpd_verdict": s["elpd_verdict"],
        "reasons": ";".join(r["code"] for r in s["reasons"]),
        "n_diffraction_cells": s["n_diffraction_cells"],
        "converged": sum(bool(v) for v in s["converged"].values()),
        "cv": s["cv"]["method"],
        "rms_z_diffraction": _round(s["rms_z_diffraction"], 3),
        "misfit_to_contrast": _round(s["misfit_to_contrast"], 3),
        "quick": int(quick),
    }
    if free_wavelengths:
        free = replace(base, free_wavelengths=True)
        row["verdict_free_wavelengths"] = wavelength_test(table, free, options).summary["verdict"]
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    row["commit"] = git_commit(short=True)
    return row


def confusion(rows: list[dict], column: str = "verdict") -> list[dict]:
    """Per misspecification and truth class: counts of each verdict and the two rates."""
    out = []
    for mis in MISSPECIFICATIONS:
        for cls in CLASSES:
            sub = [r for r in rows if r["misspecification"] == mis and r["truth_class"] == cls]
            if not sub:
                continue
            n = len(sub)
            counts = {v: sum(r[column] == v for r in sub) for v in VERDICTS}
            wrong = sum(is_wrong(cls, r[column]) for r in sub)
            right = sum(r[column] == CORRECT[cls] for r in sub)
            out.append(
                {"column": column, "misspecification": mis, "truth_class": cls, "n": n}
                | counts
                | {"wrong_definite": round(wrong / n, 4), "correct": round(right / n, 4)}
            )
    return out


def markdown(table: list[dict]) -> str:
    head = (
        "| misspecification | truth | n | " + " | ".join(VERDICTS) + " | wrong definite | correct |"
    )
    lines = [head, "| --- | --- | ---: |" + " ---: |" * (len(VERDICTS) + 2)]
    for r in table:
        counts = " | ".join(str(r[v]) for v in VERDICTS)
        lines.append(
            f"| {r['misspecification']} | {r['truth_class']} | {r['n']} | {counts} "
            f"| {100 * r['wrong_definite']:.0f} % | {100 * r['correct']:.0f} % |"
        )
    return "\n".join(lines)


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def write_outputs(out: Path, rows: list[dict]) -> None:
    rows.sort(
        key=lambda r: (
            MISSPECIFICATIONS.index(r["misspecification"]),
            CLASSES.index(r["truth_class"]),
            int(r["dataset"]),
        )
    )
    write_rows_csv(out / "verdict_calibration.csv", FIELDS, rows)
    tables = {c: confusion(rows, c) for c in ("verdict", "elpd_verdict")}
    write_rows_csv(out / "verdict_confusion.csv", list(tables["verdict"][0]),
                   tables["verdict"] + tables["elpd_verdict"])  # fmt: skip
    commits = sorted({r["commit"] for r in rows})
    text = (
        f"Gated verdicts ({len(rows)} datasets, commits {', '.join(commits)}):\n\n"
        f"{markdown(tables['verdict'])}\n\nWhat the ELPD alone says (before the gates):\n\n"
        f"{markdown(tables['elpd_verdict'])}\n"
    )
    with atomic_path(out / "verdict_confusion.md") as tmp:
        tmp.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40, help="datasets per class and misspecification")
    ap.add_argument("--classes", nargs="+", choices=CLASSES, default=list(CLASSES))
    ap.add_argument(
        "--misspecifications", nargs="+", choices=MISSPECIFICATIONS, default=list(MISSPECIFICATIONS)
    )
    ap.add_argument("--quick", action="store_true", help="quick fits (a smoke run)")
    ap.add_argument("--free-wavelengths", action="store_true", help="add the sensitivity column")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--out", default=str(ROOT / "results"), help="output folder")
    args = ap.parse_args(argv)
    if args.n < 1 or args.jobs < 1:
        print("verdict_calibration: --n and --jobs must be >= 1", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = read_rows(out / "verdict_calibration.csv")
    done = {(r["truth_class"], r["misspecification"], int(r["dataset"])) for r in rows}
    todo = [
        (cls, mis, i)
        for i in range(args.n)
        for mis in args.misspecifications
        for cls in args.classes
        if (cls, mis, i) not in done
    ]

    def record(row: dict) -> None:
        rows.append(row)
        write_outputs(out, rows)
        print(
            f"{row['truth_class']}/{row['misspecification']}/{row['dataset']}: {row['verdict']} "
            f"(ELPD alone: {row['elpd_verdict']}; {row['wall_s']} s)",
            file=sys.stderr,
            flush=True,
        )

    extra = (args.quick, args.free_wavelengths)
    if args.jobs == 1:
        for job in todo:
            record(run_one(*job, *extra))
        return 0
    from bayesbrdf.batch.executors import LocalPool

    with LocalPool(args.jobs) as pool:
        futures = [pool.submit(run_one, *job, *extra) for job in todo]
        for fut in pool.as_completed(futures):
            record(fut.result())
    return 0


if __name__ == "__main__":
    sys.exit(main())
