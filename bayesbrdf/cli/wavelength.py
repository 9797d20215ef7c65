"""``bayesbrdf wavelength SOURCE``: is S(f)'s wavelength dependence consistent? (DESIGN §7).

Fits the base model (default ``lambert+ggx``) three times, with the diffraction effects
``diffraction`` (H_λ), ``diffraction-achromatic`` (H_0) and ``diffraction-free`` (H_free),
compares them by cross-validation (``--cv auto|psis|kfold``: PSIS-LOO, or blocked K-fold with
``--folds K`` refits per hypothesis; auto, the default, uses K-fold where PSIS is unreliable;
``--quick`` without ``--folds`` defaults to psis) and prints the
verdict with its reasons, the ELPDs and their paired differences (over all cells and over the
diffraction-shaped cells), the standardized residuals by region, and H_free's b ratios beside
what H_λ and H_0 predict. ``--specular`` sets the specular lobe of the base model. ``--quick``
runs each fit with the ``fit --quick`` settings but at most
:data:`bayesbrdf.wavelength.QUICK_MAX_STEPS` steps. ``--plot PNG`` writes figure 2(a) there and
the best hypothesis's residual map to ``PNG``'s name with ``_residuals`` before the suffix.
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

__all__ = ["HELP", "add_arguments", "format_wavelength", "main", "residual_plot_path"]

HELP = "is the wavelength dependence of the diffraction lobe consistent across R, G, B?"
# bayesbrdf.wavelength.CV_METHODS, bayesbrdf.cv.DEFAULT_K and BLOCK_SHAPE, repeated here so
# that building the parser imports neither (tests/cli/test_wavelength.py checks they agree).
CV_METHODS = ("auto", "psis", "kfold")
DEFAULT_K = 10
BLOCK_SHAPE = (15, 15)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``wavelength SOURCE [--plot PNG] [--cv M] [--folds K] [--specular S]``, model, sampling."""
    from bayesbrdf.physics.model import SPECULAR_EFFECTS

    add_source_argument(parser)
    add_model_arguments(parser, default_model="lambert+ggx")
    add_fit_options(parser)
    parser.add_argument(
        "--plot",
        metavar="PNG",
        help="write the 2015 paper's figure 2(a): diffraction-dominated cells against f and x; "
        "and the best hypothesis's residual map to PNG's name + _residuals",
    )
    g = parser.add_argument_group("wavelength test")
    g.add_argument(
        "--cv",
        choices=CV_METHODS,
        default=None,
        help="cross-validation: psis (PSIS-LOO), kfold (blocked K-fold refits) or auto (PSIS "
        "where every Pareto k <= 0.7, K-fold otherwise unless an unconverged fit or too few "
        "diffraction cells gate the verdict anyway) (default auto; psis with --quick and no "
        "--folds)",
    )
    g.add_argument(
        "--folds",
        type=int,
        default=None,
        metavar="K",
        help=f"folds of K-fold: blocks of {BLOCK_SHAPE[0]}x{BLOCK_SHAPE[1]} (theta_h, theta_d) "
        f"cells dealt into K (default {DEFAULT_K})",
    )
    g.add_argument(
        "--specular",
        choices=tuple(SPECULAR_EFFECTS),
        default=None,
        help="the specular lobe of the three hypotheses' base model (default: the --model's, "
        "ggx in lambert+ggx)",
    )


def residual_plot_path(path: str) -> Path:
    """Where ``--plot PNG`` writes the residual map: ``PNG``'s stem + ``_residuals``."""
    p = Path(path)
    return p.with_name(f"{p.stem}_residuals{p.suffix}")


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
    from bayesbrdf.wavelength import (
        QUICK_MAX_STEPS,
        check_wavelength_options,
        cv_settings,
        hypothesis_specs,
        wavelength_test,
        with_specular,
    )

    base = with_specular(model_from_args(args), args.specular)
    specs = hypothesis_specs(base)  # refuse a bad base model before reading anything
    options = fit_options_from_args(args)
    cv, k = cv_settings(args.cv, args.folds, quick=args.quick)
    check_wavelength_options(options, cv=cv, k=k)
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
        result = wavelength_test(table, base, options, name=args.source, progress=say, cv=cv, k=k)
    summary = result.summary
    if args.plot:
        from bayesbrdf.plots import plot_residual_map, plot_wavelength, save_figure

        save_figure(plot_wavelength(result.figure), args.plot, dpi=100)
        summary["plot"] = str(args.plot)
        if result.residual is not None:
            second = residual_plot_path(args.plot)
            save_figure(plot_residual_map(result.residual), second, dpi=100)
            summary["plot_residuals"] = str(second)
    emit(args, summary, format_wavelength(summary))
    return 0


