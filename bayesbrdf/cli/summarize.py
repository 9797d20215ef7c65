"""``bayesbrdf summarize``: the summary of a saved run (the same as ``fit`` prints)."""

import argparse

from bayesbrdf.cli.output import emit

__all__ = ["HELP", "add_arguments", "main"]

HELP = "print the posterior summary of a saved run (RUN.nc)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``summarize RUN.nc``."""
    parser.add_argument("run", metavar="RUN.nc", help="a run written by 'bayesbrdf fit'")


def main(args: argparse.Namespace) -> int:
    """Read the run, summarise it (LOO recomputed in blocks: a 44 MB run peaks at ~0.35 GB)."""
    from bayesbrdf.cli.fit import format_summary
    from bayesbrdf.cli.output import stage_printer
    from bayesbrdf.fitting import run_summary, stage
    from bayesbrdf.inference.results import read_run

    say = stage_printer(args)
    with stage(say, "reading", args.run):
        dt = read_run(args.run)
    with stage(say, "LOO and summary"):
        summary = run_summary(dt)
    emit(args, summary, format_summary(summary))
    return 0
