"""Wavelength-consistency results: ``.venv/bin/python scripts/make_wavelength_results.py``.

Runs ``bayesbrdf wavelength`` (DESIGN §7: H_λ, H_0 and H_free fitted to the same data and
compared by cross-validation, the verdict gated on convergence, reliable cross-validation and
adequacy) on neural reconstructions of MERL materials (``nbrdf:NAME``: networks fitted to the
measurements, evaluated at the MERL bin centres; *not* the measurements, so their noise and
fine structure are the network's) and writes, under ``results/``:

- ``wavelength_nbrdf.csv``: one row per material: verdict and its reason codes, the §4 count,
  ELPDs, the paired differences with their dse (over all cells and over the diffraction-shaped
  cells alone), H_free's b_R/b_G and b_B/b_G (mean, 94 % HDI) beside the predictions of H_λ
  (1) and H_0 (λ_R/λ_G, λ_B/λ_G), the cross-validation used and its reliability, the largest
  Pareto k, convergence (max nested R-hat, min bulk ESS), the best hypothesis's rms
  standardized residual on the diffraction cells, each hypothesis's σ0 and smooth misfit on
  those cells with the misfit-to-contrast ratio of the ELPD's verdict (rows since format 3),
  wall time, and the commit that computed it;
- ``wavelength_nbrdf.json``: the full summaries, keyed by material;
- ``wavelength_nbrdf_fig2a.png``: the 2015 paper's figure 2(a), one row per material.

Resumable: a material whose row was computed by the current commit is skipped (``--redo``
recomputes it); the files are rewritten after every material. Rows of other commits are kept,
each with its own commit. Defaults: the twelve materials below, the default sampler settings
(each fit until converged or ``--max-steps``, default 6000), ``--cv auto``. ``BAYESBRDF_DATA``
defaults to ``../shared/data``.
"""

import argparse
import csv
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bayesbrdf.core.atomic import atomic_path, write_rows_csv
from bayesbrdf.core.versions import git_commit
from bayesbrdf.fitting import FitOptions, with_quick
from bayesbrdf.io.sources import open_source
from bayesbrdf.physics.model import SPECULAR_EFFECTS, ModelSpec
from bayesbrdf.plots import plot_wavelength, save_figure
from bayesbrdf.wavelength import CV_METHODS, QUICK_MAX_STEPS, wavelength_test, with_specular

ROOT = Path(__file__).resolve().parents[1]
#: (material, kind): two metals asked for by name, then metals, plastics, paints and fabrics.
MATERIALS = (
    ("alum-bronze", "metal"),
    ("brass", "metal"),
    ("aluminium", "metal"),
    ("chrome", "metal"),
    ("nickel", "metal"),
    ("green-plastic", "plastic"),
    ("blue-acrylic", "plastic"),
    ("specular-red-phenolic", "plastic"),
    ("pearl-paint", "paint"),
    ("gold-metallic-paint2", "paint"),
    ("red-fabric", "fabric"),
    ("dark-specular-fabric", "fabric"),
)
HYPOTHESES = ("H_lambda", "H_0", "H_free")
PAIRS = ("H_lambda-H_0", "H_free-H_lambda", "H_free-H_0")


def _round(v, nd: int):
    return None if v is None else round(float(v), nd)


def convergence_of(res) -> dict:
    """Hypothesis -> the sampler's convergence diagnostics of its full fit."""
    from bayesbrdf.inference.results import run_info

    return {h: run_info(res.fits[h].run)["sampling"]["diagnostics"] for h in HYPOTHESES}


def figure_json(fig) -> dict:
    """A :class:`bayesbrdf.wavelength.FigureData` as JSON-able lists (the figure is redrawn
    from the JSON when a resumed run skips a material)."""
    return {k: getattr(fig, k) for k in fig.__dataclass_fields__}


def figure_of(d: dict):
    from bayesbrdf.wavelength import FigureData

    arrays = {k: np.asarray(v, dtype=float) for k, v in d.items() if k not in
              ("name", "verdict", "n_cells", "x", "f", "rho")}  # fmt: skip
    lists = {k: [np.asarray(c, dtype=float) for c in d[k]] for k in ("x", "f", "rho")}
    return FigureData(name=d["name"], verdict=d["verdict"], n_cells=int(d["n_cells"]),
                      **lists, **arrays)  # fmt: skip


