"""Calibration of the posterior (issue "Bayesian fitting", full tier).

Fits N synthetic datasets whose parameters are drawn from the distribution below (the
presets' physical ranges) with fresh noise, once with the dominance prior (β = 1) and once
without (β = 0), with default (full-convergence) settings, and writes

- results/calibration.csv: one row per dataset x β x physical parameter (truth, posterior
  mean, sd, 94 % HDI, inside, converged, wall time, and the commit of the code that computed
  it — empty for rows computed before the column existed);
- results/dominance_prior.csv: per β and parameter, HDI coverage, mean posterior sd, mean
  |error| / truth, and mean |error| / sd.

Resumable: datasets already in results/calibration.csv are skipped.

    .venv/bin/python scripts/calibration.py --n 40 --jobs 2   # the full tier (hours on 2 cores)
    .venv/bin/python scripts/calibration.py --n 4 --quick     # a smoke run
    .venv/bin/python scripts/calibration.py --betas 1 --moves surrogate \
        --out results/surrogate_moves                        # the surrogate moves, β = 1

With ``--jobs N`` the fits run in N single-threaded worker processes
(:class:`bayesbrdf.batch.executors.LocalPool`); this process writes the files as fits finish.

Parameter distribution (model lambert+ggx+diffraction, Schlick, height-correlated,
effective wavelengths): kd_c ~ U(0.01, 0.3); alpha ~ logU(0.03, 0.3); ks ~ logU(0.3, 3);
F0_c ~ U(0.05, 0.95); psd_A ~ logU(0.3, 10) 1/sr; psd_b ~ logU(0.7, 4) µm; psd_c ~ U(1.5, 3.5);
noise σ ~ U(0.01, 0.03); noise seed = 1000 + dataset index.
"""

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.versions import git_commit
from bayesbrdf.fitting import FitOptions, fit_table, run_summary, with_quick
from bayesbrdf.inference.moves import MOVE_SETS
from bayesbrdf.io.synthetic import table_from_truth
from bayesbrdf.physics.model import ModelSpec

ROOT = Path(__file__).resolve().parents[1]
MODEL = "lambert+ggx+diffraction"
FIELDS = [
    "dataset", "beta", "parameter", "truth", "mean", "sd", "hdi_low", "hdi_high", "inside",
    "converged", "n_steps", "wall_s", "commit",
]  # fmt: skip


def draw_truth(i: int) -> dict:
    """The truth of dataset ``i`` (its own generator, so datasets do not depend on each other)."""
    rng = np.random.default_rng([2026, i])

    def logu(lo, hi):
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    params = {f"kd_{c}": float(rng.uniform(0.01, 0.3)) for c in "RGB"}
    params |= {"alpha": logu(0.03, 0.3), "ks": logu(0.3, 3.0)}
    params |= {f"F0_{c}": float(rng.uniform(0.05, 0.95)) for c in "RGB"}
    params |= {"psd_A": logu(0.3, 10.0), "psd_b": logu(0.7, 4.0), "psd_c": rng.uniform(1.5, 3.5)}
    spec = ModelSpec.parse(MODEL)
    return spec.to_dict() | {
        "parameters": {k: float(v) for k, v in params.items()},
        "noise": float(rng.uniform(0.01, 0.03)),
        "seed": 1000 + i,
        "convention": "centre",
    }


def fit_one(i: int, beta: float, quick: bool, moves: str = "auto") -> list[dict]:
    """Fit dataset ``i`` with dominance weight ``beta``; one row per physical parameter."""
    truth = draw_truth(i)
    table = table_from_truth(truth)
    options = FitOptions(seed=i, det_prior_weight=beta, moves=moves)
    if quick:
        options = with_quick(options)
    t0 = time.perf_counter()
    out = fit_table(table, ModelSpec.from_dict(truth), options)
    summary = run_summary(out.run)
    commit = git_commit(short=True)
    rows = []
    for name, value in truth["parameters"].items():
        p = summary["parameters"][name]
        rows.append(
            {
                "dataset": i, "beta": beta, "parameter": name, "truth": value,
                "mean": p["mean"], "sd": p["sd"], "hdi_low": p["hdi_low"],
                "hdi_high": p["hdi_high"], "inside": int(p["hdi_low"] <= value <= p["hdi_high"]),
                "converged": int(summary["converged"]), "n_steps": summary["n_steps"],
                "wall_s": round(time.perf_counter() - t0, 1), "commit": commit,
            }
        )  # fmt: skip
    return rows


def read_rows(path: Path) -> list[dict]:
    """Rows already computed."""
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def write_csv(path: Path, rows: list[dict], fields: list[str]) -> None:
    """Write rows atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, restval="")
        w.writeheader()
        w.writerows(rows)


def dominance_table(rows: list[dict]) -> list[dict]:
    """Coverage, posterior sd and error per β and parameter."""
    out = []
    for beta in sorted({float(r["beta"]) for r in rows}, reverse=True):
        sub = [r for r in rows if float(r["beta"]) == beta]
        for name in ["pooled", *dict.fromkeys(r["parameter"] for r in sub)]:
            rs = sub if name == "pooled" else [r for r in sub if r["parameter"] == name]
            truth = np.array([float(r["truth"]) for r in rs])
            mean = np.array([float(r["mean"]) for r in rs])
            sd = np.array([float(r["sd"]) for r in rs])
            out.append(
                {
                    "beta": beta, "parameter": name, "n": len(rs),
                    "coverage": round(float(np.mean([int(r["inside"]) for r in rs])), 4),
                    "mean_sd_over_truth": round(float(np.mean(sd / np.abs(truth))), 6),
                    "mean_abs_error_over_truth": round(
                        float(np.mean(np.abs(mean - truth) / np.abs(truth))), 6),
                    "mean_abs_error_over_sd": round(float(np.mean(np.abs(mean - truth) / sd)), 3),
                }
            )  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the calibration suite."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40, help="number of datasets (default 40)")
    ap.add_argument("--betas", default="1,0", help="dominance weights (default 1,0)")
    ap.add_argument("--quick", action="store_true", help="quick fits (a smoke run)")
    ap.add_argument("--out", default=str(ROOT / "results"), help="output folder")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument(
        "--moves", choices=("auto", *MOVE_SETS), default="auto", help="the fits' move set"
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cal = out / "calibration.csv"
    rows = read_rows(cal)
    done = {(int(r["dataset"]), float(r["beta"])) for r in rows}
    todo = [
        (i, beta)
        for i in range(args.n)
        for beta in (float(b) for b in args.betas.split(","))
        if (i, beta) not in done
    ]

    def record(i: int, beta: float, new: list[dict]) -> None:
        rows.extend(new)
        rows.sort(key=lambda r: (int(r["dataset"]), -float(r["beta"])))
        write_csv(cal, rows, FIELDS)
        table = dominance_table(rows)
        write_csv(out / "dominance_prior.csv", table, list(table[0]))
        print(f"dataset {i} beta {beta}: done ({len(rows)} rows)", file=sys.stderr, flush=True)

    if args.jobs <= 1:
        for i, beta in todo:
            record(i, beta, fit_one(i, beta, args.quick, args.moves))
        return 0
    from bayesbrdf.batch.executors import LocalPool

    with LocalPool(args.jobs) as pool:
        futures = {
            pool.submit(fit_one, i, beta, args.quick, args.moves): (i, beta) for i, beta in todo
        }
        for fut in pool.as_completed(futures):
            record(*futures[fut], fut.result())
    return 0


if __name__ == "__main__":
    sys.exit(main())
