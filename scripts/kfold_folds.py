"""K-fold folds with warm surrogates beside DE + stretch folds, on one full fit.

``.venv/bin/python scripts/kfold_folds.py nbrdf:alum-bronze [--model M] [--k 10] [--seed 0]``

Fits the model once with default settings (:func:`bayesbrdf.fitting.fit_table`), then runs the
blocked K-fold of :func:`bayesbrdf.cv.kfold` twice on that fit, side by side: with the full
fit's surrogates as the folds' warm kernels (the default since 1910502) and without them (DE +
stretch folds, as before). Prints, and writes as JSON to ``--out`` (default stdout only), each
variant's wall time, per-fold wall time and worst nested R-hat, reliability and ELPD.
``BAYESBRDF_DATA`` defaults to ``../shared/data``.
"""

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source")
    ap.add_argument("--model", default="lambert+ggx+diffraction")
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="JSON file to write")
    args = ap.parse_args(argv)
    os.environ.setdefault("BAYESBRDF_DATA", str(ROOT.parent / "shared" / "data"))

    from bayesbrdf import cv
    from bayesbrdf.core.atomic import atomic_path
    from bayesbrdf.core.versions import git_commit
    from bayesbrdf.fitting import FitOptions, fit_table, resolve_moves
    from bayesbrdf.io.sources import open_source
    from bayesbrdf.physics.model import ModelSpec

    table = open_source(args.source)
    options = resolve_moves(FitOptions(seed=args.seed))
    t0 = time.perf_counter()
    full = fit_table(table, ModelSpec.parse(args.model), options)
    out: dict = {"source": args.source, "model": args.model, "commit": git_commit()}
    out["full_s"] = round(time.perf_counter() - t0, 1)
    print(f"full fit: {out['full_s']} s", flush=True)
    plain = replace(full, final_surrogates=())
    for name, fit in (("warm-surrogates", full), ("de-stretch", plain)):
        r = cv.kfold(table, fit, options, k=args.k)
        out[name] = {
            "wall_s": round(r.wall_s, 1),
            "fold_wall_s": [round(w, 1) for w in r.fold_wall_s],
            "fold_max_nested_rhat": [round(x, 4) for x in r.fold_max_nested_rhat],
            "reliable": r.reliable,
            "elpd": round(r.elpd, 1),
            "se": round(r.se, 1),
        }
        print(name, json.dumps(out[name]), flush=True)
    if args.out is not None:
        with atomic_path(args.out) as tmp:
            Path(tmp).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
