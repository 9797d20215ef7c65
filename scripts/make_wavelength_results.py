"""Wavelength-consistency results: ``.venv/bin/python scripts/make_wavelength_results.py``.

Runs ``bayesbrdf wavelength`` (DESIGN §7: H_λ, H_0 and H_free fitted to the same data and
compared by LOO) on neural reconstructions of MERL materials (``nbrdf:NAME``: networks fitted
to the measurements, evaluated at the MERL bin centres; *not* the measurements, so their noise
and fine structure are the network's) and writes, under ``results/``:

- ``wavelength_nbrdf.csv``: one row per material: verdict, the §4 count, ELPDs, the paired
  differences with their dse, H_free's b_R/b_G and b_B/b_G (mean, 94 % HDI) beside the
  predictions of H_λ (1) and H_0 (λ_R/λ_G, λ_B/λ_G), LOO reliability, convergence, wall time;
- ``wavelength_nbrdf.json``: the full summaries;
- ``wavelength_nbrdf_fig2a.png``: the 2015 paper's figure 2(a), one row per material.

The CSV is rewritten after every material, so an interrupted run keeps what it finished.
Default: the six materials below, each fit with the default sampler settings (4 ensembles)
capped at ``--max-steps 600`` (3 fits per material; one to two hours on a busy 2-core
machine); ``--quick`` uses the command's quick settings instead.
``BAYESBRDF_DATA`` defaults to ``../shared/data``.
"""

import argparse
import csv
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.fitting import FitOptions, with_quick
from bayesbrdf.io.sources import open_source
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.plots import plot_wavelength, save_figure
from bayesbrdf.wavelength import QUICK_MAX_STEPS, wavelength_test

ROOT = Path(__file__).resolve().parents[1]
#: (material, kind): two metals asked for by name, then one of each kind.
MATERIALS = (
    ("alum-bronze", "metal"),
    ("brass", "metal"),
    ("aluminium", "metal"),
    ("green-plastic", "plastic"),
    ("pearl-paint", "paint"),
    ("red-fabric", "fabric"),
)
PAIRS = ("H_lambda-H_0", "H_free-H_lambda", "H_free-H_0")


def row_of(name: str, kind: str, s: dict) -> dict:
    row = {
        "material": name,
        "kind": kind,
        "verdict": s["verdict"],
        "n_diffraction_cells": s["n_diffraction_cells"],
    }
    for h, v in s["elpd"].items():
        row[f"elpd_{h}"] = round(v["elpd"], 1)
        row[f"se_{h}"] = round(v["se"], 1)
    for p in PAIRS:
        row[f"delta_{p}"] = round(s["delta"][p]["delta"], 1)
        row[f"dse_{p}"] = round(s["delta"][p]["dse"], 1)
    for key, col in (("b_R/b_G", "bR_bG"), ("b_B/b_G", "bB_bG")):
        r = s["ratios"][key]
        for k in ("mean", "hdi_low", "hdi_high", "H_lambda", "H_0"):
            row[f"{col}_{k}"] = round(r[k], 4)
    row["loo_reliable"] = ";".join(f"{h}={int(v)}" for h, v in s["loo_reliable"].items())
    row["max_pareto_k"] = ";".join(f"{h}={v['pareto_k_max']:.2f}" for h, v in s["loo"].items())
    row["converged"] = ";".join(f"{h}={int(v)}" for h, v in s["converged"].items())
    row["max_steps"] = s["max_steps"]
    row["wall_s"] = round(s["wall_s"], 1)
    return row


def write_csv(path: Path, rows: list[dict]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def write_json(path: Path, payload) -> None:
    from bayesbrdf.cli.output import to_jsonable

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(to_jsonable(payload), indent=1, allow_nan=False) + "\n")


def markdown(rows: list[dict]) -> str:
    lines = [
        "| material | kind | verdict | cells | ΔELPD H_λ−H_0 (dse) | ΔELPD H_free−H_λ (dse) "
        "| b_R/b_G [94 % HDI] | b_B/b_G [94 % HDI] |",
        "| --- | --- | --- | ---: | ---: | ---: | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['material']} | {r['kind']} | {r['verdict']} | {r['n_diffraction_cells']} "
            f"| {r['delta_H_lambda-H_0']:.0f} ({r['dse_H_lambda-H_0']:.0f}) "
            f"| {r['delta_H_free-H_lambda']:.0f} ({r['dse_H_free-H_lambda']:.0f}) "
            f"| {r['bR_bG_mean']:.2f} [{r['bR_bG_hdi_low']:.2f}, {r['bR_bG_hdi_high']:.2f}] "
            f"| {r['bB_bG_mean']:.2f} [{r['bB_bG_hdi_low']:.2f}, {r['bB_bG_hdi_high']:.2f}] |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--materials", nargs="+", help="nbrdf names (default: the six above)")
    ap.add_argument("--quick", action="store_true", help="the command's --quick settings")
    ap.add_argument("--max-steps", type=int, default=600, help="step cap per fit")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "results"), help="output folder")
    args = ap.parse_args(argv)
    os.environ.setdefault("BAYESBRDF_DATA", str(ROOT.parent / "shared" / "data"))
    kinds = dict(MATERIALS)
    names = args.materials or [m for m, _ in MATERIALS]
    options = FitOptions(seed=args.seed, max_steps=args.max_steps)
    if args.quick:
        options = replace(with_quick(options), max_steps=QUICK_MAX_STEPS, chunk=QUICK_MAX_STEPS)
    out = Path(args.out)
    rows, summaries, figures = [], {}, []
    base = ModelSpec.parse("lambert+ggx")
    for i, name in enumerate(names, 1):
        t0 = time.perf_counter()
        table = open_source(f"nbrdf:{name}")
        res = wavelength_test(table, base, options, name=f"nbrdf:{name}")
        summaries[name] = res.summary
        figures.append(res.figure)
        rows.append(row_of(name, kinds.get(name, ""), res.summary))
        write_csv(out / "wavelength_nbrdf.csv", rows)
        write_json(out / "wavelength_nbrdf.json", summaries)
        print(
            f"[{i}/{len(names)}] {name}: {res.summary['verdict']} "
            f"({time.perf_counter() - t0:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
    save_figure(plot_wavelength(figures), out / "wavelength_nbrdf_fig2a.png", dpi=100)
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
