"""``bayesbrdf bench likelihood | accuracy | peers | inclusion | fits | scaleout``: benchmarks.

- ``likelihood``: ns per point of the compiled model + Gaussian log-likelihood
  (:func:`bayesbrdf.bench.likelihood.bench_likelihood`).
- ``accuracy``: each knob of DESIGN §9 swept on synthetic data with known truth: wall time,
  prediction error, posterior error, coverage (:func:`bayesbrdf.bench.accuracy.bench_accuracy`);
  ``--out DIR`` writes ``accuracy_vs_time.csv``, ``.png`` and ``.json``.
- ``peers``: the same model and data fitted by least squares, by lmfit-emcee and by ``fit``
  (:func:`bayesbrdf.bench.peers.bench_peers`); ``--out DIR`` writes ``peers.csv`` and
  ``peers.json``.
- ``inclusion``: the ROC of DESIGN §4's inclusion rule on synthetic materials with and without a
  lobe (:func:`bayesbrdf.bench.inclusion.bench_inclusion`); ``--out DIR`` writes
  ``inclusion_roc.csv``, ``.json`` and ``.png`` (resumable).
- ``fits``: the published ABC (Löw 2012) and SGD (Bagher 2012) fits and the MAP and posterior
  mean of the runs in ``--runs DIR`` on the MERL reconstructions, by log-RMSE
  (:func:`bayesbrdf.bench.fits.bench_fits`); ``--out DIR`` writes ``fits.csv``, ``.json``, ``.png``.
- ``scaleout``: the same ``batch`` on a real dask cluster of 1, then 2 one-thread workers
  (``dask scheduler``/``dask worker`` processes): tasks per hour and their ratio
  (:func:`bayesbrdf.bench.scaleout.bench_scaleout`); ``--out DIR`` keeps each run's folder and
  writes ``scaleout.json``.

DESIGN §8–§9 describe what they measure.
"""

import argparse
import shlex
import sys

from bayesbrdf.cli.output import emit
from bayesbrdf.core.errors import BadInput

__all__ = [
    "BENCHMARKS",
    "HELP",
    "accuracy_text",
    "add_arguments",
    "fits_text",
    "inclusion_text",
    "likelihood_text",
    "peers_text",
    "main",
]

HELP = (
    "benchmarks: likelihood (ns per point), accuracy (what each knob's accuracy costs in "
    "time), peers (least squares and lmfit-emcee beside fit), inclusion (the ROC of the "
    "derivative test's inclusion rule), fits (published fits beside ours), scaleout (batch "
    "throughput on 1 and 2 dask workers)"
)