def row_of(name: str, kind: str, s: dict, commit: str) -> dict:
    """One CSV row of a wavelength summary (format version 2) with its ``convergence``."""
    row = {
        "material": name,
        "kind": kind,
        "verdict": s["verdict"],
        "elpd_verdict": s["elpd_verdict"],
        "reasons": ";".join(r["code"] for r in s["reasons"]),
        "specular": s["specular"],
        "cv": s["cv"]["method"],
        "n_diffraction_cells": s["n_diffraction_cells"],
    }
    for h in HYPOTHESES:
        row[f"elpd_{h}"] = _round(s["elpd"][h]["elpd"], 1)
        row[f"se_{h}"] = _round(s["elpd"][h]["se"], 1)
    for p in PAIRS:
        row[f"delta_{p}"] = _round(s["delta"][p]["delta"], 1)
        row[f"dse_{p}"] = _round(s["delta"][p]["dse"], 1)
    diff = s.get("delta_diffraction") or {}
    for p in PAIRS:
        row[f"delta_diffraction_{p}"] = _round((diff.get(p) or {}).get("delta"), 1)
        row[f"dse_diffraction_{p}"] = _round((diff.get(p) or {}).get("dse"), 1)
    for key, col in (("b_R/b_G", "bR_bG"), ("b_B/b_G", "bB_bG")):
        r = s["ratios"][key]
        for k in ("mean", "hdi_low", "hdi_high", "H_lambda", "H_0"):
            row[f"{col}_{k}"] = _round(r[k], 4)
    row["cv_reliable"] = ";".join(f"{h}={int(s['cv_reliable'][h])}" for h in HYPOTHESES)
    row["max_pareto_k"] = ";".join(f"{h}={s['loo'][h]['pareto_k_max']:.2f}" for h in HYPOTHESES)
    row["converged"] = ";".join(f"{h}={int(s['converged'][h])}" for h in HYPOTHESES)
    conv = s["convergence"]
    row["max_nested_rhat"] = ";".join(f"{h}={conv[h]['max_nested_rhat']:.3f}" for h in HYPOTHESES)
    row["min_ess_bulk"] = ";".join(f"{h}={conv[h]['min_ess_bulk']:.0f}" for h in HYPOTHESES)
    row["residual_best"] = s["residual_best"]
    row["rms_z_diffraction"] = _round(s["rms_z_diffraction"], 3)
    misfit = s["misfit"]
    for h in HYPOTHESES:
        row[f"sigma0_{h}"] = _round((s["sigma0"][h] or {}).get("mean"), 4)
        row[f"misfit_{h}"] = _round(misfit["smooth"][h], 4)
    row["misfit_to_contrast"] = _round(s["misfit_to_contrast"], 3)
    row["max_steps"] = s["max_steps"]
    row["wall_s"] = _round(s["wall_s"], 1)
    row["commit"] = commit
    return row


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(line for line in fh if not line.startswith("#")))


def write_json(path: Path, payload) -> None:
    from bayesbrdf.cli.output import to_jsonable

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(to_jsonable(payload), indent=1, allow_nan=False) + "\n")


def markdown(rows: list[dict]) -> str:
    lines = [
        "| material | kind | verdict | reasons | cells | ΔELPD H_λ−H_0 (dse) "
        "| ΔELPD H_free−H_λ (dse) | max Pareto k | rms z (diffraction) | commit |",
        "| --- | --- | --- | --- | ---: | ---: | ---: | --- | ---: | --- |",
    ]
    for r in rows:
        f = {k: float(r[k]) for k in ("delta_H_lambda-H_0", "dse_H_lambda-H_0",
                                      "delta_H_free-H_lambda", "dse_H_free-H_lambda")}  # fmt: skip
        lines.append(
            f"| {r['material']} | {r['kind']} | {r['verdict']} | {r['reasons']} "
            f"| {r['n_diffraction_cells']} "
            f"| {f['delta_H_lambda-H_0']:.0f} ({f['dse_H_lambda-H_0']:.0f}) "
            f"| {f['delta_H_free-H_lambda']:.0f} ({f['dse_H_free-H_lambda']:.0f}) "
            f"| {r['max_pareto_k']} | {r['rms_z_diffraction']} | {r['commit'][:7]} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--materials", nargs="+", help="nbrdf names (default: the twelve above)")
    ap.add_argument("--quick", action="store_true", help="the command's --quick settings")
    ap.add_argument(
        "--max-steps",
        type=int,
        default=FitOptions.max_steps,
        help="step cap per fit (default %(default)s)",
    )
    ap.add_argument("--cv", choices=CV_METHODS, default="auto")
    ap.add_argument("--specular", choices=SPECULAR_EFFECTS, default="ggx")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--redo", action="store_true", help="recompute rows of the current commit")
    ap.add_argument("--out", default=str(ROOT / "results"), help="output folder")
    args = ap.parse_args(argv)
    os.environ.setdefault("BAYESBRDF_DATA", str(ROOT.parent / "shared" / "data"))
    kinds = dict(MATERIALS)
    names = args.materials or [m for m, _ in MATERIALS]
    options = FitOptions(seed=args.seed, max_steps=args.max_steps)
    if args.quick:
        options = replace(with_quick(options), max_steps=QUICK_MAX_STEPS, chunk=QUICK_MAX_STEPS)
    base = with_specular(ModelSpec.parse("lambert+ggx"), args.specular)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out / "wavelength_nbrdf.csv", out / "wavelength_nbrdf.json"
    commit = git_commit()
    rows = {r["material"]: r for r in read_rows(csv_path)}
    summaries = json.loads(json_path.read_text()) if json_path.exists() else {}
    summaries = {k: v for k, v in summaries.items() if k in rows}
    for i, name in enumerate(names, 1):
        if not args.redo and rows.get(name, {}).get("commit") == commit and name in summaries:
            print(f"[{i}/{len(names)}] {name}: done on {commit[:7]}", file=sys.stderr)
            continue
        t0 = time.perf_counter()
        table = open_source(f"nbrdf:{name}")
        res = wavelength_test(table, base, options, name=f"nbrdf:{name}", cv=args.cv)
        summaries[name] = res.summary | {
            "commit": commit,
            "convergence": convergence_of(res),
            "figure": figure_json(res.figure),
        }
        rows[name] = row_of(name, kinds.get(name, ""), summaries[name], commit)
        order = [m for m in names if m in rows] + [m for m in rows if m not in names]
        fields = list(dict.fromkeys(k for m in order for k in rows[m]))  # older rows: fewer
        write_rows_csv(csv_path, fields, [rows[m] for m in order])
        write_json(json_path, {m: summaries[m] for m in order if m in summaries})
        print(
            f"[{i}/{len(names)}] {name}: {res.summary['verdict']} "
            f"({'; '.join(r['code'] for r in res.summary['reasons'])}; "
            f"{time.perf_counter() - t0:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
    figures = [figure_of(summaries[m]["figure"]) for m in names if "figure" in summaries.get(m, {})]
    if figures:
        save_figure(plot_wavelength(figures), out / "wavelength_nbrdf_fig2a.png", dpi=100)
    print(markdown([rows[m] for m in names if m in rows]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
