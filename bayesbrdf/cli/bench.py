"""``bayesbrdf bench likelihood [--quick]``: the benchmarks of DESIGN §8–§9.

Only ``likelihood`` exists so far; ``accuracy`` and ``peers`` are added to :data:`BENCHMARKS`
as their modules appear.
"""

import argparse

from bayesbrdf.cli.output import emit
from bayesbrdf.errors import BadInput

__all__ = ["BENCHMARKS", "HELP", "add_arguments", "likelihood_text", "run"]

HELP = "benchmarks: likelihood (ns per point of the compiled model + Gaussian log-likelihood)"

#: Benchmarks by name, in the order ``--help`` lists them.
BENCHMARKS = ("likelihood",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``which``, ``--quick``, ``--repeats``, ``--threads`` and ``--seed``."""
    parser.add_argument("which", choices=BENCHMARKS, help="which benchmark to run")
    parser.add_argument(
        "--quick", action="store_true", help="fewer timed repeats (5 instead of 30)"
    )
    parser.add_argument("--repeats", type=int, metavar="N", help="timed calls per figure")
    parser.add_argument(
        "--threads", type=int, metavar="N", help="threads of the compiled kernels (default: CPUs)"
    )
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="seed (default: 0)")


def likelihood_text(r: dict) -> str:
    """The readable form of the likelihood benchmark's result."""
    wl, m = r["workload"], r["machine"]
    lines = [
        f"workload     {wl['model']}, fresnel {wl['fresnel']}, {wl['spectral']} wavelengths, "
        f"{wl['walkers']} walkers x {wl['n_points']} cells x {wl['channels']} channels",
        f"ns_per_point          {r['ns_per_point']:8.2f}   (K = {wl['K']} phi_d samples)",
        f"ns_per_point_default  {r['ns_per_point_default']:8.2f}   (alpha-tabulated exact mean)",
    ]
    if "ns_per_point_numpy" in r:
        lines.append(
            f"ns_per_point_numpy    {r['ns_per_point_numpy']:8.2f}   (plain numpy, K = {wl['K']}; "
            f"max |difference| {r['max_abs_diff_vs_numpy']:.1e})"
        )
    lines.append(
        f"cpu_ns_per_point      {r['cpu_ns_per_point']:8.2f}   (CPU time of all threads, "
        f"K = {wl['K']})"
    )
    lines.append(
        f"machine      {m['cpu_count']} CPUs, {m['threads']} threads, load average "
        f"{m['load_average']:.2f}; median of {r['repeats']} calls; divided by "
        f"{wl['walkers']} x 8100 x 3"
    )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the chosen benchmark and print its figures."""
    from bayesbrdf.bench import bench_likelihood
    from bayesbrdf.plan import set_num_threads

    repeats = args.repeats if args.repeats is not None else (5 if args.quick else 30)
    if repeats < 1:
        raise BadInput(f"--repeats must be >= 1, got {repeats}")
    if args.threads is not None:
        set_num_threads(args.threads)
    result = bench_likelihood(repeats=repeats, seed=args.seed)
    emit(args, result, likelihood_text(result))
    return 0
