"""Command-line helpers shared by the commands that read a source."""

import argparse
from typing import TYPE_CHECKING

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.io.sources import open_source

if TYPE_CHECKING:
    from bayesbrdf.physics.model import ModelSpec

__all__ = [
    "SOURCE_HELP",
    "add_model_arguments",
    "add_source_argument",
    "model_from_args",
    "open_source_from_args",
    "parse_wavelengths",
]

SOURCE_HELP = "a MERL .binary file, nbrdf:NAME (neural reconstruction) or synthetic:PRESET"


def add_source_argument(parser: argparse.ArgumentParser, nargs: str | int | None = None) -> None:
    """Add the positional ``SOURCE`` argument (``args.source``).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The sub-command's parser.
    nargs : str or int, optional
        argparse ``nargs`` (``"+"`` for commands taking several sources).
    """
    parser.add_argument("source", metavar="SOURCE", nargs=nargs, help=SOURCE_HELP)


def open_source_from_args(spec: str, args: argparse.Namespace) -> BRDFTable:
    """Open ``spec`` with the common options of ``args``.

    Maps ``--nbrdf-weights``, ``--synthetic-noise``, ``--synthetic-seed``,
    ``--allow-nonfinite`` and ``--convention`` onto :func:`bayesbrdf.io.sources.open_source`;
    an option absent from ``args`` takes its default.
    """
    return open_source(
        spec,
        nbrdf_weights=getattr(args, "nbrdf_weights", None),
        synthetic_noise=getattr(args, "synthetic_noise", None),
        synthetic_seed=getattr(args, "synthetic_seed", None),
        allow_nonfinite=bool(getattr(args, "allow_nonfinite", False)),
        convention=getattr(args, "convention", "centre") or "centre",
    )


def parse_wavelengths(text: str) -> list[float]:
    """``--wavelengths``: three values in µm (``0.645,0.526,0.444``) or a preset name."""
    from bayesbrdf.physics.spectral import EFFECTIVE_WAVELENGTHS

    if text in EFFECTIVE_WAVELENGTHS:
        return list(EFFECTIVE_WAVELENGTHS[text])
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3:
        raise BadInput(
            f"--wavelengths {text!r}: give three values in µm (e.g. 0.645,0.526,0.444) or one "
            f"of {', '.join(EFFECTIVE_WAVELENGTHS)}"
        )
    return values


def add_model_arguments(
    parser: argparse.ArgumentParser, *, default_model: str | None, repeatable: bool = False
) -> None:
    """Add ``--model`` and the model options of DESIGN §2.6 (Fresnel, masking, spectral, ...).

    With ``repeatable``, ``--model`` may be given several times and ``args.model`` is a list,
    or None when absent (argparse would append to a default list; the command applies
    ``default_model`` itself).
    """
    from bayesbrdf.physics.model import CHANNEL_AMPLITUDES, FRESNELS, MASKINGS, METALS

    g = parser.add_argument_group("model")
    g.add_argument(
        "--model",
        required=default_model is None,
        default=None if repeatable else default_model,
        action="append" if repeatable else "store",
        metavar="M",
        help="effects joined by +, e.g. lambert+ggx+diffraction"
        + (" (repeat for several models)" if repeatable else "")
        + (f" (default {default_model})" if default_model else ""),
    )
    g.add_argument("--fresnel", choices=FRESNELS, default="schlick", help="default schlick")
    g.add_argument("--masking", choices=MASKINGS, default="height-correlated")
    g.add_argument("--metal", choices=METALS, help="fix n, k of a conductor from the tables")
    g.add_argument("--free-ks", action="store_true", help="sample ks with a conductor Fresnel")
    g.add_argument("--channel-amplitudes", choices=CHANNEL_AMPLITUDES, default="shared")
    g.add_argument("--spectral", default="effective", metavar="MODE", help="effective | bands:N")
    g.add_argument(
        "--wavelengths",
        metavar="L",
        help="effective wavelengths in µm, 'R,G,B' or a preset name (default stiles-burch)",
    )
    g.add_argument(
        "--free-wavelengths",
        action="store_true",
        help="sample the ratios lambda_R/lambda_G and lambda_B/lambda_G",
    )


def model_from_args(args: argparse.Namespace) -> "ModelSpec":
    """The :class:`~bayesbrdf.physics.model.ModelSpec` :func:`add_model_arguments` describes."""
    from bayesbrdf.physics.model import ModelSpec

    options = {
        "fresnel": args.fresnel,
        "masking": args.masking,
        "metal": args.metal,
        "free_ks": args.free_ks,
        "channel_amplitudes": args.channel_amplitudes,
        "spectral": args.spectral,
        "free_wavelengths": args.free_wavelengths,
    }
    if args.wavelengths:
        options["wavelengths"] = tuple(parse_wavelengths(args.wavelengths))
    return ModelSpec.parse(args.model, **options)
