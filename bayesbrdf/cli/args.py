"""Command-line helpers shared by the commands that read a source."""

import argparse

from bayesbrdf.io.sources import open_source
from bayesbrdf.io.table import BRDFTable

__all__ = ["SOURCE_HELP", "add_source_argument", "open_source_from_args"]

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
