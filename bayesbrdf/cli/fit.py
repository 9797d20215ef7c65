"""``bayesbrdf fit``: posterior over roughness, Fresnel and PSD parameters (DESIGN §6, §8)."""

import argparse
import sys
from pathlib import Path

from bayesbrdf.cli.args import (
    add_model_arguments,
    add_source_argument,
    check_source_options,
    model_from_args,
    open_source_from_args,
)
from bayesbrdf.cli.output import emit
from bayesbrdf.core.errors import BadInput

__all__ = [
    "HELP",
    "add_arguments",
    "add_fit_options",
    "check_out",
    "fit_options_from_args",
    "format_summary",
    "main",
]

HELP = "sample the posterior of a model for one source and save it as a NetCDF run"


def _quick_note(field: str) -> str:
    from bayesbrdf.fitting import QUICK

    return f"; --quick {QUICK[field]}" if field in QUICK else ""


def add_fit_options(parser: argparse.ArgumentParser) -> None:
    """Sampling options shared by ``fit``, ``wavelength`` and ``batch``.

    Defaults shown in ``--help`` are :class:`~bayesbrdf.fitting.FitOptions`'s, and ``--quick``
    lists what :data:`~bayesbrdf.fitting.QUICK` sets.
    """
    from bayesbrdf.evaluation.plan import PHI_MODES
    from bayesbrdf.fitting import AUTO_SURROGATE_STEPS, FitOptions, quick_description
    from bayesbrdf.inference.moves import DEFAULT_PILOT, MOVE_SETS
    from bayesbrdf.posterior.log_posterior import LIKELIHOODS

    d = FitOptions()
    g = parser.add_argument_group("sampling")
    g.add_argument(
        "--quick",
        action="store_true",
        help=f"a short but real run (tests, demos): {quick_description()}; explicit options "
        "win; convergence is still reported honestly",
    )
    g.add_argument(
        "--seed", type=int, default=d.seed, help="seed of everything random (default %(default)s)"
    )
    g.add_argument(
        "--walkers",
        type=int,
        metavar="N",
        help="walkers per ensemble, at least 2P for P sampled parameters (default max(32, 2P+2); "
        "--quick 2P+2)",
    )
    g.add_argument(
        "--ensembles",
        type=int,
        metavar="N",
        help=f"independent ensembles, at least 2 (default {d.ensembles}{_quick_note('ensembles')})",
    )
    g.add_argument(
        "--max-steps",
        type=int,
        metavar="N",
        help=f"step cap per walker (default {d.max_steps}{_quick_note('max_steps')})",
    )
    g.add_argument(
        "--chunk",
        type=int,
        metavar="N",
        help=f"steps between convergence checks (default {d.chunk}{_quick_note('chunk')})",
    )
    g.add_argument(
        "--priors",
        metavar="FILE.toml",
        help="[priors.NAME] tables overriding the default priors (checked before loading)",
    )
    g.add_argument(
        "--likelihood",
        choices=LIKELIHOODS,
        default=d.likelihood,
        help="noise model of log(rho + eps) (default %(default)s)",
    )
    g.add_argument(
        "--nu",
        type=float,
        default=d.nu,
        help="Student-t degrees of freedom, with --likelihood student-t (default %(default)g)",
    )
    g.add_argument(
        "--det-prior-weight",
        type=float,
        default=d.det_prior_weight,
        metavar="BETA",
        help="weight of the derivative test's dominance prior (0 = off; default %(default)g)",
    )
    g.add_argument(
        "--phi-mode",
        choices=PHI_MODES,
        default=d.phi_mode,
        help="phi_d mean of the specular lobe: exact alpha-tabulated, K-point quadrature or "
        "every bin (default %(default)s)",
    )
    g.add_argument(
        "--phi-samples",
        type=int,
        default=d.phi_samples,
        metavar="K",
        help="K for --phi-mode quadrature (default %(default)s)",
    )
    g.add_argument(
        "--moves",
        choices=("auto", *MOVE_SETS),
        default=d.moves,
        help="emcee moves: DE + stretch, or surrogate transitions after a pilot (exact; several "
        f"times the effective samples per step; needs --max-steps above its {DEFAULT_PILOT}-step "
        f"pilot); auto: surrogate when --max-steps is above {AUTO_SURROGATE_STEPS}, DE + stretch "
        "otherwise (default %(default)s)",
    )


