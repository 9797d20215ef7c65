"""``bayesbrdf fit``: posterior over roughness, Fresnel and PSD parameters (DESIGN §6, §8)."""

import argparse
import sys

from bayesbrdf.cli.args import (
    add_model_arguments,
    add_source_argument,
    model_from_args,
    open_source_from_args,
)
from bayesbrdf.cli.output import emit
from bayesbrdf.core.errors import BadInput

__all__ = ["HELP", "add_arguments", "add_fit_options", "fit_options_from_args", "run"]

HELP = "sample the posterior of a model for one source and save it as a NetCDF run"


def add_fit_options(parser: argparse.ArgumentParser) -> None:
    """Sampling options shared by ``fit``, ``wavelength`` and ``batch``."""
    from bayesbrdf.inference.moves import MOVE_SETS
    from bayesbrdf.posterior.log_posterior import LIKELIHOODS

    g = parser.add_argument_group("sampling")
    g.add_argument("--quick", action="store_true", help="a short but real run (tests, demos)")
    g.add_argument("--seed", type=int, default=0, help="seed of everything random (default 0)")
    g.add_argument("--walkers", type=int, help="walkers per ensemble (default max(32, 2P+2))")
    g.add_argument("--ensembles", type=int, help="independent ensembles (default 4)")
    g.add_argument("--max-steps", type=int, help="step cap per walker")
    g.add_argument("--chunk", type=int, help="steps between convergence checks")
    g.add_argument("--priors", metavar="FILE.toml", help="override the default priors")
    g.add_argument("--likelihood", choices=LIKELIHOODS, default="normal")
    g.add_argument("--nu", type=float, default=4.0, help="Student-t degrees of freedom")
    g.add_argument(
        "--det-prior-weight",
        type=float,
        default=1.0,
        metavar="BETA",
        help="weight of the derivative test's dominance prior (0 = off; default 1)",
    )
    g.add_argument(
        "--phi-mode",
        choices=("tabulated", "quadrature", "all-bins"),
        default="tabulated",
        help="phi_d mean of the specular lobe (default: exact, alpha-tabulated)",
    )
    g.add_argument("--phi-samples", type=int, default=4, metavar="K", help="K for quadrature")
    g.add_argument(
        "--moves",
        choices=MOVE_SETS,
        default="de-stretch",
        help="emcee moves: DE + stretch (default), or surrogate transitions after a pilot "
        "(exact; several times the effective samples per step)",
    )


def fit_options_from_args(args: argparse.Namespace):
    """The :class:`~bayesbrdf.fitting.FitOptions` of the parsed flags."""
    from dataclasses import replace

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
        progress=not getattr(args, "json", False) and sys.stderr.isatty(),
    )
    if args.quick:
        opts = with_quick(opts)
    for flag, field in (
        ("walkers", "walkers"),
        ("ensembles", "ensembles"),
        ("max_steps", "max_steps"),
        ("chunk", "chunk"),
    ):
        value = getattr(args, flag)
        if value is not None:
            if value < 1 or (field == "ensembles" and value < 2):
                raise BadInput(
                    f"--{flag.replace('_', '-')} {value}: must be at least "
                    f"{2 if field == 'ensembles' else 1}"
                )
            opts = replace(opts, **{field: value})
    if args.det_prior_weight < 0:
        raise BadInput(f"--det-prior-weight {args.det_prior_weight}: must be >= 0")
    return opts


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``fit SOURCE --model M --out RUN.nc`` and the sampling options."""
    add_source_argument(parser)
    add_model_arguments(parser, default_model=None)
    parser.add_argument("--out", required=True, metavar="RUN.nc", help="the run to write")
    add_fit_options(parser)
    parser.add_argument("--backend", metavar="CHAINS.h5", help="keep the chains in HDF5")
    parser.add_argument("--resume", action="store_true", help="continue the chains in --backend")


def run(args: argparse.Namespace) -> int:
    """Fit, write the run atomically, print the summary."""
    from dataclasses import replace

    from bayesbrdf.fitting import fit_table, resolve_out, run_summary
    from bayesbrdf.inference.results import write_run

    spec = model_from_args(args)
    options = fit_options_from_args(args)
    out = resolve_out(args.out)
    if args.resume and not args.backend:
        raise BadInput("--resume needs --backend CHAINS.h5 (the chains of the run to continue)")
    options = replace(options, backend=args.backend, resume=args.resume)
    table = open_source_from_args(args.source, args)
    result = fit_table(table, spec, options)
    write_run(out, result.run)
    summary = run_summary(result.run)
    summary["out"] = str(out)
    emit(args, summary, format_summary(summary))
    return 0


def format_summary(s: dict) -> str:
    """A readable text table of a run summary."""
    truth = s.get("truth") or {}
    lines = [
        f"source {s['source']}  model {s['model']['model']}  fresnel {s['model']['fresnel']}",
        f"converged {s['converged']}  steps {s['n_steps']} (burn {s['burn']}, thin {s['thin']})"
        f"  walkers {s['n_walkers']} in {s['n_ensembles']} ensembles  tau_max {s['tau_max']:.0f}"
        f"  wall {s['wall_s']:.1f} s (MAP {s['map_s']:.1f} s)",
        "",
        f"{'parameter':<16}{'mean':>11}{'sd':>11}{'hdi 3%':>11}{'hdi 97%':>11}"
        f"{'ess_bulk':>9}{'r_hat':>7}{'nested':>8}" + (f"{'truth':>11}" if truth else ""),
    ]
    for name, p in s["parameters"].items():
        nested = p.get("nested_r_hat")
        row = (
            f"{name:<16}{p['mean']:>11.4g}{p['sd']:>11.3g}{p['hdi_low']:>11.4g}"
            f"{p['hdi_high']:>11.4g}{p['ess_bulk']:>9.0f}{p['r_hat']:>7.3f}"
            f"{(nested if nested is not None else float('nan')):>8.3f}"
        )
        if truth:
            t = truth.get(name)
            row += f"{t:>11.4g}" if t is not None else f"{'':>11}"
        lines.append(row)
    loo = s["loo"]
    lines += [
        "",
        f"LOO elpd {loo['elpd']:.1f} (se {loo['se']:.1f}), p_loo {loo['p_loo']:.1f}, "
        f"max Pareto k {loo['pareto_k_max']:.2f}" + ("" if loo["reliable"] else "  UNRELIABLE"),
    ]
    mg = s.get("micro_geometry") or {}
    if mg.get("available"):
        parts = []
        for key in ("alpha", "rms_slope", "correlation_length", "psd_exponent", "sigma_rms"):
            if key in mg:
                v = mg[key]
                parts.append(
                    f"{key} {v['mean']:.4g} [{v['hdi_low']:.4g}, {v['hdi_high']:.4g}] {v['unit']}"
                )
        lines.append("micro-geometry: " + "; ".join(parts))
    if "out" in s:
        lines.append(f"run written to {s['out']}")
    return "\n".join(lines)
