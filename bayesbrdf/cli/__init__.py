"""The ``bayesbrdf`` command line (DESIGN §8).

Conventions shared by every command: ``--json`` prints one JSON document on stdout instead of
text; errors go to stderr as one line ``bayesbrdf: error: ...`` (library messages name options
as keywords, ``max_steps=100``; they are shown as flags, ``--max-steps 100``); exit 2 for bad
input, usage or a service that cannot be reached before any work starts, 1 for a failure during
work; no traceback unless ``--debug``. Every option is checked before any data are read.
Commands that take a while say each stage on stderr (``bayesbrdf: loading ... ``, then the
elapsed seconds) unless ``--quiet``; progress bars are drawn only on a terminal.

Each command lives in its own module ``bayesbrdf.cli.<name>`` with ``HELP``,
``add_arguments(parser)`` and ``main(args) -> int``. Those modules import heavy libraries only
inside ``run``, so ``bayesbrdf --help`` stays fast.
"""

import argparse
import importlib
import sys

from bayesbrdf import __version__
from bayesbrdf.core.errors import BadInput, WorkFailed

__all__ = ["COMMANDS", "main"]

#: Sub-commands, in the order ``--help`` lists them; each is a module of this package.
COMMANDS = (
    "demo",
    "info",
    "synth",
    "eval",
    "dettest",
    "fit",
    "summarize",
    "wavelength",
    "batch",
    "render",
    "bench",
)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line and exit 2."""

    def error(self, message: str):  # noqa: D102
        raise BadInput(f"{self.prog}: {message} (see '{self.prog} --help')")


def _common() -> _Parser:
    common = _Parser(add_help=False)
    g = common.add_argument_group("common options")
    g.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    g.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    g.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no stage lines or progress bars on stderr (errors and warnings still)",
    )
    g.add_argument(
        "--nbrdf-weights",
        metavar="PATH",
        help="neural-BRDF weights (.npz) for nbrdf: sources (default: nbrdf/merl_nbrdf.npz in "
        "the data folder: $BAYESBRDF_DATA, else shared/data beside the checkout)",
    )
    g.add_argument(
        "--synthetic-noise", type=float, metavar="S", help="override a synthetic preset's noise"
    )
    g.add_argument(
        "--synthetic-seed", type=int, metavar="N", help="override a synthetic preset's seed"
    )
    g.add_argument(
        "--allow-nonfinite",
        action="store_true",
        help="mask NaN/inf values in MERL files instead of refusing them",
    )
    g.add_argument(
        "--convention",
        choices=("centre", "lower"),
        default="centre",
        help="bin convention of the MERL grid angles (default: centre)",
    )
    return common


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every sub-command."""
    parser = _Parser(
        prog="bayesbrdf",
        description="Bayesian inference for measured BRDFs (MERL grid): microfacet and "
        "diffraction posteriors, the 2015 derivative test, wavelength consistency.",
    )
    parser.add_argument("--version", action="version", version=f"bayesbrdf {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    common = _common()
    for name in COMMANDS:
        mod = importlib.import_module(f"bayesbrdf.cli.{name}")
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP, parents=[common])
        mod.add_arguments(p)
        p.set_defaults(_run=mod.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "_run", None):
            parser.print_help()
            return 2
        return int(args._run(args) or 0)
    except BadInput as e:
        if debug:
            raise
        from bayesbrdf.cli.output import cli_message

        print(f"bayesbrdf: error: {cli_message(_one_line(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bayesbrdf: error: interrupted", file=sys.stderr)
        return 130
    except (WorkFailed, Exception) as e:
        if debug:
            raise
        print(f"bayesbrdf: error: {_one_line(e) or type(e).__name__}", file=sys.stderr)
        return 1


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


if __name__ == "__main__":
    sys.exit(main())
