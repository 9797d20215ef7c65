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
    "check_source_options",
    "effects_help",
    "add_source_argument",
    "model_from_args",
    "open_source_from_args",
    "parse_wavelengths",
    "spec_default",
    "wavelengths_help",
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


def check_source_options(spec: str, args: argparse.Namespace) -> None:
    """Refuse bad source options before anything is read.

    The weights of an ``nbrdf:`` source (found, a file); a negative or non-finite
    ``--synthetic-noise``.

    Raises
    ------
    BadInput
        One line naming the option.
    """
    import math

    from bayesbrdf.io.nbrdf import nbrdf_weights_path
    from bayesbrdf.io.sources import NBRDF_PREFIX

    noise = getattr(args, "synthetic_noise", None)
    if noise is not None and not (math.isfinite(noise) and noise >= 0):
        raise BadInput(f"--synthetic-noise {noise}: must be a finite number >= 0")
    if spec.startswith(NBRDF_PREFIX):
        nbrdf_weights_path(getattr(args, "nbrdf_weights", None))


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


def spec_default(name: str):
    """The default of a :class:`~bayesbrdf.physics.model.ModelSpec` field (for ``--help``)."""
    from dataclasses import fields

    from bayesbrdf.physics.model import ModelSpec

    return next(f.default for f in fields(ModelSpec) if f.name == name)


def effects_help() -> str:
    """The valid effects of ``--model``, from the model parser's registry."""
    from bayesbrdf.physics.model import DIFFRACTION_EFFECTS, EFFECTS, SPECULAR_EFFECTS

    other = [e for e in EFFECTS if e not in (*SPECULAR_EFFECTS, *DIFFRACTION_EFFECTS, "auto")]
    return (
        f"effects joined by +, e.g. lambert+ggx+diffraction; effects: {', '.join(other)}; "
        f"specular (at most one): {', '.join(SPECULAR_EFFECTS)}; diffraction (at most one): "
        f"{', '.join(DIFFRACTION_EFFECTS)}, or auto (diffraction where the derivative test "
        "finds it)"
    )


def wavelengths_help() -> str:
    """``--wavelengths``'s help: the presets and the default."""
    from bayesbrdf.physics.spectral import EFFECTIVE_WAVELENGTHS

    default = tuple(spec_default("wavelengths"))
    name = next((k for k, v in EFFECTIVE_WAVELENGTHS.items() if tuple(v) == default), None)
    shown = ",".join(f"{w:g}" for w in default)
    return (
        "effective wavelengths of R, G, B in µm ('R,G,B') or a preset: "
        f"{', '.join(EFFECTIVE_WAVELENGTHS)} (default {name + ' = ' if name else ''}{shown})"
    )


def add_model_arguments(
    parser: argparse.ArgumentParser, *, default_model: str | None, repeatable: bool = False
) -> None:
    """Add ``--model`` and the model options of DESIGN §2.6 (Fresnel, masking, spectral, ...).

    With ``repeatable``, ``--model`` may be given several times and ``args.model`` is a list,
    or None when absent (argparse would append to a default list; the command applies
    ``default_model`` itself). Defaults are :class:`~bayesbrdf.physics.model.ModelSpec`'s.
    """
    from bayesbrdf.physics.model import (
        BAND_COUNTS,
        CHANNEL_AMPLITUDES,
        FRESNELS,
        MASKINGS,
        METALS,
        QUADRATURE_COUNTS,
    )

    g = parser.add_argument_group("model")
    g.add_argument(
        "--model",
        required=default_model is None,
        default=None if repeatable else default_model,
        action="append" if repeatable else "store",
        metavar="M",
        help=effects_help()
        + (" (repeat for several models)" if repeatable else "")
        + (f" (default {default_model})" if default_model else ""),
    )
    g.add_argument(
        "--fresnel",
        choices=FRESNELS,
        default=spec_default("fresnel"),
        help="Fresnel form of the specular lobe (default %(default)s)",
    )
    g.add_argument(
        "--masking",
        choices=MASKINGS,
        default=spec_default("masking"),
        help="Smith masking-shadowing form (default %(default)s)",
    )
    g.add_argument(
        "--ndf-knots",
        type=int,
        default=spec_default("ndf_knots"),
        metavar="K",
        help="tabulated NDF: spline coefficients of log D, >= 4 (default %(default)s)",
    )
    g.add_argument(
        "--ndf-prior-scale",
        type=float,
        default=spec_default("ndf_prior_scale"),
        metavar="S",
        help="tabulated NDF: half-normal scale of the smoothness sd ndf_tau, > 0 "
        "(default %(default)s)",
    )
    g.add_argument(
        "--metal",
        choices=METALS,
        help="fix n, k of a conductor from the tables (--fresnel conductor)",
    )
    g.add_argument(
        "--free-ks", action="store_true", help="sample ks with a conductor Fresnel (fixed to 1)"
    )
    g.add_argument(
        "--channel-amplitudes",
        choices=CHANNEL_AMPLITUDES,
        default=spec_default("channel_amplitudes"),
        help="one PSD amplitude for R, G, B (shared) or one each (free) (default %(default)s)",
    )
    g.add_argument(
        "--spectral",
        default=spec_default("spectral"),
        metavar="MODE",
        help="effective (one wavelength per channel), bands:N (N uniform wavelengths, N in "
        f"{', '.join(map(str, BAND_COUNTS))}) or quadrature:N (N Gauss nodes per channel, "
        f"N in 1-{QUADRATURE_COUNTS[-1]}) (default %(default)s)",
    )
    g.add_argument("--wavelengths", metavar="L", help=wavelengths_help())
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
        "ndf_knots": args.ndf_knots,
        "ndf_prior_scale": args.ndf_prior_scale,
        "metal": args.metal,
        "free_ks": args.free_ks,
        "channel_amplitudes": args.channel_amplitudes,
        "spectral": args.spectral,
        "free_wavelengths": args.free_wavelengths,
    }
    if args.wavelengths:
        options["wavelengths"] = tuple(parse_wavelengths(args.wavelengths))
    return ModelSpec.parse(args.model, **options)
