"""``bayesbrdf render SOURCE [--run RUN.nc] --out PNG``: lit spheres (the 2015 paper's fig. 2(b)).

The PNG holds one row of spheres per light and, left to right, the measured sphere (MERL bins
looked up as MERL's reader does; masked bins black), the model sphere (posterior mean of
``--run``, or the generating parameters of a ``synthetic:`` source without a run) and, with a
run, the posterior sd of the rendered radiance. Each panel is titled with what it holds, each
row with its light angles (θ, φ), and the figure's title gives the exposure
(:func:`bayesbrdf.plots.plot_spheres`). ``--bare`` writes the spheres' pixels alone instead:
each sphere ``--size`` pixels wide, the image (lights × size) by (panels × size) pixels, no
labels. See :mod:`bayesbrdf.evaluation.render`.
"""

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from bayesbrdf.cli.args import add_source_argument, open_source_from_args
from bayesbrdf.cli.output import emit
from bayesbrdf.core.errors import BadInput

if TYPE_CHECKING:
    import numpy as np

__all__ = ["HELP", "add_arguments", "parse_light", "render_text", "main"]

HELP = "render lit spheres: measured beside the posterior-mean model (and its sd)"


def parse_light(text: str) -> tuple[float, float]:
    """``θ,φ`` in degrees -> a pair (BadInput otherwise)."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise BadInput(
            f"--light-angles {text!r}: give θ,φ in degrees, e.g. 45,0 (several: 45,0 30,90)"
        ) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``SOURCE``, ``--run``, ``--out``, ``--light-angles``, ``--size``, ``--draws``."""
    from bayesbrdf.evaluation.render import DEFAULT_SIZE

    add_source_argument(parser)
    parser.add_argument(
        "--run",
        metavar="RUN.nc",
        help="a fitted run: its posterior mean (and sd); default: a synthetic source's truth",
    )
    parser.add_argument("--out", required=True, metavar="PNG", help="the image to write")
    parser.add_argument(
        "--light-angles",
        nargs="+",
        default=["45,0"],
        metavar="θ,φ",
        help="directional lights in degrees (θ from the view axis, φ from +x), one row of "
        "spheres each (default 45,0)",
    )
    parser.add_argument(
        "--size",
        type=int,
        default=DEFAULT_SIZE,
        metavar="N",
        help=f"sphere diameter in pixels (default {DEFAULT_SIZE})",
    )
    parser.add_argument(
        "--draws",
        type=int,
        default=32,
        metavar="N",
        help="posterior draws behind the sd image (default 32)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the draw selection")
    parser.add_argument(
        "--bare",
        action="store_true",
        help="write the spheres' pixels only (size pixels per sphere, no titles); default a "
        "labelled figure with the panel titles, light angles and exposure",
    )


def _check_out(path: str) -> Path:
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise BadInput(f"--out {path}: the image is a PNG; give a name ending in .png")
    if not p.parent.is_dir():
        raise BadInput(f"--out {path}: directory {p.parent} does not exist; create it first")
    if p.is_dir():
        raise BadInput(f"--out {path} is a directory; give a file name such as spheres.png")
    return p


def render_text(s: dict) -> str:
    """A readable summary of a rendering."""
    lights = ", ".join(f"({v['theta']:g}°, {v['phi']:g}°)" for v in s["lights"])
    lines = [
        f"{s['source']}: {s['size']}-pixel spheres, panels {' | '.join(s['panels'])}, "
        f"lights {lights}",
        f"model: {s['model']}" + (f" of {s['run']}" if s.get("run") else ""),
        f"exposure {s['exposure']:.4g} (measured 99th percentile -> 1), sRGB gamma"
        + (
            f"; sd image gain x{s['sd_gain']:.3g} over {s['n_draws']} draws" if s["sd_gain"] else ""
        ),
        f"{s['lit_pixels']} lit pixels, {s['masked_pixels']} on masked bins (black)",
    ]
    med = s.get("median_relative_difference")
    if med is not None:
        lines.append(f"median |model - measured| / measured over lit pixels: {med:.2%}")
    if s.get("run_source") and s["run_source"] != s["source"]:
        lines.append(f"note: the run was fitted to {s['run_source']}, not {s['source']}")
    lines.append(f"image ({s['shape'][0]} x {s['shape'][1]} pixels) written to {s['out']}")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """Check everything, render, write the PNG atomically, print the summary."""
    from bayesbrdf.core.atomic import atomic_path
    from bayesbrdf.evaluation.render import check_lights, render_spheres

    out = _check_out(args.out)
    lights = check_lights([parse_light(t) for t in args.light_angles])
    if not 8 <= args.size <= 2048:
        raise BadInput(f"--size {args.size}: must be from 8 to 2048 pixels")
    if args.draws < 2:
        raise BadInput(f"--draws {args.draws}: an sd needs at least 2 draws")

    from bayesbrdf.inference.results import read_run, run_info
    from bayesbrdf.prediction import posterior_model, truth_model

    draws: np.ndarray | None = None  # posterior draws behind the sd image (with --run)
    run_source, label = None, "truth"
    if args.run:
        run = read_run(args.run)
        spec, theta, draws = posterior_model(run, n_draws=args.draws, seed=args.seed)
        run_source, label = str(run_info(run).get("source", "")), "posterior mean"
    table = open_source_from_args(args.source, args)
    if not args.run:
        spec, theta = truth_model(table)
    rendering = render_spheres(
        table, spec, theta, draws=draws, lights=lights, size=args.size, model_label=label
    )

    if getattr(args, "bare", False):
        import matplotlib.image

        image = rendering.composite()
        with atomic_path(out) as tmp:
            matplotlib.image.imsave(tmp, image, format="png")
        shape = list(image.shape)
    else:
        from bayesbrdf.plots import plot_spheres, save_figure

        fig = plot_spheres(rendering)
        dpi = max(100, -(-args.size * 10 // 26))  # a panel (~2.6 in of sphere) keeps its pixels
        save_figure(fig, out, dpi=dpi)
        width, height = (round(v * dpi) for v in fig.get_size_inches())
        shape = [height, width, 4]  # RGBA
    summary = {
        "out": str(out),
        "source": args.source,
        "run": args.run,
        "run_source": run_source,
        **rendering.summary(),
        "shape": shape,
        "labelled": not getattr(args, "bare", False),
    }
    emit(args, summary, render_text(summary))
    return 0