#: Benchmarks by name, in the order ``--help`` lists them.
BENCHMARKS = ("likelihood", "accuracy", "peers", "inclusion", "fits", "scaleout")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``which`` and the options of the three benchmarks."""
    parser.add_argument("which", choices=BENCHMARKS, help="which benchmark to run")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="likelihood: 5 timed repeats instead of 30; accuracy: two values per knob, one "
        "seed, 10 MCMC steps; peers: 2 x 26 walkers, 150 steps",
    )
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="(first) seed (default 0)")
    g = parser.add_argument_group("likelihood")
    g.add_argument(
        "--repeats", type=int, metavar="N", help="timed calls per figure (default 30; quick 5)"
    )
    g.add_argument(
        "--threads", type=int, metavar="N", help="threads of the compiled kernels (default: CPUs)"
    )
    g = parser.add_argument_group("accuracy and peers")
    g.add_argument("--out", metavar="DIR", help="write the CSV (and PNG) files into DIR")
    g.add_argument(
        "--max-steps",
        type=int,
        metavar="N",
        help="fixed MCMC steps per walker (accuracy: 200, quick 10; peers: 1000, quick 150)",
    )
    g.add_argument(
        "--walkers",
        type=int,
        metavar="N",
        help="walkers per ensemble (accuracy: the mcmc knob's default, 32, quick 26; "
        "peers: 32, quick 26)",
    )
    g.add_argument(
        "--ensembles", type=int, metavar="N", help="ensembles (accuracy 2; peers 4, quick 2)"
    )
    g.add_argument(
        "--seeds", type=int, metavar="N", help="accuracy: seeds per setting (3, quick 1)"
    )
    g.add_argument(
        "--knob",
        action="append",
        metavar="K",
        help="accuracy: sweep only this knob (phi_d, spectral, data, mcmc; repeatable)",
    )
    g = parser.add_argument_group("inclusion (--out DIR: inclusion_roc.csv, .json, .png)")
    g.add_argument(
        "--n",
        type=int,
        metavar="N",
        help="materials per class and generation way (default 40; --quick 2)",
    )
    _add_fits_arguments(parser)
    g = parser.add_argument_group("scaleout (--out DIR: one folder per cluster, scaleout.json)")
    g.add_argument(
        "--sources",
        metavar="S1,S2",
        help="comma-separated batch sources (default: four synthetic presets)",
    )
    g.add_argument(
        "--workers", default="1,2", metavar="N1,N2", help="cluster sizes (default %(default)s)"
    )
    g.add_argument(
        "--batch-args",
        metavar="ARGS",
        help="the batch's other options, quoted (default: two models, --quick --ensembles 4 "
        "--max-steps 1000)",
    )


def _add_fits_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("fits (--out DIR: fits.csv, fits.json, fits.png)")
    g.add_argument(
        "--runs",
        nargs="+",
        action="extend",
        metavar="DIR",
        help="folders of run files (bayesbrdf batch --out): their nbrdf: runs are scored at "
        "the MAP and the posterior mean; --quick: 3 materials (and the runs') on every 9th "
        "phi_d bin",
    )
    g.add_argument(
        "--phi-step",
        type=int,
        metavar="K",
        help="score every K-th phi_d bin of the MERL grid (default 1: every bin; --quick 9)",
    )
    g.add_argument("--abc-table", metavar="CSV", help="ABC (Low 2012) table (default: data home)")
    g.add_argument(
        "--sgd-table", metavar="CSV", help="SGD (Bagher 2012) table (default: data home)"
    )


def inclusion_text(r: dict) -> str:
    """The readable form of the inclusion benchmark: the chosen rule beside the code's."""
    lines = [f"{r['n']} materials per class and generation way; commit {r['commit']}"]
    for label, rule in (
        ("chosen by ROC", r["operating_point"]),
        ("in the code", r["rule_in_code"]),
        ("before", r["rule_before"]),
    ):
        lines.append(
            f"{label:14s} >= {rule['min_cells']} cells with pi > {rule['prior_min']:g}, "
            f"Delta > {rule['delta_min']:g}"
        )
        for what in ("tpr", "fpr"):
            rates = rule[f"{what}_by_way"]
            lines.append(f"  {what} " + ", ".join(f"{w} {v:.2f}" for w, v in rates.items()))
    return "\n".join(lines)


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


def accuracy_text(r: dict) -> str:
    """The readable form of the accuracy benchmark's result: the rows, then the fronts."""
    lines = [
        f"{'knob':9} {'value':11} {'wall_s':>8} {'pred_error':>10} {'knob_err':>9} "
        f"{'post_error':>10} {'covered':>7}"
    ]
    for row in r["rows"]:
        mark = " *" if row["default"] else ""
        lines.append(
            f"{row['knob']:9} {row['value']:11} {row['wall_s']:8.1f} {row['pred_error']:10.2e} "
            f"{row['pred_error_knob']:9.2e} {row['post_error']:10.2f} {row['covered']:7.2f}{mark}"
        )
    lines.append("(* default; knob_err: prediction error against the setting exact in this knob)")
    for label, key in (("wall time", "fronts"), ("CPU time", "fronts_cpu")):
        for knob, f in r.get(key, {}).items():
            verdict = "on the front" if f["on_front"] else "NOT on the front"
            worse = "; ".join(f"{k}: {', '.join(v)}" for k, v in f["dominated_by"].items() if v)
            lines.append(
                f"{knob} ({label}): default {f['default']} {verdict}"
                + (f" (faster and better: {worse})" if worse else "")
            )
    for kind, path in r.get("files", {}).items():
        lines.append(f"wrote {kind}: {path}")
    return "\n".join(lines)


