"""Batch results for the README: ``.venv/bin/python scripts/make_batch_results.py``.

Runs two batches through :func:`bayesbrdf.batch.runner.execute_batch` (the code behind ``bayesbrdf
batch``) and writes, under ``results/``:

- ``synthetic_suite.csv`` and ``synthetic_suite.md``: recovery on every synthetic preset,
  each fitted with its own model (truth, posterior mean, sd, 94 % HDI, whether the truth is
  inside it, convergence);
- ``merl_nbrdf_summary.csv``: ``lambert+ggx+diffraction`` posteriors of 18 ``nbrdf:``
  materials (neural reconstructions of MERL, not the measurements) spanning metals,
  plastics, paints and fabrics.

By default every fit is a ``--quick`` one (2 ensembles, at most 200 steps, walkers 2P + 2):
full runs of 24 materials do not fit in the time of a shared 2-core machine. The files say
so in their first line. ``--full`` uses the default sampler settings instead.

The runs go to ``runs/batch-results/`` (ignored by git); a rerun reuses every finished run
(the batch's resume), so an interrupted regeneration continues where it stopped.
``BAYESBRDF_DATA`` defaults to ``../shared/data``. Options: ``--jobs N`` or ``--scheduler
ADDRESS`` (as for ``bayesbrdf batch``), ``--only synthetic|nbrdf``.
"""

# Top-level imports stay light: the local pool's spawned workers import this file again.
import argparse
import csv
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
RUNS = ROOT / "runs" / "batch-results"
NBRDF_MODEL = "lambert+ggx+diffraction"
#: Materials by class: MERL names (shared/data/README.md).
NBRDF_MATERIALS = {
    "metal": ("aluminium", "brass", "chrome", "nickel", "ss440", "tungsten-carbide"),
    "plastic": ("green-plastic", "red-plastic", "specular-black-phenolic", "pvc"),
    "paint": ("pearl-paint", "gold-metallic-paint", "white-paint", "dark-blue-paint"),
    "fabric": ("red-fabric", "blue-fabric", "white-fabric", "black-fabric"),
}


def _mode_line(full: bool) -> str:
    how = (
        "full runs (default sampler settings)"
        if full
        else "QUICK runs (--quick: 2 ensembles, at most 200 steps per walker, walkers 2P+2; "
        "converged is usually False)"
    )
    return (
        f"bayesbrdf batch, seed 0, {how}; regenerate with "
        ".venv/bin/python scripts/make_batch_results.py"
    )


def _options(full: bool):
    from bayesbrdf.fitting import FitOptions, with_quick

    return FitOptions(seed=0) if full else with_quick(FitOptions(seed=0))


def _executor(args, n_tasks: int):
    from bayesbrdf.batch.executors import make_executor

    return make_executor(args.jobs, args.scheduler, n_tasks)


def _batch(tasks, out: Path, args, label: str):
    from bayesbrdf.batch.runner import execute_batch

    out.mkdir(parents=True, exist_ok=True)
    with _executor(args, len(tasks)) as executor:
        result = execute_batch(
            tasks,
            out,
            executor,
            progress=sys.stderr.isatty(),
            settings={"script": "scripts/make_batch_results.py", "part": label},
        )
    print(
        f"{label}: {len(result.done)} done ({len(result.skipped)} reused), "
        f"{len(result.failed)} failed, {result.elapsed_s:.0f} s -> {out}",
        file=sys.stderr,
    )
    return result


def _write(path: Path, comments: list[str], columns: list[str], rows: list[dict]) -> None:
    from bayesbrdf.core.atomic import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        for comment in comments:
            fh.write(f"# {comment}\n")
        writer = csv.DictWriter(fh, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)


def _g(x, nd: int = 4) -> str:
    return "" if x is None else f"{float(x):.{nd}g}"


def _failures(out: Path) -> list[str]:
    """One comment line per failed task (from errors.csv)."""
    with open(out / "errors.csv", newline="", encoding="utf-8") as fh:
        return [f"failed: {e['source']} ({e['model']}): {e['error']}" for e in csv.DictReader(fh)]


def _facts(out: Path) -> dict:
    import json

    manifest = json.loads((out / "batch.json").read_text())
    return {(t["source"], t["model"]): t for t in manifest["tasks"]}


# ---- synthetic suite ----------------------------------------------------------------------------


