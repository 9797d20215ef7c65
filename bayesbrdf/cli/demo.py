"""``bayesbrdf demo``: the whole pipeline on a synthetic material, into a folder it names.

synthetic preset -> MERL file + truth -> derivative test (figure 1) -> posterior (quick by
default, about a minute) -> summary (JSON and text) and plots.
"""

import argparse
import json
import time
from pathlib import Path

from bayesbrdf.cli.output import emit, to_jsonable
from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput

__all__ = ["HELP", "add_arguments", "main"]

HELP = "run the whole pipeline on a synthetic material and write everything into a folder"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``demo [--out DIR] [--preset NAME] [--full] [--seed N]``."""
    from bayesbrdf.fitting import quick_description

    parser.add_argument(
        "--out", default="demo-out", metavar="DIR", help="output folder (default ./%(default)s)"
    )
    parser.add_argument(
        "--preset",
        default="metal-diffraction",
        help="a synthetic preset, as for synthetic:PRESET (default %(default)s)",
    )
    parser.add_argument(
        "--full",
        action="store_true",
        help=f"sample to convergence instead of a quick run ({quick_description()})",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the sampler (default %(default)s)"
    )


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def main(args: argparse.Namespace) -> int:
    """Synthesise, test, fit, summarise and plot."""
    from bayesbrdf.cli.fit import format_summary
    from bayesbrdf.fitting import FitOptions, fit_table, run_summary, with_quick
    from bayesbrdf.inference.results import write_run
    from bayesbrdf.io.merl import write_merl
    from bayesbrdf.io.synthetic import PRESETS, synthetic_table
    from bayesbrdf.physics.model import ModelSpec
    from bayesbrdf.plots import plot_dettest, save_figure

    if args.preset not in PRESETS:
        raise BadInput(f"unknown preset {args.preset!r}; valid: {', '.join(PRESETS)}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out} exists and is not a directory")
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    log: list[str] | None = [] if args.json else None

    def say(msg: str) -> None:
        if log is None:
            print(msg, flush=True)

    table = synthetic_table(args.preset)
    truth = table.provenance["truth"]
    write_merl(out / "material.binary", table)
    _write_text(out / "material.truth.json", json.dumps(to_jsonable(truth), indent=2) + "\n")
    say(f"[1/4] synthetic:{args.preset} written to {out / 'material.binary'} (+ truth)")

    from bayesbrdf.cli.output import show_bar, stage_printer

    options = FitOptions(seed=args.seed, progress=show_bar(args))
    if not args.full:
        options = with_quick(options)
    spec = ModelSpec.from_dict(truth)
    say(f"[2/4] fitting {spec.name} ({'full' if args.full else 'quick'} run) ...")
    result = fit_table(table, spec, options, progress=stage_printer(args))
    fig = plot_dettest([result.dettest], names=[f"synthetic:{args.preset}"])
    save_figure(fig, out / "dettest.png", dpi=100)
    _write_text(
        out / "dettest.json", json.dumps(to_jsonable(result.dettest.to_json()), indent=2) + "\n"
    )
    say(f"[3/4] derivative test: {out / 'dettest.png'}")
    write_run(out / "run.nc", result.run)
    summary = run_summary(result.run)
    text = format_summary(summary)
    _write_text(out / "summary.json", json.dumps(to_jsonable(summary), indent=2) + "\n")
    _write_text(out / "summary.txt", text + "\n")
    figures = _posterior_figures(result, out)
    say(
        f"[4/4] posterior: {out / 'run.nc'}, {out / 'summary.txt'}"
        + "".join(f", {f}" for f in figures)
    )
    payload = {
        "out": str(out),
        "files": sorted(p.name for p in out.iterdir() if not p.name.startswith(".")),
        "converged": summary["converged"],
        "wall_s": time.perf_counter() - t0,
    }
    emit(args, payload, "\n" + text + f"\n\neverything is in {out}/")
    return 0


def _posterior_figures(result, out: Path) -> list[str]:
    """Trace, corner (with the truth) and posterior predictive check of the run."""
    from bayesbrdf.plots import plot_pair, plot_ppc, plot_trace, save_figure
    from bayesbrdf.prediction import reduced_predictive

    paths = [out / "trace.png", out / "corner.png", out / "ppc.png"]
    save_figure(plot_trace(result.run), paths[0], dpi=100, close=True)
    save_figure(plot_pair(result.run), paths[1], dpi=80, close=True)
    save_figure(plot_ppc(reduced_predictive(result.run, result.reduced)), paths[2], dpi=100)
    return [str(p) for p in paths]