def peers_text(r: dict) -> str:
    """The readable form of the peers benchmark's result."""
    from bayesbrdf.bench.peers import other_moves

    w = r["workload"]
    lines = [
        f"data         synthetic:{w['preset']} ({w['n_obs']} observations), model {w['model']}",
        f"budget       {w['walkers']} walkers x {w['steps']} steps for both samplers",
        f"{'method':26} {'wall_s':>8} {'min ESS/s':>10} {'post_error':>10} recovered",
    ]
    for m in r["methods"]:
        ess = m.get("min_ess_per_s")
        lines.append(
            f"{m['method']:26} {m['wall_s']:8.1f} "
            f"{(f'{ess:10.3f}' if ess is not None else '         -')} "
            f"{m['post_error']:10.2f} {'yes' if m['recovered'] else 'no'}"
        )
    moves = r["workload"].get("moves", "de-stretch")
    lines.append(
        f"ess_per_s_ratio_vs_lmfit  {r['ess_per_s_ratio_vs_lmfit']:.2f}  (default settings, "
        f"{moves} moves; target >= 10: "
        f"{'met' if r['target_met'] else 'not met'}); sampling time only "
        f"{r['ess_per_s_ratio_sampling_only']:.2f}; per CPU second "
        f"{r['ess_per_cpu_s_ratio_vs_lmfit']:.2f}"
    )
    if r.get("ess_per_s_ratio_no_dominance_vs_lmfit") is not None:
        lines.append(
            "ess_per_s_ratio_no_dominance_vs_lmfit  "
            f"{r['ess_per_s_ratio_no_dominance_vs_lmfit']:.2f}"
        )
    for flag, alt in other_moves(r):
        lines.append(
            f"with --moves {flag}: ess_per_s_ratio_vs_lmfit  "
            f"{alt['ess_per_s_ratio_vs_lmfit']:.2f}  (target >= 10: "
            f"{'met' if alt['target_met'] else 'not met'}); sampling time only "
            f"{alt['ess_per_s_ratio_sampling_only']:.2f}; per CPU second "
            f"{alt['ess_per_cpu_s_ratio_vs_lmfit']:.2f}"
        )
    for kind, path in r.get("files", {}).items():
        lines.append(f"wrote {kind}: {path}")
    return "\n".join(lines)


def fits_text(r: dict) -> str:
    """The readable form of the fits benchmark's result: one line per model."""
    lines = [
        f"materials    {r['n_materials']} MERL reconstructions; {r['directions']}",
        f"{'model':46} {'median':>8} {'n':>4} {'<= best published':>18} {'unconverged':>11}",
    ]
    for label, s in r["summary"].items():
        share = s.get("share_le_better_published")
        bad = s["n_materials"] - s["n_converged"] if "n_converged" in s else None
        lines.append(
            f"{label:46} {s['median_log_rmse']:8.3f} {s['n_materials']:4d} "
            f"{(f'{share:18.2f}' if share is not None else '                 -')} "
            f"{(f'{bad:11d}' if bad is not None else '          -')}"
        )
    for kind, path in r.get("files", {}).items():
        lines.append(f"wrote {kind}: {path}")
    return "\n".join(lines)


def _scaleout(args: argparse.Namespace) -> int:
    from bayesbrdf.bench.scaleout import (
        DEFAULT_BATCH_ARGS,
        DEFAULT_SOURCES,
        bench_scaleout,
        scaleout_text,
    )

    try:
        workers = [int(w) for w in args.workers.split(",")]
    except ValueError:
        raise BadInput(f"--workers {args.workers!r}: give cluster sizes such as 1,2") from None
    sources = [s for s in args.sources.split(",") if s] if args.sources else DEFAULT_SOURCES
    batch_args = shlex.split(args.batch_args) if args.batch_args else DEFAULT_BATCH_ARGS
    result = bench_scaleout(
        sources, args.out or "scaleout", workers=workers, batch_args=batch_args, log=_log
    )
    _write_json(args.out, "scaleout.json", result)
    emit(args, result, scaleout_text(result))
    return 0


