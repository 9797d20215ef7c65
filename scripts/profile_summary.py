"""Where a profiled command's time went: ``python scripts/profile_summary.py PROFILE.raw``.

Reads the collapsed stacks that ``py-spy record --format raw`` writes (one ``frame;frame;...
count`` line per distinct stack, every thread of the process) and prints a Markdown table of
the samples by pipeline stage and, inside sampling, by what the ensembles' threads were doing.
The profile itself is not kept in the repository; this table is what docs/performance.md quotes.

How the profiles of docs/performance.md were recorded (one thread per kernel, so that samples
are CPU time of one core)::

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 py-spy record --format raw -r 50 -o fit.raw -- \
        python -m bayesbrdf fit synthetic:metal-diffraction --model lambert+ggx+diffraction \
        --out md.nc
"""

import argparse
import collections
import sys
from pathlib import Path

#: Stages of a fit or a wavelength test, by a frame on the stack (first match wins, so a stage
#: that calls others, K-fold's refits, comes before them).
STAGES = (
    ("loo_kfold", "K-fold refits"),
    ("find_map", "MAP search"),
    ("ensemble_starts", "starting points"),
    ("sample_ensembles", "sampling (main thread)"),
    ("compile_plan", "compiling the plan"),
    ("compute_dettest", "derivative test"),
    ("reduce_table", "reduction"),
    ("_assemble", "building the run"),
    ("loo", "LOO and summary"),
    ("run_summary", "LOO and summary"),
    ("residual_map", "residual maps (wavelength)"),
    ("figure_data", "figure data (wavelength)"),
    ("compare_hypotheses", "LOO comparison (wavelength)"),
    ("write_run", "writing"),
    ("open_source", "loading the source"),
)
#: What a sampling thread was doing, by a frame on its stack (first match wins).
SAMPLING = (
    ("DominanceTerm", "dominance term (numba)"),
    ("Plan._run", "model + likelihood kernel (numba)"),
    ("GaussianData", "likelihood glue (numpy)"),
    ("_inner_chain", "surrogate inner chains (numpy)"),
    ("QuadraticSurrogate", "surrogate inner chains (numpy)"),
    ("Condition.wait", "waiting for the other ensembles"),
    ("_wait_for_tstate_lock", "waiting for the other ensembles"),
    ("emcee/", "emcee moves and bookkeeping"),
)


def summarize(lines: list[str]) -> tuple[int, dict[str, int], dict[str, int]]:
    """Total samples, samples by stage, and samples of the sampling threads by activity."""
    total = 0
    stages: dict[str, int] = collections.Counter()
    sampling: dict[str, int] = collections.Counter()
    for line in lines:
        line = line.rstrip()
        if not line:
            continue
        stack, count = line.rsplit(" ", 1)
        n = int(count)
        total += n
        frames = stack.split(";")
        if any(f.startswith("Lockstep.run") for f in frames):
            stages["sampling (ensemble threads)"] += n
            sampling[_first_match(frames, SAMPLING, "other")] += n
            continue
        stages[_first_match(frames, STAGES, "other (imports, CLI, start-up)")] += n
    return total, stages, sampling


def _first_match(frames: list[str], table: tuple, default: str) -> str:
    for key, label in table:
        if any(key in f for f in frames):
            return label
    return default


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("profile", type=Path, help="py-spy --format raw output")
    parser.add_argument("--rate", type=float, default=50.0, help="py-spy's -r (samples/s)")
    args = parser.parse_args(argv)
    total, stages, sampling = summarize(args.profile.read_text().splitlines())
    if not total:
        print(f"{args.profile}: no samples", file=sys.stderr)
        return 2
    print("| stage | thread-seconds | share |\n| --- | ---: | ---: |")
    for label, n in sorted(stages.items(), key=lambda kv: -kv[1]):
        print(f"| {label} | {n / args.rate:.1f} | {100 * n / total:.0f} % |")
    inside = sum(sampling.values())
    if inside:
        print("\n| in the ensemble threads | thread-seconds | share |\n| --- | ---: | ---: |")
        for label, n in sorted(sampling.items(), key=lambda kv: -kv[1]):
            print(f"| {label} | {n / args.rate:.1f} | {100 * n / inside:.0f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