def _num(x: float | None, fmt: str = ".1f") -> str:
    return "-" if x is None else format(x, fmt)


def format_wavelength(s: dict) -> str:
    """A readable report of a wavelength-test summary (formats 1 to 3)."""
    cv = s.get("cv") or {"method": "psis"}
    kfold = s.get("kfold") or {}
    lines = [
        f"source {s['source']}  base model {s['model']['model']}  "
        f"spectral {s['model']['spectral']}  channel amplitudes "
        f"{s['model']['channel_amplitudes']}  wall {s['wall_s']:.1f} s",
        f"verdict: {s['verdict']}",
        *(f"  [{r['code']}] {r['message']}" for r in s["reasons"]),
        "",
    ]
    if cv["method"] == "kfold":
        lines.append(
            f"cross-validation: blocked K-fold, K = {cv['k']} over {cv['n_blocks']} blocks of "
            f"{cv['block_shape'][0]}x{cv['block_shape'][1]} cells (requested {cv['requested']})"
        )
    elif "requested" in cv:
        lines.append(f"cross-validation: PSIS-LOO (requested {cv['requested']})")
    lines.append(f"{'hypothesis':<11}{'model':<41}{'elpd':>12}{'se':>9}{'max k':>8}  cv")
    reliable = s.get("cv_reliable") or s["loo_reliable"]
    for h, v in s["elpd"].items():
        loo = s["loo"][h]
        lines.append(
            f"{h:<11}{s['hypotheses'][h]:<41}{v['elpd']:>12.1f}{v['se']:>9.1f}"
            f"{loo['pareto_k_max']:>8.2f}  {'ok' if reliable[h] else 'UNRELIABLE'}"
            + (f"  ({len(kfold[h]['fold_wall_s'])} folds)" if h in kfold else "")
        )
    lines.append("")
    for title, deltas in (
        ("all cells", s["delta"]),
        (
            f"diffraction-shaped cells ({s.get('n_obs_diffraction', 0)} obs)",
            s.get("delta_diffraction"),
        ),
    ):
        if not deltas:
            continue
        lines.append(f"ELPD differences over {title}; dse from block sums")
        for pair, v in deltas.items():
            ratio = v["delta"] / v["dse"] if v["dse"] > 0 else float("inf")
            lines.append(
                f"  {pair:<18} delta {v['delta']:>11.1f}  dse {v['dse']:>8.1f}  ({ratio:+.1f} dse)"
            )
    res = s.get("residuals")
    if res:
        best = s["residual_best"]
        lines += ["", f"standardized residuals of {best} by region: mean / rms (n obs)"]
        for region, row in res[best].items():
            cells = "  ".join(
                f"{ch} {_num(row[ch]['mean'], '+.2f')}/{_num(row[ch]['rms'], '.2f')}"
                for ch in ("R", "G", "B")
            )
            lines.append(f"  {region:<12} {cells}  ({row['all']['n']})")
        lines.append(
            f"  rms on diffraction-shaped cells {_num(s['rms_z_diffraction'], '.2f')} "
            f"(model-inadequate above {s['max_rms_z_diffraction']:g})"
        )
    misfit = s.get("misfit")
    if misfit:
        lines += ["", "on the diffraction-shaped cells, in log rho: smooth misfit (noise)  sigma0"]
        for h in s["elpd"]:
            sigma0 = (s.get("sigma0") or {}).get(h)
            lines.append(
                f"  {h:<10} {_num(misfit['smooth'][h], '.3f')} ({_num(misfit['noise'][h], '.3f')})"
                f"  {_num(sigma0 and sigma0['mean'], '.3g')}"
            )
        lines.append(
            "  lobes apart by "
            + ", ".join(f"{k} {_num(v, '.3f')}" for k, v in misfit["contrast"].items())
            + f" (misfit-exceeds-contrast above {s['max_misfit_to_contrast']:g}x)"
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
    rule = s.get("diffraction_cell_rule")
    where = f" (π > {rule['min_prior']:g}, Δ > {rule['min_delta']:g})" if rule else ""
    lines.append(
        f"diffraction-dominated cells{where}: {s['n_diffraction_cells']} "
        f"(need {s['min_diffraction_cells']})"
    )
    lines += [f"warning: {w}" for w in s["warnings"]]
    if "plot" in s:
        lines.append(f"figure written to {s['plot']}")
    if "plot_residuals" in s:
        lines.append(f"residual map written to {s['plot_residuals']}")
    return "\n".join(lines)