def _positive(name: str, value: int | None) -> None:
    if value is not None and value < 1:
        raise BadInput(f"{name} must be >= 1, got {value}")


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _command_line(args: argparse.Namespace) -> str:
    return "bayesbrdf " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else ""


def _write_json(out: str | None, name: str, result: dict) -> None:
    """With ``--out DIR``, also write the JSON document to ``DIR/name`` (atomically)."""
    if out is None:
        return
    import json
    from pathlib import Path

    from bayesbrdf.cli.output import to_jsonable
    from bayesbrdf.core.atomic import atomic_path

    path = Path(out) / name
    result.setdefault("files", {})["json"] = str(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(to_jsonable(result), indent=2, allow_nan=False) + "\n")


def main(args: argparse.Namespace) -> int:
    """Run the chosen benchmark and print its figures."""
    from bayesbrdf.evaluation.plan import set_num_threads

    for name in ("repeats", "max_steps", "walkers", "seeds", "phi_step", "n"):
        _positive(f"--{name.replace('_', '-')}", getattr(args, name))
    if args.ensembles is not None and args.ensembles < 2:
        raise BadInput(f"--ensembles must be >= 2 (nested R-hat), got {args.ensembles}")
    if args.threads is not None:
        set_num_threads(args.threads)
    if args.which == "likelihood":
        from bayesbrdf.bench.likelihood import bench_likelihood

        repeats = args.repeats if args.repeats is not None else (5 if args.quick else 30)
        result = bench_likelihood(repeats=repeats, seed=args.seed)
        emit(args, result, likelihood_text(result))
        return 0
    if args.which == "accuracy":
        from dataclasses import replace

        from bayesbrdf.bench.accuracy import FULL_BUDGET, QUICK_BUDGET, bench_accuracy

        budget = QUICK_BUDGET if args.quick else FULL_BUDGET
        changes = {
            k: getattr(args, k)
            for k in ("max_steps", "walkers", "ensembles", "seeds")
            if getattr(args, k) is not None
        }
        result = bench_accuracy(
            quick=args.quick,
            budget=replace(budget, **changes),
            knobs=args.knob,
            first_seed=args.seed,
            out=args.out,
            log=_log,
            command=_command_line(args),
        )
        _write_json(args.out, "accuracy_vs_time.json", result)
        emit(args, result, accuracy_text(result))
        return 0
    if args.which == "inclusion":
        from bayesbrdf.bench.inclusion import bench_inclusion

        n = args.n if args.n is not None else (2 if args.quick else 40)
        result = bench_inclusion(n=n, out=args.out, log=_log)
        emit(args, result, inclusion_text(result))
        return 0
    if args.which == "scaleout":
        return _scaleout(args)
    if args.which == "fits":
        from bayesbrdf.bench.fits import bench_fits

        result = bench_fits(
            runs=args.runs or (),
            quick=args.quick,
            abc_table=args.abc_table,
            sgd_table=args.sgd_table,
            phi_step=args.phi_step,
            out=args.out,
            log=_log,
            command=_command_line(args),
        )
        rows = result.pop("rows")
        _write_json(args.out, "fits.json", result)
        result["rows"] = rows
        emit(args, result, fits_text(result))
        return 0
    from bayesbrdf.bench.peers import bench_peers

    result = bench_peers(
        quick=args.quick,
        walkers=args.walkers,
        ensembles=args.ensembles,
        steps=args.max_steps,
        seed=args.seed,
        out=args.out,
        log=_log,
    )
    _write_json(args.out, "peers.json", result)
    emit(args, result, peers_text(result))
    return 0
