"""Does every reconstruction converge? ``.venv/bin/python scripts/make_convergence_results.py``.

Fits ``lambert+ggx+diffraction`` to all 100 ``nbrdf:`` materials (the neural reconstructions of
MERL) with default settings, through :func:`bayesbrdf.batch.runner.execute_batch` (the code
behind ``bayesbrdf batch nbrdf:all --model lambert+ggx+diffraction``), and writes
``results/nbrdf_convergence.csv``: one row per material with whether its fit converged
(nested R-hat ≤ 1.01 and bulk ESS ≥ 400 for every parameter), the steps, the wall time, the
worst nested R-hat and bulk ESS with their parameters, τ_max, the posterior mean of σ0 (the
misfit in log ρ), the outcome of each ensemble's surrogate fits
(:mod:`bayesbrdf.inference.schedule`) and their transition acceptance, the commit that
computed the row, and for an unconverged fit why, in the terms of the convergence rule.

The runs go to ``runs/nbrdf-convergence/`` (ignored by git); a rerun reuses every finished run
(the batch's resume), so an interrupted regeneration continues where it stopped, and
``--materials`` limits it to some materials. Options: ``--jobs N`` or ``--scheduler ADDRESS``.
``BAYESBRDF_DATA`` defaults to ``../shared/data``.
"""

import argparse
import csv
import json
import math
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from make_batch_results import _batch, _g  # noqa: E402

RESULTS = ROOT / "results"
RUNS = ROOT / "runs" / "nbrdf-convergence"
MODEL = "lambert+ggx+diffraction"
COLUMNS = [
    "material", "converged", "n_steps", "wall_s", "max_nested_rhat", "worst_rhat_parameter",
    "min_ess_bulk", "worst_ess_parameter", "tau_max", "sigma0", "surrogate_fits",
    "min_transition_acceptance", "why", "commit",
]  # fmt: skip


def _row(material: str, run: Path) -> dict:
    """The convergence facts of one run file."""
    import h5py

    with h5py.File(run, "r") as f:
        sampling = json.loads(f.attrs["sampling"])
        timings = json.loads(f.attrs["timings"])
        commit = json.loads(f.attrs["versions"]).get("commit", "")
        post = f["posterior"]
        sigma0 = float(post["sigma0"][()].mean()) if "sigma0" in post else None
        params = sampling["diagnostics"]["parameters"]
        worst_rhat = max(params, key=lambda p: params[p]["nested_rhat"])
        apart = _ensembles_apart(post[worst_rhat][()], post["ensemble"][()])
    diag = sampling["diagnostics"]
    worst_ess = min(params, key=lambda p: params[p]["ess_bulk"])
    limits = diag["thresholds"]
    why = []
    if not sampling["converged"]:
        slow = [p for p, d in params.items() if d["nested_rhat"] > limits["max_nested_rhat"]]
        few = [p for p, d in params.items() if d["ess_bulk"] < limits["min_ess"]]
        if slow:
            why.append(
                f"nested R-hat > {limits['max_nested_rhat']:g}: "
                + " ".join(slow)
                + f" (ensemble means of {worst_rhat} up to {apart:.1f} within-ensemble sd"
                " apart)"
            )
        if few:
            why.append(f"bulk ESS < {limits['min_ess']:g}: " + " ".join(few))
        if not why:
            why.append("chain too short for its burn-in (5 tau_max)")
    surrogates = sampling.get("surrogates") or []
    fits = ";".join(",".join(f"{s}:{o}" for s, o in info.get("fits", [])) for info in surrogates)
    acceptance = [i["transition_acceptance"] for i in surrogates if "transition_acceptance" in i]
    return {
        "material": material,
        "converged": bool(sampling["converged"]),
        "n_steps": sampling["n_steps"],
        "wall_s": round(float(timings["wall_s"]), 1),
        "max_nested_rhat": _g(params[worst_rhat]["nested_rhat"], 5),
        "worst_rhat_parameter": worst_rhat,
        "min_ess_bulk": _g(params[worst_ess]["ess_bulk"], 4),
        "worst_ess_parameter": worst_ess,
        "tau_max": _g(max((t for t in sampling["tau"].values() if t is not None), default=None), 3),
        "sigma0": _g(sigma0, 3),
        "surrogate_fits": fits,
        "min_transition_acceptance": _g(min(acceptance), 3) if acceptance else "",
        "why": "; ".join(why),
        "commit": commit,
    }


def _ensembles_apart(draws, ensemble) -> float:
    """How far apart the ensembles' means are: (max − min) / pooled within-ensemble sd.

    Well above 1: the ensembles sit in different places (modes, or not yet mixed); near or
    below 1 with a nested R-hat above its threshold: they overlap but mix slowly.
    """
    import numpy as np

    groups = [draws[ensemble == k].ravel() for k in np.unique(ensemble)]
    means = np.array([g.mean() for g in groups])
    within = math.sqrt(np.mean([g.var() for g in groups]))
    return float((means.max() - means.min()) / within) if within > 0 else math.inf


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--scheduler", default=None, help="dask scheduler address")
    ap.add_argument("--materials", nargs="*", help="some materials only (default: all 100)")
    args = ap.parse_args(argv)
    os.environ.setdefault("BAYESBRDF_DATA", str(ROOT.parent / "shared" / "data"))

    from bayesbrdf.batch.sources import expand_sources
    from bayesbrdf.batch.tasks import SourceOptions, make_tasks
    from bayesbrdf.core.atomic import atomic_path
    from bayesbrdf.fitting import FitOptions
    from bayesbrdf.io.nbrdf import nbrdf_weights_path
    from bayesbrdf.physics.model import ModelSpec

    weights = str(nbrdf_weights_path(None).resolve())
    wanted = [f"nbrdf:{m}" for m in args.materials] if args.materials else ["nbrdf:all"]
    sources = expand_sources(wanted, nbrdf_weights=weights)
    tasks = make_tasks(
        sources, [ModelSpec.parse(MODEL)], FitOptions(seed=0), SourceOptions(nbrdf_weights=weights)
    )
    _batch(tasks, RUNS, args, "nbrdf convergence")
    manifest = json.loads((RUNS / "batch.json").read_text())
    path = RESULTS / "nbrdf_convergence.csv"
    rows = {}
    if path.exists():  # rows of materials not fitted this time are kept
        with open(path, newline="", encoding="utf-8") as fh:
            rows = {r["material"]: r for r in csv.DictReader(fh)}
    for t in manifest["tasks"]:
        if t["status"] in ("done", "skipped") and (RUNS / t["file"]).exists():
            material = t["source"].split(":", 1)[1]
            rows[material] = _row(material, RUNS / t["file"])
    ordered = [rows[m] for m in sorted(rows)]
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(ordered)
    n_conv = sum(str(r["converged"]) == "True" for r in ordered)
    print(f"{n_conv} of {len(ordered)} converged -> {path}")
    for r in ordered:
        if str(r["converged"]) != "True":
            print(f"  {r['material']}: {r['why']} (steps {r['n_steps']}, sigma0 {r['sigma0']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