def fit_options_from_args(args: argparse.Namespace):
    """The :class:`~bayesbrdf.fitting.FitOptions` of the parsed flags (not yet checked).

    Check them with :func:`bayesbrdf.fitting.check_options` before reading any data; its
    messages name options as keywords, which the command line shows as flags.
    """
    from dataclasses import replace

    from bayesbrdf.cli.output import show_bar
    from bayesbrdf.fitting import FitOptions, with_quick

    opts = FitOptions(
        seed=args.seed,
        likelihood=args.likelihood,
        nu=args.nu,
        det_prior_weight=args.det_prior_weight,
        priors=args.priors,
        phi_mode=args.phi_mode,
        phi_samples=args.phi_samples,
        moves=args.moves,
        progress=show_bar(args),
    )
    if args.quick:
        opts = with_quick(opts)
    for field in ("walkers", "ensembles", "max_steps", "chunk"):
        value = getattr(args, field)
        if value is not None:
            opts = replace(opts, **{field: value})
    if args.walkers is not None and args.walkers < 1:
        raise BadInput(f"--walkers {args.walkers}: must be at least 1")
    return opts


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``fit SOURCE --model M --out RUN.nc`` and the sampling options."""
    add_source_argument(parser)
    add_model_arguments(parser, default_model=None)
    parser.add_argument("--out", required=True, metavar="RUN.nc", help="the run to write")
    add_fit_options(parser)
    parser.add_argument(
        "--backend", metavar="CHAINS.h5", help="keep the chains in HDF5 (makes the run resumable)"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the chains in --backend (same settings, a larger --max-steps)",
    )


def check_out(path: str, *, backend: str | None = None, option: str = "--out"):
    """``--out``: the directory exists and is writable, the name is not a folder or the backend.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    BadInput
        One line naming ``option``, the path and how to fix it.
    """
    import os
    from pathlib import Path

    out = Path(path)
    parent = out.parent
    if not parent.is_dir():
        raise BadInput(f"{option} {path}: directory {parent} does not exist; create it first")
    if out.is_dir():
        raise BadInput(f"{option} {path} is a directory; give a file name such as run.nc")
    if not os.access(parent, os.W_OK):
        raise BadInput(f"{option} {path}: directory {parent} is not writable; choose another")
    if backend is not None and Path(backend).resolve() == out.resolve():
        raise BadInput(f"{option} {path} is also --backend; give the chains another file name")
    return out


def main(args: argparse.Namespace) -> int:
    """Check everything, load, fit, write the run atomically, print the summary."""
    from dataclasses import replace

    from bayesbrdf.cli.output import stage_printer
    from bayesbrdf.fitting import check_options, fit_table, run_summary, stage
    from bayesbrdf.inference.results import write_run

    spec = model_from_args(args)
    options = replace(fit_options_from_args(args), backend=args.backend, resume=bool(args.resume))
    check_options(options, spec)
    check_source_options(args.source, args)
    out = check_out(args.out, backend=args.backend)
    say = stage_printer(args)
    with stage(say, "loading", args.source):
        table = open_source_from_args(args.source, args)
    try:
        result = fit_table(table, spec, options, progress=say)
    except KeyboardInterrupt:
        if args.backend and Path(args.backend).is_file():
            print(
                f"bayesbrdf: interrupted: the chains up to the last complete chunk are in "
                f"{args.backend}; continue them with the same command and --resume",
                file=sys.stderr,
            )
        raise
    with stage(say, "writing", str(out)):
        write_run(out, result.run)
    with stage(say, "LOO and summary"):
        summary = run_summary(result.run)
    summary["out"] = str(out)
    emit(args, summary, format_summary(summary))
    return 0


def _digits(values, width: float) -> int:
    """Significant digits that show ``width`` (an HDI's) with two digits at ``values``' scale."""
    import math

    finite = [abs(v) for v in values if v is not None and math.isfinite(v) and v != 0]
    if not finite or not (width is not None and math.isfinite(width) and width > 0):
        return 4
    top = math.floor(math.log10(max(finite)))
    return int(min(12, max(3, top - math.floor(math.log10(width)) + 2)))


def _g(value, digits: int, keep_zeros: bool = False) -> str:
    """``digits`` significant digits; with ``keep_zeros``, trailing zeros too (0.0100020)."""
    import math

    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:{'#' if keep_zeros else ''}.{digits}g}"


def _table(header: list[str], rows: list[list[str]], left: int = 1) -> list[str]:
    """Columns sized to their widest cell; the first ``left`` columns left-aligned."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    out = []
    for r in [header, *rows]:
        cells = [
            c.ljust(w) if i < left else c.rjust(w)
            for i, (c, w) in enumerate(zip(r, widths, strict=True))
        ]
        out.append("  ".join(cells).rstrip())
    return out


def _hints(s: dict) -> list[str]:
    """One-line next steps after a run that did not converge or whose LOO is unreliable."""
    lines = []
    if not s["converged"]:
        steps = s.get("max_steps") or s["n_steps"]
        if s.get("backend"):
            lines.append(
                f"not converged: resume with --backend {s['backend']} --resume and a larger "
                f"--max-steps (this run stopped at {s['n_steps']} of {steps} steps)"
            )
        else:
            lines.append(
                f"not converged: raise --max-steps (this run: {steps}), with --backend "
                "CHAINS.h5 to be able to --resume later; do not read the table as a posterior"
            )
    loo = s["loo"]
    if not loo["reliable"]:
        lines.append(
            f"LOO unreliable: {loo['n_high_k']} observation(s) have Pareto k > "
            f"{loo['k_threshold']:.2f}; do not trust LOO comparisons of this run (use K-fold "
            "cross-validation, or a model that fits those cells)"
        )
    return lines


def format_summary(s: dict) -> str:
    """A readable text table of a run summary.

    Each row's numbers get enough significant digits to tell its 94 % HDI bounds apart (two
    digits of the interval's width); dimensionless quantities have no unit.
    """
    truth = s.get("truth") or {}
    lines = [
        f"source {s['source']}  model {s['model']['model']}  fresnel {s['model']['fresnel']}",
        f"converged {s['converged']}  steps {s['n_steps']} (burn {s['burn']}, thin {s['thin']})"
        f"  walkers {s['n_walkers']} in {s['n_ensembles']} ensembles  tau_max {s['tau_max']:.0f}"
        f"  wall {s['wall_s']:.1f} s (MAP {s['map_s']:.1f} s)",
        "",
    ]
    header = ["parameter", "mean", "sd", "hdi 3%", "hdi 97%", "ess_bulk", "r_hat", "nested"]
    if truth:
        header.append("truth")
    rows = []
    for name, p in s["parameters"].items():
        nested = p.get("nested_r_hat")
        t = truth.get(name)
        n = _digits([p["mean"], p["hdi_low"], p["hdi_high"]], p["hdi_high"] - p["hdi_low"])
        row = [
            name,
            _g(p["mean"], n, True),
            _g(p["sd"], 3),
            _g(p["hdi_low"], n, True),
            _g(p["hdi_high"], n, True),
            f"{p['ess_bulk']:.0f}",
            f"{p['r_hat']:.3f}",
            "-" if nested is None else f"{nested:.3f}",
        ]
        if truth:
            row.append("" if t is None else _g(t, n))
        rows.append(row)
    lines += _table(header, rows)
    loo = s["loo"]
    lines += [
        "",
        f"LOO elpd {loo['elpd']:.1f} (se {loo['se']:.1f}), p_loo {loo['p_loo']:.1f}, "
        f"max Pareto k {loo['pareto_k_max']:.2f}" + ("" if loo["reliable"] else "  UNRELIABLE"),
    ]
    mg = s.get("micro_geometry") or {}
    if mg.get("available"):
        parts = []
        keys = ("alpha", "half_width", "rms_slope", "correlation_length", "psd_exponent")
        for key in (*keys, "sigma_rms"):
            if key in mg:
                v = mg[key]
                n = _digits([v["mean"], v["hdi_low"], v["hdi_high"]], v["hdi_high"] - v["hdi_low"])
                unit = "" if v["unit"] in ("", "1") else f" {v['unit']}"
                parts.append(
                    f"{key} {_g(v['mean'], n)} [{_g(v['hdi_low'], n)}, {_g(v['hdi_high'], n)}]"
                    + unit
                )
        lines.append("micro-geometry (94 % HDI): " + "; ".join(parts))
    hints = _hints(s)
    if hints:
        lines += ["", *hints]
    if "out" in s:
        lines.append(f"run written to {s['out']}")
    return "\n".join(lines)
