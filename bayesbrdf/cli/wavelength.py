"""``bayesbrdf wavelength SOURCE``: is S(f)'s wavelength dependence consistent? (DESIGN §7).

Fits the base model (default ``lambert+ggx``) three times, with the diffraction effects
``diffraction`` (H_λ), ``diffraction-achromatic`` (H_0) and ``diffraction-free`` (H_free),
compares them by LOO and prints the verdict, the ELPDs and their paired differences, and
H_free's b ratios beside what H_λ and H_0 predict. ``--quick`` runs each fit with the ``fit
--quick`` settings but at most :data:`bayesbrdf.wavelength.QUICK_MAX_STEPS` steps.
"""

import argparse
from dataclasses import replace
from pathlib import Path

from bayesbrdf.cli.args import (
    add_model_arguments,
    add_source_argument,
    check_source_options,
    model_from_args,
    open_source_from_args,
)
from bayesbrdf.cli.fit import add_fit_options, fit_options_from_args
from bayesbrdf.cli.output import emit
from bayesbrdf.core.errors import BadInput

__all__ = ["HELP", "add_arguments", "format_wavelength", "main"]

HELP = "is the wavelength dependence of the diffraction lobe consistent across R, G, B?"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``wavelength SOURCE [--plot PNG]``, the model options and the sampling options."""
    add_source_argument(parser)
    add_model_arguments(parser, default_model="lambert+ggx")
    add_fit_options(parser)
    parser.add_argument(
        "--plot",
        metavar="PNG",
        help="write the 2015 paper's figure 2(a): diffraction-dominated cells against f and x",
    )


def _check_plot(path: str | None) -> None:
    if path is None:
        return
    p = Path(path)
    if not p.parent.is_dir():
        raise BadInput(f"--plot {path}: directory {p.parent} does not exist")
    if p.is_dir():
        raise BadInput(f"--plot {path} is a directory; give a file name such as fig.png")


def main(args: argparse.Namespace) -> int:
    """Fit the three hypotheses, decide, print (and plot)."""
    from bayesbrdf.cli.output import stage_printer
    from bayesbrdf.fitting import check_options, stage
    from bayesbrdf.wavelength import QUICK_MAX_STEPS, hypothesis_specs, wavelength_test

    base = model_from_args(args)
    specs = hypothesis_specs(base)  # refuse a bad base model before reading anything
    options = fit_options_from_args(args)
    if args.quick and args.max_steps is None:
        options = replace(
            options, max_steps=QUICK_MAX_STEPS, chunk=min(options.chunk, QUICK_MAX_STEPS)
        )
    for spec in specs.values():  # walkers and priors against each hypothesis's parameters
        check_options(options, spec)
    _check_plot(args.plot)
    check_source_options(args.source, args)
    say = stage_printer(args)
    with stage(say, "loading", args.source):
        table = open_source_from_args(args.source, args)
    with stage(
        say, "wavelength test", f"({len(specs)} fits: {', '.join(s.name for s in specs.values())})"
    ):
        result = wavelength_test(table, base, options, name=args.source, progress=say)
    summary = result.summary
    if args.plot:
        from bayesbrdf.plots import plot_wavelength, save_figure

        save_figure(plot_wavelength(result.figure), args.plot, dpi=100)
        summary["plot"] = str(args.plot)
    emit(args, summary, format_wavelength(summary))
    return 0


def _num(x: float | None, fmt: str = ".1f") -> str:
    return "-" if x is None else format(x, fmt)


def format_wavelength(s: dict) -> str:
    """A readable report of a wavelength-test summary."""
    lines = [
        f"source {s['source']}  base model {s['model']['model']}  "
        f"spectral {s['model']['spectral']}  channel amplitudes "
        f"{s['model']['channel_amplitudes']}  wall {s['wall_s']:.1f} s",
        f"verdict: {s['verdict']}",
        *(f"  [{r['code']}] {r['message']}" for r in s["reasons"]),
        "",
        f"{'hypothesis':<11}{'model':<41}{'elpd':>12}{'se':>9}{'max k':>8}  loo",
    ]
    for h, v in s["elpd"].items():
        loo = s["loo"][h]
        lines.append(
            f"{h:<11}{s['hypotheses'][h]:<41}{v['elpd']:>12.1f}{v['se']:>9.1f}"
            f"{loo['pareto_k_max']:>8.2f}  {'ok' if loo['reliable'] else 'UNRELIABLE'}"
        )
    lines.append("")
    for pair, v in s["delta"].items():
        ratio = v["delta"] / v["dse"] if v["dse"] > 0 else float("inf")
        lines.append(
            f"  {pair:<18} delta {v['delta']:>11.1f}  dse {v['dse']:>8.1f}  ({ratio:+.1f} dse)"
        )
    lines += ["", f"H_free ratios (94 % HDI)   {'H_lambda':>9}{'H_0':>8}"]
    for key, v in s["ratios"].items():
        lines.append(
            f"  {key:<8} {v['mean']:.3f} [{v['hdi_low']:.3f}, {v['hdi_high']:.3f}]"
            f"{v['H_lambda']:>9.3f}{v['H_0']:>8.3f}"
        )
    if s.get("wavelength_ratios"):
        lines.append("H_lambda's sampled wavelength ratios (94 % HDI)")
        for key, v in s["wavelength_ratios"].items():
            lines.append(
                f"  {key:<18} {v['mean']:.3f} [{v['hdi_low']:.3f}, {v['hdi_high']:.3f}]  "
                f"assumed {v['assumed']:.3f}, H_0 {v['H_0']:.0f}"
            )
    knee = s.get("knee")
    if knee:
        k = knee["knee_f"]["H_lambda"]
        lines.append(
            f"knee 1/b of H_lambda {k['mean']:.3g} [{k['hdi_low']:.3g}, {k['hdi_high']:.3g}] "
            f"1/µm: {'inside' if knee['in_range'] else 'NOT inside'} the observed f range"
        )
    lines.append(
        f"diffraction-dominated cells (π > 0.9, Δ > 0.3): {s['n_diffraction_cells']} "
        f"(need {s['min_diffraction_cells']})"
    )
    lines += [f"warning: {w}" for w in s["warnings"]]
    if "plot" in s:
        lines.append(f"figure written to {s['plot']}")
    return "\n".join(lines)
