"""``bayesbrdf dettest SOURCE…``: the derivative test of Holzschuch & Pacanowski 2015 (DESIGN §5).

One source prints one JSON object, several a JSON list (and ``--plot`` draws one sheet with a
row per source). Every source is read and tested before anything is written, so a bad source
or option leaves the disk unchanged.
"""

import argparse
from pathlib import Path

from bayesbrdf.cli.args import add_source_argument, open_source_from_args
from bayesbrdf.cli.output import emit
from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import CHANNELS
from bayesbrdf.dettest.derivatives import (
    AUTO_MIN_DELTA,
    AUTO_MIN_PRIOR,
    DEFAULT_MIN_DISCRIMINABILITY,
    DEFAULT_THRESHOLD,
    DetTest,
    check_settings,
    compute_dettest,
)
from bayesbrdf.dettest.priors import PRIORS

__all__ = ["HELP", "add_arguments", "dettest_text", "main"]

HELP = "derivative test: where diffraction shapes the BRDF (per-cell N, Δ and prior)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``SOURCE…`` and the options of the test, ``--plot`` and ``--map``."""
    add_source_argument(parser, nargs="+")
    parser.add_argument(
        "--threshold",
        type=float,
        default=DEFAULT_THRESHOLD,
        metavar="T",
        help=f"|N| below which a cell counts as diffraction (default {DEFAULT_THRESHOLD})",
    )
    parser.add_argument(
        "--prior",
        choices=PRIORS,
        default="ratio",
        help="per-cell prior: likelihood ratio against the specular lobe (default) or the "
        "paper's hard threshold rule",
    )
    parser.add_argument(
        "--min-discriminability",
        type=float,
        default=DEFAULT_MIN_DISCRIMINABILITY,
        metavar="D",
        help=f"Δ_min of discriminable_fraction (default {DEFAULT_MIN_DISCRIMINABILITY})",
    )
    parser.add_argument("--plot", metavar="PNG", help="write the maps (one row per source)")
    parser.add_argument("--map", metavar="OUT.npz", help="write the maps as .npz (one source only)")


def _check_output(path: str | None, option: str) -> None:
    if path is None:
        return
    p = Path(path)
    if not p.parent.is_dir():
        raise BadInput(f"{option} {path}: directory {p.parent} does not exist")
    if p.is_dir():
        raise BadInput(f"{option} {path} is a directory; give a file name")


def _refuse_empty_channels(spec: str, table) -> None:
    empty = [ch for c, ch in enumerate(CHANNELS) if not table.mask[..., c].any()]
    if empty:
        raise BadInput(f"{spec}: channel {', '.join(empty)} has no valid sample; cannot test it")


def _fmt(x: float | None) -> str:
    return "    -" if x is None else f"{x:.3f}"


def dettest_text(result: DetTest) -> str:
    """A readable summary of one result."""
    j = result.to_json()
    lines = [
        f"{j['source'] or 'source'}: derivative test (threshold {j['threshold']:g}, "
        f"prior {j['prior']}, Δ_min {j['min_discriminability']:g})",
        "  channel  diffraction  discriminable  mean prior  n_valid",
    ]
    for ch, v in j["channels"].items():
        lines.append(
            f"  {ch:7s}  {_fmt(v['diffraction_fraction']):>11s}  "
            f"{_fmt(v['discriminable_fraction']):>13s}  {_fmt(v['mean_prior']):>10s}  "
            f"{v['n_valid']:7d}"
        )
    lines.append(
        f"  mean     {_fmt(j['diffraction_fraction']):>11s}  "
        f"{_fmt(j['discriminable_fraction']):>13s}  {_fmt(j['mean_prior']):>10s}"
    )
    lines.append(
        f"  channel agreement {_fmt(j['channel_agreement'])}; "
        f"{j['n_diffraction_cells']} cells with π > {AUTO_MIN_PRIOR} and Δ > {AUTO_MIN_DELTA} "
        "-> auto "
        f"{'includes' if j['auto_includes_diffraction'] else 'leaves out'} diffraction"
    )
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """Run the test on every source, then write ``--map`` / ``--plot`` and print."""
    from bayesbrdf.reduction import reduce_table

    sources = list(args.source)
    if args.map and len(sources) > 1:
        raise BadInput(f"--map takes one source, got {len(sources)}; run dettest once per map")
    check_settings(
        threshold=args.threshold,
        prior=args.prior,
        min_discriminability=args.min_discriminability,
    )
    _check_output(args.map, "--map")
    _check_output(args.plot, "--plot")

    results = []
    for spec in sources:
        table = open_source_from_args(spec, args)
        _refuse_empty_channels(spec, table)
        results.append(
            compute_dettest(
                reduce_table(table),
                threshold=args.threshold,
                prior=args.prior,
                min_discriminability=args.min_discriminability,
                name=spec,
            )
        )

    if args.map:
        results[0].save_map(args.map)
    if args.plot:
        from bayesbrdf.plots import plot_dettest, save_figure

        save_figure(plot_dettest(results), args.plot, dpi=100)

    payloads = [r.to_json() for r in results]
    for p in payloads:
        if args.map:
            p["map"] = str(args.map)
        if args.plot:
            p["plot"] = str(args.plot)
    payload = payloads[0] if len(payloads) == 1 else payloads
    text = "\n\n".join(dettest_text(r) for r in results)
    # emit is annotated for one dict; it prints a list (several sources) as well.
    emit(args, payload, text)
    return 0