def synthetic_suite(args) -> None:
    from bayesbrdf.batch.runner import read_summary
    from bayesbrdf.batch.tasks import make_tasks
    from bayesbrdf.io.synthetic import PRESETS

    options = _options(args.full)
    tasks = []
    for name, preset in PRESETS.items():
        tasks += make_tasks([f"synthetic:{name}"], [preset.spec], options)
    out = RUNS / ("synthetic-full" if args.full else "synthetic")
    _batch(tasks, out, args, "synthetic suite")
    facts = _facts(out)
    rows = []
    for r in read_summary(out / "summary.csv"):
        if r["truth"] is None:
            continue  # sigma0 has no true value
        inside = r["hdi_low"] <= r["truth"] <= r["hdi_high"]
        z = (r["mean"] - r["truth"]) / r["sd"] if r["sd"] else float("nan")
        t = facts[(r["source"], r["model"])]
        rows.append(
            {
                "preset": r["source"].split(":", 1)[1],
                "model": r["model"],
                "parameter": r["parameter"],
                "truth": r["truth"],
                "mean": r["mean"],
                "sd": r["sd"],
                "hdi_low": r["hdi_low"],
                "hdi_high": r["hdi_high"],
                "inside_hdi": inside,
                "z": z,
                "ess_bulk": r["ess_bulk"],
                "r_hat": r["r_hat"],
                "nested_r_hat": r["nested_r_hat"],
                "converged": r["converged"],
                "n_steps": t.get("n_steps"),
                "wall_s": round(t["wall_s"], 1),
            }
        )
    comment = _mode_line(args.full)
    _write(RESULTS / "synthetic_suite.csv", [comment, *_failures(out)], list(rows[0]), rows)
    md = [
        "# Synthetic suite: parameter recovery per preset",
        "",
        f"{comment}. Each preset fitted with its own model; 94 % HDI.",
        "",
        "| preset | parameter | truth | posterior mean | 94 % HDI | inside |",
        "| --- | --- | ---: | ---: | --- | :---: |",
    ]
    for r in rows:
        md.append(
            f"| {r['preset']} | {r['parameter']} | {_g(r['truth'])} | {_g(r['mean'])} | "
            f"[{_g(r['hdi_low'])}, {_g(r['hdi_high'])}] | {'yes' if r['inside_hdi'] else 'no'} |"
        )
    n_in = sum(r["inside_hdi"] for r in rows)
    by_preset = {}
    for r in rows:
        by_preset.setdefault(r["preset"], []).append(r)
    md += [
        "",
        f"Truth inside the 94 % HDI: {n_in} of {len(rows)} parameters "
        f"({100 * n_in / len(rows):.0f} %).",
        "",
        "| preset | model | inside | max abs z | converged | steps | wall (s) |",
        "| --- | --- | ---: | ---: | :---: | ---: | ---: |",
    ]
    for preset, rs in by_preset.items():
        md.append(
            f"| {preset} | {rs[0]['model']} | {sum(r['inside_hdi'] for r in rs)}/{len(rs)} | "
            f"{max(abs(r['z']) for r in rs):.1f} | {rs[0]['converged']} | {rs[0]['n_steps']} | "
            f"{rs[0]['wall_s']} |"
        )
    from bayesbrdf.core.atomic import atomic_path

    with atomic_path(RESULTS / "synthetic_suite.md") as tmp:
        tmp.write_text("\n".join(md) + "\n", encoding="utf-8")
    print("\n".join(md))


# ---- neural reconstructions of MERL -------------------------------------------------------------


def nbrdf_summary(args) -> None:
    from bayesbrdf.batch.runner import read_summary
    from bayesbrdf.batch.sources import expand_sources
    from bayesbrdf.batch.tasks import SourceOptions, make_tasks
    from bayesbrdf.io.nbrdf import nbrdf_weights_path
    from bayesbrdf.physics.model import ModelSpec

    klass = {f"nbrdf:{m}": c for c, ms in NBRDF_MATERIALS.items() for m in ms}
    weights = str(nbrdf_weights_path(None).resolve())
    sources = expand_sources(list(klass), nbrdf_weights=weights)
    tasks = make_tasks(
        sources,
        [ModelSpec.parse(NBRDF_MODEL)],
        _options(args.full),
        SourceOptions(nbrdf_weights=weights),
    )
    out = RUNS / ("nbrdf-full" if args.full else "nbrdf")
    _batch(tasks, out, args, "nbrdf materials")
    facts = _facts(out)
    rows = []
    for r in read_summary(out / "summary.csv"):
        t = facts[(r["source"], r["model"])]
        rows.append(
            {
                "material": r["source"].split(":", 1)[1],
                "class": klass[r["source"]],
                "model": r["model"],
                "parameter": r["parameter"],
                **{
                    k: r[k]
                    for k in (
                        "mean",
                        "sd",
                        "hdi_low",
                        "hdi_high",
                        "ess_bulk",
                        "r_hat",
                        "nested_r_hat",
                        "converged",
                    )
                },
                "n_steps": t.get("n_steps"),
                "wall_s": round(t["wall_s"], 1),
            }
        )
    comments = [_mode_line(args.full), f"model {NBRDF_MODEL}", *_failures(out)]
    _write(RESULTS / "merl_nbrdf_summary.csv", comments, list(rows[0]), rows)
    md = [
        "| material | class | α | b (µm) | c | converged | wall (s) |",
        "| --- | --- | --- | --- | --- | :---: | ---: |",
    ]
    by = {}
    for r in rows:
        by.setdefault(r["material"], {})[r["parameter"]] = r

    def cell(p: dict) -> str:
        return f"{_g(p['mean'], 3)} [{_g(p['hdi_low'], 3)}, {_g(p['hdi_high'], 3)}]"

    for material, ps in by.items():
        first = next(iter(ps.values()))
        md.append(
            f"| {material} | {first['class']} | {cell(ps['alpha'])} | {cell(ps['psd_b'])} | "
            f"{cell(ps['psd_c'])} | {first['converged']} | {first['wall_s']} |"
        )
    print("\n".join(md))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, help="local worker processes")
    parser.add_argument("--scheduler", help="tcp://HOST:PORT or local:N")
    parser.add_argument("--only", choices=("synthetic", "nbrdf"))
    parser.add_argument("--full", action="store_true", help="default sampler settings")
    args = parser.parse_args()
    os.environ.setdefault("BAYESBRDF_DATA", str(ROOT.parent / "shared" / "data"))
    RESULTS.mkdir(exist_ok=True)
    if args.only in (None, "synthetic"):
        synthetic_suite(args)
    if args.only in (None, "nbrdf"):
        nbrdf_summary(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
